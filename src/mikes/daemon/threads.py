"""The daemon's module threads (localizer, planner, link health) and their common loop (the
pictures' thread is in :mod:`mikes.daemon.render_thread`), and the odometry, which runs in the
base link's thread.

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
from typing import TYPE_CHECKING, Any

import numpy as np

from mikes.daemon.history import History, UpdateTrace
from mikes.geometry import Pose
from mikes.mcl import Mcl
from mikes.mcl.calibration import OdometryCalibration
from mikes.memory import PeriodicTrim, settle_allocator, trim
from mikes.navigation.navigator import drivable
from mikes.navigation.planner import PlanError
from mikes.odometry import Odometry, OdometryDelta
from mikes.state import Localization

if TYPE_CHECKING:
    from mikes.daemon.core import Daemon

log = logging.getLogger(__name__)

FAULT_ENV = "MIKES_FAULT"
#: set (to anything but 0) to record which threads ran during each MCL update (MclThread)
TRACE_ENV = "MIKES_MCL_TRACE"
#: the localizer waits at most this long for the control step of the same scan
AFTER_CONTROL_MAX_S = 0.05
#: the link watcher's period when no link wakes it (the simulation's true pose, the trim)
LINK_WATCH_S = 0.1
#: the link watcher hands the allocator's free pages back this often (mikes.memory)
TRIM_PERIOD_S = 10.0
#: the allocator's start ends at the first fix, or at once when an update weighed more
#: particles than this (a global search: its per-update arrays of several MB would each be
#: mapped and faulted in anew under the start's mmap threshold, mikes.memory)
SETTLE_ABOVE_PARTICLES = 5000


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


def _fault_for(name: str) -> float | str | None:
    """When ``MIKES_FAULT`` makes the module ``name`` raise: seconds after its start or a path
    (None: not this module)."""
    fault = _parse_fault(os.environ.get(FAULT_ENV))
    return fault[1] if fault is not None and fault[0] == name else None


def _fault_due(fault: float | str, started: float) -> bool:
    if isinstance(fault, str):
        return os.path.exists(fault)
    return time.monotonic() - started >= float(fault)


class ModuleThread(threading.Thread):
    """A daemon module: ``step()`` in a loop, triggered by ``wait_trigger()`` (default: every
    ``period_s``). An exception logs its traceback, stops the motors and ends the daemon with
    status 1."""

    def __init__(self, daemon: Daemon, name: str, period_s: float) -> None:
        super().__init__(name=name, daemon=True)
        self.d = daemon
        self.period_s = period_s
        self.steps = 0
        self._fault = _fault_for(name)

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
                if self._fault is not None and _fault_due(self._fault, started):
                    raise RuntimeError(f"fault injected by {FAULT_ENV} in thread {self.name}")
                self.step()
                self.steps += 1
        except Exception as exc:  # noqa: BLE001 - a dead module stops the robot and the daemon
            self.d.module_failed(self.name, exc)


class OdometryModule:
    """Integrates each status line as the base link reads it, in the link's thread, and moves
    the map pose between localizer fixes.

    Not a thread of its own: waking one for every status line (50 a second) cost more than the
    integration itself, and the pose is newer by that wake-up. It fails like a module thread:
    an exception (or ``MIKES_FAULT=odometry``) stops the motors and ends the daemon with
    status 1 (:meth:`Daemon.module_failed`), and no later line is integrated.
    """

    name = "odometry"

    def __init__(self, daemon: Daemon) -> None:
        self.d = daemon
        params = getattr(daemon.config, "odometry", None)
        self.odometry = Odometry(daemon.config.robot, params)
        self._lock = threading.Lock()  # the odometry and its history, read by the MCL thread
        self._discontinuity = False
        self._fault = _fault_for(self.name)
        self._started = time.monotonic()
        self.steps = 0  # status lines integrated
        self.failed = False

    def pose_at(self, t_s: float) -> Pose:
        """The odometry pose at time ``t_s`` (the newest one if no status that late is in)."""
        with self._lock:
            return self.odometry.pose_at(t_s)

    def note_discontinuity(self, _event) -> None:
        """From the base link: the counters jumped; the next status line is a new reference."""
        with self._lock:
            self._discontinuity = True

    def push(self, status) -> None:
        """From the base link's thread: integrate one status line (continuous counters)."""
        if self.failed or self.d.stopping.is_set():
            return
        try:
            if self._fault is not None and _fault_due(self._fault, self._started):
                raise RuntimeError(f"fault injected by {FAULT_ENV} in thread {self.name}")
            with self._lock:
                jump, self._discontinuity = self._discontinuity, False
                delta = self.odometry.update(status, discontinuity=jump)
                pose = self.odometry.pose
            self.steps += 1
            if delta.translation_mm > 0 or delta.turn_rad != 0:
                self.d.fusion.odometry_moved(pose)
        except Exception as exc:  # noqa: BLE001 - a dead module stops the robot and the daemon
            self.failed = True
            self.d.module_failed(self.name, exc)


