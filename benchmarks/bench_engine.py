"""Engine benchmark: wall time and real-time factor of the single-process engine.

  .venv/bin/python benchmarks/bench_engine.py [--quick]

1. The paper's nominal 20 s run at 1 kHz control (plant RK4 at 1 kHz) for blc, lc, lsmc
   (target: >= 20x real time, <= 1 s each).
2. Scaling: N = 4, 16, 64 vessels on a ring graph, b_i = 1, a ring formation (10 m between
   neighbours, slot references), record_theta=False.
3. Baseline measured in the same run: one plain-numpy (not compiled) vectorised RK4 step of the same
   6-DOF model for 4 vessels (ms per step), against the engine's whole closed-loop step for 4 vessels
   (target >= 50x), and the per-vessel-step cost at N = 64 against N = 4 (target <= 1.2x).
4. Links: the paper's 20 s run with ideal links against the same run with a link model and a stale
   policy (`fleet sim --netem` semantics: a LinkBus in sim time), compiled and on the per-sample
   Python reference path (`simulate(..., compiled=False)`); median of 3 CPU times, ratio to ideal
   (target <= 1.2x).
5. The link kernel alone: ns per send for a few specs, and the cost of one call; then where the
   faulted paper run's extra time goes: the links' set-up (`LinkBus` + `LinkPlan`), their sends,
   the deliveries and the statistics (median of 30, CPU ms).

Everything runs after a warm-up (numba compile or cache load). Total runtime well under 2 minutes.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from fleet.run.engine import simulate  # noqa: E402
from fleet.run.metrics import metrics_of  # noqa: E402
from fleet.run.scenario import configure, load_scenario, parse_scenario  # noqa: E402
from plant.integrate import rk4_hold  # noqa: E402
from plant.params import PAPER_VESSEL, FleetPlantArrays  # noqa: E402


def ring_scenario(n: int, *, spacing: float = 10.0, seed: int = 0) -> str:
    """TOML text: n vessels on a ring graph (b_i = 1), a regular n-gon formation with `spacing` m edges."""
    radius = spacing / (2 * math.sin(math.pi / n))
    ang = 2 * math.pi * np.arange(n) / n
    pos = np.stack([radius * np.cos(ang), radius * np.sin(ang), np.zeros(n)], axis=1)
    rng = np.random.default_rng(seed)
    lines = [f'name = "ring{n}"', "seed = 1", "t_end = 20.0", 'reference = "slots"', ""]
    for i in range(n):
        eta0 = list(pos[i] - pos.mean(axis=0) + rng.uniform(-1, 1, 3)) + [0.3, 0.0, 0.2]
        lines += ["[[vessels]]", f"eta0 = [{', '.join(f'{x:.6f}' for x in eta0)}]"]
    edges = [[i + 1, (i + 1) % n + 1] for i in range(n)]
    lines += ["", "[graph]", f"edges = {edges}", f"b = [{', '.join(['1.0'] * n)}]", ""]
    for i, j in edges:
        d = pos[i - 1] - pos[j - 1]
        lines += ["[[formation.delta]]", f"i = {i}", f"j = {j}", f"d = [{d[0]:.12f}, {d[1]:.12f}, {d[2]:.12f}]"]
    lines += ["", "[trajectory]", 'kind = "paper"']
    return "\n".join(lines) + "\n"


# --- plain numpy RK4 of the same model (the baseline) ---------------------------------------------


def _xdot_numpy(x: np.ndarray, tau: np.ndarray, m: np.ndarray, d: np.ndarray) -> np.ndarray:
    """x (N x 12) = [eta, nu] -> x_dot, vectorised over vessels (no restoring, current, disturbance)."""
    phi, th, psi = x[:, 3], x[:, 4], x[:, 5]
    u, v, w, p, q, r = (x[:, 6 + k] for k in range(6))
    cf, sf, ct, st, cp, sp = np.cos(phi), np.sin(phi), np.cos(th), np.sin(th), np.cos(psi), np.sin(psi)
    out = np.empty_like(x)
    out[:, 0] = cp * ct * u + (-sp * cf + cp * st * sf) * v + (sp * sf + cp * cf * st) * w
    out[:, 1] = sp * ct * u + (cp * cf + sf * st * sp) * v + (-cp * sf + st * sp * cf) * w
    out[:, 2] = -st * u + ct * sf * v + ct * cf * w
    out[:, 3] = p + sf * st / ct * q + cf * st / ct * r
    out[:, 4] = cf * q - sf * r
    out[:, 5] = sf / ct * q + cf / ct * r
    m11, m22, m33, m44, m55, m66 = (m[:, k] for k in range(6))
    c = np.stack([
        m33 * w * q - m22 * v * r, -m33 * w * p + m11 * u * r, m22 * v * p - m11 * u * q,
        (m33 - m22) * v * w + (m66 - m55) * q * r, (m11 - m33) * u * w + (m44 - m66) * p * r,
        (m22 - m11) * u * v + (m55 - m44) * p * q,
    ], axis=1)
    out[:, 6:] = (tau - c - d * x[:, 6:]) / m
    return out


def rk4_numpy(x: np.ndarray, tau: np.ndarray, h: float, m: np.ndarray, d: np.ndarray) -> np.ndarray:
    k1 = _xdot_numpy(x, tau, m, d)
    k2 = _xdot_numpy(x + 0.5 * h * k1, tau, m, d)
    k3 = _xdot_numpy(x + 0.5 * h * k2, tau, m, d)
    k4 = _xdot_numpy(x + h * k3, tau, m, d)
    return x + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)


def numpy_baseline(n: int = 4, steps: int = 3000) -> tuple[float, float]:
    """(wall, cpu) ms per plain-numpy RK4 step for n vessels (checked against the compiled integrator)."""
    rng = np.random.default_rng(0)
    p = FleetPlantArrays.from_params([PAPER_VESSEL] * n)
    x = np.hstack([rng.normal(size=(n, 3)), rng.uniform(-0.4, 0.4, (n, 3)), rng.normal(size=(n, 6))])
    tau = rng.normal(size=(n, 6)) * 100
    dist = np.zeros(19)
    dist[18] = 1.0
    ref = rk4_hold(0.0, x, tau, 1e-3, 1, p.m_diag, p.d_diag, p.restoring, dist, np.zeros(3))
    mine = rk4_numpy(x, tau, 1e-3, p.m_diag, p.d_diag)
    assert np.allclose(mine, ref, rtol=1e-12, atol=1e-12), "numpy baseline disagrees with plant.integrate"
    y = x
    for _ in range(200):  # warm-up
        y = rk4_numpy(y, tau, 1e-3, p.m_diag, p.d_diag)
    t0, c0 = time.perf_counter(), time.process_time()
    y = x
    for _ in range(steps):
        y = rk4_numpy(y, tau, 1e-3, p.m_diag, p.d_diag)
    return (time.perf_counter() - t0) / steps * 1e3, (time.process_time() - c0) / steps * 1e3


def timed(run, *, record_theta: bool = True, repeat: int = 1, links=None, stale=None, compiled: bool = True):
    """(result with the best wall time, its CPU seconds): CPU time is robust to other load on the cores.

    links: a callable making a fresh link model per repeat (None: ideal links)."""
    best, best_cpu = None, None
    for _ in range(repeat):
        c0 = time.process_time()
        res = simulate(run, record_theta=record_theta, links=None if links is None else links(), stale=stale,
                       compiled=compiled)
        cpu = time.process_time() - c0
        if best is None or res.wall_s < best.wall_s:
            best, best_cpu = res, cpu
    return best, best_cpu


LINK_CASES = (
    ("delay 50ms loss 10%", "hold"),
    ("delay 50ms loss 10%", "predict"),
    ("delay 30ms 10ms duplicate 5% loss gemodel 5% 20% reorder 10%", "drop"),
)


def links_section(sc, *, quick: bool) -> None:
    """Section 4 of the module docstring."""
    import statistics

    from agents.neighbours import StalePolicy
    from fleet.run.linkbus import LinkBus
    from netem.spec import parse_netem_spec

    t_end = 5.0 if quick else 20.0
    run = configure(sc, controller="blc", t_end=t_end)

    def bus(text):
        return lambda: LinkBus(spec=parse_netem_spec(text), n=run.n, adjacency=run.scenario.adjacency, seed=run.seed)

    pairs = 5

    print(f"\nlinks: paper, blc, {t_end:g} s at 1 kHz; CPU s; each case run in turn with ideal links, {pairs} "
          f"pairs: the median of the pairs' ratios (min-max) (target <= 1.2x)")
    ideal_all: list[float] = []
    for text, policy in LINK_CASES:
        stale = StalePolicy.from_table(policy=policy, timeout=0.5)
        ratios, cpus = [], []
        for _ in range(pairs):  # A B A B: the machine's drift hits both arms of a pair alike
            base = timed(run)[1]
            cpu = timed(run, links=bus(text), stale=stale)[1]
            ideal_all.append(base)
            cpus.append(cpu)
            ratios.append(cpu / base)
        print(f"{f'{text} / {policy}, compiled':<70} {statistics.median(cpus):7.3f} s   "
              f"{statistics.median(ratios):.2f}x ({min(ratios):.2f}-{max(ratios):.2f})")
    ideal = statistics.median(ideal_all)
    print(f"{'ideal links (median of every pair)':<70} {ideal:7.3f} s   1.00x")
    text, policy = LINK_CASES[0]
    stale = StalePolicy.from_table(policy=policy, timeout=0.5)
    ref = statistics.median(timed(configure(sc, controller="blc", t_end=min(t_end, 5.0)), links=bus(text), stale=stale,
                                  compiled=False)[1] for _ in range(1 if quick else 2)) * t_end / min(t_end, 5.0)
    print(f"{f'{text} / {policy}, per-sample Python reference path':<70} {ref:7.3f} s   {ref / ideal:.2f}x "
          f"(timed over {min(t_end, 5.0):g} s, scaled)")


def kernel_section(*, sends: int = 200_000) -> None:
    """Section 5: the compiled link kernel alone (`netem.kernel.LinkKernel.run`), ns per send over one
    call of `sends` sends (best of 5), and the cost of one call of a single send (median of 100)."""
    import statistics

    from netem.kernel import LinkKernel
    from netem.spec import parse_netem_spec

    print(f"\nlink kernel (`netem.kernel.LinkKernel.run`): ns per send ({sends} sends in one call, best of 5); "
          "one call of one send (median of 100)")
    out = {name: np.empty(sends) for name in ("a0", "a1")}
    flags, state = np.zeros(sends, np.int8), np.zeros(sends, np.int8)
    for text in ("", "delay 50ms", "delay 50ms loss 10%", LINK_CASES[2][0]):
        spec = parse_netem_spec(text).for_link(src=1, dst=2)
        LinkKernel(spec, seed=1).run(k0=0, k1=2, h=1e-3, arr0=out["a0"], arr1=out["a1"], flags=flags, loss_state=state)
        best, ones = math.inf, []
        for _ in range(5):
            kern = LinkKernel(spec, seed=1)
            t0 = time.perf_counter()
            kern.run(k0=0, k1=sends, h=1e-3, arr0=out["a0"], arr1=out["a1"], flags=flags, loss_state=state)
            best = min(best, time.perf_counter() - t0)
        kern = LinkKernel(spec, seed=1)
        for k in range(100):
            t0 = time.perf_counter()
            kern.run(k0=k, k1=k + 1, h=1e-3, arr0=out["a0"], arr1=out["a1"], flags=flags, loss_state=state)
            ones.append(time.perf_counter() - t0)
        print(f"{repr(text) if text else 'ideal':<70} {best / sends * 1e9:7.1f} ns/send   one call "
              f"{statistics.median(ones) * 1e6:5.1f} us")


def plan_section(sc, *, repeat: int = 30) -> None:
    """Section 5, second part: the parts of a `delay 50ms loss 10%` paper run that ideal links do not have."""
    import statistics

    from fleet.run.linkbus import LinkBus
    from fleet.run.linkplan import _deliveries, compile_links
    from netem.spec import parse_netem_spec

    run = configure(sc, controller="blc", t_end=20.0)
    spec = parse_netem_spec(LINK_CASES[0][0])
    parts: dict[str, list[float]] = {"set-up (LinkBus + LinkPlan)": [], "sends": [], "deliveries": [], "statistics": []}
    for _ in range(repeat + 1):  # (the first: warm-up)
        c0 = time.process_time()
        plan = compile_links(LinkBus(spec=spec, n=run.n, adjacency=sc.adjacency, seed=run.seed), steps=run.steps, h=run.h)
        c1 = time.process_time()
        for m, kern in enumerate(plan.kernels):
            kern.run(k0=0, k1=run.steps, h=run.h, arr0=plan.arr0[m], arr1=plan.arr1[m], flags=plan.flags[m],
                     loss_state=plan.loss_state[m])
        c2 = time.process_time()
        _deliveries(plan.arr0, plan.arr1, plan._carry, plan.newest, 0, run.steps, run.h)
        c3 = time.process_time()
        plan.stats(last=run.steps - 1)
        c4 = time.process_time()
        for key, v in zip(parts, (c1 - c0, c2 - c1, c3 - c2, c4 - c3)):
            parts[key].append(v)
    print(f"\nthe paper run's {len(plan.kernels)} links, {LINK_CASES[0][0]!r}, {run.steps} samples: CPU ms (median of {repeat})")
    for key, v in parts.items():
        print(f"{key:<70} {statistics.median(v[1:]) * 1e3:7.2f} ms")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="shorter scaling runs")
    args = ap.parse_args(argv)
    t_start = time.perf_counter()
    sc = load_scenario(REPO / "scenarios" / "paper.toml")

    # warm-up: compile or load every compiled function the engine uses
    for law in ("blc", "lc", "lsmc"):
        simulate(configure(sc, controller=law, t_end=0.05))
    rings = {n: parse_scenario(ring_scenario(n), source=f"<ring{n}>") for n in (4, 16, 64)}
    simulate(configure(rings[4], t_end=0.05), record_theta=False)

    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"{os.cpu_count()} cores, load average {load:.2f} (wall-clock numbers suffer when it exceeds the cores)")
    print("\npaper nominal case, 20 s, control 1 kHz, plant RK4 1 kHz (best of 3; RTF = simulated / wall s)")
    print(f"{'controller':<10} {'wall s':>8} {'cpu s':>7} {'RTF':>7} {'RTF cpu':>8} {'us/step':>8} {'conv s':>7}  target >= 20x, <= 1 s")
    for law in ("blc", "lc", "lsmc"):
        run = configure(sc, controller=law)
        res, cpu = timed(run, repeat=3)
        m = metrics_of(res, run)
        if res.diverged:
            ok = "DIVERGED"
        elif m["rtf"] >= 20 and res.wall_s <= 1.0:
            ok = "ok"
        elif run.t_end / cpu >= 20 and cpu <= 1.0:
            ok = "missed on wall (cpu ok: other load)"
        else:
            ok = "MISSED"
        conv = "never" if m["convergence_time"] is None else f"{m['convergence_time']:.2f}"
        print(f"{law:<10} {res.wall_s:8.3f} {cpu:7.3f} {m['rtf']:7.1f} {run.t_end / cpu:8.1f} "
              f"{res.wall_s / res.steps * 1e6:8.1f} {conv:>7}  {ok}")

    print("\nscaling: ring graph, b_i = 1, ring formation (slots), blc, record_theta=False (best of 3)")
    print(f"{'N':>4} {'sim s':>6} {'wall s':>8} {'RTF':>7} {'RTF cpu':>8} {'us/step':>8} {'us/vessel-step':>15} {'diverged':>9}")
    per_step_4 = None
    per_vessel: dict[int, float] = {}
    durations = {4: 20.0, 16: 10.0, 64: 2.0} if not args.quick else {4: 5.0, 16: 2.0, 64: 0.5}
    for n, t_end in durations.items():
        run = configure(rings[n], controller="blc", t_end=t_end)
        res, cpu = timed(run, record_theta=False, repeat=3)  # (best of 3 for every N: one 0.1 s run is noise)
        us = res.wall_s / res.steps * 1e6
        if n == 4:
            per_step_4 = (us / 1e3, cpu / res.steps * 1e3)
        print(f"{n:>4} {t_end:6.1f} {res.wall_s:8.3f} {t_end / res.wall_s:7.1f} {t_end / cpu:8.1f} {us:8.1f} "
              f"{us / n:15.2f} {str(res.diverged):>9}")
        per_vessel[n] = cpu / res.steps / n
    print(f"per-vessel-step CPU cost N = 64 / N = 4: {per_vessel[64] / per_vessel[4]:.2f}x  (target <= 1.2x)")

    links_section(sc, quick=args.quick)
    kernel_section()
    plan_section(sc)

    base_wall, base_cpu = numpy_baseline(4)
    eng_wall, eng_cpu = per_step_4
    print("\nbaseline: plain numpy (not compiled) vectorised RK4 step, same 6-DOF model, 4 vessels")
    print(f"{'':30} {'wall ms':>9} {'cpu ms':>9}")
    print(f"{'numpy RK4 plant step':30} {base_wall:9.4f} {base_cpu:9.4f}   (plant only; RTF at 1 kHz {1.0 / base_cpu:.1f} cpu)")
    print(f"{'engine closed-loop step':30} {eng_wall:9.4f} {eng_cpu:9.4f}   (4 agents' control + plant)")
    print(f"{'ratio numpy / engine':30} {base_wall / eng_wall:8.1f}x {base_cpu / eng_cpu:8.1f}x   (target >= 50x)")
    print(f"\ntotal benchmark time {time.perf_counter() - t_start:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
