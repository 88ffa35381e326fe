"""The localizer's fast paths against straightforward implementations of the same arithmetic.

The speed work on the update (issue 12) must not change what the filter computes: every fast
path here is compared for exact equality (``==`` on floats) with the plain formula it replaces,
on clouds where the two could part (ties, headings at ±π, several clusters).
"""

import math

import numpy as np
import pytest
from scipy import ndimage

from mikes.geometry import TWO_PI, mod_2pi, wrap_angle
from mikes.mcl.estimate import Hypothesis, hypotheses, position_covariance
from mikes.mcl.kld import kld_bound, kld_count
from mikes.params import MclParams


def _plain_wrap(a):
    return (a + math.pi) % TWO_PI - math.pi


def test_wrap_angle_and_mod_2pi_equal_the_modulo():
    rng = np.random.default_rng(7)
    for scale in (0.5, math.pi, 6.0, 7.0, 40.0):
        a = rng.uniform(-scale, scale, 500)
        a[:4] = [-math.pi, math.pi, np.nextafter(math.pi, 0.0), -0.0]
        # where one turn is added or taken (differences of wrapped angles): its edges
        a[4:10] = [-3 * math.pi, np.nextafter(-math.pi, -4.0), -math.pi - 1e-17,
                   3 * math.pi - 1e-15, np.nextafter(3 * math.pi, 0.0), -math.pi + 1e-17]
        assert np.array_equal(wrap_angle(a), _plain_wrap(a))
        assert np.array_equal(mod_2pi(a), np.mod(a, TWO_PI))
    assert np.isnan(wrap_angle(np.array([0.0, np.nan]))[1])
    assert wrap_angle(3 * math.pi) == _plain_wrap(3 * math.pi)


def _plain_weighted_pose(particles, weights):
    w = weights / weights.sum()
    mx = float(np.dot(w, particles[:, 0]))
    my = float(np.dot(w, particles[:, 1]))
    s = float(np.dot(w, np.sin(particles[:, 2])))
    c = float(np.dot(w, np.cos(particles[:, 2])))
    var = float(np.dot(w, (particles[:, 0] - mx) ** 2 + (particles[:, 1] - my) ** 2))
    r = min(math.hypot(s, c), 1.0)
    spread_deg = math.degrees(math.sqrt(-2.0 * math.log(r))) if r > 0 else 180.0
    return (mx, my, math.atan2(s, c)), math.sqrt(max(var, 0.0)), spread_deg


