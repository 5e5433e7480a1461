"""Scenario files (TOML): schema, validation with errors that name the file and the field, and the
resolved arrays a run needs (shared by the single-process engine and the nodes).

The schema is a set of msgspec Structs (unknown fields are refused); msgspec reports the path of a
type error (`$.estimator.L[2]`), semantic checks (graph, gains, definiteness) name the field too.
"""

from __future__ import annotations

import json
import math
import os
import re
import stat
import tomllib
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Literal

import msgspec
import numpy as np

from agents.packing import initial_state, pack_gains
from agents.vectors import GAINS
from fleet.foundation.formation import laplacian, slot_offsets, undirected_edges
from fleet.foundation.reference import Trajectory
from plant.params import FleetPlantArrays, VesselParams
from plant.vectors import DISTURBANCE

from fleet.transport.options import RATE_MAX_HZ, SEED_MAX

CONTROLLERS = ("blc", "lc", "lsmc")
CASES = ("nominal", "disturbance", "noise")
REFERENCES = ("shared", "slots")


#: a scenario file larger than this is refused (bytes); so is anything that is not a regular file
MAX_FILE_BYTES = 1 << 20
#: most vessels a scenario may hold (the graph and Delta are N x N)
MAX_VESSELS = 1000
#: every number in a scenario file must be finite with |x| <= this (tau_max may also be +inf: no limit)
MAX_ABS = 1e12
#: most control samples of input delay (rates.input_delay, --input-delay)
MAX_INPUT_DELAY = 10000
#: most plant RK4 steps per control sample (plant_hz / control_hz)
MAX_SUBSTEPS = 1e6
#: L + B counts as singular when its smallest eigenvalue is below this times its largest
PD_RTOL = 1e-12
#: bytes one vessel-sample of a run's recording takes: `fleet.run.engine` keeps 8 (N x 6) float64 arrays
#: (eta, nu, tau, e, z, v_hat, vartheta, eta_d) and theta (N x 24); the plant node keeps fewer
RECORD_BYTES_PER_VESSEL_STEP = 8 * (8 * 6 + 24)
#: the default bound on a run's recording (bytes); FLEET_MAX_RECORD_GIB=X overrides it
MAX_RECORD_BYTES = 2 << 30


class ScenarioError(ValueError):
    """A scenario file or option is invalid; the message names the file and the field."""


def max_record_bytes() -> int:
    """The recording bound in bytes: FLEET_MAX_RECORD_GIB (GiB, a number > 0) or MAX_RECORD_BYTES."""
    text = os.environ.get("FLEET_MAX_RECORD_GIB")
    if not text:
        return MAX_RECORD_BYTES
    try:
        gib = float(text)
    except ValueError:
        gib = float("nan")
    if not (gib > 0 and math.isfinite(gib)):
        raise ScenarioError(f"FLEET_MAX_RECORD_GIB: expected a number of GiB > 0, got {text!r}")
    return int(gib * (1 << 30))


def _size(nbytes: float) -> str:
    for unit, scale in (("EiB", 1 << 60), ("PiB", 1 << 50), ("TiB", 1 << 40), ("GiB", 1 << 30), ("MiB", 1 << 20)):
        if nbytes >= scale:
            return f"{nbytes / scale:.3g} {unit}"
    return f"{nbytes / 1024:.3g} KiB"


def _field_path(path: str, key: object) -> str:
    k = str(key)
    if k.isidentifier():
        return f"{path}.{k}" if path else k
    return f"{path}.{json.dumps(k)}" if path else json.dumps(k)


def _check_numbers(src: str, obj: object, path: str = "") -> None:
    """Every float in the parsed file is finite with |x| <= MAX_ABS (tau_max may be +inf), every
    integer within +-2**63; the first offender is named with its path (`vessels[2].params.mass`)."""
    if isinstance(obj, bool) or obj is None or isinstance(obj, str):
        return
    if isinstance(obj, float):
        if path.endswith("tau_max") and obj == math.inf:
            return
        if not math.isfinite(obj):
            raise _err(src, path, f"must be a finite number, got {obj}")
        if abs(obj) > MAX_ABS:
            raise _err(src, path, f"|value| must be <= {MAX_ABS:g}, got {obj:g}")
        return
    if isinstance(obj, int):
        if abs(obj) > SEED_MAX:
            raise _err(src, path, f"integer out of range, got {obj}")
        return
    if isinstance(obj, msgspec.Struct):
        for name in obj.__struct_fields__:
            _check_numbers(src, getattr(obj, name), _field_path(path, name))
    elif isinstance(obj, dict):
        for k, v in obj.items():
            _check_numbers(src, v, _field_path(path, k))
    elif isinstance(obj, (list, tuple)):
        for k, v in enumerate(obj):
            _check_numbers(src, v, f"{path}[{k}]")


class _S(msgspec.Struct, forbid_unknown_fields=True, kw_only=True):
    pass


def _v6(*values: float) -> list[float]:
    return list(values)


