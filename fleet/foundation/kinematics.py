"""Rigid-body kinematics shared by the plant and the agents (Fossen's zyx convention).

eta = [x, y, z, phi, theta, psi] in the Earth-fixed frame (m, rad);
nu  = [u, v, w, p, q, r] in the body frame (m/s, rad/s).
eta_dot = J(eta_2) nu with J = blockdiag(R_zyx(phi, theta, psi), T(phi, theta))
(Fossen, Handbook of Marine Craft Hydrodynamics, eqs. 2.18 and 2.29).

All functions are pure and compiled with numba (no I/O, no clock). The Euler-rate map T is singular
at theta = +-pi/2; every function that needs T^{-1} raises `PitchSingularityError` there instead of
returning NaN or inf.
"""

from __future__ import annotations

import numpy as np
from fleet._numba_cache import njit

#: |cos(theta)| below this is treated as the pitch singularity (theta within ~0.06 mrad of +-90 deg).
SINGULARITY_COS = 1e-6


class PitchSingularityError(ValueError):
    """Raised when the Euler-angle Jacobian is evaluated at (or next to) theta = +-90 deg."""


@njit(cache=True, inline="always")
def rotation_zyx_entries(cphi: float, sphi: float, cth: float, sth: float, cpsi: float, spsi: float) -> tuple:
    """R_zyx(phi, theta, psi) (Fossen eq. 2.18) as nine floats, row by row (r00, r01, ..., r22), from
    the cosines and sines of the angles: no arrays, for the compiled hot loops.

    The one written-out rotation matrix of the project: `rotation_zyx`, `eta_dot_tuple`,
    `agents.consensus.virtual_control` and `plant.integrate._xdot_into` all take it from here
    (inlined, so the compiled code and its results are those of the entries written in place).
    """
    return (
        cpsi * cth, -spsi * cphi + cpsi * sth * sphi, spsi * sphi + cpsi * cphi * sth,
        spsi * cth, cpsi * cphi + sphi * sth * spsi, -cpsi * sphi + sth * spsi * cphi,
        -sth, cth * sphi, cth * cphi,
    )


@njit(cache=True)
def rotation_zyx(phi: float, theta: float, psi: float) -> np.ndarray:
    """R in SO(3): rotation to the Earth frame from the body frame (Fossen eq. 2.18)."""
    cphi, sphi = np.cos(phi), np.sin(phi)
    cth, sth = np.cos(theta), np.sin(theta)
    cpsi, spsi = np.cos(psi), np.sin(psi)
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = rotation_zyx_entries(cphi, sphi, cth, sth, cpsi, spsi)
    r = np.empty((3, 3))
    r[0, 0] = r00
    r[0, 1] = r01
    r[0, 2] = r02
    r[1, 0] = r10
    r[1, 1] = r11
    r[1, 2] = r12
    r[2, 0] = r20
    r[2, 1] = r21
    r[2, 2] = r22
    return r


@njit(cache=True, inline="always")
def euler_rate_entries(cphi: float, sphi: float, cth: float, sth: float) -> tuple:
    """The entries of T(phi, theta) (Fossen eq. 2.29) that are not 0, 1, cos(phi) or -sin(phi):
    (t01, t02, t21, t22) = (sphi tan(theta), cphi tan(theta), sphi / cth, cphi / cth), from the
    sines and cosines of phi and theta. The one written-out T: `euler_rate_matrix`, `eta_dot_tuple`,
    `plant.integrate` and `agents.consensus` inline it (the caller checks cth against the pitch
    singularity first)."""
    tth = sth / cth
    return sphi * tth, cphi * tth, sphi / cth, cphi / cth


@njit(cache=True)
def euler_rate_matrix(phi: float, theta: float) -> np.ndarray:
    """T(phi, theta): Euler-angle rates from body angular rates (Fossen eq. 2.29).

    Raises PitchSingularityError at theta = +-90 deg.
    """
    cth = np.cos(theta)
    if abs(cth) < SINGULARITY_COS:
        raise PitchSingularityError("Euler-angle Jacobian T(phi, theta) is singular at theta = +-90 deg")
    cphi, sphi = np.cos(phi), np.sin(phi)
    t01, t02, t21, t22 = euler_rate_entries(cphi, sphi, cth, np.sin(theta))
    t = np.empty((3, 3))
    t[0, 0] = 1.0
    t[0, 1] = t01
    t[0, 2] = t02
    t[1, 0] = 0.0
    t[1, 1] = cphi
    t[1, 2] = -sphi
    t[2, 0] = 0.0
    t[2, 1] = t21
    t[2, 2] = t22
    return t