def trim_due(n_particles: int, most_since_trim: int, localized: bool,
             was_localized: bool) -> bool:
    """Whether the localizer hands freed heap pages back now (:func:`mikes.memory.trim`): its
    particles fell below half the most since the last trim, or it has just found the place
    (the start: the map's tables built, the global phase's searches). Those phases leave
    pages that the tracking updates never take again; between them nothing is trimmed here, so
    the tracking updates' own pages are not faulted in anew (the periodic trim waits for
    growth)."""
    return n_particles < 0.5 * most_since_trim or (localized and not was_localized)


class MclThread(ModuleThread):
    """Localizer: one predict per new scan, an update when the filter takes one (it skips
    scans until the robot moved ``mcl.update_min_travel_mm`` or turned
    ``update_min_turn_deg``); publishes the estimate after each update."""

    MAX_DRAWN_PARTICLES = 3000
    FORCED_UPDATE_S = 0.5

    def __init__(self, daemon: Daemon) -> None:
        super().__init__(daemon, "mcl", 0.1)
        self.mcl = None
        #: learns the odometry's scale from the localizer's pinned fixes (mcl/calibration.py)
        self.calibration = OdometryCalibration(getattr(daemon.config, "odometry", None))
        self._scan_version = 0
        self._seen_count = 0  # the newest scan's count when this thread last woke
        self._odom_at_last: Pose | None = None
        self._forced_t = -1e9
        self._trim_at_n = 0  # most particles since the last trim
        self._was_localized = False  # the last published estimate's
        self._settled = False  # the allocator's start is over (SETTLE_ABOVE_PARTICLES)
        self.update_ms_log = History(20000)  # predict + update, ms (wall clock)
        #: this thread's own CPU time of the same predict + update, ms (the rest is waiting)
        self.update_cpu_ms_log = History(20000)
        #: this thread's CPU time of the resampling after each update's publish (and of the next
        #: motion noise, Mcl.draw_ahead), ms
        self.resample_cpu_ms_log = History(20000)
        #: with ``trace_threads`` set (the bench), per update: wall ms, CPU ms, ms ready but
        #: not running, the CPU ms every other thread used meanwhile by name, the times the
        #: thread was given a core (see UpdateTrace)
        self.trace_threads = os.environ.get(TRACE_ENV, "") not in ("", "0")
        self.update_trace = UpdateTrace(20000)
        #: the scan cell's version this thread last finished with (see scan_pending)
        self._handled_version = 0
        self._idle = threading.Condition()
        #: particles the update weighed, beside ``update_ms_log`` (for the bench)
        self.update_particles_log = History(20000)

    def setup(self) -> None:
        d = self.d
        rng = np.random.default_rng(d.config.seed)
        self.mcl = Mcl(d.bmap, d.config.mcl, d.config.robot, rng,
                       getattr(d, "mcl_field", None))
        self.mcl.defer_resampling = True  # the estimate is published first (see _localize)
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
        control = getattr(self.d, "control_thread", None)
        if control is not None and not control.idle:
            # One wake-up per scan, the control step's: the motor command of a scan comes
            # first (see ControlThread.wait_handled), and the step that acted on a scan this
            # thread has not seen wakes it. Within AFTER_CONTROL_MAX_S either way, as when it
            # woke for the scan itself and then waited for the step.
            control.wait_handled(self._seen_count + 1, AFTER_CONTROL_MAX_S)
            latest, self._scan_version = self.d.state.scan.get_versioned()
            self._seen_count = latest.count
            return
        latest, self._scan_version = self.d.state.scan.wait_newer(self._scan_version,
                                                                  self.period_s)
        self._seen_count = latest.count
        if control is not None and latest.scan is not None:
            # the motor command of this scan first (see ControlThread.wait_handled)
            control.wait_handled(latest.count, AFTER_CONTROL_MAX_S)

    def scan_pending(self) -> bool:
        """A scan is in that this thread has not finished with (its control step, predict and
        update): the lowest-priority work waits meanwhile (:meth:`wait_idle`)."""
        return self.d.state.scan.get_versioned()[1] > self._handled_version

    def wait_idle(self, timeout_s: float) -> bool:
        """Block while :meth:`scan_pending`, at most ``timeout_s`` (or until the daemon stops):
        called by the pictures' thread, so that its Python work never holds the interpreter
        lock against an update. True when nothing is pending."""
        deadline = time.monotonic() + timeout_s
        with self._idle:
            while self.scan_pending() and not self.d.stopping.is_set():
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._idle.wait(left)
        return True

    def wake_waiters(self) -> None:
        """Shutdown: :meth:`wait_idle` callers re-check (and return, the daemon stopping)."""
        with self._idle:
            self._idle.notify_all()

    def step(self) -> None:
        latest, version = self.d.state.scan.get_versioned()
        try:
            self._localize(latest)
        finally:
            with self._idle:
                self._handled_version = max(self._handled_version, version)
                self._idle.notify_all()

    def _localize(self, latest) -> None:
        """Predict (and update, when the filter takes the scan) with the newest scan."""
        scan = latest.scan
        if scan is None or latest.count == getattr(self, "_done_count", -1):
            return
        self._done_count = latest.count
        # The odometry at the scan's own time stamp, not the newest: status lines keep
        # arriving while a scan is read out and waits, and the estimate is for scan.t_s.
        odom = self.d.odometry_thread.pose_at(scan.t_s)
        delta = (OdometryDelta() if self._odom_at_last is None
                 else OdometryDelta.between(self._odom_at_last, odom))
        self._odom_at_last = odom
        base = self.d.state.base.get().status
        compass = float(base.compass_deg) if base is not None else None
        n_before = len(self.mcl.particles)
        others = _thread_cpu_s() if self.trace_threads else None
        queued0, slices0 = _sched_stat() if self.trace_threads else (0.0, 0)
        cpu0 = time.thread_time()
        t0 = time.perf_counter()
        self.mcl.predict(self.calibration.predict(delta))
        # Standing still, the filter skips updates (no new information, and repeated updates
        # of one view deplete the particles); until it is localized, a scan every
        # FORCED_UPDATE_S is used anyway, so a robot at rest still localizes.
        loc = self.d.state.localization.get()
        # Standing at the goal confirming the place, the check wants the freshest estimate.
        confirming = self.d.nav.wants_scans
        force = ((not loc.localized or confirming)
                 and scan.t_s - self._forced_t >= self.FORCED_UPDATE_S)
        updated = self.mcl.update(scan, compass_deg=compass, force=force)
        ms = (time.perf_counter() - t0) * 1000.0
        cpu_ms = (time.thread_time() - cpu0) * 1000.0
        if not updated:
            # the filter only moved its particles by the odometry, which the pose fusion
            # applies anyway: nothing new to publish (no estimate, no copies of the particles)
            self.mcl.draw_ahead()  # the next scan's motion noise, now (Mcl.draw_ahead)
            return
        est = self.mcl.estimate()  # once: the calibration and the published state share it
        self._learn(est)
        self.update_ms_log.append(ms)
        self.update_cpu_ms_log.append(cpu_ms)
        self.update_particles_log.append(n_before)
        if others is not None:
            queued_s, slices = _sched_stat()
            after = _thread_cpu_s()
            self.update_trace.append(ms, cpu_ms, (queued_s - queued0) * 1000.0, {
                name: (cpu - others.get(name, 0.0)) * 1000.0
                for name, cpu in after.items() if name != self.name}, slices - slices0)
        if force:
            self._forced_t = scan.t_s
        self._publish(scan.t_s, ms, odom, est)
        # the resampling for the next update, after the estimate is out (Mcl.defer_resampling),
        # and the next scan's motion noise (Mcl.draw_ahead)
        cpu1 = time.thread_time()
        self.mcl.finish_update()
        self.mcl.draw_ahead()
        self.resample_cpu_ms_log.append((time.thread_time() - cpu1) * 1000.0)

    def _learn(self, est) -> None:
        """Give the calibration the update's estimate; log a stretch used or rejected."""
        cal = self.calibration
        before = (cal.used, cal.rejected)
        cal.update(est, getattr(self.mcl, "gate", None))
        if (cal.used, cal.rejected) != before:
            fig = cal.figure()
            log.info("odometry calibration: %s; scale %.4f ± %.4f, drift %.2f ± %.2f °/m, turn "
                     "scale %.4f ± %.4f (%d stretches, %.0f m)", cal.last_outcome, fig.scale,
                     fig.scale_sigma, fig.drift_deg_per_m, fig.drift_sigma_deg_per_m,
                     fig.turn_scale, fig.turn_scale_sigma, fig.stretches_used, fig.calibrated_m)

    def _publish(self, t_s: float, ms: float, odom: Pose | None = None, est=None) -> None:
        est = self.mcl.estimate() if est is None else est
        spread_mm, spread_deg = _spread_of(est)
        particles = np.asarray(getattr(self.mcl, "particles", np.zeros((0, 3))))
        weights = np.asarray(getattr(self.mcl, "weights", np.zeros(len(particles))))
        if len(particles) > self.MAX_DRAWN_PARTICLES:
            idx = np.linspace(0, len(particles) - 1, self.MAX_DRAWN_PARTICLES).astype(int)
            particles, weights = particles[idx], weights[idx]
        n = int(est.n_particles)
        due = trim_due(n, self._trim_at_n, bool(est.localized), self._was_localized)
        self._was_localized = bool(est.localized)
        if not self._settled and (est.localized or n > SETTLE_ABOVE_PARTICLES):
            settle_allocator()  # the start is over: the steady state's heap (mikes.memory)
            self._settled = True
        if due:
            trim()
            self._trim_at_n = n
        else:
            self._trim_at_n = max(self._trim_at_n, n)
        old = self.d.state.localization.get()
        loc = Localization(
            pose=est.pose, spread_mm=spread_mm, spread_deg=spread_deg,
            localized=bool(est.localized), drivable=drivable(est, self.d.config.mcl),
            particles=np.array(particles, copy=True),
            weights=np.array(weights, copy=True), updates=old.updates + (odom is not None),
            n_particles=int(est.n_particles),
            update_ms=ms, t_s=t_s, estimate=est,
            odometry_calibration=self.calibration.figure(),
        )
        self.d.state.localization.set(loc)
        if loc.steerable and odom is not None:
            self.d.fusion.localized_fix(est.pose, odom, t_s)


