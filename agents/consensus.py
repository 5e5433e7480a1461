"""Consensus formation error (paper eq. 24), its derivative, and the virtual control (28).

Agent i knows its own (measured) eta_i, nu_i and, for each neighbour j, the last received eta_j, nu_j.
  e_i     = sum_j a_ij (eta_i - eta_j - Delta_ij) + b_i (eta_i - eta_i^d)
  e_i'    = sum_j a_ij (J_i nu_i - J_j nu_j) + b_i (J_i nu_i - eta_i^d')     (analytic, from velocities)
  v_i^d   = J_i^{-1} (-K1 e_i + eta_i^d')
  v_i^d'  = (J_i^{-1})' (-K1 e_i + eta_i^d') + J_i^{-1} (-K1 e_i' + eta_i^d'')
"""

from __future__ import annotations

import numpy as np
from fleet._numba_cache import njit

from fleet.foundation.kinematics import SINGULARITY_COS, PitchSingularityError, eta_dot_tuple, euler_rate_entries, rotation_zyx_entries


@njit(cache=True, inline="always")
def consensus_error(
    eta_i: np.ndarray,
    nu_i: np.ndarray,
    known_eta: np.ndarray,
    known_nu: np.ndarray,
    weights: np.ndarray,
    delta: np.ndarray,
    b_i: float,
    eta_d: np.ndarray,
    eta_d_dot: np.ndarray,
) -> tuple:
    """(e_i, e_i_dot) from what agent i has: known_eta/known_nu (M x 6), weights a_ij (M), delta (M x 6).

    M = N (full rows) or only the neighbours; terms with a_ij = 0 are skipped, so both agree.
    Scalar loops, no temporaries: per component the same operations as the array form
    e = b (eta_i - eta_d); e = e + a_ij (eta_i - eta_j - Delta_ij) (and likewise e_dot).
    """
    e = np.empty(6)
    e_dot = np.empty(6)
    consensus_error_into(eta_i, nu_i, known_eta, known_nu, weights, delta, b_i, eta_d, eta_d_dot, e, e_dot)
    return e, e_dot


@njit(cache=True, inline="always")
def consensus_error_into(
    eta_i: np.ndarray,
    nu_i: np.ndarray,
    known_eta: np.ndarray,
    known_nu: np.ndarray,
    weights: np.ndarray,
    delta: np.ndarray,
    b_i: float,
    eta_d: np.ndarray,
    eta_d_dot: np.ndarray,
    e: np.ndarray,
    e_dot: np.ndarray,
) -> None:
    """`consensus_error` written into e, e_dot (6,): no allocation."""
    ed_i = eta_dot_tuple(eta_i, nu_i)
    for k in range(6):
        e[k] = b_i * (eta_i[k] - eta_d[k])
        e_dot[k] = b_i * (ed_i[k] - eta_d_dot[k])
    for j in range(weights.shape[0]):
        w = weights[j]
        if w != 0.0:
            ed_j = eta_dot_tuple(known_eta[j], known_nu[j])
            for k in range(6):
                e[k] = e[k] + w * (eta_i[k] - known_eta[j, k] - delta[j, k])
                e_dot[k] = e_dot[k] + w * (ed_i[k] - ed_j[k])


@njit(cache=True, inline="always")
def virtual_control(
    eta_i: np.ndarray,
    nu_i: np.ndarray,
    e: np.ndarray,
    e_dot: np.ndarray,
    k1: np.ndarray,
    eta_d_dot: np.ndarray,
    eta_d_ddot: np.ndarray,
) -> tuple:
    """(v^d, v^d') of eq. (28) with the analytic derivative.

    J^{-1} = blockdiag(R^T, T^{-1}) and (J^{-1})' (`fleet.foundation.kinematics.jacobian_inv_dot`) are applied
    block by block in scalar loops (no 6 x 6 matrices, no BLAS call).
    Raises PitchSingularityError at theta = +-90 deg.
    """
    vd = np.empty(6)
    vd_dot = np.empty(6)
    virtual_control_into(eta_i, nu_i, e, e_dot, k1, eta_d_dot, eta_d_ddot, vd, vd_dot)
    return vd, vd_dot


