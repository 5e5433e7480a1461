"""Fixed-step RK4 for the fleet with tau held constant (zero-order hold) over a control sample.

`rk4_hold` works in preallocated stage buffers with scalar loops (no array temporaries): per
element it does exactly the operations of `fleet_xdot` and of the textbook array form
`y + (h/6) (k1 + 2 k2 + 2 k3 + k4)`, in the same order, so its result is bit for bit that form's
(`tests/test_plant.py` checks it). Vessels with a current or a restoring force take
`plant.dynamics.nu_dot_into`, the body of `nu_dot` itself. Nothing here allocates in the
`_into` functions: the engine's loop runs them without reference counting.
"""

from __future__ import annotations

import math

import numpy as np
from fleet._numba_cache import njit

from fleet.foundation.kinematics import SINGULARITY_COS, PitchSingularityError, euler_rate_entries, rotation_zyx_entries
from plant.dynamics import fleet_xdot, nu_dot_into
from plant.vectors import DIST_AMP, DIST_CONST, DIST_OMEGA, DIST_PHASE


@njit(cache=True)
def saturate(tau: np.ndarray, tau_max: np.ndarray) -> np.ndarray:
    """Clip every component of tau_i to [-tau_max_i, tau_max_i] (N, N m); inf = no saturation."""
    out = np.empty_like(tau)
    saturate_into(tau, tau_max, out)
    return out


@njit(cache=True)
def saturate_into(tau: np.ndarray, tau_max: np.ndarray, out: np.ndarray) -> None:
    """`saturate` written into out (N x 6; it may be tau itself): no allocation."""
    for i in range(tau.shape[0]):
        for k in range(tau.shape[1]):
            out[i, k] = tau[i, k]
    for i in range(tau.shape[0]):
        lim = tau_max[i]
        if lim < np.inf:
            for k in range(tau.shape[1]):
                if out[i, k] > lim:
                    out[i, k] = lim
                elif out[i, k] < -lim:
                    out[i, k] = -lim


@njit(cache=True, inline="always")
def _dist_k(dist, k, wt):
    """Component k of plant.dynamics.disturbance: amplitude * sin(wt + phase) + constant (N, N m).

    With amplitude +0 and a constant that is not -0 the result is the constant's (+0 for 0) whatever
    the sine, so the sine is skipped (the nominal case): the same bits as the array form."""
    amp, c = dist[DIST_AMP + k], dist[DIST_CONST + k]
    if (amp == 0.0 and math.copysign(1.0, amp) > 0.0 and math.copysign(1.0, c) > 0.0
            and math.isfinite(wt + dist[DIST_PHASE + k])):
        return c + 0.0
    return amp * np.sin(wt + dist[DIST_PHASE + k]) + c


