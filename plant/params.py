"""Vessel parameters: the paper's numbers, derived M, D and the true regression parameters theta*.

Notation (Fossen): M = M_RB + M_A (diagonal), added-mass coefficients beta_dot are negative, so
M_kk = m - beta_dot_k (kg or kg m^2); linear damping D_kk = -beta_k (N s/m or N m s/rad).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fleet.foundation.regression import theta_from_model


@dataclass(frozen=True)
class VesselParams:
    """Physical parameters of one vessel (SI units)."""

    mass: float = 25.0
    """Rigid-body mass m (kg)."""
    inertia: tuple[float, float, float] = (25.0, 20.0, 30.0)
    """Principal moments of inertia I_x, I_y, I_z (kg m^2)."""
    added_mass: tuple[float, ...] = (-8.0, -6.0, -8.0, -25.0, -35.0, -30.0)
    """Added-mass derivatives beta_dot for surge..yaw (negative: kg, kg m^2)."""
    damping: tuple[float, ...] = (-10.0, -8.0, -12.0, -0.35, -0.2, -0.25)
    """Linear damping derivatives beta for surge..yaw (negative: N s/m, N m s/rad)."""
    weight: float = 0.0
    """Weight W = m g (N); 0 with `buoyancy` 0 gives no restoring term (the paper's G = 0)."""
    buoyancy: float = 0.0
    """Buoyancy B (N)."""
    r_g: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Centre of gravity in the body frame (m)."""
    r_b: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Centre of buoyancy in the body frame (m)."""
    tau_max: float = float("inf")
    """Actuator saturation |tau_k| <= tau_max per component (N or N m); inf = none."""

    @property
    def m_diag(self) -> np.ndarray:
        """Diagonal of M = M_RB + M_A (kg, kg m^2)."""
        rb = np.array([self.mass, self.mass, self.mass, *self.inertia], dtype=float)
        return rb - np.asarray(self.added_mass, dtype=float)

    @property
    def d_diag(self) -> np.ndarray:
        """Diagonal of the linear damping D (positive)."""
        return -np.asarray(self.damping, dtype=float)

    @property
    def restoring(self) -> np.ndarray:
        """Packed restoring parameters [W, B, x_g, y_g, z_g, x_b, y_b, z_b] for g(eta)."""
        return np.array([self.weight, self.buoyancy, *self.r_g, *self.r_b], dtype=float)

    @property
    def has_restoring(self) -> bool:
        """Whether g(eta) is non-zero for some attitude (the regressor then has no G column)."""
        return bool(np.any(self.restoring[:2] != 0.0))

    @property
    def theta_star(self) -> np.ndarray:
        """True regression parameters theta* in R^24 (see fleet.foundation.regression, agents.regressor)."""
        return theta_from_model(m_diag=self.m_diag, d_diag=self.d_diag)

    def validate(self, *, where: str = "vessel") -> None:
        """Raise ValueError naming the field if M is not positive definite or D is negative."""
        if np.any(self.m_diag <= 0):
            raise ValueError(f"{where}: mass/inertia minus added mass must be > 0 (M positive definite), got M = {self.m_diag.tolist()}")
        if np.any(self.d_diag < 0):
            raise ValueError(f"{where}.damping: beta must be <= 0 (dissipative), got {list(self.damping)}")
        if not self.tau_max > 0:
            raise ValueError(f"{where}.tau_max: must be > 0, got {self.tau_max}")


PAPER_VESSEL = VesselParams()


@dataclass(frozen=True)
class FleetPlantArrays:
    """Per-vessel plant parameters stacked for the vectorised integrator (N rows)."""

    m_diag: np.ndarray
    d_diag: np.ndarray
    restoring: np.ndarray
    tau_max: np.ndarray

    @staticmethod
    def from_params(params: list[VesselParams]) -> "FleetPlantArrays":
        return FleetPlantArrays(
            m_diag=np.array([p.m_diag for p in params]),
            d_diag=np.array([p.d_diag for p in params]),
            restoring=np.array([p.restoring for p in params]),
            tau_max=np.array([p.tau_max for p in params], dtype=float),
        )