class VesselTable(_S, kw_only=True):
    mass: float = 25.0
    inertia: list[float] = msgspec.field(default_factory=lambda: [25.0, 20.0, 30.0])
    added_mass: list[float] = msgspec.field(default_factory=lambda: _v6(-8, -6, -8, -25, -35, -30))
    damping: list[float] = msgspec.field(default_factory=lambda: _v6(-10, -8, -12, -0.35, -0.2, -0.25))
    weight: float = 0.0
    buoyancy: float = 0.0
    r_g: list[float] = msgspec.field(default_factory=lambda: [0.0, 0.0, 0.0])
    r_b: list[float] = msgspec.field(default_factory=lambda: [0.0, 0.0, 0.0])
    tau_max: float = math.inf


class VesselInit(_S, kw_only=True):
    eta0: list[float]
    nu0: list[float] = msgspec.field(default_factory=lambda: [0.0] * 6)
    name: str | None = None
    params: VesselTable | None = None


class GraphTable(_S, kw_only=True):
    edges: list[list[int]]
    weights: list[float] | None = None
    b: list[float]


class DeltaEntry(_S, kw_only=True):
    i: int
    j: int
    d: list[float]


class FormationTable(_S, kw_only=True):
    delta: list[DeltaEntry] = msgspec.field(default_factory=list)


class TrajectoryTable(_S, kw_only=True):
    kind: str = "paper"
    origin: list[float] = msgspec.field(default_factory=lambda: [0.0, 0.0, 0.0])
    velocity: list[float] = msgspec.field(default_factory=lambda: [1.0, 0.0, 0.0])
    radius: float = 20.0
    omega: float = 0.1
    climb: float = 0.0
    spacing: float = 10.0
    sharpness: float = 0.98
    attitude: list[float] = msgspec.field(default_factory=lambda: [0.0, 0.0, 0.0])


class EstimatorTable(_S, kw_only=True):
    L: list[float] = msgspec.field(default_factory=lambda: [100.0] * 6)
    P: list[float] = msgspec.field(default_factory=lambda: [0.1] * 6)
    theta0_gain: float = 0.02
    theta0_other: float = 0.0
    gain_floor: float = 0.002


class ControllerTable(_S, kw_only=True):
    """[controller.<law>]: the gains a scenario sets; the defaults are `agents.vectors.GAINS`'."""

    K1: list[float]
    K2: list[float]
    a: float = GAINS.default("shunt_a")
    b: float = GAINS.default("shunt_b")
    d: float = GAINS.default("shunt_d")
    sat_width: float = GAINS.default("sat_width")
    dvd: Literal["analytic", "filtered"] = "analytic"
    dvd_tau: float = GAINS.default("dvd_tau")


def _paper_gains() -> dict[str, ControllerTable]:
    return {
        "blc": ControllerTable(K1=_v6(15, 15, 15, 5, 5, 5), K2=_v6(1, 1, 1, 0.5, 0.5, 0.5)),
        "lc": ControllerTable(K1=_v6(25, 25, 25, 5, 5, 5), K2=_v6(10, 10, 10, 5, 5, 5)),
        "lsmc": ControllerTable(K1=_v6(15, 15, 15, 5, 5, 5), K2=_v6(60, 60, 60, 15, 15, 15)),
    }


class RatesTable(_S, kw_only=True):
    plant_hz: float = 1000.0
    control_hz: float = 1000.0
    input_delay: int = 0
    """control samples between a measurement and the tau it makes acting on the plant (0: tau_k acts
    over [t_k, t_k+1), as the paper); d > 0: tau computed at t_k acts over [t_k+d, t_k+d+1), zero before"""


class DisturbanceTable(_S, kw_only=True):
    kind: Literal["none", "periodic", "constant", "current"] = "none"
    amplitude: list[float] = msgspec.field(default_factory=lambda: [0.0] * 6)
    omega: float = 1.0
    phase: list[float] = msgspec.field(default_factory=lambda: [0.0] * 6)
    constant: list[float] = msgspec.field(default_factory=lambda: [0.0] * 6)
    current: list[float] = msgspec.field(default_factory=lambda: [0.0] * 3)


class NoiseTable(_S, kw_only=True):
    sigma_eta: float | list[float] = 0.0
    sigma_nu: float | list[float] = 0.0


class CaseTable(_S, kw_only=True):
    disturbance: DisturbanceTable | None = None
    noise: NoiseTable | None = None


class StaleTable(_S, kw_only=True):
    policy: Literal["hold", "predict", "drop"] = "hold"
    timeout: float = 0.5
    per_agent: dict[str, Literal["hold", "predict", "drop"]] = msgspec.field(default_factory=dict)


class NetemTable(_S, kw_only=True):
    default: str = ""
    links: dict[str, str] = msgspec.field(default_factory=dict)


FAULT_ACTIONS = ("kill", "stop", "cont", "restart")
#: a ``restart`` fault's default downtime, s (lockstep/engine: back at the first sample >= at + down;
#: realtime: the earliest restart, the new process's start-up comes on top)
DEFAULT_RESTART_DOWN_S = 1.0


