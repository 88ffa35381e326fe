"""The composed filter on the bundled maps in the lockstep simulator: seeded, deterministic."""

import math
from pathlib import Path

import numpy as np
import pytest

from mikes.config import Config
from mikes.geometry import Pose, wrap_angle
from mikes.mcl import Mcl
from mikes.mcl.ahead import DrawAhead
from mikes.mcl.sensor import refined_distance_field
from mikes.odometry import Odometry, OdometryDelta
from mikes.records import Velocity

mapmodel = pytest.importorskip("mikes.mapmodel")
lockstep = pytest.importorskip("mikes.sim.lockstep")


# Our model of the building: its door niches give the lidar something to see along every
# corridor, so tracking there is held to a fixed bound; on the lab's map (the default) corridor
# stretches are featureless and the error is held to the uncertainty the filter reports.
MODEL = Path(__file__).resolve().parents[1] / "maps" / "pavilion_i_model.svg"


def _world(path):
    cfg = Config()
    bmap = mapmodel.load_map(path, cfg.map, cfg.robot)
    return cfg, bmap, refined_distance_field(bmap)


@pytest.fixture(scope="module")
def world():
    return _world(Config().map.path)


@pytest.fixture(scope="module")
def model_world():
    return _world(MODEL)


def track(world, seed: int, seconds: float = 4.0, cls=Mcl):
    cfg, bmap, field = world
    rng = np.random.default_rng(seed)
    while True:
        xy = bmap.sample_free(1, rng)[0]
        if bmap.distance.lookup(xy[0], xy[1]) > 1200:
            break
    start = Pose(float(xy[0]), float(xy[1]), float(rng.uniform(-math.pi, math.pi)))
    sim = lockstep.LockstepSim(bmap, cfg, seed, start, through_codecs=False)
    mcl = cls(bmap, cfg.mcl, cfg.robot, np.random.default_rng(seed), field)
    odo = Odometry(cfg.robot)
    st, _ = sim.advance(0.2)
    for s in st:
        odo.update(s)
    # a start guess 300 mm and 8° off, with the default spread around it
    mcl.init_pose(Pose(start.x_mm + 300, start.y_mm - 200, start.heading_rad + 0.14))
    last = odo.pose
    sim.send(Velocity(150, 100))
    for _ in range(int(seconds / 0.1)):
        st, scans = sim.advance(0.1)
        for s in st:
            odo.update(s)
        for scan in scans:
            mcl.predict(OdometryDelta.between(last, odo.pose))
            last = odo.pose
            mcl.update(scan, compass_deg=st[-1].compass_deg)
    return mcl, sim.true_pose


def test_tracking_converges_near_the_truth(model_world):
    mcl, true = track(model_world, 3)
    est = mcl.estimate()
    assert math.hypot(est.pose.x_mm - true.x_mm, est.pose.y_mm - true.y_mm) < 150
    assert abs(math.degrees(wrap_angle(est.pose.heading_rad - true.heading_rad))) < 3


def test_tracking_on_the_lab_map_is_within_the_reported_covariance(world):
    mcl, true = track(world, 3)
    est = mcl.estimate()
    err = np.array([true.x_mm - est.pose.x_mm, true.y_mm - est.pose.y_mm])
    xx, xy, yy = est.cov_mm2
    mahalanobis2 = float(err @ np.linalg.solve(np.array([[xx, xy], [xy, yy]]), err))
    assert mahalanobis2 < 11.8  # inside the 3-sigma (99.7 %) ellipse
    assert abs(math.degrees(wrap_angle(est.pose.heading_rad - true.heading_rad))) < 3


def test_same_seed_same_result(world):
    a, _ = track(world, 5, seconds=1.0)
    b, _ = track(world, 5, seconds=1.0)
    assert np.array_equal(a.particles, b.particles)
    assert np.array_equal(a.weights, b.weights)


