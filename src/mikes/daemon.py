"""The robot daemon (``mikes``), like the old ``mikes.c``: links, module threads, views.

Threads, and what each owns:

- ``base-link`` / ``lidar-link`` (:mod:`mikes.io`): the serial ports. Their callbacks only
  publish into :class:`~mikes.state.SharedState` (newest status, newest scan, link health).
- ``odometry``: integrates every status line (:class:`~mikes.odometry.Odometry`) and keeps the
  robot's map pose moving between localizer fixes.
- ``mcl``: on every new scan, feeds the odometry increment and the scan (with the compass) to
  :class:`~mikes.mcl.Mcl`; the robot's pose is set from the estimate only when it is
  ``localized``.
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

Fault injection (tests, drills): the environment variable ``MIKES_FAULT=THREAD[:AFTER_S]``
makes the module thread named THREAD (``odometry``, ``mcl``, ``planner``, ``control``,
``render``) raise ``RuntimeError`` AFTER_S seconds (default 1) after it started.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import math
import os
import signal
import threading
import time
import traceback
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np

from mikes.errors import MikesError
from mikes.geometry import Pose
from mikes.params import Config, SafetyParams
from mikes.records import BaseCommand, Scan, Stop, Velocity
from mikes.state import DriverState, Localization, SharedState, TeleopWish

log = logging.getLogger(__name__)

FAULT_ENV = "MIKES_FAULT"
NOMINAL_SPEED_MM_S = 300.0  # ETA before any speed has been measured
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
    if not base_up:
        return "base link down"
    if base_t_s is None:
        return "no status from the base board yet"
    base_age_ms = (now_s - base_t_s) * 1000.0
    if base_age_ms > params.base_max_age_ms:
        return f"base link stale ({base_age_ms:.0f} ms without a status line)"
    if not lidar_up:
        return "lidar link down"
    if scan_t_s is None:
        return "no lidar scan yet"
    scan_age_ms = (now_s - scan_t_s) * 1000.0
    if scan_age_ms > params.scan_max_age_ms:
        return f"lidar scan too old ({scan_age_ms:.0f} ms)"
    return None


def remaining_along(path_xy: np.ndarray, x_mm: float, y_mm: float) -> float:
    """Distance (mm) still to drive along a polyline from the point nearest to (x, y)."""
    path = np.asarray(path_xy, dtype=float)
    if len(path) == 0:
        return 0.0
    if len(path) == 1:
        return float(math.hypot(path[0, 0] - x_mm, path[0, 1] - y_mm))
    a, b = path[:-1], path[1:]
    ab = b - a
    seg_len = np.hypot(ab[:, 0], ab[:, 1])
    with np.errstate(invalid="ignore", divide="ignore"):
        t = ((x_mm - a[:, 0]) * ab[:, 0] + (y_mm - a[:, 1]) * ab[:, 1]) / (seg_len**2)
    t = np.clip(np.nan_to_num(t), 0.0, 1.0)
    px, py = a[:, 0] + t * ab[:, 0], a[:, 1] + t * ab[:, 1]
    d = np.hypot(px - x_mm, py - y_mm)
    i = int(np.argmin(d))
    rest = float(seg_len[i + 1:].sum())
    return float(d[i] + (1.0 - t[i]) * seg_len[i] + rest)


def command_text(cmd: BaseCommand) -> str:
    """A short human-readable form of a command for the status (``@V 120 120`` style)."""
    from dataclasses import fields

    name = type(cmd).__name__
    values = " ".join(str(getattr(cmd, f.name)) for f in fields(cmd))
    return f"{name} {values}".strip()


def _parse_fault(env: str | None) -> tuple[str, float] | None:
    if not env:
        return None
    name, _, after = env.partition(":")
    try:
        return name.strip(), float(after) if after else 1.0
    except ValueError:
        log.warning("%s=%r: expected THREAD[:AFTER_S]; ignored", FAULT_ENV, env)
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
        self._fault_at: float | None = None
        fault = _parse_fault(os.environ.get(FAULT_ENV))
        if fault is not None and fault[0] == name:
            self._fault_at = fault[1]

    def setup(self) -> None:
        """Called once in the thread before the loop."""

    def step(self) -> None:
        raise NotImplementedError

    def wait_trigger(self) -> None:
        """Block until the next step is due (or the daemon stops)."""
        self.d.stopping.wait(self.period_s)

    def run(self) -> None:
        started = time.monotonic()
        try:
            self.setup()
            while not self.d.stopping.is_set():
                self.wait_trigger()
                if self.d.stopping.is_set():
                    break
                if self._fault_at is not None and time.monotonic() - started >= self._fault_at:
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

    def __init__(self, daemon: Daemon) -> None:
        super().__init__(daemon, "mcl", 0.1)
        self.mcl = None
        self._scan_version = 0
        self._odom_at_last: Pose | None = None
        self._lost_since: float | None = None

    def setup(self) -> None:
        from mikes.mcl import Mcl

        d = self.d
        rng = np.random.default_rng(d.config.seed)
        self.mcl = Mcl(d.bmap, d.config.mcl, d.config.robot, rng)
        dp = d.config.daemon
        if dp.localize_from == "global":
            self.mcl.init_global()
        else:
            sp = d.config.start_pose
            pose = Pose.from_deg(sp.x_mm, sp.y_mm, sp.heading_deg)
            self.mcl.init_pose(pose, (dp.start_spread_mm, math.radians(dp.start_spread_deg)))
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
        self.mcl.update(scan, compass_deg=compass)
        ms = (time.perf_counter() - t0) * 1000.0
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
            update_ms=ms, t_s=t_s,
        )
        self.d.state.localization.set(loc)
        if loc.localized and odom is not None:
            self.d.localized_fix(est.pose, odom, t_s)


def _spread_of(est: Any) -> tuple[float, float]:
    """(position spread mm, heading spread deg) of an estimate, whatever its field names."""
    for pos_name, head_name, head_is_rad in (
        ("spread_mm", "spread_deg", False),
        ("spread_mm", "spread_rad", True),
        ("position_spread_mm", "heading_spread_rad", True),
        ("position_spread_mm", "heading_spread_deg", False),
    ):
        if hasattr(est, pos_name) and hasattr(est, head_name):
            h = float(getattr(est, head_name))
            return float(getattr(est, pos_name)), math.degrees(h) if head_is_rad else h
    spread = getattr(est, "spread", None)
    if spread is not None:
        with contextlib.suppress(TypeError, ValueError, IndexError):
            return float(spread[0]), math.degrees(float(spread[1]))
    return float("inf"), float("inf")


class PlannerThread(ModuleThread):
    """Plans the current leg whenever the goal queue changes or a replan is asked for."""

    def __init__(self, daemon: Daemon) -> None:
        super().__init__(daemon, "planner", 0.1)
        from mikes.planner import planner_for_map

        self.planner = planner_for_map(daemon.bmap, daemon.config.planner)
        self._version = 0

    def wait_trigger(self) -> None:
        _, self._version = self.d.state.plan.wait_newer(self._version, self.period_s)

    def step(self) -> None:
        plan = self.d.state.plan.get()
        if not plan.queue:
            return
        if plan.planned_version == plan.version and not plan.replan:
            return
        loc = self.d.state.localization.get()
        if not loc.localized:
            return  # plan from a pose we believe in; the driver waits ("localizing")
        pose = self.d.state.pose.get().pose
        goal = plan.queue[0]
        try:
            door = self.d.bmap.door(goal)
            goal_xy = (float(door.goal_mm[0]), float(door.goal_mm[1]))
            extra = self.d.temporary_obstacles()
            path = self.planner.plan((pose.x_mm, pose.y_mm), goal_xy, extra)
        except MikesError as exc:
            log.warning("planner: %s → %s: %s", pose, goal, exc)
            version, text = plan.version, str(exc)
            self.d.state.plan.modify(lambda p: p if p.version != version else _replace(
                p, planned_version=version, replan=False, error=text,
                path_xy=np.zeros((0, 2)), goal_xy=None))
            return
        version = plan.version
        xy = np.array(path.waypoints_mm, dtype=float, copy=True)
        self.d.state.plan.modify(lambda p: p if p.version != version else _replace(
            p, planned_version=version, replan=False, error="", path_xy=xy,
            goal_xy=goal_xy, path_length_mm=float(path.driving_length_mm),
            t_s=time.monotonic()))
        log.info("planner: %s → %s: %.1f m", pose, goal, path.driving_length_mm / 1000.0)


def _replace(obj: Any, **changes: Any) -> Any:
    import dataclasses

    return dataclasses.replace(obj, **changes)


class ControlThread(ModuleThread):
    """Follower + driver + safety: decides the one motor command, on every scan."""

    def __init__(self, daemon: Daemon) -> None:
        period = daemon.config.safety.check_period_ms / 1000.0
        super().__init__(daemon, "control", period)
        self._scan_count = 0
        self._scan_version = 0
        self.follower = None
        self.driver = None
        self._follow_key: tuple[int, int] | None = None
        self._lost_since: float | None = None
        self._last_stop_t = -1e9
        self._moving = False
        self.latencies_ms: deque[float] = deque(maxlen=20000)
        self._speed_samples: deque[tuple[float, float, float]] = deque(maxlen=100)

    def setup(self) -> None:
        from mikes.driver import Driver

        cfg = self.d.config
        self.driver = _construct(Driver, cfg.driver, cfg.robot)

    def wait_trigger(self) -> None:
        _, self._scan_version = self.d.state.scan.wait_newer(self._scan_version, self.period_s)

    # -- the decision ---------------------------------------------------------------------------
    def step(self) -> None:
        d = self.d
        now = time.monotonic()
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
        drv = d.state.driver.get()
        teleop = d.state.teleop.get()
        if reason is not None:
            self._halt(now, "stopped", reason)
            return
        if teleop.active:
            if new_scan:
                cmd = self._teleop_command(teleop, scan)
                self._drive(now, cmd, scan, "teleop", "" if cmd is not None else
                            "obstacle ahead: keyboard forward refused")
            return
        if not drv.autopilot:
            self._halt(now, "idle", "autopilot off")
            return
        plan = d.state.plan.get()
        if not plan.queue:
            if drv.mode in ("stopped", "shutdown") and drv.reason.startswith("STOP"):
                self._halt(now, "stopped", drv.reason)
            elif drv.mode == "arrived":
                self._halt(now, "arrived", drv.reason)
            else:
                self._halt(now, "idle", "no goal")
            return
        loc = d.state.localization.get()
        if loc.localized:
            self._lost_since = None
        elif self._moving or self._lost_since is not None:
            if self._lost_since is None:
                self._lost_since = now
            if not self._moving or now - self._lost_since > d.config.safety.lost_max_s:
                self._halt(now, "stopped", "localization lost")
                return
            # a loss shorter than lost_max_s while driving: carry on by odometry
        else:
            self._halt(now, "localizing", "waiting for localization")
            return
        if plan.error:
            self._halt(now, "failed", f"no path to {plan.queue[0]}: {plan.error}")
            return
        if plan.planned_version != plan.version or len(plan.path_xy) == 0:
            self._halt(now, "localizing" if not loc.localized else "planning",
                       "planning the path")
            return
        if not new_scan:
            return
        pose = d.state.pose.get().pose
        key = (plan.version, id(plan.path_xy))
        if key != self._follow_key:
            self._new_follower(plan)
            self._follow_key = key
        out = self.follower.step(pose, now)
        state = str(getattr(out, "state", ""))
        remaining = remaining_along(plan.path_xy, pose.x_mm, pose.y_mm)
        goal_xy = plan.goal_xy or tuple(plan.path_xy[-1])
        to_goal = math.hypot(goal_xy[0] - pose.x_mm, goal_xy[1] - pose.y_mm)
        eta = remaining / self._speed_mm_s(now, pose)
        d.state.driver.update(distance_to_goal_mm=to_goal, remaining_mm=remaining, eta_s=eta,
                              follower_state=state)
        if _is_state(state, "arrived"):
            d.goal_reached(plan.queue[0])
            self._halt(now, "arrived", f"arrived at {plan.queue[0]}", force=True)
            return
        if _is_state(state, "replan"):
            d.state.plan.update(replan=True)
        if _is_state(state, "failed") or _is_state(state, "gave_up") or \
                _is_state(state, "give_up"):
            d.goal_failed(plan.queue[0], "no progress")
            self._halt(now, "failed", f"gave up on {plan.queue[0]}: no progress", force=True)
            return
        heading = getattr(out, "desired_heading_rad", None)
        if heading is None:
            self._halt(now, "planning", "follower has no heading")
            return
        cmd = self._driver_command(heading, scan, to_goal, pose)
        self._drive(now, cmd, scan, "driving", "")

    # -- pieces -------------------------------------------------------------------------------
    def _new_follower(self, plan) -> None:
        from mikes.follower import Follower

        self.follower = _construct(Follower, plan.path_xy, self.d.config.follower)

    def _driver_command(self, heading: float, scan: Scan, to_goal_mm: float, pose: Pose):
        kwargs: dict[str, Any] = {}
        import inspect

        sig = inspect.signature(self.driver.step)
        if "pose" in sig.parameters:
            kwargs["pose"] = pose
        if "distance_to_goal_mm" in sig.parameters:
            kwargs["distance_to_goal_mm"] = to_goal_mm
        if "heading_rad" in sig.parameters:
            kwargs["heading_rad"] = pose.heading_rad
        out = self.driver.step(heading, scan, **kwargs)
        return getattr(out, "command", out)

    def _teleop_command(self, wish: TeleopWish, scan: Scan | None) -> BaseCommand | None:
        """The keyboard's wish, unless it drives forward into something inside stop distance."""
        forward = wish.left_dps + wish.right_dps > 0
        if forward and scan is not None and _obstacle_ahead(
                scan, self.d.config.driver.stop_distance_mm, self.d.config.robot):
            return None
        return Velocity(int(wish.left_dps), int(wish.right_dps))

    def _drive(self, now: float, cmd: BaseCommand | None, scan: Scan, mode: str,
               reason: str) -> None:
        if cmd is None or isinstance(cmd, Stop):
            self._halt(now, mode, reason or "driver stopped")
            return
        if self.d.motors.send(cmd):
            self.latencies_ms.append((time.monotonic() - scan.t_s) * 1000.0)
        self._moving = _moves(cmd)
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


