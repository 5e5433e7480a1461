"""The viewer with acoustic links: edge colours from the delivery probability at the TRUE range, range
circles, the Links panel's acoustic words (pure logic; no browser, no zenoh traffic)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from fleet.transport import keys, wire
from fleet.run.scenario import load_scenario
from netem.spec import parse_link_spec
from viewer import scene as S
from viewer import validate as V
from viewer.app import ViewerNode, acoustic_health

ROOT = Path(__file__).resolve().parents[1]
RUN = "ac"
BUDGET = "acoustic sl 120dB nl 60dB modulation fsk"


def _per(d: float) -> float:
    """The channel's PER for BUDGET at d (m), by hand (Thorp at 25 kHz, k = 1.5, FSK, 256 bits)."""
    f2 = 625.0
    alpha = 0.11 * f2 / (1 + f2) + 44 * f2 / (4100 + f2) + 2.75e-4 * f2 + 0.003
    snr = 120.0 - 15.0 * math.log10(d) - alpha * d / 1000.0 - 60.0
    return 1.0 - (1.0 - 0.5 * math.exp(-0.5 * 10 ** (snr / 10))) ** 256


def test_delivery_colour_ramp():
    assert S.delivery_colour(1.0) == S.link_colour(1.0, None) == (40, 200, 80)  # green
    assert S.delivery_colour(0.0) == (230, 60, 40)  # red
    assert S.delivery_colour(0.5) == (240, 200, 40)  # yellow
    assert S.delivery_colour(float("nan")) == (230, 60, 40)
    reds = [S.delivery_colour(p)[0] for p in (1.0, 0.8, 0.6)]
    greens = [S.delivery_colour(p)[1] for p in (0.4, 0.2, 0.0)]
    assert reds == sorted(reds) and greens == sorted(greens, reverse=True)


def test_range_circles():
    c = np.array([[0.0, 0.0, 5.0], [10.0, 0.0, 5.0], [np.nan, np.nan, np.nan]])
    segs = S.range_circles(c, [100.0, None, 50.0], segments=36)
    assert segs.shape == (36, 2, 3)  # only vessel 1: vessel 2 has no range, vessel 3 no position
    r = np.linalg.norm(segs[:, :, :2] - c[0, :2], axis=2)
    np.testing.assert_allclose(r, 100.0, rtol=1e-12)
    assert np.all(segs[:, :, 2] == 5.0)
    np.testing.assert_allclose(segs[1:, 0], segs[:-1, 1])  # a closed chain
    assert S.range_circles(c, [None, None, None]).shape == (0, 2, 3)


def test_acoustic_health_is_the_channel_at_the_true_range():
    spec = parse_link_spec(BUDGET).acoustic
    snr, p = acoustic_health(spec=spec, p_src=(0.0, 0.0, 5.0), p_dst=(522.0, 696.0, 5.0))  # 870 m apart
    assert p == pytest.approx(1.0 - _per(870.0), rel=1e-9)
    assert snr == pytest.approx(120.0 - 15 * math.log10(870.0) - 60.0 - 0.87 * 6.104769, abs=1e-4)
    assert acoustic_health(spec=spec, p_src=(0.0, 0.0, 0.0), p_dst=(np.nan, 0.0, 0.0)) == (None, None)


def test_links_panel_acoustic_words():
    assert V.build_link_spec("all", acoustic="") == "*: acoustic"
    assert V.build_link_spec("2->3", delay_ms=5, loss_pct=1, acoustic="acoustic sl 130dB modulation fsk") == \
        "2->3: acoustic sl 130dB modulation fsk delay 5ms loss 1%"
    assert V.build_link_spec("2->3", cut=True, acoustic="sl 130dB") == "2->3: cut"
    with pytest.raises(V.InputError, match="qam"):
        V.build_link_spec("all", acoustic="modulation qam")
    with pytest.raises(V.InputError, match="170"):
        V.build_link_spec("all", acoustic="sl 170")


def _state(i: int, eta) -> bytes:
    return wire.encode(wire.VesselState(vessel=i, step=1, t=0.01, eta=tuple(eta), nu=(0.0,) * 6,
                                        eta_meas=tuple(eta), nu_meas=(0.0,) * 6))


