"""ViewerNode handlers over real zenoh (a router process + the fake fleet process), no browser.

What reaches the fleet is read from the fake fleet's own record (it prints every Formation,
NetemConfig and Command it receives). "Nothing was published" is checked with a sentinel: after
the refused input the test sends a valid command on the same session and waits until the fleet
has it; zenoh keeps the order of one session's reliable messages, so anything the refused input
had published would have arrived first.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent / "browser"))
import fleetproc as fp  # noqa: E402
from helpers_proc import wait_until  # noqa: E402

from fleet.transport import wire  # noqa: E402
from fleet.run.scenario import load_scenario  # noqa: E402
from fleet.transport.session import make_config, open_session  # noqa: E402
from viewer.app import ViewerNode, ingress_downsampling  # noqa: E402

pytestmark = [pytest.mark.slow, pytest.mark.timeout(900)]  # a hang guard; the waits have derived deadlines

RUN = "vnode"


@pytest.fixture(scope="module")
def fleet():
    procs = []
    try:
        router, ep = fp.start_router(RUN)
        procs.append(router)
        fake = fp.start_fake_fleet(ep, RUN)
        procs.append(fake)
        yield ep, fake
    finally:
        for p in reversed(procs):
            p.stop()


@pytest.fixture()
def node(fleet):
    ep, _ = fleet
    import json

    cfg = make_config(mode="client", connect=[ep])
    cfg.insert_json5("downsampling", json.dumps(ingress_downsampling(RUN, n=8)))
    with open_session(cfg) as s:
        n = ViewerNode(s, run=RUN, scenario=load_scenario(fp.PAPER), reference="slots")
        assert n.wait_for(lambda: len(n.live_agents()) == 4 and n.clock_msg is not None and len(n.links) == 6, 20), \
            "no fleet traffic"
        yield n


def sentinel(node: ViewerNode, fake: fp.Proc) -> int:
    """Send a unique set_noise and wait until the fleet has it; return the number of events
    recorded before it."""
    sigma = round(float(np.random.default_rng().uniform(0.001, 0.999)), 6)
    assert node.on_command("set_noise", sigma=sigma).ok
    fake.wait_event(lambda e: e.get("event") == "command" and e.get("args", {}).get("sigma") == sigma)
    evs = fake.events()
    for k, e in enumerate(evs):
        if e.get("event") == "command" and e.get("args", {}).get("sigma") == sigma:
            return k
    raise AssertionError("sentinel not found")


def test_valid_edit_is_published_versioned_and_applied_by_every_agent(node, fleet):
    _, fake = fleet
    v0 = node.formation_version
    res = node.on_formation_apply(2, 3, (-12.0, 1.5, 0.0))
    assert res.ok and res.version > v0
    ev = fake.wait_event(lambda e: e.get("event") == "formation" and e["version"] == res.version)
    edges = {(i, j): d for i, j, d in ev["edges"]}
    assert edges[(2, 3)] == [-12.0, 1.5, 0.0, 0.0, 0.0, 0.0]
    assert edges[(1, 2)] == [0.0, 10.0, 0.0, 0.0, 0.0, 0.0]
    assert ev["reference"] == "slots"
    h = np.array([o[1] for o in ev["offsets"]])
    assert np.allclose(h.sum(axis=0), 0.0)
    assert np.allclose(h[1, :3] - h[2, :3], [-12.0, 1.5, 0.0])
    # every live agent reports the version in its telemetry
    assert node.wait_for(lambda: node.all_applied(res.version), 15)
    assert node.formation_text().startswith(f"version {res.version} applied by 4/4 agents")
    # the fake fleet follows the new shape: the shape error falls
    assert node.wait_for(lambda: (node.shape_error() or 9.0) < 0.5, 20)


@pytest.mark.parametrize(
    "xyz,match",
    [((float("nan"), 0.0, 0.0), "finite"), ((9999.0, 0.0, 0.0), "out of range"), (("x", 0, 0), "not a number")],
)
def test_invalid_edit_publishes_nothing(node, fleet, xyz, match):
    _, fake = fleet
    before = len(fake.events("formation"))
    published = len(node.published)
    res = node.on_formation_apply(1, 2, xyz)
    assert not res.ok and match in res.message
    assert node.status["formation"] == res.message
    k = sentinel(node, fake)
    assert len([e for e in fake.events()[:k] if e["event"] == "formation"]) == before
    assert not any(isinstance(m, wire.Formation) for m in node.published[published:])


def test_edit_on_a_non_edge_is_refused(node, fleet):
    _, fake = fleet
    before = len(fake.events("formation"))
    res = node.on_formation_apply(1, 3, (1.0, 0.0, 0.0))
    assert not res.ok and "not an edge" in res.message
    k = sentinel(node, fake)
    assert len([e for e in fake.events()[:k] if e["event"] == "formation"]) == before


def test_preset_and_slot_drag_reach_every_agent(node, fleet):
    _, fake = fleet
    res = node.on_preset("diamond", 8.0)
    assert res.ok
    fake.wait_event(lambda e: e.get("event") == "formation" and e["version"] == res.version)
    assert node.wait_for(lambda: node.all_applied(res.version), 15)
    res2 = node.on_slot_move(3, (1.0, -6.0, 2.0))
    assert res2.ok and res2.version == res.version + 1
    ev = fake.wait_event(lambda e: e.get("event") == "formation" and e["version"] == res2.version)
    h = {i: np.array(v[:3]) for i, v in ev["offsets"]}
    edges = {(i, j): np.array(d[:3]) for i, j, d in ev["edges"]}
    # Delta on vessel 3's edges follows the dragged slot (relative to the others' slots)
    np.testing.assert_allclose(edges[(2, 3)], h[2] - h[3], atol=1e-9)
    np.testing.assert_allclose(edges[(3, 4)], h[3] - h[4], atol=1e-9)
    assert node.wait_for(lambda: node.all_applied(res2.version), 15)


def test_link_cut_is_acknowledged_and_shows_drops(node, fleet):
    _, fake = fleet
    res = node.on_link_apply("2->3", cut=True)
    assert res.ok and res.version is not None
    ev = fake.wait_event(lambda e: e.get("event") == "netem_config" and e["version"] == res.version)
    assert ev["spec"] == "2->3: cut"
    assert node.wait_for(lambda: res.version in node.netem_acks, 10)
    assert node.netem_acks[res.version].ok
    assert "netem applied" in node.status["links"]
    d0 = node.links["2->3"].last.dropped

    def dropping() -> bool:
        h = node.link_health().get((2, 3))
        w = node.links["2->3"]
        return h is not None and h.cut and w.last.dropped > d0 + 5 and w.ratio() is not None and w.ratio() < 0.5

    assert node.wait_for(dropping, 10)
    # the other direction still delivers
    assert node.link_health()[(3, 2)].cut is False
    # heal the link: delay and loss on it
    res2 = node.on_link_apply("2->3", delay_ms=50, jitter_ms=10, loss_pct=5)
    fake.wait_event(lambda e: e.get("event") == "netem_config" and e["version"] == res2.version)
    assert node.wait_for(lambda: res2.version in node.netem_acks and not node.link_health()[(2, 3)].cut, 10)
    assert node.link_fields("2->3") == pytest.approx((50.0, 10.0, 5.0, False))


def test_invalid_link_fields_publish_nothing(node, fleet):
    _, fake = fleet
    before = len(fake.events("netem_config"))
    for kw in (dict(loss_pct=150), dict(delay_ms=-5), dict(jitter_ms=5)):
        res = node.on_link_apply("1->2", **kw)
        assert not res.ok
    assert not node.on_link_apply("1->4", delay_ms=5).ok  # not a link of the graph
    k = sentinel(node, fake)
    assert len([e for e in fake.events()[:k] if e["event"] == "netem_config"]) == before


def test_netem_refusal_is_reported(node, fleet):
    # a spec the fake's netem parser refuses although the builder accepts it: 'all' with a
    # vessel outside the fleet cannot be built, so publish a raw NetemConfig instead
    node._netem_version += 1
    v = node._netem_version
    node._put("netem_config", wire.NetemConfig(version=v, spec="7->8: delay 5ms"))
    node.netem_sent[v] = "7->8: delay 5ms"
    assert node.wait_for(lambda: v in node.netem_acks, 10)
    assert not node.netem_acks[v].ok
    assert "refused" in node.status["links"]


def test_plant_commands(node, fleet):
    _, fake = fleet
    assert node.on_command("pause").ok
    assert node.wait_for(lambda: node.clock_msg is not None and node.clock_msg.paused, 10)
    assert node.on_command("resume").ok
    assert node.wait_for(lambda: node.clock_msg is not None and not node.clock_msg.paused, 10)
    assert node.on_command("set_disturbance", enabled=True, amplitude=50.0).ok
    fake.wait_event(lambda e: e.get("name") == "set_disturbance" and e["args"] == {"enabled": True, "amplitude": 50.0})
    for bad in (dict(name="set_noise", sigma=-1), dict(name="set_noise", sigma=float("nan")),
                dict(name="set_disturbance", enabled=True, amplitude=-3), dict(name="explode"),
                dict(name="pause", now=True)):
        name = bad.pop("name")
        assert not node.on_command(name, **bad).ok


def test_a_second_viewer_sees_the_first_ones_formation(node, fleet):
    ep, fake = fleet
    with open_session(make_config(mode="client", connect=[ep])) as s2:
        other = ViewerNode(s2, run=RUN, scenario=load_scenario(fp.PAPER), reference="slots")
        assert other.wait_for(lambda: other.clock_msg is not None, 10)
        res = node.on_formation_apply(1, 2, (0.5, 11.0, 0.0))
        assert res.ok
        assert other.wait_for(lambda: other.formation_version == res.version, 10)
        np.testing.assert_allclose(other.delta[0, 1, :3], [0.5, 11.0, 0.0])
        # its next version is above the first viewer's
        res2 = other.on_formation_apply(1, 2, (0.0, 10.0, 0.0))
        assert res2.version > res.version
        assert node.wait_for(lambda: node.formation_version == res2.version, 10)


def test_without_a_scenario_the_graph_is_learnt_from_the_traffic(fleet):
    ep, fake = fleet
    with open_session(make_config(mode="client", connect=[ep])) as s:
        node = ViewerNode(s, run=RUN)  # no scenario: no graph, no Delta, no trajectory
        assert node.wait_for(lambda: node.adjacency is not None, 20)
        assert node.n == 4 and node.edges == [(1, 2), (2, 3), (3, 4)]
        assert "unknown" in node.formation_text()
        res = node.on_preset("line", 6.0)
        assert res.ok
        fake.wait_event(lambda e: e.get("event") == "formation" and e["version"] == res.version)
        assert node.wait_for(lambda: node.all_applied(res.version), 15)
        assert node.frame().ref is None  # slots drawn around the fleet's centroid


def test_viewer_cli_exits_cleanly_on_sigterm(fleet):
    ep, _ = fleet
    from fleet.transport.session import free_tcp_port

    v, url = fp.start_viewer(ep, RUN, free_tcp_port())
    try:
        assert url.startswith("http://127.0.0.1:")
        t0 = time.monotonic()
        rc = v.stop(grace=10)
        assert rc == 0, v.stderr()
        assert time.monotonic() - t0 < 10
    finally:
        v.stop()


def test_the_states_follow_the_audience(fleet):
    """Issue 14: the viewer hears the vessels' 100 Hz states and their telemetry only while a browser
    watches. Probe publishers on a state and a telemetry key (another session) see a matching
    subscriber while the scene is built and a client is connected, none once no client has been
    connected for UNWATCHED_AFTER_S (so a hub's plant stops even encoding the states; the viewer's
    loop then turns at IDLE_RATE_HZ), and one again when a client connects. The client is a
    real websocket connection to the viewer's viser server that does what a viser page does to
    count as connected: it offers the page's subprotocol and sends its camera (viser's own message
    class). Right after the states come back the vessels are not 'silent' for want of them."""
    import threading

    import msgspec
    import viser
    from viser._messages import ViewerCameraMessage
    from websockets.sync.client import connect

    from fleet.transport import keys
    from fleet.transport.session import free_tcp_port
    from viewer.app import IDLE_RATE_HZ, UNWATCHED_AFTER_S, start_viser

    ep, _ = fleet
    server = start_viser("127.0.0.1", free_tcp_port())
    stop = threading.Event()
    with open_session(make_config(mode="client", connect=[ep])) as s, \
            open_session(make_config(mode="client", connect=[ep])) as probe:
        node = ViewerNode(s, run=RUN, scenario=load_scenario(fp.PAPER), reference="slots", server=server, rate_hz=20)
        pubs = [probe.declare_publisher(key(run=RUN, vessel=7))  # (no such vessel: nothing shown)
                for key in (keys.plant_state, keys.telemetry)]

        def heard() -> list[bool]:
            return [p.matching_status.matching for p in pubs]

        th = threading.Thread(target=node.run, args=(stop,), daemon=True)
        th.start()
        try:
            wait_until(lambda: all(heard()), timeout=20, what="the viewer's subscriptions")
            t0 = time.monotonic()
            wait_until(lambda: not any(heard()), timeout=60, what="no subscription unwatched")
            assert time.monotonic() - t0 >= UNWATCHED_AFTER_S - 0.5  # (the probe saw it declared before t0)
            assert node.scene is not None
            # unheard for longer than silent_after_s: the vessels' newest states are that old now
            wait_until(lambda: node.vessel_status(1) == "silent", timeout=30, what="stale states unwatched")
            # and the loop turns at IDLE_RATE_HZ, not at rate_hz (20): at most one turn a quarter second
            k0, t0 = node._tick, time.monotonic()
            wait_until(lambda: node._tick >= k0 + 3, timeout=30, what="the idle loop's turns")
            assert node._tick - k0 <= IDLE_RATE_HZ * (time.monotonic() - t0) + 2, (node._tick - k0)
            with connect(f"ws://127.0.0.1:{server.get_port()}", subprotocols=[f"viser-v{viser.__version__}"],
                         open_timeout=30) as ws:
                camera = ViewerCameraMessage(wxyz=(1.0, 0.0, 0.0, 0.0), position=(0.0, 0.0, 10.0), fov=1.0, near=0.01,
                                             far=1000.0, image_height=480, image_width=640, look_at=(0.0, 0.0, 0.0),
                                             up_direction=(0.0, 0.0, 1.0))
                ws.send(msgspec.msgpack.encode(camera.as_serializable_dict()))
                wait_until(lambda: server.get_clients(), timeout=30, what="the viser client")
                wait_until(lambda: all(heard()), timeout=30, what="the streams watched again")
                assert all(node.vessel_status(i) != "silent" for i in range(1, 5)), \
                    [node.vessel_status(i) for i in range(1, 5)]
                wait_until(lambda: all(node.vessel_status(i) == "ok" for i in range(1, 5)), timeout=30,
                           what="the fake fleet's vessels ok")
            wait_until(lambda: not any(heard()), timeout=60, what="unsubscribed again")
        finally:
            stop.set()
            th.join(timeout=30)
            server.stop()
