"""A* path planning on the occupancy grid (thesis 5.1.2–5.1.3, issue 5).

Method: A* (Hart, Nilsson, Raphael 1968) on the 8-connected grid with exact step lengths (1 and
√2 cells), no corner cutting (a diagonal step needs both orthogonal neighbours free) and an
optional wall-proximity term: a step from cell u to v costs ``len · (1 + w · (p[u] + p[v]) / 2)``
where ``p`` falls linearly from 1 at a wall to 0 at ``wall_cost_distance_mm`` (from a distance
transform, once per grid). Costs are symmetric, so distances from and to a cell are equal.

Speed without giving up optimality (what a per-grid precompute buys):

- a compact neighbour table per grid (each free cell's free neighbours and step costs), so the
  search loop does no bounds, corner or cost arithmetic;
- the ALT heuristic (Goldberg & Harrelson 2005, "A* meets landmarks"): exact distances from a
  few landmark cells, computed once per grid with ``scipy.sparse.csgraph.dijkstra``, give the
  admissible, consistent bound ``h(n) = max_L |d(L, goal) − d(L, n)|`` (taken with the octile
  bound). Door goal points are landmarks, so to a door the bound is exact and A* expands little
  more than the path itself. It is still an A* query: optimal for any start and goal, and
  temporary obstacles (which only lengthen paths) keep the bound admissible.

Cells are ``(ix, iy)`` with ``iy`` from the bottom; the flat index is ``iy * cols + ix``.
World ↔ cell conversion is the grid's own (``grid.to_cell``, ``grid.to_world``).

The planner's results and errors are in :mod:`mikes.navigation.route`, the landmarks and the
heuristic in :mod:`mikes.navigation.landmarks`, the driving path of a cell chain in
:mod:`mikes.navigation.smoothing`, the benchmark's plain A* in :mod:`mikes.navigation.baseline`.
"""

from __future__ import annotations

import heapq
import math
import weakref
from collections.abc import Sequence

import numpy as np
from scipy import ndimage
from scipy.sparse import csr_matrix

from mikes.navigation.landmarks import Landmarks
from mikes.navigation.route import NoPath, Path, PlanError, Route
from mikes.navigation.smoothing import driving_path
from mikes.params import PlannerParams

SQRT2 = math.sqrt(2.0)

#: (dx, dy, length in cells): the 8 moves, orthogonal first.
MOVES: tuple[tuple[int, int, float], ...] = (
    (1, 0, 1.0), (-1, 0, 1.0), (0, 1, 1.0), (0, -1, 1.0),
    (1, 1, SQRT2), (1, -1, SQRT2), (-1, 1, SQRT2), (-1, -1, SQRT2),
)


def wall_penalty(blocked: np.ndarray, cell_mm: float, distance_mm: float) -> np.ndarray:
    """Per-cell wall-proximity penalty in [0, 1]: 1 at a blocked cell, 0 beyond ``distance_mm``."""
    if distance_mm <= 0 or not blocked.any():
        return np.zeros(blocked.shape, dtype=np.float64)
    d_mm = ndimage.distance_transform_edt(~blocked) * cell_mm
    return np.clip(1.0 - d_mm / distance_mm, 0.0, 1.0)


