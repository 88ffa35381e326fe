"""World physics: the firmware's command semantics, encoders, compass, noise, contact."""

from __future__ import annotations

import math

import numpy as np
import pytest
from sim_rooms import box_room, make_world

from mikes.geometry import Pose
from mikes.records import (
    CancelAzimuth,
    FollowAzimuth,
    Laziness,
    MotorPower,
    PauseStatus,
    ResetCounters,
    ResumeStatus,
    Stop,
    StopAfterTicks,
    Velocity,
)
from mikes.sim.scenario import Disturbance, Person, Scenario, rect_box

MM_PER_TICK = 493.0 / 144.0
BIG = box_room(40000.0, 40000.0)
CENTRE = Pose(20000.0, 20000.0, 0.0)


def travelled(w, start: Pose) -> float:
    p = w.true_pose
    return math.hypot(p.x_mm - start.x_mm, p.y_mm - start.y_mm)


def test_straight_velocity_drive_covers_the_commanded_distance():
    w = make_world(BIG, CENTRE, quiet=True)
    w.apply(Laziness(0))
    w.apply(Velocity(300, 300))
    w.step(4.0)
    # 300 deg/s for 4 s less the motor lag (≈ 0.12 s): about 1160° of wheel rotation
    expected = (4.0 - 0.12) * 300.0 / 360.0 * 493.0
    assert travelled(w, CENTRE) == pytest.approx(expected, rel=0.01)
    assert w.true_pose.x_mm == pytest.approx(CENTRE.x_mm, abs=1e-6)  # straight up
    assert w.status().speed_left_dps == pytest.approx(300, abs=3)


def test_noisy_straight_drive_stays_within_the_noise():
    w = make_world(BIG, CENTRE, seed=5)
    w.apply(Velocity(300, 300))
    w.step(4.0)
    ticks = w.ticks
    odo = 0.5 * (ticks[0] + ticks[1]) * MM_PER_TICK
    assert travelled(w, CENTRE) == pytest.approx(odo, rel=0.1)
    assert abs(w.true_pose.heading_deg - 180.0) > 170.0  # still about straight ahead


def test_encoder_counts_match_travel_over_perimeter():
    w = make_world(BIG, CENTRE, quiet=True)
    w.apply(Velocity(250, 250))
    w.step(3.0)
    d = travelled(w, CENTRE)
    for t in w.ticks:
        assert t == math.floor(d / 493.0 * 144.0 + 1e-6)


def test_encoders_count_backwards_and_turn_in_place_changes_heading():
    w = make_world(BIG, CENTRE, quiet=True)
    w.apply(Velocity(200, -200))
    w.step(2.0)
    left, right = w.ticks
    assert left > 0 > right and abs(left + right) <= 1
    # turning right (left wheel forward) increases the clockwise heading
    dtheta = (left - right) * MM_PER_TICK / 325.0
    assert math.radians(w.true_pose.heading_deg) == pytest.approx(dtheta % (2 * math.pi),
                                                                  abs=0.02)
    assert travelled(w, CENTRE) < 1e-6


def test_motor_power_left_is_scaled_by_1_09_so_equal_powers_turn_right():
    w = make_world(BIG, CENTRE, quiet=True)
    w.apply(MotorPower(30, 30))
    w.step(2.0)
    vl, vr = w.wheel_speeds_dps
    assert vl / vr == pytest.approx(1.09, rel=1e-3)
    assert vr == pytest.approx(30 * 600 / 90, rel=1e-3)
    assert 0 < w.true_pose.heading_deg < 90  # drifted clockwise


def test_stop_ramps_to_zero_within_half_a_second():
    w = make_world(BIG, CENTRE)
    w.apply(Velocity(400, 400))
    w.step(2.0)
    w.apply(Stop())
    w.step(0.5)
    assert w.wheel_speeds_dps == (0.0, 0.0)
    pose = w.true_pose
    w.step(1.0)
    assert w.true_pose == pose
    assert w.status().speed_left_dps == 0  # no tick for 250 ms → velocity 0


def test_stop_after_ticks_stops_both_wheels_near_n():
    w = make_world(BIG, CENTRE)
    w.apply(Velocity(150, 150))
    w.step(0.5)
    start = w.ticks
    w.apply(StopAfterTicks(60))
    w.step(5.0)
    moved = max(abs(w.ticks[0] - start[0]), abs(w.ticks[1] - start[1]))
    assert 60 <= moved <= 63  # the brake's overshoot is a couple of ticks at this speed
    assert w.wheel_speeds_dps == (0.0, 0.0)
    assert w.mode == "idle"


