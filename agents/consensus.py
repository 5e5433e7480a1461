"""Consensus formation error (paper eq. 24), its derivative, and the virtual control (28).

Agent i knows its own (measured) eta_i, nu_i and, for each neighbour j, the last received eta_j, nu_j.
  e_i     = sum_j a_ij (eta_i - eta_j - Delta_ij) + b_i (eta_i - eta_i^d)
  e_i'    = sum_j a_ij (J_i nu_i - J_j nu_j) + b_i (J_i nu_i - eta_i^d')     (analytic, from velocities)
  v_i^d   = J_i^{-1} (-K1 e_i + eta_i^d')
  v_i^d'  = (J_i^{-1})' (-K1 e_i + eta_i^d') + J_i^{-1} (-K1 e_i' + eta_i^d'')
"""

from __future__ import annotations

import numpy as np
from numba import njit

from fleet.kinematics import eta_dot, jacobian_inv, jacobian_inv_dot


@njit(cache=True)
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
    """(e_i, e_i_dot) from what agent i has: known_eta/known_nu (N x 6), weights a_ij (N), delta (N x 6)."""
    e = b_i * (eta_i - eta_d)
    ed_i = eta_dot(eta_i, nu_i)
    e_dot = b_i * (ed_i - eta_d_dot)
    for j in range(weights.shape[0]):
        w = weights[j]
        if w != 0.0:
            e = e + w * (eta_i - known_eta[j] - delta[j])
            e_dot = e_dot + w * (ed_i - eta_dot(known_eta[j], known_nu[j]))
    return e, e_dot


@njit(cache=True)
def virtual_control(
    eta_i: np.ndarray,
    nu_i: np.ndarray,
    e: np.ndarray,
    e_dot: np.ndarray,
    k1: np.ndarray,
    eta_d_dot: np.ndarray,
    eta_d_ddot: np.ndarray,
) -> tuple:
    """(v^d, v^d') of eq. (28) with the analytic derivative."""
    jinv = jacobian_inv(eta_i)
    arg = -k1 * e + eta_d_dot
    vd = jinv @ arg
    vd_dot = jacobian_inv_dot(eta_i, nu_i) @ arg + jinv @ (-k1 * e_dot + eta_d_ddot)
    return vd, vd_dot