def test_node_colours_acoustic_edges_by_range_and_knows_ranges():
    node = ViewerNode(None, run=RUN, scenario=load_scenario(ROOT / "scenarios" / "paper.toml"), clock=lambda: 1.0)
    # 1 - 2 at 700 m (clear channel), 2 - 3 at 870 m (PER ~ 0.34), 3 - 4 at 1000 m (nearly closed)
    pos = [(0.0, 0.0, 0.0), (700.0, 0.0, 0.0), (700.0, 870.0, 0.0), (-300.0, 870.0, 0.0)]
    for i, p in enumerate(pos, start=1):
        node.on_message(keys.plant_state(run=RUN, vessel=i), _state(i, (*p, 0.0, 0.0, 0.0)))
    links = {f"{a}->{b}": wire.LinkStat(sent=10, delivered=5) for a, b in ((1, 2), (2, 1), (2, 3), (3, 2), (3, 4), (4, 3))}
    node.on_message(keys.link_stats(run=RUN), wire.encode(wire.LinkStatsMsg(
        step=1, t=0.01, links=links, spec=f"*: {BUDGET} range 950m; 1->2: delay 10ms")))
    h = node.link_health()
    assert h[(1, 2)].p_deliver is None  # a plain link: coloured by its statistics as before
    assert h[(2, 1)].p_deliver == pytest.approx(1.0 - _per(700.0), rel=1e-9)
    assert h[(2, 3)].p_deliver == pytest.approx(1.0 - _per(870.0), rel=1e-9)
    assert h[(3, 4)].p_deliver == 0.0  # beyond the 950 m range
    assert node.acoustic_ranges() == [None, 950.0, 950.0, 950.0]  # vessel 1's only link (1->2) is plain
    assert node.link_acoustic_words("2->3") == "sl 120dB nl 60dB range 950m modulation fsk"  # canonical order
    assert node.link_acoustic_words("1->2") is None
    assert node.frame().ranges == [None, 950.0, 950.0, 950.0]


def test_scene_draws_acoustic_colours_and_range_rings():
    """On a real viser server (127.0.0.1, no browser): acoustic half-links take the delivery colour;
    the range rings appear only when asked for and when a vessel has a range."""
    import viser

    from fleet.transport.session import free_tcp_port

    server = viser.ViserServer(host="127.0.0.1", port=free_tcp_port(), verbose=False)
    try:
        sc = S.FleetScene(server, 3, [(1, 2), (2, 3)])
        eta = np.zeros((3, 6))
        eta[:, 0] = [0.0, 10.0, 20.0]
        links = {(1, 2): S.LinkHealth(1.0, 5.0, p_deliver=0.0), (2, 1): S.LinkHealth(1.0, 5.0, p_deliver=1.0),
                 (2, 3): S.LinkHealth(1.0, 5.0), (3, 2): S.LinkHealth(1.0, 5.0, p_deliver=0.5)}
        frame = S.SceneFrame(t=0.0, eta=eta, status=["ok"] * 3, offsets=np.zeros((3, 6)), links=links,
                             ranges=[100.0, None, 50.0])
        sc.update(frame)
        cols = [tuple(c[0]) for c in np.asarray(sc.links.colors)]
        # halves in edge order: 1->2, 2->1, 2->3, 3->2
        assert cols == [S.delivery_colour(0.0), S.delivery_colour(1.0), S.link_colour(1.0, 5.0), S.delivery_colour(0.5)]
        assert not sc.range_rings.visible  # off by default
        sc.show_range = True
        sc.update(frame)
        assert sc.range_rings.visible and len(sc.range_rings.points) == 2 * 48  # vessels 1 and 3
        sc.update(S.SceneFrame(t=0.1, eta=eta, status=["ok"] * 3, offsets=np.zeros((3, 6)), links=links))
        assert not sc.range_rings.visible  # no acoustic link any more: no rings
    finally:
        server.stop()


def test_gui_links_panel_shows_the_acoustic_words_and_snr():
    """The GUI on a real viser server (no browser): the Links panel's Acoustic box and words follow the
    fleet's spec; the link table shows each acoustic link's SNR and delivery probability."""
    import viser

    from fleet.transport.session import free_tcp_port

    server = viser.ViserServer(host="127.0.0.1", port=free_tcp_port(), verbose=False)
    try:
        node = ViewerNode(None, run=RUN, scenario=load_scenario(ROOT / "scenarios" / "acoustic.toml"), clock=lambda: 1.0)
        links = {f"{a}->{b}": wire.LinkStat(sent=10, delivered=5) for a, b in ((1, 2), (2, 1), (2, 3), (3, 2), (3, 4), (4, 3))}
        node.on_message(keys.link_stats(run=RUN), wire.encode(wire.LinkStatsMsg(
            step=1, t=0.01, links=links, spec=f"*: {BUDGET}; 1->2: delay 10ms")))
        for i in range(1, 5):  # 870 m apart along x
            node.on_message(keys.plant_state(run=RUN, vessel=i), _state(i, (870.0 * i, 0.0, 0.0, 0.0, 0.0, 0.0)))
        node.attach(server)
        node._ensure_views()
        g = node.gui
        assert g.acoustic.value is True and g.acoustic_words.value == "sl 120dB nl 60dB modulation fsk"  # "all"
        g.link.value = "1->2"
        g._fill_link_fields()
        assert g.acoustic.value is False and g.acoustic_words.value == ""
        table = g._link_table()
        snr = 120.0 - 15 * math.log10(870.0) - 60.0 - 0.87 * 6.104769
        rows = {r.split("|")[1].strip(): r for r in table.splitlines() if r.startswith("| ") and "->" in r}
        assert rows["2->3"].endswith(f"| SNR {snr:.1f} dB, p {100 * (1 - _per(870.0)):.0f}% |"), table
        assert rows["1->2"].endswith("|  |"), table  # a plain link: no SNR
    finally:
        server.stop()