class Fault(_S, kw_only=True):
    """One entry of the fault schedule ``[[faults]]``: at ``at`` simulated seconds, either a link
    change (``link`` = "i->j", "i<->j" or "all"; ``netem`` = the words of `fleet netem set`, e.g.
    "cut", "clear", "loss 30%") or a node action (``node`` = "agent<i>"; ``action`` = kill | stop |
    cont | restart; ``down`` = a restart's downtime, s). In lockstep and in the engine a node fault
    is an agent outage on the sample grid (`fleet.run.outages`), exact and reproducible; in realtime it
    is the signal, sent when the run's clock passes ``at``."""

    at: float
    link: str = ""
    netem: str = ""
    node: str = ""
    action: str = ""
    down: float = DEFAULT_RESTART_DOWN_S

    def update_text(self) -> str:
        """A link fault as a live update ("2->3: cut", "*: clear") for `LinkBus.apply_update`."""
        return f"{'*' if self.link in ('all', '*') else self.link}: {self.netem}"


class ScenarioFile(_S, kw_only=True):
    name: str
    description: str = ""
    seed: int = 0
    t_end: float = 20.0
    reference: Literal["shared", "slots"] = "shared"
    rates: RatesTable = msgspec.field(default_factory=RatesTable)
    vessel: VesselTable = msgspec.field(default_factory=VesselTable)
    vessels: list[VesselInit]
    graph: GraphTable
    formation: FormationTable = msgspec.field(default_factory=FormationTable)
    trajectory: TrajectoryTable = msgspec.field(default_factory=TrajectoryTable)
    estimator: EstimatorTable = msgspec.field(default_factory=EstimatorTable)
    controller: dict[str, ControllerTable] = msgspec.field(default_factory=_paper_gains)
    cases: dict[str, CaseTable] = msgspec.field(default_factory=dict)
    stale: StaleTable = msgspec.field(default_factory=StaleTable)
    netem: NetemTable = msgspec.field(default_factory=NetemTable)
    faults: list[Fault] = msgspec.field(default_factory=list)


@dataclass(frozen=True)
class Scenario:
    """A validated scenario: the file's content plus the derived arrays (0-based vessel index)."""

    source: str
    file: ScenarioFile
    vessels: tuple[VesselParams, ...]
    eta0: np.ndarray
    nu0: np.ndarray
    adjacency: np.ndarray
    b: np.ndarray
    delta: np.ndarray
    trajectory: Trajectory

    @property
    def n(self) -> int:
        """Number of vessels."""
        return len(self.vessels)

    @property
    def edges(self) -> list[tuple[int, int]]:
        """Undirected edges (i < j, 0-based)."""
        return undirected_edges(adjacency=self.adjacency)

    def with_delta(self, delta: np.ndarray) -> "Scenario":
        """A copy with new formation offsets (validated antisymmetric)."""
        d = np.asarray(delta, dtype=float)
        if d.shape != self.delta.shape or not np.all(np.isfinite(d)):
            raise ScenarioError(f"formation: delta must be finite with shape {self.delta.shape}")
        if not np.allclose(d, -np.swapaxes(d, 0, 1)):
            raise ScenarioError("formation: Delta_ji must equal -Delta_ij")
        return replace(self, delta=d)


def _err(src: str, field: str, msg: str) -> ScenarioError:
    return ScenarioError(f"{src}: {field}: {msg}")


def _vec(src: str, field: str, values, n: int, *, positive: bool = False, nonneg: bool = False) -> np.ndarray:
    arr = np.asarray(values, dtype=float)
    if arr.shape != (n,):
        raise _err(src, field, f"expected {n} values, got {len(values)}")
    if not np.all(np.isfinite(arr)):
        raise _err(src, field, "values must be finite")
    if positive and np.any(arr <= 0):
        raise _err(src, field, f"every value must be > 0 (positive definite), got {arr.tolist()}")
    if nonneg and np.any(arr < 0):
        raise _err(src, field, f"every value must be >= 0, got {arr.tolist()}")
    return arr


def _vessel_params(src: str, field: str, t: VesselTable) -> VesselParams:
    vp = VesselParams(
        mass=t.mass,
        inertia=tuple(_vec(src, f"{field}.inertia", t.inertia, 3, positive=True)),
        added_mass=tuple(_vec(src, f"{field}.added_mass", t.added_mass, 6)),
        damping=tuple(_vec(src, f"{field}.damping", t.damping, 6)),
        weight=t.weight,
        buoyancy=t.buoyancy,
        r_g=tuple(_vec(src, f"{field}.r_g", t.r_g, 3)),
        r_b=tuple(_vec(src, f"{field}.r_b", t.r_b, 3)),
        tau_max=t.tau_max,
    )
    if not t.mass > 0:
        raise _err(src, f"{field}.mass", f"must be > 0, got {t.mass}")
    try:
        vp.validate(where=field)
    except ValueError as exc:
        raise ScenarioError(f"{src}: {exc}") from None
    return vp


