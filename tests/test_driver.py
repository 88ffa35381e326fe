"""Driver on hand-built scans: stop before obstacles, steer away from sides, arc vs turn, units."""

import math

import numpy as np
import pytest

from mikes.geometry import Pose
from mikes.navigation.driver import DriveMode, Driver
from mikes.params import DriverParams, RobotParams
from mikes.raycast import cast
from mikes.records import MotorPower, Scan, Velocity

ROBOT = RobotParams()
POSE = Pose(0.0, 0.0, 0.0)  # at the origin facing map up (+y); x is to the robot's right


def scan_of(walls, pose: Pose = POSE, t_s: float = 0.0) -> Scan:
    """A 400-beam scan of segments (map frame) seen from the lidar of a robot at ``pose``."""
    angles = np.arange(400) * 0.9
    ox, oy = pose.forward(ROBOT.lidar_offset_mm)
    ranges = cast(np.asarray(walls, float).reshape(-1, 4), ox, oy,
                  pose.heading_rad + np.radians(angles), 8000.0)
    valid = ranges < 8000.0
    return Scan(t_s, angles, np.where(valid, ranges, 0.0), np.zeros(400, np.uint8), valid)


def box(cx, cy, half):
    x0, x1, y0, y1 = cx - half, cx + half, cy - half, cy + half
    return [[x0, y0, x1, y0], [x1, y0, x1, y1], [x1, y1, x0, y1], [x0, y1, x0, y0]]


OPEN = scan_of(box(0, 0, 4000))  # a big empty room


def wheels(cmd):
    if isinstance(cmd, Velocity):
        return cmd.left_dps, cmd.right_dps
    return cmd.left, cmd.right


def test_open_space_straight_ahead_drives_forward():
    d = Driver()
    left, right = wheels(d.step(0.0, POSE, OPEN))
    assert left > 0 and right > 0 and left == right
    assert d.last.mode is DriveMode.ARC


@pytest.mark.parametrize("dist", [260.0, 330.0, 380.0])
def test_obstacle_ahead_no_forward_motion(dist):
    # a wall across the path, ``dist`` mm ahead of the axle (the body's edge is at 250 mm)
    d = Driver()
    cmd = d.step(0.0, POSE, scan_of(box(0, 0, 4000) + [[-1000, dist, 1000, dist]]))
    left, right = wheels(cmd)
    assert left + right <= 0  # no forward motion
    assert d.last.mode is DriveMode.BLOCKED
    assert left == -right and left != 0  # turns in place


def test_obstacle_beside_the_path_blocks_the_footprint_not_only_the_front_beam():
    # a narrow post ahead and 200 mm to the right: the front beam sees nothing, the body would
    # (side avoidance off, so the arc is straight at it)
    d = Driver(DriverParams(side_gain_per_m=0.0))
    scan = scan_of(box(0, 0, 4000) + box(200, 330, 20))
    assert scan.ranges_mm[0] > 3000  # the straight-ahead beam misses it
    left, right = wheels(d.step(0.0, POSE, scan))
    assert left + right <= 0
    assert d.last.mode is DriveMode.BLOCKED


def test_blocked_turns_toward_the_side_with_more_room():
    # wall ahead, the left side closed near, the right open: turn right (left wheel forward)
    walls = box(0, 0, 4000) + [[-1500, 350, 1500, 350], [-600, -800, -600, 350]]
    d = Driver()
    left, right = wheels(d.step(0.0, POSE, scan_of(walls)))
    assert left > 0 > right


def test_obstacle_on_the_left_steers_right():
    # a wall along the left side, 100 mm from the body: the right wheel slows
    d = Driver()
    walls = box(0, 0, 4000) + [[-350, -2000, -350, 3000]]
    left, right = wheels(d.step(0.0, POSE, scan_of(walls)))
    assert left > right > 0


def test_obstacle_on_the_right_steers_left():
    d = Driver()
    walls = box(0, 0, 4000) + [[350, -2000, 350, 3000]]
    left, right = wheels(d.step(0.0, POSE, scan_of(walls)))
    assert right > left > 0


def test_clockwise_sign_convention_right_turn_is_left_wheel_faster():
    d = Driver()
    left, right = wheels(d.step(math.radians(30), POSE, OPEN))  # goal to the right
    assert left > right > 0
    d = Driver()
    left, right = wheels(d.step(math.radians(-30), POSE, OPEN))
    assert right > left > 0


def test_large_heading_error_turns_in_place():
    d = Driver()
    left, right = wheels(d.step(math.radians(150), POSE, OPEN))
    assert left == -right and left > 0
    assert d.last.mode is DriveMode.TURN
    # hysteresis: still turning at 60°, arcs again below the exit angle
    wheels(d.step(math.radians(60), POSE, OPEN))
    assert d.last.mode is DriveMode.TURN
    l2, r2 = wheels(d.step(math.radians(10), POSE, OPEN))
    assert d.last.mode is DriveMode.ARC and l2 > 0 and r2 > 0


