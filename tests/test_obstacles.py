"""Temporary obstacle layer: unmapped returns block cells for a while, mapped walls never."""

from pathlib import Path

import numpy as np
import pytest

from mikes.config import load_config
from mikes.geometry import Pose
from mikes.mapmodel import load_map
from mikes.navigation.obstacles import ObstacleLayer
from mikes.navigation.planner import Planner
from mikes.params import ObstacleParams
from mikes.raycast import cast
from mikes.records import Scan

LAB = Path(__file__).parent / "fixtures" / "maps" / "lab_small.svg"


@pytest.fixture(scope="module")
def lab():
    cfg = load_config(None)
    return cfg, load_map(LAB, cfg.map, cfg.robot)


def box(cx, cy, half):
    x0, x1, y0, y1 = cx - half, cx + half, cy - half, cy + half
    return np.array([[x0, y0, x1, y0], [x1, y0, x1, y1], [x1, y1, x0, y1], [x0, y1, x0, y0]])


def scan_at(bmap, pose: Pose, extra=None, t_s=0.0) -> Scan:
    walls = bmap.walls_mm if extra is None else np.vstack([bmap.walls_mm, extra])
    angles = np.arange(400) * 0.9
    ox, oy = pose.forward(70.0)
    r = cast(walls, ox, oy, pose.heading_rad + np.radians(angles), 8000.0)
    valid = r < 8000.0
    return Scan(t_s, angles, np.where(valid, r, 0.0), np.zeros(400, np.uint8), valid)


POSE = Pose(1200.0, 1200.0, 1.5707963)  # lower corridor, facing +x


def test_mapped_walls_mark_nothing(lab):
    cfg, bmap = lab
    layer = ObstacleLayer(bmap, cfg.obstacles, cfg.robot)
    pts = layer.update(POSE, scan_at(bmap, POSE), 0.0)
    assert len(pts) == 0
    assert not layer.blocked(0.0).any()


def test_a_box_blocks_cells_for_the_hold_time(lab):
    cfg, bmap = lab
    p = ObstacleParams(hold_s=3.0)
    layer = ObstacleLayer(bmap, p, cfg.robot)
    obstacle = box(3000.0, 1200.0, 150.0)
    layer.update(POSE, scan_at(bmap, POSE, obstacle), 0.0)
    raw = layer.raw(0.5)
    ix, iy = bmap.grid.to_cell(2850.0, 1200.0)
    assert raw[iy, ix]
    grown = layer.blocked(0.5)
    assert grown.sum() > raw.sum()  # grown by the robot's radius
    assert not (raw & bmap.grid.walls).any()
    # not seen again: it decays after hold_s; mapped walls stay in the grid
    assert layer.blocked(2.9).any() and not layer.blocked(3.1).any()
    assert bmap.grid.blocked.any()


def test_free_space_clears_a_cell_at_once(lab):
    cfg, bmap = lab
    layer = ObstacleLayer(bmap, ObstacleParams(hold_s=30.0), cfg.robot)
    pose = Pose(6000.0, 1200.0, -1.5707963)  # facing -x: the end wall is in range
    layer.update(pose, scan_at(bmap, pose, box(4000.0, 1200.0, 150.0)), 0.0)
    assert layer.raw(1.0).any()
    layer.update(pose, scan_at(bmap, pose, None, 1.0), 1.0)  # the person walked on
    assert not layer.raw(1.0).any()


def test_path_blocked_and_replanned_around(lab):
    cfg, bmap = lab
    layer = ObstacleLayer(bmap, cfg.obstacles, cfg.robot)
    planner = Planner(bmap.grid, cfg.planner)
    start, goal = (1200.0, 1200.0), (8800.0, 1200.0)
    path = planner.plan(start, goal)
    assert not layer.path_blocked(path.waypoints_mm, 0.0, start)
    layer.update(POSE, scan_at(bmap, POSE, box(3500.0, 1250.0, 200.0)), 0.0)
    assert layer.path_blocked(path.waypoints_mm, 0.0, start)
    detour = planner.plan(start, goal, extra_blocked=layer.blocked(0.0))
    assert not layer.path_blocked(detour.waypoints_mm, 0.0, start)
    assert detour.cost > path.cost


def test_disabled_layer_marks_nothing(lab):
    cfg, bmap = lab
    layer = ObstacleLayer(bmap, ObstacleParams(enabled=False), cfg.robot)
    layer.update(POSE, scan_at(bmap, POSE, box(3000.0, 1200.0, 150.0)), 0.0)
    assert not layer.blocked(0.0).any()


def _corridor(tmp_path, cfg):
    """A 10 m × 1.7 m corridor (the lab's side corridors), one door in its north wall."""
    lines = [(0, 0, 1000, 0, None), (1000, 0, 1000, 170, None), (1000, 170, 545, 170, None),
             (545, 170, 455, 170, "D"), (455, 170, 0, 170, None), (0, 170, 0, 0, None)]
    rows = ['<svg xmlns="http://www.w3.org/2000/svg" width="1000" height="170">']
    for i, (x1, y1, x2, y2, door) in enumerate(lines):
        extra = f' doors="{door}"' if door else ""
        rows.append(f'<line x1="{x1}" y1="{y1}" x2="{x2}" y2="{y2}" lineId="{i}"{extra}/>')
    path = tmp_path / "corridor.svg"
    path.write_text("\n".join(rows + ["</svg>"]), encoding="utf-8")
    return load_map(path, cfg.map, cfg.robot)


