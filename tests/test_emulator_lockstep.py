"""Process-level tests of the lockstep emulator (`fleet run`): real processes, real zenoh on 127.0.0.1.

- lockstep equals the single-process engine (`fleet sim`) to <= 1e-9 over the whole run, for the
  paper's nominal, disturbance and noise cases and with a seeded netem delay + jitter + loss; with
  an acoustic channel (range-dependent delay and loss from the TRUE positions) under sensor noise; one
  longer nominal case at 1 kHz control;
- two lockstep runs with one seed are identical; `--hub` (router + plant + netem in one process)
  runs the same steps bit for bit;
- garbage, truncated, NaN-filled and wrong-type payloads on the run's keys are dropped and counted,
  every node keeps running and the result is unchanged (the barrier neither advances nor stalls);
- two runs at once (separate launchers; and two runs sharing ONE router) do not see each other.
"""

from __future__ import annotations

import re
import threading

import msgspec
import numpy as np
import pytest

from helpers_proc import (
    PAPER,
    START_S,
    run_deadline,
    sim_seconds,
    FleetRun,
    ProcGroup,
    fleet_sim,
    fleet_run,
    free_port,
    load_trace,
    new_run_id,
    node_argv,
    run_to_end,
    trace_diff,
    wait_until,
)

pytestmark = [pytest.mark.slow, pytest.mark.timeout(900)]  # a hang guard; the waits have derived deadlines

TOL = 1e-9
BASE = ["--t-end", "3", "--control-rate", "100", "--seed", "7"]
NETEM = "delay 30ms 10ms loss 10%"
# ~5-15 m apart: SNR 25 -> 10 dB, non-coherent FSK: the loss grows with range; 26.7 ms per packet
# against 10 ms between poses: the modem's queue fills and drops too; + a tc jitter and loss
ACOUSTIC = "acoustic sl 88dB nl 60dB modulation fsk delay 2ms 1ms loss 2%"
# the same on a shared medium: packets overlapping at a receiver (vessels 2 and 3 hear two) collide
ACOUSTIC_SHARED = "acoustic sl 88dB nl 60dB modulation fsk medium shared delay 2ms 1ms loss 2%"
CASES = {
    "nominal": ["--case", "nominal"],
    "disturbance": ["--case", "disturbance"],
    "noise": ["--case", "noise"],
    "netem": ["--case", "nominal", "--netem", NETEM],
    "acoustic": ["--case", "noise", "--netem", ACOUSTIC],
    "acoustic-shared": ["--case", "noise", "--netem", ACOUSTIC_SHARED],
}


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """runs(name, extra_args) -> (trace of `fleet run`, its --json report, trace of `fleet sim`); cached."""
    base = tmp_path_factory.mktemp("lockstep")
    cache: dict = {}

    def get(name: str, args: list[str]):
        if name not in cache:
            d = base / name
            d.mkdir()
            rc, fr = run_to_end([str(PAPER), *args, "--json", "--trace", str(d / "run.npz")], d, tag=f"ls-{name}")
            assert rc == 0, fr.diagnostics()
            fleet_sim([str(PAPER), *args, "--trace", str(d / "sim.npz")])
            cache[name] = (d / "run.npz", fr.json(), d / "sim.npz")
        return cache[name]

    return get


