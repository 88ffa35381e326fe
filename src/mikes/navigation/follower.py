"""Path following, the thesis's "jazda" (ride, 5.1.9–5.1.10).

:class:`Follower`: where on the path the robot is (the closest point, searched near the last
one so a path that passes a place twice is not confused), a look-ahead point a distance further
along it (the thesis took the third cell; a distance does not depend on the grid; on the final
approach a point on the last segment's line past the goal, so the robot drives onto the point
along the path's line rather than diagonally toward it), the desired heading toward it
(radians clockwise from map up), arrival when within ``goal_tolerance_mm`` of the goal point
and no more than ``stop_lead_mm`` short of it along the heading (the stop lands on the point,
not a tolerance short of it), and progress watching: no progress for
``no_progress_s`` → a replan request; after ``max_replans`` such requests without progress →
failed, with the reason.

:class:`~mikes.navigation.navigator.Navigator` composes it with the planner, the temporary
obstacles and the driver.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from mikes.geometry import Pose, angle_of
from mikes.params import FollowerParams, PlannerParams


class FollowState(StrEnum):
    """The follower's state (``FollowerOutput.state``)."""

    IDLE = "idle"  # no path
    FOLLOWING = "following"
    ARRIVED = "arrived"
    REPLAN = "replan"  # asks for a new path (off the path or no progress)
    FAILED = "failed"  # gave up; ``reason`` says why
    CONFIRMING = "confirming"  # at the last goal, checking the place from the scan (navigator)
    UNCONFIRMED = "unconfirmed"  # arrived, unconfirmed: the scan did not fix the place (navigator)


class ReplanReason(StrEnum):
    """Why a new path was planned (the key of ``Navigator.replan_reasons``)."""

    NO_PROGRESS = "no progress"
    OFF_PATH = "off the path"
    PATH_BLOCKED = "path blocked"  # by a temporary obstacle
    NEXT_STOP = "next stop"
    NOT_AT_GOAL = "not at the goal"  # the localizer moved the pose while confirming arrival
    LOOK = "look"  # back to the door from a place that pinned the position along the corridor


@dataclass(frozen=True)
class FollowerOutput:
    """One follower step: the state, the desired heading (None unless following), where the
    robot is on the path and how far it still has to go (mm), and a speed scale in [0, 1]."""

    state: FollowState
    desired_heading_rad: float | None = None
    speed_scale: float = 0.0
    closest_mm: tuple[float, float] | None = None
    lookahead_mm: tuple[float, float] | None = None
    off_path_mm: float = 0.0
    remaining_mm: float = 0.0
    goal_distance_mm: float = 0.0
    reason: str = ""
    replan: ReplanReason | None = None  # with state REPLAN: why