def parse_scenario(text: str, *, source: str = "<scenario>") -> Scenario:
    """Parse and validate scenario TOML text; raises ScenarioError naming the source and field."""
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{source}: not valid TOML: {exc}") from None
    for table, typ in (("controller", ControllerTable), ("cases", CaseTable)):
        entries = raw.get(table)
        if isinstance(entries, dict):  # name the entry: msgspec reports dict values as `table[...]`
            for name, value in entries.items():
                try:
                    msgspec.convert(value, typ)
                except msgspec.ValidationError as exc:
                    msg = str(exc)
                    what, _, where = msg.partition(" - at `$")
                    where = where.rstrip("`").lstrip(".")
                    path = f"{table}.{name}" + (f".{where}" if where and not where.startswith("[") else where)
                    raise ScenarioError(f"{source}: {path}: {what}") from None
    try:
        f = msgspec.convert(raw, ScenarioFile)
    except msgspec.ValidationError as exc:
        msg = str(exc)
        if " - at `$." in msg:
            what, where = msg.split(" - at `$.", 1)
            raise ScenarioError(f"{source}: {where.rstrip('`')}: {what}") from None
        raise ScenarioError(f"{source}: {msg}") from None
    src = source
    n = len(f.vessels)
    if n < 1:
        raise _err(src, "vessels", "at least one vessel is required")
    if n > MAX_VESSELS:
        raise _err(src, "vessels", f"at most {MAX_VESSELS} vessels, got {n}")
    _check_numbers(src, f)
    if not 0 <= f.seed <= SEED_MAX:
        raise _err(src, "seed", f"must be an integer in 0..2**63-1, got {f.seed}")
    if not f.t_end > 0:
        raise _err(src, "t_end", f"must be > 0, got {f.t_end}")
    for name in ("plant_hz", "control_hz"):
        val = getattr(f.rates, name)
        if not 0 < val <= RATE_MAX_HZ:
            raise _err(src, f"rates.{name}", f"must be > 0 and <= {RATE_MAX_HZ:g} Hz, got {val:g}")
    if not 0 <= f.rates.input_delay <= MAX_INPUT_DELAY:
        raise _err(src, "rates.input_delay", f"must be an integer in 0..{MAX_INPUT_DELAY} control samples, "
                   f"got {f.rates.input_delay}")
    ratio = f.rates.plant_hz / f.rates.control_hz
    if not ratio <= MAX_SUBSTEPS:
        raise _err(src, "rates", f"at most {MAX_SUBSTEPS:g} plant steps per control sample, got "
                   f"plant_hz / control_hz = {ratio:g}")
    if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
        raise _err(src, "rates", "plant_hz must be an integer multiple of control_hz "
                   f"(got plant_hz {f.rates.plant_hz:g}, control_hz {f.rates.control_hz:g})")
    default = _vessel_params(src, "vessel", f.vessel)
    vessels, eta0, nu0 = [], np.zeros((n, 6)), np.zeros((n, 6))
    for k, v in enumerate(f.vessels):
        where = f"vessels[{k}]"
        vessels.append(default if v.params is None else _vessel_params(src, f"{where}.params", v.params))
        eta0[k] = _vec(src, f"{where}.eta0", v.eta0, 6)
        nu0[k] = _vec(src, f"{where}.nu0", v.nu0, 6)
        if abs(math.cos(eta0[k, 4])) < 1e-3:
            raise _err(src, f"{where}.eta0", "pitch at +-90 deg: the Euler-angle Jacobian is singular there")
    # graph
    adj = np.zeros((n, n))
    weights = f.graph.weights if f.graph.weights is not None else [1.0] * len(f.graph.edges)
    if len(weights) != len(f.graph.edges):
        raise _err(src, "graph.weights", f"expected {len(f.graph.edges)} weights (one per edge), got {len(weights)}")
    seen_edges: dict[frozenset, int] = {}
    for k, (edge, w) in enumerate(zip(f.graph.edges, weights)):
        if len(edge) != 2:
            raise _err(src, f"graph.edges[{k}]", f"an edge is [i, j], got {edge}")
        i, j = edge
        if not (1 <= i <= n and 1 <= j <= n) or i == j:
            raise _err(src, f"graph.edges[{k}]", f"vessel ids must be distinct and in 1..{n}, got {edge}")
        first = seen_edges.setdefault(frozenset((i, j)), k)
        if first != k:
            raise _err(src, f"graph.edges[{k}]", f"edge {edge} is given twice (also graph.edges[{first}] = "
                       f"{f.graph.edges[first]}; edges are undirected: give each pair once, with one weight)")
        if not w > 0:
            raise _err(src, f"graph.weights[{k}]", f"must be > 0, got {w}")
        adj[i - 1, j - 1] = adj[j - 1, i - 1] = w
    b = _vec(src, "graph.b", f.graph.b, n, nonneg=True)
    _check_definite(src, adj, b)
    # formation
    delta = np.zeros((n, n, 6))
    seen_delta: dict[frozenset, int] = {}
    for k, d in enumerate(f.formation.delta):
        where = f"formation.delta[{k}]"
        if not (1 <= d.i <= n and 1 <= d.j <= n) or d.i == d.j:
            raise _err(src, where, f"i, j must be distinct vessel ids in 1..{n}")
        first = seen_delta.setdefault(frozenset((d.i, d.j)), k)
        if first != k:
            raise _err(src, where, f"the pair ({d.i}, {d.j}) is given twice (also formation.delta[{first}]; "
                       "Delta_ji = -Delta_ij follows from one entry)")
        if frozenset((d.i, d.j)) not in seen_edges:
            raise _err(src, where, f"({d.i}, {d.j}) is not an edge of graph.edges (a Delta on a non-edge would "
                       "never be used)")
        if len(d.d) not in (3, 6):
            raise _err(src, f"{where}.d", f"expected 3 (position) or 6 values, got {len(d.d)}")
        vec = np.zeros(6)
        vec[: len(d.d)] = d.d
        if not np.all(np.isfinite(vec)):
            raise _err(src, f"{where}.d", "values must be finite")
        delta[d.i - 1, d.j - 1] = vec
        delta[d.j - 1, d.i - 1] = -vec
    tt = f.trajectory
    traj = Trajectory(
        kind=tt.kind,
        origin=tuple(_vec(src, "trajectory.origin", tt.origin, 3)),
        velocity=tuple(_vec(src, "trajectory.velocity", tt.velocity, 3)),
        radius=tt.radius,
        omega=tt.omega,
        climb=tt.climb,
        spacing=tt.spacing,
        sharpness=tt.sharpness,
        attitude=tuple(_vec(src, "trajectory.attitude", tt.attitude, 3)),
    )
    try:
        traj.validate()
    except ValueError as exc:
        raise ScenarioError(f"{src}: {exc}") from None
    e = f.estimator
    _vec(src, "estimator.L", e.L, 6, positive=True)
    _vec(src, "estimator.P", e.P, 6, positive=True)
    if not e.gain_floor > 0:
        raise _err(src, "estimator.gain_floor", f"must be > 0, got {e.gain_floor}")
    if not e.theta0_gain >= e.gain_floor:
        raise _err(src, "estimator.theta0_gain", "must be >= gain_floor")
    for law in CONTROLLERS:
        if law not in f.controller:
            raise _err(src, f"controller.{law}", "missing gains for this controller")
    for law, c in f.controller.items():
        if law not in CONTROLLERS:
            raise _err(src, f"controller.{law}", f"unknown controller (one of {', '.join(CONTROLLERS)})")
        _vec(src, f"controller.{law}.K1", c.K1, 6, positive=True)
        _vec(src, f"controller.{law}.K2", c.K2, 6, positive=True)
        for nm in ("a", "b", "d", "sat_width", "dvd_tau"):
            if not getattr(c, nm) > 0:
                raise _err(src, f"controller.{law}.{nm}", f"must be > 0, got {getattr(c, nm)}")
    for cname, case in f.cases.items():
        if cname not in CASES:
            raise _err(src, f"cases.{cname}", f"unknown case (one of {', '.join(CASES)})")
        if case.disturbance is not None:
            _vec(src, f"cases.{cname}.disturbance.amplitude", case.disturbance.amplitude, 6)
            _vec(src, f"cases.{cname}.disturbance.phase", case.disturbance.phase, 6)
            _vec(src, f"cases.{cname}.disturbance.constant", case.disturbance.constant, 6)
            _vec(src, f"cases.{cname}.disturbance.current", case.disturbance.current, 3)
        if case.noise is not None:
            for nm in ("sigma_eta", "sigma_nu"):
                val = getattr(case.noise, nm)
                arr = np.full(6, val) if isinstance(val, (int, float)) else np.asarray(val, float)
                _vec(src, f"cases.{cname}.noise.{nm}", arr.tolist(), 6, nonneg=True)
    if not f.stale.timeout > 0:
        raise _err(src, "stale.timeout", "must be > 0")
    for key in f.stale.per_agent:
        if not key.isdigit() or not 1 <= int(key) <= n:
            raise _err(src, f"stale.per_agent.{key}", f"keys are vessel ids 1..{n}")
    sc = Scenario(
        source=src, file=f, vessels=tuple(vessels), eta0=eta0, nu0=nu0, adjacency=adj, b=b, delta=delta, trajectory=traj
    )
    if f.reference == "slots":
        _check_slots(sc)
    if f.netem.default or f.netem.links:
        _check_netem(sc)
    _check_faults(sc)
    return sc


