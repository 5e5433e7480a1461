"""`fleet paper`: the paper's simulation section (figs 3-10, table 1) reproduced in one command.

  fleet paper --out DIR [--t-end S] [--reference shared|slots] [--jobs N] [--scenario FILE]

Runs the 3 cases (nominal, disturbance, noise) x 3 controllers (BLC, LC, LSMC) of
scenarios/paper.toml (the paper's gains, table 1) in the single-process engine and writes to DIR:

- metrics.json  {case: {controller: metrics}}: the `fleet sim --json` metrics plus extra keys
  (`EXTRA_KEYS`), among them the final relative parameter error |theta - theta*| / |theta*|;
- metrics.md    the same as Markdown tables, followed by the claims;
- claims.json / claims.md  the paper's claims, each checked against the numbers with a stated criterion;
- PNG figures (`FIGURES` below).

Everything is computed from the TRUE states (`fleet.run.metrics`), not from what the agents measured.
"""

from __future__ import annotations

import argparse
import json
import sys
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fleet.transport.options import positive_int, positive_seconds, seed_value
from fleet.run.scenario import CASES, CONTROLLERS

DEFAULT_SCENARIO = Path(__file__).resolve().parents[2] / "scenarios" / "paper.toml"

#: extra keys per run in metrics.json, besides fleet.run.metrics.METRIC_KEYS
EXTRA_KEYS = (
    "param_error_initial",  # |theta(0) - theta*| / |theta*|, mean over vessels
    "param_error_final",  # |theta(T) - theta*| / |theta*|, mean over vessels
    "param_error_gain_final",  # the same over the six input-gain entries (Bbar's diagonal)
    "param_error_gain_half",  # the input-gain error at t_end / 2 (drift check)
    "rms_consensus_error_prev",  # rms |e| over the 5 s window before the last one (growth check)
    "max_consensus_error_last",  # max |e| over the last 5 s
    "diverged_at",  # t (s) of divergence, or None
)

# ---- criteria of the claim checks (stated in claims.md) ----
#: |e| (true, stacked) must stay below this before the end: fleet.run.metrics.CONVERGENCE_THRESHOLD
#: rms |v_hat - v| over the last 5 s below this counts as "observation error brought to zero"
OBS_ZERO = 0.01
#: theta "reaches" theta* when the final relative error is below this
PARAM_OK = 0.10
#: "much more" control effort: at least this factor above both other controllers
EFFORT_FACTOR = 2.0
#: disturbance rejected: rms |e| over the last 5 s below this (m, rad; the formation is 10 m)
SMALL_NEIGHBOURHOOD = 0.05
#: "stable" under noise: not diverged and the last-window rms |e| at most this times the previous window's
GROWTH_FACTOR = 2.0
#: parameter drift: the input-gain error grows by more than this factor over the second half of the run
DRIFT_FACTOR = 1.25
#: formation shape reached: rms shape error over the last 5 s below this (m)
SHAPE_OK = 0.1


@dataclass
class RunOut:
    case: str
    controller: str
    metrics: dict
    trace: object  # fleet.apps.figures.Trace


@dataclass
class Claim:
    id: str
    paper: str
    criterion: str
    verdict: str  # "supported" | "not supported" | "partially supported"
    evidence: str
    details: dict = field(default_factory=dict)


def _window_rms(t: np.ndarray, y: np.ndarray, lo: float, hi: float) -> float | None:
    m = (t >= lo - 1e-12) & (t < hi - 1e-12)
    if not m.any():
        return None
    v = float(np.sqrt(np.mean(y[m] ** 2)))
    return v if np.isfinite(v) else None


