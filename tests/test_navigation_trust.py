"""Knowing what the pose does not tell: a straight featureless corridor (the lab's map has
43 m of them, 1.7 m wide, doors flush in the walls), the covariance along it, arrival refused
while the scan cannot confirm the place, and the obstacle layer learning only from a trusted
pose (or, unsure only along the corridor, only what no wall within that doubt explains)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from corridor_map import corridor_svg, load_corridor

from mikes.config import Config
from mikes.geometry import Pose
from mikes.mcl import Mcl
from mikes.mcl.estimate import Estimate
from mikes.navigation.arrival import (
    AlongTrack,
    ArrivalChecker,
    along_direction_rad,
    expected_scan,
    look_place,
)
from mikes.navigation.follower import FollowState, ReplanReason
from mikes.navigation.navigator import Navigator, across_fix, drivable
from mikes.odometry import Odometry, OdometryDelta
from mikes.raycast import cast
from mikes.records import Scan, Velocity
from mikes.sim.lockstep import LockstepSim

LENGTH_CM, WIDTH_CM = 3000, 170  # 30 m × 1.7 m, one door in the middle of the north wall
DOOR_X_CM = 1500


@pytest.fixture(scope="module")
def corridor(tmp_path_factory):
    return load_corridor(tmp_path_factory.mktemp("maps"),
                         corridor_svg(LENGTH_CM, WIDTH_CM, DOOR_X_CM - 45, DOOR_X_CM + 45))


def _drive(corridor, start: Pose, seconds: float, seed: int = 4):
    """Drive straight along the corridor with MCL started around the true start."""
    cfg, bmap, field = corridor
    sim = LockstepSim(bmap, cfg, seed, start, through_codecs=False)
    mcl = Mcl(bmap, cfg.mcl, cfg.robot, np.random.default_rng(seed), field)
    mcl.init_pose(start, spread_mm=150.0, spread_deg=3.0)
    odo = Odometry(cfg.robot, cfg.odometry)
    st, _ = sim.advance(0.1)
    for s in st:
        odo.update(s)
    last = odo.pose
    sim.send(Velocity(120, 120))
    scan = None
    for _ in range(int(seconds / 0.1)):
        st, scans = sim.advance(0.1)
        for s in st:
            odo.update(s)
        for scan in scans:
            mcl.predict(OdometryDelta.between(last, odo.pose))
            last = odo.pose
            mcl.update(scan, compass_deg=st[-1].compass_deg)
    return mcl.estimate(), sim.true_pose, scan


def test_covariance_is_wide_along_a_featureless_corridor_and_narrow_across(corridor):
    # From 7 m to 12 m of a 30 m corridor: the ends are beyond the lidar's 8 m range most of
    # the way, so only odometry says where along it the robot is.
    est, true, _ = _drive(corridor, Pose.from_deg(7000.0, 850.0, 90.0), 12.0)
    along = est.sigma_along_mm(0.0)  # the corridor runs along x
    across = est.sigma_along_mm(math.pi / 2)
    assert across < 40.0
    assert along > 2.5 * across
    # and the truth lies where the covariance says it may
    assert abs(true.y_mm - est.pose.y_mm) < 3 * across + 20.0
    assert abs(true.x_mm - est.pose.x_mm) < 3 * along + 20.0
    # well placed across and in heading: good enough to steer by, whether localized or not
    assert drivable(est, Config().mcl)


def test_arrival_check_cannot_confirm_mid_corridor_and_confirms_near_its_end(corridor):
    cfg, bmap, field = corridor
    checker = ArrivalChecker(bmap, cfg.follower, cfg.mcl, cfg.robot, field)
    door = bmap.door("D")
    along = along_direction_rad(door)
    assert abs(math.sin(along)) < 1e-9  # the door's wall runs along x
    for x_mm, confirmed in ((15000.0, False), (27500.0, True)):
        pose = Pose.from_deg(x_mm, float(door.goal_mm[1]), 90.0)
        scan = _scan(bmap, pose)
        check = checker.check(pose, scan, along)
        assert check.confirmed is confirmed, (x_mm, check)
        if not confirmed:
            assert check.sigma_mm > 3 * cfg.follower.arrival_sigma_mm
    # a believed pose 0.5 m off near the end: the scan says so, not confirmed
    pose = Pose.from_deg(27500.0, float(door.goal_mm[1]), 90.0)
    believed = Pose(pose.x_mm + 500.0, pose.y_mm, pose.heading_rad)
    check = checker.check(believed, _scan(bmap, pose), along)
    assert not check.confirmed
    assert check.offset_mm * math.cos(check.along_rad) == pytest.approx(-500.0, abs=120.0)


def _scan(bmap, pose: Pose, extra=None, t_s: float = 0.0) -> Scan:
    walls = bmap.walls_mm if extra is None else np.vstack([bmap.walls_mm, extra])
    angles = np.arange(720) * 0.5
    ox, oy = pose.forward(Config().robot.lidar_offset_mm)
    r = cast(walls, ox, oy, pose.heading_rad + np.radians(angles), 8000.0)
    valid = r < 8000.0
    return Scan(t_s, angles, np.where(valid, r, 0.0), np.zeros(len(angles), np.uint8), valid)


def _estimate(pose: Pose, sigma_along_mm: float, localized: bool = True) -> Estimate:
    return Estimate(pose, 30.0, 1.0, 0.99, localized, 2000, None, [],
                    (sigma_along_mm ** 2, 0.0, 20.0 ** 2))


def test_arrival_refused_while_unconfirmed(corridor):
    cfg, bmap, field = corridor
    # no look (that one is tested below): standing at the door it stays unconfirmed
    fp = dataclasses.replace(cfg.follower, arrival_look_mm=0.0)
    nav = Navigator(bmap, cfg.planner, fp, cfg.driver, cfg.obstacles, cfg.robot,
                    cfg.safety, arrival=ArrivalChecker(bmap, cfg.follower, cfg.mcl, cfg.robot,
                                                       field))
    door = bmap.door("D")
    at_goal = Pose.from_deg(float(door.goal_mm[0]), float(door.goal_mm[1]), 90.0)
    nav.set_goals(["D"], at_goal, 0.0)
    states = []
    for i in range(40):  # 4 s standing at the goal, a fresh scan every 0.1 s
        t = 0.1 * i
        cmd, st = nav.step(at_goal, _scan(bmap, at_goal, t_s=t), t,
                           estimate=_estimate(at_goal, 60.0))
        states.append(st.state)
        assert cmd.left_dps == cmd.right_dps == 0
    assert FollowState.ARRIVED not in states
    assert states[0] is FollowState.CONFIRMING and states[-1] is FollowState.UNCONFIRMED
    assert nav.reason.startswith("arrived, unconfirmed") and "along the corridor" in nav.reason


def test_arrival_confirmed_needs_the_scan_and_the_localizer_along_the_corridor(corridor):
    cfg, bmap, field = corridor
    checker = ArrivalChecker(bmap, cfg.follower, cfg.mcl, cfg.robot, field)
    goal = (27500.0, 850.0)
    here = Pose.from_deg(*goal, 90.0)
    for sigma, want in ((250.0, FollowState.UNCONFIRMED), (40.0, FollowState.ARRIVED)):
        nav = Navigator(bmap, cfg.planner, cfg.follower, cfg.driver, cfg.obstacles, cfg.robot,
                        cfg.safety, arrival=checker)
        nav.set_goals([goal], here, 0.0)
        for i in range(40):
            _, st = nav.step(here, _scan(bmap, here, t_s=0.1 * i), 0.1 * i,
                             estimate=_estimate(here, sigma))
            if st.state in (FollowState.ARRIVED, FollowState.UNCONFIRMED):
                break
        assert st.state is want, (sigma, nav.reason)


def test_obstacle_layer_does_not_learn_while_unsure(corridor):
    cfg, bmap, _ = corridor
    pose = Pose.from_deg(10000.0, 850.0, 90.0)
    person = np.array([[11200.0, 700.0, 11200.0, 1000.0]])  # 1.2 m ahead, unmapped
    scan = _scan(bmap, pose, person, t_s=0.0)
    nav = Navigator(bmap, cfg.planner, cfg.follower, cfg.driver, cfg.obstacles, cfg.robot,
                    cfg.safety)
    nav.set_goals([(20000.0, 850.0)], pose, 0.0)
    # unsure in heading, in more than one direction, along one beyond learn_max_along_mm, or
    # without a dominant hypothesis
    unsure = [dataclasses.replace(_estimate(pose, 60.0), spread_deg=8.0),
              dataclasses.replace(_estimate(pose, 60.0), cov_mm2=(300.0 ** 2, 0.0, 300.0 ** 2)),
              _estimate(pose, 700.0),
              dataclasses.replace(_estimate(pose, 60.0, localized=False), weight=0.6)]
    for i, est in enumerate(unsure):
        nav.step(pose, dataclasses.replace(scan, t_s=0.1 * i), 0.1 * i, estimate=est)
        assert not nav.learning and not nav.obstacles.raw(0.1 * i).any()
    nav.step(pose, dataclasses.replace(scan, t_s=0.5), 0.5, estimate=_estimate(pose, 60.0))
    assert nav.learning and nav.obstacles.raw(0.5).any()
    # a trusted scan that sees the cells free forgets them at once
    nav.step(pose, _scan(bmap, pose, t_s=0.6), 0.6, estimate=_estimate(pose, 60.0))
    assert not nav.obstacles.raw(0.6).any()


def test_obstacle_layer_learns_while_unsure_only_along_without_phantom_walls(corridor):
    """Sure across and in heading, unsure along: a return is unmapped only if no wall is near
    it from any place within two σ along. The corridor's end wall seen from 0.5 m further on
    than believed is not drawn as an obstacle (as it is from a pose taken as sure); a person
    in the corridor is."""
    cfg, bmap, _ = corridor
    true = Pose.from_deg(28500.0, 850.0, 90.0)  # facing the east end wall 1.5 m ahead
    believed = Pose(true.x_mm - 500.0, true.y_mm, true.heading_rad)
    scan = _scan(bmap, true)
    nav = Navigator(bmap, cfg.planner, cfg.follower, cfg.driver, cfg.obstacles, cfg.robot,
                    cfg.safety)
    nav.set_goals([(20000.0, 850.0)], believed, 0.0)
    nav.step(believed, scan, 0.0, estimate=_estimate(believed, 300.0, localized=False))
    assert nav.learning and not nav.obstacles.raw(0.0).any()
    assert nav.unsure_along(_estimate(believed, 300.0))[1] == pytest.approx(600.0)
    person = np.array([[29300.0, 700.0, 29300.0, 1000.0]])  # 0.8 m ahead, unmapped
    nav.step(believed, _scan(bmap, true, person, t_s=0.1), 0.1,
             estimate=_estimate(believed, 300.0, localized=False))
    iy, ix = np.nonzero(nav.obstacles.raw(0.1))
    cx, _ = bmap.grid.to_world(ix, iy)
    assert len(ix) and np.all(np.abs(cx - (29300.0 - 500.0)) < 300.0)  # where the belief puts it
    # the same scan taken as sure: the end wall becomes a phantom obstacle
    nav = Navigator(bmap, cfg.planner, cfg.follower, cfg.driver, cfg.obstacles, cfg.robot,
                    cfg.safety)
    nav.set_goals([(20000.0, 850.0)], believed, 0.0)
    nav.step(believed, scan, 0.0, estimate=_estimate(believed, 30.0))
    assert nav.obstacles.raw(0.0).any()


@pytest.mark.timeout(60)
def test_the_control_loop_passes_the_estimate_and_reports_an_unconfirmed_arrival(corridor):
    """The daemon's control step gives the navigator the localizer's estimate: standing at a
    goal the scan confirms, a spread of ±250 mm along the corridor ends the goal list
    ``unconfirmed`` (mode and reason), not ``arrived``."""
    import threading
    import types

    from mikes.daemon import ControlThread
    from mikes.daemon.decide import Action
    from mikes.daemon.pose import PoseFusion
    from mikes.state import Localization, Mode, RouteEnd, SharedState

    cfg, bmap, field = corridor
    here = Pose.from_deg(27500.0, 850.0, 90.0)
    nav = Navigator(bmap, cfg.planner, cfg.follower, cfg.driver, cfg.obstacles, cfg.robot,
                    cfg.safety, arrival=ArrivalChecker(bmap, cfg.follower, cfg.mcl, cfg.robot,
                                                       field))
    nav.set_goals([(27500.0, 850.0)], here, 0.0)
    st = SharedState(here)
    st.localization.set(Localization(pose=here, localized=True,
                                     estimate=_estimate(here, 250.0)))
    st.set_goals(list(nav.goal_names), 0.0)
    st.plan.modify(lambda p: dataclasses.replace(p, planned_version=p.version))
    d = types.SimpleNamespace(config=cfg, state=st, stopping=threading.Event(), nav=nav,
                              nav_lock=threading.Lock(), fusion=PoseFusion(st, here))
    ctl = ControlThread(d)
    decisions = []
    for i in range(40):
        plan = st.plan.get()
        if not plan.queue:
            break
        decisions.append(ctl._navigate(0.1 * i, plan, _scan(bmap, here, t_s=0.1 * i)))
    last = decisions[-1]
    assert (last.action, last.mode) == (Action.HALT, Mode.UNCONFIRMED)
    assert all(x.mode is not Mode.ARRIVED for x in decisions)
    plan = st.plan.get()
    assert plan.ended is RouteEnd.UNCONFIRMED and plan.arrived == ()
    assert "arrived, unconfirmed" in plan.ended_reason and "along the corridor" in plan.ended_reason


def test_track_carries_the_place_along_from_a_pin_with_a_growing_bound():
    """The position along the corridor (x here) follows the odometry from the last sharp
    estimate; its bound is two σ of the scale error × distance plus two σ of pin and travel
    noise;
    a sharper estimate later pins again; an unsure one does not."""
    fp = Config().follower
    track = AlongTrack(fp)
    track.reset(0.0)
    odo_frame = Pose(500.0, -200.0, math.radians(30.0))  # the odometry's frame is its own
    belief = Pose.from_deg(3000.0, 850.0, 90.0)  # facing +x
    track.move(odo_frame, belief, 1.0)
    assert not track.result(belief).pinned
    assert not track.pin(belief, _estimate(belief, 30.0, localized=False))
    assert track.pin(belief, _estimate(belief, 30.0))
    # 5 m forward by odometry; the belief says 5.2 m (the localizer drifted ahead)
    track.move(OdometryDelta(5000.0, 0.0, 0.0).apply(odo_frame), belief, 1.0)
    res = track.result(Pose(belief.x_mm + 5200.0, belief.y_mm, belief.heading_rad))
    assert res.offset_mm == pytest.approx(-200.0, abs=1e-6)
    assert res.driven_mm == pytest.approx(5000.0)
    noise = fp.arrival_odometry_noise_frac * math.sqrt(1000.0 * 5000.0)
    want = fp.arrival_odometry_scale_frac * 5000.0 + 2.0 * math.hypot(30.0, noise)
    assert res.bound_mm == pytest.approx(want)
    assert "5.0 m back" in res.describe() and "-200 mm" in res.describe()
    # an estimate whose two σ are not tighter than the carried bound keeps the old pin
    here = Pose(belief.x_mm + 5200.0, belief.y_mm, belief.heading_rad)
    assert not track.pin(here, _estimate(here, want / 2.0 + 1.0))
    assert track.pin(here, _estimate(here, 40.0))
    assert track.result(here).offset_mm == 0.0 and track.result(here).bound_mm == 80.0


def _arrive_by_track(corridor, back_mm: float, believed_ahead_mm: float = 0.0,
                     steer_mm: float | None = None):
    """Pinned by a sharp estimate ``back_mm`` before the mid-corridor door D (which no scan
    there can confirm), then driven to its goal point by odometry; the belief ends
    ``believed_ahead_mm`` ahead of where the odometry says. ``steer_mm``: the follower's
    ``arrival_track_steer_mm`` (default: the config's)."""
    cfg, bmap, field = corridor
    fp = dataclasses.replace(cfg.follower, arrival_look_mm=0.0)  # the track alone
    fp = fp if steer_mm is None else dataclasses.replace(fp, arrival_track_steer_mm=steer_mm)
    nav = Navigator(bmap, cfg.planner, fp, cfg.driver, cfg.obstacles, cfg.robot,
                    cfg.safety, arrival=ArrivalChecker(bmap, cfg.follower, cfg.mcl, cfg.robot,
                                                       field))
    gx, gy = (float(v) for v in bmap.door("D").goal_mm)
    start = Pose.from_deg(gx - back_mm, gy, 90.0)
    nav.set_goals(["D"], start, 0.0)
    n = int(back_mm / 50.0)
    st = None
    k = 0  # steps driven: 50 mm each by odometry, until the navigator stands confirming
    for i in range(n + 40):
        if st is None or st.state is FollowState.FOLLOWING:
            k = min(k + 1, n) if st is not None else 0
        s = k * 50.0
        pose = Pose.from_deg(gx - back_mm + s + believed_ahead_mm * k / n, gy, 90.0)
        odometry = Pose(0.0, s, 0.0)  # frame-free: only its increments count
        est = _estimate(pose, 30.0 if i == 0 else 400.0, localized=i == 0)
        _, st = nav.step(pose, _scan(bmap, pose, t_s=0.1 * i), 0.1 * i, estimate=est,
                         odometry=odometry)
        if st.state in (FollowState.ARRIVED, FollowState.UNCONFIRMED, FollowState.FAILED):
            break
    return nav, st


def test_arrival_confirmed_by_the_track_near_a_pin_not_far_from_it(corridor):
    nav, st = _arrive_by_track(corridor, 1500.0)
    assert st.state is FollowState.ARRIVED, nav.reason
    assert nav.reason.startswith("confirmed by the track") and "m back (±30 mm there)" in nav.reason
    # 12 m of featureless corridor: two σ of the uncalibrated scale alone are half a metre
    nav, st = _arrive_by_track(corridor, 12000.0)
    assert st.state is FollowState.UNCONFIRMED, nav.reason
    assert "the track from a pin 12.0 m back" in nav.reason  # stopped on the door point
    # the belief ran 0.4 m ahead of the odometry: the track does not vouch for it (without
    # steering by the track, below, the robot stops where the belief puts the door)
    nav, st = _arrive_by_track(corridor, 1500.0, believed_ahead_mm=400.0, steer_mm=0.0)
    assert st.state is FollowState.UNCONFIRMED, nav.reason
    assert "puts the robot +320 mm" in nav.reason  # the belief ran ahead (along is −x)


def test_the_final_approach_steers_by_the_track_where_it_is_surer_than_the_localizer(corridor):
    """Near the last goal, facing along its corridor, the follower's pose is the belief moved
    along to where the track carries it while the track's bound is below the localizer's two
    σ there; a sharp localizer, a goal far away or facing across keep the belief."""
    cfg, bmap, _ = corridor
    nav = Navigator(bmap, cfg.planner, cfg.follower, cfg.driver, cfg.obstacles, cfg.robot,
                    cfg.safety)
    gx, gy = (float(v) for v in bmap.door("D").goal_mm)
    start = Pose.from_deg(gx - 2000.0, gy, 90.0)  # facing +x, the door 2 m ahead
    nav.set_goals(["D"], start, 0.0)
    nav.step(start, None, 0.0, estimate=_estimate(start, 30.0), odometry=Pose(0.0, 0.0, 0.0))
    # 1 m by odometry; the belief (unsure along) says 1.3 m
    here = Pose.from_deg(gx - 700.0, gy, 90.0)
    wide = _estimate(here, 400.0, localized=False)
    nav.step(here, None, 0.1, estimate=wide, odometry=Pose(0.0, 1000.0, 0.0))
    offset = nav.track.result(here).offset_mm
    assert offset * math.cos(nav.track.along_rad) == pytest.approx(-300.0, abs=1e-6)
    steer = nav.steer_pose(here, wide)
    assert (steer.x_mm, steer.y_mm) == pytest.approx((gx - 1000.0, gy))
    assert nav.steer_pose(here, _estimate(here, 30.0, localized=False)) == here
    assert nav.steer_pose(Pose.from_deg(gx - 700.0, gy, 0.0), wide).x_mm == gx - 700.0
    far = dataclasses.replace(cfg.follower, arrival_track_steer_mm=500.0)
    nav.fp = far
    assert nav.steer_pose(here, wide) == here


def test_across_fix_keeps_the_belief_off_the_walls_while_the_place_along_is_unsure():
    """Two look-alike places along the corridor (x): no hypothesis dominates, so the estimate
    is not driven on; its place across and its heading still correct the believed pose, whose
    place along stays its own. Not when it disagrees along, nor when it is driven on anyway."""
    mcl = Config().mcl
    est_pose = Pose.from_deg(10000.0, 850.0, 90.0)
    unsure = dataclasses.replace(_estimate(est_pose, 300.0), weight=0.5, localized=False)
    assert not drivable(unsure, mcl)
    belief = Pose.from_deg(10200.0, 1030.0, 93.0)  # 180 mm off across, 3° off in heading
    fixed = across_fix(unsure, belief, mcl)
    assert fixed is not None
    assert fixed.x_mm == pytest.approx(10200.0, abs=1e-6)  # along: the belief's
    assert fixed.y_mm == pytest.approx(850.0, abs=1e-6)  # across: the estimate's
    assert fixed.heading_deg == pytest.approx(90.0)
    far_along = Pose.from_deg(12000.0, 1030.0, 93.0)  # 2 m along: another look-alike place
    assert across_fix(unsure, far_along, mcl) is None
    assert across_fix(_estimate(est_pose, 60.0), belief, mcl) is None  # drivable: driven on

def _look_alike_filter(corridor, rival_min_weight: float, rivals_max: int | None = None):
    """A filter whose particles sit 92 % around A and 8 % around B, 8 m further along the
    corridor (neither sees an end wall or the door within the lidar's range), and scans at A
    (``rivals_max`` 0: without the kept rivals of mcl/rivals.py, nor the far look-alike test
    of mcl/lookalike.py, which guards the same: the cloud was made by init_pose)."""
    cfg, bmap, field = corridor
    params = dataclasses.replace(cfg.mcl, fine_rival_min_weight=rival_min_weight,
                                 rivals_max=cfg.mcl.rivals_max if rivals_max is None
                                 else rivals_max,
                                 lookalike_test="off" if rivals_max == 0
                                 else cfg.mcl.lookalike_test)
    a = Pose(6000.0, 850.0, math.pi / 2)  # facing +x, along the corridor
    b = Pose(a.x_mm + 8000.0, a.y_mm, a.heading_rad)
    sim = LockstepSim(bmap, cfg, 5, a, through_codecs=False)
    _, scans = sim.advance(0.3)
    mcl = Mcl(bmap, params, cfg.robot, np.random.default_rng(5), field)
    mcl.init_pose(b, spread_mm=40.0, spread_deg=1.0, n=800)
    at_b = mcl.particles.copy()
    mcl.init_pose(a, spread_mm=40.0, spread_deg=1.0, n=9200)
    mcl.particles = np.vstack([mcl.particles, at_b])
    mcl.weights = np.full(len(mcl.particles), 1.0 / len(mcl.particles))
    mcl.gate.reset()  # nothing chosen: as after a uniform start
    return mcl, scans[-1], a, b


def test_a_rival_that_explains_the_scan_as_well_keeps_the_coarse_model(corridor):
    # The scans cannot tell A from B, so their weights must not be decided by the sharp model
    # (under which the hypothesis with more particles wins whatever the scan says).
    mcl, scan, a, b = _look_alike_filter(corridor, 0.01)
    for _ in range(8):
        mcl.update(scan, force=True)
    est = mcl.estimate()
    assert not est.localized
    near_b = np.hypot(mcl.particles[:, 0] - b.x_mm, mcl.particles[:, 1] - b.y_mm) < 750.0
    assert mcl.weights[near_b].sum() > 0.02  # B is still alive
    # without the rule (nor the kept rivals, which guard the same) the sharp model is entered
    # at once, and localized is claimed at A although B, which the scans cannot tell from A,
    # is still in the filter
    mcl, scan, a, b = _look_alike_filter(corridor, 1.0, rivals_max=0)
    for _ in range(8):
        mcl.update(scan, force=True)
    est = mcl.estimate()
    near_b = np.hypot(mcl.particles[:, 0] - b.x_mm, mcl.particles[:, 1] - b.y_mm) < 750.0
    assert est.localized and abs(est.pose.x_mm - a.x_mm) < 300.0
    assert mcl.weights[near_b].sum() > 0.02


def _calibration(scale: float, sigma: float, enabled: bool = True):
    """An odometry calibration whose learned scale is ``scale`` ± ``sigma`` (its prior)."""
    from mikes.mcl.calibration import OdometryCalibration
    from mikes.params import OdometryParams

    return OdometryCalibration(OdometryParams(calibration=enabled, calibration_scale=scale,
                                              calibration_scale_sigma=sigma))


def test_track_carries_the_calibrated_odometry_with_the_calibrations_scale_bound():
    """With the localizer's calibration the track moves by the corrected increments and bounds
    the scale error by the calibration's σ; disabled, raw and the fixed two-σ figure."""
    fp = Config().follower
    belief = Pose.from_deg(3000.0, 850.0, 90.0)  # facing +x
    for cal, carried, frac in ((_calibration(0.97, 0.005), 4850.0, 0.005),
                               (_calibration(0.97, 0.005, enabled=False), 5000.0,
                                fp.arrival_odometry_scale_frac / 2.0)):
        track = AlongTrack(fp)
        track.reset(0.0)
        track.move(Pose(0.0, 0.0, 0.0), belief, 0.0, cal)
        assert track.pin(belief, _estimate(belief, 30.0))
        track.move(Pose(0.0, 5000.0, 0.0), belief, 0.0, cal)  # 5 m raw, straight ahead
        res = track.result(belief)
        assert res.offset_mm == pytest.approx(carried) and res.driven_mm == pytest.approx(carried)
        noise = fp.arrival_odometry_noise_frac * math.sqrt(1000.0 * carried)
        assert res.bound_mm == pytest.approx(2.0 * frac * carried
                                             + 2.0 * math.hypot(30.0, noise))


def test_the_control_loop_gives_the_track_the_localizers_calibration(corridor):
    """The daemon's control step carries the track by the calibrated odometry, as 6.2.3 does:
    the localizer thread's calibration (scale 0.97 ± 0.005) corrects the raw odometry's 1 m."""
    import threading
    import types

    from mikes.daemon import ControlThread
    from mikes.daemon.pose import PoseFusion
    from mikes.state import Localization, SharedState

    cfg, bmap, _ = corridor
    here = Pose.from_deg(20000.0, 850.0, 90.0)
    nav = Navigator(bmap, cfg.planner, cfg.follower, cfg.driver, cfg.obstacles, cfg.robot,
                    cfg.safety)
    nav.set_goals([(25000.0, 850.0)], here, 0.0)
    st = SharedState(here)
    st.set_goals(list(nav.goal_names), 0.0)
    st.plan.modify(lambda p: dataclasses.replace(p, planned_version=p.version))
    fusion = PoseFusion(st, here)
    d = types.SimpleNamespace(config=cfg, state=st, stopping=threading.Event(), nav=nav,
                              nav_lock=threading.Lock(), fusion=fusion,
                              mcl_thread=types.SimpleNamespace(
                                  calibration=_calibration(0.97, 0.005)))
    ctl = ControlThread(d)
    st.localization.set(Localization(pose=here, localized=True, estimate=_estimate(here, 30.0)))
    ctl._navigate(0.0, st.plan.get(), _scan(bmap, here, t_s=0.0))  # pinned here
    fusion.odometry_moved(Pose(0.0, 1000.0, 0.0))  # 1 m forward by the raw odometry
    ctl._navigate(0.1, st.plan.get(), _scan(bmap, st.pose.get().pose, t_s=0.1))
    assert nav.track.result(here).driven_mm == pytest.approx(970.0)
    noise = cfg.follower.arrival_odometry_noise_frac * math.sqrt(1000.0 * 970.0)
    assert nav.track.bound_mm == pytest.approx(0.01 * 970.0 + 2.0 * math.hypot(30.0, noise))


def test_look_place_is_the_nearest_place_along_the_corridor_that_fixes_it(corridor):
    """From the mid-corridor door D (15 m from either end) the nearest place whose predicted
    scan fixes the position along the corridor lies toward an end, within the lidar's range
    of it; none within a short reach."""
    cfg, bmap, field = corridor
    checker = ArrivalChecker(bmap, cfg.follower, cfg.mcl, cfg.robot, field)
    door = bmap.door("D")
    along = along_direction_rad(door)
    assert look_place(bmap, checker, door.goal_mm, along, cfg.robot, 5000.0) is None
    (x, y), s = look_place(bmap, checker, door.goal_mm, along, cfg.robot, 14000.0)
    assert y == pytest.approx(float(door.goal_mm[1]))
    assert 7000.0 <= abs(s) <= 13000.0 and x == pytest.approx(door.goal_mm[0] + s * math.cos(
        along))
    # facing on toward the end, the scan there fixes the place; at the door it does not
    sign = math.copysign(1.0, s)
    facing = math.pi / 2 - math.atan2(sign * math.sin(along), sign * math.cos(along))
    pose = Pose(x, y, facing)
    assert checker.check(pose, expected_scan(bmap, pose, cfg.robot, 8000.0), along).confirmed
    at_door = Pose(float(door.goal_mm[0]), y, facing)
    assert not checker.check(at_door, expected_scan(bmap, at_door, cfg.robot, 8000.0),
                             along).confirmed


def test_an_unconfirmed_door_gets_one_look_and_the_track_confirms_it_after(corridor):
    """Standing at D with nothing pinned, the navigator plans a look toward a corridor end;
    pinned there, it drives back, and the track from that pin (a calibrated odometry: its
    scale known to 0.2 %) confirms the door. With ``arrival_look_mm`` 0 it ends unconfirmed at
    once."""
    cfg, bmap, field = corridor
    fp = dataclasses.replace(cfg.follower, arrival_look_mm=14000.0)
    checker = ArrivalChecker(bmap, cfg.follower, cfg.mcl, cfg.robot, field)
    gx, gy = (float(v) for v in bmap.door("D").goal_mm)
    at_goal = Pose.from_deg(gx, gy, 90.0)
    t = 0.0
    cal = _calibration(1.0, 0.002)

    def step(nav, pose, sigma, localized=False):
        nonlocal t
        t += 0.1
        return nav.step(pose, _scan(bmap, pose, t_s=t), t, estimate=_estimate(
            pose, sigma, localized), odometry=pose, calibration=cal)[1]

    nav = Navigator(bmap, cfg.planner, dataclasses.replace(fp, arrival_look_mm=0.0),
                    cfg.driver, cfg.obstacles, cfg.robot, cfg.safety, arrival=checker)
    nav.set_goals(["D"], at_goal, t)
    states = [step(nav, at_goal, 400.0).state for _ in range(40)]
    assert states[-1] is FollowState.UNCONFIRMED and nav.looks == 0

    nav = Navigator(bmap, cfg.planner, fp, cfg.driver, cfg.obstacles, cfg.robot, cfg.safety,
                    arrival=checker)
    nav.set_goals(["D"], at_goal, t)
    for _ in range(40):
        st = step(nav, at_goal, 400.0)
        if nav.look_xy is not None:
            break
    assert st.state is FollowState.FOLLOWING and nav.looks == 1, nav.reason
    lx, ly = nav.look_xy
    assert "looked from" in nav.look_note and abs(lx - gx) >= 7000.0
    assert np.allclose(nav.current_path[-1], (lx, ly))
    heading = 90.0 if lx > gx else -90.0
    # drive there (by teleport along the line) with a cloud too wide along the corridor for
    # the check's window: no pin; there, a dominant hypothesis ±300 mm along (not localized: a
    # far look-alike keeps the filter coarse) lets the sharp check pin it: back to the door
    for f in np.linspace(0.0, 1.0, 30):
        step(nav, Pose.from_deg(gx + f * (lx - gx), gy, heading), 600.0)
    assert nav.look_xy is not None and nav.wants_scans  # standing there, not pinned
    step(nav, Pose.from_deg(lx, gy, heading), 300.0)
    assert nav.look_xy is None and np.allclose(nav.current_path[-1], (gx, gy))
    assert nav.track.result(Pose.from_deg(lx, gy, heading)).pin_sigma_mm <= 50.0
    assert nav.replan_reasons.get("look") == 1 and nav.look_planned_mm > 2 * abs(lx - gx) - 500
    step(nav, Pose.from_deg(lx, gy, heading + 180.0), 400.0)  # turned round
    for f in np.linspace(0.0, 1.0, 30):
        st = step(nav, Pose.from_deg(lx + f * (gx - lx), gy, heading + 180.0), 400.0)
    for _ in range(40):
        if st.state is not FollowState.FOLLOWING and st.state is not FollowState.CONFIRMING:
            break
        st = step(nav, Pose.from_deg(gx, gy, heading + 180.0), 400.0)
    assert st.state is FollowState.ARRIVED, nav.reason
    assert nav.reason.startswith("confirmed by the track")


def test_a_look_not_pinned_goes_on_toward_the_feature_not_back(corridor):
    cfg, bmap, field = corridor
    fp = dataclasses.replace(cfg.follower, arrival_look_mm=14000.0)
    nav = Navigator(bmap, cfg.planner, fp, cfg.driver, cfg.obstacles, cfg.robot, cfg.safety,
                    arrival=ArrivalChecker(bmap, cfg.follower, cfg.mcl, cfg.robot, field))
    gx, gy = (float(v) for v in bmap.door("D").goal_mm)
    at_goal = Pose.from_deg(gx, gy, 90.0)
    nav.set_goals(["D"], at_goal, 0.0)
    for i in range(40):
        nav.step(at_goal, _scan(bmap, at_goal, t_s=0.1 * i), 0.1 * i,
                 estimate=_estimate(at_goal, 600.0, False), odometry=at_goal)
        if nav.look_xy is not None:
            break
    first = nav.look_xy
    assert first is not None
    there = Pose(first[0], first[1], at_goal.heading_rad)
    assert nav._look_on(there, 5.0)
    assert abs(nav.look_xy[0] - gx) == pytest.approx(abs(first[0] - gx) + 1000.0)
    assert nav.look_xy[1] == pytest.approx(first[1]) and "on 1.0 m" in nav.look_note


def test_a_door_its_scan_cannot_confirm_gets_its_look_planned_on_the_way(corridor):
    """Coming along the corridor to D (its own scan cannot fix the place), the first plan goes
    by the nearest place on the way from which the map predicts a fix facing the door: the
    plan is no longer than the way straight there (half a metre at most), the robot stands
    there for a pin (one far back on the way does not count), then goes on to the door; the
    look's legs are in the first plan, not added after the fact."""
    cfg, bmap, field = corridor
    fp = dataclasses.replace(cfg.follower, arrival_look_mm=14000.0)
    checker = ArrivalChecker(bmap, cfg.follower, cfg.mcl, cfg.robot, field)
    nav = Navigator(bmap, cfg.planner, fp, cfg.driver, cfg.obstacles, cfg.robot, cfg.safety,
                    arrival=checker)
    gx, gy = (float(v) for v in bmap.door("D").goal_mm)
    start = Pose.from_deg(1000.0, gy, 90.0)  # west end, facing east along the corridor
    direct = nav.planner.plan((start.x_mm, start.y_mm), (gx, gy)).driving_length_mm
    route = nav.set_goals(["D"], start, 0.0)
    assert nav.planned_looks == 1 and nav.look_xy is not None, nav.planned_look_note
    lx, ly = nav.look_xy
    assert start.x_mm < lx < gx and ly == pytest.approx(gy)  # on the way, before the door
    assert direct <= route.legs[0].driving_length_mm <= direct + 500.0
    assert np.allclose(nav.current_path[-1], (lx, ly))  # the follower drives to it first
    t = 0.0

    def step(pose, sigma, localized=True):
        nonlocal t
        t += 0.1
        return nav.step(pose, _scan(bmap, pose, t_s=t), t, estimate=_estimate(
            pose, sigma, localized), odometry=pose)

    step(start, 20.0)  # pinned sharply at the start, far back: the look goes on
    assert nav.look_xy is not None
    for f in np.linspace(0.0, 1.0, 30):  # along the corridor, unsure along it
        step(Pose.from_deg(start.x_mm + f * (lx - start.x_mm), gy, 90.0), 400.0, False)
    assert nav.look_xy is not None and nav.wants_scans  # standing there for a pin
    # it turns on the spot to face the corridor's end it came from (what fixes the place)
    cmd, st = step(Pose.from_deg(lx, gy, 90.0), 400.0, False)
    assert cmd.left_dps == -cmd.right_dps != 0 and st.reason == "turning to look"
    # facing it, the scan pins the place (the localizer still unsure): on to the door
    cmd, st = step(Pose.from_deg(lx, gy, -90.0), 400.0, False)
    assert cmd.left_dps == cmd.right_dps == 0
    assert nav.track.result(Pose.from_deg(lx, gy, -90.0)).pin_sigma_mm <= 50.0
    assert nav.look_xy is None and np.allclose(nav.current_path[-1], (gx, gy))
    assert nav.look_planned_mm == 0.0 and nav.looks == 0
    assert nav.track.result(Pose.from_deg(lx, gy, -90.0)).driven_mm == pytest.approx(0.0)

    # at the door, unconfirmed: the nearest place to look from is the one pinned on the way,
    # so no look after the fact drives back there
    assert nav._planned_pin_xy == pytest.approx((lx, ly))
    nav.state = FollowState.CONFIRMING
    assert not nav._start_look(Pose.from_deg(gx, gy, 90.0), t)
    assert nav.looks == 1 and "pinned on the way" in nav.look_note

    # a planned look whose way is blocked is given up: on to the door at once
    nav.set_goals(["D"], start, t)
    assert nav.look_xy is not None
    assert nav._replan(start, t, ReplanReason.PATH_BLOCKED, count=False)
    assert nav.look_xy is None and np.allclose(nav.current_path[-1], (gx, gy))
    assert "given up" in nav.planned_look_note

    # from the door itself, or with looks off, nothing is planned
    nav.set_goals(["D"], Pose.from_deg(gx, gy, 90.0), t)
    assert nav.planned_looks == 0 and nav.look_xy is None
    off = Navigator(bmap, cfg.planner, dataclasses.replace(fp, arrival_look_mm=0.0), cfg.driver,
                    cfg.obstacles, cfg.robot, cfg.safety, arrival=checker)
    off.set_goals(["D"], start, 0.0)
    assert off.planned_looks == 0 and off.look_xy is None


def test_a_scan_confirmation_the_pinned_track_disagrees_with_is_not_taken(corridor):
    """Near the corridor's end the scan confirms the place (6.2.3 seed 6405: boxes in a
    junction made such a scan fit 1.5 m off). A track pinned sharply 1.5 m elsewhere along the
    corridor disagrees beyond their joint bound: unconfirmed, saying so; a track that agrees
    lets the scan confirm."""
    cfg, bmap, field = corridor
    checker = ArrivalChecker(bmap, cfg.follower, cfg.mcl, cfg.robot, field)
    fp = dataclasses.replace(cfg.follower, arrival_look_mm=0.0)
    goal = (27500.0, 850.0)
    here = Pose.from_deg(*goal, 90.0)
    for track_offset_mm, want in ((-1500.0, FollowState.UNCONFIRMED),
                                  (30.0, FollowState.ARRIVED)):
        nav = Navigator(bmap, cfg.planner, fp, cfg.driver, cfg.obstacles, cfg.robot,
                        cfg.safety, arrival=checker)
        nav.set_goals([goal], here, 0.0)
        assert nav.track.pin_by_scan(here, track_offset_mm, 30.0)
        for i in range(40):
            _, st = nav.step(here, _scan(bmap, here, t_s=0.1 * i), 0.1 * i,
                             estimate=_estimate(here, 40.0))
            if st.state in (FollowState.ARRIVED, FollowState.UNCONFIRMED):
                break
        assert st.state is want, (track_offset_mm, nav.reason)
    assert "the scan and the track disagree" not in nav.reason


def test_a_localizer_pin_beyond_the_carried_bound_is_refused():
    """A sharp localized estimate 1 m from where the track carries the place (sure to ± 60 mm)
    does not move the pin: one of them is wrong, and the arrival check sees the disagreement;
    one within the bounds pins."""
    track = AlongTrack(Config().follower)
    track.reset(0.0)  # along +x
    here = Pose.from_deg(10000.0, 850.0, 90.0)
    assert track.pin_by_scan(here, 0.0, 30.0)
    far = Pose.from_deg(11000.0, 850.0, 90.0)
    assert not track.pin(far, _estimate(far, 20.0))
    assert track.refused == 1
    assert track.result(far).offset_mm == pytest.approx(-1000.0)
    near = Pose.from_deg(10040.0, 850.0, 90.0)
    assert track.pin(near, _estimate(near, 20.0))
    assert track.result(near).offset_mm == pytest.approx(0.0)


def test_a_look_stuck_on_its_way_is_given_up_for_the_door(corridor):
    """On its way to the look place the robot makes no progress (a box the layer did not learn
    while unsure, 6.2.3 seed 6419 "failed" there): the look is given up and the path goes back
    to the door, not on to the look place until the follower fails."""
    cfg, bmap, field = corridor
    fp = dataclasses.replace(cfg.follower, arrival_look_mm=14000.0)
    checker = ArrivalChecker(bmap, cfg.follower, cfg.mcl, cfg.robot, field)
    gx, gy = (float(v) for v in bmap.door("D").goal_mm)
    at_goal = Pose.from_deg(gx, gy, 90.0)
    nav = Navigator(bmap, cfg.planner, fp, cfg.driver, cfg.obstacles, cfg.robot, cfg.safety,
                    arrival=checker)
    nav.set_goals(["D"], at_goal, 0.0)
    t = 0.0
    for _ in range(40):
        t += 0.1
        nav.step(at_goal, _scan(bmap, at_goal, t_s=t), t, estimate=_estimate(at_goal, 400.0))
        if nav.look_xy is not None:
            break
    assert nav.looks == 1 and nav.look_xy is not None
    lx = nav.look_xy[0]
    stuck = Pose.from_deg(gx + (700.0 if lx > gx else -700.0), gy, 90.0 if lx > gx else -90.0)
    for _ in range(150):  # 15 s without moving: past the follower's no-progress time
        t += 0.1
        _, st = nav.step(stuck, _scan(bmap, stuck, t_s=t), t, estimate=_estimate(stuck, 400.0))
    assert nav.look_xy is None and "given up: no progress" in nav.look_note
    assert st.state is not FollowState.FAILED, nav.reason
    assert np.allclose(nav.current_path[-1], (gx, gy))


def test_a_look_pins_by_the_scan_only_where_the_estimate_lies_in_the_checked_window(corridor):
    """On a look near the corridor's end the scan's sharp profile pins the track when the
    localizer's dominant hypothesis agrees with the belief. When the hypothesis is as narrow
    but 2 m along the corridor from the belief (6.2.3 seed 6640: the belief ran 2.1 m behind the
    truth, which the localizer had found again), the check searched around the belief, not
    there: no pin, whatever it finds."""
    cfg, bmap, field = corridor
    checker = ArrivalChecker(bmap, cfg.follower, cfg.mcl, cfg.robot, field)
    nav = Navigator(bmap, cfg.planner, cfg.follower, cfg.driver, cfg.obstacles, cfg.robot,
                    cfg.safety, arrival=checker)
    here = Pose.from_deg(27500.0, 850.0, 90.0)  # 2.5 m from the east end, facing it
    nav.set_goals(["D"], here, 0.0)
    nav.track.reset(0.0)  # along +x
    scan = _scan(bmap, here)
    away = Pose.from_deg(here.x_mm - 2000.0, here.y_mm, 90.0)
    assert not nav._pin_by_scan(here, scan, _estimate(away, 150.0, localized=False))
    assert not nav.track.result(here).pinned
    off = Pose.from_deg(here.x_mm - 600.0, here.y_mm, 90.0)  # in the window, but not the scan's
    assert not nav._pin_by_scan(here, scan, _estimate(off, 150.0, localized=False))
    assert nav._pin_by_scan(here, scan, _estimate(here, 150.0, localized=False))
    assert nav.track.result(here).pinned and abs(nav.track.result(here).offset_mm) <= 60.0


def test_a_door_with_nothing_to_look_from_on_the_way_gets_its_look_planned_past_it(tmp_path):
    """Door D 18 m along a 30 m corridor, coming from the west end: neither the door's own scan
    nor any place within 8 m on the way predicts a fix (the west end is farther), but a place
    past the door sees the east end. The first plan goes past the door to it and back (a look
    after the fact would drive the same), no more than twice its distance longer; it faces on,
    away from the door. Within a reach too short for it, nothing is planned."""
    cfg, bmap, field = load_corridor(tmp_path, corridor_svg(3000, 170, 1800 - 45, 1800 + 45))
    checker = ArrivalChecker(bmap, cfg.follower, cfg.mcl, cfg.robot, field)
    gx, gy = (float(v) for v in bmap.door("D").goal_mm)
    start = Pose.from_deg(1000.0, gy, 90.0)  # west end, facing east
    fp = dataclasses.replace(cfg.follower, arrival_look_mm=8000.0)
    nav = Navigator(bmap, cfg.planner, fp, cfg.driver, cfg.obstacles, cfg.robot, cfg.safety,
                    arrival=checker)
    direct = nav.planner.plan((start.x_mm, start.y_mm), (gx, gy)).driving_length_mm
    route = nav.set_goals(["D"], start, 0.0)
    assert nav.planned_looks == 1 and "past the door" in nav.planned_look_note
    lx, ly = nav.look_xy
    assert gx < lx <= gx + 8000.0 and ly == pytest.approx(gy)
    assert direct < route.legs[0].driving_length_mm <= direct + 2.0 * (lx - gx) + 500.0
    assert nav.direct_length_mm == pytest.approx(direct)
    assert np.allclose(nav.current_path[-1], (lx, ly))  # there first, then back to the door
    assert np.allclose(route.legs[0].waypoints_mm[-1], (gx, gy))
    assert math.cos(nav._look_face_rad) == pytest.approx(0.0, abs=1e-6)  # facing east, on
    assert math.sin(nav._look_face_rad) == pytest.approx(1.0)
    # there, no pin comes: it goes on toward the end as a look after the fact would, and
    # that leg, there and back, is counted beyond the first plan
    there = Pose.from_deg(lx, ly, 90.0)
    assert nav._look_on(there, 10.0)
    assert nav.look_xy[0] == pytest.approx(lx + 1000.0) and nav.look_planned_mm >= 1800.0
    # whatever the look found, no look after the fact drives there again
    nav._end_look(Pose.from_deg(lx + 1000.0, ly, 90.0), 20.0)
    assert not nav._start_look(Pose.from_deg(gx, gy, -90.0), 40.0)
    assert "no look after it" in nav.look_note
    short = Navigator(bmap, cfg.planner, dataclasses.replace(fp, arrival_look_mm=3000.0),
                      cfg.driver, cfg.obstacles, cfg.robot, cfg.safety, arrival=checker)
    short.set_goals(["D"], start, 0.0)
    assert short.planned_looks == 0 and short.look_xy is None
    # within a longer reach the west end gives a place on the way, but more than 5 m before
    # the door (a track from there would not confirm it) and farther than the one past it:
    # the one past it is planned; in the middle of the corridor the two are alike, and the
    # one on the way is kept (the test above)
    far = Navigator(bmap, cfg.planner, dataclasses.replace(fp, arrival_look_mm=14000.0),
                    cfg.driver, cfg.obstacles, cfg.robot, cfg.safety, arrival=checker)
    far.set_goals(["D"], start, 0.0)
    assert far.look_xy == pytest.approx((lx, ly)) and "past the door" in far.planned_look_note
    assert look_place(bmap, checker, (gx, gy), 0.0, cfg.robot, 14000.0, side=-1) is not None