class Planner:
    """A* on one grid with the per-grid precomputation (neighbour table, landmarks, snapping).

    ``grid`` is the MAP helper's ``OccupancyGrid`` (``blocked``, ``cell_mm``, ``to_cell``,
    ``to_world``). ``landmarks_xy`` are extra landmark points in mm (the doors' goal points);
    ``params.landmarks`` more are picked by farthest-point sampling.

    ``wall_distance_mm`` (rows, cols): each cell centre's distance to the nearest mapped wall.
    With it, *tight* cells — blocked only by the walls' inflation (not crossed by a wall nor
    outside), their centre at least ``params.tight_clearance_mm`` from every wall — are
    passable at ``params.tight_cost`` extra per cell. One cell of inflation on a 250 mm grid
    grows a wall by 375–625 mm, more than the robot's 250 mm radius: beside a box in a 1.7 m
    corridor it shut the 0.85 m gap the robot fits through (6.2.3 runs "blocked" with a way
    round of 66–109 m). The robot's real clearance decides there, at a price that keeps
    every other path off them. Start and goal still snap to free cells, and the driving
    path's shortcuts never cross tight cells (their clearance is 0).
    """

    def __init__(
        self,
        grid,
        params: PlannerParams | None = None,
        landmarks_xy: Sequence[Sequence[float]] | np.ndarray | None = None,
        wall_distance_mm: np.ndarray | None = None,
    ) -> None:
        self.grid = grid
        self.params = params or PlannerParams()
        blocked = np.asarray(grid.blocked, dtype=bool)
        self.blocked = blocked
        self.rows, self.cols = blocked.shape
        self.cell_mm = float(grid.cell_mm)
        self.free = ~blocked
        self.tight = np.zeros_like(blocked)
        if wall_distance_mm is not None and self.params.tight_cost > 0:
            walls = np.zeros_like(blocked)
            for name in ("wall_cells", "outside"):
                if getattr(grid, name, None) is not None:
                    walls |= np.asarray(getattr(grid, name), dtype=bool)
            self.tight = blocked & ~walls & (np.asarray(wall_distance_mm)
                                             >= self.params.tight_clearance_mm)
        self.penalty = wall_penalty(blocked, self.cell_mm, self.params.wall_cost_distance_mm)
        self._free_flat = self.free.ravel()
        # 4-connected components equal the planner's connectivity (no corner cutting).
        self.component, _ = ndimage.label(self.free | self.tight)
        self._component_flat = self.component.ravel()
        self.clearance = ndimage.distance_transform_edt(self.free)  # cells to nearest blocked
        self._build_graph()
        self._build_landmarks(landmarks_xy)

    # -- precomputation ------------------------------------------------------------------------

    def _build_graph(self) -> None:
        rows, cols = self.rows, self.cols
        free = self.free | self.tight
        pen = self.penalty
        tight = self.tight.ravel().astype(np.float64) * float(self.params.tight_cost)
        w = float(self.params.wall_cost_weight)
        src_all, dst_all, cost_all = [], [], []
        iy, ix = np.mgrid[0:rows, 0:cols]
        for dx, dy, length in MOVES:
            nx, ny = ix + dx, iy + dy
            ok = free & (nx >= 0) & (nx < cols) & (ny >= 0) & (ny < rows)
            ok[ok] &= free[ny[ok], nx[ok]]
            if dx and dy:
                ok[ok] &= free[iy[ok], nx[ok]] & free[ny[ok], ix[ok]]
            u = (iy * cols + ix)[ok]
            v = (ny * cols + nx)[ok]
            c = length * (1.0 + w * 0.5 * (pen.ravel()[u] + pen.ravel()[v])
                          + 0.5 * (tight[u] + tight[v]))
            src_all.append(u)
            dst_all.append(v)
            cost_all.append(c)
        src = np.concatenate(src_all)
        dst = np.concatenate(dst_all)
        cost = np.concatenate(cost_all)
        n = rows * cols
        self.csgraph = csr_matrix((cost, (src, dst)), shape=(n, n))
        self.csgraph.sort_indices()
        indptr = self.csgraph.indptr.tolist()
        nbs = self.csgraph.indices.tolist()
        costs = self.csgraph.data.tolist()
        empty: tuple = ()
        self.adjacency: list[tuple[tuple[int, float], ...]] = [
            tuple(zip(nbs[a:b], costs[a:b], strict=True)) if b > a else empty
            for a, b in zip(indptr[:-1], indptr[1:], strict=True)
        ]

    def _build_landmarks(self, landmarks_xy) -> None:
        seeds: list[int] = []
        if landmarks_xy is not None and len(landmarks_xy):
            for x, y in np.asarray(landmarks_xy, dtype=float).reshape(-1, 2):
                try:
                    c = self.snap(float(x), float(y))
                except PlanError:
                    continue
                if c not in seeds:
                    seeds.append(c)
        self.landmarks = Landmarks(self.csgraph, self._free_flat, self._component_flat,
                                   self.cols, seeds, int(self.params.landmarks))
        lx = self.landmarks.cells % self.cols
        ly = self.landmarks.cells // self.cols
        self.landmarks_xy = (np.column_stack(self.grid.to_world(lx, ly)) if len(lx)
                             else np.zeros((0, 2)))

    @property
    def landmark_cells(self) -> np.ndarray:
        return self.landmarks.cells

    def heuristic(self, goal: int, start: int | None = None) -> memoryview:
        """Admissible, consistent cost-to-go bound to ``goal`` for every cell (cached; see
        :meth:`Landmarks.heuristic`)."""
        return self.landmarks.heuristic(goal, start)

    # -- cells and snapping --------------------------------------------------------------------

    def cell_of(self, x_mm: float, y_mm: float) -> int | None:
        """Flat index of the cell holding a map point, None outside the grid."""
        ix, iy = self.grid.to_cell(x_mm, y_mm)
        ix, iy = int(ix), int(iy)
        if 0 <= ix < self.cols and 0 <= iy < self.rows:
            return iy * self.cols + ix
        return None

    def centre_of(self, cell: int) -> tuple[float, float]:
        iy, ix = divmod(cell, self.cols)
        x, y = self.grid.to_world(ix, iy)
        return float(x), float(y)

    def snap(
        self, x_mm: float, y_mm: float, component: int | None = None,
        extra: np.ndarray | None = None,
    ) -> int:
        """The free cell nearest the point within ``snap_radius_mm`` (optionally in a component)."""
        c = self.cell_of(x_mm, y_mm)
        if (c is not None and self._free_flat[c]
                and (component is None or self._component_flat[c] == component)
                and (extra is None or not extra[c])):
            return c
        r = int(math.ceil(self.params.snap_radius_mm / self.cell_mm))
        ix, iy = self.grid.to_cell(x_mm, y_mm)
        ix, iy = int(ix), int(iy)
        x0, x1 = max(ix - r, 0), min(ix + r + 1, self.cols)
        y0, y1 = max(iy - r, 0), min(iy + r + 1, self.rows)
        if x0 >= x1 or y0 >= y1:
            gx0, gy0 = getattr(self.grid, "origin_mm", (0.0, 0.0))
            raise PlanError(f"point ({x_mm:.0f}, {y_mm:.0f}) mm is outside the map grid (x "
                            f"{gx0:.0f}…{gx0 + self.cols * self.cell_mm:.0f}, y {gy0:.0f}…"
                            f"{gy0 + self.rows * self.cell_mm:.0f} mm)")
        wy, wx = np.mgrid[y0:y1, x0:x1]
        ok = self.free[y0:y1, x0:x1].copy()
        if component is not None:
            ok &= self.component[y0:y1, x0:x1] == component
        if extra is not None:
            ok &= ~extra.reshape(self.rows, self.cols)[y0:y1, x0:x1]
        cx, cy = self.grid.to_world(wx, wy)
        d = np.hypot(np.asarray(cx) - x_mm, np.asarray(cy) - y_mm)
        d[~ok] = np.inf
        d[d > self.params.snap_radius_mm + 0.5 * SQRT2 * self.cell_mm] = np.inf
        k = int(np.argmin(d))
        if not np.isfinite(d.flat[k]):
            raise PlanError(
                f"no free cell within {self.params.snap_radius_mm:.0f} mm of "
                f"({x_mm:.0f}, {y_mm:.0f}) mm"
            )
        return int(wy.flat[k]) * self.cols + int(wx.flat[k])

    # -- search --------------------------------------------------------------------------------

    def search(self, start: int, goal: int, extra: np.ndarray | None = None,
               ) -> tuple[list[int], float, int]:
        """A* from cell ``start`` to ``goal`` (flat indices): (cells, cost in cells, expanded).

        ``extra`` is an optional flat bool array of temporarily blocked cells (the start and
        goal cells are exempt). Raises :class:`NoPath`.
        """
        if start == goal:
            return [start], 0.0, 0
        if self._component_flat[start] != self._component_flat[goal]:
            raise NoPath(self._no_path_text(start, goal))
        h = self.heuristic(goal, start)
        exact = self.landmarks.is_landmark(goal)  # h is the true distance (no temp. blocks)
        adj = self.adjacency
        cols = self.cols
        # Open list keys: f quantised to 1e-6 cells (floating-point ties become real ties),
        # then h (deeper first). With an exact heuristic (goal is a landmark) f* = h(start) is
        # known, so nodes with f > f* are never pushed: they could not be popped before the goal.
        g = {start: 0.0}
        parent = {start: -1}
        heap = [(int(h[start] * 1e6), h[start], start)]
        push, pop, get = heapq.heappush, heapq.heappop, g.get
        expanded = 0
        if extra is not None and extra.any():
            blk = extra.tolist() if isinstance(extra, np.ndarray) else list(extra)
            blk[start] = False
            blk[goal] = False
        else:
            blk = None
        bound = (h[start] + 1e-6) if exact and blk is None else math.inf
        while heap:
            n = pop(heap)[2]
            if n == goal:
                cells = [n]
                while parent[n] >= 0:
                    n = parent[n]
                    cells.append(n)
                cells.reverse()
                return cells, g[goal], expanded
            gn = g[n]
            if gn < 0:
                continue  # already closed
            g[n] = -1.0 - gn  # closed marker, keeps the value recoverable
            expanded += 1
            if blk is None:
                for nb, c in adj[n]:
                    ng = gn + c
                    old = get(nb)
                    if old is None or (0 <= ng < old):
                        hn = h[nb]
                        f = ng + hn
                        if f <= bound:
                            g[nb] = ng
                            parent[nb] = n
                            push(heap, (int(f * 1e6), hn, nb))
            else:
                nrow = n - n % cols
                ncol = n % cols
                for nb, c in adj[n]:
                    if blk[nb]:
                        continue
                    bcol = nb % cols
                    if bcol != ncol and nb - bcol != nrow and (
                        blk[nrow + bcol] or blk[nb - bcol + ncol]
                    ):
                        continue  # diagonal past a temporary obstacle
                    ng = gn + c
                    old = get(nb)
                    if old is None or (0 <= ng < old):
                        hn = h[nb]
                        f = ng + hn
                        if f <= bound:
                            g[nb] = ng
                            parent[nb] = n
                            push(heap, (int(f * 1e6), hn, nb))
        raise NoPath(self._no_path_text(start, goal))

    def _no_path_text(self, start: int, goal: int) -> str:
        sx, sy = self.centre_of(start)
        gx, gy = self.centre_of(goal)
        return f"no free path from ({sx:.0f}, {sy:.0f}) mm to ({gx:.0f}, {gy:.0f}) mm"

    def plan(
        self,
        start_xy: Sequence[float],
        goal_xy: Sequence[float],
        extra_blocked: np.ndarray | None = None,
    ) -> Path:
        """Plan from a map point to a map point (mm); ``extra_blocked`` (rows, cols) bool cells
        blocked for now (temporary obstacles). Raises :class:`NoPath` / :class:`PlanError`."""
        sx, sy = float(start_xy[0]), float(start_xy[1])
        gx, gy = float(goal_xy[0]), float(goal_xy[1])
        extra = None
        if extra_blocked is not None:
            extra = np.asarray(extra_blocked, dtype=bool).ravel()
            if not extra.any():
                extra = None
        s = self.snap(sx, sy)
        if extra is not None:
            extra = extra.copy()
            extra[s] = False
        gc = self.cell_of(gx, gy)
        if gc is not None and self._free_flat[gc] and (extra is None or not extra[gc]):
            g = gc  # a free goal cell is the goal, reachable or not
        else:
            try:  # a blocked goal moves to the nearest free cell the robot can reach
                g = self.snap(gx, gy, component=int(self._component_flat[s]), extra=extra)
            except PlanError:
                g = self.snap(gx, gy)  # free cells near it, none reachable: NoPath below
        cells, cost, expanded = self.search(s, g, extra)
        return driving_path(self, cells, cost, expanded, (sx, sy), (gx, gy), extra)

    # -- routes --------------------------------------------------------------------------------

    def plan_route(
        self,
        start_xy: Sequence[float],
        stops_xy: Sequence[Sequence[float]],
        names: Sequence[str] = (),
        extra_blocked: np.ndarray | None = None,
    ) -> Route:
        """Visit the stops in the given order; one leg each, from the previous stop's point."""
        if not len(stops_xy):
            raise PlanError("a route needs at least one stop")
        legs = []
        here = (float(start_xy[0]), float(start_xy[1]))
        for stop in stops_xy:
            leg = self.plan(here, stop, extra_blocked)
            legs.append(leg)
            here = (float(stop[0]), float(stop[1]))
        return Route(legs=tuple(legs), stops=tuple(names))