def _thread_cpu_s() -> dict[str, float]:
    """CPU seconds of every live thread, by name (the threads' own CPU clocks, ns resolution)."""
    out: dict[str, float] = {}
    for t in threading.enumerate():
        try:
            cpu = time.clock_gettime(time.pthread_getcpuclockid(t.ident))
        except (OSError, TypeError):  # ended meanwhile, or not started
            continue
        out[t.name] = out.get(t.name, 0.0) + cpu
    return out


def _sched_stat() -> tuple[float, int]:
    """(seconds this thread has been runnable but not running, times it was given a core):
    the kernel scheduler's /proc/thread-self/schedstat; zeros where unavailable. A thread
    waiting for the interpreter lock sleeps: not counted in the first, one more in the second
    each time it is woken."""
    try:
        with open("/proc/thread-self/schedstat", "rb") as f:
            fields = f.read().split()
        return int(fields[1]) * 1e-9, int(fields[2])
    except (OSError, IndexError, ValueError):
        return 0.0, 0


def _spread_of(est: Any) -> tuple[float, float]:
    """(position spread mm, heading spread deg) of an estimate."""
    return float(est.spread_mm), float(est.spread_deg)


def later_legs_xy(nav) -> tuple[np.ndarray, ...]:
    """The driving paths of the route's legs after the current one (copies, for the state)."""
    route = nav.route
    if route is None:
        return ()
    return tuple(np.array(leg.waypoints_mm, dtype=float, copy=True).reshape(-1, 2)
                 for leg in route.legs[nav.leg + 1:])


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
        if not d.state.localization.get().steerable:  # localized, or drivable
            return  # plan from a pose we believe in; the control thread says why it waits
        pose = d.state.pose.get().pose
        now = time.monotonic()
        try:
            with d.nav_lock:
                route = d.nav.set_goals(list(plan.queue), pose, now)
                path = np.array(d.nav.current_path, dtype=float, copy=True)
                later = later_legs_xy(d.nav)
        except PlanError as exc:
            text = str(exc)
            log.warning("planner: %s → %s: %s", pose, " → ".join(plan.queue), text)
            d.state.plan.modify(lambda p: p if p.version != version else _replace(
                p, planned_version=version, error=text, path_xy=np.zeros((0, 2)),
                goal_xy=None))
            return
        goal = tuple(float(v) for v in path[-1])
        total_mm = float(sum(leg.driving_length_mm for leg in route.legs))
        # the first figures, before the follower has any: the planned distance at cruising speed
        d.state.driver.update(distance_to_goal_mm=float(route.legs[0].driving_length_mm),
                              remaining_mm=total_mm,
                              eta_s=total_mm / d.config.driver.max_speed_mm_s)
        d.state.plan.modify(lambda p: p if p.version != version else _replace(
            p, planned_version=version, error="", path_xy=path, goal_xy=goal, later_xy=later,
            path_length_mm=float(route.legs[0].driving_length_mm), t_s=now))
        log.info("planner: from %s via %s: %.1f m", pose, " → ".join(plan.queue),
                 sum(leg.driving_length_mm for leg in route.legs) / 1000.0)


