"""The acoustic-channel spacing figure of docs/paper-results.md from two `fleet sweep` directories.

  .venv/bin/python scripts/acoustic_figure.py ACOUSTIC_DIR IDEAL_DIR OUT.png [--edge 10]

ACOUSTIC_DIR: `fleet sweep scenarios/acoustic.toml --grid "spacing=..."` (the scenario's acoustic links);
IDEAL_DIR: the same command with `--netem clear` (ideal links). Plots the rms shape error over the last
5 s (mean over seeds, non-diverged runs) against the formation's edge length (spacing x EDGE m), one
panel per controller; a diverged cell is a cross at the top.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from fleet.apps.sweep import read_rows


def _series(rows: list[dict], controller: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    by: dict[float, list[dict]] = {}
    for r in rows:
        if r["controller"] == controller:
            by.setdefault(float(r["spacing"]), []).append(r)
    s = np.array(sorted(by))
    err = np.array([np.mean([r["rms_shape_error"] for r in by[x] if r["status"] == "ok"] or [np.nan]) for x in s])
    div = np.array([np.mean([r["status"] == "diverged" for r in by[x]]) for x in s])
    return s, err, div


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("acoustic")
    ap.add_argument("ideal")
    ap.add_argument("out")
    ap.add_argument("--edge", type=float, default=10.0, help="the scenario's edge length at spacing 1 (m)")
    a = ap.parse_args(argv)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = {"acoustic links": read_rows(a.acoustic), "ideal links": read_rows(a.ideal)}
    controllers = [c for c in ("blc", "lc", "lsmc") if any(r["controller"] == c for r in rows["acoustic links"])]
    fig, axs = plt.subplots(1, len(controllers), figsize=(4.2 * len(controllers), 3.6), sharey=True,
                            squeeze=False, layout="constrained")
    top = 1e3
    for ax, c in zip(axs[0], controllers):
        for (name, rs), style in zip(rows.items(), ("o-", "s--")):
            s, err, div = _series(rs, c)
            edge = s * a.edge
            line, = ax.plot(edge, np.clip(err, 1e-6, top), style, label=name, ms=4)
            bad = div > 0
            if bad.any():
                ax.plot(edge[bad], np.full(bad.sum(), top), "x", color=line.get_color(), ms=9, mew=2)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_ylim(1e-6, top * 2)
        ax.set_title(c.upper())
        ax.set_xlabel("formation edge (m)")
        ax.grid(True, which="both", alpha=0.3)
    axs[0][0].set_ylabel("rms shape error, last 5 s (m)\n(x at the top: diverged)")
    axs[0][0].legend(loc="upper left", fontsize=8)
    fig.suptitle("scenarios/acoustic.toml: 4 AUVs, square formation, 1 m/s, 25 kHz FSK modem (SL 130 dB, NL 70 dB)",
                 fontsize=9)
    fig.savefig(a.out, dpi=110)
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
