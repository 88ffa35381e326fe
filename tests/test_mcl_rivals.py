"""Look-alike places (mcl/rivals.py) on a hand-built 30 m × 1.7 m corridor: two places 6 m apart
in its middle see the same two parallel walls within the lidar's 8 m, a place within 8 m of an
end sees the end wall."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from corridor_map import cast_scan, corridor_svg, load_corridor, mid_y, tight_cloud

from mikes.geometry import Pose
from mikes.mcl import Mcl
from mikes.mcl.estimate import Hypothesis
from mikes.mcl.rivals import Rivals
from mikes.odometry import OdometryDelta

LENGTH_CM, WIDTH_CM = 3000, 170
WEST = -math.pi / 2  # heading towards −x (0 is +y, clockwise)


@pytest.fixture(scope="module")
def corridor(tmp_path_factory):
    return load_corridor(tmp_path_factory.mktemp("maps"),
                         corridor_svg(LENGTH_CM, WIDTH_CM, 200, 290))






def _hyp(pose: Pose, weight: float) -> Hypothesis:
    return Hypothesis(pose, weight, 100.0, 2.0, 100, (100.0 ** 2, 0.0, 30.0 ** 2))


def test_a_look_alike_is_kept_until_a_scan_tells_it_apart(corridor):
    cfg, bmap, field = corridor
    mcl = Mcl(bmap, cfg.mcl, cfg.robot, np.random.default_rng(1), field)
    rng = np.random.default_rng(2)
    y = mid_y(bmap, 15000.0, 0.0, 3000.0)
    true, look = Pose(14000.0, y, WEST), Pose(20000.0, y, WEST)
    rivals = Rivals(cfg.mcl)
    # a place that does not explain the scan is no rival (4 m from the west end it would see
    # that wall where the scan has nothing)
    rivals.observe(mcl.sensor, mcl.corridor, [_hyp(true, 0.9), _hyp(Pose(4000.0, y, 0.0), 0.1)],
                   mcl.beams(cast_scan(bmap, true)), rng)
    assert not rivals
    # the look-alike with 2 % of the weight explains the scan as well: kept, however long
    for _ in range(30):
        rivals.observe(mcl.sensor, mcl.corridor, [_hyp(true, 0.98), _hyp(look, 0.02)],
                       mcl.beams(cast_scan(bmap, true)), rng)
    assert len(rivals.poses) == 1
    assert math.hypot(rivals.poses[0].x_mm - look.x_mm, rivals.poses[0].y_mm - y) < 200.0
    assert abs(rivals.llr[0]) < cfg.mcl.rival_drop_llr
    # 8 m west both move by the odometry; the true place now sees the west end 6 m ahead, the
    # look-alike (12 m from it) does not: the scans tell them apart and the rival is dropped
    step = OdometryDelta(forward_mm=8000.0)
    rivals.predict(step)
    true = step.apply(true)
    for _ in range(5):
        rivals.observe(mcl.sensor, mcl.corridor, [_hyp(true, 0.99)],
                       mcl.beams(cast_scan(bmap, true)), rng)
    assert not rivals and rivals.dropped == 1


@pytest.mark.parametrize("rivals_max", [4, 0])
def test_no_localized_claim_while_a_look_alike_explains_the_scan(corridor, rivals_max):
    """Two clouds 6 m apart, 99.5 % and 0.5 % of the particles (below fine_rival_min_weight),
    the smaller one at the true place: both explain the scan alike. With rivals kept the filter
    stays on its coarse model (not localized) and the look-alike keeps its particles; without
    (``rivals_max`` 0, the filter as it was) it claims the wrong place."""
    cfg, bmap, field = corridor
    p = dataclasses.replace(cfg.mcl, rivals_max=rivals_max)
    mcl = Mcl(bmap, p, cfg.robot, np.random.default_rng(3), field)
    y = mid_y(bmap, 15000.0, 0.0, 3000.0)
    wrong, true = Pose(14000.0, y, WEST), Pose(20000.0, y, WEST)
    n = p.particles_min_unlocalized
    mcl.init_global()
    mcl.particles = _two_clouds(p, wrong, true)
    mcl.weights = np.full(n, 1.0 / n)
    claimed = 0
    for i in range(15):
        assert mcl.update(cast_scan(bmap, true, t_s=0.1 * i), force=True)
        est = mcl.raw_estimate() if mcl._fine else mcl.estimate()
        claimed += bool(mcl._fine and est.localized)
    if rivals_max == 0:
        assert claimed and abs(mcl.raw_estimate().pose.x_mm - wrong.x_mm) < 300.0
        return
    assert claimed == 0 and mcl.rivals
    mcl.resample()  # a resampling would leave it about its 0.5 % (50); it keeps ~200
    dx = mcl.particles[:, 0] - true.x_mm
    assert np.count_nonzero(np.abs(dx) < 750.0) >= 0.95 * p.rival_keep_particles


@pytest.mark.parametrize("margin", [0.0, -1000.0])
def test_a_commitment_must_beat_the_places_along_its_corridor(corridor, margin):
    """All particles 1.5 m east of the true place near the west end (no particle where the
    scan fits best): the probe along the corridor finds the better place, keeps it as a rival
    and nothing is claimed at the poorer fit. With the probe made toothless (a margin of
    −1000 asks a place to beat the cloud's by that much) the filter commits there."""
    cfg, bmap, field = corridor
    p = dataclasses.replace(cfg.mcl, commit_margin_llr=margin)
    mcl = Mcl(bmap, p, cfg.robot, np.random.default_rng(5), field)
    y = mid_y(bmap, 15000.0, 0.0, 3000.0)
    true, poorer = Pose(4500.0, y, WEST), Pose(6000.0, y, WEST)
    mcl.init_global()
    mcl.particles = tight_cloud(poorer, p.particles_min, np.random.default_rng(6))
    mcl.weights = np.full(p.particles_min, 1.0 / p.particles_min)
    mcl._fine = True
    wrong = 0
    for i in range(12):
        mcl.update(cast_scan(bmap, true, t_s=0.1 * i), force=True)
        est = mcl.estimate()
        wrong += bool(est.localized and abs(est.pose.x_mm - true.x_mm) > 500.0)
    if margin < -100.0:
        assert wrong and mcl.challenged == 0
        return
    assert wrong == 0 and mcl.challenged >= 1
    assert mcl.gate.pose is None or abs(mcl.gate.pose.x_mm - poorer.x_mm) > 500.0


def test_tracking_a_place_with_rivals_needs_no_global_cloud(corridor):
    """Not localized while a rival lives, but the strongest place is the chosen one and
    explains the scan: the resampling keeps particles_min (and the rival its particles), not
    the particles_min_unlocalized of a search. Carried off (the chosen place far from the
    strongest), it searches again."""
    cfg, bmap, field = corridor
    p = cfg.mcl
    mcl = Mcl(bmap, p, cfg.robot, np.random.default_rng(10), field)
    y = mid_y(bmap, 15000.0, 0.0, 3000.0)
    here, look = Pose(14000.0, y, WEST), Pose(20000.0, y, WEST)
    mcl.init_pose(here, spread_mm=40.0, spread_deg=0.5)
    mcl.update(cast_scan(bmap, here), force=True)
    mcl.rivals.add(here, look)
    mcl._fine = mcl._localized = False
    mcl.resample()
    assert p.particles_min <= mcl.particles.shape[0] < p.particles_min_unlocalized
    assert np.count_nonzero(np.abs(mcl.particles[:, 0] - look.x_mm) < 750.0) >= 100
    mcl.gate.reset(look)  # the chosen place is elsewhere: finding it again is a search
    mcl.update(cast_scan(bmap, here, t_s=0.1), force=True)
    mcl.resample()
    assert mcl.particles.shape[0] >= p.particles_min_unlocalized


@pytest.mark.parametrize("reading_off_deg, max_deg, claims", [
    (0.0, 60.0, True),      # the compass agrees: the far place is taken
    (180.0, 60.0, False),   # it points the other way: refused, random particles look elsewhere
    (40.0, 60.0, True),     # a disturbance of tens of degrees does not refuse it
    (180.0, 180.0, True),   # the veto off: the scans alone decide
])
def test_the_compass_vetoes_a_commitment_that_points_elsewhere(corridor, reading_off_deg,
                                                                 max_deg, claims):
    """A place held (init_pose) and the whole cloud on a far place that explains the scans (a
    kidnapping): the jump is committed only if the compass does not point more than
    ``commit_max_compass_deg`` away from the place's heading (a turned copy of the place,
    which the compass's small weight per update cannot outvote)."""
    cfg, bmap, field = corridor
    p = dataclasses.replace(cfg.mcl, commit_max_compass_deg=max_deg)
    mcl = Mcl(bmap, p, cfg.robot, np.random.default_rng(7), field)
    y = mid_y(bmap, 15000.0, 0.0, 3000.0)
    true = Pose(4000.0, y, WEST)
    mcl.init_pose(Pose(20000.0, y, WEST), spread_mm=40.0, spread_deg=0.5)
    mcl.particles = tight_cloud(true, p.particles_min, np.random.default_rng(8))
    mcl.weights = np.full(p.particles_min, 1.0 / p.particles_min)
    reading = math.degrees(WEST) + reading_off_deg
    step = OdometryDelta(forward_mm=50.0)
    claimed = 0
    for i in range(15):
        if i:
            mcl.predict(step)
            true = step.apply(true)
        mcl.update(cast_scan(bmap, true, t_s=0.1 * i), compass_deg=reading, force=True)
        claimed += mcl.estimate().localized
    assert bool(claimed) == claims
    assert (mcl.compass_refused > 0) == (not claims)
    if not claims:
        assert mcl.injected_total > 0


def _two_clouds(p, wrong: Pose, true: Pose) -> np.ndarray:
    """99.5 % of ``particles_min_unlocalized`` particles about ``wrong``, 0.5 % about ``true``."""
    n = p.particles_min_unlocalized
    rng = np.random.default_rng(4)
    parts = np.empty((n, 3))
    k = n // 200
    for sl, pose in ((slice(0, n - k), wrong), (slice(n - k, n), true)):
        m = sl.stop - sl.start
        parts[sl, 0] = pose.x_mm + 60.0 * rng.standard_normal(m)
        parts[sl, 1] = pose.y_mm + 30.0 * rng.standard_normal(m)
        parts[sl, 2] = pose.heading_rad + math.radians(1.0) * rng.standard_normal(m)
    return parts


@pytest.mark.parametrize("takeover", [True, False])
def test_the_weight_moves_to_a_rival_the_scans_favour(corridor, takeover):
    """Most particles 12 m from the west end (open corridor ahead within the lidar's 8 m), a few
    at the true place 6 m from it (the end wall and the door ahead). Both explain most of the
    scan, so the true place is a rival; the scans favour it update after update. With the
    takeover its cloud takes the weight and the filter localizes there; without (the coarse
    model's weight follows the particle count) the wrong place keeps 97 % after 20 updates."""
    cfg, bmap, field = corridor
    p = dataclasses.replace(cfg.mcl, rival_takeover=takeover)
    mcl = Mcl(bmap, p, cfg.robot, np.random.default_rng(3), field)
    y = mid_y(bmap, 15000.0, 0.0, 3000.0)
    wrong, true = Pose(12000.0, y, WEST), Pose(6000.0, y, WEST)
    mcl.init_global()
    mcl.particles = _two_clouds(p, wrong, true)
    mcl.weights = np.full(mcl.particles.shape[0], 1.0 / mcl.particles.shape[0])
    wrong_claims = 0
    for i in range(20):
        assert mcl.update(cast_scan(bmap, true, t_s=0.1 * i), force=True)
        est = mcl.estimate()
        wrong_claims += bool(est.localized and abs(est.pose.x_mm - true.x_mm) > 500.0)
    at_true = float(mcl.weights[np.abs(mcl.particles[:, 0] - true.x_mm) < 750.0].sum())
    assert wrong_claims == 0
    if not takeover:
        assert at_true < 0.1 and not mcl.estimate().localized and mcl.rivals.takeovers == 0
        return
    assert mcl.rivals.takeovers == 1 and at_true > 0.9
    est = mcl.estimate()
    assert est.localized and abs(est.pose.x_mm - true.x_mm) < 100.0


def test_no_takeover_and_no_claim_while_two_places_tie(corridor):
    """The same clouds 6 m apart in the corridor's middle, where the scans cannot tell them
    apart: the place with more particles stays the strongest, the other stays a rival, and
    nothing is claimed (with the takeover on: off, nothing moves the weight anyway)."""
    cfg, bmap, field = corridor
    p = dataclasses.replace(cfg.mcl, rival_takeover=True, rival_drop_z=2.0)
    mcl = Mcl(bmap, p, cfg.robot, np.random.default_rng(3), field)
    y = mid_y(bmap, 15000.0, 0.0, 3000.0)
    wrong, true = Pose(14000.0, y, WEST), Pose(20000.0, y, WEST)
    mcl.init_global()
    mcl.particles = _two_clouds(p, wrong, true)
    mcl.weights = np.full(mcl.particles.shape[0], 1.0 / mcl.particles.shape[0])
    for i in range(20):
        assert mcl.update(cast_scan(bmap, true, t_s=0.1 * i), force=True)
        assert not mcl.estimate().localized
    assert mcl.rivals.takeovers == 0 and mcl.rivals


def test_a_takeover_keeps_the_loser_in_view_and_carries_the_evidence(corridor):
    """Rivals.observe on its own: a rival the scans favour over the strongest place by more
    than rival_drop_llr and its spread becomes the strongest; the loser is kept as a rival
    with its evidence started over (it is dropped only when told apart again), and its
    particles move rigidly to the winner (``mcl.rival_takeover`` on)."""
    cfg, bmap, field = corridor
    p = dataclasses.replace(cfg.mcl, rival_takeover=True, rival_drop_z=2.0)
    mcl = Mcl(bmap, p, cfg.robot, np.random.default_rng(1), field)
    rng = np.random.default_rng(2)
    y = mid_y(bmap, 15000.0, 0.0, 3000.0)
    true, wrong, third = Pose(6000.0, y, WEST), Pose(12000.0, y, WEST), Pose(18000.0, y, WEST)
    rivals = Rivals(p)
    beams = mcl.beams(cast_scan(bmap, true))
    swap = None
    for _ in range(10):
        swap = rivals.observe(mcl.sensor, mcl.corridor,
                              [_hyp(wrong, 0.9), _hyp(true, 0.05), _hyp(third, 0.05)], beams, rng)
        if swap is not None:
            break
    assert swap is not None and rivals.takeovers == 1
    loser, winner = swap
    assert abs(loser.x_mm - wrong.x_mm) < 300.0 and abs(winner.x_mm - true.x_mm) < 300.0
    xs = [r.x_mm for r in rivals.poses]
    at = int(np.argmin([abs(x - wrong.x_mm) for x in xs]))
    assert abs(xs[at] - wrong.x_mm) < 300.0 and rivals.llr[at] == 0.0
    # the particles of the loser move rigidly to the winner
    parts = tight_cloud(wrong, 100, np.random.default_rng(3))
    before = parts.copy()
    assert rivals.carry(parts, loser, winner) == 100
    assert np.allclose(parts[:, 0] - before[:, 0], winner.x_mm - loser.x_mm, atol=50.0)


@pytest.mark.parametrize("drop_z", [2.0, 0.0])
def test_a_rival_whose_evidence_random_walked_is_not_dropped(corridor, drop_z):
    """Two places 6 m apart in the corridor's middle see the same scan. The rival's summed
    evidence stands at 5 (past rival_drop_llr) after ten updates of ±3: a random walk, not a
    verdict (6.1.4 seed 8637 lost its true place so). With the spread bar it is kept; without
    (``rival_drop_z`` 0, as before) the next update drops it."""
    cfg, bmap, field = corridor
    p = dataclasses.replace(cfg.mcl, rival_drop_z=drop_z)
    mcl = Mcl(bmap, p, cfg.robot, np.random.default_rng(1), field)
    y = mid_y(bmap, 15000.0, 0.0, 3000.0)
    top, look = Pose(14000.0, y, WEST), Pose(20000.0, y, WEST)
    rivals = Rivals(p)
    rivals.add(top, look)
    rivals.llr, rivals.llr_sq = [5.0], [(90.0, 10)]
    rivals.observe(mcl.sensor, mcl.corridor, [_hyp(top, 0.9), _hyp(look, 0.1)],
                   mcl.beams(cast_scan(bmap, look)), np.random.default_rng(2))
    if drop_z == 0.0:
        assert not rivals and rivals.dropped == 1
        return
    assert len(rivals.poses) == 1 and rivals.llr[0] > p.rival_drop_llr
    assert rivals.llr[0] < drop_z * rivals.spread(0)