def test_particles_outside_get_zero_weight_and_zero_total_falls_back(world):
    cfg, bmap, field = world
    mcl = Mcl(bmap, cfg.mcl, cfg.robot, np.random.default_rng(1), field)
    mcl.init_pose(Pose(-5000.0, -5000.0, 0.0), spread_mm=10, n=100)  # all off the map
    from mikes.records import Scan

    scan = Scan(0.0, np.arange(0, 360, 3.0), np.full(120, 2000.0), np.zeros(120, np.uint8),
                np.ones(120, bool))
    assert mcl.update(scan)
    assert mcl.zero_weight_updates == 1
    assert np.allclose(mcl.weights.sum(), 1.0)


def test_a_likelihood_drop_injects_only_when_the_scan_is_not_explained(world):
    mcl, _ = track(world, 3)
    mcl.w_slow, mcl.w_fast = 1.0, 0.5  # the short-term likelihood halved (clutter or kidnap)
    p = mcl.params
    mcl.inlier_fraction = p.localized_min_inliers + 0.2  # the chosen place explains the scan
    assert mcl.injection_probability() == 0.0
    mcl.inlier_fraction = 0.0  # it does not: the robot may be elsewhere
    assert mcl.injection_probability() == pytest.approx(p.injection_max_fraction)
    mcl.inlier_fraction = p.localized_min_inliers * 0.9  # barely: the drop decides
    assert mcl.injection_probability() == pytest.approx(min(0.5, p.injection_max_fraction))


def test_updates_are_sparser_while_localized(model_world):
    """Finding the place updates every ``update_min_travel_mm``; once the last update left the
    filter localized, only every ``update_min_travel_localized_mm`` (or the turn)."""
    cfg, bmap, field = model_world
    mcl, true = track(model_world, 3)
    p = cfg.mcl
    assert mcl._localized and p.update_min_travel_localized_mm > p.update_min_travel_mm
    scan = _scan_at(bmap, mcl.gate.pose, 10.0)  # what the chosen place sees: explained
    step = OdometryDelta(forward_mm=0.6 * p.update_min_travel_localized_mm)
    mcl._since_update_mm = mcl._since_update_rad = 0.0  # as right after an update
    mcl.predict(step)
    assert not mcl.update(scan)  # more than update_min_travel_mm, less than the localized one
    mcl.predict(step)
    assert mcl.update(_scan_at(bmap, mcl.gate.pose, 10.1))
    mcl._localized = False  # e.g. the scan above fits nowhere: finding the place again
    mcl.predict(OdometryDelta(forward_mm=1.2 * p.update_min_travel_mm))
    assert mcl.update(scan)


def _scan_at(bmap, pose: Pose, t_s: float):
    from mikes.raycast import cast
    from mikes.records import Scan

    angles = np.arange(0, 360, 1.0)
    ox, oy = pose.forward(Config().robot.lidar_offset_mm)
    r = cast(bmap.walls_mm, ox, oy, pose.heading_rad + np.radians(angles), 8000.0)
    valid = r < 8000.0
    return Scan(t_s, angles, np.where(valid, r, 0.0), np.zeros(len(angles), np.uint8), valid)


def test_a_scan_the_chosen_place_does_not_explain_is_weighed_at_once(model_world):
    """While localized, a scan that the chosen place does not explain (the robot carried off)
    is weighed without waiting for the travel threshold, and the claim ends with it."""
    cfg, bmap, field = model_world
    mcl, _ = track(model_world, 3)
    assert mcl.estimate().localized
    mcl._since_update_mm = mcl._since_update_rad = 0.0  # as right after an update
    mcl.predict(OdometryDelta(forward_mm=10.0))
    assert not mcl.update(_scan_at(bmap, mcl.gate.pose, 10.0))  # explained: skipped
    here = mcl.gate.pose
    rng = np.random.default_rng(7)
    while True:  # the robot carried to a corridor pose at least 5 m away, turned
        x, y = bmap.sample_free(1, rng)[0]
        if math.hypot(x - here.x_mm, y - here.y_mm) > 5000.0:
            break
    elsewhere = Pose(float(x), float(y), here.heading_rad + 1.0)
    mcl.predict(OdometryDelta(forward_mm=10.0))
    assert mcl.update(_scan_at(bmap, elsewhere, 10.1))
    assert not mcl.estimate().localized


