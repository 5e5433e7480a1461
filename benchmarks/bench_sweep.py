"""Sweep throughput: cells per minute of `fleet sweep` on the paper scenario, in-process vs lockstep.

Run: ``.venv/bin/python benchmarks/bench_sweep.py [--t-end 10] [--control-rate 100] [--jobs 2]
[--inprocess-cells 16] [--lockstep-cells 2] [--lockstep-jobs 1]``.

Every cell is one task (BLC, one seed) of the paper scenario, `--t-end` simulated seconds at
`--control-rate` Hz, links "delay D loss L" from a grid. Each figure is measured end to end through
`fleet.apps.sweep.main` into a fresh directory: worker start-up, numba cache loads, results files,
summary and heatmaps included (what a user waits for). The in-process sweep uses `--jobs` spawned
workers; lockstep runs `fleet run --mode lockstep` per cell (7 processes each) with `--lockstep-jobs`
cells at a time. Target (issue 4): in-process >= 10x the cells per minute of lockstep.
`--lockstep-cells 0` measures the in-process sweep only (for before/after comparisons of the engine:
run this same file against both trees; `--control-rate 1000` makes the cells engine-bound rather
than start-up-bound).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from fleet.apps import sweep

PAPER = Path(__file__).resolve().parents[1] / "scenarios" / "paper.toml"
DELAYS = ["0", "25", "50", "100", "150", "200", "300", "400"]
LOSSES = ["0", "10", "20", "30", "40", "50"]


def _grid(cells: int) -> list[str]:
    """--grid options with at least `cells` cells (delay x loss), trimmed to exactly `cells` if possible."""
    for nl in range(1, len(LOSSES) + 1):
        for nd in range(1, len(DELAYS) + 1):
            if nd * nl == cells:
                return ["--grid", f"delay={','.join(DELAYS[:nd])}ms", "--grid", f"loss={','.join(LOSSES[:nl])}%"]
    raise SystemExit(f"pick a cell count that is a product of <= {len(DELAYS)} delays and <= {len(LOSSES)} losses")


def measure(engine: str, cells: int, jobs: int, t_end: float, rate: float) -> tuple[float, float, dict]:
    """(cells per minute, wall seconds, status counts) of one sweep."""
    with tempfile.TemporaryDirectory(prefix=f"bench-sweep-{engine}-") as d:
        argv = [str(PAPER), *_grid(cells), "--controller", "blc", "--t-end", str(t_end), "--control-rate",
                str(rate), "--engine", engine, "--jobs", str(jobs), "--no-progress", "--out", d]
        t0 = time.perf_counter()
        code = sweep.main(argv)
        wall = time.perf_counter() - t0
        assert code == 0, f"fleet sweep exited with {code}"
        rows = sweep.read_rows(d)
        counts = {s: sum(r["status"] == s for r in rows) for s in sweep.STATUSES}
        assert len(rows) == cells, (len(rows), cells)
    return 60.0 * cells / wall, wall, counts


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--t-end", type=float, default=10.0)
    p.add_argument("--control-rate", type=float, default=100.0)
    p.add_argument("--jobs", type=int, default=2, help="in-process worker processes")
    p.add_argument("--inprocess-cells", type=int, default=16)
    p.add_argument("--lockstep-cells", type=int, default=2)
    p.add_argument("--lockstep-jobs", type=int, default=1)
    a = p.parse_args()
    print(f"paper scenario, {a.t_end:g} s per cell at {a.control_rate:g} Hz control, BLC, links delay x loss")
    res = {}
    for engine, cells, jobs in (("inprocess", a.inprocess_cells, a.jobs), ("lockstep", a.lockstep_cells, a.lockstep_jobs)):
        if cells == 0:
            continue
        cpm, wall, counts = measure(engine, cells, jobs, a.t_end, a.control_rate)
        res[engine] = cpm
        print(f"{engine:<10} jobs {jobs}: {cells:3d} cells in {wall:7.1f} s = {cpm:8.1f} cells/min "
              f"({wall / cells:6.2f} s/cell)  {counts}", flush=True)
    if "lockstep" not in res:
        return
    ratio = res["inprocess"] / res["lockstep"]
    print(f"ratio in-process / lockstep: {ratio:.1f}x (target >= 10x: {'met' if ratio >= 10 else 'NOT met'})")


if __name__ == "__main__":
    main()