def _check_faults(sc: Scenario) -> None:
    """Each [[faults]] entry: a finite time within the run's reach, exactly one of link/node, a
    link spec that parses (the bad word named) and names vessels of this fleet, a known action."""
    for k, ft in enumerate(sc.file.faults):
        _check_fault(ft, n=sc.n, label=lambda field, k=k: f"{sc.source}: faults[{k}]{'.' + field if field else ''}")


def _check_fault(ft: Fault, *, n: int, label) -> None:
    """One fault entry; label(field) names it in the error ("" = the entry itself)."""
    if not (math.isfinite(ft.at) and ft.at >= 0):
        raise ScenarioError(f"{label('at')}: must be a finite time >= 0 s, not {ft.at}")
    if bool(ft.link) == bool(ft.node):
        raise ScenarioError(f"{label('')}: give either link (with netem) or node (with action)")
    if ft.link:
        if not ft.netem.strip():
            raise ScenarioError(f"{label('netem')}: the link change, e.g. \"cut\", \"clear\" or \"loss 30%\"")
        try:
            from netem.spec import parse_netem_spec

            parse_netem_spec(ft.update_text()).check_vessels(n_vessels=n)
        except ValueError as exc:
            raise ScenarioError(f"{label('')}: {exc}") from None
    else:
        m = re.fullmatch(r"agent([0-9]+)", ft.node)
        if m is None or not 1 <= int(m.group(1)) <= n:
            raise ScenarioError(f"{label('node')}: \"agent<i>\" with i in 1..{n}, not {ft.node!r}")
        if ft.action not in FAULT_ACTIONS:
            raise ScenarioError(f"{label('action')}: one of {', '.join(FAULT_ACTIONS)}, not {ft.action!r}")
        if not (math.isfinite(ft.down) and ft.down >= 0):
            raise ScenarioError(f"{label('down')}: must be a finite downtime >= 0 s, not {ft.down}")
        if ft.down != DEFAULT_RESTART_DOWN_S and ft.action != "restart":
            raise ScenarioError(f"{label('down')}: is a restart's downtime; action {ft.action!r} takes none")


