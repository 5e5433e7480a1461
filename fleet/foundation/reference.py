"""Reference trajectories eta^d(t) with analytic first and second derivatives.

Every trajectory returns (eta_d, eta_d_dot, eta_d_ddot), each in R^6 (m, rad and their rates); the
attitude reference is constant (the paper aligns every vessel to eta_2^d = attitude). Pure functions
of t (s) and the trajectory's parameters. The compiled evaluators of a packed trajectory are in
`fleet.foundation.reference_kernel`; this module loads no numba.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

KINDS = ("paper", "line", "circle", "helix", "lawnmower")


@dataclass(frozen=True)
class Trajectory:
    """A reference trajectory. Field meaning depends on `kind`:

    - paper: eta_1^d = [30 - 30 e^{-t}, 5 t, 2 t] (the paper's simulation), plus `origin`.
    - line: origin + velocity t.
    - circle / helix: centre + [R cos(w t), R sin(w t), climb t] (circle: climb 0).
    - lawnmower: legs of length 2 `radius` along y, `spacing` apart along x, one leg per pi/w s;
      y = R asin(c sin wt)/asin(c) (nearly straight legs, smooth turns), x advances by `spacing` per
      leg with rate proportional to sin^2(w t) (only in the turns), z = origin_z + climb t.
    """

    kind: str = "paper"
    origin: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Offset added to the path (m)."""
    velocity: tuple[float, float, float] = (1.0, 0.0, 0.0)
    """Line velocity (m/s)."""
    radius: float = 20.0
    """Circle/helix radius, lawnmower half leg (m)."""
    omega: float = 0.1
    """Angular rate (rad/s)."""
    climb: float = 0.0
    """Vertical rate for helix/lawnmower (m/s)."""
    spacing: float = 10.0
    """Lawnmower leg spacing (m)."""
    sharpness: float = 0.98
    """Lawnmower c in (0, 1): closer to 1 = straighter legs, tighter turns."""
    attitude: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Constant attitude reference [phi, theta, psi] (rad)."""

    def validate(self, *, where: str = "trajectory") -> None:
        if self.kind not in KINDS:
            raise ValueError(f"{where}.kind: must be one of {', '.join(KINDS)}, got {self.kind!r}")
        if self.kind in ("circle", "helix", "lawnmower") and not self.radius > 0:
            raise ValueError(f"{where}.radius: must be > 0, got {self.radius}")
        if self.kind in ("circle", "helix", "lawnmower") and not self.omega > 0:
            raise ValueError(f"{where}.omega: must be > 0, got {self.omega}")
        if self.kind == "lawnmower" and not 0 < self.sharpness < 1:
            raise ValueError(f"{where}.sharpness: must be in (0, 1), got {self.sharpness}")

    def __call__(self, t: float) -> np.ndarray:
        """ref (3 x 6): rows eta^d, eta^d', eta^d'' at time t (s)."""
        return evaluate(self, t=t)


def pack(traj: Trajectory) -> np.ndarray:
    """The trajectory as a flat parameter vector for the compiled evaluator (15 values)."""
    return np.array(
        [KINDS.index(traj.kind), *traj.origin, *traj.velocity, traj.radius, traj.omega, traj.climb,
         traj.spacing, traj.sharpness, *traj.attitude],
        dtype=float,
    )


def evaluate(traj: Trajectory, *, t: float) -> np.ndarray:
    """ref (3 x 6): eta^d(t), its first and second time derivatives (the compiled evaluator, loaded
    on first use: reading a scenario needs no compiler)."""
    from fleet.foundation.reference_kernel import reference_eval

    return reference_eval(pack(traj), float(t))
