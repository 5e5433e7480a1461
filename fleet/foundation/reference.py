"""Reference trajectories eta^d(t) with analytic first and second derivatives.

Every trajectory returns (eta_d, eta_d_dot, eta_d_ddot), each in R^6 (m, rad and their rates); the
attitude reference is constant (the paper aligns every vessel to eta_2^d = attitude). Pure functions
of t (s) and the trajectory's parameters.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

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
        return reference_eval(pack(self), float(t))


def pack(traj: Trajectory) -> np.ndarray:
    """The trajectory as a flat parameter vector for the compiled evaluator (15 values)."""
    return np.array(
        [KINDS.index(traj.kind), *traj.origin, *traj.velocity, traj.radius, traj.omega, traj.climb,
         traj.spacing, traj.sharpness, *traj.attitude],
        dtype=float,
    )


def evaluate(traj: Trajectory, *, t: float) -> np.ndarray:
    """ref (3 x 6): eta^d(t), its first and second time derivatives."""
    return reference_eval(pack(traj), float(t))


@njit(cache=True)
def reference_eval(p: np.ndarray, t: float) -> np.ndarray:
    """Compiled evaluator on a packed trajectory `p` (see `pack`); returns (3 x 6)."""
    out = np.empty((3, 6))
    reference_eval_into(p, t, out)
    return out


@njit(cache=True)
def reference_eval_into(p: np.ndarray, t: float, out: np.ndarray) -> None:
    """`reference_eval` written into out (3 x 6): no allocation."""
    out[:] = 0.0
    k = int(p[0])
    o0, o1, o2 = p[1], p[2], p[3]
    if k == 0:  # paper
        ex = math.exp(-t)
        out[0, 0] = 30.0 - 30.0 * ex + o0
        out[0, 1] = 5.0 * t + o1
        out[0, 2] = 2.0 * t + o2
        out[1, 0] = 30.0 * ex
        out[1, 1] = 5.0
        out[1, 2] = 2.0
        out[2, 0] = -30.0 * ex
    elif k == 1:  # line
        for a in range(3):
            out[0, a] = p[1 + a] + p[4 + a] * t
            out[1, a] = p[4 + a]
    elif k == 2 or k == 3:  # circle, helix
        r, w = p[7], p[8]
        climb = p[9] if k == 3 else 0.0
        c, s = math.cos(w * t), math.sin(w * t)
        out[0, 0] = o0 + r * c
        out[0, 1] = o1 + r * s
        out[0, 2] = o2 + climb * t
        out[1, 0] = -r * w * s
        out[1, 1] = r * w * c
        out[1, 2] = climb
        out[2, 0] = -r * w * w * c
        out[2, 1] = -r * w * w * s
    else:  # lawnmower
        r, w, cc, sp, climb = p[7], p[8], p[11], p[10], p[9]
        th = w * t
        s, c = math.sin(th), math.cos(th)
        a = math.asin(cc)
        root = math.sqrt(1.0 - cc * cc * s * s)
        out[0, 0] = o0 + sp * (th - s * c) / math.pi
        out[0, 1] = o1 + r * math.asin(cc * s) / a
        out[0, 2] = o2 + climb * t
        out[1, 0] = sp * w * 2.0 * s * s / math.pi
        out[1, 1] = r * w * cc * c / (a * root)
        out[1, 2] = climb
        out[2, 0] = sp * w * w * 4.0 * s * c / math.pi
        out[2, 1] = r * w * w * cc * s * (cc * cc - 1.0) / (a * root * root * root)
    out[0, 3] = p[12]
    out[0, 4] = p[13]
    out[0, 5] = p[14]
