"""Resampling, ESS policy, KLD counts, estimate clustering and the localized flag."""

import math

import numpy as np
import pytest

from mikes.mcl.estimate import estimate, hypotheses
from mikes.mcl.kld import kld_bound, kld_count
from mikes.mcl.resample import ess, should_resample, systematic
from mikes.params import MclParams


def test_systematic_is_proportional_and_low_variance():
    w = np.array([0.1, 0.2, 0.3, 0.4])
    idx = systematic(w, 1000, np.random.default_rng(3))
    counts = np.bincount(idx, minlength=4)
    assert np.all(np.abs(counts - 1000 * w) <= 1)  # systematic: off by at most one
    assert np.array_equal(idx, systematic(w, 1000, np.random.default_rng(3)))


def test_ess_policy():
    assert ess(np.full(100, 0.01)) == pytest.approx(100)
    w = np.zeros(100)
    w[0] = 1.0
    assert ess(w) == pytest.approx(1)
    assert should_resample(w, 0.5) and not should_resample(np.full(100, 0.01), 0.5)


def test_kld_count_grows_with_spread():
    p = MclParams(particles_min=100, particles_max=20000)
    rng = np.random.default_rng(1)
    tight = np.column_stack([rng.normal(5125, 20, 20000), rng.normal(5125, 20, 20000),
                             rng.normal(0.09, 0.01, 20000)])
    wide = np.column_stack([rng.uniform(0, 40000, 20000), rng.uniform(0, 40000, 20000),
                            rng.uniform(-math.pi, math.pi, 20000)])
    assert kld_count(tight, p) == 100
    assert kld_count(wide, p) == 20000
    assert kld_bound(50, 0.05, 2.33) > kld_bound(10, 0.05, 2.33)


def test_estimate_two_clusters_and_localized():
    p = MclParams()
    rng = np.random.default_rng(2)
    a = np.column_stack([rng.normal(1000, 30, 600), rng.normal(2000, 30, 600),
                         rng.normal(0.3, 0.01, 600)])
    b = np.column_stack([rng.normal(9000, 30, 400), rng.normal(2000, 30, 400),
                         rng.normal(-2.0, 0.01, 400)])
    parts = np.vstack([a, b])
    hyps = hypotheses(parts, np.ones(1000), p, k=3)
    assert len(hyps) == 2
    assert hyps[0].pose.x_mm == pytest.approx(1000, abs=10) and hyps[0].weight == pytest.approx(0.6)
    assert hyps[1].pose.heading_rad == pytest.approx(-2.0, abs=0.01)
    assert not estimate(parts, np.ones(1000), p).localized  # 60 % is not clear dominance
    w = np.r_[np.ones(600), np.full(400, 0.01)]
    est = estimate(parts, w, p)
    assert est.localized and est.spread_mm < 60 and est.pose.y_mm == pytest.approx(2000, abs=10)
    # circular mean across ±π
    c = np.column_stack([np.full(10, 0.0), np.full(10, 0.0), np.r_[np.full(5, 3.1),
                                                                  np.full(5, -3.1)]])
    assert abs(estimate(c, np.ones(10), p).pose.heading_rad) == pytest.approx(math.pi, abs=0.01)
