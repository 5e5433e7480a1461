"""The grid of a sweep: axes (`--grid NAME=V1,V2,...`), cells, task ids and file names."""

from __future__ import annotations

import itertools
import math
import re
from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class Axis:
    """One grid axis: a name and its values (labels as written, units included)."""

    name: str
    values: tuple[str, ...]


NETEM_AXES = ("delay", "jitter", "loss", "duplicate", "reorder", "rate")
OTHER_AXES = ("stale", "spacing", "input_delay")
AXIS_NAMES = NETEM_AXES + OTHER_AXES
_VALUE_RE = re.compile(r"^\s*([-+]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][-+]?[0-9]+)?)\s*([A-Za-z%]*)\s*$")


class SweepError(ValueError):
    """A bad sweep option (the message names it)."""


def parse_grid(text: str) -> Axis:
    """`NAME=V1,V2,...[UNIT]` -> Axis; a unit written on the last value applies to unit-less values."""
    name, eq, rest = text.partition("=")
    name = name.strip().lower()
    if not eq or not name:
        raise SweepError(f"--grid {text!r}: expected NAME=V1,V2,... (e.g. delay=0,50,100ms)")
    if name not in AXIS_NAMES:
        raise SweepError(f"--grid {text!r}: unknown axis {name!r} (one of {', '.join(AXIS_NAMES)})")
    raw = [v.strip() for v in rest.split(",")]
    if not raw or any(not v for v in raw):
        raise SweepError(f"--grid {text!r}: empty value")
    if name == "stale":
        from agents.neighbours import POLICIES

        for v in raw:
            if v not in POLICIES:
                raise SweepError(f"--grid {text!r}: stale policy must be one of {', '.join(POLICIES)}, got {v!r}")
        values = raw
    elif name == "input_delay":
        from fleet.run.scenario import MAX_INPUT_DELAY

        for v in raw:
            if not (v.isdigit() and int(v) <= MAX_INPUT_DELAY):
                raise SweepError(f"--grid {text!r}: input_delay is a whole number of control samples in "
                                 f"0..{MAX_INPUT_DELAY}, got {v!r}")
        values = [str(int(v)) for v in raw]
    elif name == "spacing":
        values = []
        for v in raw:
            try:
                f = float(v)
            except ValueError:
                f = math.nan
            if not (_VALUE_RE.match(v) and not _VALUE_RE.match(v).group(2) and math.isfinite(f) and f > 0):
                raise SweepError(f"--grid {text!r}: spacing is a scale factor > 0 without a unit, got {v!r}")
            values.append(v)
    else:
        parts = []
        for v in raw:
            m = _VALUE_RE.match(v)
            if m is None:
                raise SweepError(f"--grid {text!r}: bad value {v!r} (a number with an optional unit)")
            parts.append((m.group(1), m.group(2)))
        unit = parts[-1][1]
        values = [num + (u or unit) for num, u in parts]
    if len(set(values)) != len(values):
        raise SweepError(f"--grid {text!r}: a value is given twice")
    return Axis(name=name, values=tuple(values))


def cell_words(cell: dict[str, str], base: str = "") -> str:
    """The tc-netem words of one cell (for every link), plus `base` words."""
    words = []
    if "delay" in cell or "jitter" in cell:
        d = f"delay {cell.get('delay', '0ms')}"
        if "jitter" in cell:
            d += f" {cell['jitter']}"
        words.append(d)
    for name in ("loss", "duplicate", "reorder", "rate"):
        if name in cell:
            words.append(f"{name} {cell[name]}")
    if base.strip():
        words.append(base.strip())
    return " ".join(words)


def cells_of(axes: list[Axis]) -> list[dict[str, str]]:
    """The cartesian product of the axes, first axis slowest."""
    names = [a.name for a in axes]
    return [dict(zip(names, combo)) for combo in itertools.product(*(a.values for a in axes))]


def recording_path(*, out: str | Path, task: str) -> Path:
    """Where `--record` writes a task's recording: DIR/recordings/<task id, "/" as "__">.mcap."""
    return Path(out) / "recordings" / (re.sub(r"[^A-Za-z0-9_.=%-]", "_", task.replace("/", "__")) + ".mcap")


def task_id(*, cell: dict[str, str], controller: str, seed: int) -> str:
    """A task's stable name, e.g. "blc/seed=1/delay=50ms/loss=10%"."""
    return "/".join([controller, f"seed={seed}"] + [f"{k}={v}" for k, v in cell.items()])
