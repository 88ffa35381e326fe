"""A ROS map_server map whose world frame is far from (0, 0): poses, goals and logs are given and
reported in that frame (REP 105) by the map model, ``mikes plan``, ``mikes bench realdata --map``
and the daemon on the simulator (start pose from the config, web API, status, log)."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from carmen_support import write_log
from ros_room import DOOR_M, ORIGIN_M, write_ros_room

from mikes.mapmodel import load_map
from mikes.params import MapParams, RobotParams

ROOT = Path(__file__).resolve().parents[1]
#: A start in the room's south-west part (world frame), facing north.
START = {"x_mm": -11000.0, "y_mm": 21000.0, "heading_deg": 0.0}


def mikes(*args: str, cwd: Path = ROOT) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "mikes", "--config",
                           str(ROOT / "config" / "mikes.yaml"), *args], cwd=cwd,
                          capture_output=True, text=True, timeout=300)


@pytest.fixture(scope="module")
def room_yaml(tmp_path_factory) -> Path:
    return write_ros_room(tmp_path_factory.mktemp("rosroom"))


def test_the_map_model_is_in_the_world_frame(room_yaml):
    bmap = load_map(room_yaml, MapParams(), RobotParams())
    assert bmap.origin_mm == (ORIGIN_M[0] * 1000.0, ORIGIN_M[1] * 1000.0)
    assert bmap.contains(START["x_mm"], START["y_mm"])
    assert not bmap.contains(START["x_mm"] - bmap.origin_mm[0], START["y_mm"] - bmap.origin_mm[1])
    # the doorway stays where the YAML put it (world metres) and its goal is in the room
    door = bmap.door("lab")
    assert np.allclose(door.segment_mm, np.asarray(DOOR_M) * 1000.0)
    assert -4000.0 < door.goal_mm[0] < -3000.0 and bmap.contains(*door.goal_mm)
    # the planner's grid and the distance field agree with the walls there
    assert bmap.grid.is_free_xy(START["x_mm"], START["y_mm"])
    assert not bmap.grid.is_free_xy(-8000.0, 22500.0)  # the block
    assert bmap.distance.lookup(-8000.0, 22000.0) <= 50.0  # the block's south wall


def test_plan_takes_and_prints_world_frame_points(room_yaml, tmp_path):
    res = mikes("plan", str(room_yaml), "--from", "-11000,21000", "--to", "lab", "--json",
                "-o", str(tmp_path / "route.png"))
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout)
    assert out["start_mm"] == [-11000.0, 21000.0]
    bmap = load_map(room_yaml, MapParams(), RobotParams())
    pts = np.asarray([p for leg in out["legs"] for p in leg["waypoints_mm"]])
    assert np.allclose(pts[-1], bmap.door("lab").goal_mm, atol=0.1)
    assert bmap.contains(pts[:, 0], pts[:, 1]).all()
    assert (tmp_path / "route.png").stat().st_size > 1000
    # a point given in the image's own (0-based) frame is off the map, and says where the map is
    res = mikes("plan", str(room_yaml), "--from", "3000,2000", "--to", "lab")
    assert res.returncode == 2 and res.stderr.count("\n") == 1
    assert "outside the map grid (x -14000…-2000, y 19000…27000 mm)" in res.stderr


def test_bench_realdata_on_the_given_ros_map(room_yaml, tmp_path):
    """The synthetic log's poses are in the same world frame as the hand-made map: tracking
    holds only if the map's walls are where the log's scans see them."""
    log = write_log(tmp_path / "room.log.gz")
    res = mikes("bench", "realdata", str(log), "--map", str(room_yaml), "--out",
                str(tmp_path / "o"), "--json", "--settle", "5", "--seed", "2")
    assert res.returncode == 0, res.stderr
    m = json.loads(res.stdout.strip().splitlines()[-1])["mikes"]
    assert m["error_mm"]["median"] < 150.0 and m["error_mm"]["max"] < 500.0
    assert "origin -14.00, 19.00 m" in res.stdout


@pytest.mark.realtime
def test_the_daemon_takes_and_reports_world_frame_poses(room_yaml, tmp_path):
    from daemon_harness import SimDaemon

    d = SimDaemon(tmp_path, extra={"map": {"path": str(room_yaml)}, "start_pose": START})
    try:
        s = d.wait_status(lambda s: s["localized"] and s["links"]["lidar"] == "ok", 30,
                          "localized at the start")
        # the configured start pose is world-frame (the simulated robot stands there), and so
        # is the estimate in the status
        true = d.sim.robot.true_pose
        assert (true.x_mm, true.y_mm) == pytest.approx((START["x_mm"], START["y_mm"]), abs=50.0)
        assert math.hypot(s["pose"]["x_mm"] - START["x_mm"],
                          s["pose"]["y_mm"] - START["y_mm"]) < 300.0
        code, body = d.request("GET", "/api/doors")
        bmap = load_map(room_yaml, MapParams(), RobotParams())
        goal = bmap.door("lab").goal_mm
        assert code == 200 and body["doors"] == [
            {"name": "lab", "label": "lab", "x_mm": pytest.approx(goal[0]),
             "y_mm": pytest.approx(goal[1]), "glass": False}]
        code, body = d.request("POST", "/api/goal", {"doors": ["lab"]})
        assert code == 200, body
        s = d.wait_status(lambda s: s["mode"] in ("arrived", "failed"), 60, "the end of the drive")
        assert s["mode"] == "arrived" and s["arrived"] == ["lab"], s
        assert d.true_distance_to("lab") < 300.0
        assert math.hypot(s["pose"]["x_mm"] - goal[0], s["pose"]["y_mm"] - goal[1]) < 300.0
        d.terminate()
        log_text = "".join(p.read_text() for p in (tmp_path / "logs").glob("mikes-*.log"))
        assert "localized at x=-11" in log_text and "planner: from x=-1" in log_text
    finally:
        d.close()


def test_replay_localizes_in_the_world_frame(tmp_path):
    """The driving fixture (recorded on our model of the building) replayed on the same building
    as a ROS map whose corner lies at (−30, 12) m: the start pose from the config and every
    reported pose are in that frame, i.e. the recorded truth shifted by the origin."""
    from ros_room import write_ros_from_map

    rec = ROOT / "tests" / "fixtures" / "recordings" / "driving.rec"
    model = load_map(ROOT / "maps" / "pavilion_i_model.svg", MapParams(), RobotParams())
    yaml_path = write_ros_from_map(model, tmp_path, (-30.0, 12.0))
    shift = np.array([-30000.0, 12000.0])
    config = tmp_path / "ros.yaml"
    config.write_text(f"map:\n  path: {yaml_path}\nstart_pose:\n  x_mm: {23500.0 + shift[0]}\n"
                      f"  y_mm: {41780.0 + shift[1]}\n  heading_deg: 90.0\n")
    res = subprocess.run([sys.executable, "-m", "mikes", "--config", str(config), "replay",
                          str(rec), "--localize", "--out", str(tmp_path / "o")], cwd=ROOT,
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    ups = [json.loads(line) for line in (tmp_path / "o" / "driving-updates.jsonl").read_text()
           .splitlines()]
    truth = np.array(json.loads(rec.with_suffix(".truth.json").read_text())["poses"])
    t = np.array([u["t_s"] for u in ups])
    tx = np.interp(t, truth[:, 0], truth[:, 1]) + shift[0]
    ty = np.interp(t, truth[:, 0], truth[:, 2]) + shift[1]
    err = np.hypot(np.array([u["x_mm"] for u in ups]) - tx, np.array([u["y_mm"] for u in ups]) - ty)
    assert err.max() < 150.0 and ups[-1]["localized"] and err[-1] < 100.0
