"""The simulated RPLidar: geometry, timing, noise, occlusion, glass, obstacles; IR curve."""

from __future__ import annotations

import math

import numpy as np
import pytest
from sim_rooms import Room, box_room, make_world

from mikes.geometry import Pose, in_sector
from mikes.records import Laziness, Velocity
from mikes.sim.lidar_model import sharp_adc
from mikes.sim.scenario import Person, Scenario, rect_box

W, H = 4000.0, 3000.0
POSE = Pose.from_deg(1500.0, 1200.0, 30.0)


def expected_box_ranges(pose: Pose, angles_deg: np.ndarray, w: float = W, h: float = H):
    """Exact distances from the lidar (70 mm ahead) to the walls of the box room."""
    ox = pose.x_mm + 70.0 * math.sin(pose.heading_rad)
    oy = pose.y_mm + 70.0 * math.cos(pose.heading_rad)
    a = pose.heading_rad + np.radians(angles_deg)
    dx, dy = np.sin(a), np.cos(a)
    with np.errstate(divide="ignore", invalid="ignore"):
        cands = np.stack([(w - ox) / dx, -ox / dx, (h - oy) / dy, -oy / dy])
    cands = np.where(cands > 0, cands, np.inf)
    return cands.min(axis=0)


def test_scan_matches_the_room_within_noise():
    w = make_world(box_room(W, H), POSE, seed=4)
    scan = w.scan()
    assert 395 <= len(scan) <= 405
    assert np.all(np.diff(scan.angles_deg) >= 0)
    v = scan.valid
    exp = expected_box_ranges(POSE, scan.angles_deg[v])
    rel = (scan.ranges_mm[v] - exp) / exp
    assert np.all(np.abs(rel) < 0.08)  # 1 % near, 2 % beyond 3 m, plus angle jitter
    assert 0.005 < np.std(rel) < 0.02


def test_quiet_scan_is_exact():
    w = make_world(box_room(W, H), POSE, quiet=True)
    scan = w.scan()
    v = scan.valid
    assert np.allclose(scan.ranges_mm[v], expected_box_ranges(POSE, scan.angles_deg[v]),
                       atol=0.5)


def test_rear_sector_is_empty_and_the_front_mostly_valid():
    w = make_world(box_room(W, H), POSE, seed=2)
    scan = w.scan()
    rear = in_sector(scan.angles_deg, [120.0, 240.0])
    assert not scan.valid[rear].any()
    assert np.all(scan.ranges_mm[rear] == 0)
    assert np.all(scan.quality[rear] == 0)
    assert 0.93 < scan.valid[~rear].mean() < 0.995


def test_noise_and_dropout_statistics_over_many_scans():
    w = make_world(box_room(12000.0, 12000.0), Pose.from_deg(1800, 2000, 20), seed=9)
    near, far, lost, total = [], [], 0, 0
    for _ in range(30):
        w.step(0.1)
        scan = w.scan()
        every = expected_box_ranges(w.true_pose, scan.angles_deg, 12000.0, 12000.0)
        usable = ~in_sector(scan.angles_deg, [120.0, 240.0]) & (every < 7500)
        lost += int((~scan.valid & usable).sum())
        total += int(usable.sum())
        v = scan.valid
        exp = every[v]
        rel = (scan.ranges_mm[v] - exp) / exp
        near.extend(rel[exp < 2500])
        far.extend(rel[exp > 3500])
    assert np.std(near) >= 0.01 * 0.9
    assert np.std(far) >= 0.02 * 0.9
    assert lost / total == pytest.approx(0.02, abs=0.006)


def test_nothing_beyond_max_range():
    room = box_room(30000.0, 3000.0)
    w = make_world(room, Pose.from_deg(1000, 1500, 90), quiet=True)
    scan = w.scan()
    ahead = (scan.angles_deg < 3) | (scan.angles_deg > 357)
    assert not scan.valid[ahead].any()
    assert np.all(scan.ranges_mm <= 8000.0)


def test_revolution_timing_and_start_flags():
    w = make_world()
    w.step(0.3)
    s = w.scan_samples(0.0, 0.3)
    assert len(s) == 1200  # 3 revolutions of 400 samples
    assert int(s.new_scan.sum()) == 3
    starts = s.angles_deg[s.new_scan]
    assert np.all((starts > 357.0) & (starts < 359.5))  # a degree or so before 0°
    assert np.allclose(np.diff(s.t_s), 0.00025)


