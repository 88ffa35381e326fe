"""The daemon's live pictures (the old program's GUI windows), drawn from a state snapshot.

Three PNGs in the pictures folder, each replaced atomically so the web page never reads a
half-written file:

- ``map.png``: the map with walls and doors, the whole route (the current leg and every later
  one, dashed), the driven trajectory over it, the particles and the estimate's spread while
  they can be seen, the robot pose, the true pose (simulation only, a dashed ring that stays
  visible around the estimate), the stops in order and the lidar returns; a title with the
  driver's state and a legend laid out the same in every frame that shows only what was drawn;
- ``lidar.png``: the newest scan seen from the robot (front up, left and right marked, a ring
  every metre out to the lidar's range, returns beyond it on the rim, the occluded rear sector
  shaded), like the old lidar window;
- ``compass.png``: a compass dial with the board's magnetic reading (a needle) and the
  estimated heading turned into a compass reading (a marker on the rim), like the old window.

The static part of the map (walls, doors, labels) is drawn once per map and scale
(:func:`static_layer`) and every frame starts from a copy of it. Pure drawing from a snapshot
dict (see mikes.daemon.backend.Backend.snapshot_for_render): no threads, no clock.
"""

from __future__ import annotations

import math
import threading
import weakref
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cairo
import numpy as np

from mikes.params import Config
from mikes.render import COLOURS, MapView
from mikes.render.png import PngEncoder

LIDAR_PX = 460
COMPASS_PX = 280
TRAJECTORY_COLOUR = (0.55, 0.25, 0.65)
LATER_LEGS_COLOUR = (0.35, 0.70, 0.45)
SPREAD_COLOUR = (0.80, 0.0, 0.0, 0.25)
STOP_COLOUR = (0.80, 0.10, 0.10)
COMPASS_COLOUR = (0.80, 0.0, 0.0)
ESTIMATE_COLOUR = (0.10, 0.30, 0.90)

#: The live entries of the map legend, in their fixed order (after the map's own entries).
PARTICLES = "particles (darker = heavier)"
SPREAD = "estimate spread"
POSE = "robot pose"
TRUE_POSE = "true pose (simulation)"
PLAN = "plan: current leg"
LATER = "plan: later legs"
TRAJECTORY = "driven trajectory"
STOPS = "stops, in order"
RAYS = "lidar returns"

_STATIC: weakref.WeakKeyDictionary[Any, dict[float, MapView]] = weakref.WeakKeyDictionary()
_STATIC_LOCK = threading.Lock()


def _no_pause() -> None:
    """The default :attr:`SceneRenderer.pause`: draw on."""


def static_layer(bmap: Any, scale_px_per_m: float) -> MapView:
    """The map drawn without anything live, once per map and scale (do not draw on it)."""
    with _STATIC_LOCK:
        per_map = _STATIC.setdefault(bmap, {})
        view = per_map.get(scale_px_per_m)
        if view is None:
            view = MapView.for_map(bmap, scale_px_per_m)
            view.draw_map(bmap, grid=False, labels=True)
            view.surface.flush()
            per_map[scale_px_per_m] = view
        return view


def live_title(driver: Any) -> str:
    """``Mikeš — MODE (REASON)``, without saying the mode twice ("arrived at I4")."""
    title = "Mikeš — live"
    if driver is None:
        return title
    mode, reason = driver.mode, driver.reason
    if reason and reason.startswith(mode):
        return f"{title} · {reason}"
    return f"{title} · {mode}" + (f" ({reason})" if reason else "")


