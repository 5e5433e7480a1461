"""Figures (PNG) from recorded runs: pure plotting of `SimResult`/`RunSpec` arrays, no simulation.

Matplotlib's object API with the Agg canvas (no pyplot, no display, no global state), so figures can
be drawn from any thread or process. Two families:

- `run_figures(res, run, out=..., tag=...)`: the figures of one run (`fleet sim --out DIR`):
  AUV 1's |e_1|, z_1, v_hat_1 - v_1, tau_1; the same quantities as norms for every vessel; the
  parameter error |theta_i - theta*| / |theta*| (when theta was recorded); a 3D motion view.
- comparison figures for `fleet paper` (the paper's figs 3-10), built from `Trace`s (the plotted
  subset of a run, small enough to send between processes): per case and vessel a grid with one row
  per controller and the columns (a) |e_i| (b) z_i (c) v_hat_i - v_i (d) tau_i; per case the four
  norms with the three controllers overlaid; the parameter error per case; the 3D motion scene.

Every consensus error plotted here is the TRUE one (from true poses,
`fleet.foundation.formation.consensus_error_true`), not the agents' measured one.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from matplotlib.ticker import LogLocator, MaxNLocator, NullLocator

from fleet.foundation.formation import consensus_error_true, slot_offsets

DPI = 110
DOF = ("surge", "sway", "heave", "roll", "pitch", "yaw")
DOF_COLORS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b")
CTRL_COLORS = {"blc": "#1f77b4", "lc": "#d62728", "lsmc": "#2ca02c"}
CTRL_NAMES = {"blc": "BLC", "lc": "LC", "lsmc": "LSMC"}
VESSEL_COLORS = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#e377c2", "#7f7f7f")
#: floor for log-scale axes (values below are drawn at the floor)
LOG_FLOOR = 1e-7
#: symlog linear thresholds: z and v_hat - v (m/s, rad/s), tau (N, N m)
LINTHRESH = {"z": 1e-3, "obs": 1e-4, "tau": 1.0}
UNITS = {
    "e": "|e| (m, rad)",
    "z": "z (m/s, rad/s)",
    "obs": r"$\hat v - v$ (m/s, rad/s)",
    "tau": r"$\tau$ (N, N m)",
}


@dataclass
class Trace:
    """What the figures of one run need (K samples, N vessels); all from the true states."""

    controller: str
    case: str
    t: np.ndarray
    """(K,) s"""
    e: np.ndarray
    """(K, N, 6) true consensus error"""
    z: np.ndarray
    """(K, N, 6)"""
    obs: np.ndarray
    """(K, N, 6) v_hat - v (true v)"""
    tau: np.ndarray
    """(K, N, 6)"""
    eta: np.ndarray
    """(K, N, 6) true pose"""
    eta_d: np.ndarray
    """(K, N, 6) each vessel's reference"""
    theta_err: np.ndarray | None
    """(K, N) |theta_i - theta_i*| / |theta_i*|, if theta was recorded"""
    theta_err_gain: np.ndarray | None
    """(K, N) the same over the input-gain entries (Bbar's diagonal) only"""
    edges: list[tuple[int, int]]
    diverged: bool
    desired: np.ndarray | None = None
    """(N, 3) the exact Delta shape as centred offsets h_i (None if Delta is inconsistent)"""
    reason: str = ""

    @property
    def n(self) -> int:
        return int(self.e.shape[1])


def relative_param_error(theta: np.ndarray, theta_star: np.ndarray, idx=None) -> np.ndarray:
    """|theta - theta*| / |theta*| per sample and vessel: theta (K, N, 24), theta_star (N, 24) -> (K, N).

    idx: optional subset of the 24 entries (e.g. `agents.regressor.GAIN_INDEX`)."""
    th = theta if idx is None else theta[..., idx]
    ts = theta_star if idx is None else theta_star[..., idx]
    return np.linalg.norm(th - ts[None], axis=-1) / np.linalg.norm(ts, axis=-1)[None]


