"""What a 100 Hz node pays for sleeping between its steps: the same work timed back to back and
once per period.

    .venv/bin/python benchmarks/bench_wake.py [--periods 0 1 10] [--calls 300]

Two pieces of work, each run ``--calls`` times with a sleep of each period (ms) before every call
(0: back to back), timed by the thread's CPU clock (``time.thread_time``) and by the wall clock:
- ``spin``: a pure-Python loop of 2000 additions, timed twice in a row after each sleep (the
  second run has its code and data warm: what it loses is the core's speed, not its caches);
- ``agent control``: one realtime agent's control sample (`agents.node.AgentNode._control`: the
  reference, the neighbour view, the compiled controller step, the encoded tau put, the telemetry
  at its rate) on the paper's scenario, with no subscriber on its keys (a zenoh router session of
  its own on 127.0.0.1, nothing connects to it).
Printed per period: the median of each, and its ratio to the back-to-back median of the same run.
A realtime agent at 100 Hz sleeps ~10 ms between samples, so the ratio at 10 ms is what its step
costs against what a lockstep step of the same code costs.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def spin(n: int = 2000) -> int:
    x = 0
    for i in range(n):
        x += i
    return x


def timed(work, *, period_s: float, calls: int) -> tuple[float, float]:
    """(median thread-CPU s, median wall s) of ``work()`` called ``calls`` times, ``period_s`` of sleep before each."""
    cpu, wall = [], []
    for _ in range(calls):
        if period_s > 0:
            time.sleep(period_s)
        c0, w0 = time.thread_time(), time.perf_counter()
        work()
        cpu.append(time.thread_time() - c0)
        wall.append(time.perf_counter() - w0)
    return statistics.median(cpu), statistics.median(wall)


def agent_control():
    """A callable running one control sample of agent 2 of the paper's scenario (realtime, hub), and
    the session to close."""
    import agents.node as an
    from fleet.run.nodeoptions import NodeOptions
    from fleet.run.runspec import run_spec_from_args
    from fleet.transport import wire
    from fleet.transport.nodeutil import StopFlag
    from fleet.transport.session import make_config, open_session

    p = an.node_parser("bench", "one agent")
    p.add_argument("--id", type=int)
    p.add_argument("--hub", action="store_true")
    args = p.parse_args(["--id", "2", str(ROOT / "scenarios" / "paper.toml"), "--time-mode", "realtime", "--hub",
                         "--run", "bench-wake"])
    run = run_spec_from_args(args)
    cm = open_session(make_config(mode="router", listen=["tcp/127.0.0.1:0"]))
    session = cm.__enter__()
    node = an.AgentNode(session, run, NodeOptions.from_args(args), StopFlag(install=False))  # (Ctrl-C stays Python's)
    node.warm_up()
    st = wire.VesselState(vessel=2, step=5, t=0.05, eta=(0.0,) * 6, nu=(0.0,) * 6,
                          eta_meas=tuple(run.scenario.eta0[1].tolist()), nu_meas=tuple(run.scenario.nu0[1].tolist()),
                          wall=time.time())
    return (lambda: node._control(st)), cm


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--periods", type=float, nargs="+", default=[0.0, 1.0, 10.0], help="sleeps before each call, ms")
    ap.add_argument("--calls", type=int, default=300)
    a = ap.parse_args(argv)
    control, cm = agent_control()
    try:
        rows = []
        for period in a.periods:
            pair = []  # spin's first and second run after each sleep

            def two_spins() -> None:
                c0 = time.thread_time()
                spin()
                c1 = time.thread_time()
                spin()
                pair.append((c1 - c0, time.thread_time() - c1))

            timed(two_spins, period_s=period / 1e3, calls=a.calls)
            first = statistics.median(x for x, _ in pair)
            second = statistics.median(y for _, y in pair)
            ctl_cpu, ctl_wall = timed(control, period_s=period / 1e3, calls=a.calls)
            rows.append((period, first, second, ctl_cpu, ctl_wall))
        base = rows[0]
        print(f"median of {a.calls} calls per period; ratios against the first period ({base[0]:g} ms)")
        print(f"{'sleep ms':>8} {'spin 1st us':>12} {'spin 2nd us':>12} {'control CPU us':>15} {'control wall us':>16}"
              f" {'control ratio':>14}")
        for period, first, second, ctl_cpu, ctl_wall in rows:
            print(f"{period:8g} {first * 1e6:12.1f} {second * 1e6:12.1f} {ctl_cpu * 1e6:15.1f} {ctl_wall * 1e6:16.1f}"
                  f" {ctl_cpu / base[3]:13.1f}x")
    finally:
        cm.__exit__(None, None, None)
    return 0


if __name__ == "__main__":
    sys.exit(main())
