"""One agent's control sample in one compiled call: what an agent process does with its own
measurement and its neighbour table at each sample.

`agent_sample_into` is `NeighbourTable.view` (the stale policy applied to the newest pose of every
vessel), this vessel's reference (`fleet.run.closedloop.reference_all_into` for one row) and
`agent_step_into` (the controller), the same arithmetic in the same order, so the same bits. An
agent process wakes 100 times a second on a busy machine and each wake finds its caches cold: there
every numpy call and every Python frame between the steps cost tens of microseconds, more than
the arithmetic (measured: ``benchmarks/bench_agent_sample.py``). One call, no allocation.
"""

from __future__ import annotations

import numpy as np

from agents.controllers import DIAG_SIZE, WORK_SIZE, agent_step_into
from agents.neighbours import stale_weight_into
from fleet._numba_cache import NO_REFCOUNT, njit
from fleet.foundation.reference_kernel import reference_eval_into


class SampleBuffers:
    """The scratch of `agent_sample_into` for an agent of a fleet of n vessels, allocated once."""

    __slots__ = ("ke", "kn", "w", "ref", "tau", "diag", "work", "meas")

    def __init__(self, *, n: int) -> None:
        self.ke = np.zeros((n, 6))
        self.kn = np.zeros((n, 6))
        self.w = np.zeros(n)
        self.ref = np.zeros((3, 6))
        self.tau = np.zeros(6)
        self.diag = np.zeros(DIAG_SIZE)
        self.work = np.zeros(WORK_SIZE)
        self.meas = np.zeros(12)


@njit(cache=True, **NO_REFCOUNT)
def agent_sample_into(
    state: np.ndarray,
    gains: np.ndarray,
    meas: np.ndarray,
    t_eta: np.ndarray,
    t_nu: np.ndarray,
    t_sent: np.ndarray,
    base_w: np.ndarray,
    kind: int,
    timeout: float,
    delta: np.ndarray,
    b_i: float,
    traj: np.ndarray,
    offset: np.ndarray,
    t: float,
    h: float,
    ke: np.ndarray,
    kn: np.ndarray,
    w: np.ndarray,
    ref: np.ndarray,
    tau: np.ndarray,
    diag: np.ndarray,
    work: np.ndarray,
) -> None:
    """Advance one agent by the control sample at t (s), in place.

    state (STATE_SIZE,) is advanced; gains (GAIN_SIZE,); meas (12,): its own measurement eta, nu
    (m, rad, m/s, rad/s); t_eta, t_nu (N x 6), t_sent (N,): its neighbour table (the newest pose of
    every vessel and the sim time it was sampled, -inf = never heard); base_w (N,): a_ij; kind,
    timeout (s): its stale policy (`agents.neighbours.POLICY_CODE`); delta (N x 6): Delta_ij; b_i; traj: the packed
    reference trajectory (`fleet.foundation.reference.pack`), offset (6,) this vessel's slot
    offset; h (s). Written: ke, kn (N x 6), w (N,) the view the controller used; ref (3 x 6) eta_i^d
    and its derivatives; tau (6,) N / N m; diag (DIAG_SIZE,); work (WORK_SIZE,) is scratch."""
    n = t_sent.shape[0]
    for j in range(n):  # NeighbourTable.view
        for a in range(6):
            ke[j, a] = t_eta[j, a]
            kn[j, a] = t_nu[j, a]
        heard = np.isfinite(t_sent[j])  # never heard: left out (a_ij -> 0) under every policy
        w[j] = stale_weight_into(kind, timeout, t - t_sent[j], base_w[j], t_eta[j], t_nu[j], ke[j]) if heard else 0.0
    reference_eval_into(traj, t, ref)  # reference_all_into for this vessel's row
    for c in range(6):
        ref[0, c] = ref[0, c] + offset[c]
    agent_step_into(state, gains, meas[:6], meas[6:], ke, kn, w, delta, b_i, ref, h, tau, diag, work)
