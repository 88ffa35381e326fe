"""Resampling: systematic (low-variance) draws and the effective-sample-size policy.

Systematic resampling (Probabilistic Robotics table 4.4): one random offset ``u ~ U[0, 1/n)``
and the ``n`` points ``u + k/n`` are located in the cumulative weights with ``searchsorted``
(O(n log n), never the O(n²) linear scan).
"""

from __future__ import annotations

import numpy as np


def ess(weights: np.ndarray) -> float:
    """Effective sample size ``1 / Σ w²`` of normalised weights."""
    return float(1.0 / np.dot(weights, weights))


def should_resample(weights: np.ndarray, ratio: float) -> bool:
    """The policy: resample when the effective sample size drops below ``ratio · N``."""
    return ess(weights) < ratio * weights.shape[0]


def systematic(weights: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """Indices of ``n`` particles drawn in proportion to ``weights`` (sorted, int64)."""
    cum = np.cumsum(weights)
    cum /= cum[-1]
    points = (rng.random() + np.arange(n)) / n
    idx = np.searchsorted(cum, points, side="right")
    return np.minimum(idx, weights.shape[0] - 1)