def test_arc_turn_rate_is_capped_so_it_does_not_over_turn():
    p = DriverParams()
    d = Driver(p)
    d.step(math.radians(85), POSE, OPEN)
    assert abs(d.last.turn_rate_rad_s) <= math.radians(p.max_arc_rate_deg_s) + 1e-9


def test_goal_reached_stops():
    d = Driver()
    assert wheels(d.step(None, POSE, OPEN)) == (0, 0)
    assert d.last.mode is DriveMode.STOP


def test_no_scan_or_an_old_scan_stops():
    d = Driver()
    assert wheels(d.step(0.0, POSE, None)) == (0, 0)
    assert wheels(d.step(0.0, POSE, OPEN, t_s=5.0)) == (0, 0)


def test_speed_lowered_near_obstacles_and_by_the_speed_scale():
    d = Driver()
    far = wheels(d.step(0.0, POSE, OPEN))[0]
    near = wheels(d.step(0.0, POSE, scan_of(box(0, 0, 4000) + [[-1000, 800, 1000, 800]])))[0]
    slow = wheels(d.step(0.0, POSE, OPEN, speed_scale=0.3))[0]
    assert 0 < near < far and 0 < slow < far


def test_power_command_option():
    d = Driver(DriverParams(command="power"))
    cmd = d.step(0.0, POSE, OPEN)
    assert isinstance(cmd, MotorPower) and 0 < cmd.left <= 90 and cmd.left == cmd.right
    assert isinstance(d.stop(), MotorPower)


def test_rear_sector_is_ignored():
    # something right behind the robot (hidden sector) does not stop a forward drive
    d = Driver()
    left, right = wheels(d.step(0.0, POSE, scan_of(box(0, 0, 4000) + [[-300, -300, 300, -300]])))
    assert left > 0 and right > 0


@pytest.mark.parametrize("seed", range(5))
def test_never_forward_into_a_close_obstacle_random_posts(seed):
    """Random posts around the robot: whatever the wish, a command never moves the swept body
    toward a return that is within the stop distance of the travel."""
    rng = np.random.default_rng(seed)
    p = DriverParams()
    for _ in range(20):
        walls = box(0, 0, 4000)
        for _ in range(4):
            ang = rng.uniform(-math.pi / 2, math.pi / 2)
            r = rng.uniform(280, 700)
            walls += box(r * math.sin(ang), r * math.cos(ang), 15)
        d = Driver(p)
        scan = scan_of(walls)
        cmd = d.step(rng.uniform(-math.pi / 2, math.pi / 2), POSE, scan)
        left, right = wheels(cmd)
        v = (left + right) / 2
        if v > 0:
            assert d.last.free_travel_mm >= p.stop_distance_mm
            k = d.last.turn_rate_rad_s / d.last.speed_mm_s
            assert d.free_travel(d.scan_points(scan), 1.0, k, p.stop_distance_mm) >= (
                p.stop_distance_mm)


def test_blocked_waits_then_turns_toward_room():
    # a person steps in front, 130 mm from the body: stand still for block_wait_s, then turn
    walls = box(0, 0, 4000) + [[-300, 380, 300, 380]]
    d = Driver()
    scan = scan_of(walls, t_s=0.0)
    for t in (0.0, 0.5, 1.5):
        left, right = wheels(d.step(0.0, POSE, scan_of(walls, t_s=t), t_s=t))
        assert (left, right) == (0, 0) and d.last.mode is DriveMode.WAIT
    assert scan.ranges_mm[0] < 1000
    left, right = wheels(d.step(0.0, POSE, scan_of(walls, t_s=2.1), t_s=2.1))
    assert d.last.mode is DriveMode.BLOCKED and left == -right and left != 0


def test_someone_walking_into_the_front_makes_it_back_off_a_bounded_distance():
    walls = box(0, 0, 4000) + [[-300, 300, 300, 300]]  # 50 mm from the body's front
    d = Driver()
    backed = 0.0
    modes = []
    for i in range(80):
        t = 0.1 * i
        left, right = wheels(d.step(0.0, POSE, scan_of(walls, t_s=t), t_s=t))
        modes.append(d.last.mode)
        if d.last.mode is DriveMode.REVERSE:
            assert left == right < 0  # straight back, no turn toward a wall
            backed += 0.1 * -d.last.speed_mm_s
    assert modes[0] is DriveMode.REVERSE
    # the lidar does not see behind: at most reverse_max_mm (+ one 0.1 s step)
    assert backed <= DriverParams().reverse_max_mm + 0.1 * DriverParams().reverse_speed_mm_s
    assert DriveMode.REVERSE not in modes[-10:]  # then waits / turns, never forward into it