class SceneRenderer:
    """Draws the three live pictures of a building map into ``out_dir``."""

    def __init__(self, bmap: Any, config: Config, out_dir: str | Path | None = None) -> None:
        from mikes.paths import output_dir, pictures_dir

        self.bmap = bmap
        self.config = config
        self.out = output_dir(out_dir if out_dir is not None
                              else pictures_dir(config.render.output_dir), "render.output_dir")
        self.scale = config.render.scale_px_per_m
        self.frames = 0
        # map.png is redrawn every second while the page is open: its unchanged bands of rows
        # are not compressed again
        self._map_png = PngEncoder()
        #: called between the steps of a frame (and between the map's bands of rows): the
        #: daemon's pictures thread waits there while the localizer has a scan to work on
        self.pause: Callable[[], object] = _no_pause
        self._map_png.pause = self._pause
        self._frame: MapView | None = None  # the newest map frame, drawn into again
        #: the newest map picture's PNG bytes (None before the first)
        self.map_png: bytes | None = None

    # ------------------------------------------------------------------------------------------
    def render(self, snap: dict[str, Any]) -> list[Path]:
        """Write map.png, lidar.png and compass.png from a snapshot; return their paths."""
        paths = [self.render_map(snap)]
        self.pause()
        lidar = self.lidar_surface(snap)
        self.pause()
        paths.append(_save(lidar, self.out / "lidar.png"))
        self.pause()
        compass = self.compass_surface(snap)
        self.pause()
        paths.append(_save(compass, self.out / "compass.png"))
        self.frames += 1
        return paths

    def render_map(self, snap: dict[str, Any]) -> Path:
        """Write map.png alone; return its path (the bytes are kept in :attr:`map_png`)."""
        from mikes.render.mapview import write_png_bytes

        return _readable(write_png_bytes(self.draw_map_png(snap), self.out / "map.png"))

    def draw_map_png(self, snap: dict[str, Any]) -> bytes:
        """The map picture as PNG bytes, kept in :attr:`map_png` (what the web page shows),
        without writing the file."""
        # drawn into the previous frame's surface: it was encoded, and a new one would be
        # allocated and painted twice (white, then the static layer) for nothing
        view = self._frame = self.map_view(snap, reuse=self._frame)
        self.pause()
        self.map_png = self._map_png.encode(view.surface)
        return self.map_png

    def _pause(self) -> None:
        self.pause()

    def map_view(self, snap: dict[str, Any], reuse: MapView | None = None) -> MapView:
        """The map picture as a :class:`MapView` (not yet saved); ``reuse``: a view of an
        earlier frame, no longer needed, to draw into (see :meth:`MapView.from_background`)."""
        driver = snap.get("driver")
        plan = snap.get("plan")
        loc = snap.get("localization")
        pose_state = snap.get("pose")
        view = MapView.from_background(static_layer(self.bmap, self.scale), reuse)
        sub = []
        if plan is not None and plan.queue:
            sub.append("route " + " → ".join(plan.queue))
        if driver is not None and driver.eta_s is not None and plan is not None and plan.queue:
            sub.append(f"arrival in {driver.eta_s:.0f} s")
        if loc is not None:
            sub.append("localized" if loc.localized else "not localized")
        if pose_state is not None:
            sub.append(f"pose from {pose_state.source}")
        view.draw_title(live_title(driver), " · ".join(sub) or None)
        self.pause()

        radius_px = self.config.robot.radius_mm * view.scale
        drawn: set[str] = set()
        # Particles and spread only while they show beside the robot's circle.
        spread_px = (loc.spread_mm * view.scale if loc is not None and loc.pose is not None
                     and math.isfinite(loc.spread_mm) else math.inf)
        if loc is not None and len(loc.particles) and (not loc.localized
                                                      or spread_px > 1.5 * radius_px):
            view.draw_points(loc.particles[:, :2], loc.weights if len(loc.weights) else None)
            drawn.add(PARTICLES)
            self.pause()
        if loc is not None and loc.pose is not None and radius_px < spread_px < math.inf:
            cx, cy = view.to_px(loc.pose.x_mm, loc.pose.y_mm)
            view.ctx.set_source_rgba(*SPREAD_COLOUR)
            view.ctx.new_path()
            view.ctx.arc(cx, cy, spread_px, 0, 2 * math.pi)
            view.ctx.fill()
            drawn.add(SPREAD)
        # The route under the trajectory: later legs dashed, the current leg wide, the
        # trajectory narrower on top so both stay visible.
        for leg in snap.get("later_legs") or ():
            if len(leg) >= 2:
                view.draw_path(leg, LATER_LEGS_COLOUR, width=3.0, dash_px=9.0)
                drawn.add(LATER)
        if plan is not None and len(plan.path_xy) >= 2:
            view.draw_path(plan.path_xy, COLOURS["path"], width=5.0)
            drawn.add(PLAN)
        traj = snap.get("trajectory")
        if traj is not None and len(traj) >= 2:
            view.draw_path(traj, TRAJECTORY_COLOUR, width=2.0)
            drawn.add(TRAJECTORY)
            self.pause()
        stops = self._stops(plan)
        for i, (name, (gx, gy)) in enumerate(stops):
            cx, cy = view.to_px(gx, gy)
            view.ctx.set_source_rgb(*STOP_COLOUR)
            view.ctx.new_path()
            view.ctx.arc(cx, cy, 6, 0, 2 * math.pi)
            view.ctx.fill()
            view.ctx.set_font_size(max(view.font_px, 11.0))
            view.ctx.move_to(cx + 8, cy - 6)
            view.ctx.show_text(f"{i + 1}. {name}")
        if stops:
            drawn.add(STOPS)
        scan = snap.get("scan")
        if pose_state is not None and scan is not None and len(scan):
            view.draw_rays(pose_state.pose, scan, lidar_offset_mm=self.config.robot.lidar_offset_mm,
                           lines=True)
            drawn.add(RAYS)
            self.pause()
        if pose_state is not None:
            view.ctx.new_path()
            view.draw_pose(pose_state.pose, COLOURS["pose"], self.config.robot.radius_mm)
            drawn.add(POSE)
        true_pose = snap.get("true_pose")
        if true_pose is not None:
            self._true_pose(view, true_pose, radius_px)
            drawn.add(TRUE_POSE)
        entries = [
            (PARTICLES, COLOURS["particles"], "dot"), (SPREAD, SPREAD_COLOUR, "box"),
            (POSE, COLOURS["pose"], "pose"), (PLAN, COLOURS["path"], "thick"),
            (LATER, LATER_LEGS_COLOUR, "dash"), (TRAJECTORY, TRAJECTORY_COLOUR, "line"),
            (STOPS, STOP_COLOUR, "dot"), (RAYS, COLOURS["rays"], "dot"),
        ]
        if true_pose is not None or self.config.sim:
            entries.insert(3, (TRUE_POSE, COLOURS["true_pose"], "ring"))
        view.draw_scale_bar()
        view.draw_legend(entries, hidden=[e[0] for e in entries if e[0] not in drawn])
        view.draw_north_arrow()
        view.drawn = drawn  # what this frame shows (for tests and the page)
        return view

    def _stops(self, plan: Any) -> list[tuple[str, tuple[float, float]]]:
        """(name, goal point) of every stop still in the queue, in order."""
        if plan is None:
            return []
        out = []
        for name in plan.queue:
            try:
                door = self.bmap.door(name)
            except Exception:  # noqa: BLE001 - a name the map does not know is not drawn
                continue
            out.append((name, (float(door.goal_mm[0]), float(door.goal_mm[1]))))
        return out

    @staticmethod
    def _true_pose(view: MapView, pose: Any, radius_px: float) -> None:
        """A dashed black ring just outside the robot's circle and a short heading tick: seen
        even when the estimate lies on top of it."""
        cx, cy = view.to_px(pose.x_mm, pose.y_mm)
        r = max(radius_px, 4.0) + 4.0
        ctx = view.ctx
        ctx.new_path()
        ctx.set_source_rgb(*COLOURS["true_pose"][:3])
        ctx.set_line_width(2.0)
        ctx.set_dash([3.0, 2.0])
        ctx.arc(cx, cy, r, 0, 2 * math.pi)
        ctx.stroke()
        ctx.set_dash([])
        h = pose.heading_rad
        ctx.move_to(cx + math.sin(h) * r, cy - math.cos(h) * r)
        ctx.line_to(cx + math.sin(h) * (r + 8), cy - math.cos(h) * (r + 8))
        ctx.stroke()

    # ------------------------------------------------------------------------------------------
    def lidar_surface(self, snap: dict[str, Any]) -> cairo.ImageSurface:
        """The newest scan seen from the robot: front up, clockwise angles, rings every metre out
        to the lidar's range; a return beyond it sits on the rim as an open mark."""
        size = LIDAR_PX
        surf, ctx = _blank(size)
        c = size / 2.0 + 4
        max_m = max(1, math.ceil(self.config.mcl.range_max_mm / 1000.0))
        rim = size / 2.0 - 52
        k = rim / (max_m * 1000.0)  # px per mm
        rear = self.config.robot.lidar_rear_sector_deg
        ctx.set_source_rgba(0.5, 0.5, 0.5, 0.2)
        ctx.move_to(c, c)
        # heading 0 = up; a screen angle for a clockwise-from-front angle a is a - 90°
        ctx.arc(c, c, rim, math.radians(rear[0] - 90), math.radians(rear[1] - 90))
        ctx.close_path()
        ctx.fill()
        ctx.set_line_width(1.0)
        ctx.set_font_size(11)
        label_every = 1 if rim / max_m >= 24 else 2
        for m in range(1, max_m + 1):
            ctx.set_source_rgb(0.35, 0.35, 0.6)
            ctx.new_path()
            ctx.arc(c, c, m * 1000.0 * k, 0, 2 * math.pi)
            ctx.stroke()
            if m % label_every == 0 or m == max_m:  # down the rear sector, where no returns are
                ctx.set_source_rgb(0.1, 0.1, 0.35)
                ctx.move_to(c + 3, c + m * 1000.0 * k - 3)
                ctx.show_text(f"{m} m")
        scan = snap.get("scan")
        beyond = 0
        if scan is not None and len(scan):
            ang = np.radians(np.asarray(scan.angles_deg, dtype=float))
            rng = np.asarray(scan.ranges_mm, dtype=float)
            valid = np.asarray(scan.valid, dtype=bool) if len(scan.valid) == len(rng) \
                else rng > 0
            a, r = ang[valid], rng[valid]
            far = r > max_m * 1000.0
            beyond = int(far.sum())
            shown = np.minimum(r, max_m * 1000.0)
            x = c + np.sin(a) * shown * k
            y = c - np.cos(a) * shown * k
            ctx.set_source_rgb(*COLOURS["rays"][:3])
            for px, py in zip(x[~far], y[~far], strict=True):
                ctx.rectangle(px - 1.5, py - 1.5, 3, 3)
            ctx.fill()
            ctx.set_line_width(1.2)
            for px, py in zip(x[far], y[far], strict=True):
                ctx.rectangle(px - 2.5, py - 2.5, 5, 5)
            ctx.stroke()
        # the robot: a circle with its front up
        ctx.set_source_rgb(*COLOURS["pose"][:3])
        ctx.set_line_width(2)
        r = max(self.config.robot.radius_mm * k, 4.0)
        ctx.new_path()
        ctx.arc(c, c, r, 0, 2 * math.pi)
        ctx.stroke()
        ctx.move_to(c, c)
        ctx.line_to(c, c - r * 1.6)
        ctx.stroke()
        # sides
        ctx.set_source_rgb(0, 0, 0)
        ctx.set_font_size(13)
        for text, (tx, ty) in (("front", (c, c - rim - 8)), ("left", (c - rim - 24, c + 4)),
                               ("right", (c + rim + 24, c + 4)), ("rear", (c, c + rim + 18))):
            ext = ctx.text_extents(text)
            ctx.move_to(min(max(tx - ext.width / 2, 2), size - ext.width - 2), ty)
            ctx.show_text(text)
        ctx.set_font_size(12)
        ctx.move_to(8, 16)
        n = int(np.count_nonzero(scan.valid)) if scan is not None and len(scan) else 0
        ctx.show_text(f"lidar · {n} returns" + (f", {beyond} beyond {max_m} m (□ on the rim)"
                                                 if beyond else ""))
        ctx.set_source_rgba(0.3, 0.3, 0.3, 1)
        ctx.set_font_size(11)
        ctx.move_to(8, size - 6)
        ctx.show_text("grey: rear sector hidden by the robot's frame")
        return surf

    def compass_surface(self, snap: dict[str, Any]) -> cairo.ImageSurface:
        """A dial of compass readings: the board's (red needle) and the estimated heading as
        the compass should read it (blue triangle on the rim), with their difference."""
        size = COMPASS_PX
        surf, ctx = _blank(size)
        c = size / 2.0
        cy = c + 22
        R = size / 2.0 - 46
        ctx.set_source_rgb(0, 0, 0)
        ctx.set_line_width(2)
        ctx.new_path()
        ctx.arc(c, cy, R, 0, 2 * math.pi)
        ctx.stroke()
        ctx.set_font_size(13)
        for deg in range(0, 360, 30):
            a = math.radians(deg)
            inner = R - (10 if deg % 90 == 0 else 5)
            ctx.move_to(c + math.sin(a) * inner, cy - math.cos(a) * inner)
            ctx.line_to(c + math.sin(a) * R, cy - math.cos(a) * R)
            ctx.stroke()
        for deg, text in ((0, "N"), (90, "E"), (180, "S"), (270, "W")):
            a = math.radians(deg)
            ext = ctx.text_extents(text)
            ctx.move_to(c + math.sin(a) * (R - 22) - ext.width / 2,
                        cy - math.cos(a) * (R - 22) + ext.height / 2)
            ctx.show_text(text)
        base = snap.get("base")
        pose_state = snap.get("pose")
        lines = []
        if base is not None:
            self._needle(ctx, c, cy, R - 6, math.radians(base.compass_deg), COMPASS_COLOUR, 3)
            lines.append((f"board compass: {base.compass_deg:.0f}°", COMPASS_COLOUR))
        if pose_state is not None:
            azimuth = self.config.mcl.compass_map_azimuth_deg
            magnetic = (pose_state.pose.heading_deg + azimuth) % 360.0
            a = math.radians(magnetic)
            ctx.set_source_rgb(*ESTIMATE_COLOUR)
            tip = (c + math.sin(a) * (R + 2), cy - math.cos(a) * (R + 2))
            side = a + math.pi / 2
            back = (c + math.sin(a) * (R + 18), cy - math.cos(a) * (R + 18))
            ctx.move_to(*tip)
            ctx.line_to(back[0] + math.sin(side) * 8, back[1] - math.cos(side) * 8)
            ctx.line_to(back[0] - math.sin(side) * 8, back[1] + math.cos(side) * 8)
            ctx.close_path()
            ctx.fill()
            text = f"estimate: {magnetic:.0f}° (map heading {pose_state.pose.heading_deg:.0f}°)"
            lines.append((text, ESTIMATE_COLOUR))
            if base is not None:
                diff = (base.compass_deg - magnetic + 180.0) % 360.0 - 180.0
                lines.append((f"compass − estimate: {diff:+.0f}°", (0.2, 0.2, 0.2)))
        ctx.set_font_size(12)
        for i, (text, colour) in enumerate(lines):
            ctx.set_source_rgb(*colour)
            ctx.move_to(6, 15 + 14 * i)
            ctx.show_text(text)
        return surf

    @staticmethod
    def _needle(ctx: cairo.Context, cx: float, cy: float, length: float, a: float,
                colour: tuple[float, float, float], width: float) -> None:
        ctx.set_source_rgb(*colour)
        ctx.set_line_width(width)
        ctx.move_to(cx, cy)
        ctx.line_to(cx + math.sin(a) * length, cy - math.cos(a) * length)
        ctx.stroke()


def _blank(size: int) -> tuple[cairo.ImageSurface, cairo.Context]:
    """A white square surface and its context."""
    surf = cairo.ImageSurface(cairo.FORMAT_ARGB32, size, size)
    ctx = cairo.Context(surf)
    ctx.set_source_rgb(1, 1, 1)
    ctx.paint()
    ctx.select_font_face("DejaVu Sans")
    return surf, ctx


def _save(surface: cairo.ImageSurface, path: Path) -> Path:
    """Write a non-map picture atomically with the one atomic writer."""
    from mikes.render import save_surface_png

    return _readable(save_surface_png(surface, path))


def _readable(path: Path) -> Path:
    """Let other users (a web proxy, scp) read a picture written with a private temp file."""
    import contextlib
    import os

    with contextlib.suppress(OSError):
        os.chmod(path, 0o644)
    return path
