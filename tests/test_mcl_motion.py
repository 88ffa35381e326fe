"""Motion model: exact with zero noise, seeded statistics match the four-alpha variances."""

import math

import numpy as np
import pytest

from mikes.geometry import Pose
from mikes.mcl.motion import DifferentialMotionModel, decompose
from mikes.odometry import OdometryDelta
from mikes.params import MclParams


def test_zero_noise_is_exact():
    model = DifferentialMotionModel(MclParams())
    starts = np.array([[0.0, 0.0, 0.0], [100.0, 50.0, math.pi / 2], [5.0, 5.0, -2.0]])
    delta = OdometryDelta.between(Pose(0, 0, 0), Pose(120.0, 300.0, 0.7))
    moved = model.sample(starts.copy(), delta, None)
    for s, m in zip(starts, moved, strict=True):
        want = delta.apply(Pose(*s))
        assert m[0] == pytest.approx(want.x_mm) and m[1] == pytest.approx(want.y_mm)
        assert math.remainder(m[2] - want.heading_rad, 2 * math.pi) == pytest.approx(0, abs=1e-12)


def test_backwards_and_in_place():
    rot1, trans, rot2 = decompose(OdometryDelta(-100.0, 0.0, 0.0))
    assert (rot1, trans, rot2) == (0.0, -100.0, 0.0)
    rot1, trans, rot2 = decompose(OdometryDelta(0.0, 0.0, 1.0))
    assert rot1 == 0.0 and trans == 0.0 and rot2 == pytest.approx(1.0)


def test_seeded_statistics_match_the_model():
    p = MclParams(rotation_noise_from_rotation=0.05, rotation_noise_from_translation=0.01,
                  translation_noise_from_translation=0.02, translation_noise_from_rotation=0.01)
    model = DifferentialMotionModel(p)
    rng = np.random.default_rng(7)
    n = 100_000
    delta = OdometryDelta(1000.0, 0.0, 0.0)  # 1 m straight ahead from heading 0
    out = model.sample(np.zeros((n, 3)), delta, rng)
    s1, st, s2 = model.noise_std(delta)
    assert st == pytest.approx(1000 * math.sqrt(0.02))
    assert np.hypot(out[:, 0], out[:, 1]).mean() == pytest.approx(1000.0, abs=3.0)
    assert np.hypot(out[:, 0], out[:, 1]).std() == pytest.approx(st, rel=0.02)
    assert out[:, 2].std() == pytest.approx(math.hypot(s1, s2), rel=0.02)
    # same seed → same particles
    again = model.sample(np.zeros((n, 3)), delta, np.random.default_rng(7))
    assert np.array_equal(out, again)
