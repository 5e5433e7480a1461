"""Online parameter estimator (paper eqs. 8a/8b) with a stiff-stable step and a gain projection.

Continuous law:  v_hat' = Psi theta - L (v_hat - v),   theta' = -Psi^T P (v_hat - v).
The loop's natural frequency is about sqrt(P) |tau| (tau up to 1e5 N in the transient), so forward
Euler at 1 ms is unstable. `estimator_step` is backward Euler in (v_hat, theta) with Psi frozen over the
sample (Psi from the previous sample's measured nu and applied tau) and v the current measurement:
  y = v_hat+ - v,   y (1 + h l + h^2 p |phi_k|^2) = v_hat - v + h phi_k . theta_k   (per DOF k)
  theta_k+ = theta_k - h p phi_k y,   v_hat+ = v + y
Psi Psi^T is diagonal, so the implicit solve is elementwise (exact, no matrix inverse).

Projection: the input-gain entries (Bbar's diagonal) are kept at or above `floor` (a convex set that
contains theta*, so the projection never increases |theta - theta*|).
"""

from __future__ import annotations

import numpy as np
from fleet._numba_cache import njit


@njit(cache=True, inline="always")
def estimator_step(
    v_hat: np.ndarray,
    theta: np.ndarray,
    phi: np.ndarray,
    v: np.ndarray,
    l_gain: np.ndarray,
    p_gain: np.ndarray,
    h: float,
    floor: float,
) -> tuple:
    """One backward-Euler step of (8a)/(8b) over h seconds; returns (v_hat_new, theta_new).

    v_hat, v: (6,) m/s, rad/s; theta: (24,); phi: (6, 4) compact regressor frozen over the step;
    l_gain, p_gain: diagonals of L_i and P_i; floor: lower bound on theta[4k+3].
    """
    v_new = np.empty(6)
    th_new = np.empty(24)
    estimator_step_into(v_hat, theta, phi, v, l_gain, p_gain, h, floor, v_new, th_new)
    return v_new, th_new


@njit(cache=True, inline="always")
def estimator_step_into(
    v_hat: np.ndarray,
    theta: np.ndarray,
    phi: np.ndarray,
    v: np.ndarray,
    l_gain: np.ndarray,
    p_gain: np.ndarray,
    h: float,
    floor: float,
    v_out: np.ndarray,
    th_out: np.ndarray,
) -> None:
    """`estimator_step` written into v_out (6,) and th_out (24,), which may be v_hat and theta
    themselves (each entry is read before it is written): no allocation, for the hot loops."""
    for k in range(6):
        pk = phi[k]
        dot = 0.0
        nrm = 0.0
        for c in range(4):
            dot += pk[c] * theta[4 * k + c]
            nrm += pk[c] * pk[c]
        y = (v_hat[k] - v[k] + h * dot) / (1.0 + h * l_gain[k] + h * h * p_gain[k] * nrm)
        for c in range(4):
            th_out[4 * k + c] = theta[4 * k + c] - h * p_gain[k] * pk[c] * y
        if th_out[4 * k + 3] < floor:
            th_out[4 * k + 3] = floor
        v_out[k] = v[k] + y


@njit(cache=True)
def lyapunov_v1(v_tilde: np.ndarray, theta_tilde: np.ndarray, p_gain: np.ndarray) -> float:
    """V1 = 1/2 v_tilde^T P v_tilde + 1/2 |theta_tilde|^2 (paper eq. 10)."""
    return 0.5 * np.sum(p_gain * v_tilde * v_tilde) + 0.5 * np.sum(theta_tilde * theta_tilde)
