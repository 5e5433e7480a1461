"""`agents.sample.agent_sample_into` (one compiled call per agent sample, what the agent process
runs) gives the same bits as the three steps it replaces: `NeighbourTable.view` under the agent's
stale policy, `fleet.run.closedloop.reference_all_into` and `agents.controllers.controller_step`.

The expectation is that code path itself (numpy + the batch controller), run on copies of the same
inputs over a sequence of samples: neighbours heard at different times, some never, some newer
than the sample (age <= 0), a pitch and yaw that make prediction non-trivial."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from agents.controllers import controller_step
from agents.neighbours import POLICY_CODE, AgentPolicy, NeighbourTable
from agents.sample import SampleBuffers, agent_sample_into
from fleet.foundation.reference import pack
from fleet.run.closedloop import reference_all_into
from fleet.run.scenario import configure, parse_scenario

PAPER_TOML = Path(__file__).resolve().parents[1] / "scenarios" / "paper.toml"


@pytest.mark.parametrize("policy", [AgentPolicy("hold"), AgentPolicy("predict"), AgentPolicy("drop", timeout=0.003)],
                         ids=lambda p: p.kind)
@pytest.mark.parametrize("me", [0, 2])
def test_one_compiled_sample_equals_view_reference_and_controller(policy, me):
    run = configure(parse_scenario(PAPER_TOML.read_text()))
    sc = run.scenario
    n, h = sc.n, run.h
    assert h == 0.001  # the paper's 1 kHz: the drop timeout above is 3 samples, the lags below up to 7
    rng = np.random.default_rng(7 + me)
    traj = pack(sc.trajectory)
    base_w = sc.adjacency[me].copy()
    gains, delta, offsets = run.gains[me : me + 1], sc.delta[me : me + 1], run.offsets[me : me + 1]
    b = sc.b[me : me + 1].astype(float)
    table = NeighbourTable(n=n, me=me)
    ref_state = run.state0[me : me + 1].copy()
    state = run.state0[me].copy()
    buf = SampleBuffers(n=n)
    ref = np.empty((1, 3, 6))
    silent = next(j for j in range(n) if j != me and base_w[j] == 0)  # never heard: left out under every policy
    compared = predicted = dropped = 0
    for k in range(40):
        t = k * h
        for j in range(n):
            if j in (me, silent) or rng.random() < 0.7:
                continue  # no news from j at this sample: its pose ages
            eta = sc.eta0[j] + rng.normal(0.0, 0.5, 6)
            eta[4] = rng.uniform(-1.2, 1.2)  # pitch well away from +-90 deg
            table.update(src=j, t_sent=t - h * rng.integers(0, 8) + (h if rng.random() < 0.1 else 0.0), eta=eta,
                         nu=rng.normal(0.0, 0.3, 6))
        meas = np.concatenate([sc.eta0[me], sc.nu0[me]]) + rng.normal(0.0, 0.1, 12)
        # the expectation: the numpy view, the batch reference, the batch controller
        reference_all_into(traj, offsets, t, ref)
        ke, kn, w = table.view(t=t, base_weights=base_w, policy=policy)
        ref_state, tau, diag = controller_step(ref_state, gains, meas[None, :6], meas[None, 6:], ke[None], kn[None],
                                               w[None], delta, b, ref, h)
        buf.meas[:] = meas
        agent_sample_into(state, gains[0], buf.meas, table.eta, table.nu, table.t_sent, base_w, POLICY_CODE[policy.kind],
                          policy.timeout, delta[0], float(b[0]), traj, offsets[0], t, h, buf.ke, buf.kn, buf.w, buf.ref,
                          buf.tau, buf.diag, buf.work)
        assert np.array_equal(buf.w, w), k
        assert np.array_equal(buf.ke, ke) and np.array_equal(buf.kn, kn), k
        assert np.array_equal(buf.ref, ref[0]), k
        assert np.array_equal(state, ref_state[0]), k
        assert np.array_equal(buf.tau, tau[0]) and np.array_equal(buf.diag, diag[0]), k
        compared += 1
        assert buf.w[silent] == 0.0
        predicted += not np.array_equal(buf.ke, table.eta)
        dropped += np.count_nonzero(buf.w) < np.count_nonzero(base_w[np.isfinite(table.t_sent)])
    assert compared == 40
    # the policy's own branch was taken (so the comparison covered it), and only there
    assert (predicted > 0) == (policy.kind == "predict")
    assert (dropped > 0) == (policy.kind == "drop")
