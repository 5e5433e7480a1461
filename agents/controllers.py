"""The control laws BLC (37), LC (51), LSMC (52) and the one controller step every agent runs.

`controller_step` advances n agents (n = N in the single-process engine, n = 1 in an agent process)
from explicit state and returns new state: the same compiled code serves both, so they agree bit for
bit. Per agent i at sample k (period h):
  1. estimator (8a)/(8b) over the last sample, Psi from the previous measured nu and applied tau;
  2. consensus error (24) from what agent i has of its neighbours; v^d and v^d' (28);
  3. z = nu - v^d; BLC: shunting filter (35)/(36) on z;
  4. tau = Bbar^{-1} [v^d' - f_hat(nu) - K2 s], s = vartheta (BLC), z (LC), sat(z) (LSMC),
     where Psi(nu, tau) theta = f_hat(nu) + Bbar tau, i.e. f_hat = -(Cbar nu + Dbar nu + Gbar).

State per agent (STATE_SIZE floats): see the *_SLICE constants. Gains per agent (GAIN_SIZE floats):
[L (6), P (6), K1 (6), K2 (6), a, b, d, sat width, gain floor, law, dvd mode, dvd filter tau (s),
tau_max (the vessel's own actuator limit, N / N m: the command is clipped to it, so the estimator's
regressor uses the input the plant really applies)].
"""

from __future__ import annotations

import numpy as np
from numba import njit

from agents.consensus import consensus_error, virtual_control
from agents.estimator import estimator_step
from agents.regressor import regressor_rows
from agents.shunting import sat, shunting_step

LAWS = {"blc": 0, "lc": 1, "lsmc": 2}
DVD_MODES = {"analytic": 0, "filtered": 1}

VHAT = slice(0, 6)
THETA = slice(6, 30)
VARTHETA = slice(30, 36)
PREV_NU = slice(36, 42)
PREV_TAU = slice(42, 48)
STARTED = 48
PREV_VD = slice(49, 55)
DVD_FILT = slice(55, 61)
STATE_SIZE = 61
GAIN_SIZE = 33
#: per-agent diagnostics returned by controller_step: e (6), z (6), v^d (6)
DIAG_SIZE = 18


def pack_gains(
    *,
    l_gain: np.ndarray,
    p_gain: np.ndarray,
    k1: np.ndarray,
    k2: np.ndarray,
    law: str,
    shunt_a: float = 10.0,
    shunt_b: float = 50.0,
    shunt_d: float = 50.0,
    sat_width: float = 1.0,
    gain_floor: float = 0.002,
    dvd: str = "analytic",
    dvd_tau: float = 0.01,
    tau_max: float = float("inf"),
) -> np.ndarray:
    """One agent's gain row (GAIN_SIZE,). Units: L (1/s), P (-), K1 (1/s), K2 (1/s^2 or per unit of s),
    shunting a (1/s), b and d (bounds), sat width (m/s), floor (1/kg), dvd_tau (s)."""
    g = np.zeros(GAIN_SIZE)
    g[0:6] = l_gain
    g[6:12] = p_gain
    g[12:18] = k1
    g[18:24] = k2
    g[24], g[25], g[26] = shunt_a, shunt_b, shunt_d
    g[27] = sat_width
    g[28] = gain_floor
    g[29] = LAWS[law]
    g[30] = DVD_MODES[dvd]
    g[31] = dvd_tau
    g[32] = tau_max
    return g


def initial_state(*, theta0: np.ndarray) -> np.ndarray:
    """One agent's state row before its first sample (v_hat is set from the first measurement)."""
    s = np.zeros(STATE_SIZE)
    s[THETA] = theta0
    return s