def run_one(scenario: str, case: str, controller: str, t_end: float | None, reference: str | None,
            seed: int | None = None) -> RunOut:
    """One run: simulate, metrics (+ EXTRA_KEYS), and the plotted trace. Picklable (for --jobs)."""
    from fleet.run.engine import simulate
    from fleet.apps.figures import trace_of
    from fleet.run.metrics import RMS_WINDOW_S, metrics_of
    from fleet.run.scenario import configure, load_scenario

    sc = load_scenario(scenario)
    run = configure(sc, controller=controller, case=case, reference=reference, t_end=t_end, seed=seed)
    res = simulate(run, record_theta=True)
    m = dict(metrics_of(res, run))
    tr = trace_of(res, run)
    en = np.linalg.norm(tr.e.reshape(tr.e.shape[0], -1), axis=1)
    sim_s = m["sim_s"]
    last = (res.t >= sim_s - RMS_WINDOW_S - 1e-12)
    m["param_error_initial"] = float(tr.theta_err[0].mean()) if tr.theta_err is not None and tr.t.size else None
    m["param_error_final"] = float(tr.theta_err[-1].mean()) if tr.theta_err is not None and tr.t.size else None
    m["param_error_gain_final"] = (
        float(tr.theta_err_gain[-1].mean()) if tr.theta_err_gain is not None and tr.t.size else None
    )
    if tr.theta_err_gain is not None and tr.t.size:
        kh = min(int(np.searchsorted(tr.t, 0.5 * sim_s)), tr.t.size - 1)
        m["param_error_gain_half"] = float(tr.theta_err_gain[kh].mean())
    else:
        m["param_error_gain_half"] = None
    m["rms_consensus_error_prev"] = _window_rms(res.t, en, sim_s - 2 * RMS_WINDOW_S, sim_s - RMS_WINDOW_S)
    mx = float(en[last].max()) if last.any() else float("nan")
    m["max_consensus_error_last"] = mx if np.isfinite(mx) else None
    m["diverged_at"] = float(res.t[-1]) if res.diverged and res.t.size else None
    for k, v in m.items():
        if isinstance(v, float) and not np.isfinite(v):
            m[k] = None
    return RunOut(case=case, controller=controller, metrics=m, trace=tr)


# ------------------------------------------------------------------------------------------------- claims


def _fmt(x, spec=".3g") -> str:
    if x is None:
        return "n/a"
    if isinstance(x, bool):
        return "yes" if x else "no"
    return format(x, spec)


def _verdict(ok: bool, partial: bool = False) -> str:
    return "supported" if ok else ("partially supported" if partial else "not supported")


