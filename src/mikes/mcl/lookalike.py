"""Far look-alikes: the map's self-similar places, and a test of a commitment against them.

On the lab's map whole stretches of corridor are translated copies of each other (the two wings:
straight walls with flush doors, 1.7 m wide, the same turns). After a kidnapping the filter's
cloud is thin: the injected particles that land first on *a* copy of the robot's place win the
weight, and :meth:`~mikes.mcl.rivals.Rivals.challenger` only probes within the lidar's range
of that place. 6.1.4 tuning seed 8215: 0.9 m after the kidnapping the filter committed 29.6 m
along the same corridor, and 6 m later (turning in place) to the other wing 44 m away: heading
right, 100 % of the beams explained; the compass cannot tell a translated copy.

:class:`LookalikeTable` is built once per map (cached per map object, like the planner's and the
pictures' tables): a grid of corridor positions (``STEP_MM``, coarser in a building with more
than ``MAX_POSITIONS``), each with the ranges ray-cast in
``DIRECTIONS`` map directions out to the lidar's range (a 360° scan's signature, independent of
the robot's heading). Two positions look alike when the ranges agree (within ``TOL_MM`` +
``TOL_FRAC`` of the range) in ``SHARE`` of the directions. For each position the table keeps
the best distinct look-alikes (at least ``SEPARATE_MM`` apart, ranked by the ranges' truncated
mean error) in two bands: ``KEEP_NEAR`` from ``NEAR_MM`` to ``FAR_MM`` away (beyond the rivals'
grid, off their probe lines) and ``KEEP`` beyond ``FAR_MM`` (the lidar's range). Candidates
come from the plain distance of the signatures (a matrix product per block of rows), so the
build is one pass over the pairs: lab map 3 342 positions, about 2 s of CPU on this machine
under load, 15 MB of temporaries at most, 0.3 MB kept; the model map 4 817 positions, 3.6 s.
Nothing else is kept or recomputed: the test below only reads it.

:meth:`LookalikeTable.challengers` is the test before a commitment after a kidnapping or a
re-spread: the current scan is scored (sharp model) at each look-alike of the committed place,
carried by the committed pose's own offset from its grid position and heading, searched on a
grid around it; the committed place is searched the same way. Each look-alike that fits within
``lookalike_margin_llr`` of it is returned: the filter keeps them as rivals (mcl/rivals.py,
with their particles) and commits to nothing until the scans tell them apart.
"""

from __future__ import annotations

import math
import threading
import weakref

import numpy as np

from mikes.geometry import Pose, wrap_angle
from mikes.params import MclParams
from mikes.raycast import cast

#: The grid of positions (mm) and the clearance a position needs from the walls; a bigger
#: building gets a coarser grid, so that the pairs compared stay bounded (about MAX_POSITIONS²).
STEP_MM = 300.0
MAX_POSITIONS = 6000
CLEARANCE_MM = 200.0
#: Signature: ranges in this many map directions, evenly spread.
DIRECTIONS = 36
#: Two ranges agree within TOL_MM + TOL_FRAC · the shorter one (grid offsets of up to half a
#: diagonal, and rays that graze a wall, move a range a lot).
TOL_MM = 350.0
TOL_FRAC = 0.15
#: Positions look alike when this share of the directions agrees ...
SHARE = 0.75
#: ... and they are this far apart: beyond the rivals' grid around a place (NEAR_MM, the
#: look-alikes whose offset is off the scan's axis, which the rivals' lines miss: 6.1.4 tuning
#: seed 8345, a copy 6.0 m along and 0.7 m across a skewed axis) and beyond the lidar's range
#: (FAR_MM: the other wing).
NEAR_MM = 3000.0
FAR_MM = 8000.0
#: Look-alikes kept per position in the two bands, at least SEPARATE_MM apart from each other,
#: best first (the truncated mean error of the ranges); PREFILTER candidates per position and
#: band are tested.
KEEP_NEAR = 4
KEEP = 8
SEPARATE_MM = 1500.0
PREFILTER = 128
#: Most floats the pairwise comparison holds at once (1 MB each for its temporaries).
BLOCK_ELEMENTS = 1 << 18
#: The online search around a look-alike: a grid of COARSE_CELLS half-cells of the table's
#: grid either way (±450 mm at 150 mm on STEP_MM) at the committed heading, then a finer one
#: around its best point in position and heading.
COARSE_CELLS = 3
FINE_MM, FINE_STEP_MM = 100.0, 50.0
FINE_DEG = 1.0
#: How many look-alikes (best first after the coarse grid) get the finer search.
REFINE = 3

_TABLES: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
_TABLES_LOCK = threading.Lock()


