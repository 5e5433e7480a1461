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
from fleet._numba_cache import njit

from fleet.foundation.kinematics import eta_dot, rotation_zyx_entries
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
    g = np.empty(6)
    x = restoring_entries(eta, restoring)
    for k in range(6):
        g[k] = x[k]
    return g


@njit(cache=True, inline="always")
def restoring_entries(eta: np.ndarray, restoring: np.ndarray) -> tuple:
    """`restoring_force` as six floats (no allocation)."""
    w_, b_ = restoring[0], restoring[1]
    xg, yg, zg, xb, yb, zb = restoring[2], restoring[3], restoring[4], restoring[5], restoring[6], restoring[7]
    cphi, sphi = np.cos(eta[3]), np.sin(eta[3])
    cth, sth = np.cos(eta[4]), np.sin(eta[4])
    return ((w_ - b_) * sth,
            -(w_ - b_) * cth * sphi,
            -(w_ - b_) * cth * cphi,
            -(yg * w_ - yb * b_) * cth * cphi + (zg * w_ - zb * b_) * cth * sphi,
            (zg * w_ - zb * b_) * sth + (xg * w_ - xb * b_) * cth * cphi,
            -(xg * w_ - xb * b_) * cth * sphi - (yg * w_ - yb * b_) * sth)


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
    out = np.empty(6)
    nu_dot_into(eta, nu, tau, (d[0], d[1], d[2], d[3], d[4], d[5]), m_diag, d_diag, restoring, current, out)
    return out


@njit(cache=True, inline="always")
def nu_dot_into(eta, nu, tau, d, m_diag, d_diag, restoring, current, out) -> None:
    """`nu_dot` written into out (6,), d a tuple of six floats: no allocation (the RK4 loop's).

    Per component k, in this order: tau + d - (C(nu) nu) - D (nu - nu_c) [- g(eta)], then / m_kk;
    nu_c = R^T v_c summed as R[0, k] v_c0 + R[1, k] v_c1 + R[2, k] v_c2."""
    u, v, w, p, q, r = nu[0], nu[1], nu[2], nu[3], nu[4], nu[5]
    m11, m22, m33, m44, m55, m66 = m_diag[0], m_diag[1], m_diag[2], m_diag[3], m_diag[4], m_diag[5]
    c = (m33 * w * q - m22 * v * r, -m33 * w * p + m11 * u * r, m22 * v * p - m11 * u * q,  # coriolis_times_nu
         (m33 - m22) * v * w + (m66 - m55) * q * r, (m11 - m33) * u * w + (m44 - m66) * p * r,
         (m22 - m11) * u * v + (m55 - m44) * p * q)
    nr0, nr1, nr2 = u, v, w
    if current[0] != 0.0 or current[1] != 0.0 or current[2] != 0.0:
        cphi, sphi = np.cos(eta[3]), np.sin(eta[3])
        cth, sth = np.cos(eta[4]), np.sin(eta[4])
        cpsi, spsi = np.cos(eta[5]), np.sin(eta[5])
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = rotation_zyx_entries(cphi, sphi, cth, sth, cpsi, spsi)
        vc0, vc1, vc2 = current[0], current[1], current[2]
        nr0 = u - (r00 * vc0 + r10 * vc1 + r20 * vc2)
        nr1 = v - (r01 * vc0 + r11 * vc1 + r21 * vc2)
        nr2 = w - (r02 * vc0 + r12 * vc1 + r22 * vc2)
    nu_r = (nr0, nr1, nr2, p, q, r)
    restored = restoring[0] != 0.0 or restoring[1] != 0.0
    g = restoring_entries(eta, restoring) if restored else (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    for k in range(6):
        o = tau[k] + d[k] - c[k] - d_diag[k] * nu_r[k]
        if restored:
            o = o - g[k]
        out[k] = o / m_diag[k]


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
