"""The regression form of the vessel dynamics: nu_dot = Psi(nu, tau) theta (paper eq. 7).

Psi in R^{6x24} has four columns per degree of freedom k (paper, below eq. 7): two products of
velocities, the own velocity, and the input. Because the rows have disjoint supports, Psi is stored
compactly as `phi` in R^{6x4} with Psi[k, 4k:4k+4] = phi[k]; Psi Psi^T = diag(|phi_k|^2).

theta* for Fossen's diagonal model without restoring term (M, D diagonal, C(nu) nu from
[-S(M11 nu1) nu2; -S(M11 nu1) nu1 - S(M22 nu2) nu2]):
  surge  m11 u' = -m33 w q + m22 v r - d11 u + tau1
  sway   m22 v' =  m33 w p - m11 u r - d22 v + tau2
  heave  m33 w' = -m22 v p + m11 u q - d33 w + tau3
  roll   m44 p' = -(m33-m22) v w - (m66-m55) q r - d44 p + tau4
  pitch  m55 q' = -(m11-m33) u w - (m44-m66) p r - d55 q + tau5
  yaw    m66 r' = -(m22-m11) u v - (m55-m44) p q - d66 r + tau6
The input-gain entries theta[4k+3] = 1/m_kk form Bbar = diag(theta_4, theta_8, ..., theta_24).
theta* and GAIN_INDEX are defined in `fleet.foundation.regression` (shared with the plant), re-exported here.
"""

from __future__ import annotations

import numpy as np
from fleet._numba_cache import njit

# theta* of a vessel and the input-gain indices are the plant's business too (plant.params): they live
# in the neutral fleet.foundation.regression (the plant does not import agents), re-exported here
from fleet.foundation.regression import GAIN_INDEX, theta_from_model  # noqa: F401


@njit(cache=True, inline="always")
def regressor_rows(nu: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """Compact regressor phi in R^{6x4}: Psi[k, 4k:4k+4] = phi[k] (paper's Psi rows)."""
    phi = np.empty((6, 4))
    regressor_rows_into(nu, tau, phi)
    return phi


@njit(cache=True, inline="always")
def regressor_rows_into(nu: np.ndarray, tau: np.ndarray, phi: np.ndarray) -> None:
    """`regressor_rows` written into phi (6, 4): no allocation."""
    u, v, w, p, q, r = nu[0], nu[1], nu[2], nu[3], nu[4], nu[5]
    phi[0, 0] = w * q
    phi[0, 1] = v * r
    phi[1, 0] = w * p
    phi[1, 1] = u * r
    phi[2, 0] = v * p
    phi[2, 1] = u * q
    phi[3, 0] = v * w
    phi[3, 1] = q * r
    phi[4, 0] = u * w
    phi[4, 1] = p * r
    phi[5, 0] = u * v
    phi[5, 1] = p * q
    for k in range(6):
        phi[k, 2] = nu[k]
        phi[k, 3] = tau[k]


def regressor(nu: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """The full Psi(nu, tau) in R^{6x24} (for tests and analysis; the hot path uses the compact rows)."""
    phi = regressor_rows(np.asarray(nu, dtype=float), np.asarray(tau, dtype=float))
    psi = np.zeros((6, 24))
    for k in range(6):
        psi[k, 4 * k : 4 * k + 4] = phi[k]
    return psi
