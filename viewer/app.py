"""`fleet viewer`: the live web viewer, a zenoh client attached to a running fleet.

    fleet viewer [--connect tcp/127.0.0.1:7447] [--run ID] [--scenario FILE] [--port 8080]
                 [--host 127.0.0.1] [--reference slots|shared]

The viewer is just another subscriber: it never slows the fleet. Its session downsamples the
per-vessel state and telemetry at ingress (zenoh ``downsampling`` rules, one per key: a wildcard
rule would share one budget between all vessels), so the Python callbacks run ~30 times a second
per vessel whatever the plant's rate, and those callbacks only copy bytes into inboxes. Decoding,
state and drawing happen in the update loop (:meth:`ViewerNode.run`), which owns the scene.

:class:`ViewerNode` holds the wiring: its handlers (:meth:`~ViewerNode.on_formation_apply`,
:meth:`~ViewerNode.on_preset`, :meth:`~ViewerNode.on_slot_move`, :meth:`~ViewerNode.on_link_apply`,
:meth:`~ViewerNode.on_command`, :meth:`~ViewerNode.on_message`) validate, publish and return a
:class:`Result`; they run without a browser (tests) and are what the GUI callbacks call (viser
runs those on a thread pool: shared state is under one lock).

Without ``--scenario`` the viewer takes the scenario of the run registered on this machine
(fleet/apps/runs.py), else asks the fleet's plant (``fleet/<run>/info``, a `wire.RunInfo`: the scenario's
text and the run's options; :func:`fleet_scenario`), which works from any host. With no plant
answering it learns the vessels and the graph from the traffic (states and link statistics) and the
formation from the next Formation message; the reference trajectory is then unknown and the slots are
drawn around the fleet's centroid. At start it also asks the plant for the run's newest Formation (a
live edit made before it came); the netem spec it shows is the one the netem node's link statistics
carry (``LinkStatsMsg.spec``, republished with them).
"""

from __future__ import annotations

import argparse
import json
import math
import queue
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np

from fleet.transport import keys, wire
from fleet.foundation.formation import shape_error, slot_offsets, undirected_edges
from fleet.transport.nodeutil import RUN_INFO_TIMEOUT_S, StopFlag
from fleet.transport.options import port_value, rate_hz
from fleet.apps.runs import live_runs, resolve_args
from fleet.transport.session import add_zenoh_args, config_from_args, declare_lockstep_publisher, open_session
from viewer import validate as V

__all__ = ["Result", "ViewerNode", "LinkWindow", "FleetScenario", "fleet_scenario", "build_parser", "main",
           "ingress_downsampling"]

SILENT_AFTER_S = 1.0
STATE_HZ = 30.0
TELEMETRY_HZ = 20.0
MAX_DOWNSAMPLED_VESSELS = 64
MAX_SIGMA = 10.0
MAX_AMPLITUDE = 1e5
#: s the plant has to answer the viewer's start-up query for the run's newest Formation
FORMATION_FETCH_S = 2.0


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


def ingress_downsampling(run: str, *, n: int = MAX_DOWNSAMPLED_VESSELS) -> list[dict]:
    """zenoh ``downsampling`` config: per-vessel ingress rules for state and telemetry."""
    rules = []
    for i in range(1, n + 1):
        rules.append({"key_expr": keys.plant_state(run=run, vessel=i), "freq": STATE_HZ})
        rules.append({"key_expr": keys.telemetry(run=run, vessel=i), "freq": TELEMETRY_HZ})
    rules.append({"key_expr": keys.clock(run=run), "freq": 10.0})
    return [{"flows": ["ingress"], "messages": ["put"], "rules": rules}]


@dataclass
class _Vessel:
    eta: np.ndarray = field(default_factory=lambda: np.full(6, np.nan))
    t: float = math.nan
    wall: float = -math.inf
    paused: bool = False
    tel: wire.Telemetry | None = None
    tel_wall: float = -math.inf