FAULT_TEXT_HELP = ('"AT TARGET WORDS": AT simulated s; TARGET agent<i> with WORDS kill | stop | cont | '
                   'restart [down=S], or a link i->j, i<->j or all with WORDS the words of `fleet netem set` '
                   '(cut, clear, "loss 30%%", ...); e.g. "5 agent3 restart down=1", "2.5 2<->3 cut"')


def fault_from_text(text: str) -> Fault:
    """A fault schedule entry from the command line (``--fault``, FAULT_TEXT_HELP); ScenarioError
    naming the text when it does not parse (the entry is checked against a fleet by `with_faults`)."""
    words = text.split()
    where = f"--fault {text!r}"
    if len(words) < 3:
        raise ScenarioError(f"{where}: expected {FAULT_TEXT_HELP}")
    at_txt = words[0][:-1] if words[0].endswith("s") else words[0]
    try:
        at = float(at_txt)
    except ValueError:
        raise ScenarioError(f"{where}: at: a time in s, not {words[0]!r}") from None
    target, rest = words[1], words[2:]
    if target.startswith("agent"):
        down = DEFAULT_RESTART_DOWN_S
        if len(rest) == 2 and rest[1].startswith("down="):
            txt = rest[1][len("down="):]
            try:
                down = float(txt[:-1] if txt.endswith("s") else txt)
            except ValueError:
                raise ScenarioError(f"{where}: down: a downtime in s, not {txt!r}") from None
        elif len(rest) != 1:
            raise ScenarioError(f"{where}: after {target}: an action (kill, stop, cont, restart [down=S]), not "
                                f"{' '.join(rest)!r}")
        return Fault(at=at, node=target, action=rest[0], down=down)
    return Fault(at=at, link=target, netem=" ".join(rest))


def with_faults(sc: Scenario, *, texts) -> Scenario:
    """The scenario with the command line's ``--fault`` entries added to its [[faults]] (each
    checked as a scenario entry is, the error naming the --fault text)."""
    if not texts:
        return sc
    import dataclasses

    added = []
    for text in texts:
        ft = fault_from_text(text)
        _check_fault(ft, n=sc.n, label=lambda field, text=text: f"--fault {text!r}{': ' + field if field else ''}")
        added.append(ft)
    return dataclasses.replace(sc, file=msgspec.structs.replace(sc.file, faults=[*sc.file.faults, *added]))


def link_schedule(sc: Scenario) -> list[tuple[float, str]]:
    """The scenario's link faults as [(t s, live update text)], in time order (stable)."""
    return sorted(((ft.at, ft.update_text()) for ft in sc.file.faults if ft.link), key=lambda p: p[0])


def node_faults(sc: Scenario) -> list[Fault]:
    """The scenario's node faults, in time order (stable)."""
    return sorted((ft for ft in sc.file.faults if ft.node), key=lambda ft: ft.at)


def _components(adj: np.ndarray) -> list[list[int]]:
    n = adj.shape[0]
    comp = [-1] * n
    out: list[list[int]] = []
    for s in range(n):
        if comp[s] >= 0:
            continue
        comp[s] = len(out)
        members, todo = [s], [s]
        while todo:
            i = todo.pop()
            for j in np.nonzero(adj[i] > 0)[0]:
                if comp[int(j)] < 0:
                    comp[int(j)] = comp[s]
                    members.append(int(j))
                    todo.append(int(j))
        out.append(sorted(members))
    return out


def _check_definite(src: str, adj: np.ndarray, b: np.ndarray) -> None:
    """L + B must be positive definite: each connected component needs a vessel with b_i > 0, and
    the matrix must not be numerically singular (weights and b over too many orders of magnitude)."""
    lonely = [c for c in _components(adj) if not np.any(b[c] > 0)]
    if lonely:
        ids = ", ".join(str(i + 1) for i in lonely[0])
        if len(lonely[0]) == adj.shape[0]:
            why = "no vessel has b_i > 0"
        else:
            why = f"the graph is disconnected and the component of vessels {ids} has no b_i > 0"
        raise _err(src, "graph", f"L + B is not positive definite ({why}; every connected component needs "
                   "a vessel with b_i > 0)")
    ev = np.linalg.eigvalsh(laplacian(adjacency=adj) + np.diag(b))
    if not ev.min() > PD_RTOL * ev.max():
        raise _err(src, "graph", f"L + B is numerically singular (eigenvalues {ev.min():.3g} .. {ev.max():.3g}: "
                   f"graph.weights and graph.b span more than {1 / PD_RTOL:.0e} in ratio)")


def _check_slots(sc: Scenario) -> None:
    try:
        slot_offsets(delta=sc.delta, adjacency=sc.adjacency)
    except ValueError as exc:
        raise _err(sc.source, "formation.delta", str(exc)) from None