@pytest.mark.parametrize("name", list(CASES))
def test_lockstep_equals_engine(runs, name):
    args = BASE + CASES[name]
    run_trace, report, sim_trace = runs(name, args)
    tr = load_trace(run_trace)
    assert tr["t"].shape[0] == 300, "the whole run (3 s at 100 Hz) is recorded"
    diff = trace_diff(run_trace, sim_trace)
    assert max(diff.values()) <= TOL, diff
    assert report["mode"] == "lockstep" and report["dead_agents"] == [] and not report["diverged"]
    assert report["processes"] == 7  # router, netem, 4 agents, plant
    assert set(report["links"]) == {"1->2", "2->1", "2->3", "3->2", "3->4", "4->3"}
    if name == "netem":
        st = report["links"]
        assert all(s["dropped"] > 0 for s in st.values()), st  # 10 % of 300 per link
        assert all(25.0 <= s["mean_delay_ms"] <= 35.0 for s in st.values()), st
    elif name == "acoustic":
        assert max(diff.values()) == 0.0, diff  # bit for bit: the same true positions at every step
        st = report["links"]
        # the transmitter takes one pose in 26.7 ms (+ one waiting): at most ~3 of 8 poses per 80 ms
        assert all(0 < s["delivered"] < 0.45 * 300 for s in st.values()), st
        # bits / bitrate (26.7 ms) + queueing + d / c (~3-10 ms) + the tc delay (2 ms +- 1 ms)
        assert all(28.0 <= s["mean_delay_ms"] <= 60.0 for s in st.values()), st
    elif name == "acoustic-shared":
        assert max(diff.values()) == 0.0, diff
        st = report["links"]
        # 1 and 4 hear one neighbour each: nothing collides there; 2 and 3 hear two: collisions
        for into_end, into_middle in (("2->1", "1->2"), ("3->4", "4->3")):
            assert st[into_end]["delivered"] > 1.3 * st[into_middle]["delivered"], st
    else:
        assert all(s["dropped"] == 0 and s["delivered"] == 300 for s in report["links"].values())
        # the agents' report of the last step (keys.report): every pose and state of the run timed
        assert {k: d["n"] for k, d in report["link_delays_ms"].items()} == {k: 300 for k in report["links"]}
        assert {k: d["n"] for k, d in report["state_delays_ms"].items()} == {f"plant->{i}": 300 for i in (1, 2, 3, 4)}


@pytest.mark.parametrize("name", ["noise", "netem", "acoustic"])
def test_the_hub_runs_the_same_steps_as_three_processes(runs, tmp_path, name):
    """`fleet run --hub` (router, plant and netem node in one process): the same run bit for bit as
    the router, plant and netem node as three processes, and as the engine; the same link counts."""
    args = BASE + CASES[name]
    three_trace, three, sim_trace = runs(name, args)
    rc, fr = run_to_end([str(PAPER), *args, "--hub", "--json", "--trace", str(tmp_path / "hub.npz")], tmp_path,
                        tag=f"ls-hub-{name}")
    assert rc == 0, fr.diagnostics()
    hub = fr.json()
    assert load_trace(tmp_path / "hub.npz")["t"].shape[0] == 300
    assert max(trace_diff(tmp_path / "hub.npz", three_trace).values()) == 0.0
    assert max(trace_diff(tmp_path / "hub.npz", sim_trace).values()) <= TOL
    assert hub["processes"] == 5 and three["processes"] == 7  # hub + 4 agents; router, netem, 4 agents, plant
    assert hub["links"] == three["links"]
    assert hub["dead_agents"] == [] and hub["rms_consensus_error"] == three["rms_consensus_error"]


