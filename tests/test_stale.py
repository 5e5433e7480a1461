"""Stale-neighbour policies (issue 4, "Stale policies"), measured in the single-process engine.

Link cuts happen mid-run through `fleet.apps.sweep.ScheduledLinks` (timed `LinkBus.apply_update`s around
`fleet.run.engine.simulate`, no engine change). What each agent actually used is recorded by replacing
`fleet.run.engine.NeighbourTable` with a subclass that logs every `view` (the weights it returned).
Runs are at 100 Hz control (the plant keeps its 1 kHz RK4).
"""

from __future__ import annotations

from pathlib import Path
import math
import re

import numpy as np
import pytest

from agents.neighbours import NeighbourTable, StalePolicy
PAPER_TOML = Path(__file__).resolve().parents[1] / "scenarios" / "paper.toml"

HZ = 100.0
H = 1.0 / HZ


def scenario(*, reference: str | None = None, b: str | None = None, line: bool = False, in_formation: bool = False):
    """The paper scenario, optionally with another reference, b vector or a steady straight line."""
    from fleet.run.scenario import configure, parse_scenario

    text = PAPER_TOML.read_text()
    if reference:
        text = text.replace('reference = "shared"', f'reference = "{reference}"')
    if b:
        text = text.replace("b = [1.0, 1.0, 1.0, 1.0]", f"b = {b}")
    if line:
        text = text.replace('[trajectory]\nkind = "paper"', '[trajectory]\nkind = "line"\nvelocity = [1.0, 0.0, 0.0]')
    if in_formation:  # start on the slots, already moving with the reference (no transient)
        off = configure(parse_scenario(text)).offsets
        rows = iter(off)
        text = re.sub(
            r"eta0 = \[.*\]",
            lambda _m: "eta0 = [{}, {}, {}, 0.0, 0.0, 0.0]\nnu0 = [1.0, 0.0, 0.0, 0.0, 0.0, 0.0]".format(
                *(float(v) for v in next(rows)[:3])),
            text,
        )
    sc = parse_scenario(text, source="paper-variant")
    assert sc.trajectory.kind == ("line" if line else "paper")
    return sc


class RecordingTable(NeighbourTable):
    """NeighbourTable that logs (agent, t, active neighbours) of every view the engine takes."""

    log: list = []

    def view(self, *, t, base_weights, policy):
        eta, nu, w = super().view(t=t, base_weights=base_weights, policy=policy)
        RecordingTable.log.append((self.me, float(t), tuple(int(j) for j in np.nonzero(w > 0)[0])))
        return eta, nu, w


def simulate_with(sc, *, policy: str, netem: str, schedule=(), t_end: float, controller: str = "blc",
                  timeout: float = 0.5, case: str = "nominal", compiled: bool | None = None):
    """compiled None: the compiled engine, or its per-sample reference path while the `recorded`
    fixture logs the NeighbourTable views (only that path has tables to log)."""
    import fleet.run.engine
    from fleet.run.engine import simulate
    from fleet.run.linkbus import LinkBus
    from fleet.run.metrics import metrics_of
    from fleet.run.scenario import configure
    from fleet.apps.sweep import ScheduledLinks
    from netem.spec import parse_netem_spec

    run = configure(sc, controller=controller, case=case, t_end=t_end, control_hz=HZ)
    bus = LinkBus(spec=parse_netem_spec(netem), n=run.n, adjacency=sc.adjacency, seed=run.seed)
    links = ScheduledLinks(bus, list(schedule))
    if compiled is None:
        compiled = fleet.run.engine.NeighbourTable is NeighbourTable
    res = simulate(run, links=links, stale=StalePolicy.from_table(policy=policy, timeout=timeout), record_theta=False,
                   compiled=compiled)
    assert [a[2] for a in links.applied] == [s[1] for s in schedule]
    return run, res, metrics_of(res, run)


def tracking_error(res) -> np.ndarray:
    """(K, N) |p_i - p_i^d| (m): each vessel's distance from its own reference position."""
    return np.linalg.norm((res.eta - res.eta_d)[:, :, :3], axis=2)


def k_at(t: float) -> int:
    return int(round(t / H))


@pytest.fixture
def recorded(monkeypatch):
    import fleet.run.engine

    RecordingTable.log = []
    monkeypatch.setattr(fleet.run.engine, "NeighbourTable", RecordingTable)
    return RecordingTable.log


def active_changes(log) -> dict[int, list[tuple[float, tuple[int, ...]]]]:
    """Per agent: [(t, active set from t on), ...] at every change."""
    out: dict[int, list] = {}
    last: dict[int, tuple] = {}
    for me, t, act in log:
        if last.get(me) != act:
            out.setdefault(me, []).append((t, act))
            last[me] = act
    return out


