"""Compass heading likelihood: a Gaussian around the reading with a uniform outlier component.

The compass reads the magnetic heading; the map's up direction reads
``compass_map_azimuth_deg`` (robot.md: a config value, not an assumption), so a particle at map
heading ``h`` expects the reading ``h + azimuth``. Steel, motors and wiring disturb it locally by
tens of degrees, so the model is a mixture, never a hard constraint:
``p = (1−ε)·N(err; 0, σ) + ε/(2π)`` with ``ε = compass_outlier_weight``. A ±20° disturbance then
lowers a correct particle's weight by a bounded factor instead of killing it.
"""

from __future__ import annotations

import math

import numpy as np

from mikes.geometry import wrap_angle
from mikes.params import MclParams


class CompassModel:
    """``log_likelihood(headings_rad, reading_deg) -> (N,)`` and a heading sampler."""

    def __init__(self, params: MclParams) -> None:
        self.sigma = math.radians(params.compass_sigma_deg)
        self.outlier = params.compass_outlier_weight
        self.azimuth = math.radians(params.compass_map_azimuth_deg)

    def map_heading(self, reading_deg: float) -> float:
        """The map heading (radians) the reading points to."""
        return float(wrap_angle(math.radians(reading_deg) - self.azimuth))

    def log_likelihood(self, headings_rad: np.ndarray, reading_deg: float) -> np.ndarray:
        err = wrap_angle(self.map_heading(reading_deg) - np.asarray(headings_rad))
        # exp(−½(err/σ)²)/(σ√2π), mixed with the outlier density, logged: mostly in place (the
        # same values as the formula)
        g = err / self.sigma
        g *= g
        g *= -0.5
        g = np.exp(g)
        g /= self.sigma * math.sqrt(2 * math.pi)
        g *= 1.0 - self.outlier
        g += self.outlier / (2 * math.pi)
        return np.log(g)

    def sample(self, n: int, reading_deg: float | None, rng: np.random.Generator) -> np.ndarray:
        """``n`` headings drawn from the model (uniform without a reading)."""
        if reading_deg is None:
            return rng.uniform(-math.pi, math.pi, n)
        h = self.map_heading(reading_deg) + self.sigma * rng.standard_normal(n)
        out = rng.random(n) < self.outlier
        h[out] = rng.uniform(-math.pi, math.pi, int(out.sum()))
        return wrap_angle(h)
