"""Temporary obstacles: lidar returns that match no mapped wall block grid cells for a while.

(The thesis's future work, issue 5.) Each scan, given the pose, every usable return is put in the
map frame (the lidar sits ``RobotParams.lidar_offset_mm`` ahead of the axle). A return in the
corridor and farther than ``match_distance_mm`` (+ ``match_distance_per_m`` per metre of range)
from every mapped wall (the map's distance field) is an unmapped obstacle: its grid cell is
blocked until ``hold_s`` after it was last seen. Cells a beam passed through freely are cleared
at once (a person who walked on). The blocked cells are grown by the robot's radius for the
planner. Mapped walls are the grid's own and never
decay; this layer only adds to them.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import ndimage

from mikes.geometry import Pose
from mikes.params import ObstacleParams, RobotParams
from mikes.records import Scan


class ObstacleLayer:
    """The temporary-obstacle layer over a map's planner grid (pure: explicit times)."""

    def __init__(self, bmap, params: ObstacleParams | None = None,
                 robot: RobotParams | None = None) -> None:
        self.bmap = bmap
        self.grid = bmap.grid
        self.p = params or ObstacleParams()
        self.robot = robot or RobotParams()
        self.rows, self.cols = self.grid.blocked.shape
        self.cell_mm = float(self.grid.cell_mm)
        self.until_s = np.full((self.rows, self.cols), -math.inf)  # raw cells: blocked until
        r = int(math.ceil(self.robot.radius_mm / self.cell_mm - 1e-9))
        yy, xx = np.mgrid[-r:r + 1, -r:r + 1]
        # a cell is grown into when the robot's centre there would be within the radius of it
        self._kernel = np.hypot(np.maximum(np.abs(xx) - 0.5, 0), np.maximum(np.abs(yy) - 0.5, 0)
                                ) * self.cell_mm < self.robot.radius_mm
        self._cache: tuple[float, np.ndarray] | None = None
        self.last_points_mm = np.zeros((0, 2))

    def clear(self) -> None:
        self.until_s[:] = -math.inf
        self._cache = None

    def update(self, pose: Pose, scan: Scan, t_s: float) -> np.ndarray:
        """Add a scan seen from ``pose``; returns the unmapped points (k, 2) in mm."""
        if not self.p.enabled:
            return np.zeros((0, 2))
        a = np.asarray(scan.angles_deg, dtype=np.float64)
        r = np.asarray(scan.ranges_mm, dtype=np.float64)
        ok = scan.usable(self.robot.lidar_rear_sector_deg, self.p.min_range_mm)
        a, r = a[ok], r[ok]
        ox, oy = pose.forward(self.robot.lidar_offset_mm)
        th = pose.heading_rad + np.radians(a)
        dx, dy = np.sin(th), np.cos(th)
        # Free space: cells well before each return (capped at the range used) are cleared.
        if self.p.clear_free_space and len(r):
            reach = np.minimum(r, self.p.max_range_mm) - self.cell_mm
            steps = np.arange(0.5 * self.cell_mm, self.p.max_range_mm, 0.5 * self.cell_mm)
            m = steps[None, :] < reach[:, None]
            fx = (ox + dx[:, None] * steps[None, :])[m]
            fy = (oy + dy[:, None] * steps[None, :])[m]
            ix, iy = self._cells(fx, fy)
            self.until_s[iy, ix] = -math.inf
        near = r <= self.p.max_range_mm
        hx = ox + dx[near] * r[near]
        hy = oy + dy[near] * r[near]
        # a small heading error displaces far returns more: the match distance grows with range
        match = self.p.match_distance_mm + self.p.match_distance_per_m * r[near] / 1000.0
        unmapped = np.asarray(self.bmap.distance.lookup(hx, hy)) > match
        unmapped &= np.asarray(self.bmap.contains(hx, hy), dtype=bool)
        hx, hy = hx[unmapped], hy[unmapped]
        if len(hx):
            ix, iy = self._cells(hx, hy)
            self.until_s[iy, ix] = t_s + self.p.hold_s
        self._cache = None
        self.last_points_mm = np.column_stack([hx, hy])
        return self.last_points_mm

    def _cells(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        ix, iy = self.grid.to_cell(np.asarray(x), np.asarray(y))
        ix = np.clip(np.asarray(ix), 0, self.cols - 1)
        iy = np.clip(np.asarray(iy), 0, self.rows - 1)
        return ix, iy

    def raw(self, t_s: float) -> np.ndarray:
        """Cells holding an unmapped return still in force at ``t_s`` (rows, cols) bool."""
        return self.until_s > t_s

    def blocked(self, t_s: float) -> np.ndarray:
        """Temporarily blocked cells at ``t_s`` grown by the robot's radius (rows, cols) bool,
        for :meth:`mikes.navigation.planner.Planner.plan`'s ``extra_blocked``."""
        if self._cache is not None and self._cache[0] == t_s:
            return self._cache[1]
        raw = self.raw(t_s)
        grown = ndimage.binary_dilation(raw, structure=self._kernel) if raw.any() else raw
        self._cache = (t_s, grown)
        return grown

    def path_blocked(self, path_mm: np.ndarray, t_s: float,
                     robot_xy: tuple[float, float] | None = None, from_s_mm: float = 0.0) -> bool:
        """Whether the path (waypoints, mm) crosses a temporarily blocked cell within
        ``check_ahead_mm`` ahead of arc length ``from_s_mm``, ignoring the robot's own spot."""
        grown = self.blocked(t_s)
        if not grown.any():
            return False
        pts = _resample(np.asarray(path_mm, dtype=np.float64), 0.25 * self.cell_mm)
        s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(pts, axis=0).T))])
        keep = (s >= from_s_mm) & (s <= from_s_mm + self.p.check_ahead_mm)
        if robot_xy is not None:
            keep &= np.hypot(pts[:, 0] - robot_xy[0], pts[:, 1] - robot_xy[1]) > (
                self.robot.radius_mm + self.cell_mm)
        if not keep.any():
            return False
        ix, iy = self._cells(pts[keep, 0], pts[keep, 1])
        return bool(grown[iy, ix].any())


def _resample(xy: np.ndarray, step_mm: float) -> np.ndarray:
    """Points along a polyline at most ``step_mm`` apart (its vertices included)."""
    if len(xy) < 2:
        return xy.reshape(-1, 2)
    out = [xy[:1]]
    for a, b in zip(xy[:-1], xy[1:], strict=True):
        n = max(int(math.ceil(float(np.hypot(*(b - a))) / step_mm)), 1)
        t = np.arange(1, n + 1)[:, None] / n
        out.append(a + t * (b - a))
    return np.vstack(out)
