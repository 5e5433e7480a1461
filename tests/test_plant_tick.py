"""`fleet.run.closedloop.plant_sample_into` (the plant node's sample after its taus are in, one compiled call)
gives the same bits as the calls it replaced in the node's loop: `reference_all_into`, the record
by numpy slices, `check_divergence`, `saturate_into` and `rk4_hold_into`, run on copies of the same
inputs over a sequence of samples (the disturbance case, saturated taus, a paused sample, and a
divergence, where nothing may be integrated)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fleet.foundation.reference import pack
from fleet.run.closedloop import DIVERGENCE_LIMIT, check_divergence, plant_sample_into, reference_all_into
from fleet.run.scenario import configure, parse_scenario
from plant.integrate import rk4_hold_into, saturate_into

PAPER_TOML = Path(__file__).resolve().parents[1] / "scenarios" / "paper.toml"


def _separate(x, tau, vhat, traj, offsets, t, ref, rec, row, paused, p, h_sub, substeps, dist, current, limited, stages):
    """The node loop's calls as they were, one by one (the expectation)."""
    reference_all_into(traj, offsets, t, ref)
    rec["eta"][row] = x[:, :6]
    rec["nu"][row] = x[:, 6:]
    rec["tau"][row] = tau
    rec["v_hat"][row] = vhat
    rec["eta_d"][row] = ref[:, 0]
    if check_divergence(x, tau, ref, DIVERGENCE_LIMIT):
        return True
    if not paused:
        saturate_into(tau, p.tau_max, limited)
        rk4_hold_into(t, x, limited, h_sub, substeps, p.m_diag, p.d_diag, p.restoring, dist, current, stages)
    return False


@pytest.mark.parametrize("case", ["nominal", "disturbance"])
def test_one_compiled_plant_sample_equals_the_separate_calls(case):
    run = configure(parse_scenario(PAPER_TOML.read_text()), case=case)
    sc, p = run.scenario, run.plant
    n, cap, substeps = sc.n, 8, 3
    h_sub = run.h / substeps
    traj = pack(sc.trajectory)
    rng = np.random.default_rng(11)
    p_tau_max = p.tau_max.copy()
    p.tau_max[1] = 40.0  # one vessel saturates (the others: the scenario's limit)
    try:
        x_a = np.hstack([sc.eta0, sc.nu0]).astype(float)
        x_b = x_a.copy()
        rec_a = {k: np.full((cap, n, 6), np.nan) for k in ("eta", "nu", "tau", "v_hat", "eta_d")}
        rec_b = {k: v.copy() for k, v in rec_a.items()}
        ref_a, ref_b = np.empty((n, 3, 6)), np.empty((n, 3, 6))
        scratch = [(np.empty((n, 6)), np.empty((5, n, 12))) for _ in range(2)]
        integrated = 0
        for k in range(30):
            t = k * run.h
            tau = rng.normal(size=(n, 6)) * 60.0
            vhat = np.where(rng.random((n, 6)) < 0.2, np.nan, rng.normal(size=(n, 6)))
            paused = k % 7 == 3
            row = k % cap
            got = plant_sample_into(x_b, tau.copy(), vhat, traj, run.offsets, t, ref_b, rec_b["eta"], rec_b["nu"],
                                    rec_b["tau"], rec_b["v_hat"], rec_b["eta_d"], row, DIVERGENCE_LIMIT, not paused,
                                    p.tau_max, scratch[1][0], h_sub, substeps, p.m_diag, p.d_diag, p.restoring,
                                    run.dist, run.current, scratch[1][1])
            want = _separate(x_a, tau.copy(), vhat, traj, run.offsets, t, ref_a, rec_a, row, paused, p, h_sub,
                             substeps, run.dist, run.current, *scratch[0])
            assert got is False and want is False
            assert np.array_equal(x_a, x_b) and np.array_equal(ref_a, ref_b)
            for name in rec_a:
                assert np.array_equal(rec_a[name], rec_b[name], equal_nan=True), name
            integrated += not paused
        assert integrated == 30 - 4 and not np.array_equal(x_a[:, :6], sc.eta0)  # the fleet moved
        # a diverged fleet: detected, recorded, not integrated (x unchanged)
        x_a[2, 0] = x_b[2, 0] = 2 * DIVERGENCE_LIMIT
        before = x_b.copy()
        tau = np.zeros((n, 6))
        got = plant_sample_into(x_b, tau, tau, traj, run.offsets, 0.5, ref_b, rec_b["eta"], rec_b["nu"], rec_b["tau"],
                                rec_b["v_hat"], rec_b["eta_d"], 0, DIVERGENCE_LIMIT, True, p.tau_max, scratch[1][0],
                                h_sub, substeps, p.m_diag, p.d_diag, p.restoring, run.dist, run.current, scratch[1][1])
        want = _separate(x_a, tau, tau, traj, run.offsets, 0.5, ref_a, rec_a, 0, False, p, h_sub, substeps, run.dist,
                         run.current, *scratch[0])
        assert got is True and want is True
        assert np.array_equal(x_b, before) and np.array_equal(rec_a["eta"], rec_b["eta"], equal_nan=True)
    finally:
        p.tau_max[:] = p_tau_max
