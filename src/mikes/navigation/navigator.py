"""The navigation loop: plan → follow → drive, replanning around temporary obstacles.

:class:`Navigator` composes planner, temporary obstacles, follower and driver into the one step
the daemon and the simulator experiments call: ``step(pose, scan, t_s) -> command``. It replans
when the path is blocked by a temporary obstacle, when the robot is more than
``PlannerParams.replan_distance_mm`` from the path, and when the follower asks.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from mikes.geometry import Pose
from mikes.navigation.driver import Driver
from mikes.navigation.follower import Follower, FollowerOutput, FollowState
from mikes.navigation.obstacles import ObstacleLayer
from mikes.navigation.planner import PlanError, Route, planner_for_map, resolve_goal
from mikes.params import (
    DriverParams,
    FollowerParams,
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


class Navigator:
    """Plan → follow → drive, replanning around temporary obstacles (pure, steppable)."""

    def __init__(self, bmap, planner: PlannerParams | None = None,
                 follower: FollowerParams | None = None, driver: DriverParams | None = None,
                 obstacles: ObstacleParams | None = None, robot: RobotParams | None = None,
                 safety: SafetyParams | None = None) -> None:
        self.bmap = bmap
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
        self.state = FollowState.IDLE
        self.reason = ""
        self._last_block_replan_s = -math.inf
        self.replan_reasons: dict[str, int] = {}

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
        route = self.planner.plan_route((pose.x_mm, pose.y_mm), pts, names)
        self.route = route
        self.planned_length_mm = route.legs[0].driving_length_mm
        self.follower.set_path(route.legs[0].waypoints_mm, t_s)
        self.state, self.reason = FollowState.FOLLOWING, ""
        return route

    def cancel(self) -> None:
        self.follower.clear()
        self.route = None
        self.goals = []
        self.state, self.reason = FollowState.IDLE, ""

    @property
    def current_path(self) -> np.ndarray | None:
        return self.follower.path

    def _replan(self, pose: Pose, t_s: float, why: str, count: bool) -> bool:
        """A new path from ``pose`` to the current stop. Around the temporary obstacles when
        that is at most ``ObstacleParams.max_detour_mm`` longer than the way through them (or
        after no progress: waiting did not help); otherwise through them — the driver stops
        before the obstacle and the robot waits for it to go (a person walking by)."""
        goal = self.goals[self.leg]
        here = (pose.x_mm, pose.y_mm)
        try:
            path = self.planner.plan(here, goal)  # mapped walls only
        except PlanError as exc:
            self.state, self.reason = FollowState.FAILED, str(exc)
            return False
        blocked = self.obstacles.blocked(t_s)
        if blocked.any():
            try:
                around = self.planner.plan(here, goal, blocked)
            except PlanError:
                around = None
            if around is not None and (why == "no progress" or around.cost <= path.cost
                                       + self.obstacles.p.max_detour_mm):
                path = around
        self.replans += 1
        key = why.split(" ", 1)[0] if why[:1].isdigit() else why
        key = "off the path" if why.endswith("off the path") else key
        self.replan_reasons[key] = self.replan_reasons.get(key, 0) + 1
        log.debug("replan (%s): %d waypoints", why, len(path.waypoints_mm))
        self.follower.set_path(path.waypoints_mm, t_s, replan=count or why != "next stop")
        return True

    # -- the loop step -------------------------------------------------------------------------

    def step(self, pose: Pose, scan: Scan | None, t_s: float,
             new_scan: bool = True) -> tuple[Velocity | MotorPower, NavStatus]:
        """One control step: update the obstacle layer with ``scan`` (when ``new_scan``),
        replan when needed, and the driver's command toward the look-ahead point."""
        if scan is not None and new_scan:
            self.obstacles.update(pose, scan, t_s)
        if self.state in (FollowState.IDLE, FollowState.FAILED, FollowState.ARRIVED) or \
                not self.goals:
            return self.driver.stop(), NavStatus(self.state, self.reason)
        replanned = False
        path = self.follower.path
        if (path is not None and new_scan
                and t_s - self._last_block_replan_s >= self.obstacles.p.replan_interval_s
                and self.obstacles.path_blocked(path, t_s, (pose.x_mm, pose.y_mm),
                                                self.follower.progress_mm)):
            self._last_block_replan_s = t_s
            replanned = self._replan(pose, t_s, "path blocked", count=False)
        out = self.follower.step(pose, t_s)
        if out.state is FollowState.REPLAN:
            replanned = self._replan(pose, t_s, out.reason, count=True)
            if self.state is FollowState.FAILED:
                return self.driver.stop(), NavStatus(self.state, self.reason, replanned, out)
            out = self.follower.step(pose, t_s)
        if out.state is FollowState.ARRIVED:
            if self.leg + 1 < len(self.goals):
                self.leg += 1
                self._replan(pose, t_s, "next stop", count=False)
                self.follower._replans = 0
                out = self.follower.step(pose, t_s)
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
