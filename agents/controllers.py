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

from agents.consensus import consensus_error_into, virtual_control_into
from agents.estimator import estimator_step_into
from agents.regressor import regressor_rows_into
from agents.shunting import sat_into, shunting_step_into
from agents.packing import DVD_MODES, LAWS, initial_state, pack_gains  # noqa: F401  (their old home)
from agents.vectors import DIAG, GAINS, STATE
from fleet._numba_cache import NO_REFCOUNT, njit

__doc__ = (__doc__ or "").replace("{tables}", "\n\n".join(v.table() for v in (GAINS, STATE, DIAG)))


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
# scratch of `agent_step_into` (its caller owns it): the regressor (6 x 4), e', v^d', the robust term
W_PHI, W_EDOT, W_VDDOT, W_ROB = 0, 24, 30, 36
#: floats of scratch `agent_step_into` takes
WORK_SIZE = 42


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
    """Advance ONE agent by one control sample of h seconds (`agent_step_into` on a copy of state).

    state (STATE_SIZE,), gains (GAIN_SIZE,); eta, nu (6,): its own measurement (m, rad, m/s, rad/s);
    known_eta, known_nu (M x 6), weights (M,), delta (M x 6): what it has of M vessels (full rows of
    N, or only its neighbours, in increasing index: the sum skips a_ij = 0 either way, so both give
    the same bits); b_i; ref (3 x 6): eta_i^d, its first and second derivatives.
    Returns (new_state, tau (6,) N / N m, diag (DIAG_SIZE,)).
    """
    s = state.copy()
    tau = np.empty(6)
    diag = np.empty(DIAG_SIZE)
    agent_step_into(s, gains, eta, nu, known_eta, known_nu, weights, delta, b_i, ref, h, tau, diag,
                    np.empty(WORK_SIZE))
    return s, tau, diag


@njit(cache=True, **NO_REFCOUNT)
def agent_step_into(
    s: np.ndarray,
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
    tau: np.ndarray,
    diag: np.ndarray,
    work: np.ndarray,
) -> None:
    """`agent_step` in place: s (STATE_SIZE,) is advanced, tau (6,) and diag (DIAG_SIZE,) are
    written, work (WORK_SIZE,) is scratch; nothing is allocated (the engine's loop calls it per agent
    and sample: each small array numba allocates costs more than the arithmetic around it), and it is
    compiled without reference counting (`fleet._numba_cache.NO_REFCOUNT`).
    The arguments of `agent_step` otherwise; eta and nu must not be views of s."""
    l_gain = gains[G_L:G_L + 6]
    p_gain = gains[G_P:G_P + 6]
    k1 = gains[G_K1:G_K1 + 6]
    k2 = gains[G_K2:G_K2 + 6]
    law = int(gains[G_LAW])
    phi = work[W_PHI:W_PHI + 24].reshape((6, 4))
    # 1. estimator over the last sample
    if s[STARTED] == 0.0:
        for k in range(6):
            s[S_VHAT + k] = nu[k]
    else:
        regressor_rows_into(s[S_PREV_NU:S_PREV_NU + 6], s[S_PREV_TAU:S_PREV_TAU + 6], phi)
        estimator_step_into(s[S_VHAT:S_VHAT + 6], s[S_THETA:S_THETA + 24], phi, nu, l_gain, p_gain, h,
                            gains[G_FLOOR], s[S_VHAT:S_VHAT + 6], s[S_THETA:S_THETA + 24])
    theta = s[S_THETA:S_THETA + 24]
    # 2. consensus error and virtual control
    e = diag[D_E:D_E + 6]
    e_dot = work[W_EDOT:W_EDOT + 6]
    consensus_error_into(eta, nu, known_eta, known_nu, weights, delta, b_i, ref[0], ref[1], e, e_dot)
    vd = diag[D_VD:D_VD + 6]
    vd_dot = work[W_VDDOT:W_VDDOT + 6]
    virtual_control_into(eta, nu, e, e_dot, k1, ref[1], ref[2], vd, vd_dot)
    if gains[G_DVD] == 1.0:
        alpha = h / (gains[G_DVD_TAU] + h)
        first = s[STARTED] == 0.0
        for k in range(6):
            if first:
                raw = 0.0
                s[S_DVD_FILT + k] = 0.0
            else:
                raw = (vd[k] - s[S_PREV_VD + k]) / h
            f = s[S_DVD_FILT + k] + alpha * (raw - s[S_DVD_FILT + k])
            s[S_DVD_FILT + k] = f
            s[S_PREV_VD + k] = vd[k]
            vd_dot[k] = f
    # 3. auxiliary variable and robust term
    z = diag[D_Z:D_Z + 6]
    for k in range(6):
        z[k] = nu[k] - vd[k]
    if law == 0:
        shunting_step_into(s[S_VARTHETA:S_VARTHETA + 6], z, gains[G_SHUNT_A], gains[G_SHUNT_B], gains[G_SHUNT_D], h,
                           s[S_VARTHETA:S_VARTHETA + 6])
        rob = s[S_VARTHETA:S_VARTHETA + 6]
    elif law == 1:
        rob = z
    else:
        rob = work[W_ROB:W_ROB + 6]
        sat_into(z, gains[G_SAT], rob)
    # 4. certainty-equivalence control, phi = regressor_rows(nu, 0) (its input column is not used)
    regressor_rows_into(nu, nu, phi)
    lim = gains[G_TAU_MAX]
    for k in range(6):
        f_hat = theta[4 * k] * phi[k, 0] + theta[4 * k + 1] * phi[k, 1] + theta[4 * k + 2] * phi[k, 2]
        tau[k] = (vd_dot[k] - f_hat - k2[k] * rob[k]) / theta[4 * k + 3]
        if tau[k] > lim:
            tau[k] = lim
        elif tau[k] < -lim:
            tau[k] = -lim
    for k in range(6):
        s[S_PREV_NU + k] = nu[k]
        s[S_PREV_TAU + k] = tau[k]
    s[STARTED] = 1.0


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
    new_state = state.copy()
    tau = np.empty((n, 6))
    diag = np.empty((n, DIAG_SIZE))
    work = np.empty(WORK_SIZE)
    for i in range(n):
        agent_step_into(new_state[i], gains[i], eta[i], nu[i], known_eta[i], known_nu[i], weights[i], delta[i], b[i],
                        ref[i], h, tau[i], diag[i], work)
    return new_state, tau, diag
