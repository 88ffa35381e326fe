"""The robot daemon (``mikes``), like the old ``mikes.c``: links, module threads, views.

Threads, and what each owns:

- ``base-link`` / ``lidar-link`` (:mod:`mikes.io`): the serial ports. Their callbacks only
  publish into :class:`~mikes.state.SharedState` (newest status, newest scan, link health).
- ``odometry``: integrates every status line (:class:`~mikes.odometry.Odometry`) and keeps the
  robot's map pose moving between localizer fixes.
- ``mcl``: on every new scan, feeds the odometry increment and the scan (with the compass) to
  :class:`~mikes.mcl.Mcl`; the robot's pose is set from the estimate only when it is
  ``localized``. With ``daemon.localize_from: start_pose`` the robot may drive by odometry from
  the configured start pose until the first fix; with ``global`` it turns in place until the
  first fix.
- ``planner``: plans the current leg of the goal queue when it changes, when the follower asks,
  or when a temporary obstacle blocks the path.
- ``control`` (follower + driver + safety): on every new scan, and every
  ``safety.check_period_ms`` without one, decides the one motor command. It acts only on fresh
  data: a scan older than ``safety.scan_max_age_ms``, a base status older than
  ``safety.base_max_age_ms``, a link down, or localization lost for ``safety.lost_max_s`` while
  driving → ``@S`` and the state says why (:func:`safety_reason`). The keyboard and the web's
  teleop go through the same gate.
- ``render``: the PNGs every ``render.period_s`` (:mod:`mikes.render.scene`) when ``show_gui``.
- ``web``: the page and JSON API (:mod:`mikes.web.server`).
- ``teleop``: the keyboard when ``teleop`` / ``--teleop`` (:mod:`mikes.teleop`).
- with ``sim`` / ``--sim``: the simulated world's device emulators on pseudo-terminals
  (:mod:`mikes.sim.emulators`), and the links pointed at them — the code under test is the code
  that runs on the robot.

Every motor command goes through :class:`Motors`, a gate that shutdown closes after sending
``@S``: from the moment SIGINT/SIGTERM arrives, the first byte the board gets is ``@S``. Shutdown
order: motors (``@S``), lidar (STOP, PWM 0, close), then everything else; the process exits 0
within 2 s. A module thread that raises logs its traceback, stops the motors and makes the daemon
exit with status 1 (systemd's ``Restart=on-failure`` restarts it).

Fault injection (tests, drills): the environment variable ``MIKES_FAULT=THREAD[:WHEN]`` makes
the module thread named THREAD (``odometry``, ``mcl``, ``planner``, ``control``, ``render``)
raise ``RuntimeError``: WHEN is seconds after the thread started (default 1), or ``@PATH`` to
raise once the file PATH exists.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import math
import os
import signal
import sys
import threading
import time
import traceback
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np

from mikes.geometry import Pose
from mikes.params import Config, SafetyParams
from mikes.records import BaseCommand, MotorPower, Scan, Stop, Velocity
from mikes.state import DriverState, Localization, SharedState, TeleopWish

log = logging.getLogger(__name__)

FAULT_ENV = "MIKES_FAULT"
NOMINAL_SPEED_MM_S = 300.0  # ETA before any speed has been measured
GIL_SWITCH_S = 0.001
STOP_PRESSED = "STOP pressed"
RELOCALIZE_PAUSE_S = 1.0  # after "localization lost", stand still this long, then turn
STOP_REPEAT_S = 1.0  # while stopped, @S is repeated this often (a lost byte costs nothing)


# --------------------------------------------------------------------------------------------
# Pure helpers (tested directly)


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


def command_text(cmd: BaseCommand) -> str:
    """A short human-readable form of a command for the status (``@V 120 120`` style)."""
    from dataclasses import fields

    name = type(cmd).__name__
    values = " ".join(str(getattr(cmd, f.name)) for f in fields(cmd))
    return f"{name} {values}".strip()


def _parse_fault(env: str | None) -> tuple[str, float | str] | None:
    """``THREAD[:AFTER_S]`` or ``THREAD:@PATH`` → (thread, seconds or path); None when unset."""
    if not env:
        return None
    name, _, when = env.partition(":")
    if when.startswith("@"):
        return name.strip(), when[1:]
    try:
        return name.strip(), float(when) if when else 1.0
    except ValueError:
        log.warning("%s=%r: expected THREAD[:AFTER_S] or THREAD:@PATH; ignored", FAULT_ENV, env)
        return None


# --------------------------------------------------------------------------------------------
# The motor gate


class Motors:
    """The one way to the base board's motors; :meth:`shutdown` sends ``@S`` and closes it."""

    def __init__(self, link: Any) -> None:
        self.link = link
        self._lock = threading.Lock()
        self._closed = False
        self.last: BaseCommand | None = None
        self.last_t_s = 0.0
        self.sent = 0

    @property
    def closed(self) -> bool:
        return self._closed

    def send(self, cmd: BaseCommand) -> bool:
        """Send one command unless the gate is closed; True when it was written."""
        with self._lock:
            if self._closed:
                return False
            return self._send_locked(cmd)

    def stop(self) -> bool:
        """``@S`` now (the gate stays open)."""
        return self.send(Stop())

    def shutdown(self) -> None:
        """``@S`` and close the gate: nothing moves the motors afterwards (idempotent)."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._send_locked(Stop())

    def _send_locked(self, cmd: BaseCommand) -> bool:
        try:
            ok = bool(self.link.send(cmd))
        except ValueError:  # out of range: the codec refused it before writing
            log.exception("motors: refused command %r", cmd)
            return False
        self.last = cmd
        self.last_t_s = time.monotonic()
        if ok:
            self.sent += 1
        return ok


# --------------------------------------------------------------------------------------------
# Module threads


class ModuleThread(threading.Thread):
    """A daemon module: ``step()`` in a loop, triggered by ``wait_trigger()`` (default: every
    ``period_s``). An exception logs its traceback, stops the motors and ends the daemon with
    status 1."""

    def __init__(self, daemon: Daemon, name: str, period_s: float) -> None:
        super().__init__(name=name, daemon=True)
        self.d = daemon
        self.period_s = period_s
        self.steps = 0
        self._fault: float | str | None = None
        fault = _parse_fault(os.environ.get(FAULT_ENV))
        if fault is not None and fault[0] == name:
            self._fault = fault[1]

    def setup(self) -> None:
        """Called once in the thread before the loop."""

    def step(self) -> None:
        raise NotImplementedError

    def wait_trigger(self) -> None:
        """Block until the next step is due (or the daemon stops)."""
        self.d.stopping.wait(self.period_s)

    def _fault_due(self, started: float) -> bool:
        if isinstance(self._fault, str):
            return os.path.exists(self._fault)
        return time.monotonic() - started >= float(self._fault)

    def run(self) -> None:
        started = time.monotonic()
        try:
            self.setup()
            while not self.d.stopping.is_set():
                self.wait_trigger()
                if self.d.stopping.is_set():
                    break
                if self._fault is not None and self._fault_due(started):
                    raise RuntimeError(f"fault injected by {FAULT_ENV} in thread {self.name}")
                self.step()
                self.steps += 1
        except Exception as exc:  # noqa: BLE001 - a dead module stops the robot and the daemon
            self.d.module_failed(self.name, exc)


class OdometryThread(ModuleThread):
    """Integrates status lines; moves the map pose between localizer fixes."""

    def __init__(self, daemon: Daemon) -> None:
        super().__init__(daemon, "odometry", 0.05)
        from mikes.odometry import Odometry

        params = getattr(daemon.config, "odometry", None)
        self.odometry = Odometry(daemon.config.robot, params)
        self.queue: deque = deque(maxlen=2000)
        self.event = threading.Event()
        self._lock = threading.Lock()
        self._discontinuity = False

    def push(self, status) -> None:
        """From the base link thread: one status line (continuous counters)."""
        self.queue.append(status)
        self.event.set()

    def note_discontinuity(self, _event) -> None:
        with self._lock:
            self._discontinuity = True

    def wait_trigger(self) -> None:
        self.event.wait(self.period_s)
        self.event.clear()

    def step(self) -> None:
        moved = False
        while self.queue:
            status = self.queue.popleft()
            with self._lock:
                jump, self._discontinuity = self._discontinuity, False
            delta = self.odometry.update(status, discontinuity=jump)
            moved = moved or delta.translation_mm > 0 or delta.turn_rad != 0
        if moved:
            self.d.odometry_moved(self.odometry.pose)


class MclThread(ModuleThread):
    """Localizer: one predict + update per new scan; publishes the estimate."""

    MAX_DRAWN_PARTICLES = 3000
    FORCED_UPDATE_S = 0.5

    def __init__(self, daemon: Daemon) -> None:
        super().__init__(daemon, "mcl", 0.1)
        self.mcl = None
        self._scan_version = 0
        self._odom_at_last: Pose | None = None
        self._forced_t = -1e9
        self.update_ms_log: deque[float] = deque(maxlen=20000)  # predict + update, ms

    def setup(self) -> None:
        from mikes.mcl import Mcl

        d = self.d
        rng = np.random.default_rng(d.config.seed)
        self.mcl = Mcl(d.bmap, d.config.mcl, d.config.robot, rng)
        dp = d.config.daemon
        pose = d.start_pose
        inside = bool(d.bmap.contains(pose.x_mm, pose.y_mm))
        if dp.localize_from == "start_pose" and not inside:
            log.warning("mcl: start_pose %s is not in the corridor; localizing globally", pose)
        if dp.localize_from == "global" or not inside:
            self.mcl.init_global()
        else:
            self.mcl.init_pose(pose, dp.start_spread_mm, dp.start_spread_deg)
        self._publish(time.monotonic(), 0.0)

    def wait_trigger(self) -> None:
        _, self._scan_version = self.d.state.scan.wait_newer(self._scan_version, self.period_s)

    def step(self) -> None:
        latest = self.d.state.scan.get()
        scan = latest.scan
        if scan is None or latest.count == getattr(self, "_done_count", -1):
            return
        self._done_count = latest.count
        from mikes.odometry import OdometryDelta

        odom = self.d.odometry_pose()
        delta = (OdometryDelta() if self._odom_at_last is None
                 else OdometryDelta.between(self._odom_at_last, odom))
        self._odom_at_last = odom
        base = self.d.state.base.get().status
        compass = float(base.compass_deg) if base is not None else None
        t0 = time.perf_counter()
        self.mcl.predict(delta)
        # Standing still, the filter skips updates (no new information, and repeated updates
        # of one view deplete the particles); until it is localized, a scan every
        # FORCED_UPDATE_S is used anyway, so a robot at rest still localizes.
        loc = self.d.state.localization.get()
        force = not loc.localized and scan.t_s - self._forced_t >= self.FORCED_UPDATE_S
        updated = self.mcl.update(scan, compass_deg=compass, force=force)
        ms = (time.perf_counter() - t0) * 1000.0
        if updated:
            self.update_ms_log.append(ms)
            if force:
                self._forced_t = scan.t_s
        self._publish(scan.t_s, ms, odom)

    def _publish(self, t_s: float, ms: float, odom: Pose | None = None) -> None:
        est = self.mcl.estimate()
        spread_mm, spread_deg = _spread_of(est)
        particles = np.asarray(getattr(self.mcl, "particles", np.zeros((0, 3))))
        weights = np.asarray(getattr(self.mcl, "weights", np.zeros(len(particles))))
        if len(particles) > self.MAX_DRAWN_PARTICLES:
            idx = np.linspace(0, len(particles) - 1, self.MAX_DRAWN_PARTICLES).astype(int)
            particles, weights = particles[idx], weights[idx]
        old = self.d.state.localization.get()
        loc = Localization(
            pose=est.pose, spread_mm=spread_mm, spread_deg=spread_deg,
            localized=bool(est.localized), particles=np.array(particles, copy=True),
            weights=np.array(weights, copy=True), updates=old.updates + (odom is not None),
            n_particles=int(est.n_particles),
            update_ms=ms, t_s=t_s,
        )
        self.d.state.localization.set(loc)
        if loc.localized and odom is not None:
            self.d.localized_fix(est.pose, odom, t_s)


def _spread_of(est: Any) -> tuple[float, float]:
    """(position spread mm, heading spread deg) of an estimate."""
    return float(est.spread_mm), float(est.spread_deg)


class PlannerThread(ModuleThread):
    """Plans the route of a new goal list (from a localized pose) into the navigator."""

    def __init__(self, daemon: Daemon) -> None:
        super().__init__(daemon, "planner", 0.1)
        self._version = 0

    def wait_trigger(self) -> None:
        _, self._version = self.d.state.plan.wait_newer(self._version, self.period_s)

    def step(self) -> None:
        from mikes.planner import PlanError

        d = self.d
        plan = d.state.plan.get()
        if plan.planned_version == plan.version:
            return
        version = plan.version
        if not plan.queue:
            with d.nav_lock:
                d.nav.cancel()
            d.state.plan.modify(lambda p: p if p.version != version else _replace(
                p, planned_version=version, path_xy=np.zeros((0, 2)), goal_xy=None))
            return
        if not d.state.localization.get().localized and (d.ever_localized
                                                          or not d.trust_start_pose):
            return  # plan from a pose we believe in; the control thread says why it waits
        pose = d.state.pose.get().pose
        now = time.monotonic()
        try:
            with d.nav_lock:
                route = d.nav.set_goals(list(plan.queue), pose, now)
                path = np.array(d.nav.current_path, dtype=float, copy=True)
        except PlanError as exc:
            text = str(exc)
            log.warning("planner: %s → %s: %s", pose, " → ".join(plan.queue), text)
            d.state.plan.modify(lambda p: p if p.version != version else _replace(
                p, planned_version=version, error=text, path_xy=np.zeros((0, 2)),
                goal_xy=None))
            return
        goal = tuple(float(v) for v in path[-1])
        d.state.plan.modify(lambda p: p if p.version != version else _replace(
            p, planned_version=version, error="", path_xy=path, goal_xy=goal,
            path_length_mm=float(route.legs[0].driving_length_mm), t_s=now))
        log.info("planner: from %s via %s: %.1f m", pose, " → ".join(plan.queue),
                 sum(leg.driving_length_mm for leg in route.legs) / 1000.0)


def _replace(obj: Any, **changes: Any) -> Any:
    import dataclasses

    return dataclasses.replace(obj, **changes)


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
            elif plan.ended:
                self._halt(now, "failed", plan.ended)
            else:
                self._halt(now, "idle", "no goal")
            return
        loc = d.state.localization.get()
        if loc.localized:
            self._lost_since = None
        elif d.ever_localized:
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
        from mikes.follower import FollowState

        d = self.d
        pose = d.state.pose.get().pose
        cmd, st = d.nav.step(pose, scan, now, new_scan=True)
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
            d.state.plan.modify(lambda p: p if p.version != version else _replace(
                p, queue=queue, arrived=tuple(arrived_now), path_xy=xy, ended=ended,
                goal_xy=tuple(float(v) for v in xy[-1]) if len(xy) else None))
        if done:
            self._halt(now, "arrived", f"arrived at {names[-1]}" if names else "arrived",
                       force=True)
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
        if cmd is None or not _moves(cmd):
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


def _moves(cmd: BaseCommand) -> bool:
    """True for a command that turns a wheel (a zero @V/@M is a stop)."""
    if isinstance(cmd, Velocity):
        return cmd.left_dps != 0 or cmd.right_dps != 0
    if isinstance(cmd, MotorPower):
        return cmd.left != 0 or cmd.right != 0
    return not isinstance(cmd, Stop)


class RenderThread(ModuleThread):
    """The live pictures every ``render.period_s``."""

    def __init__(self, daemon: Daemon) -> None:
        super().__init__(daemon, "render", daemon.config.render.period_s)

    def setup(self) -> None:
        from mikes.render.scene import SceneRenderer

        self.renderer = SceneRenderer(self.d.bmap, self.d.config)
        self.step()

    def step(self) -> None:
        self.renderer.render(self.d.snapshot_for_render())


# --------------------------------------------------------------------------------------------
# The daemon


class Daemon:
    """Everything the daemon runs; also the web server's backend."""

    def __init__(self, config: Config, *, sim: bool = False, teleop: bool = False,
                 teleop_fd: int = 0, web_port: int | None = None) -> None:
        from mikes.mapmodel import load_map

        self.config = config
        self.sim_enabled = sim
        self.teleop_enabled = teleop
        self.teleop_fd = teleop_fd
        self.web_port = web_port
        self.started_s = time.monotonic()
        sp = config.start_pose
        self.start_pose = Pose.from_deg(sp.x_mm, sp.y_mm, sp.heading_deg)
        self.state = SharedState(self.start_pose, config.daemon.trajectory_points)
        self.state.driver.set(DriverState(autopilot=not teleop))
        self.stopping = threading.Event()
        self.bmap = load_map(config.map.path, config.map, config.robot)
        self._anchor_lock = threading.Lock()
        self._anchor_map = self.start_pose
        self._anchor_odom = Pose(0.0, 0.0, 0.0)
        self._anchor_src = "start"
        self._fix_t = 0.0
        self._odom_pose = Pose(0.0, 0.0, 0.0)
        self.ever_localized = False
        #: before the first fix, drive by odometry from the start pose (not with a global start)
        self.trust_start_pose = (config.daemon.localize_from == "start_pose"
                                 and bool(self.bmap.contains(self.start_pose.x_mm,
                                                             self.start_pose.y_mm)))
        self.sim = None
        self.base_link = None
        self.lidar_link = None
        self.motors: Motors | None = None
        self.threads: list[ModuleThread] = []
        self.web = None
        self.teleop_thread = None
        from mikes.follower import Navigator

        self.nav = Navigator(self.bmap, config.planner, config.follower, config.driver,
                             config.obstacles, config.robot, config.safety)
        self.nav_lock = threading.Lock()
        self._shutdown_done = False
        self._shutdown_lock = threading.Lock()

    # -- start ----------------------------------------------------------------------------------
    def start(self) -> None:
        """Links (and the simulator), module threads, views."""
        from mikes.io.base_link import BaseLink
        from mikes.io.lidar_link import LidarLink

        # Hand the interpreter lock over every 1 ms instead of 5 ms: the control thread, woken
        # by a scan, then waits less behind the localizer and the renderer.
        sys.setswitchinterval(GIL_SWITCH_S)

        cfg = self.config
        base_params, lidar_params = cfg.base, cfg.lidar
        if self.sim_enabled:
            base_params, lidar_params = self._start_sim()
        self.odometry_thread = OdometryThread(self)
        self.base_link = BaseLink(base_params, on_status=self._on_status,
                                  on_discontinuity=self.odometry_thread.note_discontinuity)
        self.motors = Motors(self.base_link)
        self.lidar_link = LidarLink(lidar_params, on_scan=self._on_scan)
        self.base_link.start()
        self.lidar_link.start()
        self._health_thread = threading.Thread(target=self._watch_links, name="link-health",
                                               daemon=True)
        self._health_thread.start()
        self.threads = [self.odometry_thread, MclThread(self), PlannerThread(self),
                        ControlThread(self)]
        if cfg.show_gui:
            self.threads.append(RenderThread(self))
        for t in self.threads:
            t.start()
        if cfg.web.enabled:
            from mikes.web.server import WebServerThread

            self.web = WebServerThread(cfg.web, self, port=self.web_port)
            self.web.start()
            log.info("web page at %s", self.web.url)
            local = cfg.web.host in ("127.0.0.1", "localhost", "::1")
            # on this machine only, the link carries the token so the page can send goals
            link = f"{self.web.url}#token={cfg.web.token}" if local else self.web.url
            print(f"mikes: web page at {link}", flush=True)
        if cfg.show_gui:
            print(f"mikes: pictures in {Path(cfg.render.output_dir).resolve()}/ "
                  "(map.png, lidar.png, compass.png)", flush=True)
            if cfg.web.host not in ("127.0.0.1", "localhost", "::1") and \
                    cfg.web.token == "change-me":
                log.warning("web: serving %s with the default token; set web.token",
                            cfg.web.host)
        if self.teleop_enabled:
            from mikes.teleop import TeleopThread

            self.teleop_thread = TeleopThread(self.teleop_fd, cfg.daemon, self.on_teleop)
            self.teleop_thread.start()

    def _start_sim(self):
        """The simulated world behind emulators on ptys; link params pointed at them."""
        from mikes.sim.emulators import start_sim

        self.sim = start_sim(self.config, pose=self.start_pose, bmap=self.bmap)
        base, lidar = self.sim.link_params(self.config)
        log.info("simulator: base on %s, lidar on %s", self.sim.base_path, self.sim.lidar_path)
        return base, lidar

    # -- link callbacks (called from the link threads: keep short) ------------------------------
    def _on_status(self, status) -> None:
        base = self.state.base.get()
        self.state.base.set(type(base)(status=status, count=base.count + 1))
        self.state.links.update(base_connected=True, base_last_s=status.t_s)
        self.odometry_thread.push(status)

    def _on_scan(self, scan: Scan) -> None:
        latest = self.state.scan.get()
        self.state.scan.set(type(latest)(scan=scan, count=latest.count + 1))
        self.state.links.update(lidar_connected=True, lidar_last_s=scan.t_s)

    def _watch_links(self) -> None:
        """Keeps the links' connected flags current (a closed port shows at once)."""
        while not self.stopping.wait(0.01):
            b, li = self.base_link, self.lidar_link
            base_up = bool(b.connected)
            lidar_up = bool(li.connected) and li.state == "scanning"
            links = self.state.links.get()
            if links.base_connected != base_up or links.lidar_connected != lidar_up:
                self.state.links.update(base_connected=base_up, lidar_connected=lidar_up,
                                        base_detail=b.last_error or "",
                                        lidar_detail=li.last_error or "")
            if self.sim is not None:
                with contextlib.suppress(Exception):
                    self.state.true_pose.set(self.sim.robot.true_pose)

    # -- pose bookkeeping -----------------------------------------------------------------------
    def odometry_moved(self, odom: Pose) -> None:
        from mikes.odometry import OdometryDelta

        with self._anchor_lock:
            self._odom_pose = odom
            pose = OdometryDelta.between(self._anchor_odom, odom).apply(self._anchor_map)
            src = self._anchor_src
            fix_t = self._fix_t
        now = time.monotonic()
        if src == "mcl" and now - fix_t > 1.0:
            src = "odometry"
        self.state.pose.set(type(self.state.pose.get())(pose, src, now))
        self.state.trajectory.add(pose.x_mm, pose.y_mm)

    def odometry_pose(self) -> Pose:
        with self._anchor_lock:
            return self._odom_pose

    def localized_fix(self, pose: Pose, odom: Pose, t_s: float) -> None:
        """A localized MCL estimate (for the odometry pose ``odom``): the robot's pose now."""
        from mikes.odometry import OdometryDelta

        if not self.ever_localized:
            log.info("localized at %s", pose)
        self.ever_localized = True
        with self._anchor_lock:
            self._anchor_map, self._anchor_odom = pose, odom
            self._anchor_src, self._fix_t = "mcl", time.monotonic()
            now_pose = OdometryDelta.between(odom, self._odom_pose).apply(pose)
        self.state.pose.set(type(self.state.pose.get())(now_pose, "mcl", time.monotonic()))

    # -- goals ------------------------------------------------------------------------------------
    def goal_failed(self, door: str, why: str) -> None:
        log.warning("gave up on %s: %s", door, why)
        self.state.errors.add(time.monotonic(), f"gave up on {door}: {why}")
        self.state.set_goals([], time.monotonic(), ended=f"gave up: {why}")

    # -- module failure and exit -----------------------------------------------------------------
    def module_failed(self, name: str, exc: BaseException) -> None:
        text = "".join(traceback.format_exception(exc))
        log.error("thread %s died:\n%s", name, text)
        if self.motors is not None:
            self.motors.shutdown()
        self.state.driver.update(mode="stopped", reason=f"thread {name} died: {exc}")
        self.state.errors.add(time.monotonic(), f"thread {name} died: {exc}")
        self.state.request_exit(1, f"thread {name} died: {exc}")

    def wait(self) -> int:
        """Block until a signal, a quit key or a dead thread asks to exit; return the code."""
        while not self.state.exit_requested.wait(0.2):
            for t in self.threads:
                if not t.is_alive() and not self.stopping.is_set():
                    self.module_failed(t.name, RuntimeError("thread ended unexpectedly"))
        return self.state.exit_code

    def shutdown(self) -> None:
        """Motors first, then the lidar, then the rest; bounded to well under 2 s."""
        with self._shutdown_lock:
            if self._shutdown_done:
                return
            self._shutdown_done = True
        deadline = time.monotonic() + 1.6
        if self.motors is not None:
            self.motors.shutdown()
        self.state.driver.update(mode="shutdown", reason=self.state.exit_reason or "shutdown")
        self.stopping.set()
        if self.teleop_thread is not None:
            self.teleop_thread.stop()
        if self.lidar_link is not None:
            self.lidar_link.close(timeout_s=max(0.1, min(0.8, deadline - time.monotonic())))
        if self.web is not None:
            with contextlib.suppress(Exception):
                self.web.stop()
        for t in self.threads:
            t.join(max(0.0, deadline - 0.3 - time.monotonic()))
        if self.base_link is not None:
            self.base_link.close(timeout_s=max(0.05, min(0.3, deadline - time.monotonic())))
        if self.sim is not None:
            with contextlib.suppress(Exception):
                self.sim.close()
        log.info("daemon stopped (%s)", self.state.exit_reason or "shutdown")

    @staticmethod
    def lingering_threads() -> list[str]:
        """Names of the threads still running besides the main one."""
        main = threading.main_thread()
        return [t.name for t in threading.enumerate() if t is not main and t.is_alive()]

    def on_signal(self, signum: int, _frame: Any) -> None:
        """SIGINT/SIGTERM: motors stop at once (in the handler), then an orderly exit."""
        if self.motors is not None:
            self.motors.shutdown()
        if self.teleop_thread is not None:
            self.teleop_thread.terminal.restore()
        self.state.request_exit(0, f"signal {signal.Signals(signum).name}")

    # -- keyboard ---------------------------------------------------------------------------------
    def on_teleop(self, action) -> None:
        now = time.monotonic()
        if action.kind == "drive":
            self.state.driver.update(autopilot=False)
            self.state.teleop.set(TeleopWish(action.left_dps, action.right_dps, True, now))
        elif action.kind == "stop":
            self.state.teleop.set(TeleopWish(0, 0, False, now))
            if self.motors is not None:
                self.motors.stop()
        elif action.kind == "autopilot":
            drv = self.state.driver.get()
            self.state.teleop.set(TeleopWish(0, 0, False, now))
            if self.motors is not None:
                self.motors.stop()
            self.state.driver.update(autopilot=not drv.autopilot)
            log.info("autopilot %s", "on" if not drv.autopilot else "off")
        elif action.kind == "quit":
            if self.motors is not None:
                self.motors.shutdown()
            self.state.request_exit(0, "quit key")

    # -- web backend ------------------------------------------------------------------------------
    def status(self) -> dict[str, Any]:
        st = self.state
        drv, plan, loc = st.driver.get(), st.plan.get(), st.localization.get()
        pose = st.pose.get()
        links = st.links.get()
        now = time.monotonic()

        def link_text(up: bool, last: float, max_ms: float) -> str:
            if not up:
                return "down"
            if not last:
                return "no data"
            return "ok" if (now - last) * 1000.0 <= max_ms else "stale"

        out: dict[str, Any] = {
            "mode": drv.mode,
            "reason": drv.reason,
            "autopilot": drv.autopilot,
            "pose": _pose_json(pose.pose) | {"source": pose.source},
            "localized": loc.localized,
            "spread_mm": _finite(loc.spread_mm),
            "spread_deg": _finite(loc.spread_deg),
            "goal": plan.queue[0] if plan.queue else None,
            "queue": list(plan.queue),
            "arrived": list(plan.arrived),
            "distance_to_goal_mm": _finite(drv.distance_to_goal_mm) if plan.queue else None,
            "remaining_mm": _finite(drv.remaining_mm) if plan.queue else None,
            "eta_s": _finite(drv.eta_s) if plan.queue else None,
            "plan_error": plan.error,
            "last_command": drv.last_command,
            "links": {
                "base": link_text(links.base_connected, links.base_last_s,
                                  self.config.safety.base_max_age_ms),
                "lidar": link_text(links.lidar_connected, links.lidar_last_s,
                                   self.config.safety.scan_max_age_ms),
            },
            "link_errors": {"base": links.base_detail, "lidar": links.lidar_detail},
            "mcl": {"updates": loc.updates, "update_ms": round(loc.update_ms, 1),
                    "particles": int(loc.n_particles)},
            "errors": [m for _, m in st.errors.items()][-5:],
            "uptime_s": round(now - self.started_s, 1),
        }
        true_pose = st.true_pose.get()
        if true_pose is not None:
            out["true_pose"] = _pose_json(true_pose)
        return out

    def doors(self) -> list[dict[str, Any]]:
        return [
            {"name": d.name, "label": d.label, "x_mm": round(float(d.goal_mm[0]), 1),
             "y_mm": round(float(d.goal_mm[1]), 1), "glass": bool(d.glass)}
            for d in self.bmap.doors
        ]

    def map_png(self) -> bytes | None:
        path = Path(self.config.render.output_dir) / "map.png"
        try:
            return path.read_bytes()
        except OSError:
            return None

    def set_goals(self, doors: list[str]) -> list[str]:
        names = [self.bmap.door(name).name for name in doors]  # raises UnknownDoor
        self.state.set_goals(names, time.monotonic())
        self.state.teleop.set(TeleopWish(0, 0, False, time.monotonic()))
        self.state.driver.update(autopilot=True, mode="planning", reason="new goal")
        log.info("goals: %s", " → ".join(names))
        return names

    def stop(self) -> None:
        with self.nav_lock:  # no command of the old goals is sent after this @S
            self.state.teleop.set(TeleopWish(0, 0, False, time.monotonic()))
            self.state.set_goals([], time.monotonic(), ended=STOP_PRESSED)
            if self.motors is not None:
                self.motors.stop()
            self.state.driver.update(mode="stopped", reason=STOP_PRESSED)
        log.warning("STOP from the web page")

    def teleop(self, command: str | None, autopilot: bool | None) -> bool:
        from mikes.teleop import TeleopAction

        v, w = self.config.daemon.teleop_speed_dps, self.config.daemon.teleop_turn_dps
        wheel = {"forward": (v, v), "backward": (-v, -v), "right": (w, -w), "left": (-w, w)}
        if autopilot is not None:
            self.state.driver.update(autopilot=autopilot)
        if command == "stop":
            self.on_teleop(TeleopAction("stop"))
        elif command is not None:
            left, right = wheel[command]
            self.on_teleop(TeleopAction("drive", left, right))
        return self.state.driver.get().autopilot

    # -- pictures ---------------------------------------------------------------------------------
    def snapshot_for_render(self) -> dict[str, Any]:
        st = self.state
        return {
            "pose": st.pose.get(),
            "localization": st.localization.get(),
            "scan": st.scan.get().scan,
            "base": st.base.get().status,
            "plan": st.plan.get(),
            "driver": st.driver.get(),
            "trajectory": st.trajectory.array(),
            "true_pose": st.true_pose.get(),
        }


