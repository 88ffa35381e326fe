"""Follower: closest point, look-ahead heading, arrival, replan and give-up; the navigator loop."""

import math
from pathlib import Path

import numpy as np
import pytest

from mikes.config import load_config
from mikes.geometry import Pose
from mikes.mapmodel import load_map
from mikes.navigation.follower import Follower as Ride
from mikes.navigation.follower import FollowerOutput, FollowState
from mikes.navigation.navigator import Navigator
from mikes.params import FollowerParams, PlannerParams

LAB = Path(__file__).parent / "fixtures" / "maps" / "lab_small.svg"
PATH = np.array([[0.0, 0.0], [0.0, 3000.0], [3000.0, 3000.0]])


def ride(**kw) -> Ride:
    r = Ride(FollowerParams(**kw), PlannerParams())
    r.set_path(PATH, 0.0)
    return r


def test_idle_without_a_path():
    assert Ride().step(Pose(0, 0, 0), 0.0).state is FollowState.IDLE


def test_heading_points_at_the_look_ahead_point():
    r = ride(lookahead_mm=600.0)
    out = r.step(Pose(0.0, 1000.0, 0.0), 0.0)
    assert out.state is FollowState.FOLLOWING
    assert out.lookahead_mm == pytest.approx((0.0, 1600.0))
    assert out.desired_heading_rad == pytest.approx(0.0)  # up the path (+y)
    # right of the path: aim back to the left of up
    out = r.step(Pose(300.0, 1000.0, 0.0), 0.1)
    assert -math.pi / 2 < out.desired_heading_rad < 0
    assert out.off_path_mm == pytest.approx(300.0)


def test_look_ahead_turns_the_corner_clockwise():
    r = ride(lookahead_mm=600.0)
    out = r.step(Pose(0.0, 2800.0, 0.0), 0.0)
    # look-ahead is along the second leg (+x): a heading between up (0) and right (+π/2)
    assert 0 < out.desired_heading_rad < math.pi / 2
    assert out.lookahead_mm[1] == pytest.approx(3000.0)


def test_arrival_within_tolerance():
    r = ride(goal_tolerance_mm=150.0, stop_lead_mm=15.0)
    assert r.step(Pose(2800.0, 3000.0, 1.5), 0.0).state is FollowState.FOLLOWING
    out = r.step(Pose(2990.0, 3050.0, 1.5), 0.1)  # the goal beside, 50 mm to the right
    assert out.state is FollowState.ARRIVED and out.desired_heading_rad is None
    assert r.step(Pose(0.0, 0.0, 0.0), 0.2).state is FollowState.ARRIVED  # stays arrived


def test_arrival_waits_until_the_goal_is_no_longer_ahead():
    """Within the tolerance but 100 mm short along the heading: drive on (stopping there was
    the 100–150 mm short stop of 6.2.3); 10 mm short (the stop's run-out) or past it: arrived."""
    east = math.pi / 2
    r = ride(goal_tolerance_mm=150.0, stop_lead_mm=15.0)
    out = r.step(Pose(2900.0, 3000.0, east), 0.0)
    assert out.state is FollowState.FOLLOWING and out.goal_distance_mm < 150.0
    assert out.desired_heading_rad == pytest.approx(east)
    assert r.step(Pose(2990.0, 3000.0, east), 0.1).state is FollowState.ARRIVED
    r = ride(goal_tolerance_mm=150.0, stop_lead_mm=15.0)
    assert r.step(Pose(3040.0, 3000.0, east), 0.0).state is FollowState.ARRIVED  # overshot


def test_arrival_within_tolerance_when_the_last_centimetres_do_not_come():
    """Within the tolerance, 90 mm short along the heading and not getting closer (6.2.3 ended
    'no progress' ~100 mm from goals so): arrived after follower.stop_settle_s, not before."""
    east = math.pi / 2
    r = ride(goal_tolerance_mm=150.0, stop_lead_mm=15.0, stop_settle_s=2.0)
    stuck = Pose(2910.0, 3000.0, east)
    assert r.step(stuck, 0.0).state is FollowState.FOLLOWING
    assert r.step(stuck, 1.9).state is FollowState.FOLLOWING
    assert r.step(stuck, 2.0).state is FollowState.ARRIVED
    r = ride(goal_tolerance_mm=150.0, stop_lead_mm=15.0, stop_settle_s=2.0)
    assert r.step(stuck, 0.0).state is FollowState.FOLLOWING
    assert r.step(Pose(2700.0, 3000.0, east), 1.0).state is FollowState.FOLLOWING  # left it
    assert r.step(stuck, 2.5).state is FollowState.FOLLOWING  # the clock starts again
    assert r.step(stuck, 4.5).state is FollowState.ARRIVED