@njit(cache=True)
def agent_step(
    state: np.ndarray,
    gains: np.ndarray,
    eta: np.ndarray,
    nu: np.ndarray,
    known_eta: np.ndarray,
    known_nu: np.ndarray,
    weights: np.ndarray,
    delta: np.ndarray,
    b_i: float,
    ref: np.ndarray,
    h: float,
) -> tuple:
    """Advance ONE agent by one control sample of h seconds (what `controller_step` runs per agent).

    state (STATE_SIZE,), gains (GAIN_SIZE,); eta, nu (6,): its own measurement (m, rad, m/s, rad/s);
    known_eta, known_nu (M x 6), weights (M,), delta (M x 6): what it has of M vessels (full rows of
    N, or only its neighbours, in increasing index: the sum skips a_ij = 0 either way, so both give
    the same bits); b_i; ref (3 x 6): eta_i^d, its first and second derivatives.
    Returns (new_state, tau (6,) N / N m, diag (DIAG_SIZE,)).
    """
    s = state.copy()
    l_gain = gains[0:6]
    p_gain = gains[6:12]
    k1 = gains[12:18]
    k2 = gains[18:24]
    law = int(gains[29])
    # 1. estimator over the last sample
    if s[STARTED] == 0.0:
        s[0:6] = nu
    else:
        phi_prev = regressor_rows(s[36:42], s[42:48])
        vh, th = estimator_step(s[0:6], s[6:30], phi_prev, nu, l_gain, p_gain, h, gains[28])
        s[0:6] = vh
        s[6:30] = th
    theta = s[6:30]
    # 2. consensus error and virtual control
    e, e_dot = consensus_error(eta, nu, known_eta, known_nu, weights, delta, b_i, ref[0], ref[1])
    vd, vd_dot = virtual_control(eta, nu, e, e_dot, k1, ref[1], ref[2])
    if gains[30] == 1.0:
        if s[STARTED] == 0.0:
            raw = np.zeros(6)
            s[55:61] = 0.0
        else:
            raw = (vd - s[49:55]) / h
        alpha = h / (gains[31] + h)
        s[55:61] = s[55:61] + alpha * (raw - s[55:61])
        s[49:55] = vd
        vd_dot = s[55:61].copy()
    # 3. auxiliary variable and robust term
    z = nu - vd
    if law == 0:
        s[30:36] = shunting_step(s[30:36], z, gains[24], gains[25], gains[26], h)
        rob = s[30:36]
    elif law == 1:
        rob = z
    else:
        rob = sat(z, gains[27])
    # 4. certainty-equivalence control
    phi = regressor_rows(nu, np.zeros(6))
    tau = np.empty(6)
    for k in range(6):
        f_hat = theta[4 * k] * phi[k, 0] + theta[4 * k + 1] * phi[k, 1] + theta[4 * k + 2] * phi[k, 2]
        tau[k] = (vd_dot[k] - f_hat - k2[k] * rob[k]) / theta[4 * k + 3]
        lim = gains[32]
        if tau[k] > lim:
            tau[k] = lim
        elif tau[k] < -lim:
            tau[k] = -lim
    s[36:42] = nu
    s[42:48] = tau
    s[STARTED] = 1.0
    diag = np.empty(18)
    diag[0:6] = e
    diag[6:12] = z
    diag[12:18] = vd
    return s, tau, diag


@njit(cache=True)
def controller_step(
    state: np.ndarray,
    gains: np.ndarray,
    eta: np.ndarray,
    nu: np.ndarray,
    known_eta: np.ndarray,
    known_nu: np.ndarray,
    weights: np.ndarray,
    delta: np.ndarray,
    b: np.ndarray,
    ref: np.ndarray,
    h: float,
) -> tuple:
    """Advance n agents by one control sample of h seconds.

    state (n x STATE_SIZE), gains (n x GAIN_SIZE); eta, nu (n x 6): each agent's own measurement;
    known_eta, known_nu (n x N x 6): agent i's latest value for every vessel j; weights (n x N): the
    a_ij agent i uses now (0 = not a neighbour / dropped); delta (n x N x 6): Delta_ij; b (n,);
    ref (n x 3 x 6): eta_i^d, eta_i^d', eta_i^d'' for agent i.
    Returns (new_state, tau (n x 6) in N / N m, diag (n x DIAG_SIZE): e, z, v^d).
    """
    n = state.shape[0]
    new_state = np.empty_like(state)
    tau = np.empty((n, 6))
    diag = np.empty((n, DIAG_SIZE))
    for i in range(n):
        s, t_i, d_i = agent_step(
            state[i], gains[i], eta[i], nu[i], known_eta[i], known_nu[i], weights[i], delta[i], b[i], ref[i], h
        )
        new_state[i] = s
        tau[i] = t_i
        diag[i] = d_i
    return new_state, tau, diag
