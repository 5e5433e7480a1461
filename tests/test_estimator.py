"""Parameter estimator (agents.estimator, paper eqs. 8a/8b and 10): the backward-Euler step, the gain
projection, and V1 along closed-loop paper runs."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agents.estimator import estimator_step, lyapunov_v1

EPS = np.finfo(float).eps
TINY = np.finfo(float).smallest_subnormal  # below the normal range rounding is absolute: ~TINY per operation
FLOOR_OFF = -1e300  # a floor no entry reaches: the projection is inactive


def _psi_theta(nu: np.ndarray, tau: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """Psi(nu, tau) theta written out from the paper's rows (below eq. 7), vectorised: (..., 6)."""
    u, v, w, p, q, r = (nu[..., k] for k in range(6))
    prods = np.stack(
        [np.stack(x, axis=-1) for x in ((w * q, v * r), (w * p, u * r), (v * p, u * q), (v * w, q * r), (u * w, p * r), (u * v, p * q))],
        axis=-2,
    )  # (..., 6, 2)
    th = theta.reshape(theta.shape[:-1] + (6, 4))
    return prods[..., 0] * th[..., 0] + prods[..., 1] * th[..., 1] + nu * th[..., 2] + tau * th[..., 3]


def _phi(nu: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """Compact regressor (6 x 4) from the paper's rows."""
    u, v, w, p, q, r = nu
    return np.array([[w * q, v * r, u, tau[0]], [w * p, u * r, v, tau[1]], [v * p, u * q, w, tau[2]],
                     [v * w, q * r, p, tau[3]], [u * w, p * r, q, tau[4]], [u * v, p * q, r, tau[5]]])


finite = dict(allow_nan=False, allow_infinity=False)


@st.composite
def estimator_inputs(draw):
    def vec(n, lo, hi):
        return np.array([draw(st.floats(lo, hi, **finite)) for _ in range(n)])

    nu_prev = vec(6, -3, 3)
    tau_prev = vec(6, -1e5, 1e5)
    return dict(
        v_hat=vec(6, -3, 3), theta=vec(24, -2, 2), nu_prev=nu_prev, tau_prev=tau_prev, v=vec(6, -3, 3),
        l_gain=vec(6, 0.1, 1000), p_gain=vec(6, 1e-3, 10), h=draw(st.floats(1e-4, 0.05, **finite)),
        theta_star=vec(24, -2, 2),
    )


@settings(max_examples=300, deadline=None)
@given(x=estimator_inputs())
def test_step_is_backward_euler_with_frozen_regressor(x):
    """The returned (v_hat+, theta+) solve the implicit equations exactly (to rounding):
    v_hat+ - v_hat = h (Psi theta+ - L (v_hat+ - v)),  theta+ - theta = -h Psi^T P (v_hat+ - v)."""
    phi = _phi(x["nu_prev"], x["tau_prev"])
    vh, th = estimator_step(x["v_hat"], x["theta"], phi, x["v"], x["l_gain"], x["p_gain"], x["h"], FLOOR_OFF)
    y = vh - x["v"]
    psi_th_new = _psi_theta(x["nu_prev"], x["tau_prev"], th)
    lhs_v = vh - x["v_hat"]
    rhs_v = x["h"] * (psi_th_new - x["l_gain"] * y)
    # rounding: the sizes of the numbers summed; y = v_hat+ - v is reconstructed here to within
    # dy = 2 eps (|v| + |v_hat+|), which enters through h L and h P Psi^T
    th_old, th_new = x["theta"].reshape(6, 4), th.reshape(6, 4)
    dy = 2 * EPS * (np.abs(x["v"]) + np.abs(vh))
    scale_v = (np.abs(x["v_hat"]) + np.abs(vh) + np.abs(x["v"]) + x["h"] * x["l_gain"] * np.abs(y)
               + x["h"] * (np.abs(phi * th_old).sum(axis=1) + np.abs(phi * th_new).sum(axis=1)))
    assert np.all(np.abs(lhs_v - rhs_v) <= 64 * EPS * scale_v + x["h"] * x["l_gain"] * dy + 64 * TINY)
    grad = (phi * (x["p_gain"] * y)[:, None]).reshape(24)
    tol = 8 * EPS * (np.abs(th) + np.abs(x["theta"]) + x["h"] * np.abs(grad)) + x["h"] * (np.abs(phi) * (x["p_gain"] * dy)[:, None]).reshape(24) + 8 * TINY
    assert np.all(np.abs((th - x["theta"]) + x["h"] * grad) <= tol)

@settings(max_examples=300, deadline=None)
@given(x=estimator_inputs())
def test_one_step_lyapunov_identity(x):
    """Discrete version of eq. (11): with vt = v_hat - v, tt = theta - theta*, r = (v - v_prev) - h Psi theta*,
    V1+ - V1 = -h vt+^T P L vt+ - 1/2 |dvt|_P^2 - 1/2 |dtt|^2 - vt+^T P r   (no projection)."""
    phi = _phi(x["nu_prev"], x["tau_prev"])
    p, l, h, ts = x["p_gain"], x["l_gain"], x["h"], x["theta_star"]
    vh, th = estimator_step(x["v_hat"], x["theta"], phi, x["v"], l, p, h, FLOOR_OFF)
    vt0, vt1 = x["v_hat"] - x["nu_prev"], vh - x["v"]
    tt0, tt1 = x["theta"] - ts, th - ts
    r = (x["v"] - x["nu_prev"]) - h * _psi_theta(x["nu_prev"], x["tau_prev"], ts)
    terms = np.array([
        -h * np.sum(vt1 * p * l * vt1),
        -0.5 * np.sum(p * (vt1 - vt0) ** 2),
        -0.5 * np.sum((tt1 - tt0) ** 2),
        -np.sum(vt1 * p * r),
    ])
    dv1 = lyapunov_v1(vt1, tt1, p) - lyapunov_v1(vt0, tt0, p)
    big = np.abs(terms).sum() + lyapunov_v1(vt1, tt1, p) + lyapunov_v1(vt0, tt0, p)
    assert abs(dv1 - terms.sum()) <= 1e-11 * big


def test_lyapunov_v1_definition():
    vt = np.array([1.0, -2.0, 0.5, 0.0, 3.0, -1.0])
    tt = np.arange(24.0) / 10
    p = np.array([0.1, 0.2, 0.3, 0.4, 0.5, 0.6])
    assert lyapunov_v1(vt, tt, p) == pytest.approx(0.5 * vt @ np.diag(p) @ vt + 0.5 * tt @ tt, rel=1e-15)


@settings(max_examples=200, deadline=None)
@given(x=estimator_inputs(), floor=st.floats(1e-3, 0.5, **finite))
def test_projection_keeps_gains_above_floor_and_never_moves_away_from_theta_star(x, floor):
    """Projection onto {theta[4k+3] >= floor} (convex) is non-expansive towards any point inside it."""
    phi = _phi(x["nu_prev"], x["tau_prev"])
    ts = x["theta_star"].copy()
    ts[3::4] = np.abs(ts[3::4]) + floor  # theta* inside the set
    args = (x["v_hat"], x["theta"], phi, x["v"], x["l_gain"], x["p_gain"], x["h"])
    vh_free, th_free = estimator_step(*args, FLOOR_OFF)
    vh, th = estimator_step(*args, floor)
    assert np.all(th[3::4] >= floor)
    np.testing.assert_array_equal(vh, vh_free)  # the observer update is not affected
    np.testing.assert_array_equal(th, np.where(np.arange(24) % 4 == 3, np.maximum(th_free, floor), th_free))
    assert np.linalg.norm(th - ts) <= np.linalg.norm(th_free - ts)


# --- along closed-loop runs ------------------------------------------------------------------------


@pytest.mark.parametrize("controller", ["blc", "lc", "lsmc"])
def test_v1_does_not_grow_along_the_paper_run(paper_run, controller):
    """V1 (eq. 10) along the paper's nominal run (no noise, no disturbance), per vessel.

    Derivation. The engine's estimator step k is backward Euler in (v_hat, theta) with Psi_{k-1} =
    Psi(nu_{k-1}, tau_{k-1}) frozen over the sample and v_k the current measurement (= true v here):
        v_hat_k - v_hat_{k-1} = h (Psi_{k-1} theta'_k - L vt_k),  theta'_k - theta_{k-1} = -h Psi_{k-1}^T P vt_k,
    theta_k = proj(theta'_k). With vt = v_hat - v, tt = theta - theta* and the one-step residual of the
    frozen-regressor model along the true trajectory r_k = (v_k - v_{k-1}) - h Psi_{k-1} theta*:
        vt_k - vt_{k-1} = h Psi_{k-1} tt'_k - h L vt_k - r_k,   tt'_k - tt_{k-1} = -h Psi_{k-1}^T P vt_k.
    Using a^2/2 - b^2/2 = a (a - b) - (a - b)^2/2 for both parts of V1, the cross terms
    h vt^T P Psi tt' cancel exactly (as in eq. 11) and
        V1(vt_k, tt'_k) - V1_{k-1} = -h vt_k^T P L vt_k - |vt_k - vt_{k-1}|_P^2/2 - |tt'_k - tt_{k-1}|^2/2 - vt_k^T P r_k.
    The projection onto the convex set {gains >= floor}, which contains theta*, cannot increase
    |tt|, so V1_k <= V1(vt_k, tt'_k). Hence, per step and vessel,
        V1_k <= V1_{k-1} + |vt_k^T P r_k| + 1e-12 (1 + V1_{k-1})   (the last term: rounding),
    and summed, V1(t) <= V1(0) + sum of those bounds. r_k is computed here from the recorded true nu
    and the applied tau; theta* from run.theta_star (never given to the agents).
    """
    run, res = paper_run(controller)
    assert not res.diverged
    assert run.case == "nominal" and not np.any(run.sigma) and not np.any(run.dist[:18]) and not np.any(run.current)
    assert np.all(np.isinf(run.plant.tau_max))  # applied tau = commanded tau
    h = run.h
    p_gain = run.gains[:, 6:12]
    ts = run.theta_star
    k_n, n = res.t.shape[0], run.n
    vt = res.v_hat - res.nu
    tt = res.theta - ts[None]
    v1 = np.array([[lyapunov_v1(vt[k, i], tt[k, i], p_gain[i]) for i in range(n)] for k in range(k_n)])
    # independent numpy evaluation of eq. (10)
    np.testing.assert_allclose(v1, 0.5 * np.sum(p_gain * vt * vt, axis=2) + 0.5 * np.sum(tt * tt, axis=2), rtol=1e-14)
    # the estimator starts from the first measurement with the scenario's theta0
    np.testing.assert_array_equal(res.v_hat[0], res.nu[0])
    r = (res.nu[1:] - res.nu[:-1]) - h * _psi_theta(res.nu[:-1], res.tau[:-1], np.broadcast_to(ts, res.nu[:-1].shape[:-1] + (24,)))
    bound = np.abs(np.sum(vt[1:] * p_gain * r, axis=2)) + 1e-12 * (1.0 + v1[:-1])
    excess = v1[1:] - v1[:-1] - bound
    assert np.all(excess <= 0.0), f"V1 grew beyond the discretisation bound at step {np.unravel_index(excess.argmax(), excess.shape)}: {excess.max():.3g}"
    cumulative = v1[0] + np.cumsum(bound, axis=0)
    assert np.all(v1[1:] <= cumulative)
    # the bound is small: the frozen-regressor residual is O(h^2) per step
    assert np.all(bound.sum(axis=0) < 1e-3 * v1[0])


@pytest.mark.parametrize("controller", ["blc", "lc", "lsmc"])
def test_projection_holds_at_every_step(paper_run, paper_scenario, controller):
    run, res = paper_run(controller)
    floor = paper_scenario.file.estimator.gain_floor
    assert floor == run.gains[0, 28]
    assert np.all(res.theta[:, :, 3::4] >= floor)


@pytest.mark.parametrize("case", ["nominal", "disturbance", "noise"])
def test_blc_shunting_state_stays_in_bounds(paper_run, paper_scenario, case):
    run, res = paper_run("blc", case)
    c = paper_scenario.file.controller["blc"]
    assert np.all(np.isfinite(res.vartheta))
    assert np.all(res.vartheta >= -c.d) and np.all(res.vartheta <= c.b)
    assert np.abs(res.vartheta).max() > 0.0  # the filter is really driven
    assert np.all(res.theta[:, :, 3::4] >= paper_scenario.file.estimator.gain_floor)


def test_estimator_regressor_uses_the_applied_input_under_saturation(paper_text):
    from agents.regressor import regressor_rows
    from fleet.run.engine import simulate
    from fleet.run.scenario import configure, parse_scenario
    from plant.integrate import saturate

    tau_max = 3000.0
    sc = parse_scenario(paper_text.replace("mass = 25.0", f"mass = 25.0\ntau_max = {tau_max}", 1), source="sat.toml")
    run = configure(sc, controller="lc", t_end=0.2)
    res = simulate(run, record_theta=True)
    g = run.gains[0]
    # the agent clips its command to its own actuator limit, so what it records is what the plant applies
    assert np.abs(res.tau).max() <= tau_max
    ks = [k for k in range(1, res.steps) if np.isclose(np.abs(res.tau[k - 1]).max(), tau_max)]
    assert ks, "the input never saturates: the test would be vacuous"
    for k in ks[:20]:
        applied = saturate(res.tau[k - 1], np.full(run.n, tau_max))
        np.testing.assert_array_equal(applied, res.tau[k - 1])
        for i in range(run.n):
            phi = regressor_rows(res.nu[k - 1, i], applied[i])
            vh, th = estimator_step(res.v_hat[k - 1, i], res.theta[k - 1, i], phi, res.nu[k, i], g[0:6], g[6:12], run.h, g[28])
            np.testing.assert_allclose(th, res.theta[k, i], rtol=1e-12, atol=1e-15)