class ViewerNode:
    """The viewer's state and wiring (see the module docstring).

    ``session``: an open zenoh session (``fleet.transport.session.open_session``), or None for a node that
    cannot publish (pure state tests). ``server``: a ``viser.ViserServer`` or None (no scene, no
    GUI). ``scenario``: a ``fleet.run.scenario.Scenario`` giving the graph, the initial Delta and the
    reference trajectory; else they are learnt from the traffic.
    """

    def __init__(
        self,
        session: Any,
        *,
        run: str,
        scenario: Any = None,
        reference: str | None = None,
        server: Any = None,
        rate_hz: float = 20.0,
        silent_after_s: float = SILENT_AFTER_S,
        trail_seconds: float = 10.0,
        trails: bool = True,
        plot_window_s: float = 30.0,
        clock=time.monotonic,
    ) -> None:
        self.rid = keys.validate_run(run)
        self.session = session
        self.server = server
        self.rate_hz = float(rate_hz)
        self.silent_after_s = float(silent_after_s)
        self.trail_seconds = float(trail_seconds)
        self.trails = bool(trails)
        self.plot_window_s = float(plot_window_s)
        self.now = clock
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
        self.published: list[wire.Msg] = []  # everything this node published (for tests/logs)
        self._graph_changed = scenario is not None
        self._formation_changed = scenario is not None
        # decoders (loop thread only)
        self._dec = {
            "state": wire.Decoder(wire.VesselState),
            "telemetry": wire.Decoder(wire.Telemetry),
            "clock": wire.Decoder(wire.Clock),
            "stats": wire.Decoder(wire.LinkStatsMsg),
            "formation": wire.Decoder(wire.Formation),
            "ack": wire.Decoder(wire.NetemAck),
            "netem_config": wire.Decoder(wire.NetemConfig),
        }
        self._latest = wire.LatestInbox()
        self._fifo = wire.FifoInbox()
        self._alive_q: queue.SimpleQueue[tuple[str, bool]] = queue.SimpleQueue()
        self._pubs: dict[str, Any] = {}
        self.scene = None
        self.gui = None
        self._plots = None
        self._tick = 0
        if session is not None:
            self._declare()

    # ------------------------------------------------------------------ zenoh

    def _declare(self) -> None:
        s, r = self.session, self.rid
        for leaf in ("state", "telemetry"):
            s.declare_subscriber(keys.all_vessels(run=r, leaf=leaf), self._latest)
        s.declare_subscriber(keys.clock(run=r), self._latest)
        s.declare_subscriber(keys.link_stats(run=r), self._latest)
        s.declare_subscriber(keys.formation(run=r), self._fifo)
        s.declare_subscriber(keys.netem_ack(run=r), self._fifo)
        s.declare_subscriber(keys.netem_config(run=r), self._fifo)

        def on_alive(sample: Any) -> None:
            import zenoh

            self._alive_q.put((str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT))

        s.liveliness().declare_subscriber(keys.all_liveliness(run=r), on_alive, history=True)
        for name, key in (
            ("formation", keys.formation(run=r)),
            ("netem_config", keys.netem_config(run=r)),
            ("command", keys.command(run=r)),
        ):
            # rare, must-arrive messages: reliable and blocking (never dropped under bursts)
            self._pubs[name] = declare_lockstep_publisher(s, key)
        s.liveliness().declare_token(keys.liveliness(run=r, role="viewer", ident=f"v{id(self) % 100000}"))
        try:  # the run's newest Formation (a live edit made before this viewer came), from the plant
            key = keys.formation(run=r)
            s.get(key, lambda reply: reply.ok is not None and self._fifo.put(key, reply.ok.payload.to_bytes()),
                  timeout=FORMATION_FETCH_S)
        except Exception as exc:  # noqa: BLE001 - no answer: the next Formation message will tell
            print(f"fleet viewer: could not ask for the run's formation ({exc})", file=sys.stderr)

    def _put(self, name: str, msg: wire.Msg) -> None:
        pub = self._pubs.get(name)
        if pub is None:
            raise RuntimeError("this viewer has no zenoh session: cannot publish")
        pub.put(wire.encode(msg))
        with self._lock:
            self.published.append(msg)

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
        self._graph_changed = True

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

    # ------------------------------------------------------------------ handlers (any thread)

    def _stamp(self) -> tuple[int, float]:
        c = self.clock_msg
        return (c.step, c.t) if c is not None else (0, 0.0)

    def _publish_formation(self, edit: V.FormationEdit, what: str) -> Result:
        with self._lock:
            version = max(self.formation_version, self._max_version_seen) + 1
            step, t = self._stamp()
            edges = tuple(
                (i, j, tuple(float(x) for x in edit.delta[i - 1, j - 1])) for i, j in self.edges
            )
            offsets = tuple((i + 1, tuple(float(x) for x in edit.offsets[i])) for i in range(self.n))
            msg = wire.Formation(
                version=version, reference=self.reference_mode, edges=edges, offsets=offsets, step=step, t=t
            )
            self._put("formation", msg)
            self.delta, self.offsets = edit.delta.copy(), edit.offsets.copy()
            self.formation_version = version
            self._max_version_seen = max(self._max_version_seen, version)
            self.formation_known = True
            self._formation_changed = True
            self.status["formation"] = f"sent version {version}: {what}"
        return Result(True, f"sent version {version}: {what}", version)

    def _refuse(self, which: str, exc: Exception) -> Result:
        msg = f"refused: {exc}" if not str(exc).startswith("refused") else str(exc)
        with self._lock:
            self.status[which] = msg
        return Result(False, msg)

    def _ready(self, which: str) -> Result | None:
        if self.adjacency is None:
            return self._refuse(which, V.InputError("the fleet's graph is not known yet"))
        if self._pubs.get("formation") is None:
            return self._refuse(which, V.InputError("no zenoh session"))
        return None

    def on_formation_apply(self, i: int, j: int, xyz) -> Result:
        """Set Delta_ij = xyz (Delta_ji = -xyz; attitude 0) and publish it (if valid)."""
        if (r := self._ready("formation")) is not None:
            return r
        with self._lock:
            delta = self.delta.copy()
        try:
            edit = V.edit_edge(delta, self.adjacency, int(i), int(j), list(xyz))
        except (V.InputError, ValueError, TypeError) as exc:
            return self._refuse("formation", exc)
        x, y, z = edit.delta[int(i) - 1, int(j) - 1, :3]
        return self._publish_formation(edit, f"Delta_{i}{j} = ({x:g}, {y:g}, {z:g})")

    def on_preset(self, name: str, spacing) -> Result:
        """A preset shape (``validate.PRESETS``) scaled by ``spacing`` (m)."""
        if (r := self._ready("formation")) is not None:
            return r
        try:
            edit = V.preset_delta(name, self.adjacency, spacing)
        except (V.InputError, ValueError, TypeError) as exc:
            return self._refuse("formation", exc)
        return self._publish_formation(edit, f"preset {name}, spacing {float(spacing):g} m")

    def on_slot_move(self, vessel: int, position) -> Result:
        """Move a vessel's slot to ``position`` (m, relative to the formation centre)."""
        if (r := self._ready("formation")) is not None:
            return r
        with self._lock:
            offsets = self.offsets.copy()
        try:
            edit = V.move_slot(offsets, self.adjacency, int(vessel), list(position))
        except (V.InputError, ValueError, TypeError) as exc:
            return self._refuse("formation", exc)
        return self._publish_formation(edit, f"slot of vessel {vessel} moved")

    def on_link_apply(self, link: str, *, delay_ms=0.0, jitter_ms=0.0, loss_pct=0.0, cut: bool = False,
                      acoustic: str | None = None) -> Result:
        """Build the tc-netem text for ``link`` ("all", "i->j", "i<->j") and publish it (``acoustic``:
        the acoustic sub-words, None for a plain link)."""
        if self._pubs.get("netem_config") is None:
            return self._refuse("links", V.InputError("no zenoh session"))
        try:
            allowed = self.link_names if self.edges else None
            spec = V.build_link_spec(
                link, delay_ms=delay_ms, jitter_ms=jitter_ms, loss_pct=loss_pct, cut=bool(cut), allowed=allowed,
                acoustic=acoustic,
            )
        except (V.InputError, ValueError, TypeError) as exc:
            return self._refuse("links", exc)
        with self._lock:
            version = self._netem_version + 1
            self._netem_version = version
            step, t = self._stamp()
            self._put("netem_config", wire.NetemConfig(version=version, spec=spec, step=step, t=t))
            self.netem_sent[version] = spec
            self.status["links"] = f"sent #{version} '{spec}': waiting for netem..."
        return Result(True, f"sent '{spec}'", version)

    def on_command(self, name: str, **args) -> Result:
        """A plant command: pause, resume, reset, set_disturbance(enabled, amplitude),
        set_noise(sigma)."""
        if self._pubs.get("command") is None:
            return self._refuse("plant", V.InputError("no zenoh session"))
        try:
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
        except (V.InputError, ValueError, TypeError) as exc:
            return self._refuse("plant", exc)
        step, t = self._stamp()
        self._put("command", wire.Command(name=name, args=clean, step=step, t=t))
        text = name + (" " + ", ".join(f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}" for k, v in clean.items()) if clean else "")
        with self._lock:
            self.status["plant"] = f"sent {text}"
        return Result(True, f"sent {text}")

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
                stamp = m.wall if m.wall > 0 else time.time()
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

    def _on_alive(self, key: str, present: bool) -> None:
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

    def drain(self) -> int:
        """Process everything that arrived (loop thread). Returns the number of samples."""
        count = 0
        while True:
            try:
                key, present = self._alive_q.get_nowait()
            except queue.Empty:
                break
            self._on_alive(key, present)
            count += 1
        for key, payload in self._fifo.drain():
            self.on_message(key, payload)
            count += 1
        for key, payload in self._latest.take().items():
            self.on_message(key, payload)
            count += 1
        return count

    # ------------------------------------------------------------------ derived views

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
            last = v.wall
            if now - last > self.silent_after_s:
                return "silent"
            if v.tel is not None and now - v.tel_wall > self.silent_after_s:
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
                fresh = v is not None and v.tel is not None and now - v.tel_wall <= self.silent_after_s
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
        from viewer.scene import LinkHealth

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

    # ------------------------------------------------------------------ the loop

    def attach(self, server: Any) -> None:
        """Use a viser server: the scene and the GUI are built once the graph is known."""
        self.server = server

    def _ensure_views(self) -> None:
        if self.server is None or self.adjacency is None or self.scene is not None:
            return
        from viewer.gui import FleetGui
        from viewer.scene import FleetScene

        spacing = 10.0
        if self.delta is not None and self.edges:
            lens = [np.linalg.norm(self.delta[i - 1, j - 1, :3]) for i, j in self.edges]
            lens = [x for x in lens if x > 0]
            if lens:
                spacing = float(np.median(lens))
        traj = None
        if self.trajectory is not None:
            traj = self.trajectory
        self.scene = FleetScene(
            self.server, self.n, self.edges, trajectory=traj, spacing=spacing, trail_seconds=self.trail_seconds
        )
        self.gui = FleetGui(self.server, self, spacing=spacing)

        @self.server.on_client_connect
        def _(client) -> None:  # noqa: ANN001 - viser callback
            if self.scene is not None:
                try:
                    self.scene.aim_camera(client)
                except Exception:  # noqa: BLE001
                    pass

        for client in self.server.get_clients().values():
            try:
                self.scene.aim_camera(client)
            except Exception:  # noqa: BLE001
                pass

    def frame(self):
        """The scene frame for now (a snapshot under the lock)."""
        from viewer.scene import SceneFrame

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

    def step(self) -> None:
        """One loop iteration: drain inboxes, then draw (if there is a server)."""
        self.drain()
        self._tick += 1
        if self.server is None:
            return
        self._ensure_views()
        if self.scene is None:
            return
        fr = self.frame()
        if not self.server.get_clients():  # nobody watching: keep the history, send nothing
            self.scene.collect(fr)
            return
        self.scene.update(fr)
        if self._tick % 2 == 0:
            self.scene.follow_camera(list(self.server.get_clients().values()), fr.eta)
        if self.gui is not None:
            self.gui.refresh(self._tick, fr)

    def run(self, stop: threading.Event) -> None:
        """Loop at ``rate_hz`` until ``stop`` is set."""
        period = 1.0 / self.rate_hz
        nxt = time.monotonic()
        while not stop.is_set():
            try:
                self.step()
            except Exception as exc:  # noqa: BLE001 - a drawing error must not kill the viewer
                print(f"fleet viewer: update error: {exc!r}", file=sys.stderr)
            nxt += period
            delay = nxt - time.monotonic()
            if delay < -period:
                nxt = time.monotonic()
                delay = 0.0
            stop.wait(max(0.0, delay))

    # ------------------------------------------------------------------ helpers for tests

    def wait_for(self, predicate, timeout: float, *, step: bool = True) -> bool:
        """Run the loop (without drawing if no server) until predicate() or timeout."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if step:
                self.step()
            if predicate():
                return True
            time.sleep(0.02)
        return bool(predicate())


# ---------------------------------------------------------------------- CLI


class FleetScenario(NamedTuple):
    """What `fleet_scenario` learnt: the fleet's scenario (None: not learnt), the run's reference mode
    (None: unknown) and a line for the user."""

    scenario: Any
    reference: str | None
    note: str


def fleet_scenario(session: Any, *, run: str, timeout: float = RUN_INFO_TIMEOUT_S, stop: Any = None) -> FleetScenario:
    """The scenario of run ``run`` as its plant describes it (``keys.run_info``, `fleet.transport.wire.RunInfo`):
    the TOML text parsed with `fleet.run.scenario.parse_scenario`, as if given with --scenario; asked for up to
    ``timeout`` s. No plant answering (or an unusable description) is a scenario of None and a note
    saying so: the viewer then learns the vessels and the graph from the traffic."""
    from fleet.transport.nodeutil import fetch_run_info
    from fleet.run.runspec import run_spec_from_info
    from fleet.run.scenario import ScenarioError

    info = fetch_run_info(session, run=run, timeout=timeout, stop=stop)
    if info is None:
        return FleetScenario(None, None, f"no plant of run {run} answered on {keys.run_info(run=run)} within "
                                         f"{timeout:g} s: learning the vessels and the graph from the traffic "
                                         "(pass --scenario FILE for the reference trajectory)")
    try:
        spec = run_spec_from_info(info)  # the run as its nodes resolved it (checks the options too)
    except (ScenarioError, ValueError) as exc:
        return FleetScenario(None, None, f"the fleet's run description is unusable ({exc}): learning the vessels "
                                         "and the graph from the traffic")
    name = info.scenario_source or "its scenario"
    return FleetScenario(spec.scenario, spec.reference,
                         f"run {run}: {name} ({spec.n} vessels, {spec.reference} reference), as its plant describes it")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="fleet viewer", description="Attach a web viewer to a running fleet.")
    p.add_argument("--run", default=None, help="run id (the fleet's --run; default: the one fleet running here)")
    p.add_argument("--scenario", default=None, help="scenario file: graph, initial Delta and reference trajectory "
                   "(default: the registered run's, else the fleet's own, asked from its plant)")
    p.add_argument("--reference", default=None, choices=("shared", "slots"),
                   help="reference mode of the formations this viewer sends (default: the run's, else the scenario's)")
    p.add_argument("--port", type=port_value, default=8080, help="HTTP port of the viewer (default 8080)")
    p.add_argument("--host", default="127.0.0.1", help="interface to serve on (default 127.0.0.1 only)")
    p.add_argument("--rate", type=rate_hz, default=20.0, help="scene update rate, Hz (default 20)")
    p.add_argument("--no-trails", dest="trails", action="store_false", help="start with the trails hidden")
    add_zenoh_args(p)
    return p


def start_viser(host: str, port: int):
    import viser

    server = viser.ViserServer(host=host, port=port, label="fleet viewer", verbose=False)
    server.gui.configure_theme(control_layout="fixed", control_width="large", show_logo=False, dark_mode=False)
    return server


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        resolve_args(args)  # no --run/--connect: the fleet this machine runs (fleet/apps/runs.py)
        if args.scenario is None:
            args.scenario = next((r["scenario"] for r in live_runs() if r["run"] == args.run), None)
        keys.validate_run(args.run)
        config = config_from_args(args)
        config.insert_json5("downsampling", json.dumps(ingress_downsampling(args.run)))
    except (ValueError, TypeError) as exc:
        print(f"fleet viewer: {exc}", file=sys.stderr)
        return 2
    scenario = None
    if args.scenario:
        from fleet.run.scenario import ScenarioError, load_scenario

        try:
            scenario = load_scenario(args.scenario)
        except ScenarioError as exc:
            print(f"fleet viewer: {exc}", file=sys.stderr)
            return 2
    return run_viewer(
        config=config, run=args.run, scenario=scenario, reference=args.reference, host=args.host,
        port=args.port, rate=args.rate, trails=args.trails, prog="fleet viewer", ask_fleet=scenario is None,
    )


def warm_up(scenario) -> None:
    """Do the viewer's one-off CPU work now (imports, compiled trajectory, hull meshes), so that
    it does not compete with a fleet that is starting (a realtime fleet is sensitive to CPU
    starvation in its first seconds)."""
    import viser  # noqa: F401

    from viewer import gui, scene  # noqa: F401

    scene.hull_mesh()
    scene.fin_mesh()
    if scenario is not None:
        scenario.trajectory(0.0)


def run_viewer(*, config, run: str, scenario, reference, host: str, port: int, rate: float = 20.0,
               trails: bool = True, prog: str = "fleet viewer", stop: threading.Event | None = None, on_ready=None,
               server=None, ask_fleet: bool = False) -> int:
    """Open the session and the web server (unless ``server`` is given: a started
    ``viser.ViserServer``, which is then stopped here too), loop until SIGTERM/SIGINT (or
    ``stop``), clean up. ``ask_fleet`` (no scenario given): the fleet's scenario from its plant
    (`fleet_scenario`), else what the traffic shows."""
    own = stop is None
    stop = stop if stop is not None else StopFlag()  # SIGTERM/SIGINT (main thread); safe against repeats
    cm = None
    try:
        try:
            cm = open_session(config)
            session = cm.__enter__()
        except Exception as exc:  # zenoh.ZError: router unreachable...
            print(f"{prog}: cannot open the zenoh session: {exc}", file=sys.stderr)
            if server is not None:
                server.stop()
            return 1
        try:
            if server is None:
                try:
                    server = start_viser(host, port)
                except Exception as exc:  # noqa: BLE001
                    print(f"{prog}: cannot start the web server on {host}:{port}: {exc}", file=sys.stderr)
                    return 1
            if scenario is None and ask_fleet:
                learnt = fleet_scenario(session, run=run, stop=stop)
                print(f"{prog}: {learnt.note}", file=sys.stderr, flush=True)
                scenario, reference = learnt.scenario, reference or learnt.reference
                if scenario is not None:
                    scenario.trajectory(0.0)  # (compiled code loaded now, as warm_up does)
            node = ViewerNode(session, run=run, scenario=scenario, reference=reference, server=server, rate_hz=rate,
                              trails=trails)
            real_port = server.get_port()
            shown = "127.0.0.1" if host in ("127.0.0.1", "localhost") else host
            url = f"http://{shown}:{real_port}"
            note = "" if real_port == port else f" (port {port} was busy)"
            if host not in ("127.0.0.1", "localhost", "::1"):
                print(f"{prog}: WARNING: serving on {host}, not only on this machine (--host)", file=sys.stderr)
            print(f"viewer ready url={url} run={run}", flush=True)
            print(f"Open {url} in a browser{note}. Ctrl-C to stop.", flush=True)
            if on_ready is not None:
                on_ready(url)
            node.run(stop)
        finally:
            if server is not None:
                try:
                    server.stop()
                except Exception:  # noqa: BLE001
                    pass
            cm.__exit__(None, None, None)
    finally:
        if own:
            stop.restore()
    return 0


if __name__ == "__main__":
    sys.exit(main())
