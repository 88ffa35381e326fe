"""Planner: optimal costs on grids with known answers, goal in the path, clear errors, routes."""

import math

import numpy as np
import pytest

from mikes.errors import MikesError
from mikes.navigation.baseline import baseline_astar
from mikes.navigation.planner import NoPath, PlanError, Planner, plan
from mikes.params import PlannerParams

CELL = 100.0


class Grid:
    """A hand-made grid with the OccupancyGrid interface (cell centres at (i + 0.5) · cell)."""

    def __init__(self, blocked, cell_mm: float = CELL) -> None:
        self.blocked = np.asarray(blocked, dtype=bool)
        self.cell_mm = cell_mm
        self.shape = self.blocked.shape

    def to_cell(self, x_mm, y_mm):
        return (np.floor(np.asarray(x_mm) / self.cell_mm).astype(np.int64),
                np.floor(np.asarray(y_mm) / self.cell_mm).astype(np.int64))

    def to_world(self, ix, iy):
        return ((np.asarray(ix) + 0.5) * self.cell_mm, (np.asarray(iy) + 0.5) * self.cell_mm)


def centre(ix, iy):
    return ((ix + 0.5) * CELL, (iy + 0.5) * CELL)


def from_rows(text: str) -> np.ndarray:
    """'#' blocked, '.' free; the first text line is the top row (highest iy)."""
    rows = [r.strip() for r in text.strip().splitlines()]
    return np.array([[c == "#" for c in r] for r in rows[::-1]])


SHORTEST = PlannerParams(wall_cost_weight=0.0)


def test_open_grid_octile_cost_and_goal_in_path():
    grid = Grid(np.zeros((10, 10), bool))
    path = plan(grid, centre(0, 0), centre(7, 3), SHORTEST)
    assert path.cost == pytest.approx((4 + 3 * math.sqrt(2)) * CELL)
    assert tuple(path.cells[0]) == (0, 0)
    assert tuple(path.cells[-1]) == (7, 3)
    assert path.length_mm == pytest.approx(path.cost)
    # the driving path on an open grid is one straight segment, ending at the goal point
    assert len(path.waypoints_mm) == 2
    assert tuple(path.waypoints_mm[-1]) == centre(7, 3)


def test_wall_with_gap_known_cost():
    blocked = from_rows("""
        .......
        .......
        ###.###
        .......
        .......
    """)
    grid = Grid(blocked)
    path = plan(grid, centre(0, 0), centre(0, 4), SHORTEST)
    # no corner cutting: the gap (3, 2) is entered straight from (3, 1) and left to (3, 3);
    # (0,0) → (3,1) is √2 + 2, the gap 2, (3,3) → (0,4) √2 + 2
    assert path.cost == pytest.approx((6 + 2 * math.sqrt(2)) * CELL)
    assert any(tuple(c) == (3, 2) for c in path.cells)
    assert tuple(path.cells[-1]) == (0, 4)


def test_no_corner_cutting():
    blocked = from_rows("""
        #.
        .#
    """)
    grid = Grid(blocked)
    with pytest.raises(NoPath):
        plan(grid, centre(0, 0), centre(1, 1), SHORTEST)


def test_no_path_is_a_clear_one_line_error():
    blocked = from_rows("""
        ..#..
        ..#..
        ..#..
    """)
    grid = Grid(blocked)
    with pytest.raises(NoPath) as err:
        plan(grid, centre(0, 0), centre(4, 2), SHORTEST)
    assert isinstance(err.value, MikesError)
    assert "no free path" in str(err.value) and "\n" not in str(err.value)


def test_nothing_free_near_the_goal():
    blocked = np.ones((20, 20), bool)
    blocked[:3, :3] = False
    grid = Grid(blocked)
    with pytest.raises(PlanError, match="no free cell within"):
        plan(grid, centre(1, 1), centre(18, 18), PlannerParams(snap_radius_mm=300.0))


def test_blocked_start_and_goal_are_snapped():
    blocked = from_rows("""
        .....
        .###.
        .....
    """)
    grid = Grid(blocked)
    path = plan(grid, centre(1, 1), centre(3, 1), SHORTEST)
    assert not blocked[path.cells[0][1], path.cells[0][0]]
    assert not blocked[path.cells[-1][1], path.cells[-1][0]]
    assert tuple(path.waypoints_mm[0]) == centre(1, 1)  # the driving path starts at the robot