# ---------------------------------------------------------------------------------------------
# Map-level helpers: goals as door names or points, one planner per map / grid.

_PLANNERS: dict[int, tuple[weakref.ref, PlannerParams, Planner]] = {}


def _cached(grid, params: PlannerParams) -> Planner | None:
    hit = _PLANNERS.get(id(grid))
    return hit[2] if hit is not None and hit[0]() is grid and hit[1] == params else None


def planner_for(grid, params: PlannerParams | None = None, landmarks_xy=None,
                wall_distance_mm: np.ndarray | None = None) -> Planner:
    """The cached :class:`Planner` of a grid (built on first use; rebuilt when params change)."""
    params = params or PlannerParams()
    key = id(grid)
    hit = _cached(grid, params)
    if hit is not None:
        return hit
    planner = Planner(grid, params, landmarks_xy, wall_distance_mm)
    try:
        ref = weakref.ref(grid, lambda _r, k=key, cache=_PLANNERS: cache.pop(k, None))
    except TypeError:
        return planner
    _PLANNERS[key] = (ref, params, planner)
    return planner


def planner_for_map(bmap, params: PlannerParams | None = None) -> Planner:
    """The cached planner of a building map, with every door's goal point as a landmark and
    its tight cells (:class:`Planner`) from the map's distance field."""
    params = params or PlannerParams()
    grid = bmap.grid
    hit = _cached(grid, params)
    if hit is not None:
        return hit
    goals = np.array([d.goal_mm for d in bmap.doors], dtype=float).reshape(-1, 2)
    iy, ix = np.mgrid[0:grid.blocked.shape[0], 0:grid.blocked.shape[1]]
    cx, cy = grid.to_world(ix, iy)
    wall_mm = np.asarray(bmap.distance.lookup(np.asarray(cx, dtype=float),
                                              np.asarray(cy, dtype=float)), dtype=float)
    return planner_for(grid, params, goals, wall_mm)


