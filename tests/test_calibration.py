"""Odometry self-calibration: recovers a known scale from a synthetic track, learns nothing from
unpinned stretches, rejects a wrong fix, forgets a stretch across a jump."""

import math
from dataclasses import replace

import numpy as np
import pytest

from mikes.geometry import Pose
from mikes.mcl.calibration import OdometryCalibration, compose
from mikes.mcl.estimate import Estimate, Hypothesis
from mikes.odometry import OdometryDelta
from mikes.params import OdometryParams

#: stretches end at the first pinned update (the tests below pin an end once)
ONCE = replace(OdometryParams(), calibration_pin_updates=1)
TRUE = np.array([1.03, math.radians(0.6) / 1000.0, 0.98])  # scale, drift rad/mm, turn scale


def _estimate(pose: Pose, sigma_mm: float, along_sigma_mm: float | None = None,
              weight: float = 1.0, localized: bool = True) -> Estimate:
    """An estimate at ``pose``: σ ``sigma_mm`` across, ``along_sigma_mm`` along its heading."""
    along = sigma_mm if along_sigma_mm is None else along_sigma_mm
    s, c = math.sin(pose.heading_rad), math.cos(pose.heading_rad)
    # along the heading (sin h, cos h) and across it (cos h, −sin h), in map x/y
    xx = along ** 2 * s * s + sigma_mm ** 2 * c * c
    yy = along ** 2 * c * c + sigma_mm ** 2 * s * s
    xy = (along ** 2 - sigma_mm ** 2) * s * c
    cov = (xx, xy, yy)
    hyp = Hypothesis(pose, weight, math.hypot(sigma_mm, along), 0.5, 500, cov)
    return Estimate(pose, hyp.spread_mm, 0.5, weight, localized, 500, None, [hyp], cov)


def _track(rng: np.random.Generator, legs_mm=(8000, 6000, 9000, 5000, 7000, 6000)):
    """Raw odometry steps and the true poses after each, for a drive of straight legs joined by
    right turns in place; the truth is the raw odometry under ``TRUE``."""
    truth = OdometryCalibration()
    truth.theta = TRUE.copy()
    pose = Pose(0.0, 0.0, 0.0)
    out = []  # (raw delta, true pose after it, within the last 1.5 m of a leg)
    for leg in legs_mm:
        n = int(leg / 30)
        for i in range(n):
            raw = OdometryDelta(30.0 + rng.normal(0, 0.3), 0.0, rng.normal(0, 1e-4))
            pose = truth.correct(raw).apply(pose)
            out.append((raw, pose, i >= n - 50))
        for _ in range(30):  # a 90° right turn in place in 30 steps
            raw = OdometryDelta(0.0, 0.0, math.radians(3.0))
            pose = truth.correct(raw).apply(pose)
            out.append((raw, pose, False))
    return out


def _drive(cal: OdometryCalibration, track, rng, along_unpinned_mm: float = 400.0,
           fix_noise_mm: float = 10.0) -> None:
    """Feed the track, a filter update every tenth increment; the estimate is pinned near
    each leg's end (a corner in view), with ``fix_noise_mm`` of error, else sure only across
    the corridor."""
    for i, (raw, pose, leg_end) in enumerate(track):
        cal.predict(raw)
        if i % 10:
            continue
        pin = leg_end
        noisy = Pose(pose.x_mm + rng.normal(0, fix_noise_mm),
                     pose.y_mm + rng.normal(0, fix_noise_mm),
                     pose.heading_rad + rng.normal(0, math.radians(0.3)))
        est = (_estimate(noisy, 15.0) if pin
               else _estimate(noisy, 30.0, along_unpinned_mm, localized=False))
        cal.update(est)


def test_compose_is_the_corrected_increments_applied_in_turn():
    rng = np.random.default_rng(1)
    cal = OdometryCalibration()
    cal.theta = TRUE.copy()
    raws = [OdometryDelta(rng.uniform(0, 40), rng.uniform(-2, 2), rng.uniform(-0.05, 0.05))
            for _ in range(200)]
    pose = Pose(0.0, 0.0, 0.0)
    for r in raws:
        pose = cal.correct(r).apply(pose)
    from mikes.mcl.motion import decompose

    got = compose(np.array([decompose(r) for r in raws]), TRUE)
    want = OdometryDelta.between(Pose(0.0, 0.0, 0.0), pose)
    assert got[0] == pytest.approx(want.forward_mm, abs=1e-6)
    assert got[1] == pytest.approx(want.right_mm, abs=1e-6)
    assert math.remainder(got[2] - want.turn_rad, 2 * math.pi) == pytest.approx(0, abs=1e-9)