@pytest.mark.parametrize("seed", range(12))
def test_equal_cost_to_the_plain_baseline(seed):
    rng = np.random.default_rng(seed)
    blocked = rng.random((25, 35)) < 0.28
    weight = [0.0, 1.0, 4.0][seed % 3]
    planner = Planner(Grid(blocked), PlannerParams(wall_cost_weight=weight, landmarks=seed % 4),
                      landmarks_xy=[centre(3, 3)])
    free = np.argwhere(~blocked)
    for _ in range(5):
        s = free[rng.integers(len(free))]
        g = free[rng.integers(len(free))] if _ else np.array([3, 3])
        if blocked[g[0], g[1]]:
            continue
        try:
            _, base, _ = baseline_astar(blocked, planner.penalty, weight,
                                        (s[1], s[0]), (g[1], g[0]))
        except NoPath:
            base = None
        try:
            _, fast, _ = planner.search(int(s[0] * 35 + s[1]), int(g[0] * 35 + g[1]))
        except NoPath:
            fast = None
        if base is None:
            assert fast is None
        else:
            assert fast == pytest.approx(base, abs=1e-6)


def test_temporary_obstacles_force_a_detour():
    grid = Grid(np.zeros((7, 9), bool))
    planner = Planner(grid, SHORTEST)
    straight = planner.plan(centre(0, 3), centre(8, 3))
    extra = np.zeros((7, 9), bool)
    extra[1:6, 4] = True
    detour = planner.plan(centre(0, 3), centre(8, 3), extra_blocked=extra)
    assert detour.cost > straight.cost
    assert not any(extra[iy, ix] for ix, iy in detour.cells)
    extra[:, 4] = True
    with pytest.raises(NoPath):
        planner.plan(centre(0, 3), centre(8, 3), extra_blocked=extra)


def test_wall_cost_keeps_the_path_off_the_wall():
    blocked = np.zeros((9, 20), bool)
    blocked[0, :] = blocked[-1, :] = True
    grid = Grid(blocked)
    near = plan(grid, centre(1, 1), centre(18, 1), SHORTEST)
    away = plan(grid, centre(1, 1), centre(18, 1),
                PlannerParams(wall_cost_weight=5.0, wall_cost_distance_mm=400.0))
    assert max(c[1] for c in away.cells) > max(c[1] for c in near.cells)


def test_driving_path_stays_on_free_cells():
    rng = np.random.default_rng(3)
    blocked = rng.random((30, 30)) < 0.25
    blocked[0, 0] = blocked[29, 29] = False
    grid = Grid(blocked)
    planner = Planner(grid, PlannerParams(wall_cost_weight=1.0))
    free = np.argwhere(~blocked)
    checked = 0
    for _ in range(20):
        s, g = free[rng.integers(len(free))], free[rng.integers(len(free))]
        try:
            path = planner.plan(centre(s[1], s[0]), centre(g[1], g[0]))
        except NoPath:
            continue
        checked += 1
        way = path.waypoints_mm
        assert len(way) <= len(path.cells) + 1
        for a, b in zip(way[:-1], way[1:], strict=True):
            t = np.linspace(0, 1, 200)
            ix = np.floor((a[0] + t * (b[0] - a[0])) / CELL).astype(int)
            iy = np.floor((a[1] + t * (b[1] - a[1])) / CELL).astype(int)
            assert not blocked[iy, ix].any()
        assert path.driving_length_mm <= path.length_mm + 1e-6
    assert checked >= 5


def test_multi_stop_route_keeps_order():
    grid = Grid(np.zeros((10, 10), bool))
    planner = Planner(grid, SHORTEST)
    stops = [centre(9, 0), centre(0, 9), centre(9, 9)]
    route = planner.plan_route(centre(0, 0), stops, names=("a", "b", "c"))
    assert route.stops == ("a", "b", "c")
    assert [tuple(leg.cells[-1]) for leg in route.legs] == [(9, 0), (0, 9), (9, 9)]
    assert tuple(route.legs[1].cells[0]) == (9, 0)
    assert route.cost == pytest.approx((9 + 9 * math.sqrt(2) + 9) * CELL)
    way = route.waypoints_mm
    assert tuple(way[0]) == centre(0, 0) and tuple(way[-1]) == centre(9, 9)


def test_plan_cli_json_route_and_clear_errors(capsys):
    import json
    from pathlib import Path

    from mikes.cli import main

    lab = str(Path(__file__).parent / "fixtures" / "maps" / "lab_small.svg")
    assert main(["plan", lab, "--from", "I1", "--via", "wc", "--to", "I2", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["stops"] == ["wc", "I2"] and len(out["legs"]) == 2
    assert out["legs"][0]["to"] == "wc" and out["legs"][1]["from"] == "wc"
    assert main(["plan", lab, "--from", "I1", "--to", "nowhere"]) == 2
    assert "nowhere" in capsys.readouterr().err
