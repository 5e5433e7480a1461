"""Across hosts vs one host: lockstep real-time factor, hop latency and CPU per message, same run.

    sudo .venv/bin/python benchmarks/bench_hosts.py [--steps 1500] [--rate 100] [--repeat 1]

Three topologies of the paper's 4 vessels (`fleet run`, lockstep), each measured in this run:
- loopback       every node on 127.0.0.1 of this machine (the baseline);
- hosts, one router    4 network namespaces on veth pairs and a bridge (tests/helpers_netns.py):
                 a = router, b = plant + netem, c = agents 1-2, d = agents 3-4; every node a client of a's router;
- hosts, router per host   the same, plus a router on b, c and d (on their 127.0.0.1) linked to a's.
Figures, from the steady part of each run (between sim step 100 and the last 50 steps, read from the
plant's clock messages through our own client; CPU of every node process with psutil):
- RTF = sim time / wall time, and wall ms per step;
- CPU ms per step (all node processes) and per message (/ 16: a step moves 4 states, 4 poses, 4
  bundles, 4 taus; telemetry and clock add 1 message per step);
- hop latency: the measured wall one-way delay plant -> agent (one leg: client -> router(s) -> client,
  `state_delays_ms` p50/p99 of `fleet run --json`, medians over the agents), and agent -> agent
  (`link_delays_ms`: pose -> netem -> bundle, two legs plus the netem barrier wait).
Ratios are against the loopback run of the same invocation. Needs root (namespaces).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import threading
import time
from pathlib import Path

import psutil

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

from helpers_netns import NetnsHosts, netns_unavailable  # noqa: E402
from helpers_proc import PAPER, FleetRun, wait_until, zenoh_client  # noqa: E402

LAYOUT = {"a": ["router"], "b": ["plant", "netem"], "c": ["agent:1", "agent:2"], "d": ["agent:3", "agent:4"]}
MSGS_PER_STEP = 16


class Clock:
    def __init__(self, session, run_id: str) -> None:
        from fleet.transport import keys, wire

        self.dec = wire.Decoder(wire.Clock)
        self.step = -1
        self.lock = threading.Lock()
        self.sub = session.declare_subscriber(keys.clock(run=run_id), self._on)

    def _on(self, sample) -> None:
        b = sample.payload.to_bytes()
        with self.lock:
            m = self.dec.decode(b)
            if m is not None:
                self.step = max(self.step, m.step)


def _cpu(procs: list[psutil.Process]) -> float:
    total = 0.0
    for p in procs:
        try:
            t = p.cpu_times()
            total += t.user + t.system
        except psutil.NoSuchProcess:
            pass
    return total


def one(name: str, args: list[str], tmp: Path, *, steps: int, rate: float, monitor: str | None) -> dict:
    fr = FleetRun([str(PAPER), "--t-end", str(steps / rate), "--control-rate", str(rate), "--seed", "7", "--json",
                   *args], tmp, tag="bh-" + "".join(ch for ch in name if ch.isalnum()))
    try:
        fr.start()
        fr.wait_ready(timeout=180)
        ep = monitor or fr.endpoint
        if ep == "socket":
            ep = f"unixsock-stream/{fr.logdir() / 'router.sock'}"
        procs = fr.nodes()
        with zenoh_client(ep) as s:
            c = Clock(s, fr.run_id)
            k0 = 100
            wait_until(lambda: c.step >= k0, timeout=120, interval=0.002, what="step 100")
            k_a, t_a, cpu_a = c.step, time.perf_counter(), _cpu(procs)
            k_end = steps - 50
            wait_until(lambda: c.step >= k_end, timeout=600, interval=0.002, what="the last steps")
            k_b, t_b, cpu_b = c.step, time.perf_counter(), _cpu(procs)
        rc = fr.wait(timeout=600)
    finally:
        fr.cleanup()
    if rc != 0:
        raise SystemExit(f"{name}: fleet run failed ({rc})\n{fr.diagnostics()}")
    rep = fr.json()
    n = k_b - k_a
    wall_step = (t_b - t_a) / n
    cpu_step = (cpu_b - cpu_a) / n
    st = rep["state_delays_ms"].values()
    ln = rep["link_delays_ms"].values()
    return {"name": name, "processes": rep["processes"], "rtf": (1.0 / rate) / wall_step, "wall_ms": 1e3 * wall_step,
            "cpu_ms": 1e3 * cpu_step, "cpu_us_msg": 1e6 * cpu_step / MSGS_PER_STEP,
            "hop_p50": statistics.median(d["p50"] for d in st), "hop_p99": statistics.median(d["p99"] for d in st),
            "link_p50": statistics.median(d["p50"] for d in ln), "link_p99": statistics.median(d["p99"] for d in ln),
            "rtf_json": rep["rtf"]}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--steps", type=int, default=1500)
    ap.add_argument("--rate", type=float, default=100.0)
    ap.add_argument("--repeat", type=int, default=1, help="runs per topology (interleaved); the median is shown")
    args = ap.parse_args()
    why = netns_unavailable()
    if why:
        print(f"bench_hosts: {why}", file=sys.stderr)
        return 2
    import tempfile

    tmp = Path(tempfile.mkdtemp(prefix="bench-hosts-"))
    res: dict[str, list[dict]] = {}
    with NetnsHosts(["a", "b", "c", "d"], tag="b") as nh:
        files = {}
        for routers in ("one", "per-host"):
            f = tmp / f"hosts-{routers}.toml"
            f.write_text(nh.hosts_toml(LAYOUT, routers=routers))
            files[routers] = f
        plan = [("loopback", [], None), ("hosts, one router", ["--hosts", str(files["one"])], "socket"),
                ("hosts, router per host", ["--hosts", str(files["per-host"])], "socket")]
        for r in range(args.repeat):
            for name, extra, mon in plan:
                out = one(name, extra, tmp / f"{r}", steps=args.steps, rate=args.rate, monitor=mon)
                res.setdefault(name, []).append(out)
                print(f"  run {r + 1}: {name}: rtf {out['rtf']:.2f}", flush=True)
    base = None
    print(f"\nlockstep, paper's 4 vessels, {args.rate:g} Hz, {args.steps} steps (steady part), median of "
          f"{args.repeat}; load average {psutil.getloadavg()[0]:.2f}")
    print(f"{'topology':<24} {'procs':>5} {'RTF':>6} {'x base':>7} {'ms/step':>8} {'CPU ms/step':>12} "
          f"{'CPU us/msg':>11} {'hop p50/p99 ms':>15} {'link p50/p99 ms':>16}")
    for name, _, _ in plan:
        rs = res[name]
        m = {k: statistics.median(r[k] for r in rs) for k in rs[0] if k != "name"}
        if base is None:
            base = m
        print(f"{name:<24} {int(m['processes']):>5} {m['rtf']:>6.2f} {m['rtf'] / base['rtf']:>7.2f} "
              f"{m['wall_ms']:>8.2f} {m['cpu_ms']:>12.2f} {m['cpu_us_msg']:>11.0f} "
              f"{m['hop_p50']:>7.2f}/{m['hop_p99']:<7.2f} {m['link_p50']:>8.2f}/{m['link_p99']:<7.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
