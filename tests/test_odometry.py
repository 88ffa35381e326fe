"""Odometry: exact ICC kinematics against hand-computed poses, counters, the 6.1.1 printout."""

import math
import subprocess
import sys
from pathlib import Path

import pytest

from mikes.geometry import Pose
from mikes.odometry import (
    Odometry,
    OdometryDelta,
    integrate_wheels,
    mm_per_tick,
    odometry_printout,
    parse_tick_steps,
)
from mikes.params import RobotParams

ROOT = Path(__file__).resolve().parents[1]
B = 325.0


def close(p: Pose, x: float, y: float, h_rad: float, tol: float = 1e-9) -> None:
    assert p.x_mm == pytest.approx(x, abs=tol)
    assert p.y_mm == pytest.approx(y, abs=tol)
    assert math.remainder(p.heading_rad - h_rad, 2 * math.pi) == pytest.approx(0, abs=tol)


def test_mm_per_tick_is_perimeter_over_ticks():
    assert mm_per_tick(RobotParams()) == pytest.approx(493 / 144)


def test_straight_moves_along_heading():
    close(integrate_wheels(Pose(0, 0, 0), 100, 100, B), 0, 100, 0)
    # heading 90° (clockwise from up) faces +x
    close(integrate_wheels(Pose(10, 20, math.pi / 2), 50, 50, B), 60, 20, math.pi / 2)
    close(integrate_wheels(Pose(0, 0, math.pi), -30, -30, B), 0, 30, math.pi)


def test_in_place_turn_right_increases_heading():
    # dθ = (dL − dR)/b: a quarter turn needs each wheel to travel b·π/4
    d = B * math.pi / 4
    close(integrate_wheels(Pose(5, 6, 0), d, -d, B), 5, 6, math.pi / 2)
    close(integrate_wheels(Pose(5, 6, 0), -d, d, B), 5, 6, -math.pi / 2)


def test_arc_about_the_icc():
    # Right wheel still, left wheel travels a quarter circle of radius b about the right wheel:
    # ICC at the right wheel (b/2 to the right), the centre ends b/2 right and b/2 ahead... of
    # the ICC, i.e. at (b/2, b/2) facing +x.
    d = B * math.pi / 2
    close(integrate_wheels(Pose(0, 0, 0), d, 0, B), B / 2, B / 2, math.pi / 2)
    # Left turn with radius 1000 mm through 90°: from heading 0 at origin, ICC at (-1000, 0),
    # end at (-1000, 1000) facing −x (heading −90°).
    r, th = 1000.0, math.pi / 2
    dl, dr = (r - B / 2) * th, (r + B / 2) * th
    close(integrate_wheels(Pose(0, 0, 0), dl, dr, B), -1000, 1000, -math.pi / 2, tol=1e-6)


def test_arc_matches_many_small_steps():
    p_one = integrate_wheels(Pose(100, 200, 0.3), 400, 250, B)
    p = Pose(100, 200, 0.3)
    for _ in range(10000):
        p = integrate_wheels(p, 0.04, 0.025, B)
    close(p_one, p.x_mm, p.y_mm, p.heading_rad, tol=1e-6)


def test_delta_between_and_apply_round_trip():
    a, b = Pose(100, -50, 0.4), Pose(300, 80, -2.0)
    d = OdometryDelta.between(a, b)
    close(d.apply(a), b.x_mm, b.y_mm, b.heading_rad, tol=1e-9)
    # frame-free: the same delta from another start
    forward = OdometryDelta.between(Pose(0, 0, math.pi / 2), Pose(10, 0, math.pi / 2))
    assert forward.forward_mm == pytest.approx(10) and forward.right_mm == pytest.approx(0)
    both = d.then(forward)
    close(both.apply(a), *forward.apply(b).as_array(), tol=1e-9)


def test_odometry_counters_reference_wrap_and_reset():
    robot = RobotParams()
    k = mm_per_tick(robot)
    odo = Odometry(robot)
    assert odo.update_ticks(5000, 5000).translation_mm == 0  # first status: reference only
    odo.update_ticks(5030, 5030)
    close(odo.pose, 0, 30 * k, 0)
    # reported reset: the pose is kept, the next difference starts from the new counters
    odo.update_ticks(0, 0, discontinuity=True)
    odo.update_ticks(30, 30)
    close(odo.pose, 0, 60 * k, 0)
    # an unreported reset (a huge jump) is absorbed too
    odo.update_ticks(-123456, 77)
    assert odo.discontinuities == 2
    close(odo.pose, 0, 60 * k, 0)
    # the signed 32-bit wrap is a small step, not a jump
    odo = Odometry(robot)
    odo.update_ticks(2**31 - 10, 2**31 - 5)
    odo.update_ticks(-(2**31) + 20, -(2**31) + 25)
    close(odo.pose, 0, 30 * k, 0)


def test_parse_tick_steps():
    assert parse_tick_steps("30,30 74,-74") == [(30, 30), (74, -74)]
    with pytest.raises(ValueError, match="'3'"):
        parse_tick_steps("3")


THESIS = [
    "0. pose x y heading: 0.00 102.71 0.00",
    "1. pose x y heading: 0.00 205.42 0.00",
    "2. pose x y heading: 0.00 205.42 89.33",
    "3. pose x y heading: 102.70 206.62 89.33",
    "4. pose x y heading: 102.70 206.62 179.86",
    "5. pose x y heading: 102.95 103.91 179.86",
    "6. pose x y heading: 102.95 103.91 269.19",
    "7. pose x y heading: 0.25 102.46 269.19",
]


def test_thesis_printout_in_process():
    ticks = "30,30 30,30 74,-74 30,30 75,-75 30,30 74,-74 30,30"
    assert odometry_printout(ticks, RobotParams()) == THESIS


def test_printout_via_cli():
    out = subprocess.run(
        [sys.executable, "-m", "mikes", "odometry", "--ticks", "30,30 30,30 74,-74 30,30"],
        capture_output=True, text=True, cwd=ROOT, check=True,
    ).stdout
    assert out.splitlines() == THESIS[:4]
    bad = subprocess.run([sys.executable, "-m", "mikes", "odometry", "--ticks", "1,x"],
                         capture_output=True, text=True, cwd=ROOT)
    assert bad.returncode == 2 and "1,x" in bad.stderr


def test_pose_at_interpolates_between_status_lines():
    from mikes.records import BaseStatus

    def status(t, left, right):
        return BaseStatus(t, None, left, right, 0, 0, (0, 0, 0), 0, 0, (0, 0, 0), (0, 0, 0))

    odo = Odometry(RobotParams())
    odo.update(status(0.00, 0, 0))
    odo.update(status(0.02, 10, 10))
    odo.update(status(0.04, 20, 20))
    k = mm_per_tick(RobotParams())
    assert odo.pose_at(0.03).y_mm == pytest.approx(15 * k)
    assert odo.pose_at(1.0).y_mm == pytest.approx(20 * k)
    assert odo.pose_at(-1.0).y_mm == pytest.approx(0.0)
