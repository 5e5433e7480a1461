"""Scenario files (TOML): schema, validation with errors that name the file and the field, and the
resolved arrays a run needs (shared by the single-process engine and the nodes).

The schema is a set of msgspec Structs (unknown fields are refused); msgspec reports the path of a
type error (`$.estimator.L[2]`), semantic checks (graph, gains, definiteness) name the field too.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Literal

import msgspec
import numpy as np

from agents.controllers import initial_state, pack_gains
from fleet.formation import is_connected, laplacian, slot_offsets, undirected_edges
from fleet.reference import Trajectory
from plant.params import FleetPlantArrays, VesselParams

CONTROLLERS = ("blc", "lc", "lsmc")
CASES = ("nominal", "disturbance", "noise")
REFERENCES = ("shared", "slots")


class ScenarioError(ValueError):
    """A scenario file or option is invalid; the message names the file and the field."""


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
    K1: list[float]
    K2: list[float]
    a: float = 10.0
    b: float = 50.0
    d: float = 50.0
    sat_width: float = 1.0
    dvd: Literal["analytic", "filtered"] = "analytic"
    dvd_tau: float = 0.01


def _paper_gains() -> dict[str, ControllerTable]:
    return {
        "blc": ControllerTable(K1=_v6(15, 15, 15, 5, 5, 5), K2=_v6(1, 1, 1, 0.5, 0.5, 0.5)),
        "lc": ControllerTable(K1=_v6(25, 25, 25, 5, 5, 5), K2=_v6(10, 10, 10, 5, 5, 5)),
        "lsmc": ControllerTable(K1=_v6(15, 15, 15, 5, 5, 5), K2=_v6(60, 60, 60, 15, 15, 15)),
    }


class RatesTable(_S, kw_only=True):
    plant_hz: float = 1000.0
    control_hz: float = 1000.0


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
    if not f.t_end > 0:
        raise _err(src, "t_end", f"must be > 0, got {f.t_end}")
    for name in ("plant_hz", "control_hz"):
        if not getattr(f.rates, name) > 0:
            raise _err(src, f"rates.{name}", "must be > 0")
    ratio = f.rates.plant_hz / f.rates.control_hz
    if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
        raise _err(src, "rates", "plant_hz must be an integer multiple of control_hz")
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
    for k, (edge, w) in enumerate(zip(f.graph.edges, weights)):
        if len(edge) != 2:
            raise _err(src, f"graph.edges[{k}]", f"an edge is [i, j], got {edge}")
        i, j = edge
        if not (1 <= i <= n and 1 <= j <= n) or i == j:
            raise _err(src, f"graph.edges[{k}]", f"vessel ids must be distinct and in 1..{n}, got {edge}")
        if not w > 0:
            raise _err(src, f"graph.weights[{k}]", f"must be > 0, got {w}")
        adj[i - 1, j - 1] = adj[j - 1, i - 1] = w
    b = _vec(src, "graph.b", f.graph.b, n, nonneg=True)
    lb = laplacian(adjacency=adj) + np.diag(b)
    if np.linalg.eigvalsh(lb).min() <= 1e-12:
        why = "the graph is disconnected" if not is_connected(adjacency=adj) else "no vessel has b_i > 0"
        raise _err(src, "graph", f"L + B is not positive definite ({why}; every connected component needs a vessel with b_i > 0)")
    # formation
    delta = np.zeros((n, n, 6))
    for k, d in enumerate(f.formation.delta):
        where = f"formation.delta[{k}]"
        if not (1 <= d.i <= n and 1 <= d.j <= n) or d.i == d.j:
            raise _err(src, where, f"i, j must be distinct vessel ids in 1..{n}")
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
    return sc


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
    except ValueError as exc:
        raise _err(sc.source, "netem", str(exc)) from None


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario file."""
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise ScenarioError(f"{p}: cannot read: {exc.strerror}") from None
    return parse_scenario(text, source=str(p))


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
) -> RunSpec:
    """Resolve a run of scenario `sc` (None keeps the scenario's own value)."""
    src = sc.source
    if controller not in CONTROLLERS:
        raise ScenarioError(f"--controller: must be one of {', '.join(CONTROLLERS)}, got {controller!r}")
    if case not in CASES:
        raise ScenarioError(f"--case: must be one of {', '.join(CASES)}, got {case!r}")
    ref = reference or sc.file.reference
    if ref not in REFERENCES:
        raise ScenarioError(f"--reference: must be shared or slots, got {ref!r}")
    t_end = sc.file.t_end if t_end is None else float(t_end)
    if not t_end > 0:
        raise ScenarioError("--t-end: must be > 0")
    chz = sc.file.rates.control_hz if control_hz is None else float(control_hz)
    phz = sc.file.rates.plant_hz
    if not chz > 0:
        raise ScenarioError("--control-rate: must be > 0")
    ratio = phz / chz
    if chz > phz or abs(ratio - round(ratio)) > 1e-9:
        phz = chz * max(1, math.ceil(ratio))  # keep the plant at least as fast, an integer multiple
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
    dist = np.zeros(19)
    dist[18] = 1.0
    current = np.zeros(3)
    sigma = np.zeros(12)
    cs = sc.file.cases.get(case)
    if case != "nominal" and cs is None:
        raise _err(src, f"cases.{case}", "the scenario does not define this case")
    if cs is not None:
        if cs.disturbance is not None and cs.disturbance.kind != "none":
            dt = cs.disturbance
            if dt.kind in ("periodic", "constant"):
                dist[0:6] = dt.amplitude if dt.kind == "periodic" else 0.0
                dist[6:12] = dt.phase
                dist[12:18] = dt.constant
                dist[18] = dt.omega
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
        plant=FleetPlantArrays.from_params(list(sc.vessels)), dist=dist, current=current, sigma=sigma,
        offsets=offsets, theta_star=np.array([v.theta_star for v in sc.vessels]),
    )
