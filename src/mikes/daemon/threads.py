"""The daemon's module threads (odometry, localizer, planner, pictures) and their common loop.

Each is a :class:`ModuleThread`: ``step()`` in a loop, woken by new data or a period. A module
thread that raises logs its traceback, stops the motors and ends the daemon with status 1.

Fault injection (tests, drills): the environment variable ``MIKES_FAULT=THREAD[:WHEN]`` makes
the module thread named THREAD (``odometry``, ``mcl``, ``planner``, ``control``, ``render``)
raise ``RuntimeError``: WHEN is seconds after the thread started (default 1), or ``@PATH`` to
raise once the file PATH exists.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import threading
import time
from collections import deque
from typing import TYPE_CHECKING, Any

import numpy as np

from mikes.geometry import Pose
from mikes.mcl import Mcl
from mikes.navigation.follower import FollowState
from mikes.navigation.navigator import drivable
from mikes.navigation.planner import PlanError
from mikes.odometry import Odometry, OdometryDelta
from mikes.state import Localization

if TYPE_CHECKING:
    from mikes.daemon.core import Daemon

log = logging.getLogger(__name__)

FAULT_ENV = "MIKES_FAULT"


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
            self.d.fusion.odometry_moved(self.odometry.pose)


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
        d = self.d
        rng = np.random.default_rng(d.config.seed)
        self.mcl = Mcl(d.bmap, d.config.mcl, d.config.robot, rng,
                       getattr(d, "mcl_field", None))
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
        odom = self.d.fusion.odometry_pose()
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
        # Standing at the goal confirming the place, the check wants the freshest estimate.
        confirming = self.d.nav.state is FollowState.CONFIRMING
        force = ((not loc.localized or confirming)
                 and scan.t_s - self._forced_t >= self.FORCED_UPDATE_S)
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
            localized=bool(est.localized), drivable=drivable(est, self.d.config.mcl),
            particles=np.array(particles, copy=True),
            weights=np.array(weights, copy=True), updates=old.updates + (odom is not None),
            n_particles=int(est.n_particles),
            update_ms=ms, t_s=t_s, estimate=est,
        )
        self.d.state.localization.set(loc)
        if loc.steerable and odom is not None:
            self.d.fusion.localized_fix(est.pose, odom, t_s)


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
        if not d.state.localization.get().steerable and (d.fusion.ever_localized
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
    return dataclasses.replace(obj, **changes)


class RenderThread(ModuleThread):
    """The live pictures every ``render.period_s``."""

    def __init__(self, daemon: Daemon) -> None:
        super().__init__(daemon, "render", daemon.config.render.period_s)

    def setup(self) -> None:
        from mikes.render.scene import SceneRenderer

        self.renderer = SceneRenderer(self.d.bmap, self.d.config)
        self.step()

    def step(self) -> None:
        self.renderer.render(self.d.backend.snapshot_for_render())

