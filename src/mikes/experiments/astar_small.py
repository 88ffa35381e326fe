"""Experiment 6.2.1, A* on a small hand-made grid (thesis 7.2.1, fig. 7.5).

A grid drawn as text like the thesis's figure: ``#`` blocked, ``.`` free, ``s`` the start, ``c``
the goal ("cieľ"). The planner runs on it (shortest path: no wall term) and the path is printed
as grid cells ``(x, y)`` from the start to the goal — the goal included, which the thesis's
planner dropped — and drawn on the grid with ``+``. Cells are numbered from 1 as in the thesis,
x to the right, y downward in the drawing. Prints the picture, the cell list, its length in cells
and moves, and a JSON object on the last line.
"""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import dataclass, replace

import numpy as np

from mikes.navigation.planner import Planner
from mikes.params import PlannerParams

#: A 16 × 16 grid like fig. 7.5: s top-left, c bottom-right, walls to go around.
GRID = """
s...............
................
.#############..
.............#..
.............#..
.....#######.#..
.....#.......#..
.....#.......#..
.....#..######..
.....#..........
.....#..........
.....########...
................
...........###.#
...........#c...
...........#....
"""


@dataclass(frozen=True, eq=False)
class TextGrid:
    """A grid with the OccupancyGrid interface built from text (1 mm cells, y up)."""

    blocked: np.ndarray
    cell_mm: float = 1.0

    @property
    def shape(self) -> tuple[int, int]:
        return self.blocked.shape

    def to_cell(self, x_mm, y_mm):
        ix = np.floor(np.asarray(x_mm, dtype=float) / self.cell_mm).astype(np.int64)
        iy = np.floor(np.asarray(y_mm, dtype=float) / self.cell_mm).astype(np.int64)
        return (int(ix), int(iy)) if ix.ndim == 0 else (ix, iy)

    def to_world(self, ix, iy):
        x = (np.asarray(ix, dtype=float) + 0.5) * self.cell_mm
        y = (np.asarray(iy, dtype=float) + 0.5) * self.cell_mm
        return (float(x), float(y)) if x.ndim == 0 else (x, y)


def parse(text: str) -> tuple[TextGrid, tuple[int, int], tuple[int, int]]:
    """Text → grid, start and goal as (ix, iy) with iy from the bottom."""
    rows = [r for r in (line.strip() for line in text.strip().splitlines()) if r]
    h = len(rows)
    blocked = np.zeros((h, len(rows[0])), dtype=bool)
    start = goal = None
    for r, line in enumerate(rows):
        iy = h - 1 - r
        for ix, ch in enumerate(line):
            blocked[iy, ix] = ch == "#"
            if ch == "s":
                start = (ix, iy)
            elif ch == "c":
                goal = (ix, iy)
    if start is None or goal is None:
        raise ValueError("the grid needs an s (start) and a c (goal)")
    return TextGrid(blocked), start, goal


def to_thesis(cell: tuple[int, int], rows: int) -> tuple[int, int]:
    """(ix, iy from the bottom) → the thesis's (x, y) counted from 1, y downward."""
    return (int(cell[0]) + 1, rows - int(cell[1]))


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--grid", help="a text file with the grid (# blocked, . free, s, c)")


def run(args: argparse.Namespace, config) -> int:
    text = GRID
    if args.grid:
        with open(args.grid, encoding="utf-8") as f:
            text = f.read()
    grid, start, goal = parse(text)
    params = replace(config.planner if config is not None else PlannerParams(),
                     wall_cost_weight=0.0, snap_radius_mm=0.0, landmarks=0)
    planner = Planner(grid, params)
    path = planner.plan(grid.to_world(*start), grid.to_world(*goal))
    rows = grid.blocked.shape[0]
    cells = [to_thesis(tuple(c), rows) for c in path.cells]
    picture = [["#" if b else "." for b in row] for row in grid.blocked[::-1]]
    for c in path.cells[1:-1]:
        picture[rows - 1 - int(c[1])][int(c[0])] = "+"
    picture[rows - 1 - start[1]][start[0]] = "s"
    picture[rows - 1 - goal[1]][goal[0]] = "c"
    print("\n".join("".join(r) for r in picture))
    print("path: " + ", ".join(f"({x}, {y})" for x, y in cells))
    diag = sum(1 for a, b in zip(path.cells[:-1], path.cells[1:], strict=True)
               if a[0] != b[0] and a[1] != b[1])
    print(f"{len(cells)} cells including start and goal, {len(cells) - 1} moves "
          f"({diag} diagonal), length {path.cost:.3f} cells "
          f"(= {len(cells) - 1 - diag} + {diag}·√2); goal in the path: "
          f"{cells[-1] == to_thesis(goal, rows)}")
    print(json.dumps({
        "experiment": "6.2.1", "start": list(to_thesis(start, rows)),
        "goal": list(to_thesis(goal, rows)), "cells": [list(c) for c in cells],
        "n_cells": len(cells), "moves": len(cells) - 1, "diagonal_moves": diag,
        "length_cells": round(path.cost, 6),
        "check_length": math.isclose(path.cost, len(cells) - 1 - diag + diag * math.sqrt(2)),
        "goal_included": cells[-1] == to_thesis(goal, rows),
    }))
    return 0
