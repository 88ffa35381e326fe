"""The daemon's live pictures (the old program's GUI windows), drawn from a state snapshot.

Three PNGs in ``render.output_dir``, each replaced atomically so the web page never reads a
half-written file:

- ``map.png``: the map with walls and doors, the particles shaded by weight, the estimated pose
  with its spread, the true pose (simulation only), the plan, the driven trajectory and the
  current lidar rays; a title with the driver's state, a legend and a scale bar;
- ``lidar.png``: the newest scan seen from the robot (front up, range rings every metre, the
  occluded rear sector shaded), like the old lidar window;
- ``compass.png``: a compass dial with the board's magnetic heading and the estimated map
  heading, like the old compass window.

The map is drawn with the :mod:`mikes.render` primitives; the static part (walls, doors, labels)
is drawn once and reused. Pure drawing from a snapshot dict (see
:meth:`mikes.daemon.backend.Backend.snapshot_for_render`): no threads, no clock.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import cairo
import numpy as np

from mikes.params import Config
from mikes.render import COLOURS, MapView

LIDAR_PX = 420
COMPASS_PX = 260
TRAJECTORY_COLOUR = (0.55, 0.25, 0.65)
SPREAD_COLOUR = (0.80, 0.0, 0.0, 0.25)


class SceneRenderer:
    """Draws the three live pictures of a building map into ``config.render.output_dir``."""

    def __init__(self, bmap: Any, config: Config) -> None:
        self.bmap = bmap
        self.config = config
        self.out = Path(config.render.output_dir)
        self.out.mkdir(parents=True, exist_ok=True)
        self.scale = config.render.scale_px_per_m
        base = MapView.for_map(bmap, self.scale)
        base.draw_map(bmap, grid=False, labels=True)
        self._background = base.surface
        self.frames = 0

    # ------------------------------------------------------------------------------------------
    def render(self, snap: dict[str, Any]) -> list[Path]:
        """Write map.png, lidar.png and compass.png from a snapshot; return their paths."""
        paths = [
            _readable(self.map_view(snap).save_png(self.out / "map.png")),
            _save(self.lidar_surface(snap), self.out / "lidar.png"),
            _save(self.compass_surface(snap), self.out / "compass.png"),
        ]
        self.frames += 1
        return paths

    def map_view(self, snap: dict[str, Any]) -> MapView:
        """The map picture as a :class:`MapView` (not yet saved)."""
        driver = snap.get("driver")
        plan = snap.get("plan")
        loc = snap.get("localization")
        view = MapView.for_map(self.bmap, self.scale)
        view.ctx.set_source_surface(self._background, 0, 0)
        view.ctx.paint()
        title = "Mikeš — live"
        if driver is not None:
            title += f" · {driver.mode}"
            if driver.reason:
                title += f" ({driver.reason})"
        sub = []
        if plan is not None and plan.queue:
            sub.append("goal " + " → ".join(plan.queue))
        if driver is not None and driver.eta_s is not None and plan is not None and plan.queue:
            sub.append(f"arrival in {driver.eta_s:.0f} s")
        if loc is not None:
            sub.append("localized" if loc.localized else "not localized")
        view.draw_title(title, " · ".join(sub) or None)

        if loc is not None and len(loc.particles):
            view.draw_points(loc.particles[:, :2], loc.weights if len(loc.weights) else None,
                             label="particles (darker = heavier)")
        traj = snap.get("trajectory")
        if traj is not None and len(traj) >= 2:
            view.draw_path(traj, TRAJECTORY_COLOUR, width=2.0, label="driven trajectory")
        if plan is not None and len(plan.path_xy) >= 2:
            view.draw_path(plan.path_xy, COLOURS["path"], width=3.0, label="plan")
            gx, gy = plan.path_xy[-1]
            cx, cy = view.to_px(gx, gy)
            view.ctx.set_source_rgb(*COLOURS["goal"][:3])
            view.ctx.new_path()
            view.ctx.arc(cx, cy, 6, 0, 2 * math.pi)
            view.ctx.fill()
        pose_state = snap.get("pose")
        scan = snap.get("scan")
        if pose_state is not None and scan is not None and len(scan):
            view.draw_rays(pose_state.pose, scan, lidar_offset_mm=self.config.robot.lidar_offset_mm,
                           lines=True, label="lidar rays")
        true_pose = snap.get("true_pose")
        if true_pose is not None:
            view.draw_pose(true_pose, COLOURS["true_pose"], self.config.robot.radius_mm,
                           label="true pose (simulation)")
        if loc is not None and loc.pose is not None and math.isfinite(loc.spread_mm):
            cx, cy = view.to_px(loc.pose.x_mm, loc.pose.y_mm)
            view.ctx.set_source_rgba(*SPREAD_COLOUR)
            view.ctx.new_path()
            view.ctx.arc(cx, cy, max(loc.spread_mm * view.scale, 2.0), 0, 2 * math.pi)
            view.ctx.fill()
        if pose_state is not None:
            view.ctx.new_path()
            view.draw_pose(pose_state.pose, COLOURS["pose"], self.config.robot.radius_mm,
                           label=f"robot pose ({pose_state.source})")
        view.draw_scale_bar()
        extra = [("estimate spread", SPREAD_COLOUR, "box")] if loc is not None and \
            loc.pose is not None else []
        view.draw_legend(extra)
        view.draw_north_arrow()
        return view

    # ------------------------------------------------------------------------------------------
    def lidar_surface(self, snap: dict[str, Any]) -> cairo.ImageSurface:
        """The newest scan seen from the robot: front up, clockwise angles, rings every metre."""
        size = LIDAR_PX
        surf, ctx = _blank(size)
        c = size / 2.0
        max_m = 6.0
        k = (size / 2.0 - 30) / (max_m * 1000.0)  # px per mm
        rear = self.config.robot.lidar_rear_sector_deg
        ctx.set_source_rgba(0.5, 0.5, 0.5, 0.2)
        ctx.move_to(c, c)
        # heading 0 = up; a screen angle for a clockwise-from-front angle a is a - 90°
        ctx.arc(c, c, size / 2.0 - 30, math.radians(rear[0] - 90), math.radians(rear[1] - 90))
        ctx.close_path()
        ctx.fill()
        ctx.set_line_width(1.0)
        ctx.select_font_face("DejaVu Sans")
        ctx.set_font_size(10)
        for m in range(1, int(max_m) + 1):
            ctx.set_source_rgba(0.3, 0.3, 0.6, 0.5)
            ctx.new_path()
            ctx.arc(c, c, m * 1000.0 * k, 0, 2 * math.pi)
            ctx.stroke()
            ctx.move_to(c + 3, c - m * 1000.0 * k - 2)
            ctx.show_text(f"{m} m")
        scan = snap.get("scan")
        if scan is not None and len(scan):
            ang = np.radians(np.asarray(scan.angles_deg, dtype=float))
            rng = np.asarray(scan.ranges_mm, dtype=float)
            valid = np.asarray(scan.valid, dtype=bool) if len(scan.valid) == len(rng) \
                else rng > 0
            x = c + np.sin(ang[valid]) * rng[valid] * k
            y = c - np.cos(ang[valid]) * rng[valid] * k
            ctx.set_source_rgb(*COLOURS["rays"][:3])
            for px, py in zip(x, y, strict=True):
                ctx.rectangle(px - 1.5, py - 1.5, 3, 3)
            ctx.fill()
        # the robot: a circle with its front up
        ctx.set_source_rgb(*COLOURS["pose"][:3])
        ctx.set_line_width(2)
        r = self.config.robot.radius_mm * k
        ctx.new_path()
        ctx.arc(c, c, r, 0, 2 * math.pi)
        ctx.stroke()
        ctx.move_to(c, c)
        ctx.line_to(c, c - r * 1.6)
        ctx.stroke()
        ctx.set_source_rgb(0, 0, 0)
        ctx.set_font_size(13)
        ctx.move_to(8, 18)
        n = int(np.count_nonzero(scan.valid)) if scan is not None and len(scan) else 0
        ctx.show_text(f"lidar · front up · {n} valid returns")
        return surf

    def compass_surface(self, snap: dict[str, Any]) -> cairo.ImageSurface:
        """A dial: the board's magnetic heading (needle) and the estimated map heading."""
        size = COMPASS_PX
        surf, ctx = _blank(size)
        c = size / 2.0
        R = size / 2.0 - 28
        ctx.set_source_rgb(0, 0, 0)
        ctx.set_line_width(2)
        ctx.new_path()
        ctx.arc(c, c + 8, R, 0, 2 * math.pi)
        ctx.stroke()
        ctx.select_font_face("DejaVu Sans")
        ctx.set_font_size(12)
        for deg in range(0, 360, 30):
            a = math.radians(deg)
            inner = R - (10 if deg % 90 == 0 else 5)
            ctx.move_to(c + math.sin(a) * inner, c + 8 - math.cos(a) * inner)
            ctx.line_to(c + math.sin(a) * R, c + 8 - math.cos(a) * R)
            ctx.stroke()
        for deg, text in ((0, "N"), (90, "E"), (180, "S"), (270, "W")):
            a = math.radians(deg)
            ext = ctx.text_extents(text)
            ctx.move_to(c + math.sin(a) * (R - 22) - ext.width / 2,
                        c + 8 - math.cos(a) * (R - 22) + ext.height / 2)
            ctx.show_text(text)
        base = snap.get("base")
        lines = []
        if base is not None:
            self._needle(ctx, c, c + 8, R - 4, math.radians(base.compass_deg), (0.8, 0, 0), 3)
            lines.append((f"compass {base.compass_deg}°", (0.8, 0, 0)))
        pose_state = snap.get("pose")
        if pose_state is not None:
            azimuth = self.config.mcl.compass_map_azimuth_deg
            magnetic = (pose_state.pose.heading_deg + azimuth) % 360.0
            self._needle(ctx, c, c + 8, R - 16, math.radians(magnetic), (0.1, 0.3, 0.9), 2)
            lines.append((f"pose {pose_state.pose.heading_deg:.0f}° map", (0.1, 0.3, 0.9)))
        ctx.set_font_size(11)
        for i, (text, colour) in enumerate(lines):
            ctx.set_source_rgb(*colour)
            ctx.move_to(6, 14 + 13 * i)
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


class _Surface:
    """A bare surface in the shape :meth:`MapView.save_png` writes (its atomic replace)."""

    def __init__(self, surface: cairo.ImageSurface) -> None:
        self.surface = surface


def _save(surface: cairo.ImageSurface, path: Path) -> Path:
    """Write a non-map picture atomically with the one atomic writer, MapView.save_png."""
    return _readable(MapView.save_png(_Surface(surface), path))  # type: ignore[arg-type]


def _readable(path: Path) -> Path:
    """Let other users (a web proxy, scp) read a picture written with a private temp file."""
    import contextlib
    import os

    with contextlib.suppress(OSError):
        os.chmod(path, 0o644)
    return path