def test_an_agents_hub_bundle_carries_only_its_state_and_its_links_deliveries(tmp_path):
    """With the hub an agent's one input of a step is its bundle, which carries its vessel's state:
    the transport batches, the controller's view does not widen. Watched from outside for agent 2
    of the paper's chain (in-neighbours 1 and 3), with delay + loss on the links: every bundle to 2
    holds vessel 2's state, exactly the VesselState the plant publishes for it at that step, and
    poses of its in-neighbours only, each equal to the plant's published measurement of its source
    at the pose's step (what that agent would send: `wire.pose_of`); nothing of vessel 4. Agent 2's
    own pose, which no one in the loop reads with the hub, still goes out once someone subscribes
    to it (the agent sends it only while a subscriber matches): the plant's measurement too.
    The agent runs zenoh's runtime for one link (`fleet.transport.session.ONE_LINK_RUNTIME`): its
    app pool is handed over to rx, so it has no thread of an app pool (zenoh's default starts two)."""
    from fleet.transport import keys, wire
    from helpers_proc import thread_names, zenoh_client

    args = [str(PAPER), "--t-end", "20", "--control-rate", "100", "--seed", "7", "--case", "noise", "--netem",
            NETEM, "--hub", "--pace", "4"]
    bundles: list[bytes] = []
    own: list[bytes] = []  # agent 2's poses (its tx key)
    states: dict[tuple[int, int], bytes] = {}  # (vessel, step) -> the plant's VesselState payload
    lock = threading.Lock()
    with fleet_run(args, tmp_path, tag="ls-hub-view") as fr:
        fr.wait_ready()
        pools = {n.split("-")[0] for n in thread_names(fr.node("agent", "--id", "2")) if re.fullmatch(r"[a-z]+-\d+", n)}
        assert pools == {"rx", "tx", "net"}, pools
        with zenoh_client(fr.endpoint) as s:
            dec_st = wire.Decoder(wire.VesselState)

            def on_state(sample) -> None:
                payload = sample.payload.to_bytes()
                st = dec_st.decode(payload)
                if st is not None:
                    with lock:
                        states[(st.vessel, st.step)] = payload

            def on_rx(sample) -> None:
                with lock:
                    bundles.append(sample.payload.to_bytes())

            s.declare_subscriber(keys.all_vessels(run=fr.run_id, leaf="state"), on_state)
            def on_tx(sample) -> None:
                with lock:
                    own.append(sample.payload.to_bytes())

            s.declare_subscriber(keys.pose_rx(run=fr.run_id, vessel=2), on_rx)
            s.declare_subscriber(keys.pose_tx(run=fr.run_id, vessel=2), on_tx)
            wait_until(lambda: len(bundles) >= 300 and len(own) >= 100, timeout=run_deadline(5.0),
                       what="300 bundles to agent 2 and 100 of its poses")
            fr.proc.terminate()
            fr.wait(timeout=60)
    dec = wire.Decoder(wire.PoseBundle)
    with lock:
        got = [dec.decode(b) for b in bundles]
        plant = dict(states)
    assert all(b is not None for b in got) and len(got) >= 300
    srcs = set()
    checked = 0
    for b in got:
        assert b.dst == 2 and b.state is not None and b.state.vessel == 2 and b.state.step == b.step
        if (2, b.step) in plant:
            assert wire.encode(b.state) == plant[(2, b.step)], f"step {b.step}: not the plant's state of vessel 2"
            checked += 1
        for p in b.poses:
            srcs.add(p.src)
            assert p.src in (1, 3), f"step {b.step}: a pose of vessel {p.src} reached agent 2"
            if (p.src, p.step) in plant:
                st = wire.Decoder(wire.VesselState).decode(plant[(p.src, p.step)])
                assert (p.eta, p.nu) == (st.eta_meas, st.nu_meas), f"pose of {p.src} at {p.step}: not its measurement"
    assert srcs == {1, 3} and checked >= 250, (srcs, checked)
    with lock:
        mine = [wire.Decoder(wire.Pose).decode(b) for b in own]
    same = 0
    for p in mine:
        assert p is not None and p.src == 2
        if (2, p.step) in plant:
            st = wire.Decoder(wire.VesselState).decode(plant[(2, p.step)])
            assert (p.eta, p.nu) == (st.eta_meas, st.nu_meas), f"agent 2's pose at {p.step}: not its measurement"
            same += 1
    assert same >= 80, same


def test_lockstep_equals_engine_1khz(tmp_path):
    """The paper's own rate: 1 kHz control for 1 s (1000 barrier steps)."""
    args = ["--t-end", "1", "--control-rate", "1000", "--seed", "7", "--case", "nominal"]
    rc, fr = run_to_end([str(PAPER), *args, "--json", "--trace", str(tmp_path / "run.npz")], tmp_path, tag="ls-1k")
    assert rc == 0, fr.diagnostics()
    fleet_sim([str(PAPER), *args, "--trace", str(tmp_path / "sim.npz")])
    assert load_trace(tmp_path / "run.npz")["t"].shape[0] == 1000
    diff = trace_diff(tmp_path / "run.npz", tmp_path / "sim.npz")
    assert max(diff.values()) <= TOL, diff


def test_lockstep_repeatable(runs, tmp_path):
    """Two lockstep runs with one seed (netem jitter + loss draws included) are identical."""
    args = BASE + CASES["netem"]
    first, report1, _ = runs("netem", args)
    rc, fr = run_to_end([str(PAPER), *args, "--json", "--trace", str(tmp_path / "again.npz")], tmp_path, tag="ls-rep")
    assert rc == 0, fr.diagnostics()
    diff = trace_diff(first, tmp_path / "again.npz")
    assert max(diff.values()) == 0.0, diff
    assert fr.json()["links"] == report1["links"]


# ---- garbage on the wire ---------------------------------------------------------------------------


