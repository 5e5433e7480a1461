"""The viewer's state model: what a viewer knows of a running fleet, and the requests it makes.

Pure: no zenoh, no viser, no wall clock of its own (the clocks are given), no files. `FleetState`
takes samples as (key, payload bytes) (:meth:`~FleetState.on_message`; wire decoding is strict,
a malformed payload is dropped and counted by its decoder) and liveliness changes
(:meth:`~FleetState.on_alive`), and turns GUI input into the wire message to publish
(:meth:`~FleetState.formation_request`, :meth:`~FleetState.netem_request`,
:meth:`~FleetState.command_request`, which raise `viewer.validate.InputError` for a bad value,
naming it). `viewer.app.ViewerNode` is the wiring around it: zenoh subscribers and publishers, the
scene and the GUI, the update loop. The replay viewer and tests use the model without a session.

Threads: GUI callbacks (viser's thread pool) and the update loop share one instance; every method
that reads or writes more than one field holds its one re-entrant lock.
"""

from __future__ import annotations

import math
import threading
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np

from fleet.foundation.formation import shape_error, slot_offsets, undirected_edges
from fleet.transport import keys, wire
from viewer import validate as V

__all__ = ["FleetState", "LinkHealth", "LinkWindow", "Result", "SceneFrame", "VesselStatus", "acoustic_health",
           "SILENT_AFTER_S", "MAX_SIGMA", "MAX_AMPLITUDE"]

#: s without a state or telemetry sample before a vessel is shown "silent"
SILENT_AFTER_S = 1.0
#: largest measurement noise sigma a GUI command may set
MAX_SIGMA = 10.0
#: largest disturbance amplitude a GUI command may set
MAX_AMPLITUDE = 1e5

VesselStatus = str  # "ok" | "silent" | "dead" | "unknown"


# ------------------------------------------------------------------------------ frame data


@dataclass
class LinkHealth:
    """Health of one directed link for drawing (from the netem statistics)."""

    delivered_ratio: float | None = None
    delay_ms: float | None = None
    cut: bool = False
    p_deliver: float | None = None
    """acoustic links: the delivery probability at the current TRUE range (colours the edge)"""
    snr_db: float | None = None
    """acoustic links: the SNR (dB) at the current range"""


@dataclass
class SceneFrame:
    """What one frame shows. ``eta`` (N x 6) has NaN rows for vessels never heard of."""

    t: float
    eta: np.ndarray
    status: Sequence[VesselStatus]
    offsets: np.ndarray
    reference_mode: str = "slots"
    ref: np.ndarray | None = None
    """eta^d(t) (6,) if the trajectory is known (scenario given), else None."""
    links: dict[tuple[int, int], LinkHealth] = field(default_factory=dict)
    """Directed links (i, j), 1-based."""
    labels: Sequence[str] | None = None
    ranges: Sequence[float | None] | None = None
    """per vessel (0-based): its acoustic communication range (m), None if it has no acoustic link"""


def acoustic_health(*, spec, p_src, p_dst) -> tuple[float | None, float | None]:
    """(SNR dB, delivery probability) of an acoustic link between two TRUE positions (m); (None, None)
    while a position is unknown."""
    from netem.acoustic import link_budget

    p0, p1 = np.asarray(p_src, dtype=float), np.asarray(p_dst, dtype=float)
    if not (np.all(np.isfinite(p0)) and np.all(np.isfinite(p1))):
        return None, None
    return link_budget(spec=spec, distance_m=float(np.linalg.norm(p0 - p1)))


class Result(NamedTuple):
    """What a handler did: ``ok`` (something was published), a message for the GUI, the
    version published (formation / netem config), if any."""

    ok: bool
    message: str
    version: int | None = None


