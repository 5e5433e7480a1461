"""Shunting neurodynamics (agents.shunting, eqs. 34-36), the consensus error and virtual control
(agents.consensus, eqs. 24, 28) and the control laws (agents.controllers, eq. 37 / LC / LSMC)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agents.controllers import LAWS, STARTED, STATE_SIZE, controller_step, initial_state, pack_gains
from agents.shunting import sat, shunting_step
from fleet.foundation.formation import consensus_error_true
from fleet.foundation.kinematics import jacobian
from fleet.foundation.reference import Trajectory, evaluate

EPS = np.finfo(float).eps
finite = dict(allow_nan=False, allow_infinity=False)
pos = st.floats(1e-3, 1e3, **finite)


# --- shunting --------------------------------------------------------------------------------------


@st.composite
def shunting_case(draw):
    a, b, d = draw(pos), draw(pos), draw(pos)
    theta0 = np.array([draw(st.floats(-d, b, **finite)) for _ in range(6)])
    z = np.array([draw(st.floats(-1e6, 1e6, **finite)) for _ in range(6)])
    h = draw(st.floats(1e-9, 1e6, **finite))
    return a, b, d, theta0, z, h


@settings(max_examples=500, deadline=None)
@given(case=shunting_case())
def test_shunting_step_keeps_state_in_bounds_for_every_h(case):
    """[-d, b] is invariant for any h > 0 and any z (exact arithmetic; a few ulps allowed for rounding).

    z >= 0: (th + h b z) / (1 + h a + h z) <= b  <=>  th <= b (1 + h a); >= -d since th >= -d.
    z < 0 is symmetric with d."""
    a, b, d, theta0, z, h = case
    out = shunting_step(theta0, z, a, b, d, h)
    assert np.all(np.isfinite(out))
    assert np.all(out <= b * (1 + 4 * EPS)) and np.all(out >= -d * (1 + 4 * EPS))


@settings(max_examples=200, deadline=None)
@given(case=shunting_case(), steps=st.integers(1, 2000))
def test_shunting_stays_in_bounds_over_many_steps(case, steps):
    a, b, d, theta, z, h = case
    h = min(h, 1.0)
    rng = np.random.default_rng(steps)
    for _ in range(steps // 10 + 1):
        theta = shunting_step(theta, z * rng.uniform(-2, 2, 6), a, b, d, h)
        assert np.all(theta <= b * (1 + 4 * EPS)) and np.all(theta >= -d * (1 + 4 * EPS))


@pytest.mark.parametrize("zval", [0.0, 0.3, 2.0, 40.0, -0.5, -7.0])
def test_shunting_converges_to_analytic_equilibrium(zval):
    """Constant z: fixed point (a + |z|) th = g(z), th* = b z / (a + z) for z >= 0 (d z / (a + |z|) below);
    the error contracts by exactly 1 / (1 + h (a + |z|)) per step."""
    a, b, d, h = 10.0, 50.0, 30.0, 1e-3
    z = np.full(6, zval)
    th_star = (b if zval >= 0 else d) * zval / (a + abs(zval))
    theta = np.linspace(-d, b, 6)
    theta0 = theta.copy()
    n = 3000
    for _ in range(n):
        theta = shunting_step(theta, z, a, b, d, h)
    factor = (1.0 / (1.0 + h * (a + abs(zval)))) ** n
    expected = th_star + (theta0 - th_star) * factor
    np.testing.assert_allclose(theta, expected, rtol=0, atol=1e-11 * (b + d))
    for _ in range(20000):
        theta = shunting_step(theta, z, a, b, d, h)
    np.testing.assert_allclose(theta, th_star, rtol=0, atol=1e-10 * (b + d))


def test_shunting_zero_input_decays_with_rate_a():
    theta = np.array([5.0, -3.0, 0.0, 1.0, -1.0, 2.0])
    out = shunting_step(theta, np.zeros(6), 10.0, 50.0, 50.0, 0.01)
    np.testing.assert_allclose(out, theta / 1.1, rtol=1e-15)


def test_sat_is_clip_of_scaled_input():
    z = np.array([-5.0, -0.5, 0.0, 0.25, 0.5, 3.0])
    np.testing.assert_array_equal(sat(z, 0.5), np.clip(z / 0.5, -1.0, 1.0))


# --- consensus error, virtual control and the control laws ----------------------------------------


def _setup(seed: int):
    """Four vessels on the paper's path graph, random poses/velocities near the reference."""
    rng = np.random.default_rng(seed)
    n = 4
    adj = np.zeros((n, n))
    for i, j in ((0, 1), (1, 2), (2, 3)):
        adj[i, j] = adj[j, i] = 1.0
    b = np.array([1.0, 0.0, 0.5, 1.0])
    delta = np.zeros((n, n, 6))
    for (i, j), dv in {(0, 1): [0, 10, 0], (1, 2): [-10, 0, 0], (2, 3): [0, -10, 0]}.items():
        delta[i, j, :3] = dv
        delta[j, i, :3] = -np.array(dv)
    eta = np.hstack([rng.normal(size=(n, 3)) * 5, rng.uniform(-0.5, 0.5, size=(n, 3))])
    nu = rng.normal(size=(n, 6)) * 0.5
    return rng, n, adj, b, delta, eta, nu


