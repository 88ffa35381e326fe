"""The daemon's front ends: the web server's backend (status JSON, goals, STOP, teleop), the
keyboard's actions, and the snapshot the pictures are drawn from."""

from __future__ import annotations

import logging
import math
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from mikes.daemon.control import STOP_PRESSED
from mikes.geometry import Pose
from mikes.state import TeleopWish
from mikes.teleop import TeleopAction

if TYPE_CHECKING:
    from mikes.daemon.core import Daemon

log = logging.getLogger(__name__)


class Backend:
    """What the web server (:class:`mikes.web.server.WebBackend`), the keyboard and the
    renderer need from the daemon."""

    def __init__(self, daemon: Daemon) -> None:
        self.d = daemon
        self.state = daemon.state
        self.config = daemon.config
        self.bmap = daemon.bmap

    @property
    def motors(self):
        return self.d.motors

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
        with self.d.nav_lock:  # no command of the old goals is sent after this @S
            self.state.teleop.set(TeleopWish(0, 0, False, time.monotonic()))
            self.state.set_goals([], time.monotonic(), ended=STOP_PRESSED)
            if self.motors is not None:
                self.motors.stop()
            self.state.driver.update(mode="stopped", reason=STOP_PRESSED)
        log.warning("STOP from the web page")

    def teleop(self, command: str | None, autopilot: bool | None) -> bool:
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