def evaluate_claims(table: dict[str, dict[str, dict]], *, reference: str = "shared") -> list[Claim]:
    """The paper's statements of its simulation section, each decided from the metrics.

    Needs all 3 cases x 3 controllers (returns [] otherwise). reference: the run's reference mode (it
    decides the formation-shape explanation)."""
    out: list[Claim] = []
    have = {c: set(table.get(c, {})) for c in CASES}
    full = all(have[c] == set(CONTROLLERS) for c in CASES)
    if not full:
        return out

    def g(case, ctrl, key):
        return table[case][ctrl].get(key)

    names = {"blc": "BLC", "lc": "LC", "lsmc": "LSMC"}
    from fleet.run.metrics import CONVERGENCE_THRESHOLD

    # 1. nominal convergence
    conv = {c: (not g("nominal", c, "diverged")) and g("nominal", c, "convergence_time") is not None for c in CONTROLLERS}
    out.append(Claim(
        id="nominal_convergence",
        paper="Nominal case: all three protocols achieve the formation tracking objective (consensus errors and "
              "auxiliary variables driven to zero) (figs 3-6).",
        criterion=f"no divergence and the true |e| (stacked over vessels) stays below {CONVERGENCE_THRESHOLD} "
                  "from some time on, for BLC, LC and LSMC",
        verdict=_verdict(all(conv.values()), any(conv.values())),
        evidence="; ".join(
            f"{names[c]}: below {CONVERGENCE_THRESHOLD} from t = {_fmt(g('nominal', c, 'convergence_time'), '.2f')} s, "
            f"rms |e| last 5 s {_fmt(g('nominal', c, 'rms_consensus_error'))}" for c in CONTROLLERS),
    ))
    # 2. observation error to zero
    obs = {c: g("nominal", c, "rms_observation_error") for c in CONTROLLERS}
    ok = all(v is not None and v < OBS_ZERO for v in obs.values())
    out.append(Claim(
        id="observation_error_zero",
        paper="Nominal case: the observation errors v_hat - v are brought to zero (the online learning is in effect).",
        criterion=f"rms |v_hat - v| (stacked) over the last 5 s below {OBS_ZERO} m/s for all three",
        verdict=_verdict(ok),
        evidence="; ".join(f"{names[c]}: {_fmt(obs[c])}" for c in CONTROLLERS),
    ))
    # 3. parameter identification
    pe = {(cs, c): g(cs, c, "param_error_final") for cs in CASES for c in CONTROLLERS}
    pg = {(cs, c): g(cs, c, "param_error_gain_final") for cs in CASES for c in CONTROLLERS}
    p0 = g("nominal", "blc", "param_error_initial")
    ok = all(v is not None and v < PARAM_OK for v in pe.values())
    part = any(v is not None and v < PARAM_OK for v in pe.values())
    out.append(Claim(
        id="parameter_identification",
        paper="The online learning provides real-time parameter identification (theta -> theta*).",
        criterion=f"final |theta - theta*| / |theta*| (mean over vessels) below {PARAM_OK}",
        verdict=_verdict(ok, part),
        evidence=(f"initial error {_fmt(p0)}; final (all 24 entries) nominal "
                  + ", ".join(f"{names[c]} {_fmt(pe[('nominal', c)])}" for c in CONTROLLERS)
                  + "; noise " + ", ".join(f"{names[c]} {_fmt(pe[('noise', c)])}" for c in CONTROLLERS)
                  + "; input-gain entries only, nominal "
                  + ", ".join(f"{names[c]} {_fmt(pg[('nominal', c)])}" for c in CONTROLLERS)
                  + ". A small observation error with theta far from theta* means the regressor is not "
                    "persistently exciting along this trajectory: v_hat tracks v, theta does not identify."),
    ))
    # 4-5. LC effort, LC speed (nominal)
    for case in ("nominal", "disturbance"):
        pk = {c: g(case, c, "peak_tau") or 0.0 for c in CONTROLLERS}
        en = {c: g(case, c, "control_energy") or 0.0 for c in CONTROLLERS}
        others = [c for c in CONTROLLERS if c != "lc"]
        ok_pk = all(pk["lc"] >= EFFORT_FACTOR * pk[c] for c in others)
        ok_en = all(en["lc"] >= EFFORT_FACTOR * en[c] for c in others)
        out.append(Claim(
            id=f"lc_effort_{case}",
            paper=("Nominal case: much more control effort is used by LC (fig 7)." if case == "nominal" else
                   "Disturbance case: much more control effort is needed by LC to reject it (fig 8d)."),
            criterion=f"LC's peak |tau| and control energy at least {EFFORT_FACTOR:g}x those of BLC and LSMC ({case})",
            verdict=_verdict(ok_pk and ok_en, ok_pk or ok_en),
            evidence="peak |tau| " + ", ".join(f"{names[c]} {_fmt(pk[c])}" for c in CONTROLLERS)
                     + " N; energy " + ", ".join(f"{names[c]} {_fmt(en[c])}" for c in CONTROLLERS) + " N^2 s",
        ))
    ct = {c: g("nominal", c, "convergence_time") for c in CONTROLLERS}
    ok = ct["lc"] is not None and all(ct[c] is None or ct["lc"] <= ct[c] for c in CONTROLLERS)
    out.append(Claim(
        id="lc_fastest",
        paper="Nominal case: LC obtains the faster convergence speed.",
        criterion=f"LC's convergence time (|e| < {CONVERGENCE_THRESHOLD}) is the smallest",
        verdict=_verdict(ok),
        evidence=", ".join(f"{names[c]} {_fmt(ct[c], '.2f')} s" for c in CONTROLLERS),
    ))
    # 6. smoothness nominal: BLC smoothest, LSMC unsmooth
    tv = {(cs, c): g(cs, c, "total_variation") or 0.0 for cs in CASES for c in CONTROLLERS}
    ok_b = all(tv[("nominal", "blc")] < tv[("nominal", c)] for c in ("lc", "lsmc"))
    ok_s = tv[("nominal", "lsmc")] >= EFFORT_FACTOR * tv[("nominal", "blc")]
    out.append(Claim(
        id="blc_smoothest_nominal",
        paper="Nominal case: BLC behaves most moderately (less oscillation, low effort, good smoothness); "
              "LC and LSMC are unsmooth (LSMC shows spikes from its switching-like law).",
        criterion=f"BLC has the smallest total variation of tau; LSMC's is at least {EFFORT_FACTOR:g}x BLC's",
        verdict=_verdict(ok_b and ok_s, ok_b or ok_s),
        evidence="total variation " + ", ".join(f"{names[c]} {_fmt(tv[('nominal', c)])}" for c in CONTROLLERS) + " N",
    ))
    # 7. disturbance rejection
    rd = {c: g("disturbance", c, "rms_consensus_error") for c in CONTROLLERS}
    dv = {c: bool(g("disturbance", c, "diverged")) for c in CONTROLLERS}
    ok = all((not dv[c]) and rd[c] is not None and rd[c] < SMALL_NEIGHBOURHOOD for c in CONTROLLERS)
    out.append(Claim(
        id="disturbance_rejection",
        paper="Disturbance case: all three schemes reject the periodic disturbance; errors are driven into a very "
              "small neighbourhood of the origin (fig 8a,b).",
        criterion=f"no divergence and rms |e| over the last 5 s below {SMALL_NEIGHBOURHOOD} (m, rad) for all three",
        verdict=_verdict(ok, any((not dv[c]) and rd[c] is not None and rd[c] < SMALL_NEIGHBOURHOOD for c in CONTROLLERS)),
        evidence=", ".join(f"{names[c]} {_fmt(rd[c])} (nominal {_fmt(g('nominal', c, 'rms_consensus_error'))})"
                           for c in CONTROLLERS),
    ))
    # 8. disturbance: BLC consistent and smooth, LSMC unsmooth
    ratio = {c: (tv[("disturbance", c)] / tv[("nominal", c)]) if tv[("nominal", c)] else None for c in CONTROLLERS}
    ok_b = all(tv[("disturbance", "blc")] < tv[("disturbance", c)] for c in ("lc", "lsmc"))
    ok_s = ratio["lsmc"] is not None and all(ratio[c] is not None and ratio["lsmc"] >= ratio[c] for c in CONTROLLERS)
    out.append(Claim(
        id="disturbance_smoothness",
        paper="Disturbance case: LSMC's control becomes unsmooth; BLC stays as consistent as in the unperturbed case.",
        criterion="BLC has the smallest total variation of tau under disturbance, and LSMC's total variation grows "
                  "the most from nominal to disturbance",
        verdict=_verdict(ok_b and ok_s, ok_b or ok_s),
        evidence="total variation " + ", ".join(f"{names[c]} {_fmt(tv[('disturbance', c)])}" for c in CONTROLLERS)
                 + " N; growth from nominal " + ", ".join(f"{names[c]} x{_fmt(ratio[c])}" for c in CONTROLLERS),
    ))
    # 9. noise: only BLC stable
    stable = {}
    for c in CONTROLLERS:
        last, prev = g("noise", c, "rms_consensus_error"), g("noise", c, "rms_consensus_error_prev")
        stable[c] = (not g("noise", c, "diverged")) and last is not None and (
            prev is None or last <= GROWTH_FACTOR * prev)
    ok = stable["blc"] and not stable["lc"] and not stable["lsmc"]
    part = stable["blc"] and (not stable["lc"] or not stable["lsmc"])
    rn = {c: g("noise", c, "rms_consensus_error") for c in CONTROLLERS}
    best = min(CONTROLLERS, key=lambda c: rn[c] if rn[c] is not None else np.inf)
    out.append(Claim(
        id="noise_only_blc_stable",
        paper="Noise case: only BLC achieves consensus formation tracking; LC and LSMC fail to stabilise the fleet "
              "(figs 9, 10).",
        criterion=f"stable = no divergence (|eta - eta^d| or |v| < 1e4, finite) and rms |e| over the last 5 s at most "
                  f"{GROWTH_FACTOR:g}x that over the 5 s before; the claim holds if BLC is stable and LC and LSMC are not",
        verdict=_verdict(ok, part),
        evidence="; ".join(
            f"{names[c]}: {'stable' if stable[c] else 'NOT stable'}"
            + (f" (diverged at {_fmt(g('noise', c, 'diverged_at'), '.2f')} s)" if g("noise", c, "diverged") else "")
            + f", rms |e| last 5 s {_fmt(rn[c])}, previous 5 s {_fmt(g('noise', c, 'rms_consensus_error_prev'))}"
            for c in CONTROLLERS) + f"; smallest error under noise: {names[best]}",
    ))
    # 10. noise: BLC control smoother than LC's
    ok_tv = all(tv[("noise", "blc")] < tv[("noise", c)] for c in ("lc", "lsmc"))
    en = {c: g("noise", c, "control_energy") or 0.0 for c in CONTROLLERS}
    ok_en = all(en["blc"] < en[c] for c in ("lc", "lsmc"))
    out.append(Claim(
        id="noise_blc_smooth_control",
        paper="Noise case: BLC's control is much smoother than LC's (noise suppressed by the shunting filter); "
              "LSMC is extremely sensitive to noisy measurements (fig 9d, 10d).",
        criterion="BLC has the smallest total variation and the smallest control energy of tau under noise",
        verdict=_verdict(ok_tv and ok_en, ok_tv or ok_en),
        evidence="total variation " + ", ".join(f"{names[c]} {_fmt(tv[('noise', c)])}" for c in CONTROLLERS)
                 + " N; energy " + ", ".join(f"{names[c]} {_fmt(en[c])}" for c in CONTROLLERS) + " N^2 s",
    ))
    # 11. noise: smooth learning with BLC
    gf = {c: g("noise", c, "param_error_gain_final") for c in CONTROLLERS}
    gh = {c: g("noise", c, "param_error_gain_half") for c in CONTROLLERS}
    drift = {c: (gf[c] is not None and gh[c] is not None and gh[c] > 0 and gf[c] > DRIFT_FACTOR * gh[c])
             for c in CONTROLLERS}
    ok_small = gf["blc"] is not None and all(gf[c] is None or gf["blc"] <= gf[c] for c in CONTROLLERS)
    out.append(Claim(
        id="noise_blc_learning",
        paper="Noise case: BLC ensures a smooth learning process; LSMC's noisy control makes its learning noisy "
              "(fig 9c, 10c).",
        criterion=f"under noise, BLC's final input-gain error |theta_B - theta_B*| / |theta_B*| is the smallest of the "
                  f"three and does not drift (grows by at most {DRIFT_FACTOR:g}x from t_end/2 to t_end)",
        verdict=_verdict(ok_small and not drift["blc"], ok_small or not drift["blc"]),
        evidence="input-gain error at t_end/2 -> t_end: " + ", ".join(
            f"{names[c]} {_fmt(gh[c])} -> {_fmt(gf[c])}{' (drifting)' if drift[c] else ''}" for c in CONTROLLERS),
    ))
    # 12. formation shape (what the reference mode gives)
    sh = {c: g("nominal", c, "rms_shape_error") for c in CONTROLLERS}
    ok = all(v is not None and v < SHAPE_OK for v in sh.values())
    out.append(Claim(
        id="formation_shape",
        paper="The vessels form the prescribed quadrilateral (Delta_ij, 10 m square) while following the line.",
        criterion=f"rms over the edges of |eta_i - eta_j - Delta_ij| over the last 5 s below {SHAPE_OK} m (nominal)",
        verdict=_verdict(ok),
        evidence=f"reference {reference}: " + ", ".join(f"{names[c]} {_fmt(sh[c])} m" for c in CONTROLLERS)
                 + (". With one shared eta^d (the paper's simulation) e = 0 is a shrunken trapezoid, not the square; "
                    "`--reference slots` (eta_i^d = eta^d + h_i) gives the exact shape." if reference == "shared" else
                    ". eta_i^d = eta^d + h_i with h_i - h_j = Delta_ij: e = 0 is the exact Delta shape."),
    ))
    return out