def plan(grid, start_xy: Sequence[float], goal_xy: Sequence[float],
         params: PlannerParams | None = None, extra_blocked: np.ndarray | None = None) -> Path:
    """Plan on a grid from a point to a point (mm). Raises :class:`NoPath` / :class:`PlanError`."""
    return planner_for(grid, params).plan(start_xy, goal_xy, extra_blocked)


def resolve_goal(bmap, goal) -> tuple[tuple[float, float], str]:
    """A goal given as a door name, an ``(x, y)`` pair or an ``"X,Y"`` string → (point, label)."""
    if isinstance(goal, str):
        parts = goal.split(",")
        if len(parts) == 2:
            try:
                x, y = float(parts[0]), float(parts[1])
            except ValueError:
                pass
            else:
                return (x, y), f"({x:.0f}, {y:.0f})"
        door = bmap.door(goal)  # raises UnknownDoor naming close names
        return (float(door.goal_mm[0]), float(door.goal_mm[1])), door.name
    x, y = goal
    return (float(x), float(y)), f"({float(x):.0f}, {float(y):.0f})"


def plan_to(bmap, start, goals: Sequence, params: PlannerParams | None = None,
            extra_blocked: np.ndarray | None = None) -> Route:
    """Plan on a building map from a start (point or door) through goals (doors or points)."""
    if not len(goals):
        raise PlanError("no goal given")
    start_xy, _ = resolve_goal(bmap, start)
    pts, names = [], []
    for goal in goals:
        xy, name = resolve_goal(bmap, goal)
        pts.append(xy)
        names.append(name)
    return planner_for_map(bmap, params).plan_route(start_xy, pts, names, extra_blocked)
