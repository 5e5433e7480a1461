"""ViewerNode state logic fed with encoded wire messages (no zenoh traffic, no browser, fake clock)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fleet.transport import keys, wire
from fleet.run.scenario import load_scenario
from viewer.app import LinkWindow, ViewerNode

ROOT = Path(__file__).resolve().parents[1]
RUN = "st"


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def state(i: int, t: float, eta=None) -> bytes:
    eta = eta if eta is not None else (float(i), 0.0, 0.0, 0.0, 0.0, 0.0)
    return wire.encode(wire.VesselState(vessel=i, step=int(t * 100), t=t, eta=tuple(eta), nu=(0.0,) * 6,
                                        eta_meas=tuple(eta), nu_meas=(0.0,) * 6))


def tel(i: int, t: float, version: int) -> bytes:
    z6 = (0.0,) * 6
    return wire.encode(wire.Telemetry(vessel=i, step=int(t * 100), t=t, e=(0.1,) * 6, z=z6, v_tilde=z6,
                                      theta=(0.0,) * 24, vartheta=z6, tau=(1.0,) * 6, formation_version=version,
                                      controller="blc"))


@pytest.fixture()
def node():
    clk = Clock()
    n = ViewerNode(None, run=RUN, scenario=load_scenario(ROOT / "scenarios" / "paper.toml"), clock=clk)
    n.clk = clk
    return n


def feed_all(node: ViewerNode, t: float, version: int = 0, skip=()) -> None:
    for i in range(1, 5):
        if i in skip:
            continue
        node.on_message(keys.plant_state(run=RUN, vessel=i), state(i, t))
        node.on_message(keys.telemetry(run=RUN, vessel=i), tel(i, t, version))


def test_status_ok_silent_dead(node):
    assert node.vessel_status(1) == "unknown"
    feed_all(node, 1.0)
    assert [node.vessel_status(i) for i in range(1, 5)] == ["ok"] * 4
    node.clk.t += 0.5
    feed_all(node, 1.5, skip=(3,))
    node.clk.t += 0.6  # vessel 3 last heard 1.1 s ago
    assert [node.vessel_status(i) for i in range(1, 5)] == ["ok", "ok", "silent", "ok"]
    # liveliness: a token that disappears makes its agent dead
    for i in range(1, 5):
        node.on_alive(keys.liveliness(run=RUN, role="agent", ident=i), True)
    node.on_alive(keys.liveliness(run=RUN, role="agent", ident=2), False)
    assert node.vessel_status(2) == "dead"
    assert node.live_agents() == [1, 3, 4]


def test_applied_by_counts_live_agents_only(node):
    for i in range(1, 5):
        node.on_alive(keys.liveliness(run=RUN, role="agent", ident=i), True)
    feed_all(node, 1.0, version=0)
    node.formation_version = 3
    assert node.applied_by() == (0, 4)
    for i in (1, 2, 4):
        node.on_message(keys.telemetry(run=RUN, vessel=i), tel(i, 1.1, 3))
    assert node.applied_by() == (3, 4)
    assert not node.all_applied(3)
    node.on_alive(keys.liveliness(run=RUN, role="agent", ident=3), False)  # agent 3 died
    assert node.applied_by() == (3, 3)
    assert node.all_applied(3)
    assert "dead: 3" in node.formation_text()


def test_malformed_messages_are_counted_not_fatal(node):
    node.on_message(keys.plant_state(run=RUN, vessel=1), b"\x00\x01garbage")
    node.on_message(keys.plant_state(run=RUN, vessel=1), tel(1, 0.0, 0))  # wrong type on the key
    node.on_message("fleet/other/vessel/1/state", state(1, 0.0))  # another run: ignored
    assert node._dec["state"].dropped == 2
    assert node.vessel_status(1) == "unknown"


def test_clock_gives_real_time_factor_and_reset(node):
    for k in range(30):
        node.on_message(keys.clock(run=RUN), wire.encode(wire.Clock(step=k, t=0.05 * k, wall=1000.0 + 0.1 * k)))
    assert node.rtf == pytest.approx(0.5)
    node.on_message(keys.clock(run=RUN), wire.encode(wire.Clock(step=0, t=0.0, wall=1003.1)))
    assert node.clock_msg.t == 0.0


def test_formation_from_another_client_is_adopted(node):
    d = (0.0, 12.0, 0.0, 0.0, 0.0, 0.0)
    msg = wire.Formation(version=5, reference="slots", edges=((1, 2, d),), offsets=())
    node.on_message(keys.formation(run=RUN), wire.encode(msg))
    assert node.formation_version == 5
    np.testing.assert_allclose(node.delta[0, 1], d)
    np.testing.assert_allclose(node.delta[1, 0], -np.asarray(d))
    # an older version is ignored
    node.on_message(keys.formation(run=RUN), wire.encode(wire.Formation(version=4, edges=((1, 2, (0.0,) * 6),))))
    np.testing.assert_allclose(node.delta[0, 1], d)


def test_graph_is_learnt_from_link_stats_without_scenario():
    clk = Clock()
    node = ViewerNode(None, run=RUN, clock=clk)
    assert node.adjacency is None
    assert not node.on_preset("line", 5.0).ok  # graph unknown: refused, nothing sent
    links = {f"{a}->{b}": wire.LinkStat(sent=10, delivered=10) for a, b in ((1, 2), (2, 1), (2, 3), (3, 2))}
    node.on_message(keys.link_stats(run=RUN), wire.encode(wire.LinkStatsMsg(step=1, t=0.1, links=links)))
    assert node.n == 3 and node.edges == [(1, 2), (2, 3)]
    assert node.link_names == ["all", "1<->2", "1->2", "2->1", "2<->3", "2->3", "3->2"]


def test_cut_links_come_from_the_fleet_spec(node):
    links = {"2->3": wire.LinkStat(sent=10, delivered=5, dropped=5), "3->2": wire.LinkStat(sent=10, delivered=10)}
    node.on_message(keys.link_stats(run=RUN), wire.encode(wire.LinkStatsMsg(
        step=1, t=0.1, links=links, spec="*: delay 10ms; 2->3: cut")))
    h = node.link_health()
    assert h[(2, 3)].cut and not h[(3, 2)].cut
    assert node.link_fields("3->2") == pytest.approx((10.0, 0.0, 0.0, False))
    assert node.link_fields("2->3")[3] is True


def test_link_window_ratio():
    w = LinkWindow(window_s=3.0)
    assert w.ratio() is None
    w.add(0.0, wire.LinkStat(sent=100, delivered=100, dropped=0))
    assert w.ratio() == 1.0
    w.add(1.0, wire.LinkStat(sent=200, delivered=150, dropped=50))
    assert w.ratio() == pytest.approx(0.5)
    w.add(5.0, wire.LinkStat(sent=300, delivered=150, dropped=150))
    assert w.ratio() == pytest.approx(0.0)  # the window only holds the cut period now
    w.add(6.0, wire.LinkStat(sent=10, delivered=10, dropped=0))  # counters reset
    assert w.ratio() == 1.0


def test_handlers_without_session_refuse(node):
    r = node.on_formation_apply(1, 2, (0.0, 5.0, 0.0))
    assert not r.ok and "no zenoh session" in r.message
    assert not node.on_link_apply("1->2", delay_ms=1).ok
    assert not node.on_command("pause").ok
    assert node.published == []


# ---- the state model alone (viewer.state.FleetState: no session, no node) ----------------------


def test_the_state_model_alone_builds_requests_and_takes_answers():
    """`FleetState` without the node: requests get increasing versions above any version seen, a bad
    value raises `InputError` naming it and changes nothing, answers and garbage arrive as bytes
    (garbage dropped and counted, never applied)."""
    from viewer.state import FleetState
    from viewer.validate import InputError

    clk = Clock()
    st = FleetState(run=RUN, scenario=load_scenario(ROOT / "scenarios" / "paper.toml"), clock=clk,
                    wall_clock=lambda: 1.7e9)
    feed_all(st, 1.0, version=5)  # agents already run version 5 (another client's edit)
    edit = st.edge_edit(1, 2, [3.0, 4.0, 0.0])
    msg = st.formation_request(edit)
    assert msg.version == 6 and dict(((i, j), d) for i, j, d in msg.edges)[(1, 2)][:3] == (3.0, 4.0, 0.0)
    st.formation_sent(msg, edit, "test")
    assert st.formation_version == 6 and np.array_equal(st.delta[1, 0, :3], [-3.0, -4.0, 0.0])
    assert st.formation_request(st.preset_edit("line", 5.0)).version == 7
    before = st.delta.copy()
    with pytest.raises(InputError, match="noise sigma"):
        st.command_request("set_noise", sigma=1e9)
    with pytest.raises(InputError):
        st.edge_edit(1, 3, [1.0, 0.0, 0.0])  # no edge: the paper's graph is the line 1-2-3-4
    assert np.array_equal(st.delta, before)
    cfg = st.netem_request("1->2", delay_ms=50.0, loss_pct=10.0)
    st.netem_sent_as(cfg)
    st.on_message(keys.netem_ack(run=RUN), wire.encode(wire.NetemAck(version=cfg.version, ok=True, error="")))
    assert st.status["links"].startswith(f"netem applied #{cfg.version}")
    st.on_message(keys.formation(run=RUN), b"\x00garbage")
    st.on_message(keys.plant_state(run=RUN, vessel=1), b"\xff\xfe")
    assert st.dropped()["formation"] == 1 and st.dropped()["state"] == 1
    assert st.formation_version == 6
