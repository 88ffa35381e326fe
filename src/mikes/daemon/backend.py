"""The daemon's front ends: the web server's backend (status JSON, goals, STOP, teleop), the
keyboard's actions, and the snapshot the pictures are drawn from."""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import math
import time
from typing import TYPE_CHECKING, Any

from mikes.geometry import Pose
from mikes.paths import pictures_dir
from mikes.state import Mode, RouteEnd, TeleopWish
from mikes.teleop import TeleopAction

if TYPE_CHECKING:
    from mikes.daemon.core import Daemon

log = logging.getLogger(__name__)

STOP_PRESSED = "STOP pressed"
STOP_CONFIRM_S = 0.1  # the STOP answer waits at most this long for its @S to be on the wire
#: the page's status and map requests wait at most this long for a pending localizer update
WEB_GIVE_WAY_S = 0.05


class Backend:
    """What the web server (:class:`mikes.web.server.WebBackend`), the keyboard and the
    renderer need from the daemon."""

    def __init__(self, daemon: Daemon) -> None:
        self.d = daemon
        self.state = daemon.state
        self.config = daemon.config
        self.bmap = daemon.bmap

    def _hold_motors(self):
        """``@S`` first, and no motion command until the block ends (before start: nothing)."""
        motors = self.d.motors
        return motors.hold() if motors is not None else contextlib.nullcontext()

    # -- keyboard ---------------------------------------------------------------------------------
    def on_teleop(self, action: TeleopAction, hold_s: float | None = None) -> None:
        """A keyboard action (or the web's teleop); a stop sends ``@S`` before anything else.
        A drive lasts ``hold_s`` unless repeated (None: latched, the console keyboard's way)."""
        if action.kind == "stop":
            with self._hold_motors():
                self.state.teleop.set(TeleopWish(0, 0, False, time.monotonic()))
        elif action.kind == "autopilot":
            with self._hold_motors():
                self.state.teleop.set(TeleopWish(0, 0, False, time.monotonic()))
                drv = self.state.driver.modify(
                    lambda old: dataclasses.replace(old, autopilot=not old.autopilot))
            log.info("autopilot %s", "on" if drv.autopilot else "off")
        elif action.kind == "drive":
            self.state.driver.update(autopilot=False)
            self.state.teleop.set(TeleopWish.held(action.left_dps, action.right_dps,
                                                  time.monotonic(), hold_s))
        elif action.kind == "quit":
            if self.d.motors is not None:
                self.d.motors.shutdown()
            self.state.request_exit(0, "quit key")
        self.d.wake_control()

    # -- web backend ------------------------------------------------------------------------------
    def status(self) -> dict[str, Any]:
        st = self.state
        drv, plan, loc = st.driver.get(), st.plan.get(), st.localization.get()
        pose = st.pose.get()
        links = st.links.get()
        now = time.monotonic()

        starting = drv.mode == Mode.STARTING
        # figures of the route being driven only: none while the new one is being planned
        planned = bool(plan.queue) and plan.planned_version == plan.version and not plan.error

        def link_text(up: bool, last: float, max_ms: float) -> str:
            if not up:
                return "starting" if starting and not last else "down"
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
            "distance_to_goal_mm": _finite(drv.distance_to_goal_mm) if planned else None,
            "remaining_mm": _finite(drv.remaining_mm) if planned else None,
            "eta_s": _finite(drv.eta_s) if planned else None,
            "plan_error": plan.error,
            "last_command": drv.last_command,
            "links": {
                "base": link_text(links.base_connected, st.base.get().last_s,
                                  self.config.safety.base_max_age_ms),
                "lidar": link_text(links.lidar_connected, links.lidar_last_s,
                                   self.config.safety.scan_max_age_ms),
            },
            "link_errors": {"base": links.base_detail, "lidar": links.lidar_detail},
            "mcl": {"updates": loc.updates, "update_ms": round(loc.update_ms, 1),
                    "particles": int(loc.n_particles)},
            "odometry_calibration": (loc.odometry_calibration.as_dict()
                                     if loc.odometry_calibration is not None else None),
            "errors": [m for _, m in st.errors.items()][-5:],
            "uptime_s": round(now - self.d.started_s, 1),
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

    def give_way(self) -> None:
        """Before the web page's periodic reads: wait while the localizer has a scan to finish
        (at most WEB_GIVE_WAY_S), so that answering does not hold the interpreter lock against
        an update (:meth:`mikes.daemon.threads.MclThread.wait_idle`)."""
        mcl = getattr(self.d, "mcl_thread", None)
        if mcl is not None and mcl.is_alive() and not self.d.stopping.is_set():
            mcl.wait_idle(WEB_GIVE_WAY_S)

    def map_png(self) -> bytes | None:
        render = self.d.render
        if render is not None:
            render.fresh_map()  # the picture is drawn when the page asks for it
            if render.map_png is not None:
                return render.map_png  # (bytes: immutable, safe to hand to the web thread)
        path = pictures_dir(self.config.render.output_dir) / "map.png"
        try:
            return path.read_bytes()
        except OSError:
            return None

    def set_goals(self, doors: list[str], append: bool = False) -> list[str]:
        """Replace the goal queue with ``doors`` (or append them to it); a stop equal to the
        one before it is dropped. Returns the new queue."""
        names = [self.bmap.door(name).name for name in doors]  # raises UnknownDoor
        with self.d.nav_lock:  # the queue read and replaced at once (the planner takes it too)
            queue = list(self.state.plan.get().queue) if append else []
            for name in names:
                if not queue or queue[-1] != name:
                    queue.append(name)
            self.state.set_goals(queue, time.monotonic())
            self.state.teleop.set(TeleopWish(0, 0, False, time.monotonic()))
            self.state.driver.update(autopilot=True, mode=Mode.PLANNING, reason="new goal",
                                     distance_to_goal_mm=None, remaining_mm=None, eta_s=None)
        self.d.wake_control()
        log.info("goals%s: %s", " (appended)" if append else "", " → ".join(queue))
        return queue

    def stop(self) -> None:
        """The STOP button: ``@S`` before any other lock (the navigator's may be held by a
        replan), then the goals cleared; no command computed for them is sent after the ``@S``
        (the gate is held until they are gone). The answer waits, holding nothing and at most
        ``STOP_CONFIRM_S``, until the writer has put the ``@S`` on the wire."""
        motors = self.d.motors
        mark = motors.stops_written if motors is not None else 0
        with self._hold_motors():
            now = time.monotonic()
            self.state.teleop.set(TeleopWish(0, 0, False, now))
            self.state.set_goals([], now, ended=RouteEnd.STOPPED, reason=STOP_PRESSED)
            self.state.driver.update(mode=Mode.STOPPED, reason=STOP_PRESSED, last_command="Stop")
        self.d.wake_control()
        if motors is not None and not motors.wait_stop_written(mark, STOP_CONFIRM_S):
            log.warning("STOP: @S not on the wire within %.0f ms (the base port is slow)",
                        STOP_CONFIRM_S * 1000)
        log.warning("STOP from the web page")

    def teleop(self, command: str | None, autopilot: bool | None, hold_s: float) -> bool:
        """The web's teleop: a motion lasts ``hold_s`` unless repeated."""
        v, w = self.config.daemon.teleop_speed_dps, self.config.daemon.teleop_turn_dps
        wheel = {"forward": (v, v), "backward": (-v, -v), "right": (w, -w), "left": (-w, w)}
        if autopilot is not None:
            self.state.driver.update(autopilot=autopilot)
        if command == "stop":
            self.on_teleop(TeleopAction("stop"))
        elif command is not None:
            left, right = wheel[command]
            self.on_teleop(TeleopAction("drive", left, right), hold_s)
        self.d.wake_control()
        return self.state.driver.get().autopilot

    # -- pictures ---------------------------------------------------------------------------------
    def snapshot_for_render(self) -> dict[str, Any]:
        st = self.state
        return {
            "pose": st.pose.get(),
            "localization": st.localization.get(),
            "scan": st.scan.get().scan,
            "base": st.base.get().status,
            "plan": (plan := st.plan.get()),
            "later_legs": plan.later_xy,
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

