"""The ALT heuristic's landmarks (Goldberg & Harrelson 2005, "A* meets landmarks").

Exact path distances from a few landmark cells, computed once per grid with
``scipy.sparse.csgraph.dijkstra``, give the admissible, consistent bound
``h(n) = max_L |d(L, goal) − d(L, n)|`` (taken with the octile bound). The seed cells (the
doors' goal points) come first, then the free cells nearest the grid's four corners (extreme
points bound the long, whole-building queries well), then ``extra`` more by farthest-point
sampling by path distance. To a landmark the bound is the exact distance.
"""

from __future__ import annotations

import math
from collections import OrderedDict

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

SQRT2 = math.sqrt(2.0)

#: Landmarks used for a goal that is not one: those that bound the start best.
ACTIVE_LANDMARKS = 6
#: heuristics kept (one array over the grid each)
CACHE_SIZE = 16


def octile(x0, y0, x1, y1):
    """The octile distance in cells (8-connected, diagonal steps √2)."""
    dx = np.abs(np.asarray(x0) - x1)
    dy = np.abs(np.asarray(y0) - y1)
    return np.maximum(dx, dy) + (SQRT2 - 1.0) * np.minimum(dx, dy)


class Landmarks:
    """The landmark cells of one grid, their exact distances and the cached heuristics.

    ``graph``: the grid's step costs (n × n, flat cell indices ``iy * cols + ix``);
    ``free_flat`` / ``component_flat``: per cell, free and its connected component.
    """

    def __init__(self, graph: csr_matrix, free_flat: np.ndarray, component_flat: np.ndarray,
                 cols: int, seeds: list[int], extra: int) -> None:
        self.cols = cols
        self._component = component_flat
        cells = list(seeds)
        free_idx = np.flatnonzero(free_flat)
        self.free_idx = free_idx
        if free_idx.size and extra > 0:
            fy, fx = np.divmod(free_idx, cols)
            for key in (fx + fy, fx - fy, -fx + fy, -fx - fy):
                c = int(free_idx[int(np.argmin(key))])
                if c not in cells:
                    cells.append(c)
        sub = graph[free_idx][:, free_idx]  # the graph on the free cells only
        rows_d: list[np.ndarray] = []
        if cells:
            pos = np.searchsorted(free_idx, np.array(cells))
            rows_d = list(dijkstra(sub, directed=True, indices=pos))
        # Farthest-point sampling by path distance: each extra landmark is the free cell
        # farthest from all landmarks so far (unreachable cells first: one per component).
        for _ in range(extra if free_idx.size else 0):
            if rows_d:
                mind = np.min(np.where(np.isfinite(rows_d), rows_d, np.inf), axis=0)
                i = int(np.argmax(mind))
                if mind[i] <= 0:
                    break
            else:
                i = 0
            cells.append(int(free_idx[i]))
            rows_d.append(dijkstra(sub, directed=True, indices=i))
        self.cells = np.array(cells, dtype=np.int64)
        if cells:
            d = np.array(rows_d)  # exact distances from each landmark on the free cells (L, F)
            d[~np.isfinite(d)] = 0.0  # other components: never used (see heuristic)
            self.dist = np.ascontiguousarray(d)
        else:
            self.dist = np.zeros((0, free_idx.size))
        self._row = {int(c): i for i, c in enumerate(cells)}
        self._cache: OrderedDict[int | tuple[int, int], memoryview] = OrderedDict()

    def __len__(self) -> int:
        return len(self.cells)

    def is_landmark(self, cell: int) -> bool:
        return cell in self._row

    def distances(self, from_cells, to_cells) -> np.ndarray:
        """Exact path costs (cells) from landmark cells to any free cells: (len(from), len(to))."""
        rows = np.array([self._row[int(c)] for c in from_cells])
        pos = np.searchsorted(self.free_idx, np.asarray(to_cells))
        return self.dist[rows][:, pos]

    def clear_cache(self) -> None:
        """Forget the cached heuristics (a benchmark times each query's own)."""
        self._cache.clear()

    def heuristic(self, goal: int, start: int | None = None) -> memoryview:
        """Admissible, consistent cost-to-go bound to ``goal`` for every cell (cached).

        To a landmark it is the exact distance. Otherwise the octile distance and the ALT
        bounds of the ``ACTIVE_LANDMARKS`` landmarks that bound ``start`` best (all of them
        when no start is given).
        """
        row = self._row.get(goal)
        key = goal if row is not None or start is None else (goal, start)
        h = self._cache.get(key)
        if h is not None:
            self._cache.move_to_end(key)
            return h
        fi = self.free_idx
        if row is not None:
            hf = self.dist[row]
        else:
            gy, gx = divmod(goal, self.cols)
            hf = octile(fi % self.cols, fi // self.cols, gx, gy)
            if len(self.cells):
                comp = self._component
                use = np.flatnonzero(comp[self.cells] == comp[goal])
                if use.size:
                    gpos = int(np.searchsorted(fi, goal))
                    if start is not None and use.size > ACTIVE_LANDMARKS:
                        spos = int(np.searchsorted(fi, start))
                        gain = np.abs(self.dist[use, gpos] - self.dist[use, spos])
                        use = use[np.argsort(gain)[-ACTIVE_LANDMARKS:]]
                    dg = self.dist[use, gpos]
                    alt = np.abs(self.dist[use] - dg[:, None]).max(axis=0)
                    hf = np.maximum(hf, alt)
        arr = np.zeros(len(self._component))
        arr[fi] = hf
        # Rounding: a hair below the exact bound keeps it admissible in floating point.
        arr = np.ascontiguousarray(arr * (1.0 - 1e-12), dtype=np.float64)
        h = memoryview(arr)
        self._cache[key] = h
        if len(self._cache) > CACHE_SIZE:
            self._cache.popitem(last=False)
        return h