def trace_of(res, run) -> Trace:
    """The plotted subset of an engine `SimResult` for its `RunSpec`."""
    from agents.regressor import GAIN_INDEX

    sc = run.scenario
    e = consensus_error_true(eta=res.eta, eta_d=res.eta_d, delta=sc.delta, adjacency=sc.adjacency, b=sc.b)
    try:
        desired = slot_offsets(delta=sc.delta, adjacency=sc.adjacency)[:, :3]
    except ValueError:
        desired = None
    te = tg = None
    if res.theta is not None and res.theta.shape[0] == res.t.shape[0]:
        te = relative_param_error(res.theta, run.theta_star)
        tg = relative_param_error(res.theta, run.theta_star, GAIN_INDEX)
    return Trace(
        controller=run.controller, case=run.case, t=res.t, e=e, z=res.z, obs=res.v_hat - res.nu, tau=res.tau,
        eta=res.eta, eta_d=res.eta_d, theta_err=te, theta_err_gain=tg, edges=list(sc.edges),
        diverged=bool(res.diverged), reason=res.reason, desired=desired,
    )


# ----------------------------------------------------------------------------------------------- helpers


def _fig(w: float, h: float) -> Figure:
    return Figure(figsize=(w, h), dpi=DPI, layout="constrained")


def _save(fig: Figure, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=DPI)
    return path


def _logplot(ax, t, y, **kw) -> None:
    ax.semilogy(t, np.maximum(np.abs(y), LOG_FLOOR), **kw)
    ax.yaxis.set_major_locator(LogLocator(base=10.0, numticks=8))
    ax.yaxis.set_minor_locator(NullLocator())


def _finish_log(ax, ys) -> None:
    """Log y-limits from the data (at least 1e-6 .. max), so an exact zero does not squash the plot."""
    vals = np.concatenate([np.abs(np.ravel(y)) for y in ys if np.size(y)]) if ys else np.zeros(0)
    vals = vals[np.isfinite(vals) & (vals > 0)]
    if vals.size:
        lo = max(np.percentile(vals, 0.5) / 3, LOG_FLOOR)
        hi = vals.max() * 3
        ax.set_ylim(lo, hi)


def _components(ax, t, y, kind: str, smooth: float | None = None) -> None:
    """The six components of y (K, 6): symlog axis; with smooth (s), their moving mean over that window
    on a linear axis limited to the bulk of the data (noisy runs: the raw samples fill the plot)."""
    if smooth:
        ys = moving_mean(t, y, smooth)
        for k in range(6):
            ax.plot(t, ys[:, k], color=DOF_COLORS[k], lw=0.8, label=DOF[k])
        fin = ys[np.isfinite(ys)]
        if fin.size:
            lo, hi = np.percentile(fin, [0.5, 99.5])
            pad = 0.1 * (hi - lo) if hi > lo else 1.0
            ax.set_ylim(lo - pad, hi + pad)
        ax.axhline(0.0, color="0.6", lw=0.5)
        return
    for k in range(6):
        ax.plot(t, y[:, k], color=DOF_COLORS[k], lw=0.8, label=DOF[k])
    lt = LINTHRESH[kind]
    ax.set_yscale("symlog", linthresh=lt)
    top = np.nanmax(np.abs(y[np.isfinite(y)])) if np.any(np.isfinite(y)) else 1.0
    ax.set_yticks(_symlog_ticks(lt, top))
    ax.yaxis.set_minor_locator(NullLocator())  # symlog minor ticks are many and slow to lay out
    ax.axhline(0.0, color="0.6", lw=0.5)


def _symlog_ticks(lt: float, top: float, per_side: int = 4) -> list[float]:
    """0 and +-10^d for decades from the linear threshold up to `top`, at most `per_side` per sign."""
    d0 = int(np.floor(np.log10(lt)))
    d1 = max(d0, int(np.ceil(np.log10(max(top, lt)))))
    step = max(1, int(np.ceil((d1 - d0 + 1) / per_side)))
    dec = [10.0**d for d in range(d1, d0 - 1, -step)]
    return sorted([-x for x in dec] + [0.0] + dec)