def _is_state(state: str, name: str) -> bool:
    return state.lower().rsplit(".", 1)[-1] == name


def _moves(cmd: BaseCommand) -> bool:
    for name in ("left", "right", "left_dps", "right_dps"):
        if getattr(cmd, name, 0):
            return True
    return not isinstance(cmd, Stop)


def _obstacle_ahead(scan: Scan, stop_mm: float, robot) -> bool:
    """Any valid return in the front ±30° closer than ``stop_mm``."""
    a = np.asarray(scan.angles_deg, dtype=float)
    r = np.asarray(scan.ranges_mm, dtype=float)
    valid = np.asarray(scan.valid, dtype=bool) if len(scan.valid) == len(a) else r > 0
    front = (a <= 30.0) | (a >= 330.0)
    return bool(np.any(valid & front & (r > 0) & (r < stop_mm)))


def _construct(cls: type, *args: Any) -> Any:
    """Build a core object from the params it declares (tolerant of optional extras)."""
    import inspect

    try:
        sig = inspect.signature(cls)
        n = len([p for p in sig.parameters.values()
                 if p.default is inspect.Parameter.empty
                 and p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)])
    except (TypeError, ValueError):
        n = len(args)
    return cls(*args[: max(n, 1)])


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
        self.sim = None
        self.base_link = None
        self.lidar_link = None
        self.motors: Motors | None = None
        self.threads: list[ModuleThread] = []
        self.web = None
        self.teleop_thread = None
        self.obstacles = None
        self._shutdown_done = False
        self._shutdown_lock = threading.Lock()

    # -- start ----------------------------------------------------------------------------------
    def start(self) -> None:
        """Links (and the simulator), module threads, views."""
        from mikes.io.base_link import BaseLink
        from mikes.io.lidar_link import LidarLink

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
            print(f"mikes: web page at {self.web.url}", flush=True)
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
        import dataclasses

        from mikes.sim.emulators import start_simulation

        self.sim = start_simulation(self.bmap, self.config, self.start_pose)
        base = dataclasses.replace(self.config.base, device=self.sim.base_path)
        lidar = dataclasses.replace(self.config.lidar, device=self.sim.lidar_path)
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
        if self.obstacles is not None:
            pass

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
                    self.state.true_pose.set(self.sim.true_pose)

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

        with self._anchor_lock:
            self._anchor_map, self._anchor_odom = pose, odom
            self._anchor_src, self._fix_t = "mcl", time.monotonic()
            now_pose = OdometryDelta.between(odom, self._odom_pose).apply(pose)
        self.state.pose.set(type(self.state.pose.get())(now_pose, "mcl", time.monotonic()))

    def temporary_obstacles(self) -> np.ndarray | None:
        return None

    # -- goals ------------------------------------------------------------------------------------
    def goal_reached(self, door: str) -> None:
        log.info("arrived at %s", door)

        def pop(p):
            if not p.queue or p.queue[0] != door:
                return p
            return _replace(p, queue=p.queue[1:], arrived=p.arrived + (door,),
                            version=p.version + 1, path_xy=np.zeros((0, 2)), goal_xy=None)

        self.state.plan.modify(pop)

    def goal_failed(self, door: str, why: str) -> None:
        log.warning("gave up on %s: %s", door, why)
        self.state.errors.add(time.monotonic(), f"gave up on {door}: {why}")
        self.state.set_goals([], time.monotonic())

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
            t.join(max(0.0, min(0.3, deadline - time.monotonic())))
        if self.base_link is not None:
            self.base_link.close(timeout_s=max(0.05, min(0.3, deadline - time.monotonic())))
        if self.sim is not None:
            with contextlib.suppress(Exception):
                self.sim.close()
        log.info("daemon stopped (%s)", self.state.exit_reason or "shutdown")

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
        if self.motors is not None:
            self.motors.stop()
        self.state.teleop.set(TeleopWish(0, 0, False, time.monotonic()))
        self.state.set_goals([], time.monotonic())
        self.state.driver.update(mode="stopped", reason="STOP pressed")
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
    sim = bool(getattr(args, "sim", False) or config.sim)
    teleop = bool(getattr(args, "teleop", False) or config.teleop)
    daemon = Daemon(config, sim=sim, teleop=teleop)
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
    log.info("exit status %d", daemon.state.exit_code)
    return daemon.state.exit_code
