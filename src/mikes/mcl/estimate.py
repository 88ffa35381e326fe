"""The estimate: hypotheses as clusters of particle weight, and when the robot is localized.

A hypothesis is found where the weight is densest on a coarse x/y/heading grid (each cell's
weight summed with its 26 neighbours, heading wrapping around); its members are the particles
within ``cluster_radius_mm`` and ``cluster_radius_deg`` of that peak's weighted mean. Its pose is
the members' weighted mean with a circular mean heading (atan2 of the weighted sine and cosine
sums, as nav2's ``pf_cluster_stats``), its spread the RMS distance to that mean and the circular
standard deviation ``sqrt(−2 ln R)``, and its position covariance (mm², ``xx, xy, yy``) so that
"well placed across a corridor, unsure along it" can be seen (:func:`sigma_along_mm`).
Removing the members and repeating gives the next one.

The robot is ``localized`` (the thesis: "one hypothesis far above the others") only when the
strongest hypothesis holds ``localized_min_weight`` of the weight and is compact: the standard
deviation along its least certain direction (the major axis of the position covariance, so a
pose sure across a corridor but unsure along it is not localized) below
``localized_max_spread_mm``, and the heading spread below ``localized_max_spread_deg``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage

from mikes.geometry import Pose, mod_2pi, wrap_angle
from mikes.params import MclParams


@dataclass(frozen=True)
class Hypothesis:
    """One cluster: pose, share of the weight (0..1), spreads and member count."""

    pose: Pose
    weight: float
    spread_mm: float
    spread_deg: float
    count: int
    cov_mm2: tuple[float, float, float] = (0.0, 0.0, 0.0)

    @property
    def sigma_major_mm(self) -> float:
        """Standard deviation (mm) along the least certain direction."""
        return sigma_major_mm(self.cov_mm2)


@dataclass(frozen=True)
class Estimate:
    """What the filter believes: the strongest hypothesis and whether it clearly dominates."""

    pose: Pose
    spread_mm: float
    spread_deg: float
    weight: float
    localized: bool
    n_particles: int
    t_s: float | None = None
    hypotheses: list[Hypothesis] = field(default_factory=list)
    cov_mm2: tuple[float, float, float] = (math.inf, 0.0, math.inf)

    def sigma_along_mm(self, direction_rad: float) -> float:
        """Standard deviation (mm) of the position along ``direction_rad`` (map frame)."""
        return sigma_along_mm(self.cov_mm2, direction_rad)

    @property
    def sigma_major_mm(self) -> float:
        """Standard deviation (mm) along the least certain direction (covariance major axis)."""
        return sigma_major_mm(self.cov_mm2)


def position_covariance(particles: np.ndarray, weights: np.ndarray) -> tuple[float, float, float]:
    """Weighted x/y covariance (mm²) as ``(xx, xy, yy)``."""
    w = weights / weights.sum()
    dx = particles[:, 0] - float(np.dot(w, particles[:, 0]))
    dy = particles[:, 1] - float(np.dot(w, particles[:, 1]))
    return (float(np.dot(w, dx * dx)), float(np.dot(w, dx * dy)), float(np.dot(w, dy * dy)))


def sigma_along_mm(cov_mm2: tuple[float, float, float], direction_rad: float) -> float:
    """Standard deviation (mm) of a position with covariance ``cov_mm2`` along a direction."""
    xx, xy, yy = cov_mm2
    c, s = math.cos(direction_rad), math.sin(direction_rad)
    var = c * c * xx + 2.0 * c * s * xy + s * s * yy
    return math.sqrt(var) if var > 0 else 0.0


def sigma_major_mm(cov_mm2: tuple[float, float, float]) -> float:
    """Standard deviation (mm) along the major axis of a position covariance ``(xx, xy, yy)``
    (square root of its larger eigenvalue)."""
    xx, xy, yy = cov_mm2
    if not (math.isfinite(xx) and math.isfinite(yy)):
        return math.inf
    mid = 0.5 * (xx + yy)
    var = mid + math.sqrt(max(0.25 * (xx - yy) ** 2 + xy * xy, 0.0))
    return math.sqrt(var) if var > 0 else 0.0


def weighted_pose(particles: np.ndarray, weights: np.ndarray) -> tuple[Pose, float, float]:
    """Weighted mean pose (circular heading), RMS position spread (mm), heading spread (deg)."""
    return _cluster_stats(particles, weights, np.sin(particles[:, 2]),
                          np.cos(particles[:, 2]))[:3]


def _cluster_stats(particles: np.ndarray, weights: np.ndarray, sin_h: np.ndarray,
                   cos_h: np.ndarray, covariance: bool = False
                   ) -> tuple[Pose, float, float, tuple[float, float, float] | None]:
    """:func:`weighted_pose` from the headings' sines and cosines (computed once per cloud by
    the caller), and with ``covariance`` also :func:`position_covariance` (same sums)."""
    w = weights / weights.sum()
    mx = float(np.dot(w, particles[:, 0]))
    my = float(np.dot(w, particles[:, 1]))
    s = float(np.dot(w, sin_h))
    c = float(np.dot(w, cos_h))
    dx = particles[:, 0] - mx
    dy = particles[:, 1] - my
    dx2 = dx * dx
    dy2 = dy * dy
    var = float(np.dot(w, dx2 + dy2))
    r = min(math.hypot(s, c), 1.0)
    spread_deg = math.degrees(math.sqrt(-2.0 * math.log(r))) if r > 0 else 180.0
    cov = None
    if covariance:
        cov = (float(np.dot(w, dx2)), float(np.dot(w, dx * dy)), float(np.dot(w, dy2)))
    return Pose(mx, my, math.atan2(s, c)), math.sqrt(max(var, 0.0)), spread_deg, cov


#: Weight left outside the hypotheses found so far below which no further one is sought.
MIN_WEIGHT = 1e-3


def _heading_bins(h: np.ndarray, nh: int) -> np.ndarray:
    """The clustering grid's heading cells (0 … nh − 1) of headings ``h``."""
    bh = (mod_2pi(h) / (2 * math.pi) * nh).astype(np.int64)
    bh[bh == nh] = 0  # (% nh: the bins are 0…nh, nh from an angle that rounds to 2π)
    return bh


