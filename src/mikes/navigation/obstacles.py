"""Temporary obstacles: lidar returns that match no mapped wall block grid cells for a while.

(The thesis's future work, issue 5.) Each scan, given the pose, every usable return is put in the
map frame (the lidar sits ``RobotParams.lidar_offset_mm`` ahead of the axle). A return in the
corridor and farther than ``match_distance_mm`` (+ ``match_distance_per_m`` per metre of range)
from every mapped wall (the map's distance field) is an unmapped obstacle: its grid cell is
blocked until ``hold_s`` after it was last seen. Cells a beam passed through freely are cleared
at once (a person who walked on). For the planner the blocked cells are grown by the robot's
radius from the returns themselves, not from their cells: each cell keeps the bounding box of the
returns in it, and a cell is blocked when its centre is within ``RobotParams.radius_mm`` +
``ObstacleParams.clearance_mm`` of that box. On a 250 mm grid, growing whole cells would add up
to a cell and a half to a box (a box in a 1.7 m corridor closed the three free cells there);
the exact distance keeps the gap the robot really fits through. Mapped walls are the grid's own
and never decay; this layer only adds to them.
"""

from __future__ import annotations

import math

import numpy as np

from mikes.geometry import Pose
from mikes.params import ObstacleParams, RobotParams
from mikes.records import Scan

#: The poses an unsure scan is tried at along the corridor are at most this far apart (well
#: below ``ObstacleParams.match_distance_mm``, so no wall slips between two of them).
UNSURE_STEP_MM = 100.0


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
        # bounding box of the returns seen in each raw cell (x0, x1, y0, y1), mm
        self.box_mm = np.zeros((4, self.rows, self.cols))
        self.reach_mm = self.robot.radius_mm + self.p.clearance_mm
        r = int(math.ceil(self.reach_mm / self.cell_mm + 0.5))
        yy, xx = np.mgrid[-r:r + 1, -r:r + 1]
        # the neighbours whose centre can be within reach of a point in the cell
        near = np.hypot(np.maximum(np.abs(xx) - 0.5, 0), np.maximum(np.abs(yy) - 0.5, 0)
                        ) * self.cell_mm < self.reach_mm
        self._offsets = np.column_stack([yy[near], xx[near]])
        self._cache: tuple[float, np.ndarray] | None = None
        #: no cell is held after this time (the latest ``until_s`` set; clearing a cell never
        #: raises it): a scan or a query later than it has nothing to clear or to block
        self._held_until_s = -math.inf
        self._none_blocked = np.zeros((self.rows, self.cols), dtype=bool)
        self._none_blocked.setflags(write=False)
        self.last_points_mm = np.zeros((0, 2))

    def clear(self) -> None:
        self.until_s[:] = -math.inf
        self._held_until_s = -math.inf
        self._cache = None

    def held(self, t_s: float) -> bool:
        """Whether any cell may still be held at ``t_s`` (False: none is)."""
        return self._held_until_s > t_s

    def update(self, pose: Pose, scan: Scan, t_s: float, unsure_rad: float = 0.0,
               unsure_mm: float = 0.0) -> np.ndarray:
        """Add a scan seen from ``pose``; returns the unmapped points (k, 2) in mm.

        ``unsure_mm`` > 0: the pose is known only within ±``unsure_mm`` along ``unsure_rad``
        (map frame, counter-clockwise from +x: a long corridor's direction). A return is then
        unmapped only if it matches no mapped wall at any of the poses so shifted, so a wall
        seen from a place off along the corridor is not drawn as an obstacle; what is unmapped
        is still marked where the pose puts it, next to the believed robot as it was seen."""
        if not self.p.enabled:
            return np.zeros((0, 2))
        a = np.asarray(scan.angles_deg, dtype=np.float64)
        r = np.asarray(scan.ranges_mm, dtype=np.float64)
        ok = scan.usable(self.robot.lidar_rear_sector_deg, self.p.min_range_mm)
        a, r = a[ok], r[ok]
        ox, oy = pose.forward(self.robot.lidar_offset_mm)
        th = pose.heading_rad + np.radians(a)
        dx, dy = np.sin(th), np.cos(th)
        # Free space: cells well before each return (capped at the range used) are cleared
        # (while none is held, there is nothing to clear: a freed cell and an expired one are
        # the same to every later query).
        if self.p.clear_free_space and len(r) and self.held(t_s):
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
        if unsure_mm > 0.0 and len(hx):
            ux, uy = math.cos(unsure_rad), math.sin(unsure_rad)
            n = int(math.ceil(unsure_mm / UNSURE_STEP_MM))
            for shift in np.linspace(-unsure_mm, unsure_mm, 2 * n + 1):
                if not unmapped.any():
                    break
                unmapped &= np.asarray(self.bmap.distance.lookup(
                    hx + shift * ux, hy + shift * uy)) > match
        inside = np.flatnonzero(unmapped)  # only these need the (slower) polygon test
        if inside.size:
            unmapped[inside] = np.asarray(self.bmap.contains(hx[inside], hy[inside]), dtype=bool)
        hx, hy = hx[unmapped], hy[unmapped]
        if len(hx):
            ix, iy = self._cells(hx, hy)
            fresh = self.until_s[iy, ix] <= t_s  # not held: the box starts anew
            b = self.box_mm
            b[0, iy[fresh], ix[fresh]] = b[2, iy[fresh], ix[fresh]] = math.inf
            b[1, iy[fresh], ix[fresh]] = b[3, iy[fresh], ix[fresh]] = -math.inf
            np.minimum.at(b[0], (iy, ix), hx)
            np.maximum.at(b[1], (iy, ix), hx)
            np.minimum.at(b[2], (iy, ix), hy)
            np.maximum.at(b[3], (iy, ix), hy)
            self.until_s[iy, ix] = t_s + self.p.hold_s
            self._held_until_s = max(self._held_until_s, t_s + self.p.hold_s)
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
        """Cells at ``t_s`` whose centre is within the robot's radius + ``clearance_mm`` of an
        unmapped return still held (rows, cols) bool, for
        :meth:`mikes.navigation.planner.Planner.plan`'s ``extra_blocked``."""
        if self._cache is not None and self._cache[0] == t_s:
            return self._cache[1]
        if not self.held(t_s):
            return self._none_blocked  # (read-only)
        raw = self.raw(t_s)
        grown = raw.copy()
        iy, ix = np.nonzero(raw)
        if len(iy):
            x0, x1, y0, y1 = (self.box_mm[k, iy, ix] for k in range(4))
            ty = iy[:, None] + self._offsets[None, :, 0]
            tx = ix[:, None] + self._offsets[None, :, 1]
            on = (ty >= 0) & (ty < self.rows) & (tx >= 0) & (tx < self.cols)
            cx, cy = (tx + 0.5) * self.cell_mm, (ty + 0.5) * self.cell_mm
            dx = np.maximum(np.maximum(x0[:, None] - cx, cx - x1[:, None]), 0.0)
            dy = np.maximum(np.maximum(y0[:, None] - cy, cy - y1[:, None]), 0.0)
            hit = on & (np.hypot(dx, dy) < self.reach_mm)
            grown[ty[hit], tx[hit]] = True
        self._cache = (t_s, grown)
        return grown

    def path_blocked(self, path_mm: np.ndarray, t_s: float,
                     robot_xy: tuple[float, float] | None = None, from_s_mm: float = 0.0) -> bool:
        """Whether the path (waypoints, mm) crosses a temporarily blocked cell within
        ``check_ahead_mm`` ahead of arc length ``from_s_mm``, ignoring the robot's own spot."""
        if not self.held(t_s):
            return False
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