def _grid_poses(x_mm: float, y_mm: float, heading_rad: float, half_mm: float, step_mm: float,
                half_deg: float = 0.0) -> np.ndarray:
    """Poses on a square grid around ``(x, y)`` (±``half_mm``), at the heading and, with
    ``half_deg``, at ±``half_deg`` from it too."""
    g = np.arange(-half_mm, half_mm + 1e-6, step_mm)
    gx, gy = np.meshgrid(g, g)
    heads = [0.0] if half_deg <= 0 else [-half_deg, 0.0, half_deg]
    out = []
    for dh in heads:
        block = np.empty((gx.size, 3))
        block[:, 0] = x_mm + gx.ravel()
        block[:, 1] = y_mm + gy.ravel()
        block[:, 2] = wrap_angle(heading_rad + math.radians(dh))
        out.append(block)
    return np.concatenate(out)


class BuildStoppedError(Exception):
    """A build of :class:`LookalikeTable` stopped when asked (the daemon shutting down)."""


class LookalikeTable:
    """The far look-alikes of a map's corridor positions (see the module's docstring).
    ``stop``: an event checked between blocks of the build (:class:`BuildStoppedError` when set)."""

    def __init__(self, bmap, range_mm: float, stop: threading.Event | None = None) -> None:
        x0, y0, x1, y1 = bmap.bounds_mm
        self.origin_mm = (x0, y0)
        expected = float(getattr(bmap, "corridor_area_m2", 0.0)) * 1e6 / STEP_MM ** 2
        self.step_mm = STEP_MM * max(1.0, math.sqrt(expected / MAX_POSITIONS))
        step = self.step_mm
        self.cols = max(1, int(math.ceil((x1 - x0) / step)))
        self.rows = max(1, int(math.ceil((y1 - y0) / step)))
        gx, gy = np.meshgrid(x0 + (np.arange(self.cols) + 0.5) * step,
                             y0 + (np.arange(self.rows) + 0.5) * step)
        gx, gy = gx.ravel(), gy.ravel()
        ok = np.asarray(bmap.contains(gx, gy), dtype=bool)
        ok[ok] = np.asarray(bmap.distance.lookup(gx[ok], gy[ok])) >= CLEARANCE_MM
        #: (n, 2) the positions; the grid's cell → its position's index (−1: none)
        self.positions = np.column_stack([gx[ok], gy[ok]])
        self.index = np.full(self.rows * self.cols, -1, dtype=np.int32)
        self.index[np.flatnonzero(ok)] = np.arange(int(np.count_nonzero(ok)), dtype=np.int32)
        n = len(self.positions)
        angles = np.arange(DIRECTIONS) * (2.0 * math.pi / DIRECTIONS)
        ranges = cast(bmap.walls_mm, self.positions[:, :1], self.positions[:, 1:],
                      angles[None, :], range_mm).astype(np.float32) if n else np.zeros(
                          (0, DIRECTIONS), np.float32)
        #: (n, KEEP_NEAR + KEEP) indices of each position's look-alikes: those NEAR_MM to
        #: FAR_MM away first, then those beyond, each band best first (−1: none)
        self.alike = np.full((n, KEEP_NEAR + KEEP), -1, dtype=np.int32)
        # Candidates first by the plain squared distance of the signatures (one matrix
        # product per block of rows), the PREFILTER nearest of each band, then the robust test.
        sq = (ranges.astype(np.float64) ** 2).sum(axis=1).astype(np.float32)
        pos = self.positions.astype(np.float32)
        need = int(math.ceil(SHARE * DIRECTIONS))
        take = min(PREFILTER, n)
        block = max(1, BLOCK_ELEMENTS // max(1, n, 2 * take * DIRECTIONS))
        for a in range(0, n, block):
            if stop is not None and stop.is_set():
                raise BuildStoppedError
            b = min(n, a + block)
            d = sq[a:b, None] + sq[None, :] - 2.0 * (ranges[a:b] @ ranges.T)
            d2 = ((pos[a:b, None, :] - pos[None, :, :]) ** 2).sum(axis=2)
            bands = (np.where((d2 > NEAR_MM ** 2) & (d2 <= FAR_MM ** 2), d, np.inf),
                     np.where(d2 > FAR_MM ** 2, d, np.inf))
            for band, (first, keep) in zip(bands, ((0, KEEP_NEAR), (KEEP_NEAR, KEEP)),
                                           strict=True):
                cand = (np.argpartition(band, take - 1, axis=1)[:, :take] if take < n
                        else np.broadcast_to(np.arange(n), band.shape))
                inside = np.isfinite(np.take_along_axis(band, cand, axis=1))
                r = ranges[a:b, None, :]
                other = ranges[cand]
                diff = np.abs(r - other)
                tol = TOL_MM + TOL_FRAC * np.minimum(r, other)
                agree = np.count_nonzero(diff <= tol, axis=2)
                error = np.minimum(diff / tol, 1.0).mean(axis=2)
                ok = inside & (agree >= need)
                for i in range(b - a):
                    c = np.flatnonzero(ok[i])
                    if len(c):
                        order = cand[i, c[np.argsort(error[i, c], kind="stable")]]
                        self.alike[a + i, first:first + keep] = self._distinct(order, keep)

    def _distinct(self, order: np.ndarray, keep: int) -> np.ndarray:
        """Up to ``keep`` of ``order`` (best first), each SEPARATE_MM from those kept before."""
        out = np.full(keep, -1, dtype=np.int32)
        px, py = self.positions[order, 0], self.positions[order, 1]
        for k in range(keep):
            out[k] = order[0]
            far = (px - px[0]) ** 2 + (py - py[0]) ** 2 > SEPARATE_MM ** 2
            order, px, py = order[far], px[far], py[far]
            if not len(order):
                break
        return out

    @classmethod
    def of(cls, bmap, range_mm: float, stop: threading.Event | None = None) -> LookalikeTable:
        """The table of ``bmap`` at this range, built on first use and kept with the map
        (``stop``: see the class)."""
        with _TABLES_LOCK:
            per_map = _TABLES.setdefault(bmap, {})
            table = per_map.get(range_mm)
            if table is None:
                table = per_map[range_mm] = cls(bmap, range_mm, stop)
            return table

    @property
    def nbytes(self) -> int:
        return int(self.positions.nbytes + self.index.nbytes + self.alike.nbytes)

    def lookalikes(self, x_mm: float, y_mm: float) -> np.ndarray:
        """(k, 2) the places that look like ``(x, y)``: its grid position's look-alikes,
        carried by its offset from that position (empty off the grid)."""
        ix = int(math.floor((x_mm - self.origin_mm[0]) / self.step_mm))
        iy = int(math.floor((y_mm - self.origin_mm[1]) / self.step_mm))
        if not (0 <= ix < self.cols and 0 <= iy < self.rows):
            return np.zeros((0, 2))
        i = int(self.index[iy * self.cols + ix])
        if i < 0:
            return np.zeros((0, 2))
        alike = self.alike[i][self.alike[i] >= 0]
        return self.positions[alike] + (np.array([x_mm, y_mm]) - self.positions[i])

    def challengers(self, sensor, corridor, pose: Pose, beams, params: MclParams
                    ) -> list[Pose]:
        """The far look-alikes of ``pose`` that fit ``beams`` within ``lookalike_margin_llr``
        (likelihood_exponent applied) of ``pose``'s own fit, best first (at most REFINE; empty:
        none comes close). Every one that comes close is returned: the best-fitting one need
        not be the true place (a featureless stretch of the committed place's own corridor
        can fit as well and be told apart first). Both are searched alike: a grid around the
        place, then a finer one around its best point; deterministic, so the fits compare on
        equal terms."""
        places = self.lookalikes(pose.x_mm, pose.y_mm)
        if not len(places) or not len(beams):
            return []
        half = 0.5 * self.step_mm
        coarse = np.concatenate([_grid_poses(x, y, pose.heading_rad, COARSE_CELLS * half, half)
                                 for x, y in places])
        ll = sensor.log_likelihood(coarse, beams, coarse=False)
        ll[~corridor.contains(coarse[:, 0], coarse[:, 1])] = -np.inf
        per = len(coarse) // len(places)
        best = ll.reshape(len(places), per).argmax(axis=1)
        score = ll.reshape(len(places), per).max(axis=1)
        order = [k for k in np.argsort(-score, kind="stable")[:REFINE] if np.isfinite(score[k])]
        if not order:
            return []
        centres = [(pose.x_mm, pose.y_mm)] + [tuple(coarse[k * per + best[k], :2])
                                               for k in order]
        fine = np.concatenate([_grid_poses(x, y, pose.heading_rad, FINE_MM, FINE_STEP_MM,
                                           FINE_DEG) for x, y in centres])
        ll = sensor.log_likelihood(fine, beams, coarse=False)
        ll[~corridor.contains(fine[:, 0], fine[:, 1])] = -np.inf
        per = len(fine) // len(centres)
        ll = ll.reshape(len(centres), per)
        bar = float(ll[0].max()) - params.lookalike_margin_llr / params.likelihood_exponent
        out = []
        for k in 1 + np.argsort(-ll[1:].max(axis=1), kind="stable"):
            if float(ll[k].max()) >= bar:
                at = fine[k * per + int(np.argmax(ll[k]))]
                out.append(Pose(float(at[0]), float(at[1]), float(at[2])))
        return out