def _check_netem(sc: Scenario) -> None:
    try:
        from netem.spec import NetemSpec

        NetemSpec.from_toml_dict({"default": sc.file.netem.default, "links": dict(sc.file.netem.links)})
    except ImportError:  # pragma: no cover - netem package is part of the distribution
        return
    except ValueError as exc:  # names the field: netem.links."2->3": ...
        msg = str(exc)
        raise ScenarioError(f"{sc.source}: {msg}" if msg.startswith("netem") else f"{sc.source}: netem: {msg}") from None
    for key, text in sc.file.netem.links.items():
        try:
            NetemSpec.from_toml_dict({"links": {key: text}}).check_vessels(n_vessels=sc.n)
        except ValueError as exc:
            raise _err(sc.source, f"netem.links.{json.dumps(key)}", str(exc)) from None


def read_scenario_text(path: str | Path) -> str:
    """The text of a scenario file: a regular file of at most MAX_FILE_BYTES, UTF-8 (ScenarioError
    naming the file otherwise: /dev/zero, a FIFO or a directory is refused, not read)."""
    p = Path(path)
    try:
        st = os.stat(p)
        if not stat.S_ISREG(st.st_mode):
            raise ScenarioError(f"{p}: not a regular file")
        if st.st_size > MAX_FILE_BYTES:
            raise ScenarioError(f"{p}: too large ({_size(st.st_size)}; a scenario file is at most "
                                f"{_size(MAX_FILE_BYTES)})")
        with open(p, "rb") as fh:
            data = fh.read(MAX_FILE_BYTES + 1)
    except OSError as exc:
        raise ScenarioError(f"{p}: cannot read: {exc.strerror or exc}") from None
    if len(data) > MAX_FILE_BYTES:
        raise ScenarioError(f"{p}: too large (a scenario file is at most {_size(MAX_FILE_BYTES)})")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ScenarioError(f"{p}: not UTF-8 text (byte 0x{data[exc.start]:02x} at offset {exc.start}): "
                            "a scenario is a TOML file") from None


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario file."""
    p = Path(path)
    return parse_scenario(read_scenario_text(p), source=str(p))


@dataclass(frozen=True)
class RunSpec:
    """Everything one run needs, resolved: which controller, case, reference, rates and seed."""

    scenario: Scenario
    controller: str
    case: str
    reference: str
    t_end: float
    control_hz: float
    plant_hz: float
    seed: int
    gains: np.ndarray
    """(N x GAIN_SIZE) per-agent gain rows."""
    state0: np.ndarray
    """(N x STATE_SIZE) per-agent initial controller state."""
    plant: FleetPlantArrays
    dist: np.ndarray
    """(19,) packed disturbance [amplitude, phase, constant, omega]."""
    current: np.ndarray
    """(3,) Earth-frame current velocity (m/s)."""
    sigma: np.ndarray
    """(12,) sensor noise sigma for [eta, nu]."""
    offsets: np.ndarray
    """(N x 6) per-vessel reference offset h_i (zeros for 'shared')."""
    theta_star: np.ndarray
    """(N x 24) true regression parameters (for metrics only, never given to an agent)."""
    input_delay: int = 0
    """control samples between a measurement and the tau it makes acting on the plant (rates.input_delay)."""

    @property
    def n(self) -> int:
        return self.scenario.n

    @property
    def h(self) -> float:
        """Control period (s)."""
        return 1.0 / self.control_hz

    @property
    def substeps(self) -> int:
        """Plant RK4 steps per control sample."""
        return max(1, int(round(self.plant_hz / self.control_hz)))

    @property
    def steps(self) -> int:
        """Number of control samples in [0, t_end)."""
        return int(round(self.t_end * self.control_hz))

    def reference_at(self, t: float) -> np.ndarray:
        """(N x 3 x 6): eta_i^d, eta_i^d', eta_i^d'' for every vessel at t (s)."""
        r = self.scenario.trajectory(t)
        out = np.repeat(r[None], self.n, axis=0)
        out[:, 0, :] += self.offsets
        return out


