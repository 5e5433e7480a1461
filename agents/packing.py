"""An agent's gain row and its state before the first sample, packed by name.

Free of numba: the launcher, the sweep's parent and every reader of a scenario build these rows
without loading the compiler (`import numba` costs ~0.6 s and ~65 MiB). The compiled controller that
reads them is `agents.controllers`.
"""

from __future__ import annotations

import numpy as np

from agents.vectors import GAINS, STATE

#: the law's code in the gain row
LAWS = {"blc": 0, "lc": 1, "lsmc": 2}
#: v^d' from the analytic derivative or from a first-order filter
DVD_MODES = {"analytic": 0, "filtered": 1}


def pack_gains(
    *,
    l_gain: np.ndarray,
    p_gain: np.ndarray,
    k1: np.ndarray,
    k2: np.ndarray,
    law: str,
    shunt_a: float = GAINS.default("shunt_a"),
    shunt_b: float = GAINS.default("shunt_b"),
    shunt_d: float = GAINS.default("shunt_d"),
    sat_width: float = GAINS.default("sat_width"),
    gain_floor: float = GAINS.default("gain_floor"),
    dvd: str = "analytic",
    dvd_tau: float = GAINS.default("dvd_tau"),
    tau_max: float = GAINS.default("tau_max"),
) -> np.ndarray:
    """One agent's gain row (GAIN_SIZE,), `GAINS.pack` with the law and v^d' mode by name. Units
    and defaults: the GAINS table (module docstring)."""
    return GAINS.pack(L=l_gain, P=p_gain, K1=k1, K2=k2, law=LAWS[law], shunt_a=shunt_a, shunt_b=shunt_b,
                      shunt_d=shunt_d, sat_width=sat_width, gain_floor=gain_floor, dvd=DVD_MODES[dvd],
                      dvd_tau=dvd_tau, tau_max=tau_max)


def initial_state(*, theta0: np.ndarray) -> np.ndarray:
    """One agent's state row before its first sample (v_hat is set from the first measurement)."""
    return STATE.pack(theta=theta0)