def claims_markdown(claims: list[Claim], *, reference: str) -> str:
    lines = [f"## The paper's claims vs this reproduction (reference: {reference})", "",
             "| claim | verdict | criterion | evidence |", "|---|---|---|---|"]
    def cell(x: str) -> str:  # a literal "|" (as in |e|) would end the cell
        return x.replace("|", "\\|")

    for c in claims:
        lines.append(f"| {cell(c.paper)} | **{c.verdict}** | {cell(c.criterion)} | {cell(c.evidence)} |")
    return "\n".join(lines) + "\n"


# ------------------------------------------------------------------------------------------------- table

TABLE_COLS = (
    ("rms_consensus_error", "rms abs(e), last 5 s", ".3g"),
    ("rms_shape_error", "rms shape err (m)", ".3g"),
    ("rms_observation_error", "rms abs(v_hat - v) (m/s)", ".3g"),
    ("convergence_time", "conv. time (s)", ".2f"),
    ("peak_tau", "peak abs(tau) (N)", ".3g"),
    ("control_energy", "energy (N^2 s)", ".3g"),
    ("total_variation", "TV(tau) (N)", ".3g"),
    ("param_error_final", "abs(theta - theta*)/abs(theta*)", ".3f"),
    ("param_error_gain_final", "same, input gains", ".3f"),
    ("diverged", "diverged", ""),
)