def configure(
    sc: Scenario,
    *,
    controller: str = "blc",
    case: str = "nominal",
    reference: str | None = None,
    t_end: float | None = None,
    control_hz: float | None = None,
    seed: int | None = None,
    input_delay: int | None = None,
) -> RunSpec:
    """Resolve a run of scenario `sc` (None keeps the scenario's own value; input_delay in control samples)."""
    src = sc.source
    if controller not in CONTROLLERS:
        raise ScenarioError(f"--controller: must be one of {', '.join(CONTROLLERS)}, got {controller!r}")
    if case not in CASES:
        raise ScenarioError(f"--case: must be one of {', '.join(CASES)}, got {case!r}")
    ref = reference or sc.file.reference
    if ref not in REFERENCES:
        raise ScenarioError(f"--reference: must be shared or slots, got {ref!r}")
    t_opt = "--t-end" if t_end is not None else f"{src}: t_end"
    c_opt = "--control-rate" if control_hz is not None else f"{src}: rates.control_hz"
    t_end = sc.file.t_end if t_end is None else float(t_end)
    if not (t_end > 0 and math.isfinite(t_end)):
        raise ScenarioError(f"{t_opt}: must be a finite number of seconds > 0, got {t_end:g}")
    chz = sc.file.rates.control_hz if control_hz is None else float(control_hz)
    phz = sc.file.rates.plant_hz
    if not (0 < chz <= RATE_MAX_HZ):
        raise ScenarioError(f"{c_opt}: must be > 0 and <= {RATE_MAX_HZ:g} Hz, got {chz:g}")
    ratio = phz / chz
    if not ratio <= MAX_SUBSTEPS:
        raise ScenarioError(f"{c_opt}: {chz:g} Hz is more than {MAX_SUBSTEPS:g} plant steps per control sample "
                            f"(the plant runs at {phz:g} Hz, {src}: rates.plant_hz)")
    if chz > phz * (1 + 1e-12) or abs(ratio - round(ratio)) > 1e-9:
        raise ScenarioError(
            f"{c_opt}: {chz:g} Hz does not divide the plant rate {phz:g} Hz ({src}: rates.plant_hz): the plant "
            f"takes a whole number of RK4 steps per control sample; use {phz:g} Hz / k, e.g. "
            + ", ".join(f"{phz / k:g}" for k in (1, 2, 5, 10, 20)) + " Hz")
    samples = t_end * chz
    if not samples > 0.5:  # RunSpec.steps = round(t_end * control_hz) >= 1
        if control_hz is not None and t_opt != "--t-end":  # the rate given on the command line made it so
            raise ScenarioError(f"{c_opt}: {chz:g} Hz gives no control sample in {t_end:g} s ({t_opt}); the run "
                                f"needs a control rate >= {1 / t_end:g} Hz (one period within t_end)")
        raise ScenarioError(f"{t_opt}: {t_end:g} s at {chz:g} Hz is no control sample; the run needs "
                            f"t_end >= {1 / chz:g} s (one control period)")
    need = samples * sc.n * RECORD_BYTES_PER_VESSEL_STEP
    limit = max_record_bytes()
    if need > limit:
        opt = c_opt if control_hz is not None and t_opt != "--t-end" else t_opt  # the one given made it so
        raise ScenarioError(
            f"{opt}: {t_end:g} s at {chz:g} Hz is {samples:.3g} control samples x {sc.n} vessels: recording "
            f"them needs {_size(need)}, above the limit of {_size(limit)} (shorten --t-end, lower "
            "--control-rate, or raise the limit with FLEET_MAX_RECORD_GIB)")
    if seed is not None and (isinstance(seed, bool) or not 0 <= int(seed) <= SEED_MAX):
        raise ScenarioError(f"--seed: must be an integer in 0..2**63-1, got {seed!r}")
    if input_delay is not None and (isinstance(input_delay, bool) or not isinstance(input_delay, (int, np.integer))
                                    or not 0 <= int(input_delay) <= MAX_INPUT_DELAY):
        raise ScenarioError(f"--input-delay: must be an integer in 0..{MAX_INPUT_DELAY} control samples, "
                            f"got {input_delay!r}")
    delay = sc.file.rates.input_delay if input_delay is None else int(input_delay)
    c = sc.file.controller[controller]
    e = sc.file.estimator
    gains = np.array([pack_gains(
        l_gain=np.asarray(e.L), p_gain=np.asarray(e.P), k1=np.asarray(c.K1), k2=np.asarray(c.K2), law=controller,
        shunt_a=c.a, shunt_b=c.b, shunt_d=c.d, sat_width=c.sat_width, gain_floor=e.gain_floor, dvd=c.dvd,
        dvd_tau=c.dvd_tau, tau_max=v.tau_max,
    ) for v in sc.vessels])
    theta0 = np.full(24, e.theta0_other)
    theta0[3::4] = e.theta0_gain
    n = sc.n
    dist_table: dict = {}  # -> plant.vectors.DISTURBANCE (its defaults: none)
    current = np.zeros(3)
    sigma = np.zeros(12)
    cs = sc.file.cases.get(case)
    if case != "nominal" and cs is None:
        raise _err(src, f"cases.{case}", "the scenario does not define this case")
    if cs is not None:
        if cs.disturbance is not None and cs.disturbance.kind != "none":
            dt = cs.disturbance
            if dt.kind in ("periodic", "constant"):
                dist_table = {"amplitude": dt.amplitude if dt.kind == "periodic" else 0.0, "phase": dt.phase,
                              "constant": dt.constant, "omega": dt.omega}
            if dt.kind == "current":
                current[:] = dt.current
        if cs.noise is not None:
            sigma[:6] = cs.noise.sigma_eta
            sigma[6:] = cs.noise.sigma_nu
    if ref == "slots":
        try:
            offsets = slot_offsets(delta=sc.delta, adjacency=sc.adjacency)
        except ValueError as exc:
            raise _err(src, "formation.delta", str(exc)) from None
    else:
        offsets = np.zeros((n, 6))
    return RunSpec(
        scenario=sc, controller=controller, case=case, reference=ref, t_end=t_end, control_hz=chz, plant_hz=phz,
        seed=sc.file.seed if seed is None else int(seed),
        gains=gains, state0=np.repeat(initial_state(theta0=theta0)[None], n, axis=0),
        plant=FleetPlantArrays.from_params(list(sc.vessels)), dist=DISTURBANCE.pack(**dist_table), current=current,
        sigma=sigma,
        offsets=offsets, theta_star=np.array([v.theta_star for v in sc.vessels]), input_delay=delay,
    )