CUT_T, LIFT_T, DELAY, TIMEOUT = 5.0, 8.0, 0.02, 0.5


def test_drop_removes_neighbour_after_timeout_and_restores_it(recorded):
    """Cut 2<->3 at 5 s, lift it at 8 s (20 ms links): agents 2 and 3 drop each other once the newest
    pose is older than the timeout and take each other back as soon as a fresh pose arrives."""
    sc = scenario()
    sched = [(CUT_T, "2<->3: cut"), (LIFT_T, f"*: delay {DELAY * 1000:g}ms")]
    run, res, m = simulate_with(sc, policy="drop", netem=f"delay {DELAY * 1000:g}ms", schedule=sched, t_end=10.0,
                                timeout=TIMEOUT)
    assert not m["diverged"]
    ch = active_changes(recorded)
    # expected instants on the sample grid: last pose sent before the cut, first after the lift
    last_sent = (math.ceil(CUT_T / H - 1e-9) - 1) * H
    drop_at = min(k * H for k in range(k_at(CUT_T), k_at(10.0)) if k * H - last_sent > TIMEOUT)
    back_at = LIFT_T + DELAY
    for me, other, keep in ((1, 2, (0,)), (2, 1, (3,))):  # 0-based: vessel 2 = 1, vessel 3 = 2
        full = tuple(sorted(keep + (other,)))
        steps = ch[me]
        assert steps[0] == (0.0, ())  # nothing heard before the first pose arrives
        assert steps[1] == (pytest.approx(DELAY, abs=H + 1e-9), full)
        assert len(steps) == 4, steps
        (t_drop, a_drop), (t_back, a_back) = steps[2], steps[3]
        assert a_drop == keep and a_back == full
        assert t_drop == pytest.approx(drop_at, abs=1e-9), (t_drop, drop_at)
        assert abs(t_back - back_at) <= H + 1e-9, (t_back, back_at)
    # the other two agents never lose anyone
    assert [a for _, a in ch[0]] == [(), (1,)]
    assert [a for _, a in ch[3]] == [(), (2,)]
    # the controller got the switched weights: agent 3's error is that of 'hold' until the drop, not after
    recorded.clear()
    _, res_hold, _ = simulate_with(sc, policy="hold", netem=f"delay {DELAY * 1000:g}ms", schedule=sched, t_end=10.0)
    assert [a for _, a in active_changes(recorded)[2]] == [(), (1, 3)]  # hold keeps the neighbour
    kd = k_at(drop_at)
    np.testing.assert_array_equal(res.e[:kd, 2], res_hold.e[:kd, 2])
    assert np.abs(res.e[kd:k_at(LIFT_T), 2] - res_hold.e[kd:k_at(LIFT_T), 2]).max() > 1e-3


def test_predict_beats_hold_on_shape_error_steady_velocity_200ms():
    """A square formation on a straight line at 1 m/s (slot references, starting in formation), every
    link delayed 200 ms, BLC: extrapolating the neighbours' poses removes the lag that holding keeps."""
    sc = scenario(reference="slots", line=True, in_formation=True)
    out = {}
    for policy in ("hold", "predict"):
        _, _, m = simulate_with(sc, policy=policy, netem="delay 200ms", t_end=20.0)
        assert not m["diverged"], policy
        out[policy] = m["rms_shape_error"]
    print(f"\nrms shape error over the last 5 s, 200 ms delay, BLC: hold {out['hold']:.4g} m, "
          f"predict {out['predict']:.4g} m")
    # hold: each vessel sees its neighbours ~0.2 m behind where they are (measured ~0.055 m shape error)
    assert out["hold"] > 0.02
    assert out["predict"] < out["hold"] / 10


def test_cut_graph_still_tracks_with_all_b_positive():
    """Every b_i > 0, slot references: a permanent cut of 2<->3 at 5 s splits the path graph in two;
    with 'drop' each half still tracks (and the formation holds, the slots being consistent).
    With 'hold' it does not: agents 2 and 3 keep pulling towards the frozen pose of the other."""
    sc = scenario(reference="slots")
    sched = [(CUT_T, "2<->3: cut")]
    _, res, m = simulate_with(sc, policy="drop", netem="delay 20ms", schedule=sched, t_end=20.0)
    err = tracking_error(res)
    assert not m["diverged"]
    assert err[-1].max() < 0.3, err[-1]  # measured 0.11 m (0.15-0.18 m without the cut)
    assert m["rms_shape_error"] < 0.01
    assert m["rms_consensus_error"] < 0.5
    _, res_h, m_h = simulate_with(sc, policy="hold", netem="delay 20ms", schedule=sched, t_end=20.0)
    err_h = tracking_error(res_h)
    assert err_h[-1].max() > 10.0  # measured 29 m and growing
    assert err_h[-1].max() > err_h[k_at(12.0)].max()


