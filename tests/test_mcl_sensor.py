"""Sensor models on tiny hand-made distance fields; beam selection; compass."""

import math

import numpy as np
import pytest

from mikes.mcl.compass import CompassModel
from mikes.mcl.sensor import Beams, LikelihoodFieldModel, select_beams
from mikes.params import MclParams, RobotParams
from mikes.records import Scan


def beams(fwd, right):
    f = np.asarray(fwd, np.float32)
    r = np.asarray(right, np.float32)
    rng = np.hypot(f, r).astype(np.float32)
    return Beams(f, r, np.arctan2(r, f).astype(np.float32), rng, np.zeros(len(f), bool), 0.0)


def wall_field():
    """5×5 cells of 100 mm; a wall along column 3 (x in [300, 400))."""
    d = np.abs(np.arange(5) - 3)[None, :].repeat(5, axis=0) * 100.0
    return d


def test_endpoint_on_wall_scores_best():
    p = MclParams(hit_sigma_mm=50, hit_sigma_range_frac=0.0, behind_wall_factor=1.0)
    m = LikelihoodFieldModel(wall_field(), 100.0, p)
    b = beams([0.0], [200.0])  # one beam 200 mm to the right
    # facing up (+y) at x=150: the beam ends at x=350, on the wall; at x=50 it ends 100 short
    parts = np.array([[150.0, 250.0, 0.0], [50.0, 250.0, 0.0], [150.0, 250.0, math.pi]])
    ll = m.log_likelihood(parts, b)
    assert ll[0] > ll[1] > ll[2] - 1e-9
    assert ll[0] == pytest.approx(math.log(p.z_hit / (50 * math.sqrt(2 * math.pi))
                                           + p.z_random / p.range_max_mm), rel=1e-5)
    # off the map: the random floor, never an error
    far = m.log_likelihood(np.array([[1e6, -1e6, 0.0]]), b)
    assert far[0] == pytest.approx(math.log(p.z_random / p.range_max_mm), rel=1e-5)


def test_behind_wall_penalty_and_glass_exemption():
    # corridor: x < 300; a wall at x in [300, 400); the endpoint at x≈450 is beyond it
    corridor = np.zeros((5, 5), bool)
    corridor[:, :3] = True
    d = np.array([[3, 2, 1, 0, 1]] * 5, float) * 100.0
    p = MclParams(hit_sigma_mm=20, hit_sigma_range_frac=0.0, behind_wall_factor=0.1)
    parts = np.array([[150.0, 250.0, 0.0]])
    b = beams([0.0], [300.0])  # ends at x=450: 100 mm beyond the wall, outside the corridor
    solid = LikelihoodFieldModel(d, 100.0, p, corridor=corridor)
    glass = LikelihoodFieldModel(d, 100.0, p, corridor=corridor,
                                 glass_segments_mm=np.array([[350.0, 0.0, 350.0, 500.0]]))
    plain = LikelihoodFieldModel(d, 100.0, MclParams(hit_sigma_mm=20, hit_sigma_range_frac=0.0,
                                                     behind_wall_factor=1.0), corridor=corridor)
    l_solid, l_glass, l_plain = (m.log_likelihood(parts, b)[0] for m in (solid, glass, plain))
    assert l_solid == pytest.approx(l_plain + math.log(0.1), abs=0.05)
    assert l_glass == pytest.approx(l_plain, abs=1e-6)  # seen through glass: not penalised


def test_select_beams_drops_invalid_rear_and_thins_evenly():
    angles = np.arange(0, 360, 1.0)
    ranges = np.full(360, 2000.0)
    ranges[::7] = 0.0  # no return
    scan = Scan(1.0, angles, ranges, np.zeros(360, np.uint8), ranges > 0)
    p = MclParams(beams=60, no_return_beams=0)
    b = select_beams(scan, p, RobotParams())
    assert len(b) == 60
    deg = np.degrees(b.angle_rad) % 360
    assert not np.any((deg >= 120) & (deg <= 240))
    assert np.all(b.range_mm > 0)
    # the lidar mounting offset is in the forward coordinate
    front = np.argmin(np.abs(deg))
    assert b.forward_mm[front] == pytest.approx(70 + 2000 * math.cos(b.angle_rad[front]), abs=1e-2)
    # fewer valid beams than asked: all of them
    few = select_beams(scan, MclParams(beams=720, no_return_beams=0), RobotParams())
    assert len(few) == int(np.sum((ranges > 0) & ~((angles >= 120) & (angles <= 240))))


