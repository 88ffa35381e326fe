"""The daemon's live pictures: three PNGs, replaced atomically, from a state snapshot."""

from __future__ import annotations

import dataclasses

import cairo
import numpy as np

from mikes.config import Config
from mikes.geometry import Pose
from mikes.mapmodel import load_map
from mikes.records import BaseStatus, Scan
from mikes.render.scene import SceneRenderer
from mikes.state import DriverState, Localization, Plan, RobotPose


def test_scene_writes_map_lidar_and_compass(tmp_path):
    cfg = Config()
    cfg = dataclasses.replace(cfg, render=dataclasses.replace(cfg.render,
                                                              output_dir=str(tmp_path)))
    bmap = load_map(cfg.map.path, cfg.map, cfg.robot)
    door = bmap.door("I2")
    pose = Pose(float(door.goal_mm[0]), float(door.goal_mm[1]) - 800.0, 1.5)
    rng = np.random.default_rng(1)
    particles = np.column_stack([rng.normal(pose.x_mm, 200, 500),
                                 rng.normal(pose.y_mm, 200, 500), np.full(500, 1.5)])
    angles = np.linspace(0, 359, 360)
    scan = Scan(1.0, angles, np.full(360, 2000.0), np.full(360, 47, np.uint8),
                np.ones(360, bool))
    snap = {
        "pose": RobotPose(pose, "mcl"),
        "localization": Localization(pose, 80.0, 2.0, True, particles, rng.random(500)),
        "scan": scan,
        "base": BaseStatus(1.0, 0, 0, 0, 0, 0, (0, 0, 0), 0, 90, (0, 0, 0), (0, 0, 0)),
        "plan": Plan(queue=("I2",), path_xy=np.array([[pose.x_mm, pose.y_mm],
                                                      list(door.goal_mm)])),
        "driver": DriverState(mode="driving", eta_s=4.0),
        "trajectory": np.array([[pose.x_mm - 2000, pose.y_mm], [pose.x_mm, pose.y_mm]]),
        "true_pose": Pose(pose.x_mm + 30, pose.y_mm, 1.5),
    }
    renderer = SceneRenderer(bmap, cfg)
    paths = renderer.render(snap)
    renderer.render(snap)  # replaced in place
    assert sorted(p.name for p in paths) == ["compass.png", "lidar.png", "map.png"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["compass.png", "lidar.png", "map.png"]
    for p in paths:
        img = cairo.ImageSurface.create_from_png(str(p))
        assert img.get_width() > 200 and img.get_height() > 200
        assert p.stat().st_mode & 0o044  # readable by a web proxy
    # an empty snapshot (nothing known yet) draws too
    empty = {k: None for k in snap} | {"trajectory": np.zeros((0, 2))}
    renderer.render(empty)
