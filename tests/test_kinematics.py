"""Kinematics (fleet.foundation.kinematics): J(eta_2) = blockdiag(R_zyx, T), its inverse and derivative.

Property tests against identities that hold for every attitude away from theta = +-90 deg, plus the
pitch singularity, which must raise PitchSingularityError and never produce NaN or inf.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fleet.foundation.kinematics import (
    SINGULARITY_COS,
    PitchSingularityError,
    euler_rate_matrix,
    euler_rate_matrix_inv,
    eta_dot,
    jacobian,
    jacobian_inv,
    jacobian_inv_dot,
    rotation_zyx,
)

EPS = np.finfo(float).eps

angle = st.floats(-math.pi, math.pi, allow_nan=False)
# pitch kept |theta| <= 80 deg: away from the singularity, where T is well conditioned
pitch = st.floats(-1.4, 1.4, allow_nan=False)
coord = st.floats(-100.0, 100.0, allow_nan=False)
rate = st.floats(-2.0, 2.0, allow_nan=False)


@st.composite
def poses(draw) -> np.ndarray:
    return np.array([draw(coord), draw(coord), draw(coord), draw(angle), draw(pitch), draw(angle)])


@st.composite
def velocities(draw) -> np.ndarray:
    return np.array([draw(rate) for _ in range(6)])


def _rx(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _ry(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _rz(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


@settings(max_examples=200, deadline=None)
@given(phi=angle, theta=angle, psi=angle)
def test_rotation_is_orthonormal_with_det_one_and_matches_zyx_product(phi, theta, psi):
    r = rotation_zyx(phi, theta, psi)
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=10 * EPS)
    np.testing.assert_allclose(r.T @ r, np.eye(3), atol=10 * EPS)
    assert abs(np.linalg.det(r) - 1.0) < 10 * EPS
    # the zyx convention: R = Rz(psi) Ry(theta) Rx(phi) (Fossen eq. 2.18)
    np.testing.assert_allclose(r, _rz(psi) @ _ry(theta) @ _rx(phi), atol=10 * EPS)


@settings(max_examples=200, deadline=None)
@given(eta=poses())
def test_rotation_block_of_jacobian_is_orthonormal(eta):
    j = jacobian(eta)
    r = j[:3, :3]
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=10 * EPS)
    assert abs(np.linalg.det(r) - 1.0) < 10 * EPS
    # block-diagonal: no coupling between translation and rotation
    assert np.all(j[:3, 3:] == 0.0) and np.all(j[3:, :3] == 0.0)


@settings(max_examples=200, deadline=None)
@given(eta=poses())
def test_jacobian_times_inverse_is_identity(eta):
    j = jacobian(eta)
    jinv = jacobian_inv(eta)
    # cond(T) <= ~1/cos(theta)^2 with |theta| <= 1.4 rad: cond <= 35
    cond = np.linalg.cond(j)
    np.testing.assert_allclose(j @ jinv, np.eye(6), atol=20 * cond * EPS)
    np.testing.assert_allclose(jinv @ j, np.eye(6), atol=20 * cond * EPS)
    np.testing.assert_allclose(jinv, np.linalg.inv(j), atol=20 * cond * EPS * np.abs(jinv).max())
    t = euler_rate_matrix(eta[3], eta[4])
    np.testing.assert_allclose(t @ euler_rate_matrix_inv(eta[3], eta[4]), np.eye(3), atol=20 * cond * EPS)


@settings(max_examples=200, deadline=None)
@given(eta=poses(), nu=velocities())
def test_eta_dot_equals_jacobian_times_nu(eta, nu):
    expected = jacobian(eta) @ nu
    scale = np.abs(jacobian(eta)).max() * np.abs(nu).max() + 1.0
    np.testing.assert_allclose(eta_dot(eta, nu), expected, rtol=0, atol=10 * EPS * scale)


def test_euler_rates_independent_formula():
    """T(phi, theta) from first principles: omega_body = Rx^T (phi_dot e1 + Ry^T (theta_dot e2 + Rz^T psi_dot e3))."""
    rng = np.random.default_rng(7)
    for _ in range(50):
        phi, theta, psi = rng.uniform(-1.3, 1.3, 3)
        rates = rng.normal(size=3)
        e1, e2, e3 = np.eye(3)
        omega = rates[0] * e1 + _rx(phi).T @ (rates[1] * e2 + _ry(theta).T @ (rates[2] * e3))
        np.testing.assert_allclose(euler_rate_matrix_inv(phi, theta) @ rates, omega, atol=1e-14)
        np.testing.assert_allclose(euler_rate_matrix(phi, theta) @ omega, rates, atol=1e-12)


@settings(max_examples=150, deadline=None)
@given(eta=poses(), nu=velocities())
def test_jacobian_inv_dot_matches_central_difference_along_motion(eta, nu):
    """d/dt J^{-1}(eta(t)) with eta_dot = J(eta) nu, against a central difference along eta_dot.

    J^{-1} depends on eta only through phi, theta, psi, so its time derivative is the directional
    derivative dJ^{-1}/deta [eta_dot]. Central difference with step s along eta_dot (|eta_dot| = O(1)):
    every entry of J^{-1} is a product of at most three sines/cosines of the angles, so its third
    derivative along the line is at most (|phi_dot| + |theta_dot| + |psi_dot|)^3; the truncation error
    is s^2/6 times that, rounding ~eps/s per entry of size <= 1.
    """
    ed = eta_dot(eta, nu)
    s = 1e-5
    fd = (jacobian_inv(eta + s * ed) - jacobian_inv(eta - s * ed)) / (2 * s)
    speed = np.abs(ed[3:]).sum()
    tol = s**2 / 6.0 * speed**3 + 4 * EPS / s
    np.testing.assert_allclose(jacobian_inv_dot(eta, nu), fd, rtol=0, atol=tol)


@pytest.mark.parametrize("theta", [math.pi / 2, -math.pi / 2, math.pi / 2 - 1e-7, -math.pi / 2 + 1e-7, 3 * math.pi / 2])
def test_pitch_singularity_raises(theta):
    eta = np.array([1.0, 2.0, 3.0, 0.3, theta, -0.4])
    nu = np.array([1.0, 0.5, -0.2, 0.1, 0.2, 0.3])
    with pytest.raises(PitchSingularityError):
        euler_rate_matrix(0.3, theta)
    with pytest.raises(PitchSingularityError):
        jacobian(eta)
    with pytest.raises(PitchSingularityError):
        jacobian_inv(eta)
    with pytest.raises(PitchSingularityError):
        eta_dot(eta, nu)
    with pytest.raises(PitchSingularityError):
        jacobian_inv_dot(eta, nu)
    # a ValueError subclass (callers catching ValueError see it too)
    assert issubclass(PitchSingularityError, ValueError)


@settings(max_examples=300, deadline=None)
@given(offset=st.floats(-1e-3, 1e-3, allow_nan=False), sign=st.sampled_from([1.0, -1.0]))
def test_near_singularity_either_raises_or_is_finite(offset, sign):
    """Next to theta = +-90 deg every function raises or returns finite numbers: never NaN or inf."""
    theta = sign * math.pi / 2 + offset
    eta = np.array([0.0, 0.0, 0.0, 0.2, theta, 0.1])
    nu = np.array([0.3, -0.1, 0.2, 0.05, -0.02, 0.04])
    for f in (lambda: jacobian(eta), lambda: jacobian_inv(eta), lambda: eta_dot(eta, nu), lambda: jacobian_inv_dot(eta, nu)):
        try:
            out = f()
        except PitchSingularityError:
            assert abs(math.cos(theta)) < SINGULARITY_COS
        else:
            assert abs(math.cos(theta)) >= SINGULARITY_COS
            assert np.all(np.isfinite(out))
