"""Realtime emulator load test: period jitter, missed deadlines and CPU per process for N agents.

    .venv/bin/python benchmarks/bench_realtime.py [--agents 4 16 32] [--t-end 10] [--rate 100]

For each N, a scenario is built programmatically (a temp TOML from scenarios/paper.toml with N
vessels on a ring graph, b_i = 1, slots on a circle of 10 m spacing, every vessel started on its slot:
reference "slots", a straight-line cruise at 1.5 m/s) and run with `fleet run --mode realtime --control-rate RATE --t-end T --json`.
Printed per N: the agents' p99 period jitter (the launcher reports the worst agent's p99; the
jitter is |interval between answered states - k h|), state-to-tau p50, missed deadlines (states an
agent never answered) and their ratio, rms |e|, and the CPU of every process over the steady part
of the run (from 1 s after ready to the end; psutil cpu_times, % of one core; the machine has
os.cpu_count() cores). Target with 16 agents: p99 jitter <= 2 ms and < 1 % missed.

Two ways to start (--how): "launcher" is `fleet run` as a user runs it; "warm" starts the same nodes
with the same command lines by hand and lets every agent run its first control step before the plant
starts its clock (the first call of the numba-cached step functions costs 0.3-1 s of CPU per agent:
with 16-32 agents on 2 cores that alone starves a realtime start), so it shows the steady load.
"""

from __future__ import annotations

import argparse
import math
import os
import re
import sys
import tempfile
import threading
import time
from pathlib import Path

import psutil

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

from helpers_proc import PAPER, FleetRun  # noqa: E402

SPACING = 10.0


def ring_scenario(n: int, t_end: float, rate: float, speed: float = 1.5) -> str:
    """paper.toml with N vessels on a ring (b_i = 1), slots on a circle, started on the slots, the
    reference a straight line at `speed` m/s along x (0: station keeping)."""
    base = PAPER.read_text()
    head, rest = base.split("[[vessels]]", 1)
    tail = rest[rest.index("[trajectory]"):]
    # a cruise (straight line at 1.5 m/s) rather than the paper's 30 m/s start: this is a load test
    tail = re.sub(r'\[trajectory\]\nkind = "paper"\n',
                  f'[trajectory]\nkind = "line"\nvelocity = [{speed}, 0.0, 0.0]\norigin = [0.0, 0.0, 0.0]\n', tail)
    assert 'kind = "line"' in tail
    head = re.sub(r'(?m)^name = .*$', f'name = "ring{n}"', head)
    head = re.sub(r'(?m)^description = .*$', f'description = "{n} vessels on a ring, b_i = 1 (bench_realtime)"', head)
    head = re.sub(r'(?m)^t_end = .*$', f"t_end = {t_end}", head)
    head = re.sub(r'(?m)^reference = .*$', 'reference = "slots"', head)
    head = re.sub(r'(?m)^control_hz = .*$', f"control_hz = {rate}", head)
    r = SPACING * n / (2 * math.pi) if n > 2 else SPACING / 2
    pos = [(r * math.cos(2 * math.pi * i / n), r * math.sin(2 * math.pi * i / n)) for i in range(n)]
    out = [head.rstrip() + "\n"]
    for x, y in pos:
        out.append(f"[[vessels]]\neta0 = [{x:.4f}, {y:.4f}, 0.0, 0.0, 0.0, 0.0]\n")
    edges = [(i + 1, (i + 1) % n + 1) for i in range(n)]
    out.append("\n[graph]\nedges = [" + ", ".join(f"[{i}, {j}]" for i, j in edges) + "]\n")
    out.append("b = [" + ", ".join("1.0" for _ in range(n)) + "]\n\n")
    for i, j in edges:
        (xi, yi), (xj, yj) = pos[i - 1], pos[j - 1]
        out.append(f"[[formation.delta]]\ni = {i}\nj = {j}\nd = [{xi - xj:.6f}, {yi - yj:.6f}, 0.0]\n")
    out.append("\n" + tail)
    return "".join(out)


def role_of(cmdline: list[str]) -> str:
    if "fleet.router" in cmdline:
        return "router"
    role = cmdline[cmdline.index("fleet.cli") + 1]
    return role + cmdline[cmdline.index("--id") + 1] if role == "agent" else role


