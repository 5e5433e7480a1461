"""Named packed vectors: one declaration per element (name, size, unit, default, meaning) of a flat
float vector that compiled code takes (issue 12; Drake's named vectors are the model).

A `NamedVector` computes the offsets the compiled code uses (module-level integer constants, which
numba freezes at compile time: the same machine code as literal indices), packs a row from keyword
values with the declared defaults (the one source of the defaults), views a row by name, and
renders the table a module's docstring shows. The declarations: `agents.vectors` (the controller's
gains, state and diagnostics), `plant.vectors` (the disturbance).

Foundation: numpy only, no project import.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: an entry without a default must be given to `NamedVector.pack`
REQUIRED = None


@dataclass(frozen=True)
class Entry:
    """One element of a packed vector: ``size`` floats named ``name`` (unit ``unit``)."""

    name: str
    size: int
    unit: str
    default: float | None
    """a scalar repeated over the entry's size, or REQUIRED"""
    doc: str


class NamedVector:
    """A flat float vector declared as consecutive named entries."""

    def __init__(self, title: str, entries: tuple[Entry, ...]) -> None:
        self.title = title
        self.entries = entries
        self._offset: dict[str, int] = {}
        k = 0
        for e in entries:
            if e.name in self._offset:
                raise ValueError(f"{title}: entry {e.name!r} declared twice")
            if e.size < 1:
                raise ValueError(f"{title}: entry {e.name!r} has size {e.size}")
            self._offset[e.name] = k
            k += e.size
        self.size = k
        self._by_name = {e.name: e for e in entries}

    def offset(self, name: str) -> int:
        """Index of the entry's first float."""
        return self._offset[name]

    def slice(self, name: str) -> slice:
        o = self._offset[name]
        return slice(o, o + self._by_name[name].size)

    def default(self, name: str) -> float | None:
        return self._by_name[name].default

    def pack(self, **values) -> np.ndarray:
        """One row (size,) from keyword values (scalars or arrays of the entry's size); entries not
        given take their default; a missing required entry or an unknown name is a ValueError."""
        unknown = sorted(set(values) - set(self._by_name))
        if unknown:
            raise ValueError(f"{self.title}: unknown entries {unknown}")
        row = np.empty(self.size)
        for e in self.entries:
            v = values.get(e.name, e.default)
            if v is None:
                raise ValueError(f"{self.title}: {e.name} ({e.unit}) must be given")
            arr = np.asarray(v, dtype=float)
            if arr.shape not in ((), (e.size,)):
                raise ValueError(f"{self.title}: {e.name} must be a scalar or {e.size} values, got shape {arr.shape}")
            row[self.slice(e.name)] = arr
        return row

    def view(self, row: np.ndarray) -> dict[str, np.ndarray | float]:
        """The entries of a row (or of the last axis of an array of rows) by name: views, not copies;
        a size-1 entry of a single row as a float."""
        out: dict[str, np.ndarray | float] = {}
        for e in self.entries:
            v = row[..., self.slice(e.name)]
            out[e.name] = float(v[0]) if (e.size == 1 and v.ndim == 1) else v
        return out

    def table(self) -> str:
        """The declaration as a text table (index, name, size, unit, default, meaning)."""
        lines = [f"{self.title} ({self.size} floats):", "", "| index | name | size | unit | default | meaning |",
                 "|---|---|---|---|---|---|"]
        for e in self.entries:
            o = self._offset[e.name]
            idx = str(o) if e.size == 1 else f"{o}:{o + e.size}"
            dflt = "required" if e.default is None else f"{e.default:g}"
            lines.append(f"| {idx} | {e.name} | {e.size} | {e.unit} | {dflt} | {e.doc} |")
        return "\n".join(lines)
