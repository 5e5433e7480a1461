"""A sweep's results files: results.jsonl (the source of truth) and results.csv."""

from __future__ import annotations

import csv
import json
import os
from pathlib import Path
from typing import Any

from fleet.apps.sweep.executors import _SigintGuard
from fleet.apps.sweep.tasks import LINK_KEYS

RESULTS_JSONL = "results.jsonl"
RESULTS_CSV = "results.csv"
SWEEP_JSON = "sweep.json"
#: columns that depend on the machine, not on the task (left out when comparing results)
TIMING_KEYS = ("wall_s", "rtf", "task_wall_s")




def columns(axes: list[str]) -> list[str]:
    from fleet.run.metrics import METRIC_KEYS

    return (["task", "controller", "seed", *axes, "netem", "status", "error", *METRIC_KEYS, *LINK_KEYS,
             "engine", "task_wall_s"])


def _csv_value(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)
    return str(v)


class ResultStore:
    """DIR/results.jsonl (source of truth) and DIR/results.csv, appended one flushed row at a time."""

    def __init__(self, out: Path, axes: list[str]) -> None:
        self.out = out
        self.cols = columns(axes)
        self.jsonl_path = out / RESULTS_JSONL
        self.csv_path = out / RESULTS_CSV
        self.rows: list[dict] = self._load()
        self._sync_csv()
        self._jf = open(self.jsonl_path, "a", encoding="utf-8")
        self._cf = open(self.csv_path, "a", encoding="utf-8", newline="")
        self._cw = csv.writer(self._cf)

    def _load(self) -> list[dict]:
        if not self.jsonl_path.exists():
            return []
        data = self.jsonl_path.read_bytes()
        rows, good_end = [], 0
        pos = 0
        for line in data.splitlines(keepends=True):
            pos += len(line)
            if not line.endswith(b"\n"):
                break  # torn last line (killed while writing): drop it
            try:
                r = json.loads(line)
            except ValueError:
                break
            if isinstance(r, dict) and "task" in r:
                rows.append(r)
            good_end = pos
        if good_end != len(data):
            with open(self.jsonl_path, "r+b") as f:
                f.truncate(good_end)
        return rows

    def _sync_csv(self) -> None:
        """Keep the CSV equal to the JSON lines (rebuilt if a kill left them out of step)."""
        expect = [self.cols] + [[_csv_value(r.get(c)) for c in self.cols] for r in self.rows]
        if self.csv_path.exists():
            with open(self.csv_path, newline="", encoding="utf-8") as f:
                try:
                    have = list(csv.reader(f))
                except csv.Error:
                    have = None
            if have == expect:
                return
        with open(self.csv_path, "w", newline="", encoding="utf-8") as f:
            csv.writer(f).writerows(expect)

    def latest(self) -> dict[str, dict]:
        """Task id -> its newest row."""
        return {r["task"]: r for r in self.rows}

    def append(self, row: dict) -> None:
        """Write one row to both files; a Ctrl-C meanwhile is held until both are written."""
        with _SigintGuard(defer=True):
            self.rows.append(row)
            self._jf.write(json.dumps(row, allow_nan=True) + "\n")
            self._jf.flush()
            self._cw.writerow([_csv_value(row.get(c)) for c in self.cols])
            self._cf.flush()
            try:
                os.fsync(self._jf.fileno())
            except OSError:
                pass

    def close(self) -> None:
        self._jf.close()
        self._cf.close()


def read_rows(out: str | Path) -> list[dict]:
    """The rows of DIR/results.jsonl (complete lines only)."""
    p = Path(out) / RESULTS_JSONL
    rows = []
    for line in p.read_text().splitlines():
        try:
            rows.append(json.loads(line))
        except ValueError:
            pass
    return rows
