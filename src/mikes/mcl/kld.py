"""KLD sampling: how many particles are enough (Fox 2003; Probabilistic Robotics table 8.4).

With ``k`` occupied bins of the state space, ``n = (k−1)/(2ε) · (1 − 2/(9(k−1)) +
sqrt(2/(9(k−1)))·z)³`` samples bound the KL divergence between the sample set and the true
posterior by ε with probability given by the quantile ``z``. The sequential test "draw until
n ≥ bound(k)" is evaluated vectorised on a stream of candidate draws: the number of occupied
bins after the first m draws is counted at once from the first occurrence of every bin.
"""

from __future__ import annotations

import math

import numpy as np

from mikes.geometry import mod_2pi
from mikes.params import MclParams


def kld_bound(k: np.ndarray | int, epsilon: float, z: float) -> np.ndarray:
    """Samples needed for ``k`` occupied bins (array or scalar)."""
    k = np.asarray(k, dtype=np.float64)
    km1 = np.maximum(k - 1.0, 1.0)
    a = 2.0 / (9.0 * km1)
    n = km1 / (2.0 * epsilon) * (1.0 - a + np.sqrt(a) * z) ** 3
    return np.where(k <= 1, 1.0, n)


def bin_ids(particles: np.ndarray, params: MclParams) -> np.ndarray:
    """Integer id of each particle's x/y/heading bin."""
    bx = np.floor(particles[:, 0] / params.kld_bin_mm).astype(np.int64)
    by = np.floor(particles[:, 1] / params.kld_bin_mm).astype(np.int64)
    nb = int(math.ceil(360.0 / params.kld_bin_deg))
    bh = np.floor(mod_2pi(particles[:, 2]) / math.radians(params.kld_bin_deg))
    bh = np.minimum(bh.astype(np.int64), nb - 1)
    return (bx * 1_000_003 + by) * nb + bh


def kld_count(stream: np.ndarray, params: MclParams, minimum: int | None = None) -> int:
    """How many of the candidate draws ``stream`` (M, 3) (in draw order) the KLD test keeps.

    The result lies in [minimum (default particles_min), min(particles_max, M)].
    """
    m = stream.shape[0]
    lo = min(params.particles_min if minimum is None else minimum, m)
    ids = bin_ids(stream, params)
    _, first = np.unique(ids, return_index=True)
    new_bin = np.zeros(m, dtype=np.int64)
    new_bin[first] = 1
    k = np.cumsum(new_bin)  # occupied bins after draw i (1-based count of draws i+1)
    need = kld_bound(k, params.kld_epsilon, params.kld_z)
    drawn = np.arange(1, m + 1)
    ok = np.flatnonzero((drawn >= need) & (drawn >= lo))
    n = int(ok[0]) + 1 if ok.size else m
    return int(min(max(n, lo), params.particles_max, m))