def _pose_json(pose: Pose) -> dict[str, float]:
    return {"x_mm": round(pose.x_mm, 1), "y_mm": round(pose.y_mm, 1),
            "heading_deg": round(pose.heading_deg, 1)}


def _finite(v: float | None) -> float | None:
    if v is None or not math.isfinite(v):
        return None
    return round(float(v), 1)


# --------------------------------------------------------------------------------------------
# Entry point


def with_resolved_map(config: Config, config_arg: str | None) -> Config:
    """``config`` with ``map.path`` made absolute: as given, else next to the config file."""
    import dataclasses

    from mikes.config import find_config
    from mikes.mapmodel import resolve_map_path

    path = resolve_map_path(config.map.path, find_config(config_arg))
    return dataclasses.replace(config, map=dataclasses.replace(config.map,
                                                                path=str(path.absolute())))


def run_daemon(args: argparse.Namespace) -> int:
    """``mikes`` / ``mikes autostart``: run until SIGINT/SIGTERM; the exit status."""
    from mikes.cli import load_args_config
    from mikes.logs import setup_logging

    config = load_args_config(args)
    setup_logging(config.log_dir, debug=config.print_debug_logs,
                  console_all=config.print_all_logs_to_console)
    if getattr(args, "autostart", False) and not config.autostart:
        log.info("autostart: disabled in the config (autostart: false); not starting")
        return 0
    config = with_resolved_map(config, getattr(args, "config", None))
    sim = bool(getattr(args, "sim", False) or config.sim)
    teleop = bool(getattr(args, "teleop", False) or config.teleop)
    daemon = Daemon(config, sim=sim, teleop=teleop)
    goals = getattr(args, "goal", None)
    if goals:
        daemon.set_goals(goals)  # an unknown door stops here, before anything starts
    import faulthandler

    faulthandler.enable()  # a crash in a C extension still leaves its stacks in the journal
    faulthandler.register(signal.SIGUSR1, all_threads=True)  # `kill -USR1`: every stack
    previous = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    for s in previous:
        signal.signal(s, daemon.on_signal)
    try:
        daemon.start()
        daemon.wait()
    finally:
        daemon.shutdown()
        for s, handler in previous.items():
            signal.signal(s, handler)
    code = daemon.state.exit_code
    log.info("exit status %d", code)
    lingering = daemon.lingering_threads()
    if lingering:
        # A thread still inside a C extension (cairo, numpy, a serial read) while the
        # interpreter tears itself down can crash the exit; the motors are stopped and the
        # lidar is off by now, so leave without the teardown.
        log.info("leaving %d threads behind: %s", len(lingering), ", ".join(lingering))
        logging.shutdown()
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    return code