def test_the_resampling_short_cut_keeps_what_the_full_kld_test_keeps(model_world, monkeypatch):
    """A converged cloud's resampling skips weighing the KLD draws (mcl/kld.py
    keeps_minimum): the particles and the random stream after it are the same."""
    import mikes.mcl.filter as filter_module

    taken = []
    real = filter_module.keeps_minimum
    monkeypatch.setattr(filter_module, "keeps_minimum",
                        lambda *a: taken.append(real(*a)) or taken[-1])
    fast, _ = track(model_world, 5)
    assert any(taken)
    monkeypatch.setattr(filter_module, "keeps_minimum", lambda *a: False)
    full, _ = track(model_world, 5)
    assert np.array_equal(fast.particles, full.particles)
    assert fast.rng.bit_generator.state == full.rng.bit_generator.state


def test_the_untempered_weights_are_those_of_the_plain_normalisation(model_world):
    """The tempering test's own weights are the update's when it does not temper."""
    cfg, bmap, field = model_world
    mcl = Mcl(bmap, cfg.mcl, cfg.robot, np.random.default_rng(3), field)
    rng = np.random.default_rng(4)
    logw = np.log(rng.random(500))
    ll = rng.normal(0.0, 2.0, 500)
    ll[:3] = -np.inf
    scaled, weights = mcl._tempered(logw, ll)
    assert scaled is ll and weights is not None
    z = logw + ll
    w = np.exp(z - np.max(z))
    assert np.array_equal(weights, w / w.sum())
    sharp = ll * 400.0  # a scan too sharp for the cloud: tempered, the caller normalises
    scaled, weights = mcl._tempered(logw, sharp)
    assert weights is None and mcl.tempered_updates == 1


def test_a_deferred_resampling_gives_the_same_filter(model_world):
    """With defer_resampling (the daemon: the estimate is published first), the resampling
    runs in finish_update or before the next step: the same estimates, particles and random
    stream as resampling inside the update."""
    plain, _ = track(model_world, 7, seconds=2.0)

    class Deferred(Mcl):
        def __init__(self, *a, **k):
            super().__init__(*a, **k)
            self.defer_resampling = True
            self.pending_seen = 0

        def update(self, *a, **k):
            took = super().update(*a, **k)
            self.pending_seen += self._resample_pending
            return took

    deferred, _ = track(model_world, 7, seconds=2.0, cls=Deferred)
    assert deferred.pending_seen > 0
    deferred.finish_update()
    assert np.array_equal(deferred.particles, plain.particles)
    assert np.array_equal(deferred.weights, plain.weights)
    assert deferred.estimate() == plain.estimate()
    assert deferred.rng.bit_generator.state == plain.rng.bit_generator.state


def _walk(mcl, bmap, scan_of, steps: int, t0_s: float) -> list[bool]:
    """``steps`` updates 50 mm apart, each weighing ``scan_of(pose)`` for the chosen place
    moved on; whether each left the filter localized."""
    out = []
    for i in range(steps):
        mcl.predict(OdometryDelta(forward_mm=50.0))
        here = mcl.gate.pose
        assert mcl.update(scan_of(here, t0_s + 0.1 * i), force=True)
        out.append(mcl.estimate().localized)
    return out


def test_a_kidnapped_robots_scan_re_spreads_the_cloud(model_world):
    """Carried off while localized: the chosen place stops explaining the scans at once and
    for good, and within a few updates the cloud is re-spread like a global start (not a
    trickle of random particles), a share kept at the old place."""
    cfg, bmap, field = model_world
    mcl, _ = track(model_world, 3)
    assert mcl.estimate().localized and mcl.respreads == 0
    p = mcl.params
    rng = np.random.default_rng(7)
    here = mcl.gate.pose
    while True:  # the robot carried to a corridor pose at least 5 m away, turned
        x, y = bmap.sample_free(1, rng)[0]
        if math.hypot(x - here.x_mm, y - here.y_mm) > 5000.0:
            break
    there = [Pose(float(x), float(y), here.heading_rad + 1.0)]

    def carried(_believed, t_s):
        there[0] = Pose(there[0].x_mm + 50.0 * math.cos(there[0].heading_rad),
                        there[0].y_mm + 50.0 * math.sin(there[0].heading_rad),
                        there[0].heading_rad)
        return _scan_at(bmap, there[0], t_s)

    _walk(mcl, bmap, carried, p.respread_confirm + 1, 10.0)
    assert mcl.respreads == 1
    assert mcl.respread_particles == p.particles_max - p.particles_min
    assert mcl.particles.shape[0] == p.particles_max


