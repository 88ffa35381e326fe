"""Position covariance of a hypothesis and its component along a direction."""

import math

import numpy as np
import pytest

from mikes.mcl.estimate import position_covariance, sigma_along_mm


def test_elongated_cloud_is_unsure_along_and_sure_across() -> None:
    rng = np.random.default_rng(3)
    n = 20000
    along = rng.normal(0.0, 400.0, n)
    across = rng.normal(0.0, 40.0, n)
    heading = math.radians(30.0)
    c, s = math.cos(heading), math.sin(heading)
    particles = np.column_stack([c * along - s * across, s * along + c * across, np.zeros(n)])
    cov = position_covariance(particles, np.ones(n))
    assert sigma_along_mm(cov, heading) == pytest.approx(400.0, rel=0.03)
    assert sigma_along_mm(cov, heading + math.pi / 2) == pytest.approx(40.0, rel=0.03)


def test_weights_matter() -> None:
    particles = np.array([[0.0, 0.0, 0.0], [1000.0, 0.0, 0.0]])
    assert sigma_along_mm(position_covariance(particles, np.array([1.0, 0.0])), 0.0) == 0.0
    spread = sigma_along_mm(position_covariance(particles, np.array([1.0, 1.0])), 0.0)
    assert spread == pytest.approx(500.0)


def test_localized_needs_the_along_corridor_sigma_small() -> None:
    # a cloud sure across a corridor (20 mm) but unsure along it (200 mm): not localized,
    # although its heading is sharp and all weight is in one hypothesis
    from mikes.mcl.estimate import estimate, sigma_major_mm
    from mikes.params import MclParams

    rng = np.random.default_rng(4)
    n = 4000
    p = MclParams()
    long_cloud = np.column_stack([rng.normal(5000, 200, n), rng.normal(3000, 20, n),
                                  rng.normal(0.0, 0.01, n)])
    est = estimate(long_cloud, np.ones(n), p)
    assert est.sigma_major_mm == pytest.approx(200, rel=0.05)
    assert est.sigma_along_mm(0.0) == pytest.approx(200, rel=0.05)
    assert not est.localized
    round_cloud = np.column_stack([rng.normal(5000, 30, n), rng.normal(3000, 30, n),
                                   rng.normal(0.0, 0.01, n)])
    assert estimate(round_cloud, np.ones(n), p).localized
    assert sigma_major_mm((900.0, 0.0, 100.0)) == pytest.approx(30.0)
    assert sigma_major_mm((500.0, 400.0, 500.0)) == pytest.approx(30.0)
