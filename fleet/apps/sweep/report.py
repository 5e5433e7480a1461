"""A sweep's summary (summary.md, summary.json) and heatmaps, from its rows."""

from __future__ import annotations

import json
import math
from collections.abc import Iterable
from pathlib import Path
from typing import NamedTuple

from fleet.apps.sweep.grid import Axis, cells_of

HEATMAPS = {
    "consensus_error": ("rms_consensus_error", "final rms consensus error |e|"),
    "shape_error": ("rms_shape_error", "final rms shape error (m)"),
    "divergence_rate": (None, "divergence rate"),
}




def _finite(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def aggregate(rows: Iterable[dict], *, axes: list[Axis], controllers: list[str]) -> list[dict]:
    """Per controller x cell (all axes): counts and mean/std of the final errors over seeds."""
    import numpy as np

    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        key = (r["controller"],) + tuple(str(r.get(a.name)) for a in axes)
        groups.setdefault(key, []).append(r)
    out = []
    for c in controllers:
        for cell in cells_of(axes):
            key = (c,) + tuple(cell[a.name] for a in axes)
            rs = groups.get(key, [])
            ok = [r for r in rs if r["status"] == "ok"]
            div = [r for r in rs if r["status"] == "diverged"]
            crashed = [r for r in rs if r["status"] == "crashed"]
            ent = {"controller": c, **cell, "runs": len(rs), "ok": len(ok), "diverged": len(div),
                   "crashed": len(crashed),
                   "divergence_rate": (len(div) / (len(ok) + len(div))) if (ok or div) else None}
            for metric in ("rms_consensus_error", "rms_shape_error", "convergence_time"):
                vals = np.array([r[metric] for r in ok if _finite(r.get(metric))], dtype=float)
                ent[f"{metric}_mean"] = float(vals.mean()) if vals.size else None
                ent[f"{metric}_std"] = float(vals.std()) if vals.size else None
                if metric == "convergence_time":
                    ent["converged"] = int(vals.size)
            ent["errors"] = sorted({r.get("error", "") for r in crashed if r.get("error")})
            out.append(ent)
    return out


def _grid_matrix(agg: list[dict], *, axes: list[Axis], controller: str, key: str):
    """(ny, nx) matrix of `key` for one controller over the first two axes, averaged over the rest."""
    import numpy as np

    xa = axes[0] if axes else None
    ya = axes[1] if len(axes) > 1 else None
    nx = len(xa.values) if xa else 1
    ny = len(ya.values) if ya else 1
    acc = [[[] for _ in range(nx)] for _ in range(ny)]
    for e in agg:
        if e["controller"] != controller:
            continue
        ix = xa.values.index(e[xa.name]) if xa else 0
        iy = ya.values.index(e[ya.name]) if ya else 0
        v = e.get(key)
        if _finite(v):
            acc[iy][ix].append(v)
    return np.array([[float(np.mean(c)) if c else np.nan for c in row] for row in acc])


class _Layout(NamedTuple):
    """A heatmap figure laid out by hand: its size (in) and its axes' rectangles (figure fractions)."""

    size: tuple[float, float]
    panels: list[tuple[float, float, float, float]]
    bar: tuple[float, float, float, float]
    title_y: float


def _layout(*, nx: int, ny: int, panels: int, ylabels: list[str]) -> _Layout:
    """The figure of `panels` heatmaps of nx x ny cells and a colour bar, laid out by hand rather than
    by matplotlib's constrained layout, which cost 0.25 s per figure (two measuring draws). In
    inches: the left margin follows the longest y tick label (~0.075 in per character at 10 pt); the
    top leaves room for the two-line title and the panel titles, the right for the bar's label."""
    left = 0.55 + 0.075 * max((len(t) for t in ylabels), default=1)
    pw, ph = 0.9 * nx + 0.6, 0.55 * ny + 0.2
    gap, bottom, top, bar_gap, bar, right = left, 0.62, 0.78, 0.25, 0.2, 1.05
    width = max(6.0, left + panels * pw + (panels - 1) * gap + bar_gap + bar + right)
    pw = (width - left - (panels - 1) * gap - bar_gap - bar - right) / panels  # a wide figure: wider panels
    height = bottom + ph + top
    rects = [((left + i * (pw + gap)) / width, bottom / height, pw / width, ph / height) for i in range(panels)]
    bar_x = left + panels * pw + (panels - 1) * gap + bar_gap
    return _Layout(size=(width, height), panels=rects,
                   bar=(bar_x / width, (bottom + 0.05 * ph) / height, bar / width, 0.9 * ph / height),
                   title_y=1.0 - 0.08 / height)


def load_plotting() -> None:
    """Import matplotlib (Agg) and pyplot, ~0.5 s: `heatmaps` does it, and a sweep does it in a
    thread while its workers run, where the parent process would otherwise wait idle."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot  # noqa: F401


def heatmaps(agg: list[dict], *, axes: list[Axis], controllers: list[str], out: Path, title: str) -> list[Path]:
    """The PNG heatmaps; returns their paths."""
    load_plotting()
    import matplotlib.pyplot as plt
    import numpy as np
    from matplotlib.colors import LogNorm, Normalize
    from matplotlib.ticker import FuncFormatter, NullFormatter

    files = []
    xa = axes[0] if axes else None
    ya = axes[1] if len(axes) > 1 else None
    rest = [a.name for a in axes[2:]]
    for name, (metric, label) in HEATMAPS.items():
        key = "divergence_rate" if metric is None else f"{metric}_mean"
        mats = [_grid_matrix(agg, axes=axes, controller=c, key=key) for c in controllers]
        allv = np.concatenate([m[np.isfinite(m)] for m in mats]) if mats else np.array([])
        if metric is None:
            norm, cmap = Normalize(0.0, 1.0), "Reds"
        elif allv.size and allv.min() > 0 and allv.max() / allv.min() > 20:
            norm, cmap = LogNorm(allv.min(), allv.max()), "viridis"
        else:
            hi = float(allv.max()) if allv.size else 1.0
            norm, cmap = Normalize(0.0, hi if hi > 0 else 1.0), "viridis"
        nx = mats[0].shape[1] if mats else 1
        ny = mats[0].shape[0] if mats else 1
        lay = _layout(nx=nx, ny=ny, panels=len(controllers), ylabels=list(ya.values) if ya else [""])
        fig = plt.figure(figsize=lay.size)
        im = None
        cm = plt.get_cmap(cmap).with_extremes(bad="0.85")
        for rect, c, mat in zip(lay.panels, controllers, mats):
            ax = fig.add_axes(rect)
            im = ax.imshow(np.ma.masked_invalid(mat), origin="lower", aspect="auto", cmap=cm, norm=norm)
            for iy in range(mat.shape[0]):
                for ix in range(mat.shape[1]):
                    v = mat[iy, ix]
                    if np.isfinite(v):
                        r, gr, b_, _ = cm(norm(v))
                        color = "k" if 0.299 * r + 0.587 * gr + 0.114 * b_ > 0.5 else "w"
                        txt = f"{v:.0%}" if metric is None else f"{v:.3g}"
                    else:
                        color, txt = "k", "n/a"
                    ax.text(ix, iy, txt, ha="center", va="center", fontsize=8, color=color)
            ax.set_title(c.upper(), fontsize=10)
            ax.set_xticks(range(nx), list(xa.values) if xa else [""])
            ax.set_yticks(range(ny), list(ya.values) if ya else [""])
            ax.set_xlabel(xa.name if xa else "")
            ax.set_ylabel(ya.name if ya else "")
        if im is not None:
            cb = fig.colorbar(im, cax=fig.add_axes(lay.bar), label=label)
            if isinstance(norm, LogNorm):  # plain numbers, not 10^k (mathtext), on the log bar
                cb.ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _pos: f"{v:g}"))
                cb.ax.yaxis.set_minor_formatter(NullFormatter())
        sub = f"{title}; mean over seeds" + (f" and {', '.join(rest)}" if rest else "")
        if metric is not None:
            sub += "; non-diverged runs (grey: none)"
        fig.suptitle(f"{label}\n{sub}", fontsize=9, y=lay.title_y, va="top")
        p = out / f"heatmap_{name}.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        files.append(p)
    return files


def _fmt(v, spec=".4g") -> str:
    return "—" if v is None else format(v, spec)


def write_summary(agg: list[dict], *, axes: list[Axis], controllers: list[str], config: dict, counts: dict,
                  out: Path) -> None:
    (out / "summary.json").write_text(json.dumps({"config": config, "counts": counts, "cells": agg}, indent=1) + "\n")
    names = [a.name for a in axes]
    lines = [f"# Sweep: {config['scenario_name']} ({config['case']}, reference {config['reference']})", "",
             f"t_end {config['t_end']} s, control rate {config['control_rate']} Hz, seeds "
             f"{config['base_seed']}..{config['base_seed'] + config['seeds'] - 1}, engine {config['engine']}"
             + (f", fixed netem words `{config['netem']}`" if config.get("netem") else ""), "",
             f"tasks {counts['tasks']}: ok {counts['ok']}, diverged {counts['diverged']}, crashed {counts['crashed']}"
             + (f", missing {counts['missing']}" if counts.get("missing") else ""), "",
             "Errors are over the last 5 s, means ± std over the non-diverged seeds; divergence rate = "
             "diverged / (ok + diverged).", ""]
    for c in controllers:
        lines += [f"## {c.upper()}", ""]
        head = names + ["runs", "ok", "div", "crash", "div rate", "rms consensus error", "rms shape error (m)",
                        "converged", "convergence time (s)"]
        lines.append("| " + " | ".join(head) + " |")
        lines.append("|" + "---|" * len(head))
        for e in agg:
            if e["controller"] != c:
                continue
            dr = e["divergence_rate"]
            row = [e[n] for n in names] + [
                str(e["runs"]), str(e["ok"]), str(e["diverged"]), str(e["crashed"]),
                "—" if dr is None else f"{dr:.0%}",
                f"{_fmt(e['rms_consensus_error_mean'])} ± {_fmt(e['rms_consensus_error_std'], '.2g')}",
                f"{_fmt(e['rms_shape_error_mean'])} ± {_fmt(e['rms_shape_error_std'], '.2g')}",
                f"{e['converged']}/{e['ok']}", _fmt(e["convergence_time_mean"], ".3g"),
            ]
            lines.append("| " + " | ".join(row) + " |")
        lines.append("")
    errs = [(e["controller"], {n: e[n] for n in names}, err) for e in agg for err in e["errors"]]
    if errs:
        lines += ["## Crashes", ""]
        lines += [f"- {c} {' '.join(f'{k}={v}' for k, v in cell.items())}: `{err}`" for c, cell, err in errs]
        lines.append("")
    (out / "summary.md").write_text("\n".join(lines))
