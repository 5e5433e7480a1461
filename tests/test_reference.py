"""Reference trajectories (fleet.foundation.reference): analytic derivatives against central differences, and
the geometry each kind promises."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fleet.foundation.reference import KINDS, Trajectory, evaluate, pack
from fleet.foundation.reference_kernel import reference_eval

EPS = np.finfo(float).eps

TRAJECTORIES = {
    "paper": Trajectory(kind="paper", origin=(1.0, -2.0, 0.5), attitude=(0.1, -0.05, 0.3)),
    "line": Trajectory(kind="line", origin=(3.0, 1.0, -2.0), velocity=(0.7, -1.2, 0.3)),
    "circle": Trajectory(kind="circle", origin=(5.0, -5.0, 2.0), radius=15.0, omega=0.3),
    "helix": Trajectory(kind="helix", origin=(0.0, 0.0, -1.0), radius=8.0, omega=0.5, climb=0.4),
    "lawnmower": Trajectory(kind="lawnmower", origin=(1.0, 2.0, 3.0), radius=20.0, omega=0.2, climb=-0.1,
                            spacing=12.0, sharpness=0.95),
}
TIMES = np.concatenate([[0.0, 1e-3], np.linspace(0.05, 40.0, 67)])


def test_every_kind_is_covered():
    assert set(TRAJECTORIES) == set(KINDS)


def _third(f, t: float, big: float) -> np.ndarray:
    """|f'''| estimate: [f(t+2H) - 2 f(t+H) + 2 f(t-H) - f(t-2H)] / (2 H^3)."""
    return np.abs(f(t + 2 * big) - 2 * f(t + big) + 2 * f(t - big) - f(t - 2 * big)) / (2 * big**3)


@pytest.mark.parametrize("kind", KINDS)
def test_derivatives_match_central_differences(kind):
    """eta_d' against a central difference of eta_d, and eta_d'' against one of eta_d'.

    Central difference with step h: truncation h^2/6 |g'''|, rounding ~2 eps (S + |t g'|) / (2h): S is
    the size of the numbers g is computed from (max |g| over the whole time grid, per component:
    30 - 30 e^{-t} is ~0 at t = 0 but made of 30s) and |t g'| the condition of g(t) under a relative
    rounding of its argument (w t in a sine). |g'''| is estimated from a wide third difference
    (H = 1e-2, itself accurate to O(H^2)). The step is the exact difference of the two rounded
    abscissae. Tolerance: 4x the sum of the two terms, plus the rounding of the analytic value.
    """
    p = pack(TRAJECTORIES[kind])
    h = 1e-5
    compared = 0
    for row in (0, 1):  # the derivative of row `row` is row `row + 1`

        def g(s, row=row):
            return reference_eval(p, s)[row]

        scale = np.max([np.abs(g(t)) for t in TIMES], axis=0)
        for t in TIMES:
            lo, hi = t - h, t + h
            fd = (g(hi) - g(lo)) / (hi - lo)
            analytic = reference_eval(p, t)[row + 1]
            trunc = h**2 / 6.0 * _third(g, t, 1e-2)
            rnd = 2 * EPS * (scale + abs(t) * np.abs(analytic)) / (hi - lo)
            tol = 4.0 * (trunc + rnd) + 4 * EPS * np.abs(analytic)
            err = np.abs(fd - analytic)
            assert np.all(err <= tol), (kind, t, row, err, tol)
            compared += int(np.count_nonzero(analytic))
    assert compared > 0  # some derivative is non-zero, so the comparison has teeth


@pytest.mark.parametrize("kind", KINDS)
def test_attitude_reference_is_constant(kind):
    traj = Trajectory(**{**TRAJECTORIES[kind].__dict__, "attitude": (0.2, -0.1, 1.0)})
    for t in (0.0, 3.3, 17.0):
        r = evaluate(traj, t=t)
        assert r.shape == (3, 6)
        np.testing.assert_array_equal(r[0, 3:], [0.2, -0.1, 1.0])
        assert np.all(r[1:, 3:] == 0.0)
        np.testing.assert_array_equal(traj(t), r)


def test_paper_reference_is_the_papers_line():
    """eta_1^d = [30 - 30 e^{-t}, 5 t, 2 t] (the paper's simulation section)."""
    traj = Trajectory(kind="paper")
    for t in (0.0, 0.5, 2.0, 20.0):
        r = evaluate(traj, t=t)
        np.testing.assert_allclose(r[0, :3], [30 - 30 * math.exp(-t), 5 * t, 2 * t], rtol=1e-15, atol=1e-14)
        np.testing.assert_allclose(r[1, :3], [30 * math.exp(-t), 5, 2], rtol=1e-15)
        np.testing.assert_allclose(r[2, :3], [-30 * math.exp(-t), 0, 0], rtol=1e-15)


def test_circle_and_helix_geometry():
    c = TRAJECTORIES["circle"]
    hx = TRAJECTORIES["helix"]
    for t in np.linspace(0, 30, 31):
        rc = evaluate(c, t=t)
        assert abs(np.hypot(rc[0, 0] - 5.0, rc[0, 1] + 5.0) - 15.0) < 1e-12
        assert rc[0, 2] == 2.0
        assert abs(np.linalg.norm(rc[1, :3]) - 15.0 * 0.3) < 1e-12  # speed R w
        rh = evaluate(hx, t=t)
        assert abs(np.hypot(rh[0, 0], rh[0, 1]) - 8.0) < 1e-12
        assert abs(rh[0, 2] - (-1.0 + 0.4 * t)) < 1e-12


def test_lawnmower_legs():
    """One leg per pi/w s: y sweeps between origin_y +- radius and x advances by `spacing` per leg."""
    lm = TRAJECTORIES["lawnmower"]
    w = lm.omega
    leg = math.pi / w
    t_peak = (math.pi / 2) / w  # sin(w t) = 1: end of the first half leg
    assert abs(evaluate(lm, t=t_peak)[0, 1] - (2.0 + 20.0)) < 1e-12
    assert abs(evaluate(lm, t=t_peak + leg)[0, 1] - (2.0 - 20.0)) < 1e-12
    for t in (0.3, 4.0, 11.0):
        a, b = evaluate(lm, t=t), evaluate(lm, t=t + leg)
        assert abs((b[0, 0] - a[0, 0]) - 12.0) < 1e-12
        assert abs((b[0, 2] - a[0, 2]) - (-0.1) * leg) < 1e-12
    # x moves only in the turns: its rate vanishes mid-leg (sin(w t) = 0)
    assert abs(evaluate(lm, t=leg)[1, 0]) < 1e-12


@pytest.mark.parametrize("bad", [dict(kind="spiral"), dict(kind="circle", radius=0.0),
                                 dict(kind="helix", omega=-1.0), dict(kind="lawnmower", sharpness=1.0)])
def test_validate_names_the_field(bad):
    field = "kind" if "spiral" in bad.values() else [k for k in bad if k != "kind"][0]
    with pytest.raises(ValueError, match=rf"trajectory\.{field}"):
        Trajectory(**bad).validate()