def test_reset_counters_zeroes_both():
    w = make_world(BIG, CENTRE)
    w.apply(Velocity(200, 100))
    w.step(1.0)
    assert w.ticks != (0, 0)
    w.apply(ResetCounters())
    assert w.ticks == (0, 0)
    w.step(0.5)
    assert w.ticks[0] > 0


def test_mode_rules():
    w = make_world(BIG, CENTRE)
    w.apply(MotorPower(20, 20))
    assert w.mode == "power"
    w.apply(Velocity(100, 100))  # @V cancels @M
    assert w.mode == "velocity"
    w.apply(FollowAzimuth(90))  # @A cancels @V ...
    assert w.mode == "azimuth"
    w.apply(MotorPower(40, 40))  # ... and @M during @A only changes its speed
    assert w.mode == "azimuth"
    w.apply(Velocity(0, 0))  # @V cancels @A
    assert w.mode == "velocity"
    w.apply(MotorPower(10, 10))  # @M cancels @V
    assert w.mode == "power"
    w.apply(Stop())  # @S cancels everything
    assert w.mode == "stopping"
    w.step(0.6)
    assert w.mode == "idle"


def test_cancel_azimuth_leaves_the_wheels_turning():
    w = make_world(BIG, CENTRE)
    w.apply(MotorPower(30, 30))
    w.apply(FollowAzimuth(0))
    w.step(1.0)
    w.apply(CancelAzimuth())
    assert w.mode == "power"
    w.step(0.5)
    assert min(w.wheel_speeds_dps) > 50


def test_azimuth_following_turns_to_the_compass_heading_at_the_mean_power():
    w = make_world(BIG, CENTRE, seed=3, map_azimuth_deg=30.0)
    w.apply(MotorPower(25, 15))  # mean 20
    w.apply(FollowAzimuth(120))  # map heading 90 when map-up reads 30
    w.step(6.0)
    assert w.true_pose.heading_deg == pytest.approx(90.0, abs=8.0)
    vl, vr = w.wheel_speeds_dps
    assert 0.5 * (vl + vr) == pytest.approx(20 * 600 / 90, rel=0.25)


def test_laziness_slows_the_velocity_response():
    def speed_after(lazy: int) -> float:
        w = make_world(BIG, CENTRE, quiet=True)
        w.apply(Laziness(lazy))
        w.apply(Velocity(300, 300))
        w.step(0.3)
        return w.wheel_speeds_dps[0]

    assert speed_after(1) > speed_after(7) > speed_after(20)


def test_velocity_is_measured_every_8_ticks_and_zero_after_250_ms():
    w = make_world(BIG, CENTRE, quiet=True)
    w.apply(Laziness(0))
    w.apply(Velocity(100, 100))
    w.step(2.0)
    st = w.status()
    assert st.speed_left_dps == pytest.approx(100, abs=3)
    w.apply(MotorPower(0, 0))
    w.step(1.0)
    assert w.status().speed_left_dps == 0


def test_pause_and_resume_status():
    w = make_world()
    w.apply(PauseStatus())
    assert not w.status_enabled
    w.apply(ResumeStatus())
    assert w.status_enabled


def test_board_clock_wraps_at_32_bits():
    w = make_world(board_clock_start_us=2**32 - 500_000)
    w.step(1.0)
    assert w.status().board_us == pytest.approx(500_000, abs=10)


def test_tick_counters_are_signed_32_bit():
    w = make_world(BIG, CENTRE, quiet=True)
    w._raw = [2**31 - 1, -(2**31)]  # as if after a very long run
    w._rot = [(2**31 + 0.5) * 2.5, -(2**31) * 2.5]
    w.step(0.01)
    assert w.ticks[0] == -(2**31)


# ------------------------------------------------------------------ compass


def test_compass_noise_statistics():
    w = make_world(pose=Pose.from_deg(2000, 2000, 90), map_azimuth_deg=10.0, seed=11)
    readings = np.array([w.compass_reading() for _ in range(4000)])
    err = (readings - 100 + 180) % 360 - 180
    assert abs(err.mean()) < 0.2
    assert err.std() == pytest.approx(3.0, rel=0.1)


