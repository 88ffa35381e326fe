"""Lidar sensor models: the likelihood field (default) and the ray-cast beam model (option).

Likelihood field (Probabilistic Robotics §6.4): a beam's endpoint, put into the map by the
particle's pose and the lidar's mounting offset, scores by its distance ``d`` to the nearest
wall: ``p = z_hit·N(d; 0, σ_hit) + z_random/range_max``. The log of that mixture is tabulated
once per distance-field cell, so an update is one lookup per particle and beam (flat float32
table, integer cell index, ``np.take``), summed over the beams. Max-range and invalid readings
are dropped (as nav2 does); the random component keeps people and clutter from killing good
particles.

Beyond solid walls, and glass doorways
--------------------------------------
The plain likelihood field never asks *how* a beam got to its endpoint: an endpoint in the
middle of the atrium looks as plausible as one in the corridor next to a person. Since the map
is a corridor bounded by walls, an endpoint well outside the corridor (more than two hit sigmas
from any wall) can only be explained by a beam that went through a wall. We score such cells
with ``behind_wall_factor`` times the random density (negative information; 1 turns it off).
Glass doorways are the exception the lidar really has (robot.md: beams pass through glass and
hit something behind, or return nothing): cells outside the corridor within
``glass_room_depth_mm`` of a glass doorway segment may be seen through it, so they keep the
ordinary random density there, and a beam reading past a glass door is not penalised. (A beam
that returns nothing is invalid and dropped; an endpoint on a mapped wall behind the glass
scores as a hit either way.)

Beam model (§6.3): the expected range of every particle × beam is ray cast
(:func:`mikes.raycast.cast`) and the measured range scores under the hit / short / max /
random mixture. Glass: the expected range is cast twice, with and without the glass doorway
segments, and each beam takes the better of the two explanations (reflected by the glass, or
passed through it). It costs a ray cast per particle and beam: for small particle counts.
"""

from __future__ import annotations

import math
import threading
import weakref
from dataclasses import dataclass, field

import numpy as np

from mikes.geometry import in_sector, wrap_angle
from mikes.params import MclParams, RobotParams
from mikes.records import Scan

SQRT_2PI = math.sqrt(2.0 * math.pi)

#: Models with behind-wall cells whose tables are built: a plain model over the same distances
#: uses theirs (LikelihoodFieldModel._donor).
_DONORS: weakref.WeakSet = weakref.WeakSet()
_DONORS_LOCK = threading.Lock()  # the localizer's and the arrival check's threads both look


@dataclass(frozen=True)
class Beams:
    """The beams of one scan used in an update, in the robot frame (float32 arrays of B).

    ``forward_mm``/``right_mm``: the endpoint relative to the axle centre (the lidar's mounting
    offset included); ``angle_rad``: beam direction clockwise from the robot's front;
    ``range_mm``: the measured range; ``is_max``: max-range readings (kept for the beam model
    only).
    """

    forward_mm: np.ndarray
    right_mm: np.ndarray
    angle_rad: np.ndarray
    range_mm: np.ndarray
    is_max: np.ndarray
    lidar_offset_mm: float
    t_s: float = 0.0
    #: Probe points (robot frame, float32) along beams without a return: negative information.
    probe_forward_mm: np.ndarray = field(default_factory=lambda: np.zeros(0, np.float32))
    probe_right_mm: np.ndarray = field(default_factory=lambda: np.zeros(0, np.float32))

    def __len__(self) -> int:
        return int(self.range_mm.shape[0])


