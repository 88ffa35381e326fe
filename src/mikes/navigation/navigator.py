"""The navigation loop: plan → follow → drive, replanning around temporary obstacles.

:class:`Navigator` composes planner, temporary obstacles, follower and driver into the one step
the daemon and the simulator experiments call: ``step(pose, scan, t_s, estimate=…) -> command``.
It replans when the path is blocked by a temporary obstacle, when the robot is more than
``PlannerParams.replan_distance_mm`` from the path, and when the follower asks; a path that
stays blocked (``ObstacleParams.max_blocked_replans`` replans without getting closer) fails
with that reason.

Given the localizer's estimate, the pose is judged before it is used for more than steering:
the temporary-obstacle layer learns (marks and clears cells) only while the robot is localized
with a small spread (``ObstacleParams.learn_max_sigma_mm`` / ``learn_max_spread_deg``), since a
scan put into the map at a wrong pose draws phantom obstacles across the corridor — or, sure
across and in heading but not along (:meth:`Navigator.unsure_along`), from the returns that no
wall explains from anywhere within that doubt (a box in a featureless corridor is remembered
while the robot waits before it); and at the
last goal the arrival is confirmed from the scan (:mod:`mikes.navigation.arrival`) and the
estimate's spread along the corridor before it is reported: ``arrived`` only when both fix the
place, or, where the scan at the door cannot tell, when the track bounds the distance from the
door point (:class:`~mikes.navigation.arrival.AlongTrack`: the position along the door's
corridor carried by odometry from the last place on the way that pinned it); else, after
``FollowerParams.arrival_wait_s`` standing there, ``unconfirmed`` with the spreads and the
track's bound. Without an estimate (odometry only, tests) the pose is taken as given.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from mikes.geometry import Pose, wrap_angle
from mikes.mapmodel import segment_distance
from mikes.mcl.calibration import OdometryCalibration
from mikes.mcl.estimate import Estimate
from mikes.navigation.arrival import (
    AlongTrack,
    ArrivalCheck,
    ArrivalChecker,
    TrackBound,
    along_direction_rad,
    look_place,
    predicts_fix,
)
from mikes.navigation.driver import Driver
from mikes.navigation.follower import Follower, FollowerOutput, FollowState, ReplanReason
from mikes.navigation.obstacles import ObstacleLayer
from mikes.navigation.planner import PlanError, Route, planner_for_map, resolve_goal
from mikes.navigation.route import Path
from mikes.params import (
    DriverParams,
    FollowerParams,
    MclParams,
    ObstacleParams,
    PlannerParams,
    RobotParams,
    SafetyParams,
)
from mikes.records import MotorPower, Scan, Velocity

log = logging.getLogger(__name__)



@dataclass(frozen=True)
class NavStatus:
    """What the navigator did in one step."""

    state: FollowState
    reason: str = ""
    replanned: bool = False
    follower: FollowerOutput | None = None


@dataclass(frozen=True)
class NavProgress:
    """Where the navigator is on its route (:meth:`Navigator.progress`).

    ``arrived``: the stops reached, in order; ``path_xy``: a copy of the current leg's driving
    path ((0, 2) without one); ``remaining_mm``: along the path to the last stop (None before
    the first step of a leg); ``goal_distance_mm``: straight to the current stop.
    """

    goal_names: tuple[str, ...] = ()
    leg: int = 0
    arrived: tuple[str, ...] = ()
    path_xy: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    remaining_mm: float | None = None
    goal_distance_mm: float | None = None

    @property
    def queue(self) -> tuple[str, ...]:
        """The stops still to visit, the current one first."""
        return self.goal_names[len(self.arrived):]


class Navigator:
    """Plan → follow → drive, replanning around temporary obstacles (pure, steppable)."""

    def __init__(self, bmap, planner: PlannerParams | None = None,
                 follower: FollowerParams | None = None, driver: DriverParams | None = None,
                 obstacles: ObstacleParams | None = None, robot: RobotParams | None = None,
                 safety: SafetyParams | None = None,
                 arrival: ArrivalChecker | None = None) -> None:
        self.bmap = bmap
        self.fp = follower or FollowerParams()
        #: Confirms arrival from the scan (None: arrival is not checked).
        self.arrival = arrival if self.fp.arrival_check else None
        self.arrival_result: ArrivalCheck | None = None
        self.arrival_sigma_along_mm: float | None = None
        #: The position along the goal's corridor carried by odometry from the last pin.
        self.track = AlongTrack(self.fp)
        self.arrival_track: TrackBound | None = None
        self._last_estimate: Estimate | None = None
        self.pp = planner or PlannerParams()
        self.robot = robot or RobotParams()
        self.planner = planner_for_map(bmap, self.pp)
        self.follower = Follower(follower, self.pp)
        self.driver = Driver(driver, self.robot, safety)
        self.obstacles = ObstacleLayer(bmap, obstacles, self.robot)
        self.route: Route | None = None
        self.goals: list[tuple[float, float]] = []
        self.goal_names: list[str] = []
        self.leg = 0
        self.replans = 0
        self.planned_length_mm = 0.0
        self.direct_length_mm = 0.0
        self.state = FollowState.IDLE
        self.reason = ""
        self._last_block_replan_s = -math.inf
        self._last_out: FollowerOutput | None = None
        self.replan_reasons: dict[str, int] = {}  # ReplanReason value → count
        self.learning = True  # whether the last scan was trusted for the obstacle layer
        self._blocked_run = 0  # blocked replans since the goal last came 1 m closer
        self._best_static_mm = math.inf
        self._confirm_since_s: float | None = None
        self._reapproaches = 0
        #: The planned look (:meth:`_start_look`): where the robot drives to pin the place
        #: along the corridor when the door cannot be confirmed; None when not looking.
        self.look_xy: tuple[float, float] | None = None
        self.looks = 0  # looks started on this leg
        self.look_planned_mm = 0.0  # the looks' planned driving length there and back
        self._look_pinned = False
        self._look_stand_s: float | None = None  # when the robot began to stand at the look
        self._look_dir = (0.0, 0.0)  # the look's direction along the corridor (unit, map)
        self._look_ons = 0
        self.look_note = ""
        #: The look planned into the route (:meth:`_look_on_the_way`): the last leg's place on
        #: the way to its door where the robot stands for a pin, or None; whether the current
        #: look is that one (its legs are in the first plan); notes for logs and experiments.
        self._via_xy: tuple[float, float] | None = None
        self._look_is_planned = False
        self._look_face_rad = 0.0  # the planned look's facing while it stands there
        self._planned_pin_xy: tuple[float, float] | None = None  # where it pinned on the way
        self._beyond_looked = False  # a look planned past the door was driven (no look after)
        self.planned_looks = 0
        self.planned_look_note = ""
        #: (door, side) → (the place to look from predicting a fix, or None; whether it lies
        #: past the door, on the other side from ``side``)
        self._via_cache: dict[tuple[str, int],
                              tuple[tuple[tuple[float, float], float] | None, bool]] = {}
        self._via_beyond = False

    # -- goals ---------------------------------------------------------------------------------

    def set_goals(self, goals: Sequence, pose: Pose, t_s: float) -> Route:
        """Go to the goals (door names or points) in order from ``pose``; raises PlanError."""
        pts, names = [], []
        for goal in goals:
            xy, name = resolve_goal(self.bmap, goal)
            pts.append(xy)
            names.append(name)
        if not pts:
            raise PlanError("no goal given")
        self.goals, self.goal_names, self.leg, self.replans = pts, names, 0, 0
        self._last_out = None
        route = self.planner.plan_route((pose.x_mm, pose.y_mm), pts, names)
        #: the first leg's length without a look planned into it (what it costs is reported)
        self.direct_length_mm = route.legs[0].driving_length_mm
        self._via_xy, first, self._via_beyond = None, None, False
        via = self._look_on_the_way(route.legs[-1], len(pts) - 1)
        if via is not None:  # the last leg goes by the place to look from
            self._via_xy, first, second = via
            route = Route(route.legs[:-1] + (_joined(first, second),), route.stops)
        self.route = route
        self.planned_length_mm = route.legs[0].driving_length_mm
        self.follower.set_path(route.legs[0].waypoints_mm, t_s)
        self.state, self.reason = FollowState.FOLLOWING, ""
        self._new_leg(pose)
        self.planned_looks, self.planned_look_note = 0, ""
        if first is not None and len(pts) == 1:
            self._begin_planned_look()
            self.follower.set_path(first.waypoints_mm, t_s)
        self._reapproaches = 0
        return route

    def _look_on_the_way(self, leg: Path, index: int,
                         ) -> tuple[tuple[float, float], Path, Path] | None:
        """The confirmation planned into the route: when the scan at stop ``index``'s door
        cannot fix the place along its corridor (predicted by ray-casting the map there, facing
        the way the leg arrives), the nearest place on the side the leg comes from, within
        ``FollowerParams.arrival_look_mm``, from which the map predicts a fix facing away from
        the door (:func:`~mikes.navigation.arrival.look_place`: toward the junction or the
        corridor's end the robot came by). When the leg passes it anyway (within
        ``VIA_NEAR_MM``) and going by it is at most ``VIA_EXTRA_MM`` longer, the leg goes by
        it: the robot turns there to face that way, stands for a pin, turns back and goes on,
        and the track carries the place from there, not from wherever the last pin on the way
        happened to be. Turning on the spot costs time, not distance.

        When no place on that side predicts a fix, or only one farther than ``VIA_TRACK_MM``
        and farther than the nearest such place past the door (within ``arrival_look_mm``,
        facing on away from it: a corridor's end or a junction beyond), that one is planned
        instead: the leg goes past the door to it and back, at most twice its distance
        (and ``VIA_EXTRA_MM``) longer. That is the look after the fact the door would need
        anyway (a track carried from the last fix on the way, 10 m or more back, is bounded too
        wide to confirm it), now in the first plan: 6.2.3 seeds 6649 (I8, a look after the fact
        5.8 m past the door) drove 1.30 × the first plan; 6613 (I41) looked on the way 9.5 m
        before the door, was unconfirmed there and looked after the fact 2 m past it, 1.25.
        Returns (place, the leg to it, the leg from it) or None."""
        name = self.goal_names[index]
        if (self.arrival is None or self.fp.arrival_look_mm <= 0 or not self.fp.arrival_track
                or name not in self.bmap.door_names):
            return None
        wp = np.asarray(leg.waypoints_mm, dtype=float)
        if len(wp) < 2:
            return None
        gx, gy = self.goals[index]
        along = along_direction_rad(self.bmap.door(name))
        ux, uy = math.cos(along), math.sin(along)
        before = _point_back(wp, VIA_APPROACH_MM)
        bx, by = before[0] - gx, before[1] - gy
        come = bx * ux + by * uy
        if math.hypot(bx, by) < 0.5 * VIA_APPROACH_MM or abs(come) < 0.5 * math.hypot(bx, by):
            return None  # the leg does not come along the door's corridor
        side = 1 if come > 0 else -1
        facing = math.pi / 2 - math.atan2(-by, -bx)  # toward the door, clockwise from map up
        key = (name, side)
        if key not in self._via_cache:
            place, beyond = None, False
            if not predicts_fix(self.bmap, self.arrival, (gx, gy), facing, along, self.robot):
                place = look_place(self.bmap, self.arrival, (gx, gy), along, self.robot,
                                   self.fp.arrival_look_mm, side=side)
                if place is None or abs(place[1]) > VIA_TRACK_MM:  # or past the door and back
                    past = look_place(self.bmap, self.arrival, (gx, gy), along, self.robot,
                                      self.fp.arrival_look_mm, side=-side)
                    if past is not None and (place is None or abs(past[1]) < abs(place[1])):
                        place, beyond = past, True
            self._via_cache[key] = (place, beyond)
        place, beyond = self._via_cache[key]
        if place is None or (not beyond and _distance_to_polyline(place[0], wp) > VIA_NEAR_MM):
            return None
        try:
            first = self.planner.plan(leg.start_mm, place[0])
            second = self.planner.plan(place[0], leg.goal_mm)
        except PlanError:
            return None
        extra = VIA_EXTRA_MM + (2.0 * abs(place[1]) if beyond else 0.0)
        if first.driving_length_mm + second.driving_length_mm > leg.driving_length_mm + extra:
            return None
        self._via_beyond = beyond
        return place[0], first, second

    def _begin_planned_look(self) -> None:
        """The last leg starts: drive to the planned place first (:meth:`_look_on_the_way`)."""
        gx, gy = self.goals[self.leg]
        x, y = self._via_xy
        self.look_xy, self._look_pinned, self._look_is_planned = (x, y), False, True
        # face away from the door, along its corridor (clockwise from map up)
        self._look_face_rad = math.pi / 2 - math.atan2(y - gy, x - gx)
        if self._via_beyond:  # past the door: not pinned there, it goes on as a look after would
            d = math.hypot(x - gx, y - gy)
            self._look_dir, self._look_ons = ((x - gx) / d, (y - gy) / d), 0
        self.planned_looks += 1
        self.planned_look_note = (f"planned a look on the way, "
                                  f"{math.hypot(x - gx, y - gy) / 1000.0:.1f} m "
                                  f"{'past' if self._via_beyond else 'before'} the door")

    def _new_leg(self, pose: Pose) -> None:
        self.track.reset(self._along_rad(pose))
        self._blocked_run = 0
        self._best_static_mm = math.inf
        self._confirm_since_s = None
        self.arrival_result = None
        self.arrival_sigma_along_mm = None
        self.arrival_track = None
        self.look_xy = None
        self.looks = 0
        self.look_planned_mm = 0.0
        self._look_pinned = False
        self._look_stand_s: float | None = None  # when the robot began to stand at the look
        self._look_dir = (0.0, 0.0)  # the look's direction along the corridor (unit, map)
        self._look_ons = 0
        self.look_note = ""
        self._look_is_planned = False
        self._planned_pin_xy = None
        self._beyond_looked = False

    def cancel(self) -> None:
        self.follower.clear()
        self.route = None
        self.goals = []
        self._last_out = None
        self.state, self.reason = FollowState.IDLE, ""

    @property
    def current_path(self) -> np.ndarray | None:
        return self.follower.path

    def progress(self) -> NavProgress:
        """The stops reached, the current leg's path and the distances left (copies)."""
        names = tuple(self.goal_names)
        done = self.state is FollowState.ARRIVED
        arrived = names if done else names[:self.leg]
        path = self.follower.path
        xy = np.array(path, dtype=float, copy=True) if path is not None else np.zeros((0, 2))
        out = self._last_out
        remaining = goal_distance = None
        if out is not None and self.goals:
            later = (sum(leg.driving_length_mm for leg in self.route.legs[self.leg + 1:])
                     if self.route is not None else 0.0)
            remaining, goal_distance = out.remaining_mm + later, out.goal_distance_mm
        return NavProgress(names, self.leg, arrived, xy, remaining, goal_distance)

    def _replan(self, pose: Pose, t_s: float, why: ReplanReason, count: bool,
                detail: str = "") -> bool:
        """A new path from ``pose`` to the current stop. Around the temporary obstacles when
        that is at most ``ObstacleParams.max_detour_mm`` longer than the way through them (or
        after no progress: waiting did not help); otherwise through them — the driver stops
        before the obstacle and the robot waits for it to go (a person walking by)."""
        if self._look_is_planned and why in (ReplanReason.NO_PROGRESS,
                                             ReplanReason.PATH_BLOCKED):
            # the way to the planned look is blocked (a box, a person there): not worth a
            # wait or a detour — on to the door, whose own look after the fact remains
            self.look_xy, self._look_pinned, self._look_stand_s = None, False, None
            self._look_is_planned = False
            self.planned_look_note += " (given up: the way there was blocked)"
        elif self.look_xy is not None and why is ReplanReason.NO_PROGRESS:
            # the look after the fact gets stuck on its way (a box the layer did not learn
            # while unsure, 6.2.3 seed 6419 "failed" 3.3 m from the look place): back to the
            # door, where the arrival stays what the scan and the track say
            self.look_xy, self._look_pinned, self._look_stand_s = None, False, None
            self.look_note += " (given up: no progress on the way there)"
        goal = self.look_xy if self.look_xy is not None else self.goals[self.leg]
        here = (pose.x_mm, pose.y_mm)
        try:
            path = self.planner.plan(here, goal)  # mapped walls only
        except PlanError as exc:
            self.state, self.reason = FollowState.FAILED, str(exc)
            return False
        if path.length_mm < self._best_static_mm - 1000.0:  # 1 m closer by the mapped walls
            self._best_static_mm = path.length_mm
            self._blocked_run = 0
        if why is ReplanReason.PATH_BLOCKED:
            self._blocked_run += 1
            if self._blocked_run > self.obstacles.p.max_blocked_replans:
                try:
                    around = self.planner.plan(here, goal, self.obstacles.blocked(t_s))
                    way = f"; the way round them: {around.length_mm / 1000.0:.1f} m"
                except PlanError:
                    way = "; no way round them"
                self.state, self.reason = FollowState.FAILED, (
                    f"blocked: the way to {self.goal_names[self.leg]} stayed blocked by "
                    f"unmapped obstacles ({self._blocked_run - 1} replans without getting 1 m "
                    f"closer; {path.length_mm / 1000.0:.1f} m to go{way})")
                return False
        blocked = self.obstacles.blocked(t_s)
        if blocked.any():
            try:
                around = self.planner.plan(here, goal, blocked)
            except PlanError:
                around = None
            if around is not None and (why is ReplanReason.NO_PROGRESS or around.cost
                                       <= path.cost + self.obstacles.p.max_detour_mm):
                path = around
        self.replans += 1
        self.replan_reasons[why.value] = self.replan_reasons.get(why.value, 0) + 1
        log.debug("replan (%s): %d waypoints", detail or why, len(path.waypoints_mm))
        self.follower.set_path(path.waypoints_mm, t_s,
                               replan=count or why is not ReplanReason.NEXT_STOP)
        return True

    # -- the loop step -------------------------------------------------------------------------

    def trusted(self, estimate: Estimate | None) -> bool:
        """Whether a pose with this estimate is good enough to learn obstacles from."""
        if estimate is None:
            return True
        op = self.obstacles.p
        return bool(estimate.localized and _sigma_max_mm(estimate) <= op.learn_max_sigma_mm
                    and estimate.spread_deg <= op.learn_max_spread_deg)

    def unsure_along(self, estimate: Estimate | None) -> tuple[float, float] | None:
        """For an estimate whose strongest hypothesis dominates (``ObstacleParams.
        learn_min_weight``) and is sure across and in heading but not along one direction (a
        long corridor): that direction (map frame, rad) and the two σ along it the obstacle
        layer tries the scan over (``ObstacleLayer.update``); None otherwise (or beyond
        ``ObstacleParams.learn_max_along_mm``)."""
        op = self.obstacles.p
        if (estimate is None or estimate.weight < op.learn_min_weight
                or op.learn_max_along_mm <= 0 or estimate.spread_deg > op.learn_max_spread_deg):
            return None
        xx, xy, yy = estimate.cov_mm2
        if not all(math.isfinite(v) for v in (xx, xy, yy)):
            return None
        major = 0.5 * math.atan2(2.0 * xy, xx - yy)
        minor_sd = estimate.sigma_along_mm(major + math.pi / 2)
        two_sigma = 2.0 * estimate.sigma_along_mm(major)
        if minor_sd > op.learn_max_sigma_mm or two_sigma > op.learn_max_along_mm:
            return None
        return major, two_sigma

    def step(self, pose: Pose, scan: Scan | None, t_s: float, new_scan: bool = True,
             estimate: Estimate | None = None,
             odometry: Pose | None = None, calibration: OdometryCalibration | None = None,
             ) -> tuple[Velocity | MotorPower, NavStatus]:
        """One control step: update the obstacle layer with ``scan`` (when ``new_scan`` and the
        pose is trusted), replan when needed, and the driver's command toward the look-ahead
        point; at the last goal, confirm the arrival. ``estimate``: the localizer's, for the
        pose ``pose`` came from (None: the pose is taken as exact); ``odometry``: the wheel
        odometry's raw pose now (any frame; None: no confirmation by the track);
        ``calibration``: the localizer's odometry calibration, which the track corrects the
        increments by and takes the scale bound from (None: raw, with
        ``follower.arrival_odometry_scale_frac``; see :meth:`AlongTrack.move`)."""
        if odometry is not None and self.goals:
            self.track.move(odometry, pose, estimate.spread_deg if estimate is not None else 0.0,
                            calibration)
            if (estimate is not None and estimate is not self._last_estimate
                    and self.track.pin(pose, estimate) and self.look_xy is not None
                    and self.track.result(pose).pin_sigma_mm
                    <= LOOK_PIN_FRAC * self.fp.arrival_sigma_mm and self._look_near(pose)):
                self._look_pinned = True
            if (self.look_xy is not None and not self._look_pinned and scan is not None
                    and new_scan and estimate is not None and self._look_near(pose)):
                self._look_pinned = self._pin_by_scan(pose, scan, estimate)
        self._last_estimate = estimate
        if scan is not None and new_scan:
            self.learning = self.trusted(estimate)
            if self.learning:
                self.obstacles.update(pose, scan, t_s)
            else:
                unsure = self.unsure_along(estimate)
                if unsure is not None:
                    self.learning = True
                    self.obstacles.update(pose, scan, t_s, *unsure)
        if self.state in (FollowState.IDLE, FollowState.FAILED, FollowState.ARRIVED,
                          FollowState.UNCONFIRMED) or not self.goals:
            return self.driver.stop(), NavStatus(self.state, self.reason)
        steer = self.steer_pose(pose, estimate)
        if self.state is FollowState.CONFIRMING:
            return self._confirm(pose, scan, t_s, new_scan, estimate, steer)
        if self._look_stand_s is not None:  # standing where it looks from, for the pin
            if (self._look_is_planned and not self._look_pinned and abs(wrap_angle(
                    self._look_face_rad - pose.heading_rad)) > math.radians(LOOK_TURN_DEG)):
                # on the way, facing the door: turn to face what fixes the place (the wait
                # for the pin starts once it does)
                self._look_stand_s = t_s
                return (self.driver.turn_in_place(self._look_face_rad, pose),
                        NavStatus(self.state, "turning to look", True))
            waited = t_s - self._look_stand_s >= self.fp.arrival_wait_s
            if self._look_pinned or (waited and not self._look_on(pose, t_s)):
                self._end_look(pose, t_s)
            return self.driver.stop(), NavStatus(self.state, self.reason or "looking", True)
        replanned = False
        path = self.follower.path
        if (path is not None and new_scan
                and t_s - self._last_block_replan_s >= self.obstacles.p.replan_interval_s
                and self.obstacles.path_blocked(path, t_s, (pose.x_mm, pose.y_mm),
                                                self.follower.progress_mm)):
            self._last_block_replan_s = t_s
            replanned = self._replan(pose, t_s, ReplanReason.PATH_BLOCKED, count=False)
            if self.state is FollowState.FAILED:
                return self.driver.stop(), NavStatus(self.state, self.reason, replanned)
        out = self.follower.step(steer, t_s)
        self._last_out = out
        if out.state is FollowState.REPLAN:
            why = out.replan if out.replan is not None else ReplanReason.OFF_PATH
            replanned = self._replan(pose, t_s, why, count=True, detail=out.reason)
            if self.state is FollowState.FAILED:
                return self.driver.stop(), NavStatus(self.state, self.reason, replanned, out)
            out = self._last_out = self.follower.step(steer, t_s)
        if self.look_xy is not None and out.state is FollowState.ARRIVED and not self._look_pinned:
            self._look_stand_s = t_s  # there, not pinned yet: stand and let the scans pin it
            return self.driver.stop(), NavStatus(FollowState.FOLLOWING, "looking", True, out)
        if self.look_xy is not None and (out.state is FollowState.ARRIVED or self._look_pinned):
            self._end_look(pose, t_s)
            if self.state is FollowState.FAILED:
                return self.driver.stop(), NavStatus(self.state, self.reason, True, out)
            return self.driver.stop(), NavStatus(FollowState.FOLLOWING, "back from the look",
                                                 True, out)
        if out.state is FollowState.ARRIVED:
            if self.leg + 1 < len(self.goals):
                self.leg += 1
                self._new_leg(pose)
                if self.leg == len(self.goals) - 1 and self._via_xy is not None:
                    self._begin_planned_look()
                self._replan(pose, t_s, ReplanReason.NEXT_STOP, count=False)
                self.follower.reset_replans()
                out = self._last_out = self.follower.step(pose, t_s)
            elif self.arrival is not None:
                self.state, self.reason = FollowState.CONFIRMING, ""
                self._confirm_since_s = t_s
                return self._confirm(pose, scan, t_s, True, estimate, steer)
            else:
                self.state, self.reason = FollowState.ARRIVED, ""
                return self.driver.stop(), NavStatus(self.state, "", replanned, out)
        if out.state is FollowState.FAILED:
            self.state, self.reason = FollowState.FAILED, out.reason
            return self.driver.stop(), NavStatus(self.state, out.reason, replanned, out)
        if out.state is not FollowState.FOLLOWING:
            return self.driver.stop(), NavStatus(out.state, out.reason, replanned, out)
        cmd = self.driver.step(out.desired_heading_rad, pose, scan, out.speed_scale, t_s)
        return cmd, NavStatus(FollowState.FOLLOWING, "", replanned, out)

    # -- arrival -------------------------------------------------------------------------------

    @property
    def wants_scans(self) -> bool:
        """Whether the robot stands for the localizer's scans (confirming the arrival, or where
        it looks from): the filter is then updated although the robot does not move."""
        return self.state is FollowState.CONFIRMING or self._look_stand_s is not None

    def _along_rad(self, pose: Pose) -> float:
        """The corridor's direction at the current goal: the door's wall, else the way the
        robot faces (a goal given as a point)."""
        name = self.goal_names[self.leg]
        if name in self.bmap.door_names:
            return along_direction_rad(self.bmap.door(name))
        return math.pi / 2 - pose.heading_rad

    def steer_pose(self, pose: Pose, estimate: Estimate | None) -> Pose:
        """The pose the follower steers by: ``pose``, or on the final approach (within
        ``FollowerParams.arrival_track_steer_mm`` of the last goal, facing along its corridor
        within 30°) ``pose`` moved along the corridor to where the track carries it, when the
        track is surer of that place than the localizer (its bound below the estimate's two σ
        along) and agrees with it within both. A featureless corridor leaves the localizer's
        cloud wide along it while the odometry from the last pin is still good to a bound:
        the robot then stops where the track, not the wider belief, puts the door point.
        Only the follower takes it (and the check that the robot still stands at the goal):
        plans and the obstacle layer stay in the believed pose's frame, where the obstacles
        were seen."""
        d = self.fp.arrival_track_steer_mm
        if (not self.fp.arrival_track or d <= 0 or estimate is None or not self.goals
                or self.leg != len(self.goals) - 1 or self.look_xy is not None):
            return pose
        gx, gy = self.goals[self.leg]
        if math.hypot(gx - pose.x_mm, gy - pose.y_mm) > d:
            return pose
        track = self.track.result(pose)
        along = self.track.along_rad
        facing = math.pi / 2 - pose.heading_rad  # map frame, counter-clockwise from +x
        if not track.pinned or abs(math.cos(facing - along)) < math.cos(math.radians(30.0)):
            return pose
        two_sigma = 2.0 * estimate.sigma_along_mm(along)
        if not (track.bound_mm < two_sigma and abs(track.offset_mm) <= two_sigma
                + track.bound_mm):
            return pose
        off = track.offset_mm
        return Pose(pose.x_mm + off * math.cos(along), pose.y_mm + off * math.sin(along),
                    pose.heading_rad)

    def _confirm(self, pose: Pose, scan: Scan | None, t_s: float, new_scan: bool,
                 estimate: Estimate | None, steer: Pose | None = None,
                 ) -> tuple[Velocity | MotorPower, NavStatus]:
        """Standing at the last goal: confirm the place, go back to it, or give up waiting.
        ``steer``: the pose the follower steered by (:meth:`steer_pose`; default ``pose``)."""
        gx, gy = self.goals[self.leg]
        steer = pose if steer is None else steer
        if math.hypot(gx - steer.x_mm, gy - steer.y_mm) > 2.0 * self.fp.goal_tolerance_mm \
                and self._reapproaches < 2:
            # The localizer moved the pose while we stood: not at the door after all.
            self._reapproaches += 1
            self.state = FollowState.FOLLOWING
            self._confirm_since_s = None
            self._replan(pose, t_s, ReplanReason.NOT_AT_GOAL, count=False)
            return self.driver.stop(), NavStatus(FollowState.FOLLOWING, "not at the goal", True)
        along = self._along_rad(pose)
        if scan is not None and new_scan:
            check = self.arrival.check(pose, scan, along)
            self.arrival_result = check
            sigma = estimate.sigma_along_mm(along) if estimate is not None else 0.0
            self.arrival_sigma_along_mm = sigma
            sure = estimate is None or (estimate.localized and sigma <= self.fp.arrival_sigma_mm)
            track = self.arrival_track = self.track.result(pose)
            if check.confirmed and sure and not self._track_disagrees(check, track):
                self.state = FollowState.ARRIVED
                self.reason = (f"{check.describe()}; localizer ±{sigma:.0f} mm along the "
                               "corridor")
                return self.driver.stop(), NavStatus(self.state, self.reason)
            if self._track_confirms(pose, check, track, estimate, along):
                self.state = FollowState.ARRIVED
                self.reason = f"confirmed by the track: {track.describe()}"
                return self.driver.stop(), NavStatus(self.state, self.reason)
        if self._confirm_since_s is None:
            self._confirm_since_s = t_s
        if t_s - self._confirm_since_s >= self.fp.arrival_wait_s:
            if self._start_look(pose, t_s):
                return self.driver.stop(), NavStatus(FollowState.FOLLOWING, self.look_note, True)
            check = self.arrival_result
            sigma = self.arrival_sigma_along_mm
            self.state = FollowState.UNCONFIRMED
            self.reason = ("arrived, unconfirmed: "
                           + (check.describe() if check is not None else "no scan")
                           + ("; the scan and the track disagree" if check is not None
                              and check.confirmed and self.arrival_track is not None
                              and self._track_disagrees(check, self.arrival_track) else "")
                           + (f"; localizer ±{sigma:.0f} mm along the corridor"
                              if sigma is not None else "")
                           + (f"; {self.arrival_track.describe()}"
                              if self.arrival_track is not None and self.fp.arrival_track
                              else "")
                           + (f"; {self.look_note}" if self.look_note else ""))
            return self.driver.stop(), NavStatus(self.state, self.reason)
        return self.driver.stop(), NavStatus(FollowState.CONFIRMING, "confirming the place")

    def _start_look(self, pose: Pose, t_s: float) -> bool:
        """Standing at the last goal unconfirmed: plan a look, once per leg. The nearest place
        along the door's corridor (within ``FollowerParams.arrival_look_mm``) from which the map
        predicts a scan that fixes the position along it (:func:`~mikes.navigation.arrival.
        look_place`: a junction, a corner or the corridor's end in range); the robot drives
        there until the localizer pins the place sharply (or it is there), then back to the
        door, which the track then bounds over that short stretch instead of the long one from
        the last feature on the way. Returns whether a look was started."""
        name = self.goal_names[self.leg]
        if (self.looks >= 1 or self.fp.arrival_look_mm <= 0 or self.arrival is None
                or not self.fp.arrival_track or name not in self.bmap.door_names):
            return False
        self.looks += 1
        along = self._along_rad(pose)
        place = look_place(self.bmap, self.arrival, self.goals[self.leg], along, self.robot,
                           self.fp.arrival_look_mm)
        if place is not None and self._planned_pin_xy is not None and math.hypot(
                place[0][0] - self._planned_pin_xy[0],
                place[0][1] - self._planned_pin_xy[1]) <= LOOK_NEAR_MM:
            self.look_note = ("the place to look from is the one pinned on the way: no look "
                              "after it")
            return False
        if self._beyond_looked:
            self.look_note = ("the look past the door was planned and driven: no look after "
                              "it")
            return False
        if place is None:
            self.look_note = (f"no place within {self.fp.arrival_look_mm / 1000.0:.1f} m along "
                              "the corridor to look from")
            return False
        try:
            path = self.planner.plan((pose.x_mm, pose.y_mm), place[0],
                                     self.obstacles.blocked(t_s))
        except PlanError as exc:
            self.look_note = f"no way to the place to look from ({exc})"
            return False
        self.look_xy, self._look_pinned = place[0], False
        sign = 1.0 if place[1] > 0 else -1.0
        self._look_dir = (sign * math.cos(along), sign * math.sin(along))
        self._look_ons = 0
        self.look_planned_mm += path.driving_length_mm
        self.look_note = (f"looked from {abs(place[1]) / 1000.0:.1f} m along the corridor "
                          f"({place[0][0]:.0f}, {place[0][1]:.0f})")
        log.info("%s unconfirmed: a look from %.1f m along the corridor", name,
                 abs(place[1]) / 1000.0)
        self.state, self._confirm_since_s = FollowState.FOLLOWING, None
        self.follower.set_path(path.waypoints_mm, t_s, replan=False)
        return True

    def _pin_by_scan(self, pose: Pose, scan: Scan, estimate: Estimate) -> bool:
        """On a look: pin the track where the arrival check puts the robot along the corridor,
        when the check is sharp (σ at most ``LOOK_PIN_FRAC`` × ``arrival_sigma_mm``) and the
        localizer's strongest hypothesis dominates and is sure enough along the corridor (three
        σ within the check's ``arrival_search_mm``) that the truth lies inside the window the
        check searched, and — as for a confirmation — the check's place is within
        ``arrival_offset_mm`` of the believed one (a look-alike in the window made a sharp
        profile 1 m off the belief in tuning seed 9010). A far look-alike the filter still
        weighs (which keeps it coarse and not localized) is outside that window.

        The window is the belief's, so the hypothesis must lie in it, not only be narrow: its
        place along the corridor plus three σ within ``arrival_search_mm`` of the belief, and
        the check's place within three of its σ (6.2.3 seed 6640: the belief ran 2.1 m behind
        the truth on a jump the gate had let through; the localizer had found the truth again,
        ±146 mm, but the belief had not taken it yet, and the check, searching around the
        belief, pinned a sharp profile 108 mm from it: the track carried that 2.1 m error to the
        door and refused the right belief there)."""
        along = self.track.along_rad
        sigma = estimate.sigma_along_mm(along)
        ux, uy = math.cos(along), math.sin(along)
        apart = (estimate.pose.x_mm - pose.x_mm) * ux + (estimate.pose.y_mm - pose.y_mm) * uy
        if (estimate.weight < self.arrival.mcl.localized_min_weight
                or estimate.spread_deg > self.arrival.mcl.localized_max_spread_deg
                or not abs(apart) + 3.0 * sigma <= self.fp.arrival_search_mm):
            return False
        check = self.arrival.check(pose, scan, along)
        if (check.sigma_mm > LOOK_PIN_FRAC * self.fp.arrival_sigma_mm
                or abs(check.offset_mm) > self.fp.arrival_offset_mm
                or abs(check.offset_mm - apart) > 3.0 * sigma):
            return False  # as for a confirmation: sharp, centred on the belief and the estimate
        return self.track.pin_by_scan(pose, check.offset_mm, max(check.sigma_mm,
                                                                 LOOK_SCAN_PIN_FLOOR_MM))

    def _look_near(self, pose: Pose) -> bool:
        """Whether a pin now ends the current look: any pin on a look from the door; on the
        planned look, only within ``LOOK_NEAR_MM`` of its place (one far back on the way is the
        pin the look is there to replace)."""
        if not self._look_is_planned or self.look_xy is None:
            return True
        return math.hypot(pose.x_mm - self.look_xy[0],
                          pose.y_mm - self.look_xy[1]) <= LOOK_NEAR_MM

    def _look_on(self, pose: Pose, t_s: float) -> bool:
        """Standing where it looks from, not pinned: on ``LOOK_ON_MM`` farther along the
        corridor toward what the map says fixes it (at most ``LOOK_ONS`` times, while the
        corridor goes on), nearer the feature. Returns whether it goes on."""
        if (self._look_ons >= LOOK_ONS or self.look_xy is None
                or (self._look_is_planned and not self._via_beyond)):
            return False
        ux, uy = self._look_dir
        x, y = self.look_xy[0] + LOOK_ON_MM * ux, self.look_xy[1] + LOOK_ON_MM * uy
        if not (0.0 <= x <= self.bmap.width_mm and 0.0 <= y <= self.bmap.height_mm) or float(
                self.bmap.distance.lookup(x, y)) < self.robot.radius_mm + 20.0:
            return False
        try:
            path = self.planner.plan((pose.x_mm, pose.y_mm), (x, y), self.obstacles.blocked(t_s))
        except PlanError:
            return False
        self._look_ons += 1
        self.look_xy, self._look_stand_s = (x, y), None
        # a planned look's way back is in the first plan only from where it was planned
        self.look_planned_mm += path.driving_length_mm * (2.0 if self._look_is_planned else 1.0)
        self.look_note += f", on {LOOK_ON_MM / 1000.0:.1f} m"
        self.follower.set_path(path.waypoints_mm, t_s, replan=False)
        return True

    def _end_look(self, pose: Pose, t_s: float) -> None:
        """The look pinned the place (or the robot stands where it looks from): back to the
        door."""
        planned = self._look_is_planned
        if planned and self._look_pinned and self.look_xy is not None:
            self._planned_pin_xy = self.look_xy  # pinned on the way, there
        if planned and self._via_beyond:
            self._beyond_looked = True  # pinned or not: a look after would drive the same
        self.look_xy, self._look_pinned, self._look_stand_s = None, False, None
        self._look_is_planned = False
        before = self.follower.path
        if self._replan(pose, t_s, ReplanReason.LOOK, count=False):
            path = self.follower.path
            if path is not None and path is not before and not planned:
                from mikes.navigation.route import polyline_length

                self.look_planned_mm += polyline_length(path)

    def _track_disagrees(self, check: ArrivalCheck, track: TrackBound) -> bool:
        """Whether a sharp scan and a pinned track put the robot at places along the corridor
        farther apart than their joint bound (the track's bound plus two σ of the scan). Boxes
        beside a door can make the scan match the map at a wrong place: the face of a box in
        a junction, 1.5 m off, fitted the block's corner there (6.2.3 seed 6405, "confirmed"
        1.5 m from the door while a look's pin 2 m back put it 1.6 m off ± 72 mm). Neither is
        then taken: the arrival stays unconfirmed."""
        if not self.fp.arrival_track or not track.pinned:
            return False
        return abs(check.offset_mm - track.offset_mm) > track.bound_mm + 2.0 * check.sigma_mm

    def _track_confirms(self, pose: Pose, check: ArrivalCheck, track: TrackBound,
                        estimate: Estimate | None, along_rad: float) -> bool:
        """Whether the track bounds the distance from the door point below
        ``arrival_track_bound_mm``: along the corridor the carried place's distance from the
        goal plus its bound, across it two σ of the localizer. Only where the scan cannot tell
        (a sharp scan that puts the robot elsewhere is not outvoted)."""
        if not self.fp.arrival_track or not track.pinned:
            return False
        if check.sigma_mm <= self.fp.arrival_sigma_mm:  # the scan tells, and says elsewhere
            return False
        ux, uy = math.cos(along_rad), math.sin(along_rad)
        gx, gy = self.goals[self.leg]
        carried = pose.x_mm * ux + pose.y_mm * uy + track.offset_mm
        along = abs(carried - (gx * ux + gy * uy)) + track.bound_mm
        across = abs((pose.x_mm - gx) * -uy + (pose.y_mm - gy) * ux) + (
            2.0 * estimate.sigma_along_mm(along_rad + math.pi / 2) if estimate is not None
            else 0.0)
        return math.hypot(along, across) <= self.fp.arrival_track_bound_mm


def drivable(est: Estimate | None, params: MclParams) -> bool:
    """Whether an estimate is good enough to steer by: localized, or one dominant hypothesis
    placed across the way it faces and in heading (``localized_max_spread_mm`` /
    ``_deg``) while unsure along it — a long featureless corridor, where the position along
    it comes from odometry and is checked at the goal (:meth:`Navigator.step`)."""
    if est is None:
        return False
    if est.localized:
        return True
    if est.weight < params.localized_min_weight or est.spread_deg > params.localized_max_spread_deg:
        return False
    across = math.pi - est.pose.heading_rad  # map frame, counter-clockwise from +x
    return est.sigma_along_mm(across) <= params.localized_max_spread_mm


#: A look (:meth:`Navigator._start_look`) turns back once the localizer pins the place along
#: the corridor with a σ at most this fraction of ``FollowerParams.arrival_sigma_mm``.
LOOK_PIN_FRAC = 0.5
#: Not pinned where it looks from: on this much farther along the corridor, at most this often.
LOOK_ON_MM = 1000.0
LOOK_ONS = 2
#: The least σ a pin by the scan on a look is given (the check's profile is no truth either).
LOOK_SCAN_PIN_FLOOR_MM = 20.0

#: The look planned into the route (:meth:`Navigator._look_on_the_way`): the leg must pass this
#: close to the place (a smoothed path runs diagonally down a corridor: the place is on the
#: door's line); going by it may make the leg at most this much longer; the way the leg
#: arrives at the door is read this far back along it; a pin ends the look this close to it.
VIA_NEAR_MM = 1000.0
VIA_EXTRA_MM = 500.0
#: A planned look on the way farther than this from the door leaves a track too long to
#: confirm it (6.2.3, tracks from a pin 6.6–9.6 m back were bounded 331–401 mm, 4.2 m back
#: 193 mm): a nearer place past the door is planned instead.
VIA_TRACK_MM = 5000.0
VIA_APPROACH_MM = 1500.0
LOOK_NEAR_MM = 1000.0
#: … and it turns to face what fixes the place until within this of that heading.
LOOK_TURN_DEG = 10.0

#: An across-the-corridor correction (:func:`across_fix`) moves the pose at most this far.
ACROSS_FIX_MAX_MM = 300.0


def across_fix(est: Estimate | None, belief: Pose, params: MclParams) -> Pose | None:
    """The believed pose put across the corridor and in heading where the estimate is sure of
    those although not of the place along it, or None.

    When the filter weighs look-alike places along one corridor (no hypothesis dominant: not
    :func:`drivable`), the believed pose runs on odometry, and its heading error walks it into
    a wall over metres. The strongest hypothesis still knows the robot's place across the
    corridor and its heading: taken when it is sure of them (``localized_max_spread_mm`` /
    ``_deg``) and agrees with the belief along the corridor within three of its σ there, and
    the correction is small (``ACROSS_FIX_MAX_MM``); the position along stays the belief's."""
    if est is None or drivable(est, params) or est.spread_deg > params.localized_max_spread_deg:
        return None
    across = math.pi - est.pose.heading_rad  # map frame, counter-clockwise from +x
    along = across - math.pi / 2
    if est.sigma_along_mm(across) > params.localized_max_spread_mm:
        return None
    dx, dy = est.pose.x_mm - belief.x_mm, est.pose.y_mm - belief.y_mm
    d_across = dx * math.cos(across) + dy * math.sin(across)
    d_along = dx * math.cos(along) + dy * math.sin(along)
    if abs(d_across) > ACROSS_FIX_MAX_MM or abs(d_along) > 3.0 * est.sigma_along_mm(along):
        return None
    return Pose(belief.x_mm + d_across * math.cos(across),
                belief.y_mm + d_across * math.sin(across), est.pose.heading_rad)


def _sigma_max_mm(est: Estimate) -> float:
    """Position standard deviation along the estimate's worst direction (mm)."""
    xx, xy, yy = est.cov_mm2
    if not all(math.isfinite(v) for v in (xx, xy, yy)):
        return math.inf
    half = 0.5 * (xx + yy)
    return math.sqrt(max(half + math.sqrt(max(0.25 * (xx - yy) ** 2 + xy * xy, 0.0)), 0.0))


def _joined(first: Path, second: Path) -> Path:
    """Two consecutive legs (``second`` starts where ``first`` ends) as one."""
    return Path(np.vstack([first.cells, second.cells[1:]]), first.cost + second.cost,
                first.length_mm + second.length_mm,
                np.vstack([first.waypoints_mm, second.waypoints_mm[1:]]), first.start_mm,
                second.goal_mm, first.expanded + second.expanded)


def _point_back(xy: np.ndarray, back_mm: float) -> np.ndarray:
    """The point ``back_mm`` before a polyline's end, along it (its start if shorter)."""
    left = back_mm
    for a, b in zip(xy[-1:0:-1], xy[-2::-1], strict=True):
        seg = float(np.hypot(*(b - a)))
        if seg >= left:
            return a + (b - a) * (left / seg)
        left -= seg
    return xy[0]


def _distance_to_polyline(p: tuple[float, float], xy: np.ndarray) -> float:
    """Least distance (mm) from a point to a polyline (n ≥ 2, 2)."""
    return float(segment_distance(np.asarray(p, dtype=float),
                                  np.column_stack([xy[:-1], xy[1:]]))[0])
