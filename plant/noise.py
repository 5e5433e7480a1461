"""Sensor noise: Gaussian, per-component sigma, seeded per vessel, drawn once per control sample.

Each vessel i has its own stream `numpy.random.default_rng([seed, i])`; the values for sample k are
the k-th row of 12 standard normals (eta then nu) scaled by sigma. Drawing in blocks does not change
the stream (numpy's Generator fills sequentially), so a process that draws one row per step and an
engine that draws 1000 rows at once read identical numbers.
"""

from __future__ import annotations

import numpy as np


class SensorNoise:
    """Per-vessel Gaussian measurement noise on [eta, nu] (m, rad, m/s, rad/s)."""

    def __init__(self, *, sigma: np.ndarray, seed: int, vessel: int) -> None:
        """sigma: 12 standard deviations (eta then nu); vessel: 1-based id, part of the stream's seed."""
        self.sigma = np.asarray(sigma, dtype=float).reshape(12)
        self.enabled = bool(np.any(self.sigma > 0))
        self._rng = np.random.default_rng([int(seed), int(vessel)])

    def draw(self, *, rows: int) -> np.ndarray:
        """The next `rows` samples (rows x 12); zeros (and no draw) when sigma is all zero."""
        if not self.enabled:
            return np.zeros((rows, 12))
        return self._rng.standard_normal((rows, 12)) * self.sigma


def draw_fleet(noises: list[SensorNoise], *, rows: int = 1) -> np.ndarray:
    """The next `rows` samples of every vessel, (rows x N x 12): the one place that fixes how the
    per-vessel streams are consumed, shared by the engine and the plant node so their noise agrees."""
    if not any(nz.enabled for nz in noises):  # no stream draws: zeros, in one allocation
        return np.zeros((rows, len(noises), 12))
    return np.stack([nz.draw(rows=rows) for nz in noises], axis=1)
