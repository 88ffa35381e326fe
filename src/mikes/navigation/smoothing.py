"""The driving path of an A* cell chain: line-of-sight shortcuts that keep the path's clearance
from the walls (the planner's grid geometry: ``clearance``, ``cell_mm``, ``cell_of``)."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from mikes.navigation.route import Path, polyline_length

if TYPE_CHECKING:
    from mikes.navigation.planner import Planner


def driving_path(planner: Planner, cells: list[int], cost: float, expanded: int,
                 start_xy: tuple[float, float], goal_xy: tuple[float, float],
                 extra: np.ndarray | None) -> Path:
    """The :class:`Path` of an A* cell chain: start point, line-of-sight corners, goal point."""
    arr = np.array(cells, dtype=np.int64)
    iy, ix = np.divmod(arr, planner.cols)
    cell_xy = np.column_stack(planner.grid.to_world(ix, iy)).astype(float)
    length = polyline_length(cell_xy) * 1.0
    # The driving path: start point, shortcut corners, goal point.
    pts = [np.asarray(start_xy)]
    lead = 0
    if planner.cell_of(*start_xy) != cells[0]:
        pts.append(cell_xy[0])  # snapped start: first drive into the free cell
        lead = 1
    pts.extend(cell_xy[1:-1])
    goal_cell = planner.cell_of(*goal_xy)
    goal_near = math.hypot(goal_xy[0] - cell_xy[-1, 0], goal_xy[1] - cell_xy[-1, 1])
    tail_pts = []
    if goal_cell == cells[-1] or len(cells) == 1:
        tail_pts = [np.asarray(goal_xy)]
    else:
        tail_pts = [cell_xy[-1]]
        if goal_near <= 1.5 * planner.cell_mm:
            tail_pts.append(np.asarray(goal_xy))  # short last hop onto the point itself
    pts.extend(tail_pts[:1])
    pts = np.array(pts, dtype=float)
    way = shortcut(planner, pts, lead, cells, extra)
    if len(tail_pts) > 1:
        way = np.vstack([way, tail_pts[1][None, :]])
    length = polyline_length(cell_xy)
    return Path(
        cells=np.column_stack([ix, iy]),
        cost=float(cost) * planner.cell_mm,
        length_mm=length,
        waypoints_mm=way,
        start_mm=(float(start_xy[0]), float(start_xy[1])),
        goal_mm=(float(goal_xy[0]), float(goal_xy[1])),
        expanded=expanded,
    )

def shortcut(planner: Planner, pts: np.ndarray, lead: int, cells: list[int],
             extra: np.ndarray | None) -> np.ndarray:
    """Line-of-sight simplification of a point chain (greedy, galloping search).

    A shortcut from point i to j is taken when every cell the segment passes is free (and
    not temporarily blocked) and no closer to a wall than the cells of the path it
    replaces; from each kept point the search gallops ahead (2, 4, 8 … points) and then
    bisects, so a path of n cells costs O(corners · log n) segment checks.
    """
    n = len(pts)
    if n <= 2:
        return pts
    clear = planner.clearance
    if extra is not None:
        clear = clear.copy()
        clear.ravel()[extra] = 0.0
    cc = planner.clearance.ravel()[np.asarray(cells)]
    off = 0 if lead == 0 else 1
    pc = cc[np.clip(np.arange(n) - off, 0, len(cells) - 1)]

    # Only the corners of the chain (where its direction changes) can end a shortcut.
    d = np.diff(pts, axis=0)
    turn = np.abs(d[1:, 0] * d[:-1, 1] - d[1:, 1] * d[:-1, 0]) > 1e-6
    turn |= np.einsum("ij,ij->i", d[1:], d[:-1]) <= 0
    cand = sorted({0, lead, n - 1, *(np.flatnonzero(turn) + 1).tolist()})
    cand = [c for c in cand if c >= lead or c == 0]
    m = len(cand)

    def ok(i: int, k: int) -> bool:
        a, b = cand[i], cand[k]
        return visible(planner, pts[a], pts[b], float(pc[a:b + 1].min()), clear)

    out = [pts[0]] if lead == 0 else [pts[0], pts[1]]
    i = cand.index(lead)
    while i < m - 1:
        good, bad, step = i + 1, None, 2
        while good < m - 1:
            k = min(i + step, m - 1)
            if ok(i, k):
                good = k
                step *= 2
            else:
                bad = k
                break
        if bad is not None:
            lo, hi = good, bad
            while hi - lo > 1:
                mid = (lo + hi) // 2
                if ok(i, mid):
                    lo = mid
                else:
                    hi = mid
            good = lo
        if good == i + 1 and not ok(i, good):
            # a corner-to-corner hop that is not clear: follow the chain itself
            out.extend(pts[cand[i] + 1:cand[good] + 1])
        else:
            out.append(pts[cand[good]])
        i = good
    return np.array(out, dtype=float)

def visible(planner: Planner, a: np.ndarray, b: np.ndarray, min_clear: float,
            clear: np.ndarray) -> bool:
    """Whether the segment a→b (mm) passes only cells with clearance ≥ ``min_clear``
    (blocked cells have clearance 0, free ones ≥ 1 cell)."""
    # Every cell the segment enters (a supercover): split it where it crosses the grid
    # lines (cell (ix, iy) covers [ix·c, (ix+1)·c) × [iy·c, (iy+1)·c)) and take the cell
    # of each piece's midpoint.
    c = planner.cell_mm
    ox, oy = getattr(planner.grid, "origin_mm", (0.0, 0.0))
    a = (a[0] - ox, a[1] - oy)  # grid-relative: cell (0, 0) starts at the grid's origin
    b = (b[0] - ox, b[1] - oy)
    ts = [np.array([0.0, 1.0])]
    for k in (0, 1):
        lo, hi = sorted((a[k], b[k]))
        if hi - lo > 1e-9:
            lines = np.arange(math.floor(lo / c) + 1, math.ceil(hi / c)) * c
            ts.append((lines - a[k]) / (b[k] - a[k]))
    t = np.sort(np.concatenate(ts))
    t = 0.5 * (t[:-1] + t[1:])
    x = (a[0] + t * (b[0] - a[0])) // c
    y = (a[1] + t * (b[1] - a[1])) // c
    if x.min() < 0 or y.min() < 0 or x.max() >= planner.cols or y.max() >= planner.rows:
        return False
    ix, iy = x.astype(np.intp), y.astype(np.intp)
    return bool(clear[iy, ix].min() >= max(min_clear, 1.0) - 1e-9)
