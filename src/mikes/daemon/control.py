"""The control thread: safety + navigator (follower, temporary obstacles, driver) → the one
motor command.

It acts only on fresh data: a scan older than ``safety.scan_max_age_ms``, a base status older
than ``safety.base_max_age_ms``, a link down, or localization lost for ``safety.lost_max_s``
while driving → ``@S`` and the state says why (:func:`safety_reason`). The keyboard and the
web's teleop go through the same gate.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from collections import deque
from typing import TYPE_CHECKING

import numpy as np

from mikes.daemon.motors import command_text, moves
from mikes.daemon.threads import ModuleThread
from mikes.geometry import Pose
from mikes.navigation.follower import FollowState
from mikes.params import SafetyParams
from mikes.records import BaseCommand, Scan, Velocity
from mikes.state import TeleopWish

if TYPE_CHECKING:
    from mikes.daemon.core import Daemon

log = logging.getLogger(__name__)

NOMINAL_SPEED_MM_S = 300.0  # ETA before any speed has been measured
STOP_PRESSED = "STOP pressed"
RELOCALIZE_PAUSE_S = 1.0  # after "localization lost", stand still this long, then turn
STOP_REPEAT_S = 1.0  # while stopped, @S is repeated this often (a lost byte costs nothing)


def safety_reason(
    now_s: float,
    params: SafetyParams,
    *,
    scan_t_s: float | None,
    base_t_s: float | None,
    lidar_up: bool,
    base_up: bool,
) -> str | None:
    """Why the motors must not move now (None: the data is fresh enough to act on).

    ``scan_t_s`` / ``base_t_s``: host receive times of the newest scan and status line (None:
    none yet); ``lidar_up`` / ``base_up``: the links' ports are open.
    """
    checks = (
        (base_up, base_t_s, params.base_max_age_ms, "base link down",
         "no status from the base board yet", "base link stale ({:.0f} ms without a status line)"),
        (lidar_up, scan_t_s, params.scan_max_age_ms, "lidar link down", "no lidar scan yet",
         "lidar scan too old ({:.0f} ms)"),
    )
    for up, t_s, max_ms, down, never, stale in checks:
        if not up:
            return down
        if t_s is None:
            return never
        age_ms = (now_s - t_s) * 1000.0
        if age_ms > max_ms:
            return stale.format(age_ms)
    return None


class ControlThread(ModuleThread):
    """Safety + navigator (follower, temporary obstacles, driver): the one motor command.

    Runs on every new scan and every ``safety.check_period_ms`` without one (so stale data stops
    the motors within that period)."""

    def __init__(self, daemon: Daemon) -> None:
        period = daemon.config.safety.check_period_ms / 1000.0
        super().__init__(daemon, "control", period)
        self._scan_count = 0
        self._scan_version = 0
        self._lost_since: float | None = None
        self._turning_to_localize = False
        self._last_stop_t = -1e9
        self._moving = False
        self.latencies_ms: deque[float] = deque(maxlen=20000)
        self.clock = time.monotonic  # what "now" is (tests step it by hand)
        self._speed_samples: deque[tuple[float, float, float]] = deque(maxlen=100)

    def wait_trigger(self) -> None:
        _, self._scan_version = self.d.state.scan.wait_newer(self._scan_version, self.period_s)

    # -- the decision ---------------------------------------------------------------------------
    def step(self) -> None:
        d = self.d
        now = self.clock()
        latest = d.state.scan.get()
        scan = latest.scan
        new_scan = scan is not None and latest.count != self._scan_count
        self._scan_count = latest.count
        links = d.state.links.get()
        reason = safety_reason(
            now, d.config.safety,
            scan_t_s=scan.t_s if scan is not None else None,
            base_t_s=links.base_last_s or None,
            lidar_up=links.lidar_connected, base_up=links.base_connected,
        )
        if reason is not None:
            self._halt(now, "stopped", reason)
            return
        teleop = d.state.teleop.get()
        if teleop.active:
            if new_scan:
                cmd = self._teleop_command(teleop, scan)
                self._drive(now, cmd, scan, "teleop",
                            "" if cmd is not None else "obstacle ahead: forward refused")
            return
        drv = d.state.driver.get()
        if not drv.autopilot:
            self._halt(now, "idle", "autopilot off")
            return
        plan = d.state.plan.get()
        if not plan.queue:  # say how the last goal list ended (set with the queue, atomically)
            if plan.ended == STOP_PRESSED:
                self._halt(now, "stopped", STOP_PRESSED)
            elif plan.ended.startswith("arrived"):
                self._halt(now, "arrived", plan.ended)
            elif plan.ended.startswith("unconfirmed"):
                self._halt(now, "unconfirmed", plan.ended)
            elif plan.ended:
                self._halt(now, "failed", plan.ended)
            else:
                self._halt(now, "idle", "no goal")
            return
        loc = d.state.localization.get()
        if loc.steerable:  # localized, or sure across the corridor and in heading
            self._lost_since = None
        elif d.fusion.ever_localized:
            if self._lost_since is None:
                self._lost_since = now
            lost_for = now - self._lost_since
            lost_max = d.config.safety.lost_max_s
            if lost_for > lost_max or not self._moving or self._turning_to_localize:
                if lost_for <= lost_max + RELOCALIZE_PAUSE_S and not self._turning_to_localize:
                    self._halt(now, "stopped", "localization lost")
                else:
                    self._turn_to_localize(now, scan, new_scan,
                                           "localization lost: turning in place to relocalize")
                return
            # a loss shorter than lost_max_s while driving: carry on by odometry
        elif not d.trust_start_pose:
            # no pose to start from (global localization)
            self._turn_to_localize(now, scan, new_scan, "turning in place to localize")
            return
        self._turning_to_localize = False
        # else: not localized yet, driving by odometry from the configured start pose
        if plan.planned_version != plan.version:
            self._halt(now, "planning", "planning the route")
            return
        if plan.error:
            self._halt(now, "failed", f"no path: {plan.error}")
            return
        if not new_scan:
            return
        self._navigate(now, plan, scan)

    def _turn_to_localize(self, now: float, scan: Scan, new_scan: bool, reason: str) -> None:
        """Turn in place (safe anywhere for a round robot): new views for the localizer."""
        self._turning_to_localize = True
        if new_scan:
            w = max(10, self.d.config.daemon.teleop_turn_dps // 2)
            self._drive(now, Velocity(w, -w), scan, "localizing", reason)

    def _navigate(self, now: float, plan, scan: Scan) -> None:
        # Under the navigator's lock, which STOP and new goals also take: a command computed
        # for a goal list that has just been replaced (or stopped) is never sent.
        with self.d.nav_lock:
            if self.d.state.plan.get().version != plan.version:
                return
            self._navigate_locked(now, plan, scan)

    def _navigate_locked(self, now: float, plan, scan: Scan) -> None:
        d = self.d
        pose = d.state.pose.get().pose
        estimate = d.state.localization.get().estimate
        cmd, st = d.nav.step(pose, scan, now, new_scan=True, estimate=estimate)
        leg = d.nav.leg
        names = list(d.nav.goal_names)
        path = d.nav.current_path
        later = sum(x.driving_length_mm for x in d.nav.route.legs[leg + 1:]) \
            if d.nav.route is not None else 0.0
        done = st.state is FollowState.ARRIVED
        arrived_now = names if done else names[:leg]
        if tuple(arrived_now) != plan.arrived or st.replanned:
            queue = tuple(names[len(arrived_now):])
            xy = np.array(path, dtype=float, copy=True) if path is not None else np.zeros((0, 2))
            for name in arrived_now[len(plan.arrived):]:
                log.info("arrived at %s", name)
            ended = f"arrived at {names[-1]}" if done and names else ""
            version = plan.version
            d.state.plan.modify(lambda p: p if p.version != version else dataclasses.replace(
                p, queue=queue, arrived=tuple(arrived_now), path_xy=xy, ended=ended,
                goal_xy=tuple(float(v) for v in xy[-1]) if len(xy) else None))
        if done:
            self._halt(now, "arrived", f"arrived at {names[-1]}" if names else "arrived",
                       force=True)
            return
        if st.state is FollowState.UNCONFIRMED:
            # standing at the door's goal point, but the scan did not confirm the place: said
            # so, not counted as arrived
            log.warning("at %s: %s", names[-1], st.reason)
            d.state.set_goals([], time.monotonic(), ended=f"unconfirmed at {names[-1]}: "
                              f"{st.reason}")
            self._halt(now, "unconfirmed", st.reason, force=True)
            return
        if st.state is FollowState.FAILED:
            d.goal_failed(", ".join(names[leg:]), st.reason)
            self._halt(now, "failed", f"gave up: {st.reason}", force=True)
            return
        fo = st.follower
        if fo is not None:
            remaining = fo.remaining_mm + later
            d.state.driver.update(distance_to_goal_mm=fo.goal_distance_mm,
                                  remaining_mm=remaining,
                                  eta_s=remaining / self._speed_mm_s(now, pose),
                                  follower_state=str(st.state.value))
        self._drive(now, cmd, scan, "driving", st.reason)

    # -- pieces -------------------------------------------------------------------------------
    def _teleop_command(self, wish: TeleopWish, scan: Scan) -> BaseCommand | None:
        """The keyboard's wish, unless it drives forward into something inside stop distance."""
        if wish.left_dps + wish.right_dps > 0:
            driver = self.d.nav.driver
            stop_mm = self.d.config.driver.stop_distance_mm
            if driver.free_travel(driver.scan_points(scan), 1.0, 0.0, stop_mm) < stop_mm:
                return None
        return Velocity(int(wish.left_dps), int(wish.right_dps))

    def _drive(self, now: float, cmd: BaseCommand | None, scan: Scan, mode: str,
               reason: str) -> None:
        if cmd is None or not moves(cmd):
            self._halt(now, mode, reason or "holding still")
            return
        if self.d.motors.send(cmd):
            self.latencies_ms.append((time.monotonic() - scan.t_s) * 1000.0)
        self._moving = True
        drv = self.d.state.driver.get()
        if drv.mode != mode or drv.reason != reason:
            log.info("driver: %s %s", mode, f"({reason})" if reason else "")
        self.d.state.driver.update(mode=mode, reason=reason, last_command=command_text(cmd),
                                   commands_sent=self.d.motors.sent, t_s=now)

    def _halt(self, now: float, mode: str, reason: str, force: bool = False) -> None:
        """Motors stopped: ``@S`` on the transition, repeated every STOP_REPEAT_S."""
        if self._moving or force or now - self._last_stop_t >= STOP_REPEAT_S:
            self.d.motors.stop()
            self._last_stop_t = now
            self._moving = False
        drv = self.d.state.driver.get()
        if drv.mode != mode or drv.reason != reason:
            if mode == "stopped":
                log.warning("safety stop: %s", reason)
            else:
                log.info("driver: %s (%s)", mode, reason)
            self.d.state.driver.update(mode=mode, reason=reason, last_command="Stop",
                                       commands_sent=self.d.motors.sent, t_s=now)

    def _speed_mm_s(self, now: float, pose: Pose) -> float:
        self._speed_samples.append((now, pose.x_mm, pose.y_mm))
        s = self._speed_samples
        if len(s) < 10 or s[-1][0] - s[0][0] < 1.0:
            return NOMINAL_SPEED_MM_S
        xy = np.array([(p[1], p[2]) for p in s])
        dist = float(np.hypot(*np.diff(xy, axis=0).T).sum())
        return max(dist / (s[-1][0] - s[0][0]), 50.0)

