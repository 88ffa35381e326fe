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


def _scene(tmp_path, localized: bool, **changes):
    from mikes.navigation.planner import plan_to

    cfg = dataclasses.replace(Config(), render=dataclasses.replace(Config().render,
                                                                   output_dir=str(tmp_path)))
    bmap = _map(cfg)
    door = bmap.door("I3")
    pose = Pose(float(door.goal_mm[0]), float(door.goal_mm[1]), 3.1)
    route = plan_to(bmap, f"{pose.x_mm},{pose.y_mm}", ["I28", "wc"], cfg.planner)
    legs = [np.asarray(leg.waypoints_mm, dtype=float) for leg in route.legs]
    rng = np.random.default_rng(2)
    spread = 40.0 if localized else 1500.0
    particles = np.column_stack([rng.normal(pose.x_mm, spread, 400),
                                 rng.normal(pose.y_mm, spread, 400), np.full(400, 3.1)])
    angles = np.linspace(0, 359, 360)
    scan = Scan(1.0, angles, np.where(angles < 30, 9500.0, 2000.0),
                np.full(360, 47, np.uint8), np.ones(360, bool))
    snap = {
        "pose": RobotPose(pose, "mcl"),
        "localization": Localization(pose, spread, 3.0, localized, particles,
                                     rng.random(400)),
        "scan": scan,
        "base": BaseStatus(1.0, 0, 0, 0, 0, 0, (0, 0, 0), 0, 178, (0, 0, 0), (0, 0, 0)),
        "plan": Plan(queue=("I28", "wc"), path_xy=legs[0]),
        "later_legs": legs[1:],
        "driver": DriverState(mode="driving", eta_s=60.0),
        "trajectory": legs[0][:2],
        "true_pose": pose,
    } | changes
    return SceneRenderer(bmap, cfg), snap, legs


_MAPS: dict = {}


def _map(cfg):
    if "m" not in _MAPS:
        _MAPS["m"] = load_map(cfg.map.path, cfg.map, cfg.robot)
    return _MAPS["m"]


def _rgb(view, x_mm, y_mm):
    view.surface.flush()
    data = np.frombuffer(view.surface.get_data(), dtype=np.uint8).reshape(
        view.height_px, view.surface.get_stride())
    px, py = view.to_px(x_mm, y_mm)
    b, g, r = data[int(py), int(px) * 4: int(px) * 4 + 3]
    return int(r), int(g), int(b)


def test_legend_lists_only_what_is_drawn_and_keeps_its_layout(tmp_path):
    from mikes.render.scene import PARTICLES, PLAN, POSE, SPREAD, TRUE_POSE

    lost, snap_lost, _ = _scene(tmp_path, localized=False)
    frame_lost = lost.map_view(snap_lost)
    found, snap_found, _ = _scene(tmp_path, localized=True)
    frame_found = found.map_view(snap_found)
    assert {PARTICLES, SPREAD, POSE, TRUE_POSE} <= frame_lost.drawn
    assert PARTICLES not in frame_found.drawn and SPREAD not in frame_found.drawn
    assert TRUE_POSE in frame_found.drawn  # a ring around the estimate: still visible
    assert frame_lost.legend_positions == frame_found.legend_positions  # no reflow
    assert PLAN in frame_found.legend_positions and "door goal point" in \
        frame_found.legend_positions and "outside the building" in frame_found.legend_positions


def test_whole_route_is_drawn_and_the_trajectory_over_the_plan(tmp_path):
    from mikes.render.scene import LATER, LATER_LEGS_COLOUR, TRAJECTORY_COLOUR

    renderer, snap, legs = _scene(tmp_path, localized=True, scan=None)
    view = renderer.map_view(snap)
    assert LATER in view.drawn
    # the middle of the last leg's longest straight piece is drawn in the later-legs colour
    last = legs[-1]
    i = int(np.argmax(np.hypot(*np.diff(last, axis=0).T)))
    mid = (last[i] + last[i + 1]) / 2
    colour = np.array(_rgb(view, *mid)) / 255.0
    assert np.abs(colour - np.array(LATER_LEGS_COLOUR)).max() < 0.12, colour
    # the trajectory lies on the current leg, and it is what shows there
    a, b = legs[0][0], legs[0][1]
    on = a + (b - a) * 0.6
    colour = np.array(_rgb(view, *on)) / 255.0
    assert np.abs(colour - np.array(TRAJECTORY_COLOUR)).max() < 0.12, colour


def test_title_does_not_repeat_the_mode():
    from mikes.render.scene import live_title

    assert live_title(DriverState(mode="arrived", reason="arrived at I4")).endswith(
        "· arrived at I4")
    assert live_title(DriverState(mode="stopped", reason="lidar link down")).endswith(
        "· stopped (lidar link down)")


