"""The compiled evaluator of a packed reference trajectory (`fleet.foundation.reference.pack`).

Returns or writes (3 x 6): rows eta^d(t), eta^d'(t), eta^d''(t) (m, rad and their rates), t in s. Used
inside the engine's and the nodes' compiled samples; `reference.evaluate` calls it from Python.
"""

from __future__ import annotations

import math

import numpy as np
from fleet._numba_cache import njit


@njit(cache=True)
def reference_eval(p: np.ndarray, t: float) -> np.ndarray:
    """Compiled evaluator on a packed trajectory `p` (see `pack`); returns (3 x 6)."""
    out = np.empty((3, 6))
    reference_eval_into(p, t, out)
    return out


@njit(cache=True)
def reference_eval_into(p: np.ndarray, t: float, out: np.ndarray) -> None:
    """`reference_eval` written into out (3 x 6): no allocation."""
    out[:] = 0.0
    k = int(p[0])
    o0, o1, o2 = p[1], p[2], p[3]
    if k == 0:  # paper
        ex = math.exp(-t)
        out[0, 0] = 30.0 - 30.0 * ex + o0
        out[0, 1] = 5.0 * t + o1
        out[0, 2] = 2.0 * t + o2
        out[1, 0] = 30.0 * ex
        out[1, 1] = 5.0
        out[1, 2] = 2.0
        out[2, 0] = -30.0 * ex
    elif k == 1:  # line
        for a in range(3):
            out[0, a] = p[1 + a] + p[4 + a] * t
            out[1, a] = p[4 + a]
    elif k == 2 or k == 3:  # circle, helix
        r, w = p[7], p[8]
        climb = p[9] if k == 3 else 0.0
        c, s = math.cos(w * t), math.sin(w * t)
        out[0, 0] = o0 + r * c
        out[0, 1] = o1 + r * s
        out[0, 2] = o2 + climb * t
        out[1, 0] = -r * w * s
        out[1, 1] = r * w * c
        out[1, 2] = climb
        out[2, 0] = -r * w * w * c
        out[2, 1] = -r * w * w * s
    else:  # lawnmower
        r, w, cc, sp, climb = p[7], p[8], p[11], p[10], p[9]
        th = w * t
        s, c = math.sin(th), math.cos(th)
        a = math.asin(cc)
        root = math.sqrt(1.0 - cc * cc * s * s)
        out[0, 0] = o0 + sp * (th - s * c) / math.pi
        out[0, 1] = o1 + r * math.asin(cc * s) / a
        out[0, 2] = o2 + climb * t
        out[1, 0] = sp * w * 2.0 * s * s / math.pi
        out[1, 1] = r * w * cc * c / (a * root)
        out[1, 2] = climb
        out[2, 0] = sp * w * w * 4.0 * s * c / math.pi
        out[2, 1] = r * w * w * cc * s * (cc * cc - 1.0) / (a * root * root * root)
    out[0, 3] = p[12]
    out[0, 4] = p[13]
    out[0, 5] = p[14]
