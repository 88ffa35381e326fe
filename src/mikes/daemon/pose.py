"""Pose fusion: the robot's map pose from odometry between localizer fixes.

The map pose is the odometry pose carried from an anchor: the map pose and the odometry pose at
the newest localized fix (at the start, the configured start pose and odometry zero). Odometry
moves it between fixes; a fix moves the anchor. Both publish the pose while holding the anchor's
lock, so an older pose never overwrites a newer one (the lock is taken before the pose cell's,
never the other way round).
"""

from __future__ import annotations

import logging
import threading
import time

from mikes.geometry import Pose
from mikes.odometry import OdometryDelta
from mikes.state import RobotPose, SharedState

log = logging.getLogger(__name__)

FIX_FRESH_S = 1.0  # a pose older than this since the last fix is "odometry", not "mcl"


class PoseFusion:
    """The map-from-odometry anchor and the robot's pose in :class:`SharedState`."""

    def __init__(self, state: SharedState, start_pose: Pose) -> None:
        self.state = state
        self._anchor_lock = threading.Lock()
        self._anchor_map = start_pose
        self._anchor_odom = Pose(0.0, 0.0, 0.0)
        self._anchor_src = "start"
        self._fix_t = 0.0
        self._odom_pose = Pose(0.0, 0.0, 0.0)
        self.ever_localized = False

    def odometry_moved(self, odom: Pose) -> None:
        """From the odometry thread: the newest odometry pose moves the map pose."""
        with self._anchor_lock:  # the pose is published under it: a newer one is never undone
            self._odom_pose = odom
            pose = OdometryDelta.between(self._anchor_odom, odom).apply(self._anchor_map)
            now = time.monotonic()
            src = self._anchor_src
            if src == "mcl" and now - self._fix_t > FIX_FRESH_S:
                src = "odometry"
            self.state.pose.set(RobotPose(pose, src, now))
        self.state.trajectory.add(pose.x_mm, pose.y_mm)

    def odometry_pose(self) -> Pose:
        with self._anchor_lock:
            return self._odom_pose

    def localized_fix(self, pose: Pose, odom: Pose, t_s: float) -> None:
        """A localized MCL estimate (for the odometry pose ``odom``): the robot's pose now."""
        with self._anchor_lock:
            first = not self.ever_localized
            self.ever_localized = True
            now = time.monotonic()
            self._anchor_map, self._anchor_odom = pose, odom
            self._anchor_src, self._fix_t = "mcl", now
            now_pose = OdometryDelta.between(odom, self._odom_pose).apply(pose)
            self.state.pose.set(RobotPose(now_pose, "mcl", now))
        if first:
            log.info("localized at %s", pose)