def test_compass_disturbance_region_offsets_the_reading():
    scen = Scenario(compass_disturbances=[Disturbance(2000, 2000, 1000, 20.0)])
    w = make_world(pose=Pose.from_deg(2000, 2000, 0), scenario=scen, compass_noise_deg=0.0)
    assert w.compass_reading() == 20
    w.teleport(Pose.from_deg(3500, 2000, 0))
    assert w.compass_reading() == 0


def test_random_disturbances_are_placed_when_the_scenario_gives_none(tmp_path):
    from mikes.mapmodel import load_map
    from mikes.params import Config
    from mikes.sim.world import World

    cfg = Config()
    bmap = load_map("tests/fixtures/maps/lab_small.svg", cfg.map, cfg.robot)
    w = World(bmap, cfg.simulator, cfg.robot, np.random.default_rng(2), Pose(1000, 1000, 0))
    assert len(w.disturbances) == cfg.simulator.compass_disturbances
    assert all(abs(d.offset_deg) == 20.0 for d in w.disturbances)


# ------------------------------------------------------------------ travel noise


def test_travel_error_is_at_least_2_percent_and_turns_slip():
    errors, turn_errors = [], []
    for seed in range(40):
        w = make_world(BIG, CENTRE, seed=seed)
        w.apply(Laziness(0))
        w.apply(Velocity(400, 400))
        w.step(2.5)
        ticks = w.ticks
        odo = 0.5 * (ticks[0] + ticks[1]) * MM_PER_TICK
        errors.append(travelled(w, CENTRE) / odo - 1.0)
        w2 = make_world(BIG, CENTRE, seed=seed)
        w2.apply(Velocity(300, -300))
        w2.step(3.0)
        left, right = w2.ticks
        odo_turn = (left - right) * MM_PER_TICK / 325.0
        true_turn = w2._h - CENTRE.heading_rad
        turn_errors.append(true_turn / odo_turn - 1.0)
    assert np.std(errors) >= 0.02
    assert np.std(errors) < 0.06
    assert np.mean(turn_errors) < -0.005  # slip: turns fall short of what the encoders say
    assert np.std(turn_errors) > 0.005


# ------------------------------------------------------------------ contact


def test_driving_into_a_wall_stops_the_robot_and_counts_one_contact():
    w = make_world(pose=Pose.from_deg(2000, 2000, 0))  # wall at y = 4000
    w.apply(Velocity(300, 300))
    w.step(8.0)
    assert w.contacts == 1
    assert w.in_contact
    assert w.true_pose.y_mm == pytest.approx(4000 - 250, abs=15)
    assert w.true_pose.y_mm <= 4000 - 250
    ticks = w.ticks
    w.step(1.0)
    assert w.ticks == ticks  # wheels stall against the wall
    assert w.contact_events[0][1] == "wall"
    w.apply(Velocity(-300, -300))  # backing away is allowed
    w.step(2.0)
    assert w.true_pose.y_mm < 3400
    assert not w.in_contact


def test_box_and_person_contacts_are_told_apart():
    scen = Scenario(boxes=[rect_box(2000, 3000, 400, 400)], compass_disturbances=[])
    w = make_world(scenario=scen)
    w.apply(Velocity(300, 300))
    w.step(5.0)
    assert w.contacts == 1 and w.contact_events[0][1] == "box"
    assert w.true_pose.y_mm == pytest.approx(2800 - 250, abs=15)

    walker = Person(np.array([[2000.0, 3500.0], [2000.0, 500.0]]), 1000.0, 250.0,
                    avoids_robot=False)
    w = make_world(scenario=Scenario(people=[walker], compass_disturbances=[]))
    w.step(2.0)  # the person walks into the standing robot
    assert w.contacts == 1 and w.contact_events[0][1] == "person"


def test_a_person_slows_down_and_steps_aside_for_the_robot():
    # the same walk straight at the standing robot, by a person who avoids it: slower near
    # the robot, a step aside, past it without touching
    walker = Person(np.array([[2000.0, 3500.0], [2000.0, 500.0]]), 1000.0, 250.0)
    w = make_world(scenario=Scenario(people=[walker], compass_disturbances=[]))
    track = []
    for _ in range(60):
        w.step(0.1)
        track.append(w.people_xy()[0].copy())
    track = np.array(track)
    assert w.contacts == 0
    walked_mm = -np.diff(track[:, 1])  # along the walk, per 0.1 s
    approaching = (track[1:, 1] > 2000.0) & (track[1:, 1] < 3000.0)  # the robot 0-1 m ahead
    assert approaching.any() and walked_mm[approaching].min() < 0.6 * 100.0  # slower than 1 m/s
    assert np.abs(track[:, 0] - 2000.0).max() > 500.0  # stepped aside
    assert track[-1, 1] < 1500.0  # and walked on past the robot