class Follower:
    """Tracks a driving path (mm waypoints); pure: explicit poses and timestamps."""

    def __init__(self, params: FollowerParams | None = None,
                 planner_params: PlannerParams | None = None) -> None:
        self.p = params or FollowerParams()
        self.pp = planner_params or PlannerParams()
        self.clear()

    def clear(self) -> None:
        """Forget the path (state idle)."""
        self.path: np.ndarray | None = None
        self._cum = np.zeros(0)
        self._s = 0.0
        self._best_remaining = math.inf
        self._start_remaining = math.inf
        self._t_progress = 0.0
        self._replans = 0
        self._done: FollowerOutput | None = None
        self._t_within: float | None = None  # since when within goal_tolerance_mm

    def set_path(self, waypoints_mm: np.ndarray, t_s: float, replan: bool = False) -> None:
        """Follow a new path from ``t_s``; ``replan=True`` keeps the count of no-progress
        replans and the no-progress clock (a fresh goal resets both)."""
        way = np.asarray(waypoints_mm, dtype=np.float64).reshape(-1, 2)
        keep = self._replans if replan else 0
        t_progress = self._t_progress if replan and self.path is not None else t_s
        self.clear()
        self._replans = keep
        if len(way) == 1:
            way = np.vstack([way, way])
        self.path = way
        seg = np.hypot(*np.diff(way, axis=0).T)
        self._cum = np.concatenate([[0.0], np.cumsum(seg)])
        self._t_progress = t_progress  # a replan does not restart the no-progress clock

    def reset_replans(self) -> None:
        """Start counting no-progress replans from zero (a new stop of the same route)."""
        self._replans = 0

    @property
    def progress_mm(self) -> float:
        """Arc length (mm) of the robot's place on the path at the last step."""
        return self._s

    @property
    def goal_mm(self) -> tuple[float, float] | None:
        return None if self.path is None else (float(self.path[-1, 0]), float(self.path[-1, 1]))

    def _project(self, x: float, y: float) -> tuple[float, float, np.ndarray]:
        """Arc length of the closest path point near the last one, its distance, the point."""
        a = self.path[:-1]
        b = self.path[1:]
        d = b - a
        L2 = np.einsum("ij,ij->i", d, d)
        t = np.where(L2 > 0, ((x - a[:, 0]) * d[:, 0] + (y - a[:, 1]) * d[:, 1])
                     / np.where(L2 > 0, L2, 1.0), 0.0)
        t = np.clip(t, 0.0, 1.0)
        px = a[:, 0] + t * d[:, 0]
        py = a[:, 1] + t * d[:, 1]
        dist = np.hypot(px - x, py - y)
        s = self._cum[:-1] + t * np.sqrt(L2)
        window = (s >= self._s - self.p.search_back_mm) & (s <= self._s + self.p.search_ahead_mm)
        cand = np.where(window, dist, np.inf)
        i = int(np.argmin(cand))
        if not np.isfinite(cand[i]):
            i = int(np.argmin(dist))
        return float(s[i]), float(dist[i]), np.array([px[i], py[i]])

    def _point_at(self, s: float) -> np.ndarray:
        s = min(max(s, 0.0), float(self._cum[-1]))
        i = min(int(np.searchsorted(self._cum, s, side="right")) - 1, len(self.path) - 2)
        seg = self._cum[i + 1] - self._cum[i]
        f = (s - self._cum[i]) / seg if seg > 0 else 0.0
        return self.path[i] + f * (self.path[i + 1] - self.path[i])

    def _final_lookahead(self, x: float, y: float, beyond_mm: float) -> np.ndarray:
        """The look-ahead point of the final approach: on the last segment's line ``beyond_mm``
        past the goal while the goal is still ahead along it, so the robot comes onto the
        path's line and drives along it onto the point (a goal 300 mm from a wall is reached
        parallel to the wall, not diagonally into it, where the driver stops short); the goal
        itself once it is passed (turn back to it) or when the path has no direction there."""
        goal = self.path[-1]
        d = np.diff(self.path, axis=0)
        seg = np.hypot(d[:, 0], d[:, 1])
        k = np.flatnonzero(seg > 1.0)
        if len(k) == 0 or beyond_mm <= 0.0:
            return goal
        u = d[k[-1]] / seg[k[-1]]
        if (goal[0] - x) * u[0] + (goal[1] - y) * u[1] <= self.p.stop_lead_mm:
            return goal
        return goal + u * beyond_mm

    def step(self, pose: Pose, t_s: float) -> FollowerOutput:
        """Where the robot is on the path and which way it should go."""
        if self._done is not None:
            return self._done
        if self.path is None:
            return FollowerOutput(FollowState.IDLE)
        x, y = pose.x_mm, pose.y_mm
        gx, gy = self.path[-1]
        goal_d = math.hypot(gx - x, gy - y)
        s, off, closest = self._project(x, y)
        self._s = s
        total = float(self._cum[-1])
        remaining = (total - s) + off
        base = dict(closest_mm=(float(closest[0]), float(closest[1])), off_path_mm=off,
                    remaining_mm=remaining, goal_distance_mm=goal_d)
        ahead = (gx - x) * math.sin(pose.heading_rad) + (gy - y) * math.cos(pose.heading_rad)
        if goal_d <= self.p.goal_tolerance_mm:
            if self._t_within is None:
                self._t_within = t_s
            # on the point, or within the tolerance while the last centimetres do not come
            if (ahead <= self.p.stop_lead_mm
                    or t_s - self._t_within >= self.p.stop_settle_s):
                self._done = FollowerOutput(FollowState.ARRIVED, None, 0.0, **base)
                return self._done
        else:
            self._t_within = None
        if not math.isfinite(self._best_remaining):  # first step on this path
            self._best_remaining = self._start_remaining = remaining
        elif remaining < self._best_remaining - self.p.progress_mm:
            if self._start_remaining - remaining > self.p.progress_reset_mm:
                self._replans = 0
            self._best_remaining = remaining
            self._t_progress = t_s
        if t_s - self._t_progress > self.p.no_progress_s:
            if self._replans >= self.p.max_replans:
                self._done = FollowerOutput(
                    FollowState.FAILED, None, 0.0, reason=(
                        f"no progress for {self.p.no_progress_s:g} s after "
                        f"{self._replans} replans, {goal_d:.0f} mm from the goal"), **base)
                return self._done
            self._replans += 1
            self._t_progress = t_s
            return FollowerOutput(FollowState.REPLAN, None, 0.0, reason="no progress",
                                  replan=ReplanReason.NO_PROGRESS, **base)
        if off > self.pp.replan_distance_mm:
            return FollowerOutput(FollowState.REPLAN, None, 0.0, reason=(
                f"{off:.0f} mm off the path"), replan=ReplanReason.OFF_PATH, **base)
        look = self._point_at(s + self.p.lookahead_mm)
        if goal_d < self.p.lookahead_mm or s + self.p.lookahead_mm >= total:
            look = self._final_lookahead(x, y, s + self.p.lookahead_mm - total)
        heading = float(angle_of(look[0] - x, look[1] - y))
        scale = min(1.0, max(goal_d / self.p.slow_down_mm, 0.0)) if self.p.slow_down_mm else 1.0
        scale = max(scale, self.p.min_speed_scale)
        return FollowerOutput(FollowState.FOLLOWING, heading, scale,
                              lookahead_mm=(float(look[0]), float(look[1])), **base)