def metrics_markdown(table: dict[str, dict[str, dict]], *, scenario: str, reference: str, t_end: float) -> str:
    names = {"blc": "BLC", "lc": "LC", "lsmc": "LSMC"}
    out = ["# Paper reproduction: metrics", "",
           f"Scenario `{scenario}`, reference `{reference}`, t_end {t_end:g} s. "
           "All from the true states; rms values over the last 5 s; convergence time = first t after which "
           "the stacked true abs(e) stays below 0.02; TV = total variation of tau summed over vessels and components.", ""]
    head = "| case | controller | " + " | ".join(c[1] for c in TABLE_COLS) + " |"
    out += [head, "|" + "---|" * (len(TABLE_COLS) + 2)]
    for case, per in table.items():
        for ctrl, m in per.items():
            cells = []
            for key, _, spec in TABLE_COLS:
                v = m.get(key)
                if key == "convergence_time" and v is None and not m.get("diverged"):
                    cells.append("never")
                else:
                    cells.append(_fmt(v, spec) if spec else _fmt(v))
            out.append(f"| {case} | {names.get(ctrl, ctrl)} | " + " | ".join(cells) + " |")
    return "\n".join(out) + "\n"


# ------------------------------------------------------------------------------------------------- figures

FIGURES = (
    "{case}_norms.png: AUV 1's |e_1|, |z_1|, |v_hat_1 - v_1|, |tau_1|, three controllers overlaid (per case)",
    "{case}_auv1.png: AUV 1, one row per controller: (a) |e_1| (b) z_1 (c) v_hat - v (d) tau_1 (figs 3, 7, 8-10)",
    "nominal_auv{2,3,4}.png: the same for AUV 2..4, nominal (figs 4-6)",
    "theta_error.png: |theta - theta*| / |theta*| vs t per case and controller",
    "motion3d_blc_nominal.png: the 3D motion scene under BLC, nominal (the paper's fig 7 scene)",
)