def test_a_person_with_no_room_to_step_aside_gives_way():
    """Boxes either side of its walk leave no room to pass the standing robot: the person
    stands before it, then (after PERSON_GIVE_WAY_S) turns back instead of waiting for ever
    (the robot waits for it as well: a deadlock in 6.2.3), and does not walk back into the
    robot's way for a while."""
    from mikes.sim.world import PERSON_GIVE_WAY_S

    walker = Person(np.array([[2000.0, 3500.0], [2000.0, 500.0]]), 1000.0, 250.0)
    boxes = [rect_box(1490.0, 2950.0, 380.0, 900.0), rect_box(2510.0, 2950.0, 380.0, 900.0)]
    w = make_world(scenario=Scenario(boxes=boxes, people=[walker], compass_disturbances=[]))
    ys = []
    for _ in range(100):
        w.step(0.1)
        x, y = w.people_xy()[0]
        assert x == pytest.approx(2000.0, abs=40.0)  # no sidestep into a box
        ys.append(y)
    ys = np.array(ys)
    assert ys.min() > 2000.0 and w.contacts == 0
    standing = ys < ys.min() + 5.0
    first = int(np.argmax(standing))
    left = first + int(np.argmin(standing[first:]))  # the first step it walked again
    assert left > first and 0.1 * (left - first) >= PERSON_GIVE_WAY_S - 0.3  # waited first
    assert ys[left:].max() > ys.min() + 500.0  # then walked back, away from the robot
    back = left + int(np.argmax(ys[left:]))
    assert ys[back:].min() > ys.min() + 500.0  # and lets the robot come first, standing away


def test_turning_in_place_against_a_wall_is_allowed():
    w = make_world(pose=Pose.from_deg(2000, 3745, 0), quiet=True)
    w.apply(Velocity(200, -200))
    w.step(2.0)
    assert w.true_pose.heading_deg > 30
    assert w.contacts == 0


# ------------------------------------------------------------------ determinism


def run_statuses(seed: int) -> list:
    w = make_world(BIG, CENTRE, seed=seed)
    w.apply(Velocity(300, 250))
    out = []
    for _ in range(50):
        w.step(0.02)
        out.append(w.status())
    out.append(w.scan().ranges_mm.tolist())
    return out


def test_same_seed_same_world():
    assert run_statuses(7) == run_statuses(7)
    assert run_statuses(7) != run_statuses(8)


def test_new_motor_power_during_azimuth_changes_its_speed():
    w = make_world(BIG, CENTRE, seed=4)
    w.apply(MotorPower(10, 10))
    w.apply(FollowAzimuth(0))
    w.step(1.5)
    slow = sum(w.wheel_speeds_dps) / 2
    w.apply(MotorPower(40, 40))
    w.step(1.5)
    fast = sum(w.wheel_speeds_dps) / 2
    assert w.mode == "azimuth"
    assert fast > 3 * slow > 0


def test_a_robot_placed_touching_a_wall_can_drive_away():
    w = make_world(pose=Pose.from_deg(2000, 3800, 180))  # 200 mm from the wall at y = 4000
    w.apply(Velocity(300, 300))  # heading 180: away from it
    w.step(1.0)
    assert w.true_pose.y_mm < 3600


def test_imu_feels_gravity_and_the_turn():
    w = make_world(BIG, CENTRE, seed=6)
    w.apply(Laziness(0))
    w.apply(Velocity(300, -300))  # clockwise in place: about 160 deg/s
    w.step(1.0)
    st = w.status()
    assert st.accel[2] == 10
    expected = -math.degrees(2 * 300 / 360 * 493 / 325)  # sensor z up: clockwise is negative
    assert st.gyro[2] == pytest.approx(expected, abs=6)


def test_true_pose_at_a_recent_time():
    w = make_world(BIG, CENTRE, quiet=True)
    w.apply(Laziness(0))
    w.apply(Velocity(360, 360))
    w.step(1.0)
    earlier = w.true_pose_at(0.8)
    assert w.true_pose.y_mm - earlier.y_mm == pytest.approx(0.2 * 493, rel=0.02)