def test_compass_mixture_is_robust():
    c = CompassModel(MclParams(compass_sigma_deg=5, compass_outlier_weight=0.3,
                               compass_map_azimuth_deg=30))
    h = np.radians([0.0, 20.0, 180.0])
    ll = c.log_likelihood(h, 30.0)  # reading 30 = map heading 0
    assert ll[0] > ll[1] > -np.inf and ll[1] >= ll[2] - 1e-12
    # a 20° disturbance costs a bounded factor (the uniform floor), never zero
    assert ll[0] - ll[1] < math.log(1 + 0.7 / 0.3 * 1 / (5 * math.pi / 180) * 2 * math.pi
                                    / math.sqrt(2 * math.pi))
    hs = c.sample(10000, 30.0, np.random.default_rng(1))
    assert abs(np.median(hs)) < math.radians(1)


def test_deskew_moves_early_samples_back():
    angles = np.array([0.0, 90.0, 359.0])
    ranges = np.array([1000.0, 1000.0, 1000.0])
    scan = Scan(1.0, angles, ranges, np.zeros(3, np.uint8), np.ones(3, bool))
    p = MclParams(no_return_beams=0, scan_latency_s=0.0)
    still = select_beams(scan, p, RobotParams())
    moving = select_beams(scan, p, RobotParams(), motion=(100.0, 0.0, 0.0, 0.1))
    # the 0° sample was taken a whole period (100 mm of travel) before the stamp
    assert moving.forward_mm[0] == pytest.approx(still.forward_mm[0] - 100.0, abs=1e-3)
    assert moving.forward_mm[1] == pytest.approx(still.forward_mm[1] - 75.0, abs=1e-3)
    assert moving.forward_mm[2] == pytest.approx(still.forward_mm[2], abs=1.0)
    # a turn: the early sample's direction is turned back by the turn made since
    turning = select_beams(scan, p, RobotParams(), motion=(0.0, 0.0, 0.1, 0.1))
    assert turning.angle_rad[0] == pytest.approx(-0.1, abs=1e-6)


def test_deskew_uses_the_scans_own_sweep_duration():
    # a scanner that sweeps in 10 ms and reports every 0.5 s: the 0° sample was taken 10 ms
    # before the stamp, when the robot was 10/500 of the period's 500 mm behind (10 mm)
    angles = np.array([0.0, 90.0])
    ranges = np.array([1000.0, 1000.0])
    p = MclParams(no_return_beams=0, scan_latency_s=0.0)
    fast = Scan(1.0, angles, ranges, np.zeros(2, np.uint8), np.ones(2, bool), duration_s=0.01)
    still = select_beams(fast, p, RobotParams())
    moving = select_beams(fast, p, RobotParams(), motion=(500.0, 0.0, 0.0, 0.5))
    assert moving.forward_mm[0] == pytest.approx(still.forward_mm[0] - 10.0, abs=1e-3)
    assert moving.forward_mm[1] == pytest.approx(still.forward_mm[1] - 7.5, abs=1e-3)
    # unknown duration: the sweep is taken to fill the whole period (a spinning lidar)
    spin = Scan(1.0, angles, ranges, np.zeros(2, np.uint8), np.ones(2, bool))
    moving = select_beams(spin, p, RobotParams(), motion=(500.0, 0.0, 0.0, 0.5))
    assert moving.forward_mm[0] == pytest.approx(still.forward_mm[0] - 500.0, abs=1e-3)


def test_no_return_beam_through_a_solid_wall_is_penalised_not_through_glass():
    # 30 × 5 cells of 100 mm; corridor x < 1000, wall at x = 1000 (a glass door in one model)
    corridor = np.zeros((5, 30), bool)
    corridor[:, :10] = True
    d = np.abs(np.arange(30) - 10)[None, :].repeat(5, axis=0) * 100.0
    p = MclParams(no_return_beams=5, no_return_probes_mm=[400.0, 1200.0], no_return_weight=0.1,
                  behind_wall_factor=1.0, range_max_mm=8000)
    robot = RobotParams(lidar_offset_mm=0.0)
    angles = np.array([90.0, 270.0])  # right: toward the wall; left: toward x < 0 (off map)
    scan = Scan(0.0, angles, np.zeros(2), np.zeros(2, np.uint8), np.zeros(2, bool))
    b = select_beams(scan, p, robot)
    assert len(b) == 0 and len(b.probe_forward_mm) == 4
    solid = LikelihoodFieldModel(d, 100.0, p, corridor=corridor)
    glass = LikelihoodFieldModel(d, 100.0, p, corridor=corridor,
                                 glass_segments_mm=np.array([[1000.0, 0, 1000.0, 500.0]]))
    near_wall = np.array([[800.0, 250.0, 0.0]])  # facing +y, the wall 200 mm to the right
    # right beam: the probe at x = 2000 is beyond the solid wall → penalised; left beam: x = -400
    # is off the map → penalised too (behind the outer wall)
    assert solid.log_likelihood(near_wall, b)[0] == pytest.approx(2 * math.log(0.1))
    assert glass.log_likelihood(near_wall, b)[0] == pytest.approx(math.log(0.1))


