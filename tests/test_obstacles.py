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
