"""The daemon's wiring: links (and the simulator), module threads and views; start, and an
orderly shutdown whose every step is bounded.

Shutdown order: the motors (``@S``, queued first: the base writer sends it within one write
timeout), the lidar told to stop (in its own thread, at once), then each step waits at most its
bound in :data:`SHUTDOWN_STEPS_S`; they add up to :data:`SHUTDOWN_BUDGET_S`, inside the 2 s the
process promises (the lifecycle's watchdog ends it otherwise, :mod:`mikes.daemon.lifecycle`).
"""

from __future__ import annotations

import logging
import sys
import threading
import time
import traceback
from collections.abc import Callable
from pathlib import Path

from mikes.daemon.backend import Backend
from mikes.daemon.control import ControlThread
from mikes.daemon.motors import Motors
from mikes.daemon.pose import PoseFusion
from mikes.daemon.render_thread import RenderThread
from mikes.daemon.threads import (
    LinkHealthThread,
    MclThread,
    ModuleThread,
    OdometryModule,
    PlannerThread,
)
from mikes.errors import MikesError
from mikes.geometry import Pose
from mikes.io.base_link import BaseLink
from mikes.io.lidar_link import LidarLink
from mikes.io.serial_port import device_problem
from mikes.mapmodel import load_map
from mikes.mcl.lookalike import BuildStoppedError, LookalikeTable
from mikes.mcl.sensor import refined_distance_field
from mikes.memory import tune_allocator
from mikes.navigation.arrival import ArrivalChecker
from mikes.navigation.navigator import Navigator
from mikes.params import Config
from mikes.records import Scan
from mikes.sim.emulators import start_sim
from mikes.state import BaseState, DriverState, LatestScan, Mode, RouteEnd, SharedState
from mikes.teleop import TeleopThread
from mikes.web.server import WebServerThread
from mikes.webtoken import is_loopback

log = logging.getLogger(__name__)

#: How long each shutdown step may wait (s), in order. ``lidar``: STOP, 200 ms, PWM 0 and a
#: drain, each write bounded by ``lidar.write_timeout_ms``; ``base``: what is queued (``@S``
#: first), then the reader; ``threads``: the module threads together.
SHUTDOWN_STEPS_S: dict[str, float] = {
    "teleop": 0.1,
    "lidar": 0.7,  # 0.35 s of it by design (STOP, the protocol's 200 ms, PWM 0, drain)
    "web": 0.15,  # the serve loop polls every 50 ms
    "threads": 0.25,
    "base": 0.15,
    "sim": 0.15,
}
SHUTDOWN_BUDGET_S = sum(SHUTDOWN_STEPS_S.values())  # 1.5 s
#: a module thread that overran its step is waited for until this long after the shutdown
#: began (inside the watchdog's 1.75 s): the interpreter's exit is safe only without them
STRAGGLERS_UNTIL_S = 1.6
#: steps a second signal does not cut short: they tell the devices to stop
DEVICE_STEPS = ("lidar", "base")