def select_beams(scan: Scan, params: MclParams, robot: RobotParams,
                 include_max: bool = False,
                 motion: tuple[float, float, float, float] | None = None) -> Beams:
    """Drop invalid, too short, rear-sector (and, unless asked, max-range) readings, then keep
    ``params.beams`` of the rest spread evenly over them.

    ``motion`` = ``(forward_mm, right_mm, turn_rad, period_s)``: the robot's motion over the
    last ``period_s`` (odometry, since the previous scan). With it every beam is de-skewed into
    the robot's frame at the scan's time stamp: a sample at angle ``a`` was taken
    ``scan_latency_s + (1 − a/360)·sweep`` before the stamp (the lidar turns clockwise from
    0°), where ``sweep`` is the scan's own ``duration_s`` (the time since the previous scan
    when that is unknown: a spinning lidar sweeps all the time), and the robot was then that
    share of the motion behind (constant velocity over the period, small-motion approximation).
    A fast sweep that reports seldom (a few ms every 0.6 s) is thus barely shifted.
    """
    angles = np.asarray(scan.angles_deg, dtype=np.float64)
    ranges = np.asarray(scan.ranges_mm, dtype=np.float64)
    valid = np.isfinite(ranges) & (ranges > 0)
    if len(scan.valid) == len(ranges):
        valid &= np.asarray(scan.valid, dtype=bool)
    front = np.ones(len(ranges), dtype=bool)
    sector = robot.lidar_rear_sector_deg
    if sector and len(sector) == 2 and sector[0] != sector[1]:
        front = ~in_sector(angles, sector)
    is_max = valid & (ranges >= params.range_max_mm)
    ok = valid & front & (ranges >= params.range_min_mm)
    if not include_max:
        ok &= ~is_max
    idx = np.flatnonzero(ok)
    if idx.size > params.beams:
        idx = idx[(np.arange(params.beams) * idx.size) // params.beams]
    # Beams with no return (or beyond the range): the world is open along them.
    open_ = front & (~valid | (is_max & (not include_max)))
    open_idx = np.flatnonzero(open_)
    nr = params.no_return_beams
    if open_idx.size > nr:
        open_idx = open_idx[(np.arange(nr) * open_idx.size) // nr]
    off = robot.lidar_offset_mm

    def skew(sel: np.ndarray):
        """Per selected sample: robot-frame (forward, right, turn) at its time vs the stamp."""
        if motion is None:
            z = np.zeros(len(sel))
            return z, z, z
        fwd, right, turn, period = motion
        period = max(period, 1e-3)
        sweep = period if scan.duration_s is None else max(float(scan.duration_s), 0.0)
        frac = np.mod(angles[sel], 360.0) / 360.0
        k = -(params.scan_latency_s + (1.0 - frac) * sweep) / period
        return k * fwd, k * right, k * turn

    probes = np.asarray(params.no_return_probes_mm, dtype=np.float64)
    # the beams' and the open beams' samples de-skewed together (element by element: the
    # same values as one set after the other), then split
    nb, both = len(idx), np.concatenate([idx, open_idx])
    sf, sr, st = skew(both)
    a = np.radians(angles[both]) + st
    cos_st, sin_st, cos_a, sin_a = np.cos(st), np.sin(st), np.cos(a), np.sin(a)
    # probe-major layout (P, open beams): the model ORs whole probe rows
    pf = (sf[None, nb:] + off * cos_st[None, nb:] + probes[:, None] * cos_a[None, nb:])
    pr = (sr[None, nb:] + off * sin_st[None, nb:] + probes[:, None] * sin_a[None, nb:])
    b = a[:nb]
    r = np.minimum(ranges[idx], params.range_max_mm)
    return Beams(
        forward_mm=(sf[:nb] + off * cos_st[:nb] + r * cos_a[:nb]).astype(np.float32),
        right_mm=(sr[:nb] + off * sin_st[:nb] + r * sin_a[:nb]).astype(np.float32),
        angle_rad=b.astype(np.float32),
        range_mm=r.astype(np.float32),
        is_max=is_max[idx],
        lidar_offset_mm=off,
        t_s=float(scan.t_s),
        probe_forward_mm=pf.ravel().astype(np.float32),
        probe_right_mm=pr.ravel().astype(np.float32),
    )


def segment_distance(px: np.ndarray, py: np.ndarray, seg: np.ndarray) -> np.ndarray:
    """Distance (mm) of points to one segment ``x1, y1, x2, y2``."""
    x1, y1, x2, y2 = (float(v) for v in seg)
    dx, dy = x2 - x1, y2 - y1
    L2 = dx * dx + dy * dy
    t = np.zeros_like(px) if L2 == 0 else np.clip(((px - x1) * dx + (py - y1) * dy) / L2, 0, 1)
    return np.hypot(px - (x1 + t * dx), py - (y1 + t * dy))


class LikelihoodFieldModel:
    """Likelihood field over a distance grid: ``log_likelihood(particles, beams) -> (N,)``.

    ``distance_mm`` is (rows, cols) indexed ``[iy, ix]`` with ``iy`` from the bottom (y up),
    cell ``(ix, iy)`` covering ``[ox + ix·cell, ox + (ix+1)·cell)`` in x (and alike in y).
    ``corridor`` (same shape, bool) marks cells inside the corridor; with it, endpoints beyond
    solid walls score ``behind_wall_factor`` × random. ``glass_segments_mm`` (G, 4) are the
    glass doorways (see the module docstring).

    The hit sigma grows with the range (``hit_sigma_range_frac``): beams fall into the range
    classes cut at ``sigma_class_edges_mm``, each with its own table, and every class has a
    second, coarse table (sigmas × ``global_sigma_scale``) used while the filter is not
    localized: sparse particles during global localization are never exactly at the robot, so
    the field must reward "near" rather than "exact" (annealing). Those wider sigmas need no
    fine cells: the coarse tables have cells ``global_cell_factor`` times larger, each holding
    the log of the mean density over the fine cells it covers (1/factor² of the memory).
    """

    def __init__(self, distance_mm: np.ndarray, cell_mm: float, params: MclParams,
                 origin_mm: tuple[float, float] = (0.0, 0.0),
                 corridor: np.ndarray | None = None,
                 glass_segments_mm: np.ndarray | None = None) -> None:
        d = np.asarray(distance_mm)
        if d.dtype not in (np.float32, np.float64):
            d = d.astype(np.float64)
        self.cell_mm = float(cell_mm)
        self.origin_mm = (float(origin_mm[0]), float(origin_mm[1]))
        self.params = params
        rows, cols = d.shape
        self.rows, self.cols = rows, cols
        self.stride = cols + 2
        self.table_size = (rows + 2) * (cols + 2)
        k = max(1, int(params.global_cell_factor))
        #: per level (fine, coarse): cell side (mm), rows, columns of the tables (ring excluded)
        self.level_grids = ((self.cell_mm, rows, cols),
                            (self.cell_mm * k, -(-rows // k), -(-cols // k)))
        glass = None  # cells that may be seen through a glass doorway
        if corridor is not None and glass_segments_mm is not None and len(glass_segments_mm):
            glass = self.glass_region(d.shape, glass_segments_mm, params.glass_room_depth_mm)
        #: Cells whose random density is scaled by ``behind_wall_factor``.
        self.behind_wall = np.zeros(d.shape, dtype=bool)
        if corridor is not None and params.behind_wall_factor < 1.0:
            behind = ~np.asarray(corridor, dtype=bool) & (d > 2.0 * self.sigma_for(0.0))
            if glass is not None:
                behind &= ~glass
            self.behind_wall = behind
        edges = sorted(params.sigma_class_edges_mm)
        # a laser that reaches farther than the configured classes: more classes, each 1.6×
        # the last, so no beam gets a sigma far from its own range's
        while edges and edges[-1] * 1.6 < params.range_max_mm:
            edges.append(edges[-1] * 1.6)
        self.class_edges_mm = np.asarray(edges, dtype=np.float32)
        uppers = [*self.class_edges_mm.tolist(), params.range_max_mm]
        self.sigmas_mm = [self.sigma_for(r) for r in uppers]
        self.n_classes = len(uppers)
        # What the tables are built from: the distances (the caller's array, not a copy: the
        # daemon's localizer and arrival check share one) and behind_wall.
        self._p_rand = params.z_random / params.range_max_mm
        self._distance_mm = d
        self._tables: list[np.ndarray | None] = [None, None]  # fine, coarse: built on first use
        #: per level, how many of the own tables' values always sum exactly in float64
        #: (:func:`_exact_sum_terms`)
        self._exact_beams = [0, 0]
        #: per level, the model whose tables this one uses instead (see _donor)
        self._borrowed: list[LikelihoodFieldModel | None] = [None, None]
        self._behind_flat: np.ndarray | None = None
        self.coarse = False
        # Negative information: a probe point beyond a solid wall (outside the corridor, not
        # seen through glass, or off the map) along a beam that returned nothing.
        solid_behind = np.ones(d.shape, dtype=bool)
        if corridor is not None:
            solid_behind = ~np.asarray(corridor, dtype=bool)
            if glass is not None:
                solid_behind &= ~glass
        probe = np.ones((rows + 2, cols + 2), dtype=np.uint8)  # off the map: behind a wall
        probe[1:-1, 1:-1] = solid_behind
        self.no_return_log = math.log(params.no_return_weight)
        self.probe_table = probe.ravel() if corridor is not None else None
        self._prep: tuple = (None, [None, None])  # see _prepared
        self._inlier_bound: tuple = (None, None)  # see inlier_fraction
        self._thin: tuple = (None, None)  # see thinned
        self._probe_margin: np.ndarray | None = None  # see probe_margin
        self._probe_points: tuple = (None, None)  # see varying_probes

    def level_table(self, coarse: bool) -> np.ndarray:
        """The flat log-likelihood tables of one level (fine or coarse), one per range class,
        each ``(rows + 2) × (cols + 2)`` of that level (:attr:`level_grids`) with a one-cell
        ring (off the map): float32, built on first use (a model that never runs coarse, like
        the arrival check's, never holds those tables)."""
        level = int(bool(coarse))
        table = self._tables[level]
        if table is None and not self.behind_wall.any() and self._factor(level) == 1:
            donor = self._donor(coarse)
            if donor is not None:  # the same tables but behind walls: borrowed, patched there
                self._borrowed[level] = donor
                return donor.level_table(coarse)
        if table is None:
            p = self.params
            rows, cols = self.rows, self.cols
            scale = p.global_sigma_scale if coarse else 1.0
            f = self._factor(level)
            _, t_rows, t_cols = self.level_grids[level]
            table = np.full((self.n_classes, t_rows + 2, t_cols + 2), math.log(self._p_rand),
                            dtype=np.float32)
            # in blocks of rows: the float64 temporaries stay ~1 MB (not 5 × 7 MB of heap
            # that the allocator keeps after the start)
            step = f * max(1, (1 << 17) // max(cols, 1) // f)
            for r0 in range(0, rows, step):
                d = self._distance_mm[r0:r0 + step].astype(np.float64)
                rand = np.full(d.shape, self._p_rand)
                rand[self.behind_wall[r0:r0 + step]] *= p.behind_wall_factor
                h = -(-d.shape[0] // f)  # table rows of this block
                if f > 1:  # fine cells per coarse cell (fewer at the map's far edges)
                    count = self._block_sum(np.ones(d.shape), f, t_cols)
                for k, sigma0 in enumerate(self.sigmas_mm):
                    if f == 1:
                        values = self._log_p(d, sigma0 * scale, rand)
                    else:
                        values = np.log(np.maximum(self._block_sum(
                            np.exp(self._log_p(d, sigma0 * scale, rand)), f, t_cols)
                            / count, 1e-300))
                    table[k, 1 + r0 // f:1 + r0 // f + h, 1:-1] = values
            table = table.ravel()
            self._tables[level] = table
            self._exact_beams[level] = _exact_sum_terms(table)
            if self.behind_wall.any():
                with _DONORS_LOCK:
                    _DONORS.add(self)
        return table

    def _factor(self, level: int) -> int:
        """Fine cells per table cell side at a level (0 fine, 1 coarse)."""
        return round(self.level_grids[level][0] / self.cell_mm)

    @staticmethod
    def _block_sum(values: np.ndarray, f: int, cols_out: int) -> np.ndarray:
        """Sums of ``values`` (rows, cols) over blocks of f × f cells: (⌈rows/f⌉, cols_out),
        the ragged last blocks summing only what there is."""
        rows, cols = values.shape
        padded = np.zeros((-(-rows // f) * f, cols_out * f))
        padded[:rows, :cols] = values
        return padded.reshape(-1, f, cols_out, f).sum(axis=(1, 3))

    def _log_p(self, d_mm: np.ndarray, sigma_mm, rand: np.ndarray | float) -> np.ndarray:
        """The tables' entry: log of the hit density at distance ``d_mm`` plus the random one
        (float64; the tables hold it as float32)."""
        hit = self.params.z_hit * np.exp(-0.5 * (d_mm / sigma_mm) ** 2) / (sigma_mm * SQRT_2PI)
        return np.log(np.maximum(hit + rand, 1e-300))

    def _donor(self, coarse: bool) -> LikelihoodFieldModel | None:
        """A model with a corridor over the same distance array and sigmas whose tables this
        one (no behind-wall cells) can use: they differ only at the donor's behind-wall cells,
        which :meth:`log_likelihood` recomputes. (The daemon's arrival check and localizer: one
        copy of the fine tables, 4 × 3.5 MB on the lab's map, instead of two.)"""
        with _DONORS_LOCK:
            donors = list(_DONORS)
        for other in donors:
            if (other._distance_mm is self._distance_mm and other.cell_mm == self.cell_mm
                    and other.origin_mm == self.origin_mm and other.sigmas_mm == self.sigmas_mm
                    and other._p_rand == self._p_rand
                    and other.params.z_hit == self.params.z_hit
                    and (not coarse or (other.params.global_sigma_scale
                                        == self.params.global_sigma_scale
                                        and other._factor(1) == 1))
                    and other._tables[int(coarse)] is not None):
                return other
        return None

    def _patch_borrowed(self, values: np.ndarray, idx: np.ndarray, offsets: np.ndarray,
                        coarse: bool) -> None:
        """Entries of ``values`` (looked up at ``idx`` in a donor's tables) that fall on the
        donor's behind-wall cells, recomputed with this model's random density."""
        donor = self._borrowed[int(coarse)]
        cells = idx - offsets  # the cell in the ring layout
        behind = donor.behind_flat[cells]
        if not behind.any():
            return
        r, c = np.nonzero(behind)
        iy, ix = np.divmod(cells[r, c], self.stride)  # behind-wall cells are never the ring
        scale = self.params.global_sigma_scale if coarse else 1.0
        sigma = np.asarray(self.sigmas_mm)[offsets[c] // self.table_size] * scale
        d = self._distance_mm[iy - 1, ix - 1].astype(np.float64)
        values[r, c] = self._log_p(d, sigma, self._p_rand)

    @property
    def behind_flat(self) -> np.ndarray:
        """``behind_wall`` in the tables' ring layout (flat, bool)."""
        if self._behind_flat is None:
            flat = np.zeros((self.rows + 2, self.cols + 2), dtype=bool)
            flat[1:-1, 1:-1] = self.behind_wall
            self._behind_flat = flat.ravel()
        return self._behind_flat

    @property
    def table(self) -> np.ndarray:
        """The fine level's flat tables (:meth:`level_table`)."""
        return self.level_table(False)

    def sigma_for(self, range_mm: float) -> float:
        """Hit sigma (mm) of a beam of this range."""
        p = self.params
        return math.hypot(p.hit_sigma_mm, p.hit_sigma_range_frac * range_mm)

    def beam_offsets(self, beams: Beams, coarse: bool = False) -> np.ndarray:
        """Per-beam offset (int32), in :meth:`level_table` of that level, of the table its
        range class uses."""
        cls = np.searchsorted(self.class_edges_mm, beams.range_mm, side="right")
        _, rows, cols = self.level_grids[int(bool(coarse))]
        return (cls * ((rows + 2) * (cols + 2))).astype(np.int32)

    def glass_region(self, shape: tuple[int, int], glass_segments_mm: np.ndarray,
                     depth_mm: float) -> np.ndarray:
        """Cells within ``depth_mm`` of any glass doorway segment."""
        rows, cols = shape
        xs = self.origin_mm[0] + (np.arange(cols) + 0.5) * self.cell_mm
        ys = self.origin_mm[1] + (np.arange(rows) + 0.5) * self.cell_mm
        gx, gy = np.meshgrid(xs, ys)
        region = np.zeros(shape, dtype=bool)
        for seg in np.asarray(glass_segments_mm, dtype=np.float64).reshape(-1, 4):
            region |= segment_distance(gx, gy, seg) <= depth_mm
        return region

    def endpoint_cells(self, particles: np.ndarray, beams: Beams,
                       points: tuple[np.ndarray, np.ndarray] | None = None,
                       coarse: bool = False) -> np.ndarray:
        """Flat table indices (N, B) int32 of every particle's beam endpoints (or of the given
        robot-frame ``points`` (forward_mm, right_mm)) in one level's tables."""
        if points is None:
            return self._cells(self._frame(particles, coarse), beams.forward_mm,
                               beams.right_mm, coarse, self._prepared(beams, coarse)[1])
        return self._cells(self._frame(particles, coarse), *points, coarse)

    def _frame(self, particles: np.ndarray, coarse: bool,
               sin_cos: tuple[np.ndarray, np.ndarray] | None = None
               ) -> tuple[np.ndarray, np.ndarray]:
        """The particles' side of :meth:`endpoint_cells` (position in cells, sine and cosine of
        the heading), which the beams' and the probes' endpoints share (``sin_cos``: the
        headings' sines and cosines, float64, when the caller has them)."""
        n = particles.shape[0]
        inv = 1.0 / self.level_grids[int(bool(coarse))][0]
        if sin_cos is None:
            h = particles[:, 2]
            sin_cos = np.sin(h), np.cos(h)
        s = sin_cos[0].astype(np.float32)
        c = sin_cos[1].astype(np.float32)
        # Endpoint in cells, shifted by one for the ring: x = px + f·sin h + r·cos h,
        # y = py + f·cos h − r·sin h, done as two (N,3)@(3,B) products.
        px = np.empty((n, 3), dtype=np.float32)
        px[:, 0] = (particles[:, 0] - self.origin_mm[0]) * inv + 1.0
        px[:, 1] = s
        px[:, 2] = c
        py = np.empty((n, 3), dtype=np.float32)
        py[:, 0] = (particles[:, 1] - self.origin_mm[1]) * inv + 1.0
        py[:, 1] = c
        py[:, 2] = -s
        return px, py

    def _points(self, fwd: np.ndarray, right: np.ndarray, coarse: bool) -> np.ndarray:
        """The robot-frame points' side of :meth:`_cells`: (3, B) float32 rows 1, forward and
        right in cells of the level."""
        inv = 1.0 / self.level_grids[int(bool(coarse))][0]
        m = np.empty((3, len(fwd)), dtype=np.float32)
        m[0] = 1.0
        m[1] = fwd * np.float32(inv)
        m[2] = right * np.float32(inv)
        return m

    def _prepared(self, beams: Beams, coarse: bool) -> tuple[np.ndarray, np.ndarray,
                                                             np.ndarray | None]:
        """Per scan and level, what every lookup with ``beams`` shares: the beams'
        :meth:`beam_offsets` and :meth:`_points`, and the probes' points (fine level). Kept for
        the last ``beams`` seen (an update looks up its scan's beams for the cloud, the inlier
        checks and the rivals' searches)."""
        level = int(bool(coarse))
        cache = self._prep  # (beams, per level): replaced whole, read once (threads)
        if cache[0] is not beams:
            cache = (beams, [None, None])
            self._prep = cache
        prep = cache[1][level]
        if prep is None:
            probes = None
            if len(beams.probe_forward_mm):
                probes = self._points(beams.probe_forward_mm, beams.probe_right_mm, False)
            prep = (self.beam_offsets(beams, coarse),
                    self._points(beams.forward_mm, beams.right_mm, coarse), probes)
            cache[1][level] = prep
        return prep

    def _cells(self, frame: tuple[np.ndarray, np.ndarray], fwd: np.ndarray, right: np.ndarray,
               coarse: bool, points: np.ndarray | None = None) -> np.ndarray:
        """:meth:`endpoint_cells` from a :meth:`_frame` of the same level (``points``: the
        :meth:`_points` of ``fwd``, ``right`` when at hand)."""
        px, py = frame
        _, rows, cols = self.level_grids[int(bool(coarse))]
        m = self._points(fwd, right, coarse) if points is None else points
        ix = (px @ m).astype(np.int32)
        iy = (py @ m).astype(np.int32)
        # Negative indices become huge as uint32, so one minimum clamps both ends to the ring.
        np.minimum(ix.view(np.uint32), cols + 1, out=ix.view(np.uint32))
        np.minimum(iy.view(np.uint32), rows + 1, out=iy.view(np.uint32))
        iy *= cols + 2
        iy += ix
        return iy

    def inlier_fraction(self, pose: np.ndarray, beams: Beams) -> float:
        """Share of the beams whose endpoint, from ``pose`` ``[x_mm, y_mm, heading_rad]``, lies
        within two (fine) hit sigmas of a wall: how well the map explains the scan there."""
        if len(beams) == 0:
            return 0.0
        idx = self.endpoint_cells(np.asarray(pose, dtype=np.float64).reshape(1, 3), beams)[0]
        iy, ix = np.divmod(idx, self.stride)  # in the ring layout: the ring is off the map, far
        iy -= 1
        ix -= 1
        # on the map: 0 ≤ ix < cols and 0 ≤ iy < rows (the ring's −1 is huge as unsigned)
        on_map = (ix.view(np.uint32) < self.cols) & (iy.view(np.uint32) < self.rows)
        cache = self._inlier_bound  # (beams, 2 hit sigmas per beam): replaced whole (threads)
        if cache[0] is not beams:
            cache = (beams, 2.0 * np.hypot(self.params.hit_sigma_mm,
                                           self.params.hit_sigma_range_frac
                                           * beams.range_mm.astype(np.float64)))
            self._inlier_bound = cache
        near = self._distance_mm[iy[on_map], ix[on_map]] <= cache[1][on_map]
        return np.count_nonzero(near) / len(beams)

    #: Endpoints (particles × beams) looked up per pass: the particles go in chunks of this
    #: many lookups, so the temporaries stay in the processor's cache. 2¹⁷: the usual 2000
    #: particles × 60 beams in one pass (same CPU time as two of 2¹⁶, half the numpy calls,
    #: each of which lets another thread take the interpreter lock).
    CHUNK_ELEMENTS = 1 << 17

    def thinned(self, beams: Beams) -> tuple[Beams, float, float]:
        """The coarse model's beams: ``coarse_beams`` of them and the same share of the
        no-return beams, spread evenly, with the factors that scale their sums up to all
        (:attr:`MclParams.coarse_beams`); ``beams`` itself when there are no more."""
        want = self.params.coarse_beams
        b = len(beams)
        if want <= 0 or b <= want:
            return beams, 1.0, 1.0
        cache = self._thin
        if cache[0] is beams:
            return cache[1]
        keep = (np.arange(want) * b) // want
        n_probes = len(self.params.no_return_probes_mm)
        n_open = len(beams.probe_forward_mm) // n_probes if n_probes else 0
        pf, pr, p_scale = beams.probe_forward_mm, beams.probe_right_mm, 1.0
        if n_open:
            m = max(1, round(n_open * want / b))
            cols = (np.arange(m) * n_open) // m
            pf = pf.reshape(n_probes, n_open)[:, cols].ravel()
            pr = pr.reshape(n_probes, n_open)[:, cols].ravel()
            p_scale = n_open / m
        sub = Beams(beams.forward_mm[keep], beams.right_mm[keep], beams.angle_rad[keep],
                    beams.range_mm[keep], beams.is_max[keep], beams.lidar_offset_mm, beams.t_s,
                    pf, pr)
        out = (sub, b / want, p_scale)
        self._thin = (beams, out)
        return out

    #: From this many particles on, :meth:`log_likelihood` looks up only the no-return beams
    #: whose probes can score differently between them (:meth:`varying_probes`).
    PROBE_SHORTCUT_MIN = 256

    #: Side, in cells, of the blocks :attr:`probe_margin` keeps one (the least) margin for.
    PROBE_MARGIN_BLOCK = 4

    @property
    def probe_margin(self) -> np.ndarray:
        """Per block of ``PROBE_MARGIN_BLOCK`` × ``PROBE_MARGIN_BLOCK`` cells of
        :attr:`probe_table` (ring layout, (rows, cols) of blocks, uint8): the least, over the
        block's cells, of the Chebyshev distance in cells to the nearest cell of the other
        value (capped at 255), so every cell nearer than that to a cell of the block along
        both axes holds that cell's value. Blocks, not cells: 1/16 of the memory (54 kB on
        the lab's map), a margin at most three cells short. Built on first use."""
        if self._probe_margin is None:
            from scipy import ndimage

            table = self.probe_table.reshape(self.rows + 2, self.cols + 2)
            margin = np.full(table.shape, 255, dtype=np.uint8)
            for value in (0, 1):
                mine = table == value
                d = ndimage.distance_transform_cdt(mine, metric="chessboard")
                d[d < 0] = 255  # (no cell of the other value at all)
                margin[mine] = np.minimum(d[mine], 255)
            k = self.PROBE_MARGIN_BLOCK
            rows, cols = -(-table.shape[0] // k), -(-table.shape[1] // k)
            padded = np.zeros((rows * k, cols * k), dtype=np.uint8)
            padded[:table.shape[0], :table.shape[1]] = margin
            self._probe_margin = padded.reshape(rows, k, cols, k).min(axis=(1, 3))
        return self._probe_margin

    def varying_probes(self, particles: np.ndarray, beams: Beams
                       ) -> tuple[np.ndarray, list[int], int]:
        """The no-return probes that can score differently between ``particles``, and how
        many no-return beams are penalised for every one of them.

        Seen from a pose central to the cloud, a probe point whose cell lies more cells from
        any cell of the other value (:attr:`probe_margin`, its block's) than the point can
        move over the cloud (the positions' half-range, plus its distance from the axle times
        the headings' half-range, plus two cells for the rounding to cells) is in a cell of
        that same value for every particle. A beam with such a probe beyond a wall is
        penalised for all; one with none beyond a wall is penalised where one of its other
        probes is. A tracking cloud's probes are mostly such.

        Returns the probes to look up (indices into the beams' probe points) in layers: the
        first ``layers[0]`` are one probe of each beam that needs a lookup, the next
        ``layers[1]`` a second one of the first ``layers[1]`` of those beams, and so on (a
        beam is penalised if any of its probes in the layers is beyond a wall); and the count
        of beams penalised for all."""
        n_probes = len(self.params.no_return_probes_mm)
        cache = self._probe_points  # (beams, the points in cells and their reach): replaced whole
        if cache[0] is not beams:
            inv = 1.0 / self.cell_mm
            f = beams.probe_forward_mm.astype(np.float64) * inv
            r = beams.probe_right_mm.astype(np.float64) * inv
            cache = (beams, (f, r, np.hypot(f, r)))
            self._probe_points = cache
        f, r, reach_cells = cache[1]
        n_open = len(f) // n_probes
        # (per column: a reduction over axis 0 of the (N, 3) array is several times slower)
        x_lo, x_hi = float(particles[:, 0].min()), float(particles[:, 0].max())
        y_lo, y_hi = float(particles[:, 1].min()), float(particles[:, 1].max())
        h_lo, h_hi = float(particles[:, 2].min()), float(particles[:, 2].max())
        if h_hi - h_lo > math.pi:  # (maybe around ±π: the range of the wrapped differences)
            h0 = float(particles[0, 2])
            dh = wrap_angle(particles[:, 2] - h0)
            h_lo, h_hi = h0 + float(dh.min()), h0 + float(dh.max())
        heading = 0.5 * (h_lo + h_hi)
        inv = 1.0 / self.cell_mm
        moves = (math.hypot(0.5 * (x_hi - x_lo), 0.5 * (y_hi - y_lo)) * inv
                 + reach_cells * (0.5 * (h_hi - h_lo)) + 2.0)
        s, c = math.sin(heading), math.cos(heading)
        cx = (0.5 * (x_lo + x_hi) - self.origin_mm[0]) * inv + 1.0 + (f * s + r * c)
        cy = (0.5 * (y_lo + y_hi) - self.origin_mm[1]) * inv + 1.0 + (f * c - r * s)
        on = (cx >= 0) & (cx < self.cols + 2) & (cy >= 0) & (cy < self.rows + 2)
        iy = np.where(on, cy, 0).astype(np.int64)
        ix = np.where(on, cx, 0).astype(np.int64)
        cells = iy * self.stride + ix
        k = self.PROBE_MARGIN_BLOCK
        margin = self.probe_margin[iy // k, ix // k]
        same = (on & (margin > moves)).reshape(n_probes, n_open)
        behind = self.probe_table[cells].reshape(n_probes, n_open) != 0
        always = (same & behind).any(axis=0)
        look = ~same & ~always  # (probe-major: probe q of beam b at q · n_open + b)
        per_beam = np.count_nonzero(look, axis=0)
        by_count = np.argsort(-per_beam, kind="stable")
        first = np.argsort(~look, axis=0, kind="stable")  # per beam, its looked-up probes first
        layers: list[int] = []
        picks = []
        for layer in range(n_probes):
            k = int(np.count_nonzero(per_beam > layer))
            if not k:
                break
            b = by_count[:k]
            picks.append(first[layer, b] * n_open + b)
            layers.append(k)
        points = np.concatenate(picks) if picks else np.zeros(0, np.int64)
        return points, layers, int(np.count_nonzero(always))

    def log_likelihood(self, particles: np.ndarray, beams: Beams,
                       coarse: bool | None = None,
                       sin_cos: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
        """log p(scan | particle) for every particle, (N,) float64 (0 with no beams); under
        the coarse model from :meth:`thinned` beams. ``sin_cos``: the sines and cosines of
        the particles' headings, when the caller has them (the same values)."""
        n = particles.shape[0]
        out = np.zeros(n, dtype=np.float64)
        if n == 0:
            return out
        coarse = self.coarse if coarse is None else coarse
        b_scale = p_scale = 1.0
        if coarse:
            beams, b_scale, p_scale = self.thinned(beams)
        if len(beams):
            table = self.level_table(coarse)
            borrowed = self._borrowed[int(coarse)] is not None
            offsets, m, _ = self._prepared(beams, coarse)
            chunk = n_chunk = max(1, self.CHUNK_ELEMENTS // len(beams))  # stay in cache
            for a in range(0, n, chunk):
                frame = self._frame(particles[a:a + chunk], coarse, _rows(sin_cos, a, chunk))
                idx = self._cells(frame, beams.forward_mm, beams.right_mm, coarse, m)
                idx += offsets
                values = np.take(table, idx)
                if borrowed:
                    self._patch_borrowed(values, idx, offsets, coarse)
                if len(beams) <= self._exact_beams[int(coarse)] and not borrowed:
                    # the sums are exact in any order: a faster loop gives the same values
                    out[a:a + chunk] = np.einsum("ij->i", values, dtype=np.float64)
                else:
                    out[a:a + chunk] = values.sum(axis=1, dtype=np.float64)
            if b_scale != 1.0:
                out *= b_scale
        if self.probe_table is not None and len(beams.probe_forward_mm):
            m_probes = self._prepared(beams, False)[2]
            n_probes = len(self.params.no_return_probes_mm)
            always = 0  # no-return beams penalised for every particle
            n_open = m_probes.shape[1] // n_probes
            layers = [n_open] * n_probes  # all probes, probe-major
            if n >= self.PROBE_SHORTCUT_MIN:
                points, layers, always = self.varying_probes(particles, beams)
                m_probes = m_probes[:, points]
            weight = np.float64(p_scale * self.no_return_log)
            n_points = m_probes.shape[1]
            if not n_points:
                out += weight * np.float32(always)  # (the same product as the counts')
                return out
            chunk = max(1, self.CHUNK_ELEMENTS // n_points)
            # all particles in one pass of each (the usual count), on the fine level: the
            # probes reuse the beams' frame (the same arrays from the same input)
            shared = frame if len(beams) and not coarse and n <= min(chunk, n_chunk) else None
            for a in range(0, n, chunk):
                idx = self._cells(shared if shared is not None
                                  else self._frame(particles[a:a + chunk], False,
                                                   _rows(sin_cos, a, chunk)), None, None,
                                  False, m_probes)
                # a beam is penalised once, whichever of its probes lie beyond a wall
                hit = np.take(self.probe_table, idx)
                any_hit = hit[:, :layers[0]].copy()
                at = layers[0]
                for width in layers[1:]:
                    any_hit[:, :width] |= hit[:, at:at + width]
                    at += width
                # (counts below 2²⁴: exact in float32 in any order, and faster than a sum)
                counts = any_hit.astype(np.float32) @ np.ones(any_hit.shape[1], np.float32)
                if always:
                    counts += np.float32(always)
                out[a:a + chunk] += weight * counts
        return out


def _exact_sum_terms(values: np.ndarray) -> int:
    """How many of ``values`` (float32) always sum exactly in float64, in any order: every
    value is a whole multiple of the float32 spacing at the smallest nonzero magnitude, so a
    sum is exact while its magnitude stays below 2⁵³ of those spacings (0: no such bound)."""
    if not values.size:
        return 0
    lo, hi = float(values.min()), float(values.max())  # (no temporaries of the table's size)
    if not (math.isfinite(lo) and math.isfinite(hi)) or lo <= 0.0 <= hi:
        return 0  # (values of both signs, or zeros: not worth the search for the smallest)
    smallest, largest = min(abs(lo), abs(hi)), max(abs(lo), abs(hi))
    if smallest < 2.0 ** -126:  # subnormal: no whole spacing to count in
        return 0
    spacing = 2.0 ** (math.frexp(smallest)[1] - 24)  # float32's at the smallest magnitude
    return int(min(2.0 ** 53 * spacing / largest, 1 << 30))


def _rows(pair: tuple[np.ndarray, np.ndarray] | None, a: int, n: int
          ) -> tuple[np.ndarray, np.ndarray] | None:
    """Rows ``a`` to ``a + n`` of both arrays of ``pair`` (None stays None)."""
    return None if pair is None else (pair[0][a:a + n], pair[1][a:a + n])


def refined_distance_field(bmap, margin_mm: float = 1000.0,
                           wall_sample_mm: float = 5.0) -> tuple[np.ndarray, float, tuple]:
    """The map's distance field, padded by ``margin_mm`` on every side and exact near walls.

    Built with the map model's own builder (same cell and cap as ``bmap.distance``) on the map
    grown by the margin, so endpoints just beyond the outer walls still see them; cells closer
    than 500 mm to a wall get the exact distance from their centre to the nearest wall (KD-tree
    over points every ``wall_sample_mm`` along the walls) instead of the cell-centre distance.
    Returns ``(values_mm, cell_mm, origin_mm)``, the values float32.
    """
    from scipy.spatial import cKDTree

    from mikes.mapmodel import build_distance_field, sample_segments
    from mikes.params import MapParams

    cell = float(bmap.distance.cell_mm)
    cap = float(bmap.distance.max_mm)
    walls = np.asarray(bmap.walls_mm, dtype=np.float64).reshape(-1, 4)
    mp = MapParams(distance_field_cell_mm=cell, distance_field_max_mm=cap)
    ox, oy = getattr(bmap, "origin_mm", (0.0, 0.0))  # the map area's lower-left corner
    corner = (float(ox) - margin_mm, float(oy) - margin_mm)
    df = build_distance_field(walls, bmap.width_mm + 2 * margin_mm,
                              bmap.height_mm + 2 * margin_mm, mp, corner)
    values = np.array(df.values_mm, dtype=np.float64)
    refine = min(500.0, cap)
    iy, ix = np.nonzero(values < refine)
    if len(walls) and iy.size:
        tree = cKDTree(sample_segments(walls, wall_sample_mm))
        q = np.column_stack([corner[0] + (ix + 0.5) * cell, corner[1] + (iy + 0.5) * cell])
        d, _ = tree.query(q, distance_upper_bound=refine + 2 * cell)
        values[iy, ix] = np.minimum(d, cap)
    # float32: a millimetre field needs no more, and the daemon keeps it (half the memory)
    return values.astype(np.float32), cell, corner


class BeamModel:
    """Ray-cast beam model with glass doorways: ``log_likelihood(particles, beams) -> (N,)``."""

    def __init__(self, walls_mm: np.ndarray, params: MclParams,
                 glass_mask: np.ndarray | None = None) -> None:
        self.walls = np.asarray(walls_mm, dtype=np.float64).reshape(-1, 4)
        self.params = params
        self.walls_no_glass = None
        if glass_mask is not None and np.any(glass_mask):
            self.walls_no_glass = self.walls[~np.asarray(glass_mask, dtype=bool)]

    def _log_p(self, z: np.ndarray, expected: np.ndarray) -> np.ndarray:
        p = self.params
        zmax = p.range_max_mm
        hit = p.z_hit * np.exp(-0.5 * ((z - expected) / p.hit_sigma_mm) ** 2) / (
            p.hit_sigma_mm * SQRT_2PI)
        lam = 1.0 / 1000.0  # short readings: exponential with a 1 m scale
        short = np.where(z < expected, p.z_short * lam * np.exp(-lam * z), 0.0)
        mx = np.where(z >= zmax, p.z_max, 0.0)
        rand = np.where(z < zmax, p.z_random / zmax, 0.0)
        return np.log(hit + short + mx + rand + 1e-300)

    def log_likelihood(self, particles: np.ndarray, beams: Beams) -> np.ndarray:
        from mikes.raycast import cast

        n = particles.shape[0]
        if len(beams) == 0 or n == 0:
            return np.zeros(n)
        h = particles[:, 2:3]
        off = beams.lidar_offset_mm
        ox = particles[:, 0:1] + off * np.sin(h)
        oy = particles[:, 1:2] + off * np.cos(h)
        ang = h + beams.angle_rad.astype(np.float64)[None, :]
        z = np.broadcast_to(beams.range_mm.astype(np.float64)[None, :], ang.shape)
        zmax = self.params.range_max_mm
        ll = self._log_p(z, cast(self.walls, ox, oy, ang, zmax))
        if self.walls_no_glass is not None:
            ll = np.maximum(ll, self._log_p(z, cast(self.walls_no_glass, ox, oy, ang, zmax)))
        return ll.sum(axis=1)