#: smoothing window of the noise-case figures (s)
NOISE_SMOOTH_S = 0.1


def write_figures(results: dict[str, dict[str, RunOut]], out: Path, *, reference: str = "") -> list[Path]:
    from fleet.apps import figures as F

    paths: list[Path] = []
    by_case = {case: {c: r.trace for c, r in per.items()} for case, per in results.items()}
    ttl = {"nominal": "nominal (no disturbance, no noise)", "disturbance": "periodic disturbance",
           "noise": "measurement noise (sigma 0.2)"}
    for case, traces in by_case.items():
        if not traces:
            continue
        # noisy runs: a moving mean/rms over 0.1 s makes the controllers distinguishable
        sm = NOISE_SMOOTH_S if case == "noise" else None
        paths.append(F.compare_norms(traces, vessel=0, path=out / f"{case}_norms.png",
                                     title=f"AUV 1, {ttl.get(case, case)}: BLC vs LC vs LSMC", smooth=sm))
        vessels = range(next(iter(traces.values())).n) if case == "nominal" else [0]
        for i in vessels:
            paths.append(F.compare_vessel(traces, vessel=i, path=out / f"{case}_auv{i + 1}.png",
                                          title=f"AUV {i + 1}, {ttl.get(case, case)}", smooth=sm))
    p = F.theta_error_figure(by_case, path=out / "theta_error.png")
    if p is not None:
        paths.append(p)
    if "blc" in by_case.get("nominal", {}):
        tr = by_case["nominal"]["blc"]
        paths.append(F.motion_3d(tr, path=out / "motion3d_blc_nominal.png",
                                 title=f"Motion scene, BLC, nominal, reference {reference}"))
    return paths


# ------------------------------------------------------------------------------------------------- main


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="fleet paper", description=__doc__.split("\n\n")[0])
    p.add_argument("--out", required=True, metavar="DIR", help="output directory (created)")
    p.add_argument("--t-end", type=positive_seconds, default=None, help="simulated seconds (default: the scenario's, 20 s)")
    p.add_argument("--reference", default=None, choices=("shared", "slots"), help="default: the scenario's")
    p.add_argument("--jobs", type=positive_int, default=1, help="parallel worker processes (default 1)")
    p.add_argument("--scenario", default=str(DEFAULT_SCENARIO), help="scenario TOML (default: scenarios/paper.toml)")
    p.add_argument("--seed", type=seed_value, default=None, help="noise seed (default: the scenario's)")
    p.add_argument("--cases", default=",".join(CASES), help="comma-separated subset of cases (default: all)")
    p.add_argument("--controllers", default=",".join(CONTROLLERS), help="comma-separated subset (default: all)")
    p.add_argument("--no-figures", action="store_true", help="write the tables only")
    return p