class Daemon:
    """Everything the daemon runs: links, module threads, views; :meth:`start`, :meth:`wait`,
    :meth:`shutdown`."""

    def __init__(self, config: Config, *, sim: bool = False, teleop: bool = False,
                 teleop_fd: int = 0, web_port: int | None = None) -> None:
        # before the map, the planner and the threads: see mikes.memory
        tune_allocator()
        self.config = config
        self.sim_enabled = sim
        self.teleop_enabled = teleop
        self.teleop_fd = teleop_fd
        self.web_port = web_port
        self.started_s = time.monotonic()
        sp = config.start_pose
        self.start_pose = Pose.from_deg(sp.x_mm, sp.y_mm, sp.heading_deg)
        self.state = SharedState(self.start_pose, config.daemon.trajectory_points)
        self.state.driver.set(DriverState(mode=Mode.STARTING, reason="bringing up the links",
                                          autopilot=not teleop))
        self.stopping = threading.Event()
        self.bmap = load_map(config.map.path, config.map, config.robot)
        self.fusion = PoseFusion(self.state, self.start_pose)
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
        #: the start's build of the look-alike table (:meth:`_start_lookalike_table`), and
        #: its (wall s, CPU s, bytes kept) once done
        self.lookalike_thread: threading.Thread | None = None
        self.lookalike_built: tuple[float, float, int] | None = None
        # One refined distance field for the localizer and the arrival check.
        self.mcl_field = refined_distance_field(self.bmap)
        self.nav = Navigator(self.bmap, config.planner, config.follower, config.driver,
                             config.obstacles, config.robot, config.safety,
                             arrival=ArrivalChecker(self.bmap, config.follower, config.mcl,
                                                    config.robot, self.mcl_field))
        self.nav_lock = threading.Lock()
        self._shutdown_done = False
        self._shutdown_lock = threading.Lock()
        self._links_changed = threading.Event()
        self.control_thread: ControlThread | None = None
        self.render: RenderThread | None = None
        self.backend = Backend(self)
        #: asked before every motion write (the lifecycle: "a stop signal has arrived")
        self.motion_veto: Callable[[], bool] | None = None

    # -- start ----------------------------------------------------------------------------------
    def start(self) -> None:
        """Links (and the simulator), module threads, views."""
        cfg = self.config
        if cfg.web.enabled:  # bind first: a port in use stops the start before anything runs
            self.web = WebServerThread(cfg.web, self.backend, port=self.web_port)
        base_params, lidar_params = cfg.base, cfg.lidar
        if self.sim_enabled:
            base_params, lidar_params = self._start_sim()
        else:
            self._check_devices()
        self._start_lookalike_table()  # (once the start can no longer fail on a port or device)
        # integrated in the base link's thread, as each status line is read (no wake-up of
        # its own); ``odometry_thread`` is the name the localizer reads it by
        self.odometry = self.odometry_thread = OdometryModule(self)
        self.control_thread = ControlThread(self)
        self.base_link = BaseLink(base_params, on_status=self._on_status,
                                  on_discontinuity=self.odometry.note_discontinuity,
                                  on_written=self.control_thread.note_written,
                                  motion_veto=self.motion_veto)
        self.motors = Motors(self.base_link)
        self.lidar_link = LidarLink(lidar_params, on_scan=self._on_scan)
        self.base_link.on_change = self._links_changed.set
        self.lidar_link.on_change = self._links_changed.set
        self.base_link.start()
        self.lidar_link.start()
        self.mcl_thread = MclThread(self)
        self.threads = [LinkHealthThread(self), self.mcl_thread, PlannerThread(self),
                        self.control_thread]
        if cfg.show_gui:
            self.render = RenderThread(self)
            self.threads.append(self.render)
        for t in self.threads:
            t.start()
        if self.web is not None:
            self.web.start()
            log.info("web page at %s", self.web.url)
            # the link carries the token so the page can send goals, only on this machine and
            # only to a terminal: under systemd the output is the journal, a log
            with_token = is_loopback(cfg.web.host) and sys.stdout.isatty()
            link = f"{self.web.url}#token={cfg.web.token}" if with_token else self.web.url
            print(f"mikes: web page at {link}", flush=True)
        if cfg.show_gui:
            print(f"mikes: pictures in {Path(cfg.render.output_dir).absolute()}/ "
                  "(map.png, lidar.png, compass.png)", flush=True)
        if self.teleop_enabled:
            self.teleop_thread = TeleopThread(self.teleop_fd, cfg.daemon,
                                              self.backend.on_teleop, self.backend.status)
            self.teleop_thread.start()

    def _start_lookalike_table(self) -> None:
        """The map's look-alike table (mcl/lookalike.py), built at start in a thread of its
        own while the links come up and the robot finds its place: the localizer needs it at
        its first commitment after a kidnapping, and building it there stalled the localizer
        (1–2.5 s here, several times that on a Pi). Kept with the map; a localizer that asks
        before it is ready waits for it (:meth:`LookalikeTable.of`)."""
        mcl = self.config.mcl
        if mcl.lookalike_test == "off" or mcl.sensor_model == "beam":
            return

        def build() -> None:
            t0, cpu0 = time.monotonic(), time.thread_time()
            try:  # (a shutdown stops it between blocks: see _join_threads)
                table = LookalikeTable.of(self.bmap, mcl.range_max_mm, self.stopping)
            except BuildStoppedError:
                return
            self.lookalike_built = (time.monotonic() - t0, time.thread_time() - cpu0,
                                    table.nbytes)
            log.info("look-alike table: %d positions, %.2f MB, built in %.2f s (%.2f s CPU)",
                     len(table.positions), table.nbytes / 1e6, *self.lookalike_built[:2])

        self.lookalike_thread = threading.Thread(target=build, name="lookalike-table",
                                                 daemon=True)
        self.lookalike_thread.start()

    def _check_devices(self) -> None:
        """A serial device that is missing or may not be opened: one line that names it and
        suggests --sim (exit 2), unless ``daemon.wait_for_devices`` (the service) says wait."""
        for key, device in (("base.device", self.config.base.device),
                            ("lidar.device", self.config.lidar.device)):
            problem = device_problem(device)
            if problem is None:
                continue
            if self.config.daemon.wait_for_devices:
                log.info("%s %s: %s; waiting for it (daemon.wait_for_devices)", key, device,
                         problem)
                continue
            raise MikesError(f"{key} {device}: {problem}; to run without the robot: "
                             "mikes --sim")

    def _start_sim(self):
        """The simulated world behind emulators on ptys; link params pointed at them."""
        self.sim = start_sim(self.config, pose=self.start_pose, bmap=self.bmap)
        base, lidar = self.sim.link_params(self.config)
        log.info("simulator: base on %s, lidar on %s", self.sim.base_path, self.sim.lidar_path)
        return base, lidar

    # -- link callbacks (called from the link threads: keep short) ------------------------------
    def _on_status(self, status) -> None:
        self.state.base.modify(lambda b: BaseState(status=status, count=b.count + 1))
        if not self.state.links.get().base_connected:  # (the link watcher keeps it after)
            self.state.links.update(base_connected=True)
        self.odometry.push(status)

    def _on_scan(self, scan: Scan) -> None:
        self.state.scan.modify(lambda s: LatestScan(scan=scan, count=s.count + 1))
        self.state.links.update(lidar_connected=True, lidar_last_s=scan.t_s)
        if self.control_thread is not None:
            self.control_thread.wake_for_scan()

    def wake_control(self) -> None:
        """New data or a new wish: the control thread decides now (it sleeps otherwise)."""
        if self.control_thread is not None:
            self.control_thread.wake()

    # -- goals ------------------------------------------------------------------------------------
    def goal_failed(self, door: str, why: str) -> None:
        log.warning("gave up on %s: %s", door, why)
        self.state.errors.add(time.monotonic(), f"gave up on {door}: {why}")
        self.state.set_goals([], time.monotonic(), ended=RouteEnd.FAILED,
                             reason=f"gave up: {why}")

    # -- module failure and exit -----------------------------------------------------------------
    def module_failed(self, name: str, exc: BaseException) -> None:
        """A module thread died: motors stopped, the reason shown, exit status 1."""
        if self.motors is not None:
            self.motors.shutdown()
        text = "".join(traceback.format_exception(exc))
        log.error("thread %s died:\n%s", name, text)
        self.state.driver.update(mode=Mode.STOPPED, reason=f"thread {name} died: {exc}")
        self.state.errors.add(time.monotonic(), f"thread {name} died: {exc}")
        self.state.request_exit(1, f"thread {name} died: {exc}")

    def check_threads(self) -> None:
        """A module thread that ended without being asked to is a dead module."""
        if self.stopping.is_set():
            return
        for t in self.threads:
            if not t.is_alive():
                self.module_failed(t.name, RuntimeError("thread ended unexpectedly"))
                return

    def shutdown(self, hurry: threading.Event | None = None) -> list[str]:
        """Motors first, the lidar told to stop at once, then the rest, each step bounded by
        :data:`SHUTDOWN_STEPS_S` (``hurry`` set: the steps that do not talk to a device wait
        no more). Returns the steps that did not finish in their bound (idempotent)."""
        with self._shutdown_lock:
            if self._shutdown_done:
                return []
            self._shutdown_done = True
        began = time.monotonic()
        if self.motors is not None:
            self.motors.shutdown()
        self.stopping.set()
        self._links_changed.set()
        self.wake_control()
        if self.render is not None:
            self.render.stop_waiting()
        if self.lidar_link is not None:
            self.lidar_link.request_close()  # STOP, 200 ms, PWM 0 start now, in its thread
        self.state.driver.update(mode=Mode.SHUTDOWN, reason=self.state.exit_reason or "shutdown")
        late: list[str] = []

        def step(name: str, run: Callable[[float], bool]) -> None:
            bound = SHUTDOWN_STEPS_S[name]
            if hurry is not None and hurry.is_set() and name not in DEVICE_STEPS:
                bound = 0.0
            t0 = time.monotonic()
            if not run(bound):
                late.append(name)
                busy = [t.name for t in self.threads if t.is_alive()] if name == "threads" else []
                log.warning("shutdown: %s did not finish within %.2f s%s", name, bound,
                            f" ({', '.join(busy)})" if busy else "")
            log.debug("shutdown: %s %.3f s", name, time.monotonic() - t0)

        if self.teleop_thread is not None:
            step("teleop", self._stop_teleop)
        if self.lidar_link is not None:
            step("lidar", self._close_lidar)
        if self.web is not None:
            step("web", self.web.stop)
        step("threads", self._join_threads)
        if self.base_link is not None:
            step("base", self.base_link.close)
        if self.sim is not None:
            step("sim", self.sim.close)
        if "threads" in late:  # the stragglers get what is left of the budget
            left = STRAGGLERS_UNTIL_S - (time.monotonic() - began)
            if not self._join_threads(max(0.0, left)):
                log.warning("shutdown: threads still running: %s", ", ".join(
                    t.name for t in self.threads if t.is_alive()))
        log.info("daemon stopped (%s)", self.state.exit_reason or "shutdown")
        return late

    def _stop_teleop(self, timeout_s: float) -> bool:
        self.teleop_thread.stop()  # also puts the terminal back
        self.teleop_thread.join(timeout_s)
        return not self.teleop_thread.is_alive()

    def _close_lidar(self, timeout_s: float) -> bool:
        """Wait for the lidar's orderly stop; a lidar that could not be told to stop is named
        in a WARNING and makes the exit status 1."""
        link = self.lidar_link
        ended = link.close(timeout_s)
        report = link.stop_report
        skipped = ""
        if not ended and link.connected:
            skipped = (f"STOP and PWM 0 not confirmed: the lidar thread did not finish within "
                       f"{timeout_s:.2f} s")
        elif report is not None and not report.stopped:
            skipped = "skipped " + ", ".join(report.skipped)
        elif report is not None and report.skipped:
            log.warning("lidar: stopped, but skipped %s", ", ".join(report.skipped))
        if skipped:
            log.warning("lidar: could not be told to stop (%s); its motor may still spin",
                        skipped)
            self.state.request_exit(1, "lidar not told to stop")
        return ended

    def _join_threads(self, timeout_s: float) -> bool:
        # (the look-alike table's build too: a thread inside numpy when the interpreter
        # exits can crash it)
        threads = [*self.threads, *(t for t in (self.lookalike_thread,) if t is not None)]
        deadline = time.monotonic() + timeout_s
        for t in threads:
            t.join(max(0.0, deadline - time.monotonic()))
        return not any(t.is_alive() for t in threads)

    @staticmethod
    def lingering_threads() -> list[str]:
        """Names of the threads still running besides the main one."""
        main = threading.main_thread()
        return [t.name for t in threading.enumerate() if t is not main and t.is_alive()]