def test_agent_with_b_zero_losing_every_neighbour_goes_open_loop():
    """b = (1, 1, 0, 1); at 5 s vessel 3 loses both its links (2<->3 and 3<->4 cut), policy drop.
    Finding: once the timeout has passed its error is identically zero (no neighbour, no reference
    term), so v^d = J^-1 eta^d': it moves on with the reference velocity, open loop, keeping the
    position error it had (plus the transient of the switch) and drifting slowly; nothing corrects
    it. The vessels with b_i > 0 go on tracking. Lifting the cut brings it back into formation."""
    sc = scenario(reference="slots", b="[1.0, 1.0, 0.0, 1.0]")
    cut = (CUT_T, "2<->3: cut; 3<->4: cut")
    run, res, m = simulate_with(sc, policy="drop", netem="delay 20ms", schedule=[cut], t_end=20.0)
    assert not m["diverged"]
    err = tracking_error(res)
    k_drop = k_at(CUT_T + TIMEOUT + H)
    assert np.all(res.e[k_drop:, 2] == 0.0)  # the agent's own error: nothing left in it
    e10, e20 = err[k_at(10.0), 2], err[-1, 2]
    v3 = np.linalg.norm(res.nu[-1, 2, :3])
    v_ref = np.linalg.norm(run.reference_at(res.t[-1])[2, 1, :3])
    print(f"\nb_3 = 0, vessel 3 cut off at 5 s (drop): |p_3 - p_3^d| {err[k_at(CUT_T), 2]:.3f} m at 5 s, "
          f"{e10:.3f} m at 10 s, {e20:.3f} m at 20 s; speed {v3:.3f} m/s vs reference {v_ref:.3f} m/s; "
          f"others at 20 s {np.round(err[-1, [0, 1, 3]], 3).tolist()} m")
    assert 1.0 < e10 < 10.0  # a lasting offset, not corrected ...
    assert abs(e20 - e10) < 0.3  # ... and not growing much: open-loop tracking of the reference velocity
    assert abs(v3 - v_ref) < 0.1
    assert err[-1, [0, 1, 3]].max() < 0.3
    # lifting the cut at 12 s: vessel 3 is pulled back into the formation
    run2, res2, m2 = simulate_with(sc, policy="drop", netem="delay 20ms",
                                   schedule=[cut, (12.0, "*: delay 20ms")], t_end=22.0)
    err2 = tracking_error(res2)
    assert err2[k_at(11.9), 2] > 1.0
    assert err2[-1].max() < 0.5


@pytest.mark.parametrize("policy", ["hold", "predict", "drop"])
def test_compiled_engine_equals_reference_through_cuts(policy):
    """The compiled engine (links and stale policies compiled) equals the per-sample Python path bit
    for bit through timed cuts and lifts, link statistics included."""
    sc = scenario()
    sched = [(CUT_T, "2<->3: cut"), (LIFT_T, f"*: delay {DELAY * 1000:g}ms loss 5%"), (9.0, "1->2: delay 40ms 10ms")]
    got = [simulate_with(sc, policy=policy, netem=f"delay {DELAY * 1000:g}ms", schedule=sched, t_end=10.0,
                         timeout=0.2, case="noise", compiled=c)[1] for c in (True, False)]
    for name in ("eta", "nu", "tau", "e", "z", "v_hat", "vartheta"):
        assert np.array_equal(getattr(got[0], name), getattr(got[1], name)), name
    assert got[0].links == got[1].links


@pytest.mark.parametrize("netem", [
    "delay 40ms 15ms",  # jitter without a rate: copies overtake each other
    "delay 30ms 10ms duplicate 5% loss gemodel 5% 20% reorder 10%",
])
def test_compiled_engine_equals_reference_when_copies_arrive_out_of_order(netem):
    """Arrivals out of send order (jitter, reordering, duplicates): the compiled engine's link
    statistics (delivery order, RFC 4737 reordering count, the delay window) and trajectories equal
    the per-sample Python path's bit for bit."""
    sc = scenario()
    got = [simulate_with(sc, policy="drop", netem=netem, t_end=4.0, timeout=0.2, case="noise", compiled=c)[1]
           for c in (True, False)]
    for name in ("eta", "nu", "tau", "e", "z", "v_hat", "vartheta"):
        assert np.array_equal(getattr(got[0], name), getattr(got[1], name)), name
    assert got[0].links == got[1].links
    assert sum(s["reordered"] for s in got[0].links.values()) > 0  # the case it is about happened
