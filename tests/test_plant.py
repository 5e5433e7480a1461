"""Plant (plant.params, plant.dynamics, plant.integrate, plant.noise): identities, regression form,
RK4 against an analytic solution, and the sensor-noise stream."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agents.regressor import GAIN_INDEX, regressor
from plant.dynamics import coriolis_matrix, coriolis_times_nu, fleet_xdot, nu_dot
from plant.integrate import rk4_hold, saturate
from plant.noise import SensorNoise
from plant.params import PAPER_VESSEL, FleetPlantArrays, VesselParams

EPS = np.finfo(float).eps

vel = st.floats(-5.0, 5.0, allow_nan=False)
force = st.floats(-1e5, 1e5, allow_nan=False)
positive_mass = st.floats(0.5, 500.0, allow_nan=False)


@st.composite
def nus(draw) -> np.ndarray:
    return np.array([draw(vel) for _ in range(6)])


@st.composite
def taus(draw) -> np.ndarray:
    return np.array([draw(force) for _ in range(6)])


@st.composite
def vessel_params(draw) -> VesselParams:
    """Random valid vessels: positive rigid-body mass/inertia, negative added mass and damping."""
    mass = draw(positive_mass)
    inertia = tuple(draw(positive_mass) for _ in range(3))
    added = tuple(-draw(st.floats(0.0, 300.0)) for _ in range(6))
    damping = tuple(-draw(st.floats(0.0, 100.0)) for _ in range(6))
    return VesselParams(mass=mass, inertia=inertia, added_mass=added, damping=damping)


# --- parameters ------------------------------------------------------------------------------------


def test_paper_vessel_matrices():
    """DESIGN.md: M = diag(33, 31, 33, 50, 55, 60), D = diag(10, 8, 12, 0.35, 0.2, 0.25)."""
    np.testing.assert_array_equal(PAPER_VESSEL.m_diag, [33, 31, 33, 50, 55, 60])
    np.testing.assert_array_equal(PAPER_VESSEL.d_diag, [10, 8, 12, 0.35, 0.2, 0.25])
    assert not PAPER_VESSEL.has_restoring
    np.testing.assert_allclose(PAPER_VESSEL.theta_star[GAIN_INDEX], 1.0 / PAPER_VESSEL.m_diag, rtol=1e-15)


@settings(max_examples=200, deadline=None)
@given(vp=vessel_params())
def test_inertia_matrix_symmetric_positive_definite(vp):
    vp.validate()
    m = np.diag(vp.m_diag)
    np.testing.assert_array_equal(m, m.T)
    assert np.linalg.eigvalsh(m).min() > 0
    np.linalg.cholesky(m)  # raises LinAlgError unless SPD
    assert np.all(vp.d_diag >= 0)


@settings(max_examples=100, deadline=None)
@given(vp=vessel_params(), k=st.integers(0, 5), extra=st.floats(0.0, 100.0))
def test_validate_rejects_non_positive_inertia(vp, k, extra):
    """An added mass that makes M_kk <= 0 (m - beta_dot <= 0) is refused, naming M."""
    rb = [vp.mass] * 3 + list(vp.inertia)
    added = list(vp.added_mass)
    added[k] = rb[k] + extra  # M_kk = -extra <= 0
    bad = VesselParams(mass=vp.mass, inertia=vp.inertia, added_mass=tuple(added), damping=vp.damping)
    with pytest.raises(ValueError, match="positive definite"):
        bad.validate()


# --- Coriolis --------------------------------------------------------------------------------------


@settings(max_examples=300, deadline=None)
@given(nu=nus(), vp=vessel_params())
def test_coriolis_is_skew_and_does_no_work(nu, vp):
    m = vp.m_diag
    c = coriolis_matrix(nu, m)
    np.testing.assert_array_equal(c, -c.T)
    cnu = coriolis_times_nu(nu, m)
    scale = np.abs(m).max() * (np.abs(nu).max() ** 2) + 1.0
    # the matrix and the hand-expanded product agree
    np.testing.assert_allclose(c @ nu, cnu, rtol=0, atol=8 * EPS * scale)
    # v^T C(v) v = 0 (power of the Coriolis/centripetal forces)
    assert abs(nu @ cnu) <= 16 * EPS * scale * np.abs(nu).max()
    assert abs(nu @ c @ nu) <= 16 * EPS * scale * np.abs(nu).max()


def test_coriolis_matches_fossen_block_form():
    """C(nu) = [[0, -S(M11 nu1)], [-S(M11 nu1), -S(M22 nu2)]] built from the cross product."""
    rng = np.random.default_rng(3)
    m = PAPER_VESSEL.m_diag

    def skew(a):
        return np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])

    for _ in range(20):
        nu = rng.normal(size=6)
        a, b = m[:3] * nu[:3], m[3:] * nu[3:]
        expected = np.block([[np.zeros((3, 3)), -skew(a)], [-skew(a), -skew(b)]])
        np.testing.assert_allclose(coriolis_matrix(nu, m), expected, atol=1e-13)


# --- regression form -------------------------------------------------------------------------------


@settings(max_examples=300, deadline=None)
@given(nu=nus(), tau=taus(), vp=vessel_params())
def test_nu_dot_equals_regressor_times_theta_star(nu, tau, vp):
    """dv = Psi(v, tau) theta* (no restoring, current or disturbance), to 1e-12 relative."""
    eta = np.array([1.0, -2.0, 3.0, 0.2, -0.1, 0.5])
    zero6 = np.zeros(6)
    dv = nu_dot(eta, nu, tau, zero6, vp.m_diag, vp.d_diag, np.zeros(8), np.zeros(3))
    psi = regressor(nu, tau)
    assert psi.shape == (6, 24)
    pred = psi @ vp.theta_star
    # relative to the size of the terms summed in each row (not to dv, which may cancel to ~0)
    terms = np.abs(psi) * np.abs(vp.theta_star)
    row_scale = np.array([terms[k, 4 * k : 4 * k + 4].sum() for k in range(6)])
    assert np.all(np.abs(dv - pred) <= 1e-12 * (row_scale + np.abs(dv)) + 1e-300)


def test_regressor_structure_matches_paper_rows():
    """Psi rows of the paper (below eq. 7): [two velocity products, own velocity, input] per DOF."""
    nu = np.array([1.1, 1.3, 1.7, 1.9, 2.3, 2.9])
    tau = np.array([3.0, 5.0, 7.0, 11.0, 13.0, 17.0])
    u, v, w, p, q, r = nu
    expected_rows = [
        [w * q, v * r, u, tau[0]], [w * p, u * r, v, tau[1]], [v * p, u * q, w, tau[2]],
        [v * w, q * r, p, tau[3]], [u * w, p * r, q, tau[4]], [u * v, p * q, r, tau[5]],
    ]
    psi = regressor(nu, tau)
    for k in range(6):
        np.testing.assert_array_equal(psi[k, 4 * k : 4 * k + 4], expected_rows[k])
        mask = np.ones(24, bool)
        mask[4 * k : 4 * k + 4] = False
        assert np.all(psi[k, mask] == 0.0)


# --- RK4 -------------------------------------------------------------------------------------------


def _surge_only(u0: float, tau1: float, m: float, d: float, h: float, t_end: float):
    """Integrate the fleet model with only surge (no Coriolis: v = w = p = q = r = 0, zero attitude)."""
    x = np.zeros((1, 12))
    x[0, 6] = u0
    tau = np.zeros((1, 6))
    tau[0, 0] = tau1
    m_diag = np.array([[m, 1.0, 1.0, 1.0, 1.0, 1.0]])
    d_diag = np.array([[d, 0.0, 0.0, 0.0, 0.0, 0.0]])
    dist = np.zeros(19)
    dist[18] = 1.0
    steps = int(round(t_end / h))
    y = rk4_hold(0.0, x, tau, h, steps, m_diag, d_diag, np.zeros((1, 8)), dist, np.zeros(3))
    return y[0]


def _surge_exact(u0, tau1, m, d, t):
    lam = d / m
    uss = tau1 / d
    u = uss + (u0 - uss) * math.exp(-lam * t)
    x = uss * t + (u0 - uss) * (1.0 - math.exp(-lam * t)) / lam
    return u, x


@pytest.mark.parametrize("h", [0.02, 0.01, 0.005])
def test_rk4_surge_matches_analytic_within_error_bound(h):
    """u' = (tau - d u)/m, x' = u. RK4 on y' = -lam y has amplification R(z) = sum_{k<=4} (-z)^k/k!,
    z = lam h, and |R(z) - e^{-z}| <= z^5/5! (alternating Taylor remainder, 0 < z < 1); with
    |R|, e^{-z} <= 1 the error after n steps is at most n z^5/120 |u0 - u_ss|.
    Position: x - u_ss t lies on the eigenvector [1, -lam] of the -lam mode (u_ss t, a polynomial of
    degree 1 in t, is integrated exactly, and the zero mode has R(0) = 1), so its error is exactly the
    surge error divided by lam."""
    u0, tau1, m, d, t_end = 0.5, 30.0, 2.0, 20.0, 0.2
    y = _surge_only(u0, tau1, m, d, h, t_end)
    u_exact, x_exact = _surge_exact(u0, tau1, m, d, t_end)
    z = d / m * h
    n = round(t_end / h)
    bound = n * z**5 / 120 * abs(u0 - tau1 / d) + 10 * EPS * n
    err = abs(y[6] - u_exact)
    assert err <= bound
    assert err > 0.01 * bound  # the bound is not vacuous: the error is really RK4's, not zero
    # the other states stay exactly at rest, and position integrates surge speed (R = I)
    assert np.all(y[[1, 2, 3, 4, 5, 7, 8, 9, 10, 11]] == 0.0)
    err_x = abs(y[0] - x_exact)
    assert err_x <= bound / (d / m) + 10 * EPS * n
    assert abs(err_x - err / (d / m)) <= 1e-6 * err_x


def test_rk4_is_fourth_order():
    """Halving h divides the global error by ~2^4 = 16 (for both u and x)."""
    args = dict(u0=0.5, tau1=30.0, m=2.0, d=20.0, t_end=0.2)
    ue, xe = _surge_exact(args["u0"], args["tau1"], args["m"], args["d"], args["t_end"])
    errs = []
    for h in (0.02, 0.01, 0.005):
        y = _surge_only(h=h, **args)
        errs.append((abs(y[6] - ue), abs(y[0] - xe)))
    for (eu1, ex1), (eu2, ex2) in zip(errs, errs[1:]):
        assert 14.0 < eu1 / eu2 < 18.5, errs
        assert 14.0 < ex1 / ex2 < 18.5, errs


def test_rk4_substeps_equal_repeated_steps():
    """rk4_hold(h, n) == n calls of rk4_hold(h, 1) with the time advanced (time-varying disturbance)."""
    rng = np.random.default_rng(11)
    p = FleetPlantArrays.from_params([PAPER_VESSEL, PAPER_VESSEL])
    x = np.hstack([rng.normal(size=(2, 6)) * 0.3, rng.normal(size=(2, 6))])
    tau = rng.normal(size=(2, 6)) * 50
    dist = np.zeros(19)
    dist[0:6] = [110, 110, 110, 0.5, 0.5, 0.5]
    dist[18] = 1.0
    a = rk4_hold(0.3, x, tau, 1e-3, 5, p.m_diag, p.d_diag, p.restoring, dist, np.zeros(3))
    b = x
    for k in range(5):
        b = rk4_hold(0.3 + k * 1e-3, b, tau, 1e-3, 1, p.m_diag, p.d_diag, p.restoring, dist, np.zeros(3))
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-14)


def test_fleet_xdot_disturbance_enters_as_force():
    """d(t) = A sin(omega t + phase) + c adds d/M to nu_dot (paper's periodic case at t = 0.7)."""
    p = FleetPlantArrays.from_params([PAPER_VESSEL])
    x = np.zeros((1, 12))
    tau = np.zeros((1, 6))
    dist = np.zeros(19)
    amp = np.array([110, 110, 110, 0.5, 0.5, 0.5])
    ph = np.array([0, math.pi / 2, 0, 0, math.pi / 2, 0])
    dist[0:6], dist[6:12], dist[12:18], dist[18] = amp, ph, 1.0, 1.0
    xd = fleet_xdot(0.7, x, tau, p.m_diag, p.d_diag, p.restoring, dist, np.zeros(3))
    np.testing.assert_allclose(xd[0, 6:], (amp * np.sin(0.7 + ph) + 1.0) / PAPER_VESSEL.m_diag, rtol=1e-14)
    assert np.all(xd[0, :6] == 0.0)


def test_saturate_clips_per_vessel():
    tau = np.array([[5.0, -7.0, 1.0, 0, 0, 0], [100.0, -100.0, 3.0, 0, 0, 0]])
    out = saturate(tau, np.array([np.inf, 4.0]))
    np.testing.assert_array_equal(out[0], tau[0])
    np.testing.assert_array_equal(out[1], [4.0, -4.0, 3.0, 0, 0, 0])


# --- sensor noise ----------------------------------------------------------------------------------


def test_noise_blocks_equal_rows():
    sigma = np.array([0.2] * 6 + [0.1] * 6)
    block = SensorNoise(sigma=sigma, seed=5, vessel=2).draw(rows=1000)
    rows = SensorNoise(sigma=sigma, seed=5, vessel=2)
    one_by_one = np.vstack([rows.draw(rows=1) for _ in range(1000)])
    assert np.array_equal(block, one_by_one)
    # uneven blocks too (the engine's chunks)
    uneven = SensorNoise(sigma=sigma, seed=5, vessel=2)
    parts = np.vstack([uneven.draw(rows=r) for r in (1, 333, 2, 664)])
    assert np.array_equal(block, parts)


def test_noise_streams_are_seeded_per_vessel_and_scaled():
    sigma = np.array([0.2] * 6 + [0.1] * 6)
    a = SensorNoise(sigma=sigma, seed=5, vessel=1).draw(rows=20000)
    assert np.array_equal(a, SensorNoise(sigma=sigma, seed=5, vessel=1).draw(rows=20000))
    assert not np.array_equal(a, SensorNoise(sigma=sigma, seed=5, vessel=2).draw(rows=20000))
    assert not np.array_equal(a, SensorNoise(sigma=sigma, seed=6, vessel=1).draw(rows=20000))
    # sample std within 5 standard errors of sigma (se of the std ~ sigma / sqrt(2 n))
    std = a.std(axis=0)
    se = sigma / math.sqrt(2 * a.shape[0])
    assert np.all(np.abs(std - sigma) < 5 * se)
    assert np.all(np.abs(a.mean(axis=0)) < 5 * sigma / math.sqrt(a.shape[0]))


def test_zero_sigma_gives_zeros():
    nz = SensorNoise(sigma=np.zeros(12), seed=1, vessel=1)
    assert not nz.enabled
    assert np.array_equal(nz.draw(rows=7), np.zeros((7, 12)))


def test_rk4_hold_equals_the_array_form_bit_for_bit():
    """The allocation-free RK4 gives exactly the textbook array form's bits (disturbance or none,
    current, restoring and substeps included)."""
    from plant.integrate import rk4_hold, rk4_hold_arrays
    from plant.params import PAPER_VESSEL, FleetPlantArrays

    rng = np.random.default_rng(3)
    n = 5
    p = FleetPlantArrays.from_params([PAPER_VESSEL] * n)
    for trial in range(20):
        x = np.hstack([rng.normal(size=(n, 3)) * 10, rng.uniform(-1, 1, (n, 3)), rng.normal(size=(n, 6))])
        tau = rng.normal(size=(n, 6)) * 100
        dist = np.concatenate([rng.normal(size=6) * 100, rng.uniform(0, 3, 6), rng.normal(size=6), [1.3]])
        current = rng.normal(size=3) if trial % 3 == 0 else np.zeros(3)
        if trial % 5 == 2:  # the nominal case: no periodic part (the sine is skipped), constant 0 or not
            dist[:6] = 0.0
            dist[12:18] = 0.0 if trial % 2 else dist[12:18]
        restoring = p.restoring.copy()
        if trial % 4 == 1:
            restoring[1] = [300.0, 290.0, 0.0, 0.0, 0.05, 0.0, 0.0, 0.0]
        args = (0.37 * trial, x, tau, 1e-3, 1 + trial % 3, p.m_diag, p.d_diag, restoring, dist, current)
        assert np.array_equal(rk4_hold(*args), rk4_hold_arrays(*args))