def _replace(obj: Any, **changes: Any) -> Any:
    return dataclasses.replace(obj, **changes)


class LinkHealthThread(ModuleThread):
    """Keeps the links' connected flags current and wakes the control thread when they change:
    woken by a link when its port opens or closes or its state changes (a closed port shows at
    once), else every LINK_WATCH_S for the built-in simulation's true pose (without one, every
    TRIM_PERIOD_S). Also hands the allocator's free pages back, checked every TRIM_PERIOD_S,
    once the heap has grown (:class:`mikes.memory.PeriodicTrim`). A failure here is a dead
    module like any other."""

    def __init__(self, daemon: Daemon) -> None:
        # without the built-in simulator there is no true pose to copy: woken by the links,
        # it has nothing to do between them but the trim
        simulated = getattr(daemon, "sim", None) is not None
        super().__init__(daemon, "link-health", LINK_WATCH_S if simulated else TRIM_PERIOD_S)
        self._next_trim = time.monotonic() + TRIM_PERIOD_S
        self.trimmer = PeriodicTrim()

    def wait_trigger(self) -> None:
        changed = self.d._links_changed
        changed.wait(self.period_s)
        changed.clear()

    def step(self) -> None:
        d = self.d
        b, li = d.base_link, d.lidar_link
        base_up = bool(b.connected)
        lidar_up = bool(li.connected) and li.state == "scanning"
        links = d.state.links.get()
        if links.base_connected != base_up or links.lidar_connected != lidar_up:
            d.state.links.update(base_connected=base_up, lidar_connected=lidar_up,
                                 base_detail=b.last_error or "", lidar_detail=li.last_error or "")
            d.wake_control()
        if d.sim is not None and d.sim.robot is not None:
            d.state.true_pose.set(d.sim.robot.true_pose)
        if time.monotonic() >= self._next_trim:
            self.trimmer.step()  # only once the heap grew: a trim costs the next update
            self._next_trim = time.monotonic() + TRIM_PERIOD_S