def _plain_hypotheses(particles, weights, params, k):
    """The clustering as first written: every weighted mean recomputed from its members."""
    w = weights / float(weights.sum())
    cell = params.cluster_cell_mm
    nh = max(1, int(round(360.0 / params.cluster_cell_deg)))
    bx = ((particles[:, 0] - particles[:, 0].min()) / cell).astype(np.int64)
    by = ((particles[:, 1] - particles[:, 1].min()) / cell).astype(np.int64)
    bh = (np.mod(particles[:, 2], 2 * math.pi) / (2 * math.pi) * nh).astype(np.int64) % nh
    nx, ny = int(bx.max()) + 1, int(by.max()) + 1
    flat = (bx * ny + by) * nh + bh
    remaining = np.ones(len(particles), dtype=bool)
    out, left = [], 1.0
    for _ in range(k):
        if not remaining.any() or left < 1e-3:
            break
        grid = np.bincount(flat[remaining], w[remaining], minlength=nx * ny * nh)
        grid = ndimage.uniform_filter(grid.reshape(nx, ny, nh), size=3,
                                      mode=("constant", "constant", "wrap"))
        peak = int(np.argmax(grid))
        if grid.flat[peak] <= 0:
            break
        pbx, rem = divmod(peak, ny * nh)
        pby, pbh = divmod(rem, nh)
        near = (remaining & (np.abs(bx - pbx) <= 1) & (np.abs(by - pby) <= 1)
                & (np.abs((bh - pbh + nh // 2 + nh) % nh - nh // 2) <= 1))
        if not near.any() or w[near].sum() <= 0:
            break
        centre = _plain_weighted_pose(particles[near], w[near])[0]
        members = remaining
        for _refine in range(2):
            dx = particles[:, 0] - centre[0]
            dy = particles[:, 1] - centre[1]
            dh = np.abs(_plain_wrap(particles[:, 2] - centre[2]))
            members = (remaining & (dx * dx + dy * dy <= params.cluster_radius_mm ** 2)
                       & (dh <= math.radians(params.cluster_radius_deg)))
            if not members.any() or w[members].sum() <= 0:
                members = near
                break
            centre = _plain_weighted_pose(particles[members], w[members])[0]
        pose, spread_mm, spread_deg = _plain_weighted_pose(particles[members], w[members])
        out.append((pose, float(w[members].sum()), spread_mm, spread_deg, int(members.sum()),
                    position_covariance(particles[members], w[members])))
        remaining &= ~members
        left -= out[-1][1]
    return out


def _as_tuple(h: Hypothesis):
    return ((h.pose.x_mm, h.pose.y_mm, h.pose.heading_rad), h.weight, h.spread_mm,
            h.spread_deg, h.count, h.cov_mm2)


@pytest.mark.parametrize("seed", range(6))
def test_hypotheses_equal_the_plain_clustering(seed):
    rng = np.random.default_rng(9100 + seed)
    parts = []
    for _ in range(int(rng.integers(1, 4))):  # one to three clusters, some across ±π
        n = int(rng.integers(5, 400))
        parts.append(np.column_stack([rng.normal(rng.uniform(0, 8000), rng.uniform(20, 600), n),
                                      rng.normal(rng.uniform(0, 3000), rng.uniform(20, 600), n),
                                      wrap_angle(rng.normal(rng.choice([0.3, math.pi]), 0.2,
                                                            n))]))
    cloud = np.vstack(parts)
    # uniform weights make ties in the density grid; a power law makes a dominant particle
    weights = np.ones(len(cloud)) if seed % 2 else rng.random(len(cloud)) ** 8
    params = MclParams()
    got = [_as_tuple(h) for h in hypotheses(cloud, weights, params, k=3)]
    assert got == _plain_hypotheses(cloud, weights, params, 3)
    given = hypotheses(cloud, weights, params, k=3,
                       sin_cos=(np.sin(cloud[:, 2]), np.cos(cloud[:, 2])))
    assert [_as_tuple(h) for h in given] == got


@pytest.mark.parametrize("seed", range(3))
def test_hypotheses_of_a_tracking_cloud_equal_the_plain_clustering(seed):
    """One compact cloud (all of it the first hypothesis's members: no copies are made), with
    a few strays and without."""
    rng = np.random.default_rng(9150 + seed)
    cloud = np.column_stack([rng.normal(21500, 80, 2000), rng.normal(36630, 60, 2000),
                             wrap_angle(rng.normal(math.pi - 0.01, 0.02, 2000))])
    if seed:
        cloud[:seed * 7] = [30000.0, 20000.0, 1.0]
    weights = rng.random(len(cloud))
    params = MclParams()
    got = [_as_tuple(h) for h in hypotheses(cloud, weights, params, k=2)]
    assert got == _plain_hypotheses(cloud, weights, params, 2)
    assert got[0][4] == 2000 - seed * 7


@pytest.mark.parametrize("heading", [0.3, math.pi - 0.01, -0.001, math.radians(29.99)])
def test_a_compact_cloud_skips_the_density_grid_with_the_same_hypotheses(heading, monkeypatch):
    """A tracking cloud (all of it within one peak's cells and the clustering radii) is one
    hypothesis, found without the grid: the same as the grid's, also across ±π and at a
    heading cell's edge; a cloud with a stray cluster or wider than the radius is not."""
    import mikes.mcl.estimate as estimate

    rng = np.random.default_rng(9160)
    params = MclParams()
    for spread_mm, strays, fast in ((80.0, 0, True), (150.0, 0, True), (80.0, 9, False),
                                    (900.0, 0, False)):
        cloud = np.column_stack([rng.normal(21500, spread_mm, 2000),
                                 rng.normal(36630, 0.7 * spread_mm, 2000),
                                 wrap_angle(rng.normal(heading, 0.02, 2000))])
        cloud[:strays] = [30000.0, 20000.0, 1.0]
        weights = rng.random(len(cloud)) ** 4
        weights[5] = 0.0  # (a particle outside the corridor)
        got = hypotheses(cloud, weights, params, k=2)
        w = weights / weights.sum()
        taken = estimate._one_cluster(cloud, w, params, float(cloud[:, 0].min()),
                                      float(cloud[:, 1].min()), 12, None) is not None
        assert taken == fast
        with monkeypatch.context() as m:
            m.setattr(estimate, "_one_cluster", lambda *args: None)
            assert [_as_tuple(h) for h in got] == [
                _as_tuple(h) for h in hypotheses(cloud, weights, params, k=2)]
        if fast:
            assert len(got) == 1 and got[0].count == 2000


def _plain_kld_count(stream, params, lo):
    """The sequential test written with np.unique's first occurrences."""
    from mikes.mcl.kld import bin_ids

    m = stream.shape[0]
    _, first = np.unique(bin_ids(stream, params), return_index=True)
    new_bin = np.zeros(m, dtype=np.int64)
    new_bin[first] = 1
    need = kld_bound(np.cumsum(new_bin), params.kld_epsilon, params.kld_z)
    ok = np.flatnonzero((np.arange(1, m + 1) >= need) & (np.arange(1, m + 1) >= lo))
    n = int(ok[0]) + 1 if ok.size else m
    return int(min(max(n, lo), params.particles_max, m))


@pytest.mark.parametrize("spread_mm", [5.0, 200.0, 3000.0, 30000.0])
def test_kld_count_equals_the_plain_test(spread_mm):
    params = MclParams(particles_min=50, particles_max=20000)
    rng = np.random.default_rng(9200)
    stream = np.column_stack([rng.normal(5000, spread_mm, 6000), rng.normal(-3000, spread_mm, 6000),
                              wrap_angle(rng.normal(3.0, spread_mm / 3000.0, 6000))])
    stream = stream[rng.integers(0, 6000, 6000)]  # repeated draws, as resampling gives
    for lo in (50, 500):
        assert kld_count(stream, params, lo) == _plain_kld_count(stream, params, lo)


@pytest.mark.parametrize("spread_mm", [30.0, 150.0, 600.0, 3000.0])
def test_keeps_minimum_only_when_the_kld_test_keeps_the_minimum(spread_mm):
    from mikes.mcl.kld import bin_labels, keeps_minimum

    params = MclParams(particles_min=50, particles_max=20000)
    rng = np.random.default_rng(9210)
    cloud = np.column_stack([rng.normal(5000, spread_mm, 2000),
                             rng.normal(-3000, spread_mm, 2000),
                             wrap_angle(rng.normal(3.0, spread_mm / 3000.0, 2000))])
    labels, n_labels = bin_labels(cloud, params)
    for lo in (50, 500, 2000):
        if keeps_minimum(labels, n_labels, params, lo):
            for _ in range(5):
                draws = rng.integers(0, 2000, 2 * lo + 7)
                assert kld_count(None, params, lo, labels=(labels[draws], n_labels)) == lo
    if spread_mm <= 150.0:  # a tracking cloud: the short cut is taken
        assert keeps_minimum(labels, n_labels, params, 2000)
    if spread_mm >= 3000.0:  # spread over many bins: the test must weigh the draws
        assert not keeps_minimum(labels, n_labels, params, 50)


def test_a_plain_field_borrowing_the_corridor_tables_scores_as_its_own():
    """The arrival check's plain field uses the localizer's tables, patched behind walls."""
    from mikes.mcl.sensor import Beams, LikelihoodFieldModel

    rng = np.random.default_rng(9300)
    yy, xx = np.mgrid[0:90, 0:120]
    d = np.minimum(np.abs(yy - 45.0) * 50.0, 2000.0)  # a corridor along x, walls at ±25 cells
    d = np.abs(d - 1250.0) + rng.uniform(0, 30, d.shape)
    corridor = np.abs(yy - 45) < 25
    params = MclParams(global_cell_factor=1)  # coarse tables at the fine cell: borrowed too
    donor = LikelihoodFieldModel(d, 50.0, params, corridor=corridor)
    assert donor.behind_wall.any()
    n_beams = 40
    ang = np.linspace(-2.0, 2.0, n_beams)
    rng_mm = rng.uniform(300, 7000, n_beams)
    beams = Beams(forward_mm=(rng_mm * np.cos(ang)).astype(np.float32),
                  right_mm=(rng_mm * np.sin(ang)).astype(np.float32),
                  angle_rad=ang.astype(np.float32), range_mm=rng_mm.astype(np.float32),
                  is_max=np.zeros(n_beams, bool), lidar_offset_mm=0.0)
    parts = np.column_stack([rng.uniform(0, 6000, 300), rng.uniform(1000, 3500, 300),
                             rng.uniform(-math.pi, math.pi, 300)])
    for coarse in (False, True):
        donor.level_table(coarse)
        plain = LikelihoodFieldModel(d, 50.0, params)
        own = LikelihoodFieldModel(d.copy(), 50.0, params)  # another array: no donor
        got = plain.log_likelihood(parts, beams, coarse=coarse)
        assert plain._borrowed[int(coarse)] is donor and own._borrowed[int(coarse)] is None
        assert np.array_equal(got, own.log_likelihood(parts, beams, coarse=coarse))
        assert not np.array_equal(got, donor.log_likelihood(parts, beams, coarse=coarse))


def test_coarse_tables_hold_the_log_mean_density_of_the_fine_cells_they_cover():
    """A coarse cell (global_cell_factor² fine cells, fewer at the ragged edges) holds the log
    of the mean density of the wide-sigma field over its fine cells; lookups use that grid."""
    from mikes.mcl.sensor import Beams, LikelihoodFieldModel

    rng = np.random.default_rng(9301)
    yy, _ = np.mgrid[0:37, 0:53]  # not multiples of the factor
    d_shape = yy.shape
    d = np.abs(np.minimum(np.abs(yy - 18.0) * 50.0, 2000.0) - 700.0) + rng.uniform(0, 30, d_shape)
    corridor = np.abs(yy - 18) < 14
    f = 4
    fine = LikelihoodFieldModel(d, 50.0, MclParams(global_cell_factor=1), corridor=corridor)
    model = LikelihoodFieldModel(d, 50.0, MclParams(global_cell_factor=f), corridor=corridor)
    ref = fine.level_table(True).reshape(fine.n_classes, d_shape[0] + 2, d_shape[1] + 2)
    got = model.level_table(True)
    cell, rows, cols = model.level_grids[1]
    assert (cell, rows, cols) == (200.0, 10, 14)
    assert got.size == model.n_classes * (rows + 2) * (cols + 2)
    got = got.reshape(model.n_classes, rows + 2, cols + 2)
    for k in range(model.n_classes):
        for r in range(rows):
            for c in range(cols):
                block = ref[k, 1 + r * f:1 + min((r + 1) * f, d_shape[0]),
                            1 + c * f:1 + min((c + 1) * f, d_shape[1])].astype(np.float64)
                want = math.log(float(np.mean(np.exp(block))))
                assert got[k, 1 + r, 1 + c] == pytest.approx(want, rel=1e-5)
        assert np.all(got[k, 0] == got[k, 0, 0]) and np.all(got[k, :, -1] == got[k, 0, 0])
    # an endpoint scores the coarse cell it falls in; the fine level is unchanged
    n_beams = 30
    ang = np.linspace(-1.5, 1.5, n_beams)
    rng_mm = rng.uniform(300, 3000, n_beams)
    beams = Beams(forward_mm=(rng_mm * np.cos(ang)).astype(np.float32),
                  right_mm=(rng_mm * np.sin(ang)).astype(np.float32),
                  angle_rad=ang.astype(np.float32), range_mm=rng_mm.astype(np.float32),
                  is_max=np.zeros(n_beams, bool), lidar_offset_mm=0.0)
    parts = np.column_stack([rng.uniform(0, 2650, 50), rng.uniform(300, 1500, 50),
                             rng.uniform(-math.pi, math.pi, 50)])
    offsets = model.beam_offsets(beams, coarse=True)
    flat = got.ravel()
    for i, (x, y, h) in enumerate(parts):
        ex = x + beams.forward_mm * math.sin(h) + beams.right_mm * math.cos(h)
        ey = y + beams.forward_mm * math.cos(h) - beams.right_mm * math.sin(h)
        ix = np.clip(np.floor(ex / cell).astype(int) + 1, 0, cols + 1)
        iy = np.clip(np.floor(ey / cell).astype(int) + 1, 0, rows + 1)
        want = float(np.sum(flat[offsets + iy * (cols + 2) + ix].astype(np.float64)))
        assert model.log_likelihood(parts[i:i + 1], beams, coarse=True)[0] == pytest.approx(
            want, abs=1e-3)
    assert np.array_equal(model.log_likelihood(parts, beams, coarse=False),
                          fine.log_likelihood(parts, beams, coarse=False))


def test_the_likelihood_from_given_sines_and_cosines_equals_its_own():
    """The update hands the sensor model the headings' sines and cosines it also clusters
    with: the same sums, in chunks and with no-return probes too."""
    from mikes.mcl.sensor import Beams, LikelihoodFieldModel

    rng = np.random.default_rng(9310)
    yy, _ = np.mgrid[0:90, 0:120]
    d = np.abs(np.minimum(np.abs(yy - 45.0) * 50.0, 2000.0) - 1250.0) + rng.uniform(0, 30,
                                                                                 yy.shape)
    model = LikelihoodFieldModel(d, 50.0, MclParams(), corridor=np.abs(yy - 45) < 25)
    n_beams = 30
    ang = np.linspace(-2.0, 2.0, n_beams)
    r_mm = rng.uniform(300, 7000, n_beams)
    probes = np.array(MclParams().no_return_probes_mm)[:, None] * np.array([0.99, -0.8])
    beams = Beams(forward_mm=(r_mm * np.cos(ang)).astype(np.float32),
                  right_mm=(r_mm * np.sin(ang)).astype(np.float32),
                  angle_rad=ang.astype(np.float32), range_mm=r_mm.astype(np.float32),
                  is_max=np.zeros(n_beams, bool), lidar_offset_mm=0.0,
                  probe_forward_mm=probes.ravel().astype(np.float32),
                  probe_right_mm=(probes.ravel() * 0.3).astype(np.float32))
    for n in (300, 9000):  # one pass, and chunks
        parts = np.column_stack([rng.uniform(0, 6000, n), rng.uniform(1000, 3500, n),
                                 rng.uniform(-math.pi, math.pi, n)])
        h = np.ascontiguousarray(parts[:, 2])
        for coarse in (False, True):
            assert np.array_equal(
                model.log_likelihood(parts, beams, coarse=coarse,
                                     sin_cos=(np.sin(h), np.cos(h))),
                model.log_likelihood(parts, beams, coarse=coarse))


def test_the_likelihood_sums_equal_the_plain_sums():
    """The beams' sums run in a faster loop where the table's values sum exactly in any
    order, and the no-return counts in float32: both equal the plain float64 and integer
    sums."""
    from mikes.mcl.sensor import Beams, LikelihoodFieldModel, _exact_sum_terms

    assert _exact_sum_terms(np.array([-5.36, -11.98], np.float32)) > 10 ** 8
    assert _exact_sum_terms(np.array([-5.36, 0.0], np.float32)) == 0
    assert _exact_sum_terms(np.array([-1e-30, -11.98], np.float32)) == 0
    rng = np.random.default_rng(9320)
    yy, _ = np.mgrid[0:90, 0:120]
    d = np.abs(np.minimum(np.abs(yy - 45.0) * 50.0, 2000.0) - 1250.0) + rng.uniform(0, 30,
                                                                                 yy.shape)
    model = LikelihoodFieldModel(d, 50.0, MclParams(), corridor=np.abs(yy - 45) < 25)
    n_beams, n_open = 60, 20
    ang = np.linspace(-2.0, 2.0, n_beams)
    r_mm = rng.uniform(300, 7000, n_beams)
    open_ang = rng.uniform(-2.5, 2.5, n_open)
    probes = np.array(MclParams().no_return_probes_mm)[:, None]
    beams = Beams(forward_mm=(r_mm * np.cos(ang)).astype(np.float32),
                  right_mm=(r_mm * np.sin(ang)).astype(np.float32),
                  angle_rad=ang.astype(np.float32), range_mm=r_mm.astype(np.float32),
                  is_max=np.zeros(n_beams, bool), lidar_offset_mm=0.0,
                  probe_forward_mm=(probes * np.cos(open_ang)).ravel().astype(np.float32),
                  probe_right_mm=(probes * np.sin(open_ang)).ravel().astype(np.float32))
    parts = np.column_stack([rng.uniform(0, 6000, 2000), rng.uniform(1000, 3500, 2000),
                             rng.uniform(-math.pi, math.pi, 2000)])
    got = model.log_likelihood(parts, beams, coarse=False)
    assert model._exact_beams[0] >= n_beams
    idx = model.endpoint_cells(parts, beams) + model.beam_offsets(beams)
    plain = np.take(model.level_table(False), idx).sum(axis=1, dtype=np.float64)
    cells = model.endpoint_cells(parts, beams, points=(beams.probe_forward_mm,
                                                       beams.probe_right_mm))
    hit = model.probe_table[cells].reshape(len(parts), len(probes), n_open).any(axis=1)
    assert hit.any()
    plain += model.no_return_log * hit.sum(axis=1)
    assert np.array_equal(got, plain)


def test_the_no_return_probes_looked_up_only_where_they_can_differ():
    """A tracking cloud's no-return probes far from any solid wall's edge score alike for
    every particle: they are counted without a lookup, the rest looked up, and the counts
    equal those of looking every probe up (also for a spread-out cloud, where all are)."""
    from mikes.mcl.sensor import Beams, LikelihoodFieldModel

    rng = np.random.default_rng(9321)
    yy, xx = np.mgrid[0:90, 0:300]
    inside = (np.abs(yy - 45) < 25) | ((np.abs(xx - 150) < 12) & (yy > 40))
    d = ndimage.distance_transform_edt(inside) * 50.0
    model = LikelihoodFieldModel(d, 50.0, MclParams(), corridor=inside)
    n_open = 20
    open_ang = np.linspace(-2.8, 2.8, n_open)
    probes = np.array(MclParams().no_return_probes_mm)[:, None]
    beams = Beams(forward_mm=np.zeros(0, np.float32), right_mm=np.zeros(0, np.float32),
                  angle_rad=np.zeros(0, np.float32), range_mm=np.zeros(0, np.float32),
                  is_max=np.zeros(0, bool), lidar_offset_mm=0.0,
                  probe_forward_mm=(probes * np.cos(open_ang)).ravel().astype(np.float32),
                  probe_right_mm=(probes * np.sin(open_ang)).ravel().astype(np.float32))
    for spread_mm, spread_rad, some in ((60.0, 0.02, True), (150.0, 0.05, True),
                                        (3000.0, 3.0, False)):
        parts = np.column_stack([rng.normal(7400, spread_mm, 2000),
                                 rng.normal(2250, spread_mm, 2000),
                                 wrap_angle(rng.normal(1.2, spread_rad, 2000))])
        points, layers, always = model.varying_probes(parts, beams)
        assert sum(layers) == len(points)
        assert (len(points) < len(probes) * n_open) == some
        got = model.log_likelihood(parts, beams, coarse=False)
        cells = model.endpoint_cells(parts, beams, points=(beams.probe_forward_mm,
                                                           beams.probe_right_mm))
        hit = model.probe_table[cells].reshape(len(parts), len(probes), n_open).any(axis=1)
        assert hit.any() and not hit.all()
        assert np.array_equal(got, model.no_return_log * hit.sum(axis=1))


def test_the_motion_model_equals_the_plain_formula():
    from mikes.mcl.motion import DifferentialMotionModel, decompose
    from mikes.odometry import OdometryDelta

    params = MclParams()
    model = DifferentialMotionModel(params)
    rng = np.random.default_rng(9330)
    parts = np.column_stack([rng.uniform(0, 9000, 3000), rng.uniform(0, 9000, 3000),
                             rng.uniform(-math.pi, math.pi, 3000)])
    for delta in (OdometryDelta(120.0, 15.0, 0.2), OdometryDelta(-80.0, 3.0, -0.05),
                  OdometryDelta(0.0, 0.0, 0.4)):
        for seed in (None, 5):
            got = model.sample(parts.copy(), delta,
                               None if seed is None else np.random.default_rng(seed))
            rot1, trans, rot2 = decompose(delta)
            want = parts.copy()
            if seed is None:
                r1, tr, r2 = rot1, trans, rot2
            else:
                s1, st, s2 = model.noise_std(delta)
                noise = np.random.default_rng(seed).standard_normal((3, len(parts)))
                r1, tr, r2 = rot1 + s1 * noise[0], trans + st * noise[1], rot2 + s2 * noise[2]
            h = want[:, 2]
            h += r1
            want[:, 0] += tr * np.sin(h)
            want[:, 1] += tr * np.cos(h)
            h += r2
            want[:, 2] = _plain_wrap(h)
            assert np.array_equal(got, want)


def test_the_inlier_fraction_equals_the_plain_count():
    from mikes.mcl.sensor import Beams, LikelihoodFieldModel

    rng = np.random.default_rng(9340)
    yy, _ = np.mgrid[0:90, 0:120]
    d = (np.abs(np.minimum(np.abs(yy - 45.0) * 50.0, 2000.0) - 1250.0)
         + rng.uniform(0, 30, yy.shape)).astype(np.float32)
    params = MclParams()
    model = LikelihoodFieldModel(d, 50.0, params, corridor=np.abs(yy - 45) < 25)
    ang = np.linspace(-3.0, 3.0, 60)
    r_mm = rng.uniform(300, 9000, 60)
    beams = Beams(forward_mm=(r_mm * np.cos(ang)).astype(np.float32),
                  right_mm=(r_mm * np.sin(ang)).astype(np.float32),
                  angle_rad=ang.astype(np.float32), range_mm=r_mm.astype(np.float32),
                  is_max=np.zeros(60, bool), lidar_offset_mm=0.0)
    for pose in ([3000.0, 2250.0, 0.0], [50.0, 100.0, 1.0], [5900.0, 4400.0, -2.0],
                 [-500.0, 2000.0, 0.3]):
        idx = model.endpoint_cells(np.array([pose]), beams)[0]
        iy, ix = np.divmod(idx, model.stride)
        on = (iy >= 1) & (iy <= model.rows) & (ix >= 1) & (ix <= model.cols)
        dist = np.full(len(idx), np.inf)
        dist[on] = d[iy[on] - 1, ix[on] - 1]
        sig = np.hypot(params.hit_sigma_mm,
                       params.hit_sigma_range_frac * beams.range_mm.astype(np.float64))
        assert model.inlier_fraction(np.array(pose), beams) == float(np.mean(dist <= 2 * sig))


def test_the_compass_likelihood_equals_the_plain_formula():
    from mikes.mcl.compass import CompassModel

    model = CompassModel(MclParams())
    h = np.random.default_rng(9350).uniform(-math.pi, math.pi, 2000)
    for reading in (0.0, 91.5, 359.0):
        err = _plain_wrap(model.map_heading(reading) - h)
        g = np.exp(-0.5 * (err / model.sigma) ** 2) / (model.sigma * math.sqrt(2 * math.pi))
        want = np.log((1.0 - model.outlier) * g + model.outlier / (2 * math.pi))
        assert np.array_equal(model.log_likelihood(h, reading), want)


def test_select_beams_equals_the_beams_and_probes_skewed_one_set_after_the_other():
    """The beams and the open beams are de-skewed together: the same values as apart."""
    from mikes.mcl.sensor import select_beams
    from mikes.params import RobotParams
    from mikes.records import Scan

    rng = np.random.default_rng(9360)
    angles = np.sort(rng.uniform(0, 360, 400))
    ranges = rng.uniform(100, 12000, 400)
    ranges[rng.random(400) < 0.2] = 0.0  # no return
    scan = Scan(5.0, angles, ranges, np.full(400, 47), ranges > 0, 0.1)
    params, robot = MclParams(), RobotParams()
    motion = (40.0, -3.0, 0.05, 0.1)
    got = select_beams(scan, params, robot, motion=motion)
    assert len(got) == params.beams and len(got.probe_forward_mm) > 0
    off = robot.lidar_offset_mm

    def skew(sel):
        fwd, right, turn, period = motion
        frac = np.mod(angles[sel], 360.0) / 360.0
        k = -(params.scan_latency_s + (1.0 - frac) * scan.duration_s) / period
        return k * fwd, k * right, k * turn

    valid = ranges > 0
    front = ~in_sector_of(angles, robot.lidar_rear_sector_deg)
    is_max = valid & (ranges >= params.range_max_mm)
    idx = np.flatnonzero(valid & front & (ranges >= params.range_min_mm) & ~is_max)
    idx = idx[(np.arange(params.beams) * idx.size) // params.beams]
    open_idx = np.flatnonzero(front & (~valid | is_max))
    open_idx = open_idx[(np.arange(params.no_return_beams) * open_idx.size)
                        // params.no_return_beams]
    probes = np.asarray(params.no_return_probes_mm)
    sf, sr, st = skew(open_idx)
    ob = (np.radians(angles[open_idx]) + st)[None, :]
    pf = sf[None, :] + off * np.cos(st)[None, :] + probes[:, None] * np.cos(ob)
    pr = sr[None, :] + off * np.sin(st)[None, :] + probes[:, None] * np.sin(ob)
    sf, sr, st = skew(idx)
    b = np.radians(angles[idx]) + st
    r = np.minimum(ranges[idx], params.range_max_mm)
    assert np.array_equal(got.forward_mm, (sf + off * np.cos(st) + r * np.cos(b))
                          .astype(np.float32))
    assert np.array_equal(got.right_mm, (sr + off * np.sin(st) + r * np.sin(b))
                          .astype(np.float32))
    assert np.array_equal(got.angle_rad, b.astype(np.float32))
    assert np.array_equal(got.probe_forward_mm, pf.ravel().astype(np.float32))
    assert np.array_equal(got.probe_right_mm, pr.ravel().astype(np.float32))


def in_sector_of(angles, sector):
    from mikes.geometry import in_sector

    if sector and len(sector) == 2 and sector[0] != sector[1]:
        return in_sector(angles, sector)
    return np.zeros(len(angles), dtype=bool)