def test_static_layer_is_drawn_once_per_map(tmp_path):
    from mikes.render.scene import static_layer

    renderer, snap, _ = _scene(tmp_path, localized=True)
    first = static_layer(renderer.bmap, renderer.scale)
    renderer.map_view(snap)
    other = SceneRenderer(renderer.bmap, renderer.config, tmp_path / "other")
    other.map_view(snap)
    assert static_layer(renderer.bmap, renderer.scale) is first


def _surface_rgb(surf, x, y):
    surf.flush()
    data = np.frombuffer(surf.get_data(), dtype=np.uint8).reshape(surf.get_height(),
                                                                 surf.get_stride())
    b, g, r = data[int(y), int(x) * 4: int(x) * 4 + 3]
    return int(r), int(g), int(b)


def test_lidar_shows_returns_beyond_its_rings_and_marks_the_sides(tmp_path):
    import math

    from mikes.render.scene import LIDAR_PX

    renderer, snap, _ = _scene(tmp_path, localized=True)
    surf = renderer.lidar_surface(snap)
    # returns at 9.5 m (beyond the 8 m ring) are drawn on the rim, straight ahead at 15°
    c = LIDAR_PX / 2.0 + 4
    rim = LIDAR_PX / 2.0 - 52
    x, y = c + math.sin(math.radians(15)) * rim, c - math.cos(math.radians(15)) * rim
    found = [_surface_rgb(surf, x + dx, y + dy) for dx in range(-3, 4) for dy in range(-3, 4)]
    assert any(r > 180 and g < 80 for r, g, _ in found)


def test_compass_needle_and_estimate_both_show_when_they_agree(tmp_path):
    from mikes.render.scene import COMPASS_COLOUR, ESTIMATE_COLOUR

    renderer, snap, _ = _scene(tmp_path, localized=True)
    heading = snap["pose"].pose.heading_deg
    snap["base"] = dataclasses.replace(snap["base"], compass_deg=int(round(heading)))
    surf = renderer.compass_surface(snap)
    surf.flush()
    img = np.frombuffer(surf.get_data(), dtype=np.uint8).reshape(surf.get_height(),
                                                                surf.get_stride())
    rgb = img[:, : surf.get_width() * 4].reshape(surf.get_height(), surf.get_width(), 4)[
        ..., 2::-1] / 255.0
    rgb = rgb[60:]  # the dial, below the text lines (drawn in the same colours)
    for colour in (COMPASS_COLOUR, ESTIMATE_COLOUR):
        close = np.abs(rgb - np.array(colour)).max(axis=2) < 0.1
        assert close.sum() > 40, colour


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
    from mikes.daemon.render_thread import RenderThread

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
        first = rt.map_png
        _new_scan(d.state, 1.0)
        rt.fresh_map(5.0)  # the page asks: the map alone, of the new data, in memory
        assert len(rt.frame_log) == 2 and rt.files_written == 3
        assert rt.map_png != first and rt.map_png.startswith(b"\x89PNG")
        rt.fresh_map(5.0)
        assert len(rt.frame_log) == 2
    finally:
        d.stopping.set()
        rt.stop_waiting()
        rt.join(5.0)
    assert not rt.is_alive() and d.failed == []


def test_pictures_give_way_when_they_would_take_more_than_their_share(tmp_path):
    from mikes.daemon.render_thread import RenderThread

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


def test_the_files_come_with_the_pages_map_when_they_are_nearly_due(tmp_path):
    """While the page is open the three files cost no frame of their own: a map asked for
    within FILES_EARLY_S of their time is drawn with them."""
    from mikes.daemon.render_thread import RenderThread

    d = _render_daemon(tmp_path, period_s=5.0, max_cpu_share=1.0)
    rt = RenderThread(d)
    rt.setup()  # the first frame: all three files
    assert rt.files_written == 3
    _new_scan(d.state, 1.0)
    rt._map_wanted = True  # (as fresh_map asks)
    rt.step()  # well before the files are due: the map alone (for the page, in memory)
    assert rt.files_written == 3 and len(rt.frame_log) == 2
    rt._all_t -= 5.0 - rt.FILES_EARLY_S + 0.1  # the files due in less than FILES_EARLY_S
    rt.step()  # not asked, not due yet: nothing
    assert len(rt.frame_log) == 2
    _new_scan(d.state, 2.0)
    rt._map_wanted = True
    rt.step()
    assert rt.files_written == 6 and len(rt.frame_log) == 3
