"""Named packed vectors (issue 12, `agents.vectors`): the declarations give the layout the compiled
controller indexes, the defaults have one source, and a row packs and views by name."""

from __future__ import annotations

import numpy as np
import pytest

import agents.controllers as ctl
from agents.vectors import DIAG, GAINS, STATE, Entry, NamedVector
from fleet.run.scenario import ControllerTable


@pytest.mark.parametrize("vec", [GAINS, STATE, DIAG], ids=lambda v: v.title)
def test_entries_tile_the_vector(vec):
    covered = np.zeros(vec.size, dtype=int)
    for e in vec.entries:
        covered[vec.slice(e.name)] += 1
    assert np.all(covered == 1)
    assert vec.size == sum(e.size for e in vec.entries)


def test_layout_is_the_controllers():
    """The sizes and the slices the Python side uses come from the declarations."""
    assert (ctl.GAIN_SIZE, ctl.STATE_SIZE, ctl.DIAG_SIZE) == (GAINS.size, STATE.size, DIAG.size) == (33, 61, 18)
    assert ctl.VHAT == slice(0, 6) and ctl.THETA == slice(6, 30) and ctl.VARTHETA == slice(30, 36)
    assert ctl.STARTED == STATE.offset("started") == 48
    for name in ("L", "P", "K1", "K2"):
        assert getattr(ctl, f"G_{name}") == GAINS.offset(name)


def test_defaults_have_one_source():
    """The scenario schema's controller defaults and pack_gains' are the GAINS declaration's."""
    t = ControllerTable(K1=[1.0] * 6, K2=[1.0] * 6)
    assert (t.a, t.b, t.d, t.sat_width, t.dvd_tau) == tuple(
        GAINS.default(n) for n in ("shunt_a", "shunt_b", "shunt_d", "sat_width", "dvd_tau"))
    row = ctl.pack_gains(l_gain=np.full(6, 100.0), p_gain=np.full(6, 0.1), k1=np.arange(6.0), k2=np.ones(6), law="lc")
    v = GAINS.view(row)
    assert v["law"] == ctl.LAWS["lc"] and v["shunt_a"] == 10.0 and v["tau_max"] == np.inf
    assert np.array_equal(v["K1"], np.arange(6.0)) and v["K1"].base is row  # a view, not a copy


def test_pack_refuses_what_it_cannot_place():
    with pytest.raises(ValueError, match="L .* must be given"):
        GAINS.pack(P=np.ones(6), K1=np.ones(6), K2=np.ones(6), law=0)
    with pytest.raises(ValueError, match="unknown entries"):
        GAINS.pack(L=1, P=1, K1=1, K2=1, law=0, K3=1)
    with pytest.raises(ValueError, match="K1 must be a scalar or 6 values"):
        GAINS.pack(L=1, P=1, K1=np.ones(5), K2=1, law=0)
    with pytest.raises(ValueError, match="declared twice"):
        NamedVector("x", (Entry("a", 1, "-", 0.0, ""), Entry("a", 2, "-", 0.0, "")))


def test_initial_state_is_the_declared_defaults_with_theta0():
    th = np.linspace(0.1, 2.4, 24)
    s = ctl.initial_state(theta0=th)
    v = STATE.view(s)
    assert np.array_equal(v["theta"], th) and v["started"] == 0.0
    assert not np.any(np.delete(s, np.r_[STATE.slice("theta")]))


def test_the_docstring_shows_the_tables():
    for vec in (GAINS, STATE, DIAG):
        assert vec.table() in ctl.__doc__
    assert "| 29 | law | 1 | code | required |" in ctl.__doc__


def test_disturbance_vector_is_what_the_plant_evaluates(paper_text):
    """A case's [disturbance] packs by name, and plant.dynamics.disturbance of the named parts is
    the formula amplitude sin(omega t + phase) + constant at a test time."""
    from fleet.run.scenario import configure, parse_scenario
    from plant.dynamics import disturbance
    from plant.vectors import DISTURBANCE

    run = configure(parse_scenario(paper_text, source="p.toml"), case="disturbance")
    v = DISTURBANCE.view(run.dist)
    assert DISTURBANCE.size == 19 and v["omega"] > 0 and np.any(v["amplitude"] != 0)
    t = 0.37
    want = v["amplitude"] * np.sin(v["omega"] * t + v["phase"]) + v["constant"]
    assert np.array_equal(disturbance(t, v["amplitude"], v["omega"], v["phase"], v["constant"]), want)
    nominal = configure(parse_scenario(paper_text, source="p.toml"))
    assert np.array_equal(nominal.dist, DISTURBANCE.pack())  # no disturbance: the declared defaults