@njit(cache=True)
def _xdot_into(t, y, tau, m_diag, d_diag, restoring, dist, current, out):
    """out = fleet_xdot(t, y, ...) without temporaries (same operations per element)."""
    omega = dist[DIST_OMEGA]
    plain_current = current[0] == 0.0 and current[1] == 0.0 and current[2] == 0.0
    d0 = _dist_k(dist, 0, omega * t)
    d1 = _dist_k(dist, 1, omega * t)
    d2 = _dist_k(dist, 2, omega * t)
    d3 = _dist_k(dist, 3, omega * t)
    d4 = _dist_k(dist, 4, omega * t)
    d5 = _dist_k(dist, 5, omega * t)
    for i in range(y.shape[0]):
        phi, theta, psi = y[i, 3], y[i, 4], y[i, 5]
        u, v, w, p, q, r = y[i, 6], y[i, 7], y[i, 8], y[i, 9], y[i, 10], y[i, 11]
        # eta_dot = J(eta) nu (fleet.foundation.kinematics.rotation_zyx_entries, euler_rate_entries, eta_dot)
        cphi, sphi = np.cos(phi), np.sin(phi)
        cth, sth = np.cos(theta), np.sin(theta)
        cpsi, spsi = np.cos(psi), np.sin(psi)
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = rotation_zyx_entries(cphi, sphi, cth, sth, cpsi, spsi)
        cth2 = np.cos(theta)
        if abs(cth2) < SINGULARITY_COS:
            raise PitchSingularityError("Euler-angle Jacobian T(phi, theta) is singular at theta = +-90 deg")
        t01, t02, t21, t22 = euler_rate_entries(cphi, sphi, cth2, np.sin(theta))
        out[i, 0] = 0.0 + r00 * u + r01 * v + r02 * w
        out[i, 1] = 0.0 + r10 * u + r11 * v + r12 * w
        out[i, 2] = 0.0 + r20 * u + r21 * v + r22 * w
        out[i, 3] = 0.0 + 1.0 * p + t01 * q + t02 * r
        out[i, 4] = 0.0 + 0.0 * p + cphi * q + (-sphi) * r
        out[i, 5] = 0.0 + 0.0 * p + t21 * q + t22 * r
        if not plain_current or restoring[i, 0] != 0.0 or restoring[i, 1] != 0.0:
            nu_dot_into(y[i, :6], y[i, 6:], tau[i], (d0, d1, d2, d3, d4, d5), m_diag[i], d_diag[i], restoring[i],
                        current, out[i, 6:])
            continue
        m = m_diag[i]
        dd = d_diag[i]
        m11, m22, m33, m44, m55, m66 = m[0], m[1], m[2], m[3], m[4], m[5]
        # M^-1 (tau + d - C(nu) nu - D nu) (plant.dynamics.coriolis_times_nu, nu_dot)
        out[i, 6] = (tau[i, 0] + d0 - (m33 * w * q - m22 * v * r) - dd[0] * u) / m11
        out[i, 7] = (tau[i, 1] + d1 - (-m33 * w * p + m11 * u * r) - dd[1] * v) / m22
        out[i, 8] = (tau[i, 2] + d2 - (m22 * v * p - m11 * u * q) - dd[2] * w) / m33
        out[i, 9] = (tau[i, 3] + d3 - ((m33 - m22) * v * w + (m66 - m55) * q * r) - dd[3] * p) / m44
        out[i, 10] = (tau[i, 4] + d4 - ((m11 - m33) * u * w + (m44 - m66) * p * r) - dd[4] * q) / m55
        out[i, 11] = (tau[i, 5] + d5 - ((m22 - m11) * u * v + (m55 - m44) * p * q) - dd[5] * r) / m66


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
    rk4_hold_into(t, y, tau, h, substeps, m_diag, d_diag, restoring, dist, current, np.empty((5,) + y.shape))
    return y


@njit(cache=True)
def rk4_hold_into(
    t: float,
    y: np.ndarray,
    tau: np.ndarray,
    h: float,
    substeps: int,
    m_diag: np.ndarray,
    d_diag: np.ndarray,
    restoring: np.ndarray,
    dist: np.ndarray,
    current: np.ndarray,
    stages: np.ndarray,
) -> None:
    """`rk4_hold` in place: y (N x 12) is advanced; stages (5 x N x 12) is scratch (no allocation)."""
    n, m = y.shape
    k1, k2, k3, k4, z = stages[0], stages[1], stages[2], stages[3], stages[4]
    tt = t
    half = 0.5 * h
    sixth = h / 6.0
    for _ in range(substeps):
        _xdot_into(tt, y, tau, m_diag, d_diag, restoring, dist, current, k1)
        for i in range(n):
            for c in range(m):
                z[i, c] = y[i, c] + half * k1[i, c]
        _xdot_into(tt + 0.5 * h, z, tau, m_diag, d_diag, restoring, dist, current, k2)
        for i in range(n):
            for c in range(m):
                z[i, c] = y[i, c] + half * k2[i, c]
        _xdot_into(tt + 0.5 * h, z, tau, m_diag, d_diag, restoring, dist, current, k3)
        for i in range(n):
            for c in range(m):
                z[i, c] = y[i, c] + h * k3[i, c]
        _xdot_into(tt + h, z, tau, m_diag, d_diag, restoring, dist, current, k4)
        for i in range(n):
            for c in range(m):
                y[i, c] = y[i, c] + sixth * (k1[i, c] + 2.0 * k2[i, c] + 2.0 * k3[i, c] + k4[i, c])
        tt = tt + h


@njit(cache=True)
def rk4_hold_arrays(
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
    """The textbook array form of `rk4_hold` on `fleet_xdot` (the reference it is tested against)."""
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