def _one_cluster(particles: np.ndarray, w: np.ndarray, params: MclParams, x0: float,
                 y0: float, nh: int, sin_cos: tuple[np.ndarray, np.ndarray] | None
                 ) -> Hypothesis | None:
    """:func:`hypotheses` of a compact cloud (a tracking one), without the density grid: when
    the cloud's grid cells fit in one peak's 3 × 3 × 3 box and every particle lies within the
    clustering radii of the whole cloud's mean, the clustering's first hypothesis is the whole
    cloud, from the same sums, and nothing is left for another (None: not such a cloud).
    (``w`` normalised, ``x0``/``y0`` the positions' minima.)"""
    if not particles.flags.c_contiguous:
        return None
    cell = params.cluster_cell_mm
    if (int((float(particles[:, 0].max()) - x0) / cell) > 2
            or int((float(particles[:, 1].max()) - y0) / cell) > 2):
        return None
    hs = particles[:, 2]
    h_lo, h_hi = float(hs.min()), float(hs.max())
    if h_hi - h_lo < math.pi:
        # the heading cells run from the lowest heading's to the highest's (around the
        # circle: the headings span less than half a turn)
        lo, hi = _heading_bins(np.array([h_lo, h_hi]), nh)
        if (int(hi) - int(lo)) % nh > 2:
            return None
    else:  # (across ±π, or spread out): the cells taken, three in a row around the circle?
        taken = np.flatnonzero(np.bincount(_heading_bins(hs, nh), minlength=nh))
        if len(taken) > 3 or not any(all((b - start) % nh <= 2 for b in taken.tolist())
                                     for start in taken.tolist()):
            return None
    sin_h, cos_h = (np.sin(hs), np.cos(hs)) if sin_cos is None else sin_cos
    stats = _cluster_stats(particles, w, sin_h, cos_h, True)
    centre = stats[0]
    dx = particles[:, 0] - centre.x_mm
    dy = particles[:, 1] - centre.y_mm
    if not (np.all(dx * dx + dy * dy <= params.cluster_radius_mm ** 2)
            and np.all(np.abs(wrap_angle(hs - centre.heading_rad))
                       <= math.radians(params.cluster_radius_deg))):
        return None
    pose, spread_mm, spread_deg, cov = stats
    return Hypothesis(pose, float(w.sum()), spread_mm, spread_deg, int(particles.shape[0]), cov)