@njit(cache=True, inline="always")
def virtual_control_into(
    eta_i: np.ndarray,
    nu_i: np.ndarray,
    e: np.ndarray,
    e_dot: np.ndarray,
    k1: np.ndarray,
    eta_d_dot: np.ndarray,
    eta_d_ddot: np.ndarray,
    vd: np.ndarray,
    vd_dot: np.ndarray,
) -> None:
    """`virtual_control` written into vd, vd_dot (6,) (not aliasing the inputs): no allocation."""
    phi, theta, psi = eta_i[3], eta_i[4], eta_i[5]
    cphi, sphi = np.cos(phi), np.sin(phi)
    cth, sth = np.cos(theta), np.sin(theta)
    if abs(cth) < SINGULARITY_COS:
        raise PitchSingularityError("J(eta) is not invertible at theta = +-90 deg")
    cpsi, spsi = np.cos(psi), np.sin(psi)
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = rotation_zyx_entries(cphi, sphi, cth, sth, cpsi, spsi)  # R
    p, q, rr = nu_i[3], nu_i[4], nu_i[5]
    # Euler rates (T nu_2) for the derivative of T^{-1}
    t01, t02, _, _ = euler_rate_entries(cphi, sphi, cth, sth)
    phid = p + t01 * q + t02 * rr
    thd = cphi * q - sphi * rr
    a = (-k1[0] * e[0] + eta_d_dot[0], -k1[1] * e[1] + eta_d_dot[1], -k1[2] * e[2] + eta_d_dot[2],   # -K1 e + eta_d'
         -k1[3] * e[3] + eta_d_dot[3], -k1[4] * e[4] + eta_d_dot[4], -k1[5] * e[5] + eta_d_dot[5])
    g = (-k1[0] * e_dot[0] + eta_d_ddot[0], -k1[1] * e_dot[1] + eta_d_ddot[1],   # -K1 e' + eta_d''
         -k1[2] * e_dot[2] + eta_d_ddot[2], -k1[3] * e_dot[3] + eta_d_ddot[3],
         -k1[4] * e_dot[4] + eta_d_ddot[4], -k1[5] * e_dot[5] + eta_d_ddot[5])
    # R^T a, R^T g
    rta0 = r00 * a[0] + r10 * a[1] + r20 * a[2]
    rta1 = r01 * a[0] + r11 * a[1] + r21 * a[2]
    rta2 = r02 * a[0] + r12 * a[1] + r22 * a[2]
    vd[0], vd[1], vd[2] = rta0, rta1, rta2
    # T^{-1} = [[1, 0, -sth], [0, cphi, cth sphi], [0, -sphi, cth cphi]]
    vd[3] = a[3] - sth * a[5]
    vd[4] = cphi * a[4] + cth * sphi * a[5]
    vd[5] = -sphi * a[4] + cth * cphi * a[5]
    # d(R^T)/dt a = -S(omega) R^T a = -(omega x (R^T a)), omega = (p, q, rr)
    vd_dot[0] = -(q * rta2 - rr * rta1) + (r00 * g[0] + r10 * g[1] + r20 * g[2])
    vd_dot[1] = -(rr * rta0 - p * rta2) + (r01 * g[0] + r11 * g[1] + r21 * g[2])
    vd_dot[2] = -(p * rta1 - q * rta0) + (r02 * g[0] + r12 * g[1] + r22 * g[2])
    # dT^{-1}/dt a + T^{-1} g
    vd_dot[3] = -cth * thd * a[5] + (g[3] - sth * g[5])
    vd_dot[4] = (-sphi * phid * a[4] + (cth * cphi * phid - sth * sphi * thd) * a[5]) + (cphi * g[4] + cth * sphi * g[5])
    vd_dot[5] = (-cphi * phid * a[4] + (-cth * sphi * phid - sth * cphi * thd) * a[5]) + (-sphi * g[4] + cth * cphi * g[5])