@pytest.mark.parametrize("drop", [None, 0.1])
def test_a_person_passing_does_not_re_spread_the_cloud(model_world, drop):
    """A person walking past 0.4 m away hides a sector of 70° of the scan for a few updates:
    the chosen place's share drops partly and briefly; nothing is re-spread and the filter is
    localized again after. (A test for a drop of 0.1 would take the person for a kidnapping.)"""
    import dataclasses

    cfg, bmap, field = model_world
    mcl, _ = track(model_world, 3)
    assert mcl.estimate().localized
    if drop is not None:
        mcl.params = dataclasses.replace(mcl.params, respread_drop=drop)

    def with_person(pose, t_s):
        scan = _scan_at(bmap, pose, t_s)
        start_deg = 20.0 + 15.0 * (t_s - 11.0) / 0.1  # the person walks across the view
        hidden = (scan.angles_deg >= start_deg) & (scan.angles_deg < start_deg + 70.0)
        scan.ranges_mm[hidden] = 400.0
        scan.valid[hidden] = True
        return scan

    def free(pose, t_s):
        return _scan_at(bmap, pose, t_s)

    assert all(_walk(mcl, bmap, free, 3, 10.0))
    _walk(mcl, bmap, with_person, 6, 11.0)
    assert all(_walk(mcl, bmap, free, 3, 12.0)) or drop is not None
    assert (mcl.respreads == 0) is (drop is None)


def test_motion_noise_drawn_ahead_gives_the_same_filter(model_world):
    """With the next motion noise drawn after each update and skipped scan (the daemon:
    Mcl.draw_ahead, after the publish), the filter draws the same random numbers in the same
    order: the same particles, estimates and random stream as without."""
    plain, _ = track(model_world, 7, seconds=2.0)

    class Ahead(Mcl):
        def __init__(self, *a, **k):
            super().__init__(*a, **k)
            self.defer_resampling = True
            self.used_ahead = 0

        def predict(self, delta):
            kept = isinstance(self.rng, DrawAhead) and self.rng.pending
            super().predict(delta)
            self.used_ahead += kept and not self.rng.pending

        def update(self, *a, **k):
            took = super().update(*a, **k)
            self.finish_update()
            self.draw_ahead()
            return took

    ahead, _ = track(model_world, 7, seconds=2.0, cls=Ahead)
    assert ahead.used_ahead > 0
    assert np.array_equal(ahead.particles, plain.particles)
    assert np.array_equal(ahead.weights, plain.weights)
    assert ahead.estimate() == plain.estimate()
    assert ahead.rng.bit_generator.state == plain.rng.bit_generator.state


def test_draw_ahead_keeps_the_random_stream():
    """Whatever call comes after numbers drawn ahead, every call gets what the plain generator
    gives it in the same order."""
    calls = [("ahead", (3, 5)), ("standard_normal", (3, 5)), ("ahead", (3, 5)),
             ("random", 4), ("ahead", (3, 5)), ("ahead", (3, 5)), ("standard_normal", (5, 3)),
             ("ahead", (3, 5)), ("ahead", (3, 4)), ("standard_normal", (3, 4)),
             ("ahead", (3, 5)), ("integers", 9), ("standard_normal", (3, 5))]
    plain, ahead = np.random.default_rng(3), DrawAhead(np.random.default_rng(3))
    for name, arg in calls:
        if name == "ahead":
            ahead.ahead(arg)
            continue
        got = getattr(ahead, name)(arg)
        assert np.array_equal(got, getattr(plain, name)(arg)), (name, arg)
    ahead.ahead((3, 5))
    assert ahead.bit_generator.state == plain.bit_generator.state