def hypotheses(particles: np.ndarray, weights: np.ndarray, params: MclParams,
               k: int = 2, sin_cos: tuple[np.ndarray, np.ndarray] | None = None
               ) -> list[Hypothesis]:
    """Up to ``k`` hypotheses, strongest first (weights need not be normalised).
    ``sin_cos``: the sines and cosines of the particles' headings, when the caller has them
    (the update's sensor model computes the same)."""
    total = float(weights.sum())
    if particles.shape[0] == 0 or total <= 0:
        return []
    w = weights / total
    cell = params.cluster_cell_mm
    nh = max(1, int(round(360.0 / params.cluster_cell_deg)))
    x0 = float(particles[:, 0].min())
    y0 = float(particles[:, 1].min())
    one = _one_cluster(particles, w, params, x0, y0, nh, sin_cos)
    if one is not None:
        return [one]
    bx = ((particles[:, 0] - x0) / cell).astype(np.int64)
    by = ((particles[:, 1] - y0) / cell).astype(np.int64)
    hs = np.ascontiguousarray(particles[:, 2])
    bh = _heading_bins(hs, nh)
    nx, ny = int(bx.max()) + 1, int(by.max()) + 1
    flat = (bx * ny + by) * nh + bh
    # What is left to cluster, compacted as the hypotheses take their members (the same
    # elements in the same order as masking the whole cloud: the same sums, fewer passes);
    # the tests on positions and headings run on contiguous copies (the same values).
    pts, wr = particles, w
    xs = np.ascontiguousarray(particles[:, 0])
    ys = np.ascontiguousarray(particles[:, 1])
    sin_h, cos_h = (np.sin(hs), np.cos(hs)) if sin_cos is None else sin_cos
    rad_h = math.radians(params.cluster_radius_deg)
    r2 = params.cluster_radius_mm ** 2
    box = np.zeros((nx, ny, nh), dtype=bool)  # the peak's cell and its 26 neighbours
    out: list[Hypothesis] = []
    left = 1.0
    for i in range(k):
        if i and (not len(wr) or left < MIN_WEIGHT):
            break
        grid = np.bincount(flat, wr, minlength=nx * ny * nh)
        grid = ndimage.uniform_filter(grid.reshape(nx, ny, nh), size=3,
                                      mode=("constant", "constant", "wrap"))
        peak = int(np.argmax(grid))
        if grid.flat[peak] <= 0:
            break
        pbx, rem = divmod(peak, ny * nh)
        pby, pbh = divmod(rem, nh)
        # the heading bins within one of the peak's, around the circle
        box[:] = False
        for h in ((pbh - 1) % nh, pbh, (pbh + 1) % nh):  # (slices: no fancy assignment)
            box[max(pbx - 1, 0):pbx + 2, max(pby - 1, 0):pby + 2, h] = True
        # member sets as sorted indices (one nonzero per set, not one per array it picks)
        near = np.flatnonzero(box.ravel()[flat])
        # all that is left (a compact cloud): the arrays themselves, not copies of them (the
        # same values in the same layout: the same sums)
        everything = len(near) == len(wr) and pts.flags.c_contiguous
        w_near = wr if everything else wr[near]
        weight = float(w_near.sum())
        if weight <= 0:  # (also when no particle is near)
            break
        if everything:
            near_stats = _cluster_stats(pts, wr, sin_h, cos_h, True)
        else:
            near_stats = _cluster_stats(pts[near], w_near, sin_h[near], cos_h[near], True)
        members, stats = near, near_stats
        for _refine in range(2):
            centre = stats[0]
            dx = xs - centre.x_mm
            dy = ys - centre.y_mm
            close = np.flatnonzero(dx * dx + dy * dy <= r2)  # the heading test on those only
            dh = np.abs(wrap_angle(hs[close] - centre.heading_rad))
            cand = close[dh <= rad_h]
            if np.array_equal(cand, members):
                # the same members give the same statistics (and the same set again): done
                weight = float((wr if len(cand) == len(wr) else wr[cand]).sum())
                break
            w_cand = wr[cand]
            w_sum = float(w_cand.sum())
            if w_sum <= 0:  # (also when the set is empty): the near ones stay the members
                members, stats = near, near_stats
                weight = float(w_near.sum())
                break
            members, weight = cand, w_sum
            if len(cand) == len(wr) and pts.flags.c_contiguous:
                stats = _cluster_stats(pts, wr, sin_h, cos_h, True)
            else:
                stats = _cluster_stats(pts[cand], w_cand, sin_h[cand], cos_h[cand], True)
        pose, spread_mm, spread_deg, cov = stats
        out.append(Hypothesis(pose, weight, spread_mm, spread_deg, len(members), cov))
        left -= out[-1].weight
        if i + 1 < k:
            keep = np.ones(len(wr), dtype=bool)
            keep[members] = False
            rest = np.flatnonzero(keep)
            pts, wr, sin_h, cos_h = pts[rest], wr[rest], sin_h[rest], cos_h[rest]
            xs, ys, hs, flat = xs[rest], ys[rest], hs[rest], flat[rest]
    return out


def estimate(particles: np.ndarray, weights: np.ndarray, params: MclParams,
             t_s: float | None = None, k: int = 2,
             sin_cos: tuple[np.ndarray, np.ndarray] | None = None) -> Estimate:
    """The strongest hypothesis as an :class:`Estimate` with the ``localized`` decision
    (``sin_cos``: see :func:`hypotheses`)."""
    hyps = hypotheses(particles, weights, params, k=k, sin_cos=sin_cos)
    n = int(particles.shape[0])
    if not hyps:
        return Estimate(Pose(0.0, 0.0, 0.0), math.inf, 180.0, 0.0, False, n, t_s, [])
    top = hyps[0]
    localized = (top.weight >= params.localized_min_weight
                 and top.sigma_major_mm <= params.localized_max_spread_mm
                 and top.spread_deg <= params.localized_max_spread_deg)
    return Estimate(top.pose, top.spread_mm, top.spread_deg, top.weight, localized, n, t_s, hyps,
                    top.cov_mm2)
