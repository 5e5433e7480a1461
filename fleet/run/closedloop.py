"""The compiled pieces of one closed-loop sample that the engine and the nodes share.

`fleet.run.engine` runs them for the whole fleet in one loop; the plant node (measure, and
`plant_sample_into`: reference, record, divergence, saturation and RK4 in one call) and the agent
node (reference) run the same compiled functions, so the processes and the engine agree bit for bit. The nodes import them from here, not from the engine (an application-level module
above them); `fleet.run.engine` re-exports them.
"""

from __future__ import annotations

import numpy as np
from fleet._numba_cache import njit

from fleet.foundation.reference_kernel import reference_eval_into
from plant.integrate import rk4_hold_into, saturate_into

#: |eta - eta^d| or |nu| above this counts as divergence (m, rad, m/s)
DIVERGENCE_LIMIT = 1e4


@njit(cache=True, inline="always")
def measure(x: np.ndarray, noise: np.ndarray) -> np.ndarray:
    """What the sensors read: x (N x 12) + noise (N x 12)."""
    return x + noise


@njit(cache=True)
def reference_all(traj: np.ndarray, offsets: np.ndarray, t: float) -> np.ndarray:
    """(N x 3 x 6) per-vessel reference: the shared trajectory shifted by each vessel's offset h_i."""
    out = np.empty((offsets.shape[0], 3, 6))
    reference_all_into(traj, offsets, t, out)
    return out


@njit(cache=True)
def reference_all_into(traj: np.ndarray, offsets: np.ndarray, t: float, out: np.ndarray) -> None:
    """`reference_all` written into out (N x 3 x 6): no allocation."""
    r = out[0]
    reference_eval_into(traj, t, r)
    for i in range(offsets.shape[0] - 1, -1, -1):  # row 0 last: it holds r until then
        for a in range(3):
            for c in range(6):
                out[i, a, c] = r[a, c] if a != 0 else r[0, c] + offsets[i, c]


@njit(cache=True)
def check_divergence(x: np.ndarray, tau: np.ndarray, ref: np.ndarray, limit: float) -> bool:
    """A NaN/inf anywhere, or |eta_i - eta_i^d| or |nu_i| above limit."""
    for i in range(x.shape[0]):
        de = 0.0
        dv = 0.0
        for k in range(6):
            if not (np.isfinite(x[i, k]) and np.isfinite(x[i, 6 + k]) and np.isfinite(tau[i, k])):
                return True
            de += (x[i, k] - ref[i, 0, k]) ** 2
            dv += x[i, 6 + k] ** 2
        if de > limit * limit or dv > limit * limit:
            return True
    return False


@njit(cache=True)
def plant_sample_into(
    x: np.ndarray,
    tau: np.ndarray,
    v_hat: np.ndarray,
    traj: np.ndarray,
    offsets: np.ndarray,
    t: float,
    ref: np.ndarray,
    rec_eta: np.ndarray,
    rec_nu: np.ndarray,
    rec_tau: np.ndarray,
    rec_v_hat: np.ndarray,
    rec_eta_d: np.ndarray,
    row: int,
    limit: float,
    integrate: bool,
    tau_max: np.ndarray,
    limited: np.ndarray,
    h_sub: float,
    substeps: int,
    m_diag: np.ndarray,
    d_diag: np.ndarray,
    restoring: np.ndarray,
    dist: np.ndarray,
    current: np.ndarray,
    stages: np.ndarray,
) -> bool:
    """The plant node's sample at t (s) once its taus are in, what its loop ran as separate calls, in
    the same order on the same arrays (the same bits; tests/test_plant_tick.py): the reference, the
    record, the divergence check, then saturation and RK4 with ``tau`` (N x 6, N and N m) held. One
    call without allocation: a realtime plant wakes 100 times a second with cold caches, where each
    call from Python costs more than its arithmetic. Returns True if the fleet diverged (then nothing
    is integrated).

    ``x`` (N x 12: eta, nu) is advanced in place by ``substeps`` RK4 steps of ``h_sub`` s unless
    ``integrate`` is False (paused); ``ref`` (N x 3 x 6) receives the reference at t; row ``row`` of
    the records (cap x N x 6 each) receives x's eta and nu before the step, tau, ``v_hat`` and
    ``ref[:, 0]``. ``limit``: the divergence limit (m, rad, m/s); ``tau_max`` (N): the saturation
    per vessel; ``limited`` (N x 6) and ``stages`` (5 x N x 12): scratch. The plant's parameters
    (``m_diag``, ``d_diag``, ``restoring``, ``dist``, ``current``) are `plant.integrate.rk4_hold_into`'s."""
    reference_all_into(traj, offsets, t, ref)
    for i in range(x.shape[0]):
        for c in range(6):
            rec_eta[row, i, c] = x[i, c]
            rec_nu[row, i, c] = x[i, 6 + c]
            rec_tau[row, i, c] = tau[i, c]
            rec_v_hat[row, i, c] = v_hat[i, c]
            rec_eta_d[row, i, c] = ref[i, 0, c]
    if check_divergence(x, tau, ref, limit):
        return True
    if integrate:
        saturate_into(tau, tau_max, limited)
        rk4_hold_into(t, x, limited, h_sub, substeps, m_diag, d_diag, restoring, dist, current, stages)
    return False


class InputDelay:
    """The control loop's own delay (``RunSpec.input_delay``, d control samples): the tau computed at
    sample k acts on the plant over [t_{k+d}, t_{k+d+1}); before sample d nothing acts (zero thrust).
    d = 0 returns every tau unchanged. The engine's compiled loop does the same with its own ring
    (`fleet.run.engine._run_loop`), and the plant node uses this class: lockstep equals the engine."""

    def __init__(self, *, n: int, samples: int) -> None:
        self.samples = int(samples)
        self._ring = np.zeros((self.samples + 1, n, 6)) if self.samples > 0 else None

    def push(self, *, k: int, tau: np.ndarray) -> np.ndarray:
        """tau (N x 6, N) computed at sample k -> the tau acting at sample k (a new array if d > 0)."""
        if self._ring is None:
            return tau
        ring = self._ring.shape[0]
        self._ring[k % ring] = tau
        return self._ring[(k + 1) % ring].copy() if k + 1 >= ring else np.zeros_like(tau)