def _psi_theta_rows(nu, tau, theta):
    u, v, w, p, q, r = nu
    prods = np.array([[w * q, v * r], [w * p, u * r], [v * p, u * q], [v * w, q * r], [u * w, p * r], [u * v, p * q]])
    th = theta.reshape(6, 4)
    return prods[:, 0] * th[:, 0] + prods[:, 1] * th[:, 1] + nu * th[:, 2] + tau * th[:, 3]


def _vd_numpy(eta, nu, adj, b, delta, ref0, ref1, k1):
    """v^d_i = J_i^{-1} (-K1 e_i + eta_i^d') with e from fleet.foundation.formation (numpy), J^{-1} from numpy.linalg."""
    e = consensus_error_true(eta=eta, eta_d=ref0, delta=delta, adjacency=adj, b=b)
    out = np.empty_like(eta)
    for i in range(eta.shape[0]):
        out[i] = np.linalg.solve(jacobian(eta[i]), -k1 * e[i] + ref1[i])
    return out, e


@pytest.mark.parametrize("law", list(LAWS))
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_control_law_is_certainty_equivalence_on_analytic_vd_dot(law, seed):
    """tau solves Psi(nu, tau) theta = v^d' - K2 s (eq. 37 with Bbar, Cbar, Dbar from theta), s = the
    shunting state (BLC), z (LC), sat(z) (LSMC); and v^d' equals the time derivative of
    v^d = J^{-1}(-K1 e + eta^d') along the motion of every vessel (central difference, step 1e-6)."""
    rng, n, adj, b, delta, eta, nu = _setup(seed)
    traj = Trajectory(kind="paper")
    t0, h = 0.37, 1e-3
    k1 = np.array([15, 15, 15, 5, 5, 5.0])
    k2 = np.array([1, 2, 3, 0.5, 0.4, 0.3])
    gains = np.repeat(pack_gains(l_gain=np.full(6, 100.0), p_gain=np.full(6, 0.1), k1=k1, k2=k2, law=law,
                                 shunt_a=10.0, shunt_b=50.0, shunt_d=40.0, sat_width=0.7)[None], n, axis=0)
    theta = rng.normal(size=(n, 24)) * 0.3
    theta[:, 3::4] = rng.uniform(0.01, 0.05, size=(n, 6))
    state = np.stack([initial_state(theta0=theta[i]) for i in range(n)])
    vartheta0 = rng.uniform(-40, 50, size=(n, 6))
    state[:, 30:36] = vartheta0
    assert state.shape == (n, STATE_SIZE) and np.all(state[:, STARTED] == 0.0)  # estimator not run yet
    ref = np.repeat(evaluate(traj, t=t0)[None], n, axis=0)
    known_eta = np.repeat(eta[None], n, axis=0)
    known_nu = np.repeat(nu[None], n, axis=0)
    new_state, tau, diag = controller_step(state, gains, eta, nu, known_eta, known_nu, adj, delta, b, ref, h)

    vd, e = _vd_numpy(eta, nu, adj, b, delta, ref[:, 0], ref[:, 1], k1)
    np.testing.assert_allclose(diag[:, 0:6], e, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(diag[:, 12:18], vd, rtol=1e-12, atol=1e-11)
    z = nu - vd
    np.testing.assert_allclose(diag[:, 6:12], z, rtol=1e-12, atol=1e-11)

    # d/dt v^d along eta_j(t) = eta_j + s J_j nu_j (all j) and the reference at t0 + s
    ed = np.array([jacobian(eta[i]) @ nu[i] for i in range(n)])
    s = 1e-6

    def vd_at(sgn):
        r = evaluate(traj, t=t0 + sgn * s)
        return _vd_numpy(eta + sgn * s * ed, nu, adj, b, delta, np.repeat(r[0][None], n, 0), np.repeat(r[1][None], n, 0), k1)[0]

    vd_dot_fd = (vd_at(+1) - vd_at(-1)) / (2 * s)

    if law == "blc":
        g = np.where(z >= 0, 50.0 * z, 40.0 * z)
        s_rob = (vartheta0 + h * g) / (1 + h * (10.0 + np.abs(z)))
        np.testing.assert_allclose(new_state[:, 30:36], s_rob, rtol=1e-13)
    elif law == "lc":
        s_rob = z
    else:
        s_rob = np.clip(z / 0.7, -1, 1)
    vd_dot_from_tau = np.array([_psi_theta_rows(nu[i], tau[i], theta[i]) for i in range(n)]) + k2 * s_rob
    scale = np.abs(vd_dot_fd).max() + 1.0
    np.testing.assert_allclose(vd_dot_from_tau, vd_dot_fd, rtol=0, atol=1e-6 * scale)
    # the state remembers this sample's measurement and input for the next estimator step
    np.testing.assert_array_equal(new_state[:, 36:42], nu)
    np.testing.assert_array_equal(new_state[:, 42:48], tau)
    np.testing.assert_array_equal(new_state[:, 0:6], nu)  # v_hat starts at the first measurement
    np.testing.assert_array_equal(new_state[:, 6:30], theta)


def test_neighbour_weights_select_who_counts():
    """Agent i's error uses only the vessels it has a non-zero a_ij for; others' poses are ignored."""
    rng, n, adj, b, delta, eta, nu = _setup(5)
    gains = np.repeat(pack_gains(l_gain=np.full(6, 100.0), p_gain=np.full(6, 0.1), k1=np.ones(6), k2=np.ones(6),
                                 law="lc")[None], n, axis=0)
    state = np.stack([initial_state(theta0=np.full(24, 0.02)) for _ in range(n)])
    ref = np.repeat(evaluate(Trajectory(kind="paper"), t=1.0)[None], n, axis=0)
    known_eta = np.repeat(eta[None], n, axis=0)
    known_nu = np.repeat(nu[None], n, axis=0)
    _, tau1, d1 = controller_step(state, gains, eta, nu, known_eta, known_nu, adj, delta, b, ref, 1e-3)
    garbage_eta = known_eta.copy()
    garbage_nu = known_nu.copy()
    for i in range(n):
        for j in range(n):
            if adj[i, j] == 0 and i != j:
                garbage_eta[i, j] = 1e6
                garbage_nu[i, j] = -1e6
    _, tau2, d2 = controller_step(state, gains, eta, nu, garbage_eta, garbage_nu, adj, delta, b, ref, 1e-3)
    np.testing.assert_array_equal(tau1, tau2)
    np.testing.assert_array_equal(d1, d2)
