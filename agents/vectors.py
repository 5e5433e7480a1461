"""Named packed vectors: one declaration per element (name, size, unit, default, meaning) for each
flat float vector the compiled controller takes (its gains, its state, its diagnostics).

A `NamedVector` computes the offsets the compiled code uses (module-level integer constants, which
numba freezes at compile time: the same machine code as literal indices), packs a row from keyword
values with the declared defaults (the one source of the defaults: the scenario schema takes them
from here), views a row by name, and renders the table that the modules' docstrings show. Adding a
gain is one `Entry` line here, one constant and its use in `agents.controllers`.

Pure: numpy only.
"""

from __future__ import annotations

from collections.abc import Mapping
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


def with_names(vector: NamedVector, values: Mapping[str, object]) -> np.ndarray:
    """`NamedVector.pack` from a mapping (a table read from a file, say)."""
    return vector.pack(**dict(values))


GAINS = NamedVector("gains, per agent", (
    Entry("L", 6, "1/s", REQUIRED, "observer gain of the estimator (8a)"),
    Entry("P", 6, "-", REQUIRED, "adaptation gain of the estimator (8b)"),
    Entry("K1", 6, "1/s", REQUIRED, "consensus gain of the virtual control v^d (28)"),
    Entry("K2", 6, "1/s (x the robust term's unit)", REQUIRED, "gain of the robust term in tau (37), (51), (52)"),
    Entry("shunt_a", 1, "1/s", 10.0, "shunting model decay rate a (35)"),
    Entry("shunt_b", 1, "m/s", 50.0, "shunting model upper bound b (35)"),
    Entry("shunt_d", 1, "m/s", 50.0, "shunting model lower bound d (35)"),
    Entry("sat_width", 1, "m/s", 1.0, "LSMC boundary-layer width of sat(z) (52)"),
    Entry("gain_floor", 1, "1/kg", 0.002, "floor of the estimated input gains theta[4k+3] (the projection of 8b)"),
    Entry("law", 1, "code", REQUIRED, "the control law: blc 0, lc 1, lsmc 2 (`agents.controllers.LAWS`)"),
    Entry("dvd", 1, "code", 0.0, "v^d' analytic 0 or filtered 1 (`agents.controllers.DVD_MODES`)"),
    Entry("dvd_tau", 1, "s", 0.01, "time constant of the filtered v^d'"),
    Entry("tau_max", 1, "N, N m", float("inf"), "the vessel's actuator limit: tau is clipped to it"),
))

STATE = NamedVector("controller state, per agent", (
    Entry("v_hat", 6, "m/s, rad/s", 0.0, "observer state (8a); set from the first measurement"),
    Entry("theta", 24, "(see fleet.regression)", 0.0, "parameter estimates (8b), four per degree of freedom"),
    Entry("vartheta", 6, "m/s", 0.0, "shunting state (35), BLC's robust term"),
    Entry("prev_nu", 6, "m/s, rad/s", 0.0, "the previous sample's measured nu (the estimator's regressor)"),
    Entry("prev_tau", 6, "N, N m", 0.0, "the previous sample's applied tau (the estimator's regressor)"),
    Entry("started", 1, "flag", 0.0, "0 before the first sample, 1 after"),
    Entry("prev_vd", 6, "m/s, rad/s", 0.0, "the previous sample's v^d (the filtered v^d')"),
    Entry("dvd_filt", 6, "m/s^2, rad/s^2", 0.0, "the filtered v^d'"),
))

DIAG = NamedVector("diagnostics, per agent and sample", (
    Entry("e", 6, "m, rad", 0.0, "consensus error (24), as the agent computed it"),
    Entry("z", 6, "m/s, rad/s", 0.0, "z = nu - v^d"),
    Entry("vd", 6, "m/s, rad/s", 0.0, "virtual control v^d (28)"),
))