def _garbage_payloads() -> dict[str, list[bytes]]:
    """Per message kind: bytes that must all be refused by the strict decoders."""
    from fleet.transport import wire

    z6 = (0.0,) * 6
    nan6 = (float("nan"),) * 6
    inf6 = (float("inf"), 0.0, 0.0, 0.0, 0.0, 0.0)
    raw = msgspec.msgpack.encode
    st = wire.encode(wire.VesselState(vessel=2, step=5, t=0.05, eta=z6, nu=z6, eta_meas=z6, nu_meas=z6))
    pose = wire.Pose(src=2, step=5, t=0.05, seq=5, eta=z6, nu=z6)
    bundle = wire.encode(wire.PoseBundle(dst=2, step=5, t=0.05, poses=(pose,)))
    ctl = wire.encode(wire.Control(vessel=2, step=5, t=0.05, tau=z6))
    generic = [b"", b"\x00", b"garbage \xff\xfe not msgpack", bytes(range(256)), raw({"a": 1}), raw([1, 2, 3]),
               raw(["Pose"]), raw(["NoSuchType", 1, 2])]
    return {
        "state": generic + [st[: len(st) // 2], st[:-1],
                            raw(["VesselState", 1, 2, 5, 0.05, nan6, z6, z6, z6, False, 0.0]),
                            raw(["VesselState", 1, 2, 5, 0.05, z6, z6, inf6, z6, False, 0.0]),
                            raw(["VesselState", 99, 2, 5, 0.05, z6, z6, z6, z6, False, 0.0]),  # unknown version
                            raw(["VesselState", 1, 2, 5, 0.05, z6[:5], z6, z6, z6, False, 0.0]),  # short array
                            ctl],  # a valid message of another type
        "tx": generic + [wire.encode(pose)[:-3],
                         raw(["Pose", 1, 2, 5, 0.05, 5, nan6, z6]),
                         raw(["Pose", 1, 2, 5, float("nan"), 5, z6, z6]),
                         raw(["Pose", 2, 2, 5, 0.05, 5, z6, z6]),
                         raw(["Pose", 1, -1, 5, 0.05, 5, z6, z6]),  # vessel id < 1
                         st],
        "rx": generic + [bundle[:-1], bundle[: len(bundle) // 3],
                         raw(["PoseBundle", 1, 2, 5, 0.05, [["Pose", 1, 1, 5, 0.05, 5, nan6, z6]]]),
                         raw(["PoseBundle", 1, 2, 5, float("inf"), []]),
                         ctl],
        "tau": generic + [ctl[:-2], ctl[:7],
                          raw(["Control", 1, 2, 5, 0.05, nan6, 0, None]),
                          raw(["Control", 1, 2, 5, 0.05, z6, 0, inf6]),
                          raw(["Control", 1, 2, -3, 0.05, z6, 0, None]),  # negative step
                          raw(["Control", 7, 2, 5, 0.05, z6, 0, None]),  # unknown version
                          wire.encode(pose)],
        "formation": generic + [raw(["Formation", 1, 9, "slots", [[1, 2, nan6]], [], 0, 0.0]),
                                raw(["Formation", 1, 9, "bogus", [], [], 0, 0.0]),
                                wire.encode(wire.Formation(version=9, edges=((1, 2, z6),)))[:-4]],
        "netem/config": generic + [raw(["NetemConfig", 1, 9, 12345, None, 0, 0.0]),
                                   raw(["NetemConfig", 1, 9, "loss 100%", None, 0, float("nan")]),
                                   wire.encode(wire.NetemConfig(version=9, spec="loss 100%"))[:-2]],
        "command": generic + [raw(["Command", 1, "explode", {}, 0, 0.0]),
                              raw(["Command", 1, "set_noise", {"sigma": float("nan")}, 0, 0.0]),
                              raw(["Command", 1, "pause", {}, 0, float("nan")]),
                              wire.encode(wire.Command(name="stop"))[:-1]],
    }


class Spammer:
    """Publishes every garbage payload on the run's keys in a loop until stopped (its own thread)."""

    def __init__(self, session, run_id: str, only: tuple[str, ...] | None = None) -> None:
        from fleet.transport import keys

        g = _garbage_payloads()
        self.targets = []
        for v in (1, 2, 3, 4):
            self.targets += [(keys.plant_state(run=run_id, vessel=v), g["state"]),
                             (keys.pose_tx(run=run_id, vessel=v), g["tx"]),
                             (keys.pose_rx(run=run_id, vessel=v), g["rx"]),
                             (keys.control(run=run_id, vessel=v), g["tau"])]
        self.targets += [(keys.formation(run=run_id), g["formation"]),
                         (keys.netem_config(run=run_id), g["netem/config"]),
                         (keys.command(run=run_id), g["command"])]
        if only is not None:
            self.targets = [(k, p) for k, p in self.targets if k.endswith(only)]
        self.pubs = [(session.declare_publisher(k), payloads) for k, payloads in self.targets]
        self.sent = 0
        self.rounds = 0
        self.error: BaseException | None = None
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._loop, daemon=True)

    def _loop(self) -> None:
        try:
            i = 0
            while not self.stop.is_set():
                for pub, payloads in self.pubs:
                    pub.put(payloads[i % len(payloads)])
                    self.sent += 1
                i += 1
                self.rounds += 1
                self.stop.wait(0.02)
        except BaseException as exc:  # noqa: BLE001 - reported by the test
            self.error = exc

    def __enter__(self):
        self.thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop.set()
        self.thread.join(5)


def test_garbage_is_dropped_and_result_unchanged(runs, tmp_path):
    """Garbage on state/tx/rx/tau (every vessel), formation, netem/config and command during a
    lockstep run: dropped and counted; all nodes keep running; the trace equals a clean run's."""
    from helpers_proc import zenoh_client

    args = BASE + CASES["nominal"]
    clean, _, _ = runs("nominal", args)
    # --keep-logs: the node logs and result.npz are read after this successful run
    with fleet_run([str(PAPER), *args, "--json", "--keep-logs", "--trace", str(tmp_path / "dirty.npz")], tmp_path,
                   tag="ls-garb") as fr:
        fr.wait_ready()
        with zenoh_client(fr.endpoint) as s, Spammer(s, fr.run_id) as sp:
            # the launcher exits non-zero if the router, netem or plant dies; a dead agent shows in
            # dead_agents: so spamming until the launcher exits covers every node
            rc = fr.wait()
        assert sp.error is None, sp.error
    assert rc == 0, fr.diagnostics()
    assert sp.rounds >= 20, f"only {sp.rounds} garbage rounds were sent during the run"
    diff = trace_diff(clean, tmp_path / "dirty.npz")
    assert max(diff.values()) == 0.0, f"garbage changed the result: {diff}"
    rep = fr.json()
    assert rep["dead_agents"] == []
    assert rep["dropped_messages"] > 0, "the agents' decoders counted no dropped message"
    with np.load(fr.logdir() / "result.npz") as r:
        assert int(r["dropped"]) > 0, "the plant counted no dropped tau/command message"
    for log in sorted(fr.logdir().glob("*.log")):
        text = log.read_text(errors="replace")
        assert "Traceback" not in text, f"{log.name}:\n{text[-3000:]}"


@pytest.mark.parametrize("layout", ["three", "hub"])
def test_lost_messages_are_sent_again_and_the_run_is_unchanged(runs, tmp_path, layout):
    """One lockstep message of each kind left out, as a session its router dropped loses it
    (FLEET_LOSE_ONCE): a state, a pose, a bundle and a tau. Without the repeat protocol the barrier
    waits for good; with it each costs about plant.node.RESEND_S and the trace equals a clean run's
    bit for bit (a repeat is answered with what was sent, never computed again). With the hub an
    agent's one input of a step is its bundle, which carries its state, and no pose is in the loop
    (the hub's netem node takes them from the plant): two bundles and a tau."""
    import os

    from fleet.transport.nodeutil import LOSE_ONCE_ENV
    from plant.node import RESEND_S

    args = BASE + CASES["netem"]
    clean, _, _ = runs("netem", args)
    env = dict(os.environ)
    if layout == "hub":
        env[LOSE_ONCE_ENV] = "netem:bundle2@5,netem:bundle1@80,agent4:tau@120"
        args = args + ["--hub"]
    else:
        env[LOSE_ONCE_ENV] = "plant:state2@5,agent3:pose@40,netem:bundle1@80,agent4:tau@120"
    with fleet_run([str(PAPER), *args, "--json", "--keep-logs", "--trace", str(tmp_path / "lossy.npz")], tmp_path,
                   tag="ls-lose", env=env) as fr:
        fr.wait_ready()
        rc = fr.wait(timeout=run_deadline(3.0) + 4 * 4 * RESEND_S)
    assert rc == 0, fr.diagnostics()
    diff = trace_diff(clean, tmp_path / "lossy.npz")
    assert max(diff.values()) == 0.0, f"a repeated message changed the result: {diff}"
    with np.load(fr.logdir() / "result.npz") as r:
        assert int(r["resent"]) >= (3 if layout == "hub" else 4), int(r["resent"])  # one at least per lost message
    assert "sent again" in fr.stderr() or any("sent again" in p.read_text() for p in fr.logdir().glob("*.log"))
    assert fr.json()["dead_agents"] == []


def test_garbage_counted_for_plant_and_netem(tmp_path):
    """Garbage only on keys that the plant (tau, command) and the netem node (netem/config) read:
    --json's dropped_messages must count it. (Was xfail until 4ac9c4c: the launcher summed only the
    agents' telemetry and the netem node published no count.)"""
    from helpers_proc import zenoh_client

    args = BASE + CASES["nominal"]
    with fleet_run([str(PAPER), *args, "--json", "--keep-logs"], tmp_path, tag="ls-garb2") as fr:
        fr.wait_ready()
        with zenoh_client(fr.endpoint) as s, Spammer(s, fr.run_id, only=("/tau", "/command", "/netem/config")) as sp:
            rc = fr.wait()
    assert rc == 0, fr.diagnostics()
    assert sp.rounds >= 20
    with np.load(fr.logdir() / "result.npz") as r:
        plant_dropped = int(r["dropped"])
    assert plant_dropped > 0
    # the agents read none of these keys: the rest is the netem node's count (netem/config garbage)
    assert fr.json()["dropped_messages"] > plant_dropped


# ---- two runs on one machine -------------------------------------------------------------------------


def test_two_runs_at_once(runs, tmp_path):
    """Two launchers at once (own run ids, own routers): each equals its own `fleet sim`. Each is
    paced to 0.5x real time (6 s of wall time after its start; the result is the same), so that
    the two overlap however differently their starts take on a loaded machine (seen: an unpaced
    run done in ~1 s, before the other's start was over, with one core busy)."""
    a_args = BASE + CASES["disturbance"]
    b_args = BASE + CASES["netem"]
    _, _, a_sim = runs("disturbance", a_args)
    _, _, b_sim = runs("netem", b_args)
    paced = ["--pace", "0.5"]
    a = FleetRun([str(PAPER), *a_args, *paced, "--json", "--trace", str(tmp_path / "a.npz")], tmp_path, tag="two-a")
    b = FleetRun([str(PAPER), *b_args, *paced, "--json", "--trace", str(tmp_path / "b.npz")], tmp_path, tag="two-b")
    try:
        a.start()
        b.start()
        a.wait_ready()
        b.wait_ready()
        assert b.proc.poll() is None and a.proc.poll() is None, "the runs did not overlap"
        ra, rb = a.wait(), b.wait()
    finally:
        a.cleanup()
        b.cleanup()
    assert ra == 0, a.diagnostics()
    assert rb == 0, b.diagnostics()
    da, db = trace_diff(a_sim, tmp_path / "a.npz"), trace_diff(b_sim, tmp_path / "b.npz")
    assert max(da.values()) <= TOL, da
    assert max(db.values()) <= TOL, db


def test_two_runs_share_one_router(runs, tmp_path):
    """Two runs whose nodes all connect to ONE router: only the fleet/<run>/ prefix separates them."""
    a_args = BASE + CASES["disturbance"]
    b_args = BASE + CASES["noise"]
    _, _, a_sim = runs("disturbance", a_args)
    _, _, b_sim = runs("noise", b_args)
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    rids = {"a": new_run_id("share-a"), "b": new_run_id("share-b")}
    g = ProcGroup(run_ids=list(rids.values()))
    try:
        import sys

        router_out = tmp_path / "router.out"
        router = g.start([sys.executable, "-m", "fleet.transport.router", "--listen", ep], log=tmp_path / "router.log",
                         stdout=router_out)
        wait_until(lambda: "router listening" in router_out.read_text(), timeout=START_S, what="router")
        plants = {}
        for name, args in (("a", a_args), ("b", b_args)):
            rid = rids[name]
            extra = [*args, "--time-mode", "lockstep"]
            g.start(node_argv("netem", PAPER, run_id=rid, endpoint=ep, extra=extra), log=tmp_path / f"{name}-netem.log")
            for i in (1, 2, 3, 4):
                g.start(node_argv("agent", PAPER, run_id=rid, endpoint=ep, extra=[*extra, "--id", str(i)]),
                        log=tmp_path / f"{name}-agent{i}.log")
            plants[name] = g.start(node_argv("plant", PAPER, run_id=rid, endpoint=ep,
                                             extra=[*extra, "--result", str(tmp_path / f"{name}.npz")]),
                                   log=tmp_path / f"{name}-plant.log")
        for name, p in plants.items():
            try:
                rc = p.wait(timeout=run_deadline(sim_seconds(a_args)))
            except Exception:
                rc = None
            assert rc == 0, f"plant {name}: rc {rc}\n{(tmp_path / f'{name}-plant.log').read_text()[-2000:]}"
        assert router.poll() is None
    finally:
        g.cleanup()
    for name, sim in (("a", a_sim), ("b", b_sim)):
        with np.load(tmp_path / f"{name}.npz") as r:
            got = {k: r[k] for k in ("t", "eta", "nu", "tau")}
        d = trace_diff(got, sim)
        assert max(d.values()) <= TOL, (name, d)


# ---- a live change to an acoustic channel --------------------------------------------------------------


@pytest.mark.parametrize("at_step", [["--apply-at-step", "600"], []], ids=["at-step", "asap"])
def test_live_set_all_acoustic_equals_the_engine(tmp_path, at_step):
    """`fleet netem set all acoustic ...` during a lockstep run (noise case): applied at a defined step,
    acknowledged with it; the engine with the same change at that step gives the same trace, bit for bit.
    (The netem node reads the plant's states only from then on: "asap" waits for the first step whose
    true positions it holds.)"""
    import re
    import subprocess

    from helpers_proc import FLEET, REPO

    from fleet.run.engine import simulate
    from fleet.run.linkbus import LinkBus
    from fleet.run.scenario import configure, load_scenario
    from fleet.apps.sweep import ScheduledLinks
    from netem.spec import parse_netem_spec

    from fleet.apps.cli import stale_from_run

    # 12 s simulated, paced to real time (the same steps, later): the CLI (a fresh interpreter) has 6 s to
    # connect before step 600 and 11 s before 1100, however fast the run would go (unpaced it took 4-6 s
    # of wall time in all, and failed once beside the rest of the suite); the CLI waits up to 30 s for
    # the ack of step 600 (its default 5 s is less than the 6 s to it)
    args = ["--t-end", "12", "--control-rate", "100", "--seed", "7", "--case", "noise", "--netem", "delay 10ms",
            "--pace", "1"]
    words = ACOUSTIC.split()
    with fleet_run([str(PAPER), *args, "--json", "--trace", str(tmp_path / "run.npz")], tmp_path, tag="ls-live-ac") as fr:
        fr.wait_ready()
        p = subprocess.run(FLEET + ["netem", "set", "--run", fr.run_id, "--connect", fr.endpoint, "--timeout", "30",
                                    *at_step, "all", *words], capture_output=True, text=True, timeout=60, cwd=str(REPO),
                           stdin=subprocess.DEVNULL)
        rc = fr.wait(timeout=120)
    assert rc == 0, fr.diagnostics()
    assert p.returncode == 0, p.stderr
    m = re.search(r"at step (\d+)", p.stdout)
    assert m is not None, p.stdout
    step = int(m.group(1))
    # at the asked step (or the next one the node processed, had it come late); asap: some step of the run
    assert (600 <= step < 1100) if at_step else (0 < step < 1150), step
    run = configure(load_scenario(PAPER), case="noise", t_end=12.0, control_hz=100.0, seed=7)
    bus = LinkBus(spec=parse_netem_spec("delay 10ms"), n=run.n, adjacency=run.scenario.adjacency, seed=run.seed)
    res = simulate(run, links=ScheduledLinks(bus, [(step * run.h, f"*: {ACOUSTIC}")]), stale=stale_from_run(run),
                   record_theta=False)
    diff = trace_diff(tmp_path / "run.npz", {"t": res.t, "eta": res.eta, "nu": res.nu, "tau": res.tau})
    assert max(diff.values()) == 0.0, diff
    assert fr.json()["links"]["1->2"]["dropped"] > 0  # the acoustic channel took over