def test_beam_model_glass_door_reading_past_it_is_not_penalised():
    from mikes.mcl.sensor import BeamModel

    walls = np.array([[1000.0, -500, 1000.0, 500.0],  # a glass door 1 m to the right
                      [3000.0, -500, 3000.0, 500.0]])  # a wall behind it
    glass = np.array([True, False])
    p = MclParams(hit_sigma_mm=30)
    robot_beam = Beams(np.array([0.0], np.float32), np.array([3000.0], np.float32),
                       np.array([math.pi / 2], np.float32), np.array([3000.0], np.float32),
                       np.zeros(1, bool), 0.0)
    parts = np.array([[0.0, 0.0, 0.0]])
    with_glass = BeamModel(walls, p, glass).log_likelihood(parts, robot_beam)[0]
    opaque = BeamModel(walls, p, None).log_likelihood(parts, robot_beam)[0]
    seen_far = BeamModel(walls[1:], p, None).log_likelihood(parts, robot_beam)[0]
    assert with_glass == pytest.approx(seen_far)  # explained by "passed the glass"
    assert opaque < with_glass - 3  # an opaque door would make that reading unlikely


def test_coarse_model_weighs_an_even_share_of_the_beams_scaled_up_to_all():
    # 30 × 30 cells of 100 mm, a wall along column 15; a scan of 12 beams and 6 no-return beams
    d = np.abs(np.arange(30) - 15)[None, :].repeat(30, axis=0) * 100.0
    corridor = np.zeros((30, 30), bool)
    corridor[:, :15] = True
    rng = np.random.default_rng(3)
    parts = np.column_stack([rng.uniform(200, 1400, 50), rng.uniform(200, 2800, 50),
                             rng.uniform(-math.pi, math.pi, 50)])
    f, r = rng.uniform(-900, 900, 12), rng.uniform(-900, 900, 12)
    pf, pr = rng.uniform(-2000, 2000, 2 * 6), rng.uniform(-2000, 2000, 2 * 6)
    b = beams(f, r)
    b = Beams(b.forward_mm, b.right_mm, b.angle_rad, b.range_mm, b.is_max, 0.0, 0.0,
              pf.astype(np.float32), pr.astype(np.float32))
    probes = [400.0, 1200.0]
    thin = LikelihoodFieldModel(d, 100.0, MclParams(coarse_beams=4, no_return_probes_mm=probes),
                                corridor=corridor)
    full = LikelihoodFieldModel(d, 100.0, MclParams(coarse_beams=0, no_return_probes_mm=probes),
                                corridor=corridor)
    # the sharp model and coarse_beams 0 use every beam; the coarse one 4 of 12 (every third)
    # and 2 of the 6 no-return beams (every third, both probes of each), each sum times 3
    assert np.array_equal(thin.log_likelihood(parts, b, coarse=False),
                          full.log_likelihood(parts, b, coarse=False))
    sub, b_scale, p_scale = thin.thinned(b)
    assert (len(sub), b_scale, p_scale) == (4, 3.0, 3.0)
    assert np.array_equal(sub.forward_mm, b.forward_mm[[0, 3, 6, 9]])
    assert np.array_equal(sub.probe_right_mm, b.probe_right_mm[[0, 3, 6, 9]])
    only_beams = Beams(*(getattr(sub, k) for k in ("forward_mm", "right_mm", "angle_rad",
                                                    "range_mm", "is_max")), 0.0)
    only_probes = Beams(*(np.zeros(0, np.float32),) * 4, np.zeros(0, bool), 0.0, 0.0,
                        sub.probe_forward_mm, sub.probe_right_mm)
    want = (3.0 * full.log_likelihood(parts, only_beams, coarse=True)
            + 3.0 * full.log_likelihood(parts, only_probes, coarse=True))
    assert thin.log_likelihood(parts, b, coarse=True) == pytest.approx(want, rel=1e-12)
    assert thin.thinned(b)[0] is sub  # once per scan
    assert full.thinned(b) == (b, 1.0, 1.0)
