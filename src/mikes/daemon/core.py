"""The daemon's wiring: links (and the simulator), module threads and views; start, wait and
an orderly, bounded shutdown."""

from __future__ import annotations

import contextlib
import logging
import sys
import threading
import time
import traceback
from pathlib import Path

from mikes.daemon.backend import Backend
from mikes.daemon.control import ControlThread
from mikes.daemon.motors import Motors
from mikes.daemon.pose import PoseFusion
from mikes.daemon.threads import (
    MclThread,
    ModuleThread,
    OdometryThread,
    PlannerThread,
    RenderThread,
)
from mikes.geometry import Pose
from mikes.io.base_link import BaseLink
from mikes.io.lidar_link import LidarLink
from mikes.mapmodel import load_map
from mikes.mcl.sensor import refined_distance_field
from mikes.navigation.arrival import ArrivalChecker
from mikes.navigation.navigator import Navigator
from mikes.params import Config
from mikes.records import Scan
from mikes.sim.emulators import start_sim
from mikes.state import DriverState, SharedState
from mikes.teleop import TeleopThread
from mikes.web.server import WebServerThread

log = logging.getLogger(__name__)

GIL_SWITCH_S = 0.001


class Daemon:
    """Everything the daemon runs: links, module threads, views; :meth:`start`, :meth:`wait`,
    :meth:`shutdown`."""

    def __init__(self, config: Config, *, sim: bool = False, teleop: bool = False,
                 teleop_fd: int = 0, web_port: int | None = None) -> None:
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
        # One refined distance field for the localizer and the arrival check.
        self.mcl_field = refined_distance_field(self.bmap)
        self.nav = Navigator(self.bmap, config.planner, config.follower, config.driver,
                             config.obstacles, config.robot, config.safety,
                             arrival=ArrivalChecker(self.bmap, config.follower, config.mcl,
                                                    config.robot, self.mcl_field))
        self.nav_lock = threading.Lock()
        self._shutdown_done = False
        self._shutdown_lock = threading.Lock()
        self.backend = Backend(self)

    # -- start ----------------------------------------------------------------------------------
    def start(self) -> None:
        """Links (and the simulator), module threads, views."""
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
            self.web = WebServerThread(cfg.web, self.backend, port=self.web_port)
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
            self.teleop_thread = TeleopThread(self.teleop_fd, cfg.daemon,
                                              self.backend.on_teleop)
            self.teleop_thread.start()

    def _start_sim(self):
        """The simulated world behind emulators on ptys; link params pointed at them."""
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