def _mark_divergence(ax, tr: Trace) -> None:
    if tr.diverged and tr.t.size:
        ax.axvline(tr.t[-1], color="k", ls=":", lw=1)
        ax.text(0.98, 0.95, "diverged", transform=ax.transAxes, ha="right", va="top", fontsize=8)


def _norm(x: np.ndarray) -> np.ndarray:
    return np.linalg.norm(x, axis=-1)


def moving_mean(t: np.ndarray, y: np.ndarray, window_s: float) -> np.ndarray:
    """Centred moving mean of y (K, ...) over window_s seconds (edges: shorter windows)."""
    if t.size < 2 or window_s <= 0:
        return y
    w = max(1, int(round(window_s / (t[1] - t[0]))))
    if w <= 1:
        return y
    c = np.cumsum(np.concatenate([np.zeros((1,) + y.shape[1:]), y], axis=0), axis=0)
    k = np.arange(y.shape[0])
    lo = np.clip(k - w // 2, 0, y.shape[0])
    hi = np.clip(k - w // 2 + w, 0, y.shape[0])
    return (c[hi] - c[lo]) / (hi - lo).reshape((-1,) + (1,) * (y.ndim - 1))


def _moving_rms(t, y, window_s):
    return np.sqrt(moving_mean(t, y * y, window_s))


# ----------------------------------------------------------------------------------------------- comparison


def compare_vessel(traces: dict[str, Trace], *, vessel: int, path: Path, title: str,
                   smooth: float | None = None) -> Path:
    """One row per controller, columns (a) |e_i| (b) z_i (c) v_hat_i - v_i (d) tau_i (vessel 0-based).

    Each column shares its y-axis across the rows so the controllers compare directly. smooth (s):
    for noisy runs, draw the raw signal faint and its moving mean (|e|: moving rms) on top."""
    ctrls = list(traces)
    fig = _fig(13.0, 2.5 * len(ctrls) + 0.6)
    axs = fig.subplots(len(ctrls), 4, sharex=True, squeeze=False)
    for c in range(1, 4):
        for r in range(1, len(ctrls)):
            axs[r, c].sharey(axs[0, c])
    e_all = []
    for r, name in enumerate(ctrls):
        tr = traces[name]
        i = vessel
        en = _norm(tr.e[:, i])
        e_all.append(en)
        col = CTRL_COLORS.get(name, "k")
        if smooth:
            _logplot(axs[r, 0], tr.t, en, color=col, lw=0.5, alpha=0.25)
            _logplot(axs[r, 0], tr.t, _moving_rms(tr.t, en, smooth), color=col, lw=0.9)
        else:
            _logplot(axs[r, 0], tr.t, en, color=col, lw=0.9)
        _components(axs[r, 1], tr.t, tr.z[:, i], "z", smooth)
        _components(axs[r, 2], tr.t, tr.obs[:, i], "obs", smooth)
        _components(axs[r, 3], tr.t, tr.tau[:, i], "tau", smooth)
        axs[r, 0].set_ylabel(f"{CTRL_NAMES.get(name, name)}\n$|e_{i + 1}|$ (m, rad)")
        for c in range(4):
            _mark_divergence(axs[r, c], tr)
            axs[r, c].grid(True, which="major", lw=0.3, alpha=0.6)
    for r in range(len(ctrls)):
        axs[r, 0].set_ylim(*_shared_log_limits(e_all))
    heads = (f"(a) consensus error $|e_{vessel + 1}|$", f"(b) auxiliary variable $z_{vessel + 1}$",
             r"(c) observation error $\hat v - v$", rf"(d) control $\tau_{vessel + 1}$")
    for c, hd in enumerate(heads):
        axs[0, c].set_title(hd, fontsize=10)
    for c, kind in enumerate(("z", "obs", "tau"), start=1):
        for r in range(len(ctrls)):
            axs[r, c].set_ylabel(UNITS[kind], fontsize=8)
    for c in range(4):
        axs[-1, c].set_xlabel("t (s)")
    h, lab = axs[0, 1].get_legend_handles_labels()
    fig.legend(h, lab, loc="outside lower center", ncols=6, fontsize=8, frameon=False)
    if smooth:
        title += (f" (b-d: {smooth * 1e3:.0f} ms moving mean, linear axes clipped to 99% of it;"
                  f" a: raw faint, {smooth * 1e3:.0f} ms moving rms solid)")
    fig.suptitle(title, fontsize=11)
    return _save(fig, path)


def _shared_log_limits(ys: list[np.ndarray]) -> tuple[float, float]:
    vals = np.concatenate([np.ravel(y) for y in ys]) if ys else np.ones(1)
    vals = vals[np.isfinite(vals) & (vals > 0)]
    if not vals.size:
        return (1e-6, 1.0)
    return (max(np.percentile(vals, 0.5) / 3, LOG_FLOOR), vals.max() * 3)


def compare_norms(traces: dict[str, Trace], *, vessel: int, path: Path, title: str,
                  smooth: float | None = None) -> Path:
    """Four panels, controllers overlaid: |e_i|, |z_i|, |v_hat_i - v_i|, |tau_i| on log axes.

    smooth (s): draw the moving rms of each norm over that window instead of the raw norm (noisy runs)."""
    fig = _fig(13.0, 3.2)
    axs = fig.subplots(1, 4, sharex=True)
    i = vessel
    keys = (("e", f"(a) $|e_{i + 1}|$ (m, rad)"), ("z", f"(b) $|z_{i + 1}|$ (m/s, rad/s)"),
            ("obs", r"(c) $|\hat v_%d - v_%d|$ (m/s, rad/s)" % (i + 1, i + 1)), ("tau", rf"(d) $|\tau_{i + 1}|$ (N, N m)"))
    for c, (k, lab) in enumerate(keys):
        ys = []
        for name, tr in traces.items():
            y = _norm(getattr(tr, k)[:, i])
            if smooth:
                y = _moving_rms(tr.t, y, smooth)
            ys.append(y)
            _logplot(axs[c], tr.t, y, color=CTRL_COLORS.get(name, "k"), lw=1.0 if smooth else 0.8, alpha=0.85,
                     label=CTRL_NAMES.get(name, name) + (" (diverged)" if tr.diverged else ""))
        _finish_log(axs[c], ys)
        axs[c].set_title(lab + (f", {smooth * 1e3:.0f} ms rms" if smooth else ""), fontsize=10)
        axs[c].set_xlabel("t (s)")
        axs[c].grid(True, which="major", lw=0.3, alpha=0.6)
    axs[0].legend(fontsize=8, loc="upper right")
    fig.suptitle(title, fontsize=11)
    return _save(fig, path)


def theta_error_figure(by_case: dict[str, dict[str, Trace]], *, path: Path) -> Path | None:
    """|theta - theta*| / |theta*| (mean over vessels) vs t, one panel per case, controllers overlaid.

    Solid: all 24 entries; dashed: the six input-gain entries (Bbar) only."""
    cases = [c for c, tr in by_case.items() if any(x.theta_err is not None for x in tr.values())]
    if not cases:
        return None
    fig = _fig(4.2 * len(cases), 3.3)
    axs = fig.subplots(1, len(cases), squeeze=False)[0]
    for ax, case in zip(axs, cases):
        for name, tr in by_case[case].items():
            if tr.theta_err is None:
                continue
            col = CTRL_COLORS.get(name, "k")
            ax.plot(tr.t, tr.theta_err.mean(axis=1), color=col, lw=1.1, label=f"{CTRL_NAMES.get(name, name)}: all 24")
            ax.plot(tr.t, tr.theta_err_gain.mean(axis=1), color=col, lw=0.9, ls="--",
                    label=f"{CTRL_NAMES.get(name, name)}: input gains")
        ax.axhline(0.0, color="0.5", lw=0.5)
        ax.set_title(f"{case}", fontsize=10)
        ax.set_xlabel("t (s)")
        ax.grid(True, lw=0.3, alpha=0.6)
        ax.set_ylim(bottom=0.0)
    axs[0].set_ylabel(r"$|\hat\theta - \theta^*| \,/\, |\theta^*|$ (mean over vessels)")
    axs[0].legend(fontsize=7, loc="lower right", ncols=2)
    fig.suptitle(r"Parameter estimate vs $\theta^*$ (0 = identified; 1 = as far as $\theta = 0$)", fontsize=11)
    return _save(fig, path)


def motion_3d(tr: Trace, *, path: Path, title: str, instants=None) -> Path:
    """Left: paths of every vessel and the reference in 3D, with the formation (polygon 1-2-..-N-1)
    drawn at a few instants. Right: the formation at the last sample seen from above, relative to its
    centroid, against the exact Delta shape (dashed)."""
    fig = _fig(10.0, 4.6)
    gs = fig.add_gridspec(1, 2, width_ratios=(1.7, 1.0))
    ax = fig.add_subplot(gs[0, 0], projection="3d")
    n = tr.n
    pos = tr.eta[:, :, :3]
    for i in range(n):
        col = VESSEL_COLORS[i % len(VESSEL_COLORS)]
        ax.plot(pos[:, i, 0], pos[:, i, 1], pos[:, i, 2], color=col, lw=1.0, label=f"AUV {i + 1}")
    ref = tr.eta_d[:, 0, :3]
    ax.plot(ref[:, 0], ref[:, 1], ref[:, 2], color="k", ls="--", lw=0.8, label=r"$\eta^d_1$ (AUV 1's reference)")
    tend = float(tr.t[-1]) if tr.t.size else 0.0
    if instants is None:
        instants = [x for x in (0.0, 1.0, 3.0, 8.0, 14.0, 20.0) if x <= tend] or [0.0]
        if tend - instants[-1] > 1.0:
            instants.append(tend)
    for ti in instants:
        k = int(np.clip(np.searchsorted(tr.t, ti), 0, tr.t.size - 1))
        p = pos[k]
        ring = np.vstack([p, p[:1]])
        ax.plot(ring[:, 0], ring[:, 1], ring[:, 2], color="0.25", lw=1.1)
        for i in range(n):
            ax.scatter(*p[i], color=VESSEL_COLORS[i % len(VESSEL_COLORS)], s=14, depthshade=False)
        ax.text(*(p.mean(axis=0) + np.array([0.0, 0.0, 3.0])), f"{tr.t[k]:.0f} s", fontsize=7)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    span = np.ptp(pos.reshape(-1, 3), axis=0)
    ax.set_box_aspect(np.maximum(span, 0.15 * span.max() if span.max() > 0 else 1.0))
    ax.view_init(elev=22, azim=-58)
    for a in (ax.xaxis, ax.yaxis, ax.zaxis):
        a.set_major_locator(MaxNLocator(4))
    ax.legend(fontsize=7, loc="upper left")
    ax.set_title(title, fontsize=10)
    # top view of the final formation
    bx = fig.add_subplot(gs[0, 1])
    p = pos[-1] - pos[-1].mean(axis=0)
    ring = np.vstack([p, p[:1]])
    bx.plot(ring[:, 0], ring[:, 1], color="0.25", lw=1.2, label=f"actual, t = {tend:.1f} s")
    if tr.desired is not None:
        d = tr.desired - tr.desired.mean(axis=0)
        dr = np.vstack([d, d[:1]])
        bx.plot(dr[:, 0], dr[:, 1], color="0.5", ls="--", lw=1.0, label=r"$\Delta$ shape")
    for i in range(n):
        col = VESSEL_COLORS[i % len(VESSEL_COLORS)]
        bx.scatter(p[i, 0], p[i, 1], color=col, s=30, zorder=3)
        bx.annotate(f"{i + 1}", (p[i, 0], p[i, 1]), textcoords="offset points", xytext=(5, 4), fontsize=8)
    for i, j in tr.edges:
        bx.plot([p[i, 0], p[j, 0]], [p[i, 1], p[j, 1]], color="tab:orange", lw=2.5, alpha=0.35, zorder=1)
    bx.plot([], [], color="tab:orange", lw=2.5, alpha=0.35, label="graph edges")
    bx.set_aspect("equal", adjustable="datalim")
    bx.set_xlabel("x - centroid (m)")
    bx.set_ylabel("y - centroid (m)")
    bx.grid(True, lw=0.3, alpha=0.6)
    bx.legend(fontsize=7, loc="lower center", bbox_to_anchor=(0.5, 1.06), ncols=2, frameon=False)
    return _save(fig, path)


# ----------------------------------------------------------------------------------------------- one run


def fleet_norms(tr: Trace, *, path: Path, title: str) -> Path:
    """Every vessel overlaid: |e_i|, |z_i|, |v_hat_i - v_i|, |tau_i| (log axes)."""
    fig = _fig(13.0, 3.2)
    axs = fig.subplots(1, 4, sharex=True)
    keys = (("e", "(a) $|e_i|$ (m, rad)"), ("z", "(b) $|z_i|$ (m/s, rad/s)"),
            ("obs", r"(c) $|\hat v_i - v_i|$ (m/s, rad/s)"), ("tau", r"(d) $|\tau_i|$ (N, N m)"))
    for c, (k, lab) in enumerate(keys):
        ys = []
        for i in range(tr.n):
            y = _norm(getattr(tr, k)[:, i])
            ys.append(y)
            _logplot(axs[c], tr.t, y, color=VESSEL_COLORS[i % len(VESSEL_COLORS)], lw=0.8, alpha=0.85,
                     label=f"AUV {i + 1}")
        _finish_log(axs[c], ys)
        _mark_divergence(axs[c], tr)
        axs[c].set_title(lab, fontsize=10)
        axs[c].set_xlabel("t (s)")
        axs[c].grid(True, which="major", lw=0.3, alpha=0.6)
    axs[0].legend(fontsize=8, loc="upper right")
    fig.suptitle(title, fontsize=11)
    return _save(fig, path)


def vessel_components(tr: Trace, *, vessel: int, path: Path, title: str) -> Path:
    """One vessel, one run: |e_i| and the components of z_i, v_hat_i - v_i, tau_i."""
    return compare_vessel({tr.controller: tr}, vessel=vessel, path=path, title=title)


def theta_run_figure(tr: Trace, *, path: Path, title: str) -> Path | None:
    if tr.theta_err is None:
        return None
    fig = _fig(5.5, 3.3)
    ax = fig.add_subplot()
    for i in range(tr.n):
        col = VESSEL_COLORS[i % len(VESSEL_COLORS)]
        ax.plot(tr.t, tr.theta_err[:, i], color=col, lw=1.0, label=f"AUV {i + 1}: all 24")
        ax.plot(tr.t, tr.theta_err_gain[:, i], color=col, lw=0.8, ls="--", label=f"AUV {i + 1}: input gains")
    ax.set_ylim(bottom=0.0)
    ax.set_xlabel("t (s)")
    ax.set_ylabel(r"$|\hat\theta_i - \theta^*| \,/\, |\theta^*|$")
    ax.grid(True, lw=0.3, alpha=0.6)
    ax.legend(fontsize=6, ncols=2)
    ax.set_title(title, fontsize=10)
    return _save(fig, path)


def run_figures(res, run, *, out: Path, tag: str) -> list[Path]:
    """The PNGs of one run into `out`: {tag}_auv1.png, {tag}_fleet.png, {tag}_theta.png (if theta was
    recorded), {tag}_motion3d.png. Returns the paths written."""
    out = Path(out)
    tr = trace_of(res, run)
    what = f"{CTRL_NAMES.get(run.controller, run.controller)}, {run.case}, reference {run.reference}"
    if tr.diverged:
        what += f" ({tr.reason})"
    paths = [
        vessel_components(tr, vessel=0, path=out / f"{tag}_auv1.png", title=f"AUV 1: {what}"),
        fleet_norms(tr, path=out / f"{tag}_fleet.png", title=f"All vessels: {what}"),
    ]
    p = theta_run_figure(tr, path=out / f"{tag}_theta.png", title=f"Parameter error: {what}")
    if p is not None:
        paths.append(p)
    paths.append(motion_3d(tr, path=out / f"{tag}_motion3d.png", title=f"Motion: {what}"))
    return paths