class LinkWindow:
    """Delivered ratio and drop rate of one directed link over a sliding wall-time window, from
    the cumulative counters of successive LinkStat messages."""

    def __init__(self, window_s: float = 3.0) -> None:
        self.window_s = window_s
        self.samples: deque[tuple[float, int, int, int]] = deque()
        self.last: wire.LinkStat | None = None

    def add(self, now: float, st: wire.LinkStat) -> None:
        if self.samples and st.sent < self.samples[-1][1]:
            self.samples.clear()  # counters reset (netem restarted)
        self.samples.append((now, st.sent, st.delivered, st.dropped))
        while len(self.samples) > 2 and now - self.samples[0][0] > self.window_s:
            self.samples.popleft()
        self.last = st

    def ratio(self) -> float | None:
        """Delivered / (delivered + dropped) over the window (None: no traffic)."""
        if len(self.samples) < 2:
            st = self.last
            if st is None or st.delivered + st.dropped == 0:
                return None
            return st.delivered / (st.delivered + st.dropped)
        _, _, d0, x0 = self.samples[0]
        _, _, d1, x1 = self.samples[-1]
        dd, dx = d1 - d0, x1 - x0
        if dd + dx <= 0:
            return None
        return dd / (dd + dx)

    def drops_in_window(self) -> int:
        if len(self.samples) < 2:
            return 0
        return self.samples[-1][3] - self.samples[0][3]


@dataclass
class _Vessel:
    eta: np.ndarray = field(default_factory=lambda: np.full(6, np.nan))
    t: float = math.nan
    wall: float = -math.inf
    paused: bool = False
    tel: wire.Telemetry | None = None
    tel_wall: float = -math.inf



