"""The true regression parameters theta* of a vessel (the parameterisation of paper eq. 7).

nu_dot = Psi(nu, tau) theta with four entries per degree of freedom k (two velocity products, the
own velocity, the input); `agents.regressor` has Psi and the equations behind theta*. The plant
(`plant.params.VesselParams.theta_star`) and the estimator's analysis both need theta*, so it lives
here, in the foundation: numpy only, no project import (the plant does not import agents).
"""

from __future__ import annotations

import numpy as np

#: indices of the input-gain entries (0-based) in theta: theta[4k+3] = 1/m_kk, Bbar = diag(theta[GAIN_INDEX])
GAIN_INDEX = np.array([3, 7, 11, 15, 19, 23])


def theta_from_model(*, m_diag: np.ndarray, d_diag: np.ndarray) -> np.ndarray:
    """theta* in R^24 from the diagonals of M (kg, kg m^2) and D (linear damping)."""
    m11, m22, m33, m44, m55, m66 = (float(x) for x in m_diag)
    d = np.asarray(d_diag, dtype=float)
    th = np.array(
        [
            -m33 / m11, m22 / m11, -d[0] / m11, 1.0 / m11,
            m33 / m22, -m11 / m22, -d[1] / m22, 1.0 / m22,
            -m22 / m33, m11 / m33, -d[2] / m33, 1.0 / m33,
            -(m33 - m22) / m44, -(m66 - m55) / m44, -d[3] / m44, 1.0 / m44,
            -(m11 - m33) / m55, -(m44 - m66) / m55, -d[4] / m55, 1.0 / m55,
            -(m22 - m11) / m66, -(m55 - m44) / m66, -d[5] / m66, 1.0 / m66,
        ]
    )
    return th
