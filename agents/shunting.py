"""Shunting neurodynamics (paper eqs. 34-36), vector form per vessel.

  vartheta' = -(a + |z|) vartheta + g(z),   g(z) = b z (z >= 0), d z (z < 0)
The state stays in [-d, b]. The step is semi-implicit (the decay implicit, the input explicit):
  vartheta <- (vartheta + h g(z)) / (1 + h (a + |z|)),
which keeps [-d, b] invariant for every h > 0.
"""

from __future__ import annotations

import numpy as np
from fleet._numba_cache import njit


@njit(cache=True, inline="always")
def shunting_step(vartheta: np.ndarray, z: np.ndarray, a: float, b: float, d: float, h: float) -> np.ndarray:
    """One semi-implicit step of h seconds; a, b, d > 0 are the shunting constants."""
    out = np.empty_like(vartheta)
    shunting_step_into(vartheta, z, a, b, d, h, out)
    return out


@njit(cache=True, inline="always")
def shunting_step_into(vartheta: np.ndarray, z: np.ndarray, a: float, b: float, d: float, h: float,
                       out: np.ndarray) -> None:
    """`shunting_step` written into out (which may be vartheta itself): no allocation."""
    for k in range(vartheta.shape[0]):
        zk = z[k]
        g = b * zk if zk >= 0.0 else d * zk
        out[k] = (vartheta[k] + h * g) / (1.0 + h * (a + abs(zk)))


@njit(cache=True, inline="always")
def sat(z: np.ndarray, width: float) -> np.ndarray:
    """sat(z / width) clipped to [-1, 1] (width: boundary-layer width, same unit as z)."""
    out = np.empty_like(z)
    sat_into(z, width, out)
    return out


@njit(cache=True, inline="always")
def sat_into(z: np.ndarray, width: float, out: np.ndarray) -> None:
    """`sat` written into out (which may be z itself): no allocation."""
    for k in range(z.shape[0]):
        s = z[k] / width
        out[k] = 1.0 if s > 1.0 else (-1.0 if s < -1.0 else s)
