"""`fleet viewer`: the live web viewer, a zenoh client attached to a running fleet.

    fleet viewer [--connect tcp/127.0.0.1:7447] [--run ID] [--scenario FILE] [--port 8080]
                 [--host 127.0.0.1] [--reference slots|shared]

The viewer is just another subscriber: it never slows the fleet. Its session downsamples the
per-vessel state and telemetry at ingress (zenoh ``downsampling`` rules, one per key: a wildcard
rule would share one budget between all vessels), so the Python callbacks run ~30 times a second
per vessel whatever the plant's rate, and those callbacks only copy bytes into inboxes. Decoding,
state and drawing happen in the update loop (:meth:`ViewerNode.run`), which owns the scene. With a
web server and no browser connected for ``UNWATCHED_AFTER_S``, the viewer stops subscribing to the
states and telemetry (the plant then does not even encode the states) until a page connects.

:class:`ViewerNode` is the wiring around the pure state model (`viewer.state.FleetState`: what the
viewer knows of the fleet and the requests it builds, no zenoh, viser or clock of its own). Its
handlers (:meth:`~ViewerNode.on_formation_apply`,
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
import queue
import sys
import threading
import time
from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np

from fleet.apps.runs import live_runs, resolve_args
from fleet.transport import keys, wire
from fleet.transport.nodeutil import RUN_INFO_TIMEOUT_S, StopFlag
from fleet.transport.options import port_value, rate_hz
from fleet.transport.session import add_zenoh_args, config_from_args, declare_lockstep_publisher, open_session
from viewer import validate as V
from viewer.lighting import add_environment_arg, configure_environment
from viewer.state import (  # noqa: F401  (re-exported: the viewer's names before the state model moved out)
    MAX_AMPLITUDE,
    MAX_SIGMA,
    SILENT_AFTER_S,
    FleetState,
    LinkWindow,
    Result,
    acoustic_health,
)

__all__ = ["Result", "ViewerNode", "LinkWindow", "FleetScenario", "fleet_scenario", "build_parser", "main",
           "ingress_downsampling", "acoustic_health", "FleetState"]

STATE_HZ = 30.0
TELEMETRY_HZ = 20.0
MAX_DOWNSAMPLED_VESSELS = 64
#: s the plant has to answer the viewer's start-up query for the run's newest Formation
FORMATION_FETCH_S = 2.0
#: s without a browser after which the viewer stops subscribing to the vessels' states and
#: telemetry (a page reload does not churn the subscriptions)
UNWATCHED_AFTER_S = 2.0
#: the update loop's rate (Hz) once no page is connected and the states and telemetry are left
#: (`ViewerNode._audience`): nothing to draw or to collect, only the clock, the link statistics and
#: the acks to take in; a page that connects is seen within 1 / IDLE_RATE_HZ s
IDLE_RATE_HZ = 4.0


def ingress_downsampling(run: str, *, n: int = MAX_DOWNSAMPLED_VESSELS) -> list[dict]:
    """zenoh ``downsampling`` config: per-vessel ingress rules for state and telemetry."""
    rules = []
    for i in range(1, n + 1):
        rules.append({"key_expr": keys.plant_state(run=run, vessel=i), "freq": STATE_HZ})
        rules.append({"key_expr": keys.telemetry(run=run, vessel=i), "freq": TELEMETRY_HZ})
    rules.append({"key_expr": keys.clock(run=run), "freq": 10.0})
    return [{"flows": ["ingress"], "messages": ["put"], "rules": rules}]


class ViewerNode(FleetState):
    """The viewer's wiring around its state model (`viewer.state.FleetState`, see the module
    docstring): zenoh subscribers into inboxes, publishers for its requests, the scene and the GUI,
    the update loop.

    ``session``: an open zenoh session (``fleet.transport.session.open_session``), or None for a node
    that cannot publish (state tests). ``server``: a ``viser.ViserServer`` or None (no scene, no GUI).
    ``scenario``, ``reference``, ``silent_after_s``: as `FleetState`. ``rate_hz``: the update loop's
    rate (Hz); ``trail_seconds``: the trails' length (s); ``clock``: monotonic s (tests give their own).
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
        super().__init__(run=run, scenario=scenario, reference=reference, silent_after_s=silent_after_s,
                         clock=clock, wall_clock=time.time)
        self.session = session
        self.server = server
        self.rate_hz = float(rate_hz)
        self.trail_seconds = float(trail_seconds)
        self.trails = bool(trails)
        self.plot_window_s = float(plot_window_s)
        self.published: list[wire.Msg] = []  # everything this node published (for tests/logs)
        self._latest = wire.LatestInbox()
        self._fifo = wire.FifoInbox()
        self._alive_q: queue.SimpleQueue[tuple[str, bool]] = queue.SimpleQueue()
        self._pubs: dict[str, Any] = {}
        self.scene = None
        self.gui = None
        self._plots = None
        self._tick = 0
        self._idle = False  # no page and no states: the loop runs at IDLE_RATE_HZ (step)
        self._state_subs: list[Any] = []  # the vessels' states and telemetry, while someone watches (_audience)
        self._unwatched_since: float | None = None  # clock s since when no browser has been connected
        if session is not None:
            self._declare()

    # ------------------------------------------------------------------ zenoh

    def _declare(self) -> None:
        s, r = self.session, self.rid
        self._watch_states(True)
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

    def _watch_states(self, on: bool) -> None:
        """Subscribe to the vessels' states and telemetry (``on``) or stop. While no subscriber
        matches, a hub's plant does not even encode the states (`plant.node.PlantNode.publish_states`),
        so an unwatched viewer costs the fleet nothing for the 100 Hz streams its ingress
        downsampling would drop, and nothing of its own for either stream."""
        if on == bool(self._state_subs):
            return
        if on:
            self.states_resumed()  # the vessels are not silent for the time the first samples take
            self._state_subs = [self.session.declare_subscriber(keys.all_vessels(run=self.rid, leaf=leaf), self._latest)
                                for leaf in ("state", "telemetry")]
            if self.scene is not None:
                self.scene.reset_trails()  # no line drawn across the time no one watched
        else:
            for sub in self._state_subs:
                sub.undeclare()
            self._state_subs = []

    def _audience(self, watched: bool) -> None:
        """(loop thread, once the scene is built: until then the states may be what shows the fleet's
        vessels, so they stay subscribed) The states and telemetry follow the audience: subscribed
        while a browser is connected, and until UNWATCHED_AFTER_S s after the last one left."""
        if self.session is None:
            return
        if watched:
            self._unwatched_since = None
            self._watch_states(True)
            return
        now = self.now()
        if self._unwatched_since is None:
            self._unwatched_since = now
        elif now - self._unwatched_since >= UNWATCHED_AFTER_S:
            self._watch_states(False)

    def _put(self, name: str, msg: wire.Msg) -> None:
        pub = self._pubs.get(name)
        if pub is None:
            raise RuntimeError("this viewer has no zenoh session: cannot publish")
        pub.put(wire.encode(msg))
        with self._lock:
            self.published.append(msg)

    # ------------------------------------------------------------------ handlers (any thread)

    def _ready(self, which: str, pub: str) -> Result | None:
        if which == "formation" and self.adjacency is None:
            return self.refused(which, V.InputError("the fleet's graph is not known yet"))
        if self._pubs.get(pub) is None:
            return self.refused(which, V.InputError("no zenoh session"))
        return None

    def _publish_formation(self, make: Callable[[], V.FormationEdit], what: Callable[[V.FormationEdit], str]) -> Result:
        if (r := self._ready("formation", "formation")) is not None:
            return r
        try:
            edit = make()
        except (V.InputError, ValueError, TypeError) as exc:
            return self.refused("formation", exc)
        text = what(edit)
        with self._lock:  # one version per message, in the order published
            msg = self.formation_request(edit)
            self._put("formation", msg)
            self.formation_sent(msg, edit, text)
        return Result(True, f"sent version {msg.version}: {text}", msg.version)

    def on_formation_apply(self, i: int, j: int, xyz) -> Result:
        """Set Delta_ij = xyz (m; Delta_ji = -xyz; attitude 0) and publish it (if valid)."""
        def what(edit: V.FormationEdit) -> str:
            x, y, z = edit.delta[int(i) - 1, int(j) - 1, :3]
            return f"Delta_{i}{j} = ({x:g}, {y:g}, {z:g})"

        return self._publish_formation(lambda: self.edge_edit(i, j, xyz), what)

    def on_preset(self, name: str, spacing) -> Result:
        """A preset shape (``validate.PRESETS``) scaled by ``spacing`` (m), published."""
        return self._publish_formation(lambda: self.preset_edit(name, spacing),
                                       lambda edit: f"preset {name}, spacing {float(spacing):g} m")

    def on_slot_move(self, vessel: int, position) -> Result:
        """Move a vessel's slot to ``position`` (m, relative to the formation centre), published."""
        return self._publish_formation(lambda: self.slot_edit(vessel, position),
                                       lambda edit: f"slot of vessel {vessel} moved")

    def on_link_apply(self, link: str, *, delay_ms=0.0, jitter_ms=0.0, loss_pct=0.0, cut: bool = False,
                      acoustic: str | None = None) -> Result:
        """Build the tc-netem text for ``link`` ("all", "i->j", "i<->j") and publish it (``acoustic``:
        the acoustic sub-words, None for a plain link)."""
        if (r := self._ready("links", "netem_config")) is not None:
            return r
        try:
            with self._lock:
                msg = self.netem_request(link, delay_ms=delay_ms, jitter_ms=jitter_ms, loss_pct=loss_pct, cut=cut,
                                         acoustic=acoustic)
                self._put("netem_config", msg)
                self.netem_sent_as(msg)
        except (V.InputError, ValueError, TypeError) as exc:
            return self.refused("links", exc)
        return Result(True, f"sent '{msg.spec}'", msg.version)

    def on_command(self, name: str, **args) -> Result:
        """A plant command (`FleetState.command_request`), published."""
        if (r := self._ready("plant", "command")) is not None:
            return r
        try:
            msg = self.command_request(name, **args)
        except (V.InputError, ValueError, TypeError) as exc:
            return self.refused("plant", exc)
        self._put("command", msg)
        clean = msg.args
        text = name + (" " + ", ".join(f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}" for k, v in clean.items()) if clean else "")
        with self._lock:
            self.status["plant"] = f"sent {text}"
        return Result(True, f"sent {text}")

    # ------------------------------------------------------------------ incoming (loop thread)

    def drain(self) -> int:
        """Process everything that arrived (loop thread). Returns the number of samples."""
        count = 0
        while True:
            try:
                key, present = self._alive_q.get_nowait()
            except queue.Empty:
                break
            self.on_alive(key, present)
            count += 1
        for key, payload in self._fifo.drain():
            self.on_message(key, payload)
            count += 1
        for key, payload in self._latest.take().items():
            self.on_message(key, payload)
            count += 1
        return count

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

    def step(self) -> None:
        """One loop iteration: drain inboxes, then draw (if there is a server)."""
        self.drain()
        self._tick += 1
        if self.server is None:
            return
        self._ensure_views()
        if self.scene is None:
            return
        watched = bool(self.server.get_clients())
        self._audience(watched)
        self._idle = not watched and not self._state_subs
        if not watched:  # nobody watching: send nothing; the trails go on while the states come
            if self._state_subs:
                self.scene.collect(self.frame())
            return
        fr = self.frame()
        self.scene.update(fr)
        if self._tick % 2 == 0:
            self.scene.follow_camera(list(self.server.get_clients().values()), fr.eta)
        if self.gui is not None:
            self.gui.refresh(self._tick, fr)

    def run(self, stop: threading.Event) -> None:
        """Loop at ``rate_hz`` (IDLE_RATE_HZ while no one watches) until ``stop`` is set."""
        period = 1.0 / self.rate_hz
        nxt = time.monotonic()
        while not stop.is_set():
            try:
                self.step()
            except Exception as exc:  # noqa: BLE001 - a drawing error must not kill the viewer
                print(f"fleet viewer: update error: {exc!r}", file=sys.stderr)
            nxt += max(period, 1.0 / IDLE_RATE_HZ) if self._idle else period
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
    add_environment_arg(p)
    add_zenoh_args(p)
    return p


def start_viser(host: str, port: int, *, environment: str = "none"):
    """A started ``viser.ViserServer`` on ``host``:``port`` (TCP) with the viewer's theme and
    ``environment`` lighting (see :func:`viewer.lighting.configure_environment`)."""
    import viser

    server = viser.ViserServer(host=host, port=port, label="fleet viewer", verbose=False)
    server.gui.configure_theme(control_width="large", show_logo=False, dark_mode=False)
    server.gui.main_panel.dock_right()  # (what viser's deprecated control_layout="fixed" did)
    configure_environment(server, environment=environment)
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
        environment=args.environment,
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
               server=None, ask_fleet: bool = False, environment: str = "none") -> int:
    """Open the session and the web server (unless ``server`` is given: a started
    ``viser.ViserServer``, which is then stopped here too; else one with ``environment``
    lighting), loop until SIGTERM/SIGINT (or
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
                    server = start_viser(host, port, environment=environment)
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