def test_glass_door_lets_beams_through():
    # a 4 m room split by a wall at y = 2000 whose middle metre is a glass door
    walls = [[0, 0, 4000, 0], [4000, 0, 4000, 4000], [4000, 4000, 0, 4000], [0, 4000, 0, 0],
             [0, 2000, 1500, 2000], [1500, 2000, 2500, 2000], [2500, 2000, 4000, 2000]]
    pose = Pose.from_deg(2000, 1000, 0)

    def ahead_ranges(glass: list[str], **kw) -> np.ndarray:
        room = Room(walls, doors={"glass": 5})
        w = make_world(room, pose, quiet=True, scenario=Scenario(glass_doors=glass,
                                                                 compass_disturbances=[]), **kw)
        scan = w.scan()
        ahead = (scan.angles_deg < 5) | (scan.angles_deg > 355)
        return scan.ranges_mm[ahead]

    closed = ahead_ranges([])
    assert np.allclose(closed, 1000 - 70, atol=30)
    seen_through = ahead_ranges(["glass"], lidar_glass_no_return_frac=0.0)
    assert np.all(seen_through > 2900)  # hits the far wall at y = 4000
    swallowed = ahead_ranges(["glass"], lidar_glass_no_return_frac=1.0)
    assert np.all(swallowed == 0)


def test_glass_door_from_the_map_mask():
    walls = [[0, 0, 4000, 0], [4000, 0, 4000, 4000], [4000, 4000, 0, 4000], [0, 4000, 0, 0],
             [0, 2000, 4000, 2000]]
    room = Room(walls)
    room.glass_door_mask = np.array([False] * 4 + [True])
    w = make_world(room, Pose.from_deg(2000, 1000, 0), quiet=True,
                   lidar_glass_no_return_frac=0.0)
    scan = w.scan()
    assert scan.ranges_mm[scan.valid].max() > 2900


def test_boxes_and_people_block_beams():
    box = rect_box(2000, 2600, 400, 400)
    w = make_world(box_room(W, H), Pose.from_deg(2000, 1000, 0), quiet=True,
                   scenario=Scenario(boxes=[box], compass_disturbances=[]))
    scan = w.scan()
    ahead = (scan.angles_deg < 2) | (scan.angles_deg > 358)
    assert np.allclose(scan.ranges_mm[ahead], 2400 - 1070, atol=20)

    person = Person(np.array([[500.0, 2000.0], [3500.0, 2000.0]]), 1000.0, 250.0,
                    start_mm=1500.0)  # at x = 2000 at time 0, walking right
    w = make_world(box_room(W, H), Pose.from_deg(2000, 1000, 0), quiet=True,
                   scenario=Scenario(people=[person], compass_disturbances=[]))
    scan = w.scan(0.1)
    ahead = (scan.angles_deg < 2) | (scan.angles_deg > 358)
    assert np.all(scan.ranges_mm[ahead] < 1000 - 70)
    w.step(1.0)  # people walk with the world (they react to the robot): 1 m on
    assert w.people_xy()[0] == pytest.approx([3000.0, 2000.0])


def test_sharp_curve_falls_with_distance():
    d = np.array([100.0, 200.0, 400.0, 800.0])
    adc = sharp_adc(d)
    assert np.all(np.diff(adc) < 0)
    assert adc[0] == pytest.approx(2.55 / 5 * 1023, rel=0.05)
    assert adc[-1] == pytest.approx(0.43 / 5 * 1023, rel=0.05)


def test_ir_sees_a_near_wall():
    far = make_world(box_room(), Pose.from_deg(2000, 2000, 0), seed=1).status().ir_raw
    near = make_world(box_room(), Pose.from_deg(2000, 3600, 0), seed=1).status().ir_raw
    assert near[1] > far[1] + 100


def test_a_turning_robot_skews_its_scan_unless_switched_off():
    def spin_scan(skew: bool):
        w = make_world(box_room(W, H), POSE, quiet=True, lidar_motion_skew=skew)
        w.apply(Laziness(0))
        w.apply(Velocity(500, -500))  # about 270°/s in place
        w.step(1.0)
        return w, w.scan()

    w, skewed = spin_scan(True)
    v = skewed.valid
    still = expected_box_ranges(w.true_pose, skewed.angles_deg[v])
    assert np.median(np.abs(skewed.ranges_mm[v] - still)) > 20  # not one pose's picture
    w, sharp = spin_scan(False)
    v = sharp.valid
    assert np.allclose(sharp.ranges_mm[v], expected_box_ranges(w.true_pose, sharp.angles_deg[v]),
                       atol=0.5)
