"""The bench's odometry-noise generator: exact without noise, the model's variances with it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mikes.bench.odometry_noise import NoiseAlphas, add_noise, compose, decompose, noisy_odometry


def test_decompose_and_compose_are_inverse_even_for_big_turns_and_reversing():
    p = np.array([[0.0, 0.0, 0.0], [0.0, 1000.0, 0.0], [500.0, 1000.0, 2.0],  # 115° turn
                  [500.0, 1000.0, -1.0],  # in place
                  [500.0 - 300 * math.sin(-1.0), 1000.0 - 300 * math.cos(-1.0), -1.1]])  # back
    inc = decompose(p)
    assert inc[1, 1] == pytest.approx(500.0) and inc[2, 0] == 0.0 and inc[2, 1] == 0.0
    assert inc[3, 1] == pytest.approx(-300.0) and abs(inc[3, 0]) < 0.2  # reversing: small turns
    np.testing.assert_allclose(compose(p[0], inc), p, atol=1e-9)
    np.testing.assert_allclose(noisy_odometry(p, NoiseAlphas().scaled(0.0),
                                              np.random.default_rng(1)), p, atol=1e-9)


@pytest.mark.parametrize("k", [1.0, 4.0])
def test_noise_has_the_model_variances(k):
    a = NoiseAlphas().scaled(k)
    rot1, trans_mm, rot2 = 0.3, 800.0, -0.5
    n = 40000
    inc = np.tile([rot1, trans_mm, rot2], (n, 1))
    noisy = add_noise(inc, a, np.random.default_rng(7)) - inc
    t = trans_mm / 1000.0
    want = np.array([a.rot_from_rot * rot1**2 + a.rot_from_trans * t**2,
                     1e6 * (a.trans_from_trans * t**2 + a.trans_from_rot * (rot1**2 + rot2**2)),
                     a.rot_from_rot * rot2**2 + a.rot_from_trans * t**2])
    var = noisy.var(axis=0)
    # the sample variance of n normal draws has a relative sd of sqrt(2/n) = 0.7 %: allow 4 %
    np.testing.assert_allclose(var, want, rtol=0.04)
    np.testing.assert_allclose(noisy.mean(axis=0), 0.0, atol=4 * np.sqrt(want / n).max())
    # independent components
    assert abs(np.corrcoef(noisy.T)[0, 1]) < 0.03 and abs(np.corrcoef(noisy.T)[0, 2]) < 0.03


def test_defaults_are_about_ten_percent_and_seeded():
    a = NoiseAlphas()
    assert (a.rot_from_rot, a.rot_from_trans, a.trans_from_trans, a.trans_from_rot) == (
        0.01, 0.002, 0.01, 0.002)
    p = np.column_stack([np.zeros(50), np.arange(50) * 300.0, np.zeros(50)])  # facing +y
    one = noisy_odometry(p, a, np.random.default_rng([3, 0]))
    assert np.array_equal(one, noisy_odometry(p, a, np.random.default_rng([3, 0])))
    assert not np.array_equal(one, noisy_odometry(p, a, np.random.default_rng([4, 0])))
    steps = np.hypot(*np.diff(one[:, :2], axis=0).T)
    assert 0.05 < np.std(steps - 300.0) / 300.0 < 0.15
