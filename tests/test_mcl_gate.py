"""The jump gate: a far hypothesis is taken only after consistent evidence."""

import math

from mikes.geometry import Pose
from mikes.mcl.estimate import Estimate, Hypothesis
from mikes.mcl.gate import JumpGate
from mikes.odometry import OdometryDelta


def est_at(*places: tuple[float, float, float]) -> Estimate:
    """An estimate whose hypotheses sit at ``(x_mm, y_mm, weight)``, strongest first."""
    hyps = [Hypothesis(Pose(x, y, 0.0), w, 30.0, 1.0, 100, (900.0, 0.0, 900.0))
            for x, y, w in places]
    top = hyps[0]
    return Estimate(top.pose, 30.0, 1.0, top.weight, top.weight >= 0.9, 1000, 0.0, hyps,
                    top.cov_mm2)


def test_a_single_hop_to_a_look_alike_is_held_off_and_the_chosen_pose_reported():
    gate = JumpGate(1000.0, 3)
    gate.reset(Pose(0.0, 0.0, 0.0))
    out = gate.filter(est_at((100.0, 0.0, 0.95)))
    assert out.localized and out.pose.x_mm == 100.0
    # the look-alike 17 m away wins once: the chosen hypothesis (still present) is reported,
    # not localized
    out = gate.filter(est_at((17000.0, 0.0, 0.92), (120.0, 0.0, 0.08)))
    assert not out.localized and out.pose.x_mm == 120.0 and out.weight == 0.08
    # back home: taken at once, localized again
    out = gate.filter(est_at((130.0, 0.0, 0.97)))
    assert out.localized and out.pose.x_mm == 130.0
    assert gate.rejected == 1 and gate.switches == 0


def test_a_consistent_far_hypothesis_is_taken_after_confirm_updates():
    gate = JumpGate(1000.0, 3)
    gate.reset(Pose(0.0, 0.0, 0.0))
    reported = []
    for k in range(4):
        gate.predict(OdometryDelta(forward_mm=100.0))  # heading 0 is map +y
        reported.append(gate.filter(est_at((20000.0, 100.0 * k, 0.99))))
    # no particles left at the chosen pose: it is reported dead-reckoned, unknown spread
    assert not reported[0].localized and math.isinf(reported[0].spread_mm)
    assert reported[0].pose.y_mm == 100.0
    assert not reported[1].localized
    assert reported[2].localized and reported[2].pose.x_mm == 20000.0
    assert gate.switches == 1 and gate.pose.x_mm == 20000.0


def test_reading_between_updates_counts_no_evidence_and_zero_switches_off():
    gate = JumpGate(1000.0, 2)
    gate.reset(Pose(0.0, 0.0, 0.0))
    for _ in range(5):
        assert not gate.filter(est_at((9000.0, 0.0, 0.99)), step=False).localized
    assert gate.switches == 0
    off = JumpGate(0.0, 2)
    off.reset(Pose(0.0, 0.0, 0.0))
    assert off.filter(est_at((9000.0, 0.0, 0.99))).pose.x_mm == 9000.0


def test_without_a_chosen_pose_the_first_place_needs_confirm_consistent_updates():
    gate = JumpGate(1000.0, 3)
    assert gate.filter(est_at((5000.0, 0.0, 0.5))).pose.x_mm == 5000.0
    assert gate.pose is None  # not localized: nothing chosen yet
    # a global start that claims one place, then another: neither is confirmed
    assert not gate.filter(est_at((5000.0, 0.0, 0.95))).localized
    assert not gate.filter(est_at((30000.0, 0.0, 0.95))).localized
    assert not gate.filter(est_at((30100.0, 0.0, 0.95))).localized
    assert gate.pose is None
    out = gate.filter(est_at((30200.0, 0.0, 0.95)))
    assert out.localized and gate.pose is not None and gate.pose.x_mm == 30200.0


def test_a_place_that_explains_too_little_of_the_scan_is_not_committed_to():
    gate = JumpGate(1000.0, 3, commit_min_inliers=0.8)
    # a global start: a compact, dominant place that explains 60 % of each scan is reported,
    # never chosen, and one poor update breaks a run of good ones
    for _ in range(5):
        assert not gate.filter(est_at((5000.0, 0.0, 0.99)), inliers=0.6).localized
    assert gate.pose is None
    for inl in (0.95, 0.9, 0.6, 0.9, 0.95):
        assert not gate.filter(est_at((5000.0, 0.0, 0.99)), inliers=inl).localized
    assert gate.pose is None
    out = gate.filter(est_at((5000.0, 0.0, 0.99)), inliers=0.85)
    assert out.localized and gate.pose.x_mm == 5000.0
    # once chosen, the place is held and a far look-alike that explains little is no jump
    for _ in range(5):
        out = gate.filter(est_at((20000.0, 0.0, 0.99), (5000.0, 0.0, 0.01)), inliers=0.7)
        assert not out.localized and out.pose.x_mm == 5000.0
    assert gate.switches == 0
    # a near update needs no such evidence (localized is the filter's own decision)
    assert gate.filter(est_at((5100.0, 0.0, 0.99)), inliers=0.6).localized
