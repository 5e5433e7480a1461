"""The control laws BLC (37), LC (51), LSMC (52) and the one controller step every agent runs.

`controller_step` advances n agents (n = N in the single-process engine, n = 1 in an agent process)
from explicit state and returns new state: the same compiled code serves both, so they agree bit for
bit. Per agent i at sample k (period h):
  1. estimator (8a)/(8b) over the last sample, Psi from the previous measured nu and applied tau;
  2. consensus error (24) from what agent i has of its neighbours; v^d and v^d' (28);
  3. z = nu - v^d; BLC: shunting filter (35)/(36) on z;
  4. tau = Bbar^{-1} [v^d' - f_hat(nu) - K2 s], s = vartheta (BLC), z (LC), sat(z) (LSMC),
     where Psi(nu, tau) theta = f_hat(nu) + Bbar tau, i.e. f_hat = -(Cbar nu + Dbar nu + Gbar).

State, gains and diagnostics per agent are named packed vectors (`agents.vectors`: STATE, GAINS,
DIAG, one declaration per element with its unit and default); the compiled code indexes them by
the offsets below (module constants, frozen by numba at compile time). The tables:

{tables}
"""

from __future__ import annotations

import numpy as np
from numba import njit

from agents.consensus import consensus_error, virtual_control
from agents.estimator import estimator_step
from agents.regressor import regressor_rows
from agents.shunting import sat, shunting_step
from agents.vectors import DIAG, GAINS, STATE

__doc__ = (__doc__ or "").replace("{tables}", "\n\n".join(v.table() for v in (GAINS, STATE, DIAG)))

LAWS = {"blc": 0, "lc": 1, "lsmc": 2}
DVD_MODES = {"analytic": 0, "filtered": 1}

# gains: offsets of the entries of GAINS (agents.vectors)
G_L, G_P, G_K1, G_K2 = (GAINS.offset(n) for n in ("L", "P", "K1", "K2"))
G_SHUNT_A, G_SHUNT_B, G_SHUNT_D = (GAINS.offset(n) for n in ("shunt_a", "shunt_b", "shunt_d"))
G_SAT, G_FLOOR, G_LAW = GAINS.offset("sat_width"), GAINS.offset("gain_floor"), GAINS.offset("law")
G_DVD, G_DVD_TAU, G_TAU_MAX = GAINS.offset("dvd"), GAINS.offset("dvd_tau"), GAINS.offset("tau_max")
# state: offsets of the entries of STATE
S_VHAT, S_THETA, S_VARTHETA = STATE.offset("v_hat"), STATE.offset("theta"), STATE.offset("vartheta")
S_PREV_NU, S_PREV_TAU, STARTED = STATE.offset("prev_nu"), STATE.offset("prev_tau"), STATE.offset("started")
S_PREV_VD, S_DVD_FILT = STATE.offset("prev_vd"), STATE.offset("dvd_filt")
# diagnostics: offsets of the entries of DIAG
D_E, D_Z, D_VD = DIAG.offset("e"), DIAG.offset("z"), DIAG.offset("vd")

VHAT = STATE.slice("v_hat")
THETA = STATE.slice("theta")
VARTHETA = STATE.slice("vartheta")
PREV_NU = STATE.slice("prev_nu")
PREV_TAU = STATE.slice("prev_tau")
PREV_VD = STATE.slice("prev_vd")
DVD_FILT = STATE.slice("dvd_filt")
STATE_SIZE = STATE.size
GAIN_SIZE = GAINS.size
#: per-agent diagnostics returned by controller_step: e (6), z (6), v^d (6)
DIAG_SIZE = DIAG.size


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
    l_gain = gains[G_L:G_L + 6]
    p_gain = gains[G_P:G_P + 6]
    k1 = gains[G_K1:G_K1 + 6]
    k2 = gains[G_K2:G_K2 + 6]
    law = int(gains[G_LAW])
    # 1. estimator over the last sample
    if s[STARTED] == 0.0:
        s[S_VHAT:S_VHAT + 6] = nu
    else:
        phi_prev = regressor_rows(s[S_PREV_NU:S_PREV_NU + 6], s[S_PREV_TAU:S_PREV_TAU + 6])
        vh, th = estimator_step(s[S_VHAT:S_VHAT + 6], s[S_THETA:S_THETA + 24], phi_prev, nu, l_gain, p_gain, h,
                                gains[G_FLOOR])
        s[S_VHAT:S_VHAT + 6] = vh
        s[S_THETA:S_THETA + 24] = th
    theta = s[S_THETA:S_THETA + 24]
    # 2. consensus error and virtual control
    e, e_dot = consensus_error(eta, nu, known_eta, known_nu, weights, delta, b_i, ref[0], ref[1])
    vd, vd_dot = virtual_control(eta, nu, e, e_dot, k1, ref[1], ref[2])
    if gains[G_DVD] == 1.0:
        if s[STARTED] == 0.0:
            raw = np.zeros(6)
            s[S_DVD_FILT:S_DVD_FILT + 6] = 0.0
        else:
            raw = (vd - s[S_PREV_VD:S_PREV_VD + 6]) / h
        alpha = h / (gains[G_DVD_TAU] + h)
        s[S_DVD_FILT:S_DVD_FILT + 6] = s[S_DVD_FILT:S_DVD_FILT + 6] + alpha * (raw - s[S_DVD_FILT:S_DVD_FILT + 6])
        s[S_PREV_VD:S_PREV_VD + 6] = vd
        vd_dot = s[S_DVD_FILT:S_DVD_FILT + 6].copy()
    # 3. auxiliary variable and robust term
    z = nu - vd
    if law == 0:
        s[S_VARTHETA:S_VARTHETA + 6] = shunting_step(s[S_VARTHETA:S_VARTHETA + 6], z, gains[G_SHUNT_A],
                                                     gains[G_SHUNT_B], gains[G_SHUNT_D], h)
        rob = s[S_VARTHETA:S_VARTHETA + 6]
    elif law == 1:
        rob = z
    else:
        rob = sat(z, gains[G_SAT])
    # 4. certainty-equivalence control
    phi = regressor_rows(nu, np.zeros(6))
    tau = np.empty(6)
    for k in range(6):
        f_hat = theta[4 * k] * phi[k, 0] + theta[4 * k + 1] * phi[k, 1] + theta[4 * k + 2] * phi[k, 2]
        tau[k] = (vd_dot[k] - f_hat - k2[k] * rob[k]) / theta[4 * k + 3]
        lim = gains[G_TAU_MAX]
        if tau[k] > lim:
            tau[k] = lim
        elif tau[k] < -lim:
            tau[k] = -lim
    s[S_PREV_NU:S_PREV_NU + 6] = nu
    s[S_PREV_TAU:S_PREV_TAU + 6] = tau
    s[STARTED] = 1.0
    diag = np.empty(DIAG_SIZE)
    diag[D_E:D_E + 6] = e
    diag[D_Z:D_Z + 6] = z
    diag[D_VD:D_VD + 6] = vd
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
