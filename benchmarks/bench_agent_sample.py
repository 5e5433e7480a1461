"""One agent's control sample, as the agent process computes it: the three steps it took before
(`NeighbourTable.view`, `reference_all_into`, the batch `controller_step`, with the measurement
turned into arrays) against the one compiled call that replaced them (`agent_sample_into`).

    .venv/bin/python benchmarks/bench_agent_sample.py [--samples 300] [--gap-ms 10]

Two figures per path, same process, the paths in turn:
- hot: the median of many calls back to back (what a micro-benchmark shows);
- cold: the median of --samples calls, each after a --gap-ms sleep (an agent at 100 Hz wakes every
  10 ms, and on a busy machine its caches are cold by then: this is what a realtime agent pays).
Printed: microseconds per sample and the ratio new / old. No zenoh, no processes.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from agents.controllers import controller_step  # noqa: E402
from agents.neighbours import POLICY_CODE, AgentPolicy, NeighbourTable  # noqa: E402
from agents.sample import SampleBuffers, agent_sample_into  # noqa: E402
from fleet.foundation.reference import pack  # noqa: E402
from fleet.run.closedloop import reference_all_into  # noqa: E402
from fleet.run.scenario import configure, parse_scenario  # noqa: E402


def paths(me: int = 1):
    """(old, new): callables computing vessel me's sample at t = 0.05 s of the paper scenario."""
    run = configure(parse_scenario((ROOT / "scenarios" / "paper.toml").read_text()))
    sc = run.scenario
    n, h = sc.n, run.h
    traj = pack(sc.trajectory)
    table = NeighbourTable(n=n, me=me)
    for j in range(n):
        if j != me:
            table.update(src=j, t_sent=0.05, eta=sc.eta0[j], nu=sc.nu0[j])
    policy = AgentPolicy("hold")
    base_w = sc.adjacency[me].copy()
    gains, delta, offsets = run.gains[me : me + 1], sc.delta[me : me + 1], run.offsets[me : me + 1]
    b = sc.b[me : me + 1].astype(float)
    eta_meas, nu_meas = tuple(sc.eta0[me].tolist()), tuple(sc.nu0[me].tolist())  # as a decoded message has them
    old_state = [run.state0[me : me + 1].copy()]
    ref = np.empty((1, 3, 6))

    def old() -> None:
        eta, nu = np.asarray(eta_meas)[None], np.asarray(nu_meas)[None]
        reference_all_into(traj, offsets, 0.05, ref)
        ke, kn, w = table.view(t=0.05, base_weights=base_w, policy=policy)
        old_state[0], _, _ = controller_step(old_state[0], gains, eta, nu, ke[None], kn[None], w[None], delta, b, ref, h)

    state = run.state0[me].copy()
    buf = SampleBuffers(n=n)
    kind, bi = POLICY_CODE[policy.kind], float(b[0])

    def new() -> None:
        m = buf.meas
        m[:6] = eta_meas
        m[6:] = nu_meas
        agent_sample_into(state, gains[0], m, table.eta, table.nu, table.t_sent, base_w, kind, policy.timeout,
                          delta[0], bi, traj, offsets[0], 0.05, h, buf.ke, buf.kn, buf.w, buf.ref, buf.tau, buf.diag,
                          buf.work)

    return old, new


def hot_us(f, *, calls: int = 3000) -> float:
    runs = []
    for _ in range(5):
        t0 = time.perf_counter()
        for _ in range(calls):
            f()
        runs.append((time.perf_counter() - t0) / calls * 1e6)
    return statistics.median(runs)


def cold_us(f, *, samples: int, gap_s: float) -> float:
    out = []
    for _ in range(samples):
        time.sleep(gap_s)
        t0 = time.perf_counter()
        f()
        out.append((time.perf_counter() - t0) * 1e6)
    return statistics.median(out)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=300, help="cold calls per path")
    ap.add_argument("--gap-ms", type=float, default=10.0, help="sleep before each cold call, ms (100 Hz: 10)")
    args = ap.parse_args()
    old, new = paths()
    old(), new()  # numba's cache loaded
    hot = {"old": hot_us(old), "new": hot_us(new)}
    cold = {"old": [], "new": []}
    for _ in range(3):  # in turn, so that a drift of the machine hits both
        for name, f in (("old", old), ("new", new)):
            cold[name].append(cold_us(f, samples=args.samples // 3, gap_s=args.gap_ms / 1e3))
    cold_m = {k: statistics.median(v) for k, v in cold.items()}
    print("one agent's control sample (paper scenario, vessel 2), us per sample")
    print(f"{'path':44s} {'hot':>8s} {'cold':>8s}")
    print(f"{'view + reference + controller_step (before)':44s} {hot['old']:8.1f} {cold_m['old']:8.1f}")
    print(f"{'agent_sample_into (one compiled call)':44s} {hot['new']:8.1f} {cold_m['new']:8.1f}")
    print(f"{'ratio new / old':44s} {hot['new'] / hot['old']:8.2f} {cold_m['new'] / cold_m['old']:8.2f}")
    print(f"(cold: each call after a {args.gap_ms:g} ms sleep, median of {3 * (args.samples // 3)} per path)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
