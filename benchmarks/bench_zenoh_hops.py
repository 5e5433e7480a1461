"""Raw Zenoh hop latency (Python, loopback) and wire encode/decode cost.

    .venv/bin/python benchmarks/bench_zenoh_hops.py [--count 2000] [--quick]

Measures, for 112-byte payloads, with every session in its own process:
- one-way latency, publisher process -> subscriber process, paced at 1 kHz (the send time
  travels in the payload; CLOCK_MONOTONIC is system-wide so the difference is meaningful);
- round trip, ping (this process) -> echo process -> pong (this process), back-to-back;
for two topologies: clients through a Python router process (``python -m fleet.transport.router``), and
peer-to-peer (one peer listens, the other connects). All on 127.0.0.1, no scouting.
Publishers are ``declare_lockstep_publisher`` (reliable, BLOCK, express); the subscriber side is a
plain Python callback (zenoh runs it on its own thread). Then the fleet.transport.wire encode/decode cost
per message, with the alternatives that were measured to choose the array encoding.
Runs in ~15-25 s on 2 cores.
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import struct
import subprocess
import sys
import threading
import time
import timeit
from pathlib import Path
from typing import Annotated

import msgspec

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from fleet.transport import wire  # noqa: E402
from fleet.transport.session import (  # noqa: E402
    declare_lockstep_publisher,
    free_tcp_port,
    make_config,
    open_session,
)

PAYLOAD = 112
HDR = struct.Struct("<qq")  # send time (monotonic ns), seq
PAD = bytes(PAYLOAD - HDR.size)
KEY = "fleet/bench/hops"
EXPRESS = os.environ.get("BENCH_EXPRESS", "0") == "1"  # BENCH_EXPRESS=1: express publishers


def _payload(seq: int) -> bytes:
    return HDR.pack(time.monotonic_ns(), seq) + PAD


# --------------------------------------------------------------------------- child process


def child(args: argparse.Namespace) -> int:
    cfg = make_config(mode=args.mode, connect=args.connect or [], listen=args.listen or None)
    done = threading.Event()
    with open_session(cfg) as s:
        if args.child == "echo":
            pong = declare_lockstep_publisher(s, f"{KEY}/pong", express=EXPRESS)
            s.declare_subscriber(f"{KEY}/ping", lambda sample: pong.put(sample.payload))
            s.declare_subscriber(f"{KEY}/stop", lambda sample: done.set())
            print("ready", flush=True)
            done.wait(120)
        elif args.child == "pub":
            pub = declare_lockstep_publisher(s, f"{KEY}/oneway", express=EXPRESS)
            deadline = time.monotonic() + 10
            while not pub.matching_status.matching:
                if time.monotonic() > deadline:
                    print("no subscriber", file=sys.stderr)
                    return 1
                time.sleep(0.001)
            print("ready", flush=True)
            period = args.interval_us * 1e-6
            t_next = time.monotonic()
            for i in range(args.count):
                pub.put(_payload(i))
                t_next += period
                delay = t_next - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
    return 0


# ------------------------------------------------------------------------------ main side


class Child:
    def __init__(self, argv: list[str]) -> None:
        self.p = subprocess.Popen([sys.executable, __file__, *argv], stdout=subprocess.PIPE,
                                  text=True)

    def wait_ready(self, prefix: str = "ready", timeout: float = 15.0) -> str:
        deadline = time.monotonic() + timeout
        line = ""
        while not line.startswith(prefix):
            if time.monotonic() > deadline or self.p.poll() is not None:
                raise RuntimeError(f"child not ready (rc={self.p.poll()})")
            line = self.p.stdout.readline()  # type: ignore[union-attr]
        return line.strip()

    def stop(self) -> None:
        if self.p.poll() is None:
            self.p.terminate()
            try:
                self.p.wait(3)
            except subprocess.TimeoutExpired:
                self.p.kill()
                self.p.wait()


def pct(xs: list[float], q: float) -> float:
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(math.ceil(q / 100 * len(xs))) - 1)]


def fmt(name: str, us: list[float], extra: str = "") -> str:
    return (f"  {name:34s} n={len(us):5d}  p50 {pct(us, 50):7.1f} us  p99 {pct(us, 99):7.1f} us  "
            f"mean {statistics.fmean(us):7.1f} us{extra}")


def measure(topology: str, count: int) -> list[str]:
    procs: list[Child] = []
    out = [f"{topology}:"]
    try:
        port = free_tcp_port()
        ep = f"tcp/127.0.0.1:{port}"
        if topology == "router":
            r = Child(["--router-child", "--listen", ep])
            procs.append(r)
            r.wait_ready("router listening on")
            mine = make_config(mode="client", connect=[ep])
            theirs = ["--mode", "client", "--connect", ep]
        else:
            mine = make_config(mode="peer", listen=[ep])
            theirs = ["--mode", "peer", "--connect", ep]
        with open_session(mine) as s:
            # ---- round trip: ping -> echo process -> pong
            pong = threading.Event()
            s.declare_subscriber(f"{KEY}/pong", lambda sample: pong.set())
            echo = Child(["--child", "echo", *theirs])
            procs.append(echo)
            echo.wait_ready()
            ping = declare_lockstep_publisher(s, f"{KEY}/ping", express=EXPRESS)
            stop = declare_lockstep_publisher(s, f"{KEY}/stop")
            deadline = time.monotonic() + 10
            while not ping.matching_status.matching and time.monotonic() < deadline:
                time.sleep(0.001)
            # the echo's pong publisher must reach us too: warm up until a pong comes back
            while True:
                pong.clear()
                ping.put(_payload(-1))
                if pong.wait(0.05):
                    break
                if time.monotonic() > deadline:
                    raise RuntimeError("no pong")
            rtt = []
            for i in range(count + 100):
                pong.clear()
                t0 = time.perf_counter_ns()
                ping.put(_payload(i))
                if not pong.wait(2.0):
                    raise RuntimeError("pong lost")
                if i >= 100:
                    rtt.append((time.perf_counter_ns() - t0) / 1e3)
            stop.put(b"")
            echo.p.wait(5)
            # ---- one way: pub process -> this process, paced at 1 kHz
            lat: list[float] = []
            got = threading.Event()

            def on_oneway(sample) -> None:
                now = time.monotonic_ns()
                sent, seq = HDR.unpack_from(sample.payload.to_bytes())
                lat.append((now - sent) / 1e3)
                if seq == count - 1:
                    got.set()

            s.declare_subscriber(f"{KEY}/oneway", on_oneway)
            pub = Child(["--child", "pub", "--count", str(count), "--interval-us", "1000", *theirs])
            procs.append(pub)
            pub.wait_ready()
            if not got.wait(count * 1e-3 + 10):
                raise RuntimeError(f"one-way: got {len(lat)} of {count}")
            pub.p.wait(5)
        lost = count - len(lat)
        out.append(fmt("one-way (1 kHz paced)", lat[50:], f"  lost {lost}"))
        out.append(fmt("round trip (back-to-back)", rtt))
    finally:
        for p in reversed(procs):
            p.stop()
    return out


# alternatives measured for the array encoding (module level: annotations are resolved lazily)
Raw6 = tuple[float, float, float, float, float, float]
B48 = Annotated[bytes, msgspec.Meta(min_length=48, max_length=48)]


class PoseRaw(msgspec.Struct, frozen=True, array_like=True, tag="Pose"):
    v: int
    src: int
    step: int
    t: float
    seq: int
    eta: Raw6
    nu: Raw6


class PoseBytes(msgspec.Struct, frozen=True, array_like=True, tag="Pose"):
    v: int
    src: int
    step: int
    t: float
    seq: int
    eta: B48
    nu: B48


def bench_wire() -> list[str]:
    z6 = tuple(np.random.default_rng(0).standard_normal(6).tolist())
    pose = wire.Pose(src=1, step=100, t=0.1, seq=100, eta=z6, nu=z6)
    msgs = {
        "Pose": pose,
        "VesselState": wire.VesselState(vessel=1, step=1, t=0.1, eta=z6, nu=z6, eta_meas=z6,
                                        nu_meas=z6),
        "Control": wire.Control(vessel=1, step=1, t=0.1, tau=z6),
        "PoseBundle (3 poses)": wire.PoseBundle(dst=1, step=1, t=0.1, poses=(pose,) * 3),
        "Telemetry": wire.Telemetry(vessel=1, step=1, t=0.1, e=z6, z=z6, v_tilde=z6,
                                    theta=(0.1,) * 24, vartheta=z6, tau=z6,
                                    neighbour_ages={2: 0.01, 3: 0.02}, active=(2, 3),
                                    controller="BLC", period_jitter_ms=0.1),
    }
    n = 50_000
    out = ["wire (fleet.transport.wire, msgspec msgpack, tagged arrays, strict):"]
    for name, m in msgs.items():
        b = wire.encode(m)
        dec = wire.Decoder(type(m))
        te = min(timeit.repeat(lambda: wire.encode(m), number=n, repeat=3)) / n * 1e6
        td = min(timeit.repeat(lambda: dec.decode(b), number=n, repeat=3)) / n * 1e6
        out.append(f"  {name:22s} {len(b):4d} B   encode {te:5.2f} us   decode {td:5.2f} us")
    bad = b"\x98\xa4Pose\x01\x01"  # truncated
    dec = wire.Decoder(wire.Pose)
    tb = min(timeit.repeat(lambda: dec.decode(bad), number=n // 5, repeat=3)) / (n // 5) * 1e6
    out.append(f"  {'malformed Pose (dropped)':22s}          decode {tb:5.2f} us")
    # the alternatives measured for the array encoding (Pose-sized)
    a = np.asarray(z6)
    braw = msgspec.msgpack.encode(PoseRaw(1, 1, 100, 0.1, 100, z6, z6))
    bbytes = msgspec.msgpack.encode(PoseBytes(1, 1, 100, 0.1, 100, a.tobytes(), a.tobytes()))
    draw, dbytes = msgspec.msgpack.Decoder(PoseRaw), msgspec.msgpack.Decoder(PoseBytes)
    isfinite, frombuffer = math.isfinite, np.frombuffer

    def dec_loop():
        m = draw.decode(braw)
        return all(map(isfinite, m.eta)) and all(map(isfinite, m.nu)) and m

    def dec_bytes():
        m = dbytes.decode(bbytes)
        return np.isfinite(frombuffer(m.eta)).all() and np.isfinite(frombuffer(m.nu)).all() and m

    b = wire.encode(pose)
    dec = wire.Decoder(wire.Pose)
    alts = [
        ("tuple[float]*6 + finite Meta (chosen)", len(b), lambda: dec.decode(b)),
        ("tuple[float]*6 + math.isfinite in Python", len(braw), dec_loop),
        ("48-byte float64 + numpy isfinite", len(bbytes), dec_bytes),
    ]
    out.append("  array encoding alternatives, strict decode of a Pose:")
    for name, size, f in alts:
        t = min(timeit.repeat(f, number=n, repeat=3)) / n * 1e6
        out.append(f"    {name:44s} {size:4d} B  {t:5.2f} us")
    return out


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--child", choices=["echo", "pub"])
    ap.add_argument("--router-child", action="store_true")
    ap.add_argument("--mode", default="client")
    ap.add_argument("--connect", action="append")
    ap.add_argument("--listen", action="append")
    ap.add_argument("--count", type=int, default=2000)
    ap.add_argument("--interval-us", type=int, default=1000)
    ap.add_argument("--repeat", type=int, default=2, help="repetitions per topology (shows spread)")
    ap.add_argument("--quick", action="store_true", help="500 samples per measurement, 1 repeat")
    args = ap.parse_args()
    if args.router_child:
        from fleet.transport.router import main as router_main

        return router_main(["--listen", *args.listen])
    if args.child:
        return child(args)
    count = 500 if args.quick else args.count
    repeat = 1 if args.quick else args.repeat
    t0 = time.monotonic()
    print(f"zenoh hops, {PAYLOAD}-byte payloads, loopback, python {sys.version.split()[0]}, "
          f"{os.cpu_count()} cpus, express={EXPRESS}")
    for r in range(repeat):
        for topo in ("router", "peer"):
            for line in measure(topo, count):
                print(line if r == 0 else line.replace(":", f" (repeat {r + 1}):", 1)
                      if line.endswith(":") else line, flush=True)
    for line in bench_wire():
        print(line, flush=True)
    print(f"total {time.monotonic() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