def run_one(n: int, t_end: float, rate: float, tmp: Path, speed: float = 1.5) -> dict:
    scen = tmp / f"ring{n}.toml"
    scen.write_text(ring_scenario(n, t_end, rate, speed))
    args = [str(scen), "--mode", "realtime", "--control-rate", f"{rate:g}", "--t-end", f"{t_end:g}", "--json",
            "--start-timeout", "240"]
    fr = FleetRun(args, tmp / f"n{n}", tag=f"bench-rt{n}")
    t_start = time.monotonic()
    try:
        fr.start()
        fr.wait_ready(timeout=300)
        t_ready = time.monotonic()
        procs = {p.pid: p for p in fr.nodes()}
        names = {}
        for pid, p in procs.items():
            try:
                names[pid] = role_of(p.cmdline())
            except (psutil.NoSuchProcess, ValueError, IndexError):
                names[pid] = "?"
        first: dict[int, float] = {}
        last: dict[int, float] = {}
        t_first = t_last = None
        while fr.proc.poll() is None:
            now = time.monotonic()
            snap = {}
            for pid, p in procs.items():
                try:
                    ct = p.cpu_times()
                    snap[pid] = ct.user + ct.system
                except psutil.NoSuchProcess:
                    pass
            if now - t_ready >= 1.0 and t_first is None:
                first, t_first = snap, now
            elif t_first is not None and len(snap) == len(procs):
                last, t_last = snap, now
            try:
                fr.proc.wait(timeout=0.1)
            except Exception:  # noqa: BLE001 - TimeoutExpired
                pass
        rc = fr.wait(timeout=300)
    finally:
        fr.cleanup()
    if rc != 0:
        raise RuntimeError(f"N={n}: fleet run failed ({rc}):\n{fr.diagnostics()}")
    rep = fr.json()
    dt = (t_last - t_first) if (t_first is not None and t_last is not None) else float("nan")
    cpu = {names[pid]: 100.0 * (last[pid] - first[pid]) / dt for pid in last if pid in first}
    return {"n": n, "report": rep, "cpu": cpu, "startup_s": t_ready - t_start, "window_s": dt}


class TelemetryWatch:
    """Newest Telemetry per agent (cumulative samples / missed / p99 jitter / p50 latency)."""

    def __init__(self, session, run_id: str) -> None:
        from fleet import keys, wire

        self.dec = wire.Decoder(wire.Telemetry)
        self.latest: dict[int, object] = {}
        self.lock = threading.Lock()
        self.sub = session.declare_subscriber(keys.all_vessels(run=run_id, leaf="telemetry"), self._on)

    def _on(self, sample) -> None:
        b = sample.payload.to_bytes()
        with self.lock:
            m = self.dec.decode(b)
            if m is not None:
                self.latest[m.vessel] = m

    def snapshot(self) -> dict[int, object]:
        with self.lock:
            return dict(self.latest)