def test_slows_down_near_the_goal():
    r = ride(slow_down_mm=700.0, min_speed_scale=0.15)
    far = r.step(Pose(0.0, 500.0, 0.0), 0.0).speed_scale
    near = r.step(Pose(2700.0, 3000.0, 1.5), 0.1).speed_scale
    assert far == 1.0 and 0.15 <= near < 1.0


def test_off_path_asks_for_a_replan():
    r = ride()
    out = r.step(Pose(900.0, 1000.0, 0.0), 0.0)
    assert out.state is FollowState.REPLAN and "off the path" in out.reason


def test_no_progress_replans_then_gives_up():
    r = ride(no_progress_s=2.0, max_replans=2)
    states = []
    for k in range(100):
        out: FollowerOutput = r.step(Pose(0.0, 500.0, 0.0), k * 0.1)
        states.append(out.state)
        if out.state is FollowState.REPLAN:
            r.set_path(PATH, k * 0.1, replan=True)
        if out.state is FollowState.FAILED:
            break
    assert states.count(FollowState.REPLAN) == 2
    assert states[-1] is FollowState.FAILED
    assert "no progress" in out.reason


def test_progress_keeps_following():
    r = ride(no_progress_s=2.0)
    for k in range(60):
        out = r.step(Pose(0.0, 20.0 * k, 0.0), k * 0.1)  # 200 mm/s up the path
        assert out.state is FollowState.FOLLOWING


def test_closest_point_is_searched_near_the_last_one():
    # a path that comes back along itself: the robot on the way out is not put on the way back
    path = np.array([[0.0, 0.0], [0.0, 3000.0], [400.0, 3000.0], [400.0, 0.0]])
    r = Ride(FollowerParams(), PlannerParams())
    r.set_path(path, 0.0)
    for k in range(10):
        r.step(Pose(200.0, 100.0 * k, 0.0), k * 0.1)
    assert r.progress_mm < 1500.0


@pytest.fixture(scope="module")
def lab():
    cfg = load_config(None)
    return cfg, load_map(LAB, cfg.map, cfg.robot)


def test_navigator_delivers_in_the_simulator(lab):
    from mikes.sim.lockstep import LockstepSim

    cfg, bmap = lab
    start = Pose(1000.0, 1000.0, 0.0)
    sim = LockstepSim(bmap, cfg, seed=1, start_pose=start, through_codecs=False)
    nav = Navigator(bmap, cfg.planner, cfg.follower, cfg.driver, cfg.obstacles, cfg.robot,
                    cfg.safety)
    nav.set_goals(["wc#2", "I1"], start, 0.0)
    scan = None
    while sim.t_s < 120.0:
        _, scans = sim.advance(0.1)
        if scans:
            scan = scans[-1]
        cmd, status = nav.step(sim.true_pose, scan, sim.t_s, new_scan=bool(scans))
        sim.send(cmd)
        if status.state in (FollowState.ARRIVED, FollowState.FAILED):
            break
    assert status.state is FollowState.ARRIVED, status.reason
    goal = bmap.door("I1").goal_mm
    p = sim.true_pose
    assert math.hypot(p.x_mm - goal[0], p.y_mm - goal[1]) < 300.0
    assert sim.contacts == 0


def test_the_final_approach_follows_the_last_segments_line_onto_the_goal():
    """Near the goal the look-ahead point is on the last segment's line past the goal, so a
    robot beside the line comes onto it rather than heading diagonally at the point (a door
    point 300 mm from a wall); a goal already passed is aimed at directly."""
    r = Ride(FollowerParams(lookahead_mm=600.0), PlannerParams())
    r.set_path(np.array([[0.0, 0.0], [0.0, 3000.0]]), 0.0)  # up (+y)
    r.step(Pose(0.0, 1500.0, 0.0), 0.0)
    out = r.step(Pose(100.0, 2700.0, 0.0), 0.1)  # 100 mm beside the line, 300 short
    assert out.state is FollowState.FOLLOWING
    assert out.lookahead_mm == pytest.approx((0.0, 3300.0))
    assert out.desired_heading_rad == pytest.approx(math.atan2(-100.0, 600.0))  # onto the line
    out = r.step(Pose(100.0, 3200.0, 0.0), 0.2)  # passed it: turn back to it
    assert out.lookahead_mm == pytest.approx((0.0, 3000.0))