class FleetState:
    """What the viewer knows of a fleet (graph, formation, vessels, links, clock, live nodes, its own
    requests and their answers), updated from decoded samples; see the module docstring.

    ``run``: the run id. ``scenario``: a ``fleet.run.scenario.Scenario`` giving the graph, the
    initial Delta and the reference trajectory; None: they are learnt from the traffic.
    ``reference``: "slots" or "shared" (None: the scenario's). ``silent_after_s``: s without samples
    before a vessel is "silent". ``clock``: monotonic s (ages of samples); ``wall_clock``: epoch s
    (a Clock message without its own wall stamp).
    """

    def __init__(self, *, run: str, scenario: Any = None, reference: str | None = None,
                 silent_after_s: float = SILENT_AFTER_S, clock: Callable[[], float],
                 wall_clock: Callable[[], float]) -> None:
        self.rid = keys.validate_run(run)
        self.silent_after_s = float(silent_after_s)
        self.now = clock
        self.wall = wall_clock
        self.scenario = scenario
        self._lock = threading.RLock()
        # graph and formation
        self.n = 0
        self.adjacency: np.ndarray | None = None
        self.edges: list[tuple[int, int]] = []  # undirected, 1-based, i < j
        self.delta: np.ndarray | None = None
        self.offsets: np.ndarray | None = None
        self.formation_version = 0
        self.formation_known = False
        self.reference_mode = reference or "slots"
        self._max_version_seen = 0
        self.trajectory = None
        self.vessels: dict[int, _Vessel] = {}
        self._states_from = -math.inf  # clock s the states and telemetry were last (re)subscribed (states_resumed)
        if scenario is not None:
            self._set_graph(scenario.adjacency)
            self.delta = np.array(scenario.delta, dtype=float)
            self.offsets = self._offsets_or_zero(self.delta)
            self.formation_known = True
            self.reference_mode = reference or scenario.file.reference
            self.trajectory = scenario.trajectory
        # live state
        self.clock_msg: wire.Clock | None = None
        self._clock_hist: deque[tuple[float, float]] = deque()
        self.rtf: float | None = None
        self.links: dict[str, LinkWindow] = {}
        self.link_spec_text = ""
        self._link_spec = None
        self.alive: set[tuple[str, str]] = set()
        self.ever_alive: set[tuple[str, str]] = set()
        # requests and answers
        self._netem_version = 0
        self.netem_acks: dict[int, wire.NetemAck] = {}
        self.netem_sent: dict[int, str] = {}
        self.status = {"formation": "", "links": "", "plant": ""}
        self._formation_changed = scenario is not None
        self._dec = {
            "state": wire.Decoder(wire.VesselState),
            "telemetry": wire.Decoder(wire.Telemetry),
            "clock": wire.Decoder(wire.Clock),
            "stats": wire.Decoder(wire.LinkStatsMsg),
            "formation": wire.Decoder(wire.Formation),
            "ack": wire.Decoder(wire.NetemAck),
            "netem_config": wire.Decoder(wire.NetemConfig),
        }

    def dropped(self) -> dict[str, int]:
        """Per message kind: how many payloads were dropped as malformed (none is ever applied)."""
        return {k: d.dropped for k, d in self._dec.items()}

    # ------------------------------------------------------------------ graph

    def _set_graph(self, adjacency: np.ndarray) -> None:
        a = np.asarray(adjacency, dtype=float)
        self.adjacency = a
        self.n = a.shape[0]
        self.edges = [(i + 1, j + 1) for i, j in undirected_edges(adjacency=a)]
        for i in range(1, self.n + 1):
            self.vessels.setdefault(i, _Vessel())
        if self.delta is None or self.delta.shape[0] != self.n:
            self.delta = np.zeros((self.n, self.n, 6))
            self.offsets = np.zeros((self.n, 6))

    def _offsets_or_zero(self, delta: np.ndarray) -> np.ndarray:
        try:
            return slot_offsets(delta=delta, adjacency=self.adjacency)
        except ValueError:
            return np.zeros((self.n, 6))

    def _maybe_learn_graph(self) -> None:
        """Without a scenario: the graph from the link statistics (netem reports every link)."""
        if self.adjacency is not None or not self.links:
            return
        pairs = []
        for name in self.links:
            a, b = name.split("->")
            pairs.append((int(a), int(b)))
        n = max([max(p) for p in pairs] + list(self.vessels))
        adj = np.zeros((n, n))
        for a, b in pairs:
            adj[a - 1, b - 1] = adj[b - 1, a - 1] = 1.0
        self._set_graph(adj)

    @property
    def link_names(self) -> list[str]:
        return V.link_choices(self.edges)

    # ------------------------------------------------------------------ requests' stamp

    def _stamp(self) -> tuple[int, float]:
        c = self.clock_msg
        return (c.step, c.t) if c is not None else (0, 0.0)

    # ------------------------------------------------------------------ incoming (loop thread)

    def on_message(self, key: str, payload: bytes) -> None:
        """Decode one sample and update the state (the loop calls this; so can tests)."""
        key = str(key)
        now = self.now()
        prefix = keys.run_prefix(run=self.rid) + "/"
        if not key.startswith(prefix):
            return
        rest = key[len(prefix):]
        if rest.startswith("vessel/"):
            leaf = rest.rsplit("/", 1)[-1]
            if leaf == "state":
                m = self._dec["state"].decode(payload)
                if m is None:
                    return
                with self._lock:
                    v = self.vessels.setdefault(m.vessel, _Vessel())
                    v.eta = np.asarray(m.eta, dtype=float)
                    v.t, v.wall, v.paused = m.t, now, m.paused
            elif leaf == "telemetry":
                m = self._dec["telemetry"].decode(payload)
                if m is None:
                    return
                with self._lock:
                    v = self.vessels.setdefault(m.vessel, _Vessel())
                    v.tel, v.tel_wall = m, now
                    self._max_version_seen = max(self._max_version_seen, m.formation_version)
        elif rest == "clock":
            m = self._dec["clock"].decode(payload)
            if m is None:
                return
            with self._lock:
                if self.clock_msg is not None and m.t + 1e-9 < self.clock_msg.t:
                    self._clock_hist.clear()  # reset
                self.clock_msg = m
                stamp = m.wall if m.wall > 0 else self.wall()
                self._clock_hist.append((stamp, m.t))
                while len(self._clock_hist) > 2 and stamp - self._clock_hist[0][0] > 3.0:
                    self._clock_hist.popleft()
                (w0, t0), (w1, t1) = self._clock_hist[0], self._clock_hist[-1]
                self.rtf = (t1 - t0) / (w1 - w0) if w1 - w0 > 0.2 else self.rtf
        elif rest == "netem/stats":
            m = self._dec["stats"].decode(payload)
            if m is None:
                return
            with self._lock:
                for name, st in m.links.items():
                    self.links.setdefault(name, LinkWindow()).add(now, st)
                if m.spec != self.link_spec_text:
                    self.link_spec_text = m.spec
                    self._link_spec = self._parse_spec(m.spec)
                self._maybe_learn_graph()
        elif rest == "formation":
            m = self._dec["formation"].decode(payload)
            if m is None:
                return
            self._apply_formation_msg(m)
        elif rest == "netem/ack":
            m = self._dec["ack"].decode(payload)
            if m is None:
                return
            with self._lock:
                self.netem_acks[m.version] = m
                if m.version in self.netem_sent:
                    spec = self.netem_sent[m.version]
                    self.status["links"] = (
                        f"netem applied #{m.version} '{spec}'" if m.ok else f"netem refused #{m.version}: {m.error}"
                    )
        elif rest == "netem/config":
            m = self._dec["netem_config"].decode(payload)
            if m is None:
                return
            with self._lock:  # another client's request: keep our versions above it
                self._netem_version = max(self._netem_version, m.version)

    @staticmethod
    def _parse_spec(text: str):
        if not text:
            return None
        try:
            from netem.spec import parse_netem_spec

            return parse_netem_spec(text)
        except Exception:  # noqa: BLE001 - display only
            return None

    def _apply_formation_msg(self, m: wire.Formation) -> None:
        with self._lock:
            self._max_version_seen = max(self._max_version_seen, m.version)
            if m.version < self.formation_version or self.adjacency is None:
                return
            if m.version == self.formation_version and self.formation_known:
                return  # ours (zenoh delivers a session's own puts) or a duplicate
            n = self.n
            d = np.zeros((n, n, 6))
            for i, j, vec in m.edges:
                if 1 <= i <= n and 1 <= j <= n:
                    d[i - 1, j - 1] = vec
                    d[j - 1, i - 1] = -np.asarray(vec)
            h = np.zeros((n, 6))
            if m.offsets:
                for i, vec in m.offsets:
                    if 1 <= i <= n:
                        h[i - 1] = vec
            else:
                h = self._offsets_or_zero(d)
            self.delta, self.offsets = d, h
            self.formation_version = m.version
            self.reference_mode = m.reference
            self.formation_known = True
            self._formation_changed = True
            self.status["formation"] = f"version {m.version} received from another client"

    def on_alive(self, key: str, present: bool) -> None:
        """A liveliness token ``key`` appeared (``present``) or went away."""
        try:
            _, role, ident = keys.parse_liveliness(key)
        except ValueError:
            return
        with self._lock:
            if present:
                self.alive.add((role, ident))
                self.ever_alive.add((role, ident))
            else:
                self.alive.discard((role, ident))

    # ------------------------------------------------------------------ derived views

    def states_resumed(self) -> None:
        """The vessels' states and telemetry are (again) subscribed from now: a vessel is silent only
        if none comes within ``silent_after_s`` of now (the viewer hears neither while no one watches)."""
        with self._lock:
            self._states_from = self.now()

    def vessel_status(self, i: int) -> str:
        """ "ok", "silent" (nothing for > 1 s), "dead" (liveliness token gone) or "unknown"."""
        with self._lock:
            v = self.vessels.get(i)
            now = self.now()
            agent = ("agent", str(i))
            if agent in self.ever_alive and agent not in self.alive:
                return "dead"
            if ("plant", "0") in self.ever_alive and ("plant", "0") not in self.alive:
                return "dead"
            if v is None or (v.wall == -math.inf and v.tel is None):
                return "unknown"
            last = max(v.wall, self._states_from)
            if now - last > self.silent_after_s:
                return "silent"
            if v.tel is not None and now - max(v.tel_wall, self._states_from) > self.silent_after_s:
                return "silent"
            return "ok"

    def live_agents(self) -> list[int]:
        """Agents considered live: liveliness token present (if tokens are seen), and not silent."""
        with self._lock:
            tokens = {int(ident) for role, ident in self.alive if role == "agent" and ident.isdigit()}
            seen_tokens = any(role == "agent" for role, _ in self.ever_alive)
            now = self.now()
            out = []
            for i in range(1, self.n + 1):
                v = self.vessels.get(i)
                fresh = v is not None and v.tel is not None and now - max(v.tel_wall, self._states_from) <= self.silent_after_s
                if (i in tokens) if seen_tokens else fresh:
                    out.append(i)
            return out

    def applied_by(self, version: int | None = None) -> tuple[int, int]:
        """(k, N): live agents whose latest telemetry reports >= version, of N live agents."""
        with self._lock:
            ver = self.formation_version if version is None else version
            live = self.live_agents()
            k = sum(
                1 for i in live
                if self.vessels.get(i) is not None and self.vessels[i].tel is not None
                and self.vessels[i].tel.formation_version >= ver
            )
            return k, len(live)

    def all_applied(self, version: int) -> bool:
        k, n = self.applied_by(version)
        return n > 0 and k == n

    def formation_text(self) -> str:
        with self._lock:
            if not self.formation_known:
                return "formation: unknown (pass --scenario, or apply a preset)"
            ver = self.formation_version
            k, n = self.applied_by(ver)
            dead = [i for i in range(1, self.n + 1) if self.vessel_status(i) == "dead"]
            text = f"version {ver} applied by {k}/{n} agents"
            if n and k == n:
                text += " (all)"
            if dead:
                text += f"; dead: {', '.join(map(str, dead))}"
            return text

    def eta_matrix(self) -> np.ndarray:
        with self._lock:
            out = np.full((self.n, 6), np.nan)
            for i in range(1, self.n + 1):
                v = self.vessels.get(i)
                if v is not None:
                    out[i - 1] = v.eta
            return out

    def shape_error(self) -> float | None:
        """RMS over edges of |eta_i - eta_j - Delta_ij| (positions and attitudes), None if unknown."""
        with self._lock:
            eta = self.eta_matrix()
            if self.adjacency is None or not np.all(np.isfinite(eta)):
                return None
            return float(shape_error(eta=eta, delta=self.delta, edges=undirected_edges(adjacency=self.adjacency)))

    def link_health(self) -> dict:
        out = {}
        with self._lock:
            spec = self._link_spec
            eta = self.eta_matrix()
            for name, w in self.links.items():
                a, b = (int(x) for x in name.split("->"))
                ls = spec.for_link(src=a, dst=b) if spec is not None else None
                cut = bool(ls is not None and ls.cut)
                st = w.last
                snr = p_ok = None
                if ls is not None and ls.acoustic is not None and a <= self.n and b <= self.n:
                    snr, p_ok = acoustic_health(spec=ls.acoustic, p_src=eta[a - 1, :3], p_dst=eta[b - 1, :3])
                out[(a, b)] = LinkHealth(
                    delivered_ratio=w.ratio(), delay_ms=None if st is None else st.delay_mean_ms, cut=cut,
                    p_deliver=p_ok, snr_db=snr,
                )
        return out

    def acoustic_ranges(self) -> list[float | None] | None:
        """Per vessel (0-based): the largest ``range`` of its outgoing acoustic links (m), None if it
        has none; None when no link is acoustic."""
        with self._lock:
            spec = self._link_spec
            if spec is None or self.adjacency is None:
                return None
            out: list[float | None] = [None] * self.n
            for i in range(self.n):
                for j in range(self.n):
                    if i != j and (self.adjacency[i, j] > 0 or self.adjacency[j, i] > 0):
                        ac = spec.for_link(src=i + 1, dst=j + 1).acoustic
                        if ac is not None:
                            out[i] = max(out[i] or 0.0, ac.range_m)
        return out if any(r is not None for r in out) else None

    def _link_spec_of(self, link: str):
        """The LinkSpec of a GUI link name (``all``/``*``, ``i->j`` or ``i<->j``) in the fleet's
        current spec, or None before the spec is known."""
        with self._lock:
            spec = self._link_spec
        if spec is None:
            return None
        if link in ("all", "*"):
            return spec.default
        sep = "<->" if "<->" in link else "->"
        a, b = (int(x) for x in link.split(sep))
        return spec.for_link(src=a, dst=b)

    def link_fields(self, link: str) -> tuple[float, float, float, bool] | None:
        """(delay ms, jitter ms, loss %, cut) of a link in the fleet's current spec (for the GUI)."""
        ls = self._link_spec_of(link)
        if ls is None:
            return None
        loss = 0.0
        if ls.loss is not None and hasattr(ls.loss, "probability"):
            loss = 100.0 * float(ls.loss.probability)
        return ls.delay_s * 1e3, ls.jitter_s * 1e3, loss, bool(ls.cut)

    def link_acoustic_words(self, link: str) -> str | None:
        """The acoustic sub-words of a link in the fleet's current spec ("" for the defaults), None if
        the link is not acoustic (for the GUI)."""
        ls = self._link_spec_of(link)
        if ls is None:
            return None
        if ls.acoustic is None:
            return None
        from netem.spec import LinkSpec, format_link_spec

        return format_link_spec(LinkSpec(acoustic=ls.acoustic)).removeprefix("acoustic").strip()

    def frame(self):
        """The scene frame for now (a snapshot under the lock)."""
        with self._lock:
            eta = self.eta_matrix()
            status = [self.vessel_status(i) for i in range(1, self.n + 1)]
            c = self.clock_msg
            t = c.t if c is not None else float(np.nanmax([v.t for v in self.vessels.values()] + [0.0]))
            ref = None
            if self.trajectory is not None:
                ref = np.asarray(self.trajectory(t)[0], dtype=float)
            labels = []
            for i in range(1, self.n + 1):
                st = status[i - 1]
                labels.append(f"{i}" if st in ("ok", "unknown") else f"{i} ({st})")
            return SceneFrame(
                t=t, eta=eta, status=status, offsets=self.offsets.copy(), reference_mode=self.reference_mode,
                ref=ref, links=self.link_health(), labels=labels, ranges=self.acoustic_ranges(),
            )

    # ------------------------------------------------------------------ requests (any thread)

    def edge_edit(self, i: int, j: int, xyz) -> V.FormationEdit:
        """Delta_ij = xyz (m; Delta_ji = -xyz, attitude 0) on the current formation."""
        self._require_graph()
        with self._lock:
            delta = self.delta.copy()
        return V.edit_edge(delta, self.adjacency, int(i), int(j), list(xyz))

    def preset_edit(self, name: str, spacing) -> V.FormationEdit:
        """A preset shape (``validate.PRESETS``) scaled by ``spacing`` (m)."""
        self._require_graph()
        return V.preset_delta(name, self.adjacency, spacing)

    def slot_edit(self, vessel: int, position) -> V.FormationEdit:
        """Vessel ``vessel``'s slot moved to ``position`` (m, relative to the formation centre)."""
        self._require_graph()
        with self._lock:
            offsets = self.offsets.copy()
        return V.move_slot(offsets, self.adjacency, int(vessel), list(position))

    def _require_graph(self) -> None:
        if self.adjacency is None:
            raise V.InputError("the fleet's graph is not known yet")

    def formation_request(self, edit: V.FormationEdit) -> wire.Formation:
        """The Formation message of ``edit``, one version above any seen (call :meth:`formation_sent`
        once it is published, under the state's lock with this call so that versions stay distinct)."""
        with self._lock:
            version = max(self.formation_version, self._max_version_seen) + 1
            step, t = self._stamp()
            edges = tuple((i, j, tuple(float(x) for x in edit.delta[i - 1, j - 1])) for i, j in self.edges)
            offsets = tuple((i + 1, tuple(float(x) for x in edit.offsets[i])) for i in range(self.n))
            return wire.Formation(version=version, reference=self.reference_mode, edges=edges, offsets=offsets,
                                  step=step, t=t)

    def formation_sent(self, msg: wire.Formation, edit: V.FormationEdit, what: str) -> None:
        """``msg`` (of ``edit``) was published: it is the formation now."""
        with self._lock:
            self.delta, self.offsets = edit.delta.copy(), edit.offsets.copy()
            self.formation_version = msg.version
            self._max_version_seen = max(self._max_version_seen, msg.version)
            self.formation_known = True
            self._formation_changed = True
            self.status["formation"] = f"sent version {msg.version}: {what}"

    def netem_request(self, link: str, *, delay_ms=0.0, jitter_ms=0.0, loss_pct=0.0, cut: bool = False,
                      acoustic: str | None = None) -> wire.NetemConfig:
        """The NetemConfig of a GUI link edit: the tc-netem text for ``link`` ("all", "i->j",
        "i<->j"; ms, ms, %), ``acoustic`` the acoustic sub-words (None: a plain link). Its version is
        taken (call :meth:`netem_sent_as` once published)."""
        allowed = self.link_names if self.edges else None
        spec = V.build_link_spec(link, delay_ms=delay_ms, jitter_ms=jitter_ms, loss_pct=loss_pct, cut=bool(cut),
                                 allowed=allowed, acoustic=acoustic)
        with self._lock:
            self._netem_version += 1
            step, t = self._stamp()
            return wire.NetemConfig(version=self._netem_version, spec=spec, step=step, t=t)

    def netem_sent_as(self, msg: wire.NetemConfig) -> None:
        """``msg`` was published: wait for the netem node's answer."""
        with self._lock:
            self.netem_sent[msg.version] = msg.spec
            self.status["links"] = f"sent #{msg.version} '{msg.spec}': waiting for netem..."

    def command_request(self, name: str, **args) -> wire.Command:
        """A plant command: pause, resume, reset, set_disturbance(enabled, amplitude),
        set_noise(sigma); a bad name or value raises `InputError` naming it."""
        clean: dict[str, Any] = {}
        if name in ("pause", "resume", "reset"):
            if args:
                raise V.InputError(f"{name} takes no arguments")
        elif name == "set_disturbance":
            clean["enabled"] = bool(args.get("enabled", True))
            if args.get("amplitude") is not None:
                amp = V.parse_number(args["amplitude"], name="amplitude")
                if not 0 <= amp <= MAX_AMPLITUDE:
                    raise V.InputError(f"amplitude must be in [0, {MAX_AMPLITUDE:g}], got {amp:g}")
                clean["amplitude"] = amp
        elif name == "set_noise":
            sigma = V.parse_number(args.get("sigma"), name="noise sigma")
            if not 0 <= sigma <= MAX_SIGMA:
                raise V.InputError(f"noise sigma must be in [0, {MAX_SIGMA:g}], got {sigma:g}")
            clean["sigma"] = sigma
        else:
            raise V.InputError(f"unknown command {name!r}")
        step, t = self._stamp()
        return wire.Command(name=name, args=clean, step=step, t=t)

    def refused(self, which: str, exc: Exception) -> Result:
        """The Result of a refused request (``which``: "formation", "links" or "plant"), shown."""
        msg = f"refused: {exc}" if not str(exc).startswith("refused") else str(exc)
        with self._lock:
            self.status[which] = msg
        return Result(False, msg)
