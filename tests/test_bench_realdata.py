"""Map building from a log, ROS frames with a non-zero origin, and ``mikes bench realdata`` as a
user runs it (a synthetic CARMEN log of a room whose world frame is far from the origin)."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from carmen_support import path_poses, room_walls_mm, write_log

from mikes.carmen import read_log
from mikes.geometry import Pose
from mikes.mapmodel import load_map, segment_distance
from mikes.occupancy import build_occupancy, write_ros_map
from mikes.params import MapParams, RobotParams

ROOT = Path(__file__).resolve().parents[1]


def mikes(*args: str, cwd: Path = ROOT) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "mikes", "--config",
                           str(ROOT / "config" / "mikes.yaml"), *args], cwd=cwd,
                          capture_output=True, text=True, timeout=300)


@pytest.fixture(scope="module")
def room(tmp_path_factory):
    d = tmp_path_factory.mktemp("room")
    log_path = write_log(d / "room.log.gz")
    log = read_log(log_path)
    omap = build_occupancy([s.pose for s in log.scans], [s.scan for s in log.scans])
    yaml_path = write_ros_map(omap, d / "room.yaml")
    return log_path, log, omap, yaml_path


def test_map_from_a_synthetic_log_has_the_walls_where_they_are(room):
    _, _, omap, yaml_path = room
    rows, cols = omap.cells.shape
    iy, ix = np.nonzero(omap.cells == 1)
    centres = np.column_stack([omap.origin_mm[0] + (ix + 0.5) * omap.cell_mm,
                               omap.origin_mm[1] + (iy + 0.5) * omap.cell_mm])
    d = segment_distance(centres, room_walls_mm())
    assert len(d) > 500 and np.quantile(d, 0.99) <= 1.0 * omap.cell_mm  # occupied = on a wall
    # the room's inside (away from walls and the block) is free
    fx, fy = np.meshgrid(np.arange(-12.5e3, -3.5e3, 250.0), np.arange(20.5e3, 25.5e3, 250.0))
    pts = np.column_stack([fx.ravel(), fy.ravel()])
    pts = pts[segment_distance(pts, room_walls_mm()) > 300.0]
    cx = np.floor((pts[:, 0] - omap.origin_mm[0]) / omap.cell_mm).astype(int)
    cy = np.floor((pts[:, 1] - omap.origin_mm[1]) / omap.cell_mm).astype(int)
    assert np.mean(omap.cells[cy, cx] == 0) > 0.97
    text = yaml_path.read_text()
    assert "resolution: 0.05" in text and "image: room.pgm" in text
    assert (yaml_path.parent / "room.pgm").read_bytes().startswith(b"P5")


def test_ros_map_with_a_non_zero_origin_keeps_poses_in_its_world_frame(room):
    _, log, omap, yaml_path = room
    bmap = load_map(yaml_path, MapParams(), RobotParams())
    assert bmap.origin_mm == pytest.approx(omap.origin_mm)
    assert omap.origin_mm[0] < -13000 and omap.origin_mm[1] > 18000
    # The map's frame is the world frame (REP 105): a point of the room is in the corridor, a
    # wall of the world is a wall of the map (the block's corner at (−9, 22) m), and the lower-
    # left corner's own (0, 0)-relative position is not (it lies far outside the map).
    world = Pose(-5000.0, 24000.0, 0.3)
    assert bmap.contains(world.x_mm, world.y_mm)
    assert bmap.distance.lookup(-9000.0, 22000.0) <= 75.0
    ox, oy = bmap.origin_mm
    assert not bmap.in_bounds(world.x_mm - ox, world.y_mm - oy)
    assert not bmap.contains(world.x_mm - ox, world.y_mm - oy)
    # the planner's grid, the filter's field and a plan are all in the same frame
    from mikes.mcl.sensor import refined_distance_field
    from mikes.navigation.planner import Planner
    from mikes.params import PlannerParams

    values, cell, corner = refined_distance_field(bmap)
    assert corner[0] < ox and corner[1] < oy
    iy, ix = int((22000.0 - corner[1]) // cell), int((-9000.0 - corner[0]) // cell)
    assert values[iy, ix] <= 75.0
    ix, iy = bmap.grid.to_cell(world.x_mm, world.y_mm)
    assert bmap.grid.is_free(ix, iy)
    leg = Planner(bmap.grid, PlannerParams()).plan((world.x_mm, world.y_mm), (-11000.0, 21000.0))
    pts = leg.waypoints_mm
    assert tuple(pts[0]) == (world.x_mm, world.y_mm) and tuple(pts[-1]) == (-11000.0, 21000.0)
    cx, cy = bmap.grid.to_world(leg.cells[:, 0], leg.cells[:, 1])
    assert bmap.contains(cx, cy).all()


def test_map_info_and_render_load_the_built_map(room, tmp_path):
    _, _, _, yaml_path = room
    res = mikes("map", "info", str(yaml_path), "--json")
    assert res.returncode == 0, res.stderr
    info = json.loads(res.stdout)
    assert info["format"] == "ros" and info["origin_mm"][0] < -13000.0
    res = mikes("map", "render", str(yaml_path), "-o", str(tmp_path / "m.png"))
    assert res.returncode == 0, res.stderr
    assert (tmp_path / "m.png").stat().st_size > 1000


def test_bench_realdata_runs_and_reports_in_the_world_frame(room, tmp_path):
    log_path, _, _, _ = room
    out = tmp_path / "out"
    res = mikes("bench", "realdata", str(log_path), "--out", str(out), "--json", "--settle",
                "5", "--seed", "4")
    assert res.returncode == 0, res.stderr
    summary = json.loads(res.stdout.strip().splitlines()[-1])
    m = summary["mikes"]
    assert m["runs"] == 1 and m["per_run"][0]["scans"] == 60
    assert m["error_mm"]["median"] < 300.0  # tracking in a room it was given the map of
    for key in ("error_mm", "heading_error_deg", "localized_fraction", "localized_while_off",
                "update_ms", "update_cpu_ms"):
        assert key in m
    assert m["update_cpu_ms"]["median"] > 0 and "(CPU " in res.stdout
    assert (out / "room-map.yaml").is_file() and (out / "room-track-seed4.png").is_file()
    again = mikes("bench", "realdata", str(log_path), "--out", str(out), "--json", "--settle",
                  "5", "--seed", "4", "--map", str(out / "room-map.yaml"))
    assert again.returncode == 0, again.stderr
    same = json.loads(again.stdout.strip().splitlines()[-1])["mikes"]
    assert same["error_mm"] == m["error_mm"]  # the seed repeats the run


def test_a_log_whose_poses_leave_the_given_map_is_refused(room, tmp_path):
    _, _, _, yaml_path = room
    poses = path_poses()
    poses[40:, 0] += 30.0  # 30 m east of the room
    far = write_log(tmp_path / "far.log", poses, compress=False)
    res = mikes("bench", "realdata", str(far), "--map", str(yaml_path), "--out",
                str(tmp_path / "o"))
    assert res.returncode == 2
    assert res.stderr.count("\n") == 1 and "lies outside the map" in res.stderr
    assert "line " in res.stderr and "Traceback" not in res.stderr


@pytest.mark.parametrize("text", ["FLASER 181 0.1 0.2\n", "PARAM x y\n"])
def test_bad_logs_exit_2_with_one_line_and_write_nothing(tmp_path, text):
    bad = tmp_path / "bad.log"
    bad.write_text(text)
    out = tmp_path / "o"
    res = mikes("bench", "realdata", str(bad), "--out", str(out))
    assert res.returncode == 2 and res.stderr.count("\n") == 1 and str(bad) in res.stderr
    assert not out.exists()


def test_peer_amcl_without_the_package_is_one_line_and_exit_2(room, tmp_path):
    log_path, _, _, _ = room
    code = ("import sys; sys.modules['amcl'] = None; from mikes.cli import main; "
            f"sys.exit(main(['--config', {str(ROOT / 'config' / 'mikes.yaml')!r}, 'bench', "
            f"'realdata', {str(log_path)!r}, '--peer', 'amcl', '--out', "
            f"{str(tmp_path / 'o')!r}]))")
    res = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                         text=True, timeout=120)
    assert res.returncode == 2
    assert res.stderr.count("\n") == 1 and "needs the Python package 'amcl'" in res.stderr
    assert not (tmp_path / "o").exists()


def test_peer_amcl_gets_the_same_frames_as_mikes(room):
    """Only with the optional 'bench' extra: nav2's AMCL tracks the synthetic room when given
    our map, scans and odometry, so the conversions to ROS conventions are right."""
    pytest.importorskip("amcl")
    from mikes.bench.amcl_peer import AmclPeer

    _, log, _, yaml_path = room
    bmap = load_map(yaml_path, MapParams(), RobotParams())
    ref = np.asarray(log.poses, dtype=np.float64)  # world frame, far from (0, 0)
    assert ref[:, 0].max() < -1000.0 and ref[:, 1].min() > 15000.0
    trace = AmclPeer(bmap, log.max_range_m).run([s.scan for s in log.scans], ref, ref,
                                                "track", 1)
    err = np.hypot(*(trace.est[:, :2] - ref[:, :2]).T)
    assert np.median(err) < 200.0 and trace.updated.sum() >= 30
    assert trace.cpu_s is not None and trace.cpu_s[trace.updated].sum() > 0


def test_a_messy_log_still_runs(room, tmp_path):
    """Real logs are messy: stamps that go backwards or stand still, a turn of over 100° between
    two scans, and about 1 m between scans. The bench reads it (stamps repaired and counted) and
    the filter keeps track."""
    _, _, _, yaml_path = room
    loop = path_poses(60)
    sparse = loop[::3]  # about 0.9 m between scans
    turn = sparse[7].copy()
    turn[2] += math.radians(110.0)  # a turn in place of 110° between two scans
    poses = np.vstack([sparse[:8], turn, sparse[8:], sparse[:8]])
    path = write_log(tmp_path / "messy.log", poses, compress=False)
    lines = path.read_text().splitlines()
    flaser = [i for i, line in enumerate(lines) if line.startswith("FLASER")]
    for k, stamp in ((5, "101.000000"), (6, "101.000000"), (12, "99.000000")):  # still, back
        f = lines[flaser[k]].split()
        f[-3] = f[-1] = stamp
        lines[flaser[k]] = " ".join(f)
    path.write_text("\n".join(lines) + "\n")
    res = mikes("bench", "realdata", str(path), "--map", str(yaml_path), "--out",
                str(tmp_path / "o"), "--json", "--settle", "3", "--seed", "5")
    assert res.returncode == 0, res.stderr
    assert "and 110°" in res.stdout and "3 time stamps repaired" in res.stdout
    m = json.loads(res.stdout.strip().splitlines()[-1])["mikes"]
    assert m["per_run"][0]["scans"] == len(poses)
    assert m["error_mm"]["median"] < 300.0 and m["error_mm"]["max"] < 1000.0


def test_the_localizer_uses_the_log_scanners_range_not_the_robots(room):
    from mikes.bench.realdata import localizer_params
    from mikes.mcl.sensor import select_beams
    from mikes.params import MclParams

    _, log, _, _ = room
    robot = RobotParams(lidar_offset_mm=0.0, lidar_rear_sector_deg=[0.0, 0.0])
    params = localizer_params(MclParams(), log.max_range_m, beams=400)
    assert params.range_max_mm == 1000.0 * log.max_range_m and not params.compass_enabled
    scan = log.scans[0].scan
    far = np.asarray(scan.ranges_mm)[np.asarray(scan.valid, dtype=bool)]
    assert (far > 8000.0).any()  # the room's far wall is beyond the A2's 8 m from here
    used = select_beams(scan, params, robot).range_mm
    a2 = select_beams(scan, MclParams(beams=400), robot).range_mm
    assert used.max() > 8000.0 and len(used) > len(a2) and a2.max() <= 8000.0
