"""The plain A* the planner benchmark measures against: same costs, textbook heapq A*."""

from __future__ import annotations

import heapq
import math

import numpy as np

from mikes.navigation.planner import MOVES, SQRT2
from mikes.navigation.route import NoPath


def baseline_astar(blocked: np.ndarray, penalty: np.ndarray, weight: float,
                   start: tuple[int, int], goal: tuple[int, int]) -> tuple[list, float, int]:
    """Plain heapq A* with the octile heuristic on ``blocked[iy, ix]``: (cells, cost, expanded).

    Neighbours, corner checks and step costs are computed per expansion, as a textbook A* does.
    Costs in cells; the same cost model as :class:`Planner`.
    """
    rows, cols = blocked.shape
    blk = blocked.tolist()
    pen = penalty.tolist()
    gx, gy = goal

    def h(x: int, y: int) -> float:
        dx, dy = abs(x - gx), abs(y - gy)
        return max(dx, dy) + (SQRT2 - 1.0) * min(dx, dy)

    g = {start: 0.0}
    parent = {start: None}
    closed = set()
    heap = [(h(*start), start)]
    expanded = 0
    while heap:
        _, node = heapq.heappop(heap)
        if node == goal:
            path = [node]
            while parent[node] is not None:
                node = parent[node]
                path.append(node)
            return path[::-1], g[goal], expanded
        if node in closed:
            continue
        closed.add(node)
        expanded += 1
        x, y = node
        for dx, dy, length in MOVES:
            nx, ny = x + dx, y + dy
            if not (0 <= nx < cols and 0 <= ny < rows) or blk[ny][nx]:
                continue
            if dx and dy and (blk[y][nx] or blk[ny][x]):
                continue
            ng = g[node] + length * (1.0 + weight * 0.5 * (pen[y][x] + pen[ny][nx]))
            if ng < g.get((nx, ny), math.inf):
                g[(nx, ny)] = ng
                parent[(nx, ny)] = node
                heapq.heappush(heap, (ng + h(nx, ny), (nx, ny)))
    raise NoPath(f"no free path from cell {start} to cell {goal}")