def main(argv: list[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as exc:  # argparse: --help (0), or a bad option (2; its message is printed)
        return int(exc.code or 0)
    from tqdm import tqdm

    from fleet.run.scenario import ScenarioError, load_scenario

    cases = [c.strip() for c in args.cases.split(",") if c.strip()]
    ctrls = [c.strip() for c in args.controllers.split(",") if c.strip()]
    bad = [c for c in cases if c not in CASES] + [c for c in ctrls if c not in CONTROLLERS]
    if bad:
        print(f"fleet paper: unknown case/controller {bad} (cases {CASES}, controllers {CONTROLLERS})", file=sys.stderr)
        return 2
    if args.jobs < 1:
        print("fleet paper: --jobs must be >= 1", file=sys.stderr)
        return 2
    try:
        sc = load_scenario(args.scenario)
        from fleet.run.scenario import configure

        for case in cases:  # validate every combination before spending time
            for c in ctrls:
                configure(sc, controller=c, case=case, reference=args.reference, t_end=args.t_end, seed=args.seed)
    except ScenarioError as exc:
        print(f"fleet paper: {exc}", file=sys.stderr)
        return 2
    reference = args.reference or sc.file.reference
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    jobs = [(case, c) for case in cases for c in ctrls]
    results: dict[str, dict[str, RunOut]] = {case: {} for case in cases}
    bar = tqdm(total=len(jobs), desc="fleet paper", unit="run", file=sys.stderr)
    try:
        if args.jobs == 1:
            for case, c in jobs:
                bar.set_postfix_str(f"{case}/{c}")
                r = run_one(args.scenario, case, c, args.t_end, args.reference, args.seed)
                results[case][c] = r
                bar.update(1)
        else:
            import multiprocessing as mp

            with ProcessPoolExecutor(max_workers=args.jobs, mp_context=mp.get_context("spawn")) as ex:
                futs = {ex.submit(run_one, args.scenario, case, c, args.t_end, args.reference, args.seed): (case, c)
                        for case, c in jobs}
                from concurrent.futures import as_completed

                for f in as_completed(futs):
                    case, c = futs[f]
                    results[case][c] = f.result()
                    bar.set_postfix_str(f"{case}/{c}")
                    bar.update(1)
            results = {case: {c: results[case][c] for c in ctrls} for case in cases}  # stable order
    finally:
        bar.close()
    table = {case: {c: r.metrics for c, r in per.items()} for case, per in results.items()}
    (out / "metrics.json").write_text(json.dumps(table, indent=2) + "\n")
    claims = evaluate_claims(table, reference=reference)
    md = metrics_markdown(table, scenario=args.scenario, reference=reference,
                          t_end=args.t_end if args.t_end is not None else sc.file.t_end)
    cmd = claims_markdown(claims, reference=reference) if claims else ""
    crit = (
        "\nCriteria constants: "
        f"OBS_ZERO {OBS_ZERO}, PARAM_OK {PARAM_OK}, EFFORT_FACTOR {EFFORT_FACTOR}, "
        f"SMALL_NEIGHBOURHOOD {SMALL_NEIGHBOURHOOD}, GROWTH_FACTOR {GROWTH_FACTOR}, DRIFT_FACTOR {DRIFT_FACTOR}, "
        f"SHAPE_OK {SHAPE_OK}.\n"
    )
    (out / "metrics.md").write_text(md + ("\n" + cmd + crit if cmd else ""))
    if claims:
        (out / "claims.json").write_text(json.dumps([c.__dict__ for c in claims], indent=2) + "\n")
        (out / "claims.md").write_text(cmd + crit)
    figs: list[Path] = []
    if not args.no_figures:
        figs = write_figures(results, out, reference=reference)
    print(md)
    if claims:
        for c in claims:
            print(f"- [{c.verdict}] {c.id}: {c.evidence}")
    print(f"\nwrote {out / 'metrics.json'}, {out / 'metrics.md'}" + (f", {out / 'claims.md'}" if claims else "")
          + f" and {len(figs)} figures")
    return 0


if __name__ == "__main__":
    sys.exit(main())