def test_correct_scales_travel_and_adds_the_drift():
    cal = OdometryCalibration()
    cal.theta = np.array([1.05, 1e-5, 0.9])
    d = cal.correct(OdometryDelta(100.0, 0.0, 0.0))
    assert d.translation_mm == pytest.approx(105.0)
    assert d.turn_rad == pytest.approx(1e-5 * 100.0)
    assert cal.correct(OdometryDelta(0.0, 0.0, 1.0)).turn_rad == pytest.approx(0.9)
    back = cal.correct(OdometryDelta(-100.0, 0.0, 0.0))
    assert back.forward_mm == pytest.approx(-105.0, rel=1e-6)
    assert back.turn_rad == pytest.approx(-1e-5 * 100.0)


def test_recovers_a_known_scale_drift_and_turn_scale_from_a_synthetic_track():
    rng = np.random.default_rng(7)
    track = _track(rng, (8000, 6000, 9000, 5000, 7000, 6000) * 3)  # ~123 m
    cal = OdometryCalibration()
    _drive(cal, track, rng)
    fig = cal.figure()
    assert fig.stretches_used >= 12
    assert fig.stretches_rejected == 0
    assert fig.scale == pytest.approx(TRUE[0], abs=max(3 * fig.scale_sigma, 0.002))
    assert fig.scale_sigma < 0.005  # from 0.03 before
    assert fig.drift_deg_per_m == pytest.approx(0.6, abs=0.15)
    assert fig.turn_scale == pytest.approx(TRUE[2], abs=0.01)
    # the remaining uncertainty over 15 m: the systematic part is scale σ · D
    assert cal.along_sigma_mm(15000.0) == pytest.approx(
        math.hypot(fig.scale_sigma * 15000.0, 20.0 * math.sqrt(15.0)))


def test_learns_nothing_from_unpinned_stretches():
    rng = np.random.default_rng(3)
    cal = OdometryCalibration()
    track = [(raw, pose, False) for raw, pose, _ in _track(rng)]
    for i, (raw, pose, _) in enumerate(track):
        cal.predict(raw)
        if i % 10 == 0:  # sure across the corridor, 150 mm along: localized but not pinned
            cal.update(_estimate(pose, 15.0, 150.0))
    fig = cal.figure()
    assert fig.stretches_used == 0
    assert fig.scale == 1.0 and fig.scale_sigma == pytest.approx(0.03)


def test_a_wrong_fix_is_rejected_not_learned():
    cal = OdometryCalibration(ONCE)
    cal.update(_estimate(Pose(0.0, 0.0, 0.0), 15.0))
    # 9 m straight ahead; the filter slides onto a look-alike stretch, its estimate running
    # 20 % ahead of the odometry, and ends pinned there, 1.8 m beyond the true place
    for i in range(1, 301):
        cal.predict(OdometryDelta(30.0, 0.0, 0.0))
        if i % 10 == 0 and i < 300:
            cal.update(_estimate(Pose(0.0, 36.0 * i, 0.0), 30.0, 400.0, localized=False))
    cal.update(_estimate(Pose(0.0, 10800.0, 0.0), 15.0))
    fig = cal.figure()
    assert (fig.stretches_used, fig.stretches_rejected) == (0, 1)
    assert fig.scale == 1.0
    assert cal.last_outcome.startswith("rejected")
    # a fix that jumps there at once is a jump: dropped, not measured
    for _ in range(100):
        cal.predict(OdometryDelta(30.0, 0.0, 0.0))
    cal.update(_estimate(Pose(0.0, 10800.0 + 3000.0 + 1500.0, 0.0), 15.0))
    assert cal.figure().stretches_used == 0
    assert cal.last_outcome.startswith("dropped")


def test_a_jump_or_a_doubt_in_between_drops_the_stretch():
    class Gate:
        switches = 0
        rejected = 0

    gate = Gate()
    cal = OdometryCalibration(ONCE)
    cal.update(_estimate(Pose(0.0, 0.0, 0.0), 15.0), gate)
    for i in range(300):
        cal.predict(OdometryDelta(30.0, 0.0, 0.0))
        if i == 150:
            gate.switches = 1  # kidnapped: the gate took a far place
            cal.update(_estimate(Pose(0.0, 4500.0, 0.0), 30.0, 400.0, localized=False), gate)
    cal.update(_estimate(Pose(0.0, 9270.0, 0.0), 15.0), gate)
    assert cal.figure().stretches_used == 0
    assert cal.figure().stretches_dropped == 1
    # an update without a dominant hypothesis in between (a recovery) drops it as well
    for _ in range(300):
        cal.predict(OdometryDelta(30.0, 0.0, 0.0))
    doubt = _estimate(Pose(0.0, 14000.0, 0.0), 30.0, 400.0, localized=False)
    cal.update(replace(doubt, weight=0.3), gate)
    cal.update(_estimate(Pose(0.0, 18540.0, 0.0), 15.0), gate)
    assert cal.figure().stretches_used == 0
    assert cal.figure().stretches_dropped == 2