def run_warm(n: int, t_end: float, rate: float, tmp: Path, speed: float = 1.5) -> dict:
    """The same nodes and command lines as `fleet run`, started by hand so that every agent has run
    its first control step (the 0.3-1 s numba warm-up) BEFORE the plant starts its clock: the
    steady-state load, without the start-up defect (see tests/test_emulator_realtime.py, cause A).
    Missed-state ratio over the plant's run from the agents' cumulative telemetry counters."""
    import numpy as np

    from fleet import keys, wire
    from helpers_proc import ProcGroup, free_port, new_run_id, node_argv, wait_until, zenoh_client

    d = tmp / f"warm{n}"
    d.mkdir(parents=True, exist_ok=True)
    scen = d / f"ring{n}.toml"
    scen.write_text(ring_scenario(n, t_end, rate, speed))
    rid = new_run_id(f"bench-warm{n}")
    ep = f"tcp/127.0.0.1:{free_port()}"
    extra = ["--time-mode", "realtime", "--control-rate", f"{rate:g}", "--t-end", f"{t_end:g}",
             "--start-timeout", "240"]
    g = ProcGroup(run_ids=[rid])
    names: dict[int, str] = {}
    try:
        rout = d / "router.out"
        router = g.start([sys.executable, "-m", "fleet.router", "--listen", ep, "--run", rid], log=d / "router.log",
                         stdout=rout)
        names[router.pid] = "router"
        wait_until(lambda: "router listening" in rout.read_text(), timeout=60, what="router")
        names[g.start(node_argv("netem", scen, run_id=rid, endpoint=ep, extra=extra), log=d / "netem.log").pid] = "netem"
        for i in range(1, n + 1):
            p = g.start(node_argv("agent", scen, run_id=rid, endpoint=ep, extra=[*extra, "--id", str(i)]),
                        log=d / f"agent{i}.log")
            names[p.pid] = f"agent{i}"
        with zenoh_client(ep) as s:
            tw = TelemetryWatch(s, rid)
            answered: set[int] = set()
            lock = threading.Lock()

            def on_tau(sample) -> None:
                try:
                    v = keys.parse_vessel(str(sample.key_expr))
                except ValueError:
                    return
                with lock:
                    answered.add(v)

            s.declare_subscriber(keys.all_vessels(run=rid, leaf="tau"), on_tau)
            pubs = {i: s.declare_publisher(keys.plant_state(run=rid, vessel=i)) for i in range(1, n + 1)}
            wait_until(lambda: all(p.matching_status.matching for p in pubs.values()), timeout=240,
                       what="every agent subscribed")
            from fleet.scenario import load_scenario

            eta0 = load_scenario(scen).eta0
            z6 = (0.0,) * 6
            t_w = time.monotonic()

            def warmed() -> bool:
                with lock:
                    todo = [i for i in pubs if i not in answered]
                for i in todo:  # one fake state (step 0, t 0) per agent that has not answered yet
                    e = tuple(float(x) for x in eta0[i - 1])
                    pubs[i].put(wire.encode(wire.VesselState(vessel=i, step=0, t=0.0, eta=e, nu=z6, eta_meas=e,
                                                             nu_meas=z6, wall=time.time())))
                return not todo

            wait_until(warmed, timeout=240, interval=0.25, what="every agent's first control step")
            warm_s = time.monotonic() - t_w
            procs = {pid: psutil.Process(pid) for pid in names}
            plant = g.start(node_argv("plant", scen, run_id=rid, endpoint=ep,
                                      extra=[*extra, "--result", str(d / "result.npz")]), log=d / "plant.log")
            names[plant.pid] = "plant"
            procs[plant.pid] = psutil.Process(plant.pid)
            t_plant = time.monotonic()
            first: dict[int, float] = {}
            last: dict[int, float] = {}
            t_first = t_last = None
            tel0 = None
            while plant.poll() is None:
                now = time.monotonic()
                snap = {}
                for pid, p in procs.items():
                    try:
                        ct = p.cpu_times()
                        snap[pid] = ct.user + ct.system
                    except psutil.NoSuchProcess:
                        pass
                if t_first is None and now - t_plant >= 1.5:
                    first, t_first, tel0 = snap, now, tw.snapshot()
                elif t_first is not None and len(snap) == len(procs):
                    last, t_last = snap, now
                try:
                    plant.wait(timeout=0.1)
                except Exception:  # noqa: BLE001 - TimeoutExpired
                    pass
            time.sleep(0.2)  # a last telemetry message (20 Hz)
            tel1 = tw.snapshot()
    finally:
        g.cleanup()
    if plant.returncode != 0:
        raise RuntimeError(f"N={n} (warm): plant failed ({plant.returncode}):\n{(d / 'plant.log').read_text()[-2000:]}")
    with np.load(d / "result.npz") as r:
        wall, diverged, steps = float(r["wall_s"]), bool(r["diverged"]), int(r["t"].shape[0])
    dt = (t_last - t_first) if (t_first is not None and t_last is not None) else float("nan")
    cpu = {names[pid]: 100.0 * (last[pid] - first[pid]) / dt for pid in last if pid in first}
    tel0 = tel0 or {}
    d_samples = sum(m.samples - (tel0[v].samples if v in tel0 else 0) for v, m in tel1.items())
    d_missed = sum(m.missed - (tel0[v].missed if v in tel0 else 0) for v, m in tel1.items())
    jit = [m.period_jitter_ms for m in tel1.values() if m.period_jitter_ms is not None]
    lat = [m.state_to_tau_ms for m in tel1.values() if m.state_to_tau_ms is not None]
    rep = {"sim_s": steps / rate, "wall_s": wall, "diverged": diverged,
           "period_jitter_p99_ms": max(jit) if jit else None,
           "state_to_tau_p50_ms": float(np.median(lat)) if lat else None,
           "missed_deadlines": d_missed, "missed_ratio": d_missed / (d_samples + d_missed) if d_samples + d_missed else None,
           "rms_consensus_error": None, "links": {}}
    return {"n": n, "report": rep, "cpu": cpu, "startup_s": warm_s, "window_s": dt}