def test_a_box_in_a_narrow_corridor_leaves_the_gap_the_robot_fits(tmp_path):
    """A box 0.8 m deep against one wall of a 1.7 m corridor leaves 0.9 m: the robot (0.5 m)
    fits, and the planner finds the way past it; 1.2 m deep leaves 0.5 m: closed."""
    from mikes.navigation.planner import PlanError

    cfg = load_config(None)
    bmap = _corridor(tmp_path, cfg)
    y_wall = min(bmap.walls_mm[:, 1].min(), bmap.walls_mm[:, 3].min())
    planner = Planner(bmap.grid, cfg.planner)
    start, goal = (1500.0, y_wall + 850.0), (8500.0, y_wall + 850.0)
    pose = Pose(start[0], start[1], 1.5707963)  # facing +x
    for depth_mm, passable in ((800.0, True), (1200.0, False)):
        layer = ObstacleLayer(bmap, cfg.obstacles, cfg.robot)
        x0, x1 = 3500.0, 3900.0  # within obstacles.max_range_mm
        y0, y1 = y_wall, y_wall + depth_mm
        obstacle = np.array([[x0, y0, x0, y1], [x0, y1, x1, y1], [x1, y1, x1, y0]])
        layer.update(pose, scan_at(bmap, pose, obstacle), 0.0)
        blocked = layer.blocked(0.0)
        assert blocked.any()
        if passable:
            path = planner.plan(start, goal, extra_blocked=blocked)
            # the way past keeps the body clear of the box
            pts = path.waypoints_mm
            beside = (pts[:, 0] > x0 - 300) & (pts[:, 0] < x1 + 300)
            assert (pts[beside, 1] >= y1 + cfg.robot.radius_mm).all() or not beside.any()
        else:
            with pytest.raises(PlanError):
                planner.plan(start, goal, extra_blocked=blocked)


def test_tight_cells_keep_a_gap_beside_a_box_open_that_the_inflation_shuts(tmp_path):
    """A box 0.9 m deep leaves 0.8 m of a 1.7 m corridor: the walls' one-cell inflation shuts
    it on the 250 mm grid although the robot (0.5 m) fits; the map's planner passes through
    the tight cells there, its centre kept the robot's radius and a margin from the wall and
    the box. 0.5 m left stays closed."""
    import dataclasses

    from mikes.navigation.planner import PlanError, planner_for_map

    cfg = load_config(None)
    bmap = _corridor(tmp_path, cfg)
    y_wall = min(bmap.walls_mm[:, 1].min(), bmap.walls_mm[:, 3].min())
    tight = planner_for_map(bmap, cfg.planner)
    inflated = planner_for_map(bmap, dataclasses.replace(cfg.planner, tight_cost=0.0))
    assert tight.tight.any() and not inflated.tight.any()
    start, goal = (1500.0, y_wall + 850.0), (8500.0, y_wall + 850.0)
    pose = Pose(start[0], start[1], 1.5707963)  # facing +x
    x0, x1 = 3500.0, 3900.0
    for depth_mm, passable in ((900.0, True), (1200.0, False)):
        layer = ObstacleLayer(bmap, cfg.obstacles, cfg.robot)
        y1 = y_wall + depth_mm
        obstacle = np.array([[x0, y_wall, x0, y1], [x0, y1, x1, y1], [x1, y1, x1, y_wall]])
        layer.update(pose, scan_at(bmap, pose, obstacle), 0.0)
        blocked = layer.blocked(0.0)
        with pytest.raises(PlanError):
            inflated.plan(start, goal, extra_blocked=blocked)
        if not passable:
            with pytest.raises(PlanError):
                tight.plan(start, goal, extra_blocked=blocked)
            continue
        way = tight.plan(start, goal, extra_blocked=blocked).waypoints_mm
        t = np.linspace(0.0, 1.0, 50)[:, None]
        pts = np.vstack([a + t * (b - a) for a, b in zip(way[:-1], way[1:], strict=True)])
        # the body (radius 250 mm) clears the box's returns seen and the far wall all the way
        seen = layer.last_points_mm
        to_box = np.hypot(pts[:, None, 0] - seen[None, :, 0], pts[:, None, 1] - seen[None, :, 1])
        assert to_box.min() >= cfg.robot.radius_mm
        assert (pts[:, 1] <= y_wall + 1700.0 - cfg.robot.radius_mm).all()
    # without a box the tight cells cost more than they save: the plan keeps off them
    free_way = tight.plan(start, goal)
    assert free_way.cost == pytest.approx(inflated.plan(start, goal).cost)
