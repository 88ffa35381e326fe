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
    bx, by, bh, nb = _bins(particles, params)
    return (bx * 1_000_003 + by) * nb + bh


def _bins(particles: np.ndarray, params: MclParams) -> tuple[np.ndarray, np.ndarray,
                                                              np.ndarray, int]:
    bx = np.floor(particles[:, 0] / params.kld_bin_mm).astype(np.int64)
    by = np.floor(particles[:, 1] / params.kld_bin_mm).astype(np.int64)
    nb = int(math.ceil(360.0 / params.kld_bin_deg))
    bh = np.floor(mod_2pi(particles[:, 2]) / math.radians(params.kld_bin_deg))
    bh = np.minimum(bh.astype(np.int64), nb - 1)
    return bx, by, bh, nb


#: Bin labels are counted in a dense array up to this many bins (a localized cloud spans a few
#: hundred; 512 kB of counters), else through a sort.
DENSE_BINS_MAX = 1 << 16


def bin_labels(particles: np.ndarray, params: MclParams) -> tuple[np.ndarray, int]:
    """Each particle's bin as a small label (equal labels ⇔ equal :func:`bin_ids`) and how many
    labels there can be: the bins of the particles' bounding box when that is small, else the
    distinct bins (np.unique)."""
    bx, by, bh, nb = _bins(particles, params)
    if bx.size == 0:
        return bx, 0
    x0, y0 = int(bx.min()), int(by.min())
    nx, ny = int(bx.max()) - x0 + 1, int(by.max()) - y0 + 1
    if nx * ny * nb <= DENSE_BINS_MAX:
        return ((bx - x0) * ny + (by - y0)) * nb + bh, nx * ny * nb
    uniq, labels = np.unique((bx * 1_000_003 + by) * nb + bh, return_inverse=True)
    return labels.reshape(-1), int(uniq.size)


def kld_count(stream: np.ndarray | None, params: MclParams, minimum: int | None = None,
              labels: tuple[np.ndarray, int] | None = None) -> int:
    """How many of the candidate draws ``stream`` (M, 3) (in draw order) the KLD test keeps.

    ``labels``: instead of the stream, the draws' :func:`bin_labels` (the labels of the
    particles drawn, picked by the draws: no bins are computed for the copies).
    The result lies in [minimum (default particles_min), min(particles_max, M)].
    """
    ids, n_labels = bin_labels(stream, params) if labels is None else labels
    m = ids.shape[0]
    lo = min(params.particles_min if minimum is None else minimum, m)
    if m == 0:
        return 0
    # the occupied bins after each draw: a draw is new when it is its bin's first
    first = np.full(n_labels, m, dtype=np.int64)
    order = np.arange(m)
    np.minimum.at(first, ids, order)
    k = np.cumsum(first[ids] == order)  # occupied bins after draw i (1-based count of draws i+1)
    need = kld_bound(np.arange(1, int(k[-1]) + 1), params.kld_epsilon, params.kld_z)[k - 1]
    drawn = order + 1
    ok = np.flatnonzero((drawn >= need) & (drawn >= lo))
    n = int(ok[0]) + 1 if ok.size else m
    return int(min(max(n, lo), params.particles_max, m))


def keeps_minimum(labels: np.ndarray, n_labels: int, params: MclParams, minimum: int) -> bool:
    """Whether the sequential test keeps exactly ``minimum`` of any stream drawn from the
    particles whose :func:`bin_labels` are ``labels`` (as :func:`kld_count` would, for a
    stream longer than ``minimum``): the draws occupy at most the bins the particles do, and
    if every count of occupied bins up to that many needs at most ``minimum`` draws, the test
    is met at draw ``minimum`` and not before (a converged cloud: the usual case)."""
    if labels.size == 0 or minimum < 1:
        return False
    occupied = int(np.count_nonzero(np.bincount(labels, minlength=n_labels)))
    need = kld_bound(np.arange(1, occupied + 1), params.kld_epsilon, params.kld_z)
    return bool(need.max() <= minimum)