def test_disabled_changes_nothing():
    cal = OdometryCalibration(replace(OdometryParams(), calibration=False))
    d = OdometryDelta(30.0, 1.0, 0.01)
    assert cal.predict(d) == d
    assert cal.update(_estimate(Pose(0.0, 0.0, 0.0), 15.0)) is False


def test_learned_values_stay_within_their_bounds():
    cal = OdometryCalibration(replace(ONCE, calibration_scale_sigma=0.5,
                                      calibration_max_scale_error=0.05,
                                      calibration_gate_chi2=1000.0,
                                      calibration_jump_mm=100000.0))
    cal.update(_estimate(Pose(0.0, 0.0, 0.0), 15.0))
    for _ in range(300):
        cal.predict(OdometryDelta(30.0, 0.0, 0.0))
    cal.update(_estimate(Pose(0.0, 9000.0 * 1.3, 0.0), 15.0))  # 30 % long
    assert cal.figure().stretches_used == 1
    assert cal.scale == pytest.approx(1.05)


def test_travel_since_the_last_pin_bounds_the_along_error():
    cal = OdometryCalibration()
    assert cal.figure().along_sigma_now_mm == math.inf  # nothing pinned yet
    cal.update(_estimate(Pose(0.0, 0.0, 0.0), 15.0))
    for i in range(1, 501):  # 15 m of featureless corridor after the pin
        cal.predict(OdometryDelta(30.0, 0.0, 0.0))
        if i % 10 == 0:
            cal.update(_estimate(Pose(0.0, 30.0 * i, 0.0), 15.0, 300.0, localized=False))
    fig = cal.figure()
    assert fig.travel_since_pin_mm == pytest.approx(15000.0)
    # prior σ 3 % over 15 m: 450 mm systematic, 77 mm random
    assert fig.along_sigma_now_mm == pytest.approx(math.hypot(450.0, 20.0 * math.sqrt(15.0)))
    assert fig.as_dict()["along_sigma_now_mm"] == pytest.approx(fig.along_sigma_now_mm, abs=0.1)
    cal.update(_estimate(Pose(0.0, 15000.0, 0.0), 15.0))
    assert cal.figure().travel_since_pin_mm == 0.0


def _noisy_legs(cal: OdometryCalibration, rng: np.random.Generator) -> None:
    """16 legs of 8 m, each then a right turn in place, on an odometry with 10 % noise per
    0.5 m step and per turn and no scale error; pinned at each leg's end and after each turn,
    unsure along the corridor in between."""
    pose = Pose(0.0, 0.0, 0.0)
    cal.update(_estimate(pose, 15.0))
    for _leg in range(16):
        for _ in range(16):
            pose = OdometryDelta(500.0, 0.0, 0.0).apply(pose)
            t_m = 0.5 * (1.0 + 0.1 * rng.standard_normal())
            cal.predict(OdometryDelta(1000.0 * t_m, 0.0, math.sqrt(2 * 0.002) * 0.5
                                      * rng.standard_normal()))
            cal.update(_estimate(pose, 30.0, 400.0, localized=False))
        cal.update(_estimate(pose, 15.0))
        pose = OdometryDelta(0.0, 0.0, math.pi / 2).apply(pose)
        cal.predict(OdometryDelta(0.0, 0.0, math.pi / 2 * (1.0 + 0.1 * rng.standard_normal())))
        cal.update(_estimate(pose, 15.0))


def test_per_step_odometry_noise_is_taken_as_noise_not_as_wrong_fixes():
    """Told the bench's per-step noise, the calibration rejects (almost) no stretch and stays
    near 1 (such a noisy odometry biases it by 1–3 %: see README); not told, most stretches
    look like wrong fixes."""
    cal = OdometryCalibration(ONCE, step_alphas=(0.01, 0.002, 0.01, 0.002))
    _noisy_legs(cal, np.random.default_rng(11))
    fig = cal.figure()
    assert fig.stretches_used >= 12 and fig.stretches_rejected <= 1
    assert abs(fig.scale - 1.0) <= 0.04 and abs(fig.turn_scale - 1.0) <= 0.04
    blind = OdometryCalibration(ONCE)
    _noisy_legs(blind, np.random.default_rng(11))
    assert blind.figure().stretches_rejected >= 8