@njit(cache=True)
def euler_rate_matrix_inv(phi: float, theta: float) -> np.ndarray:
    """T(phi, theta)^{-1}: body angular rates from Euler-angle rates (defined everywhere)."""
    cphi, sphi = np.cos(phi), np.sin(phi)
    cth, sth = np.cos(theta), np.sin(theta)
    t = np.zeros((3, 3))
    t[0, 0] = 1.0
    t[0, 2] = -sth
    t[1, 1] = cphi
    t[1, 2] = cth * sphi
    t[2, 1] = -sphi
    t[2, 2] = cth * cphi
    return t


@njit(cache=True)
def jacobian(eta: np.ndarray) -> np.ndarray:
    """J(eta_2) in R^{6x6}: eta_dot = J nu."""
    j = np.zeros((6, 6))
    j[:3, :3] = rotation_zyx(eta[3], eta[4], eta[5])
    j[3:, 3:] = euler_rate_matrix(eta[3], eta[4])
    return j


@njit(cache=True)
def jacobian_inv(eta: np.ndarray) -> np.ndarray:
    """J(eta_2)^{-1} = blockdiag(R^T, T^{-1}). Raises PitchSingularityError at theta = +-90 deg."""
    if abs(np.cos(eta[4])) < SINGULARITY_COS:
        raise PitchSingularityError("J(eta) is not invertible at theta = +-90 deg")
    j = np.zeros((6, 6))
    j[:3, :3] = rotation_zyx(eta[3], eta[4], eta[5]).T
    j[3:, 3:] = euler_rate_matrix_inv(eta[3], eta[4])
    return j


@njit(cache=True, inline="always")
def eta_dot_tuple(eta: np.ndarray, nu: np.ndarray) -> tuple:
    """eta_dot = J(eta_2) nu (m/s, rad/s) as six floats (no arrays: for the compiled hot loops).

    Raises PitchSingularityError at theta = +-90 deg.
    """
    phi, theta, psi = eta[3], eta[4], eta[5]
    cphi, sphi = np.cos(phi), np.sin(phi)
    cth, sth = np.cos(theta), np.sin(theta)
    cpsi, spsi = np.cos(psi), np.sin(psi)
    if abs(cth) < SINGULARITY_COS:
        raise PitchSingularityError("Euler-angle Jacobian T(phi, theta) is singular at theta = +-90 deg")
    u, v, w, p, q, r = nu[0], nu[1], nu[2], nu[3], nu[4], nu[5]
    # rotation_zyx and euler_rate_matrix entry by entry, summed in the order of eta_dot's loops
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = rotation_zyx_entries(cphi, sphi, cth, sth, cpsi, spsi)
    t01, t02, t21, t22 = euler_rate_entries(cphi, sphi, cth, sth)
    x0 = 0.0 + r00 * u + r01 * v + r02 * w
    x1 = 0.0 + r10 * u + r11 * v + r12 * w
    x2 = 0.0 + r20 * u + r21 * v + r22 * w
    x3 = 0.0 + 1.0 * p + t01 * q + t02 * r
    x4 = 0.0 + 0.0 * p + cphi * q + (-sphi) * r
    x5 = 0.0 + 0.0 * p + t21 * q + t22 * r
    return x0, x1, x2, x3, x4, x5


@njit(cache=True)
def eta_dot(eta: np.ndarray, nu: np.ndarray) -> np.ndarray:
    """eta_dot = J(eta_2) nu (m/s, rad/s)."""
    out = np.empty(6)
    x = eta_dot_tuple(eta, nu)
    for k in range(6):
        out[k] = x[k]
    return out


@njit(cache=True)
def jacobian_inv_dot(eta: np.ndarray, nu: np.ndarray) -> np.ndarray:
    """d/dt J(eta_2)^{-1} along the motion (eta_dot = J nu), as a 6x6 matrix.

    Rotation part: d(R^T)/dt = -S(omega) R^T with omega = nu[3:] (body rates).
    Euler part: dT^{-1}/dt = dT^{-1}/dphi * phi_dot + dT^{-1}/dtheta * theta_dot.
    """
    r = rotation_zyx(eta[3], eta[4], eta[5])
    rt = r.T
    p, q, rr = nu[3], nu[4], nu[5]
    s = np.zeros((3, 3))
    s[0, 1] = -rr
    s[0, 2] = q
    s[1, 0] = rr
    s[1, 2] = -p
    s[2, 0] = -q
    s[2, 1] = p
    out = np.zeros((6, 6))
    out[:3, :3] = -(s @ rt)
    rates = euler_rate_matrix(eta[3], eta[4]) @ nu[3:]
    phid, thd = rates[0], rates[1]
    cphi, sphi = np.cos(eta[3]), np.sin(eta[3])
    cth, sth = np.cos(eta[4]), np.sin(eta[4])
    # dT^{-1}/dphi
    out[4, 4] = -sphi * phid
    out[4, 5] = cth * cphi * phid - sth * sphi * thd
    out[5, 4] = -cphi * phid
    out[5, 5] = -cth * sphi * phid - sth * cphi * thd
    out[3, 5] = -cth * thd
    return out
