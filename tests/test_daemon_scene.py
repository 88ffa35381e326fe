"""The daemon's live pictures: three PNGs, replaced atomically, from a state snapshot."""

from __future__ import annotations

import dataclasses
import time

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


def _render_daemon(tmp_path, **render):
    """What the render thread needs of a daemon: config, map, state, a snapshot, a stop."""
    import threading
    import types

    from mikes.state import SharedState

    cfg = Config()
    cfg = dataclasses.replace(cfg, render=dataclasses.replace(
        cfg.render, output_dir=str(tmp_path), **render))
    bmap = load_map(cfg.map.path, cfg.map, cfg.robot)
    state = SharedState(Pose(23500.0, 41780.0, 1.5))
    d = types.SimpleNamespace(config=cfg, bmap=bmap, state=state,
                              stopping=threading.Event(), failed=[])
    d.module_failed = lambda name, exc: d.failed.append(exc)
    d.backend = types.SimpleNamespace(snapshot_for_render=lambda: {
        "pose": state.pose.get(), "localization": state.localization.get(),
        "scan": state.scan.get().scan, "base": None, "plan": state.plan.get(),
        "driver": state.driver.get(), "trajectory": np.zeros((0, 2)), "true_pose": None})
    return d


def _new_scan(state, t_s):
    from mikes.state import LatestScan

    scan = Scan(t_s, np.linspace(0, 359, 360), np.full(360, 2000.0),
                np.full(360, 47, np.uint8), np.ones(360, bool))
    state.scan.set(LatestScan(scan, state.scan.get().count + 1))


def test_pictures_are_drawn_when_asked_and_only_for_new_data(tmp_path):
    from mikes.daemon.threads import RenderThread

    d = _render_daemon(tmp_path, period_s=3600.0, max_cpu_share=1.0)
    rt = RenderThread(d)
    rt.start()
    try:
        for _ in range(200):  # the first frame: all three files
            if rt.files_written:
                break
            rt.join(0.05)
        assert rt.files_written == 3 and len(rt.frame_log) == 1
        rt.fresh_map(5.0)  # nothing changed: no new frame
        assert len(rt.frame_log) == 1
        _new_scan(d.state, 1.0)
        rt.fresh_map(5.0)  # the page asks: the map alone, of the new data
        assert len(rt.frame_log) == 2 and rt.files_written == 4
        rt.fresh_map(5.0)
        assert len(rt.frame_log) == 2
    finally:
        d.stopping.set()
        rt.stop_waiting()
        rt.join(5.0)
    assert not rt.is_alive() and d.failed == []


def test_pictures_give_way_when_they_would_take_more_than_their_share(tmp_path):
    from mikes.daemon.threads import RenderThread

    d = _render_daemon(tmp_path, period_s=3600.0, max_cpu_share=0.005)
    rt = RenderThread(d)
    rt.setup()  # one frame: the next may start only 200 × its CPU time later
    cpu_ms = rt.frame_log[-1][0]
    _new_scan(d.state, 1.0)
    assert cpu_ms > 0
    started = time.monotonic()
    rt.fresh_map(0.001 * cpu_ms)  # too soon for the share: the old map, at once
    assert time.monotonic() - started < 1.0
    assert len(rt.frame_log) == 1
