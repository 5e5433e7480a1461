"""True 6-DOF vessel dynamics (Fossen's diagonal model), pure and compiled.

  eta_dot = J(eta_2) nu                                   (paper eq. 1a)
  M nu_dot + C(nu) nu + D (nu - nu_c) + g(eta) = tau + d  (paper eq. 1b)

M, D diagonal (kg / kg m^2, N s/m / N m s/rad); nu_c = [R^T v_c; 0] is a constant Earth-frame current
v_c (m/s) seen in the body frame (the damping acts on the relative velocity); d(t) is an exogenous
generalised force (N, N m).
State per vessel: x = [eta (6), nu (6)].
"""

from __future__ import annotations

import numpy as np
from numba import njit

from fleet.foundation.kinematics import eta_dot, rotation_zyx
from plant.vectors import DIST_AMP, DIST_CONST, DIST_OMEGA, DIST_PHASE


@njit(cache=True)
def coriolis_times_nu(nu: np.ndarray, m_diag: np.ndarray) -> np.ndarray:
    """C(nu) nu for diagonal M, from Fossen's form [-S(M11 nu1) nu2; -S(M11 nu1) nu1 - S(M22 nu2) nu2].

    Components (N, N m): surge m33 w q - m22 v r; sway -m33 w p + m11 u r; heave m22 v p - m11 u q;
    roll (m33-m22) v w + (m66-m55) q r; pitch (m11-m33) u w + (m44-m66) p r; yaw (m22-m11) u v + (m55-m44) p q.
    """
    u, v, w, p, q, r = nu[0], nu[1], nu[2], nu[3], nu[4], nu[5]
    m11, m22, m33, m44, m55, m66 = m_diag[0], m_diag[1], m_diag[2], m_diag[3], m_diag[4], m_diag[5]
    c = np.empty(6)
    c[0] = m33 * w * q - m22 * v * r
    c[1] = -m33 * w * p + m11 * u * r
    c[2] = m22 * v * p - m11 * u * q
    c[3] = (m33 - m22) * v * w + (m66 - m55) * q * r
    c[4] = (m11 - m33) * u * w + (m44 - m66) * p * r
    c[5] = (m22 - m11) * u * v + (m55 - m44) * p * q
    return c


@njit(cache=True)
def coriolis_matrix(nu: np.ndarray, m_diag: np.ndarray) -> np.ndarray:
    """C(nu) in R^{6x6}, skew-symmetric (Fossen eq. 6.43 with diagonal M)."""
    a = m_diag[:3] * nu[:3]
    b = m_diag[3:] * nu[3:]
    c = np.zeros((6, 6))
    # -S(a) in the upper right and lower left, -S(b) lower right
    for off_r, off_c, vec in ((0, 3, a), (3, 0, a), (3, 3, b)):
        c[off_r + 0, off_c + 1] = vec[2]
        c[off_r + 0, off_c + 2] = -vec[1]
        c[off_r + 1, off_c + 0] = -vec[2]
        c[off_r + 1, off_c + 2] = vec[0]
        c[off_r + 2, off_c + 0] = vec[1]
        c[off_r + 2, off_c + 1] = -vec[0]
    return c


@njit(cache=True)
def restoring_force(eta: np.ndarray, restoring: np.ndarray) -> np.ndarray:
    """g(eta) (Fossen eq. 4.6) with restoring = [W, B, x_g, y_g, z_g, x_b, y_b, z_b] (N, m)."""
    w_, b_ = restoring[0], restoring[1]
    xg, yg, zg, xb, yb, zb = restoring[2], restoring[3], restoring[4], restoring[5], restoring[6], restoring[7]
    cphi, sphi = np.cos(eta[3]), np.sin(eta[3])
    cth, sth = np.cos(eta[4]), np.sin(eta[4])
    g = np.empty(6)
    g[0] = (w_ - b_) * sth
    g[1] = -(w_ - b_) * cth * sphi
    g[2] = -(w_ - b_) * cth * cphi
    g[3] = -(yg * w_ - yb * b_) * cth * cphi + (zg * w_ - zb * b_) * cth * sphi
    g[4] = (zg * w_ - zb * b_) * sth + (xg * w_ - xb * b_) * cth * cphi
    g[5] = -(xg * w_ - xb * b_) * cth * sphi - (yg * w_ - yb * b_) * sth
    return g


@njit(cache=True)
def nu_dot(
    eta: np.ndarray,
    nu: np.ndarray,
    tau: np.ndarray,
    d: np.ndarray,
    m_diag: np.ndarray,
    d_diag: np.ndarray,
    restoring: np.ndarray,
    current: np.ndarray,
) -> np.ndarray:
    """nu_dot = M^{-1} (tau + d - C(nu) nu - D (nu - nu_c) - g(eta)) (m/s^2, rad/s^2)."""
    c = coriolis_times_nu(nu, m_diag)
    nu_r = nu.copy()
    if current[0] != 0.0 or current[1] != 0.0 or current[2] != 0.0:
        rt = rotation_zyx(eta[3], eta[4], eta[5]).T
        nu_r[:3] = nu[:3] - rt @ current
    out = tau + d - c - d_diag * nu_r
    if restoring[0] != 0.0 or restoring[1] != 0.0:
        out = out - restoring_force(eta, restoring)
    return out / m_diag


@njit(cache=True)
def disturbance(t: float, amplitude: np.ndarray, omega: float, phase: np.ndarray, constant: np.ndarray) -> np.ndarray:
    """d(t) = amplitude * sin(omega t + phase) + constant (N, N m; omega in rad/s).

    The paper's periodic case: amplitude [110, 110, 110, 0.5, 0.5, 0.5], omega 1, phase
    [0, pi/2, 0, 0, pi/2, 0] (sin, cos, sin, ...).
    """
    return amplitude * np.sin(omega * t + phase) + constant


@njit(cache=True)
def fleet_xdot(
    t: float,
    x: np.ndarray,
    tau: np.ndarray,
    m_diag: np.ndarray,
    d_diag: np.ndarray,
    restoring: np.ndarray,
    dist: np.ndarray,
    current: np.ndarray,
) -> np.ndarray:
    """x_dot for N vessels: x (N x 12) = [eta, nu]; tau (N x 6); per-vessel parameter rows.

    dist packs the disturbance (`plant.vectors.DISTURBANCE`: amplitude, phase, constant, omega).
    """
    n = x.shape[0]
    out = np.empty_like(x)
    d = disturbance(t, dist[DIST_AMP:DIST_AMP + 6], dist[DIST_OMEGA], dist[DIST_PHASE:DIST_PHASE + 6],
                    dist[DIST_CONST:DIST_CONST + 6])
    for i in range(n):
        eta = x[i, :6]
        nu = x[i, 6:]
        out[i, :6] = eta_dot(eta, nu)
        out[i, 6:] = nu_dot(eta, nu, tau[i], d, m_diag[i], d_diag[i], restoring[i], current)
    return out
