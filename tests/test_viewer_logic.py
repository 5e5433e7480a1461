"""Viewer logic without a browser or zenoh: formation edits, presets, link-spec text."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from fleet.foundation.formation import shape_error, slot_offsets, undirected_edges
from fleet.run.scenario import load_scenario
from viewer import validate as v

ROOT = Path(__file__).resolve().parents[1]


def path_graph(n: int) -> np.ndarray:
    a = np.zeros((n, n))
    for i in range(n - 1):
        a[i, i + 1] = a[i + 1, i] = 1.0
    return a


def cycle_graph(n: int) -> np.ndarray:
    a = path_graph(n)
    a[0, n - 1] = a[n - 1, 0] = 1.0
    return a


def complete_graph(n: int) -> np.ndarray:
    return np.ones((n, n)) - np.eye(n)


GRAPHS = {
    "path4": path_graph(4),
    "cycle4": cycle_graph(4),
    "complete4": complete_graph(4),
    "path3": path_graph(3),
    "cycle7": cycle_graph(7),
    "complete16": complete_graph(16),
    "path16": path_graph(16),
    "single": np.zeros((1, 1)),
}


@pytest.fixture(scope="module")
def paper():
    return load_scenario(ROOT / "scenarios" / "paper.toml")


# ------------------------------------------------------------------ presets


@pytest.mark.parametrize("graph", sorted(GRAPHS))
@pytest.mark.parametrize("name", v.PRESETS)
def test_every_preset_is_cycle_consistent_on_its_graph(name, graph):
    a = GRAPHS[graph]
    edit = v.preset_delta(name, a, 7.5)
    # independent check with the fleet's own solver
    h = slot_offsets(delta=edit.delta, adjacency=a)
    np.testing.assert_allclose(h, edit.offsets, atol=1e-9)
    assert np.allclose(edit.delta, -np.swapaxes(edit.delta, 0, 1))
    assert np.all(edit.delta[..., 3:] == 0)
    # the slot positions realise Delta exactly on every edge
    assert shape_error(eta=edit.offsets, delta=edit.delta, edges=undirected_edges(adjacency=a)) < 1e-9
    # centred
    assert np.abs(edit.offsets.sum(axis=0)).max() < 1e-9


@pytest.mark.parametrize("name", v.PRESETS)
@pytest.mark.parametrize("n", [1, 2, 3, 4, 5, 8, 16])
def test_preset_positions_are_distinct_and_scale_with_spacing(name, n):
    p1 = v.preset_positions(name, n, 1.0)
    p3 = v.preset_positions(name, n, 3.0)
    assert p1.shape == (n, 3)
    np.testing.assert_allclose(p3, 3.0 * p1, atol=1e-9)
    if n > 1:
        d = np.linalg.norm(p1[:, None] - p1[None], axis=-1) + np.eye(n)
        assert d.min() > 0.3  # no two slots on top of each other


def test_square_preset_on_the_paper_graph_is_the_papers_square(paper):
    edit = v.preset_delta("square", paper.adjacency, 10.0)
    np.testing.assert_allclose(edit.delta, paper.delta, atol=1e-12)


def test_tetrahedron_is_regular_and_3d():
    p = v.preset_positions("tetrahedron", 4, 10.0)
    d = np.linalg.norm(p[:, None] - p[None], axis=-1)
    np.testing.assert_allclose(d[np.triu_indices(4, 1)], 10.0, rtol=1e-9)
    assert np.ptp(p[:, 2]) > 1.0


@pytest.mark.parametrize("name", v.PRESETS)
def test_preset_neighbours_are_about_spacing_apart(name):
    # along the chain 1-2-...: the nearest other slot is about the spacing away
    p = v.preset_positions(name, 6, 10.0)
    d = np.linalg.norm(p[:, None] - p[None], axis=-1) + np.eye(6) * 1e9
    assert 5.0 <= d.min(axis=1).max() <= 20.0


def test_preset_refuses_bad_spacing_and_name():
    a = path_graph(4)
    for bad in (0.0, -1.0, math.nan, math.inf, "x"):
        with pytest.raises(v.InputError):
            v.preset_delta("square", a, bad)
    with pytest.raises(v.InputError, match="unknown preset"):
        v.preset_delta("hexagram", a, 10)


def test_preset_out_of_range_is_refused():
    with pytest.raises(v.InputError, match="out of range|more than"):
        v.preset_delta("line", path_graph(16), 100.0)


# ------------------------------------------------------------------ edge edits


def test_edge_edit_sets_antisymmetric_pair(paper):
    edit = v.edit_edge(paper.delta, paper.adjacency, 2, 3, [-12.5, 1.0, 0.5])
    np.testing.assert_allclose(edit.delta[1, 2, :3], [-12.5, 1.0, 0.5])
    np.testing.assert_allclose(edit.delta[2, 1, :3], [12.5, -1.0, -0.5])
    assert np.all(edit.delta[..., 3:] == 0)
    # the other edges are untouched
    np.testing.assert_allclose(edit.delta[0, 1], paper.delta[0, 1])
    np.testing.assert_allclose(edit.offsets, slot_offsets(delta=edit.delta, adjacency=paper.adjacency))
    # the input is not modified
    np.testing.assert_allclose(paper.delta[1, 2, :3], [-10.0, 0.0, 0.0])


def test_edge_edit_in_reverse_direction(paper):
    edit = v.edit_edge(paper.delta, paper.adjacency, 3, 2, [4.0, 0.0, 0.0])
    np.testing.assert_allclose(edit.delta[1, 2, :3], [-4.0, 0.0, 0.0])


@pytest.mark.parametrize(
    "xyz,match",
    [
        ([math.nan, 0, 0], "finite"),
        ([0, math.inf, 0], "finite"),
        ([0, 0, -math.inf], "finite"),
        ([501.0, 0, 0], "out of range"),
        ([0, -9999, 0], "out of range"),
        (["abc", 0, 0], "not a number"),
        (["", 0, 0], "empty"),
        ([True, 0, 0], "expected a number"),
        ([None, 0, 0], "expected a number"),
        ([1.0, 2.0], "3 components"),
    ],
)
def test_edge_edit_refuses_bad_values(paper, xyz, match):
    with pytest.raises(v.InputError, match=match):
        v.edit_edge(paper.delta, paper.adjacency, 1, 2, xyz)


def test_edge_edit_accepts_numeric_text_and_limits(paper):
    edit = v.edit_edge(paper.delta, paper.adjacency, 1, 2, [" 3.5 ", "-500", 500])
    np.testing.assert_allclose(edit.delta[0, 1, :3], [3.5, -500.0, 500.0])


def test_edge_edit_refuses_non_edges_and_bad_ids(paper):
    with pytest.raises(v.InputError, match="not an edge"):
        v.edit_edge(paper.delta, paper.adjacency, 1, 3, [0, 0, 0])
    for i, j in [(0, 1), (1, 5), (2, 2), (True, 2)]:
        with pytest.raises(v.InputError):
            v.edit_edge(paper.delta, paper.adjacency, i, j, [0, 0, 0])


def test_four_cycle_with_inconsistent_delta_is_refused():
    a = cycle_graph(4)
    square = v.preset_delta("square", a, 10.0)
    # changing one edge of the cycle alone breaks h_1 - h_2 + h_2 - h_3 + ... = 0
    with pytest.raises(v.InputError, match="inconsistent around a cycle"):
        v.edit_edge(square.delta, a, 1, 2, [0.0, 12.0, 0.0])
    # the same edit on the path graph (no cycle) is fine
    v.edit_edge(square.delta, path_graph(4), 1, 2, [0.0, 12.0, 0.0])
    # re-entering the consistent value is accepted
    v.edit_edge(square.delta, a, 1, 2, list(square.delta[0, 1, :3]))


def test_validate_delta_refuses_asymmetric_and_attitude():
    a = path_graph(3)
    d = v.preset_delta("line", a, 5.0).delta.copy()
    d[0, 1, 0] += 1.0
    with pytest.raises(v.InputError, match="-Delta_ij"):
        v.validate_delta(d, a)
    d = v.preset_delta("line", a, 5.0).delta.copy()
    d[0, 1, 5] = 0.1
    d[1, 0, 5] = -0.1
    with pytest.raises(v.InputError, match="attitude"):
        v.validate_delta(d, a)
    with pytest.raises(v.InputError, match="shape"):
        v.validate_delta(np.zeros((2, 2, 6)), a)


def test_move_slot_keeps_cycle_consistency():
    a = cycle_graph(4)
    sq = v.preset_delta("square", a, 10.0)
    edit = v.move_slot(sq.offsets, a, 3, [8.0, -6.0, 2.0])
    assert shape_error(eta=edit.offsets, delta=edit.delta, edges=undirected_edges(adjacency=a)) < 1e-9
    # the moved slot relative to its neighbours is where it was dragged
    old = sq.offsets[:, :3].copy()
    old[2] = [8.0, -6.0, 2.0]
    np.testing.assert_allclose(edit.delta[2, 1, :3], old[2] - old[1], atol=1e-9)
    np.testing.assert_allclose(edit.delta[2, 3, :3], old[2] - old[3], atol=1e-9)
    with pytest.raises(v.InputError, match="out of range"):
        v.move_slot(sq.offsets, a, 3, [800.0, 0, 0])
    with pytest.raises(v.InputError):
        v.move_slot(sq.offsets, a, 5, [0, 0, 0])


def test_edge_labels_round_trip():
    assert v.parse_edge_label(v.edge_label(3, 12)) == (3, 12)
    for bad in ("3", "a-b", "1-2-3", None):
        with pytest.raises(v.InputError):
            v.parse_edge_label(bad)


# ------------------------------------------------------------------ link specs


def test_link_choices():
    assert v.link_choices([(1, 2), (2, 3)]) == ["all", "1<->2", "1->2", "2->1", "2<->3", "2->3", "3->2"]


@pytest.mark.parametrize(
    "link,kw,text",
    [
        ("2->3", dict(delay_ms=50, jitter_ms=10, loss_pct=5), "2->3: delay 50ms 10ms loss 5%"),
        ("2->3", dict(cut=True), "2->3: cut"),
        ("2->3", dict(delay_ms=50, loss_pct=5, cut=True), "2->3: cut"),
        ("all", dict(delay_ms=20), "*: delay 20ms"),
        ("*", dict(loss_pct=100), "*: loss 100%"),
        ("1<->2", dict(delay_ms=0.5, loss_pct=2.5), "1<->2: delay 0.5ms loss 2.5%"),
        ("1->2", dict(), "1->2: clear"),
        ("1->2", dict(delay_ms="12", jitter_ms="3", loss_pct="0"), "1->2: delay 12ms 3ms"),
    ],
)
def test_link_spec_builder(link, kw, text):
    assert v.build_link_spec(link, **kw) == text


def test_link_spec_is_accepted_by_the_netem_parser():
    spec = pytest.importorskip("netem.spec")
    for text in (
        v.build_link_spec("2->3", delay_ms=50, jitter_ms=10, loss_pct=5),
        v.build_link_spec("all", delay_ms=20.25),
        v.build_link_spec("1<->2", cut=True),
        v.build_link_spec("3->2"),
    ):
        spec.parse_netem_spec(text)


@pytest.mark.parametrize(
    "kw,match",
    [
        (dict(delay_ms=-1), ">= 0"),
        (dict(jitter_ms=-0.5, delay_ms=10), ">= 0"),
        (dict(loss_pct=100.5), r"\[0, 100\]"),
        (dict(loss_pct=-1), r"\[0, 100\]"),
        (dict(delay_ms=math.nan), "finite"),
        (dict(loss_pct=math.inf), "finite"),
        (dict(delay_ms=1e9), "<="),
        (dict(jitter_ms=5), "needs a delay"),
        (dict(delay_ms="ten"), "not a number"),
    ],
)
def test_link_spec_builder_refuses(kw, match):
    with pytest.raises(v.InputError, match=match):
        v.build_link_spec("1->2", **kw)


@pytest.mark.parametrize("link", ["1->1", "0->2", "a->b", "1-2", "", "1->2->3"])
def test_link_spec_builder_refuses_bad_links(link):
    with pytest.raises(v.InputError):
        v.build_link_spec(link, delay_ms=1)


def test_link_spec_builder_checks_against_the_graph():
    allowed = v.link_choices([(1, 2)])
    v.build_link_spec("2->1", delay_ms=1, allowed=allowed)
    with pytest.raises(v.InputError, match="unknown link"):
        v.build_link_spec("2->3", delay_ms=1, allowed=allowed)