def show(n: int, r: dict, la: float, how: str) -> None:
    rep, cpu = r["report"], r["cpu"]
    agents = sorted(v for k, v in cpu.items() if k.startswith("agent"))
    others = {k: v for k, v in cpu.items() if not k.startswith("agent")}
    jit, lat = rep.get("period_jitter_p99_ms"), rep.get("state_to_tau_p50_ms")
    missed, ratio = rep.get("missed_deadlines"), rep.get("missed_ratio")
    ok = (jit is not None and jit <= 2.0) and (ratio is not None and ratio < 0.01)
    what = "to ready" if how == "launcher" else "agents' warm-up before the plant"
    print(f"\nN = {n:2d} agents, {how} (load average before {la:.2f}; {r['startup_s']:.1f} s {what}; "
          f"{rep['sim_s']:.1f} s sim in {rep['wall_s']:.2f} s wall; diverged {rep['diverged']})")
    print(f"  period jitter p99 (worst agent) {jit if jit is None else round(jit, 3)} ms; "
          f"state->tau p50 {lat if lat is None else round(lat, 3)} ms; missed {missed} "
          f"({'n/a' if ratio is None else f'{100 * ratio:.2f} %'})"
          + ("" if rep.get("rms_consensus_error") is None else f"; rms |e| {rep['rms_consensus_error']:.4g}")
          + (f"   [target for 16: p99 <= 2 ms, < 1 % missed: {'met' if ok else 'MISSED'}]" if n == 16 else ""))
    print(f"  CPU % of one core over {r['window_s']:.1f} s: total {sum(cpu.values()):.0f} % "
          f"(of {100 * os.cpu_count()} %); " + ", ".join(f"{k} {v:.0f}" for k, v in sorted(others.items()))
          + (f"; agents mean {sum(agents) / len(agents):.1f}, min {agents[0]:.1f}, max {agents[-1]:.1f}"
             if agents else ""))
    links = rep.get("links", {})
    if links:
        print(f"  links {len(links)}: sent {sum(s['sent'] for s in links.values())}, delivered "
              f"{sum(s['delivered'] for s in links.values())}, dropped {sum(s['dropped'] for s in links.values())}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--agents", type=int, nargs="+", default=[4, 16, 32])
    ap.add_argument("--t-end", type=float, default=10.0)
    ap.add_argument("--rate", type=float, default=100.0)
    ap.add_argument("--speed", type=float, default=1.5, help="reference speed along x, m/s (0: station keeping)")
    ap.add_argument("--how", nargs="+", default=["launcher", "warm"], choices=["launcher", "warm"],
                    help="launcher: `fleet run` as is; warm: nodes by hand, agents warmed up before the plant")
    args = ap.parse_args()
    t0 = time.monotonic()
    tmp = Path(tempfile.mkdtemp(prefix="bench-realtime-"))
    print(f"realtime benchmark at {args.rate:g} Hz, {args.t_end:g} s per run, reference {args.speed:g} m/s, python {sys.version.split()[0]}, "
          f"{os.cpu_count()} cpus")
    for how in args.how:
        for n in args.agents:
            la = os.getloadavg()[0]
            try:
                fn = run_one if how == "launcher" else run_warm
                r = fn(n, args.t_end, args.rate, tmp, args.speed)
            except Exception as exc:  # noqa: BLE001 - report and go on with the next size
                print(f"\nN = {n:2d} agents, {how}: FAILED: {exc}")
                continue
            show(n, r, la, how)
    print(f"\ntotal {time.monotonic() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
