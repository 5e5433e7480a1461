"""Fixed-step RK4 for the fleet with tau held constant (zero-order hold) over a control sample."""

from __future__ import annotations

import numpy as np
from numba import njit

from plant.dynamics import fleet_xdot


@njit(cache=True)
def saturate(tau: np.ndarray, tau_max: np.ndarray) -> np.ndarray:
    """Clip every component of tau_i to [-tau_max_i, tau_max_i] (N, N m); inf = no saturation."""
    out = tau.copy()
    for i in range(tau.shape[0]):
        lim = tau_max[i]
        if lim < np.inf:
            for k in range(tau.shape[1]):
                if out[i, k] > lim:
                    out[i, k] = lim
                elif out[i, k] < -lim:
                    out[i, k] = -lim
    return out


@njit(cache=True)
def rk4_hold(
    t: float,
    x: np.ndarray,
    tau: np.ndarray,
    h: float,
    substeps: int,
    m_diag: np.ndarray,
    d_diag: np.ndarray,
    restoring: np.ndarray,
    dist: np.ndarray,
    current: np.ndarray,
) -> np.ndarray:
    """Advance x (N x 12) from t by `substeps` RK4 steps of h seconds each, tau (N x 6) held."""
    y = x.copy()
    tt = t
    for _ in range(substeps):
        k1 = fleet_xdot(tt, y, tau, m_diag, d_diag, restoring, dist, current)
        k2 = fleet_xdot(tt + 0.5 * h, y + 0.5 * h * k1, tau, m_diag, d_diag, restoring, dist, current)
        k3 = fleet_xdot(tt + 0.5 * h, y + 0.5 * h * k2, tau, m_diag, d_diag, restoring, dist, current)
        k4 = fleet_xdot(tt + h, y + h * k3, tau, m_diag, d_diag, restoring, dist, current)
        y = y + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        tt = tt + h
    return y
