"""Cairo drawing of the map and of what the robot thinks: the one place pictures are drawn.

A :class:`MapView` owns an image surface laid out as

* a title band at the top,
* the map (world mm → pixels at ``scale_px_per_m``, map up = picture up) inside a margin wide
  enough for the labels of doorways on the outer walls,
* a footer band with the scale bar, the legend and the "N / map up" arrow.

Everybody draws on it with the primitives below (``draw_map``, ``draw_points``, ``draw_path``,
``draw_pose``, ``draw_rays``, ``draw_legend``, ``draw_scale_bar``, ``draw_north_arrow``) and
writes it with :meth:`MapView.save_png`, which replaces the file atomically (a web server may be
reading the previous picture). Pure drawing: no clock, no threads.
"""

from __future__ import annotations

import contextlib
import math
import os
import tempfile
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any

import cairo
import numpy as np
from scipy import ndimage

Colour = tuple[float, float, float] | tuple[float, float, float, float]

#: The palette every picture uses (RGB 0..1), so that a legend means the same everywhere.
COLOURS: dict[str, Colour] = {
    "wall": (0.0, 0.0, 0.0),
    "door": (0.85, 0.30, 0.05),
    "glass_door": (0.05, 0.55, 0.90),
    "door_label": (0.55, 0.18, 0.0),
    "goal": (0.20, 0.45, 0.20),
    "corridor": (1.0, 1.0, 1.0),
    "block": (0.86, 0.86, 0.84),
    "outside": (0.93, 0.91, 0.86),
    "blocked_cell": (0.90, 0.35, 0.35, 0.35),
    "grid_line": (0.75, 0.75, 0.85, 0.6),
    "particles": (0.10, 0.30, 0.90),
    "path": (0.0, 0.60, 0.20),
    "pose": (0.80, 0.0, 0.0),
    "true_pose": (0.0, 0.0, 0.0),
    "rays": (0.90, 0.10, 0.60),
    "text": (0.10, 0.10, 0.10),
}

FONT = "DejaVu Sans"
#: Scale bar lengths (m) to choose from: the longest that fits in about 170 px.
_SCALE_BAR_M = (0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1, 2, 5, 10, 20, 50, 100, 200, 500)


class MapView:
    """A picture of a ``width_mm × height_mm`` map area at ``scale_px_per_m``.

    World points (mm, map frame, y up) map to pixels with :meth:`to_px`; the map's lower-left
    corner sits at the bottom-left of the map area, map up is picture up.
    """

    def __init__(
        self,
        width_mm: float,
        height_mm: float,
        scale_px_per_m: float = 20.0,
        margin_px: int | None = None,
        title: str | None = None,
        header_px: int = 46,
        footer_px: int = 80,
        x0_mm: float = 0.0,
        y0_mm: float = 0.0,
    ) -> None:
        self.x0_mm = float(x0_mm)
        self.y0_mm = float(y0_mm)
        self.width_mm = float(width_mm)
        self.height_mm = float(height_mm)
        self.scale = float(scale_px_per_m) / 1000.0  # px per mm
        self.font_px = float(np.clip(scale_px_per_m * 0.6, 9.0, 16.0))
        self.margin_px = int(margin_px if margin_px is not None else round(self.font_px * 4 + 8))
        self.header_px = int(header_px)
        self.footer_px = int(footer_px)
        map_w = int(math.ceil(self.width_mm * self.scale))
        map_h = int(math.ceil(self.height_mm * self.scale))
        self.width_px = max(map_w + 2 * self.margin_px, 420)
        self.height_px = map_h + 2 * self.margin_px + self.header_px + self.footer_px
        # Pixel position of the map point (0, 0); the drawn area starts at (x0_mm, y0_mm).
        self.ox = (self.width_px - map_w) / 2.0 - self.x0_mm * self.scale
        self.oy = self.header_px + self.margin_px + map_h + self.y0_mm * self.scale
        self.surface = cairo.ImageSurface(cairo.FORMAT_ARGB32, self.width_px, self.height_px)
        self.ctx = cairo.Context(self.surface)
        self.ctx.set_source_rgb(1, 1, 1)
        self.ctx.paint()
        self.ctx.select_font_face(FONT, cairo.FONT_SLANT_NORMAL, cairo.FONT_WEIGHT_NORMAL)
        self._legend: list[tuple[str, Colour, str]] = []
        #: where :meth:`draw_legend` put each entry (label → symbol's x, y in px)
        self.legend_positions: dict[str, tuple[float, float]] = {}
        if title:
            self.draw_title(title)

    @classmethod
    def from_background(cls, base: MapView, reuse: MapView | None = None) -> MapView:
        """A view with ``base``'s layout, a copy of its pixels and its legend entries.

        Draw the static map once into ``base``, then start every live frame from it.
        ``reuse``: a view of the same layout whose picture is no longer needed (the previous
        frame): its pixels are overwritten with ``base``'s and it is returned, with a fresh
        drawing context, instead of a new surface being allocated and painted twice.
        """
        base.surface.flush()
        if reuse is not None and reuse.layout == base.layout:
            view = reuse
            view.surface.flush()
            _words(view.surface)[:] = _words(base.surface)
            view.surface.mark_dirty()
            view.ctx = cairo.Context(view.surface)
            view.ctx.select_font_face(FONT, cairo.FONT_SLANT_NORMAL, cairo.FONT_WEIGHT_NORMAL)
            view.legend_positions = {}
            view.__dict__.pop("drawn", None)
        else:
            view = cls(base.width_mm, base.height_mm, base.scale * 1000.0, base.margin_px,
                       header_px=base.header_px, footer_px=base.footer_px, x0_mm=base.x0_mm,
                       y0_mm=base.y0_mm)
            view.ctx.set_source_surface(base.surface, 0, 0)
            view.ctx.paint()
        view._legend = list(base._legend)
        return view

    @property
    def layout(self) -> tuple[float, ...]:
        """What places the map on the picture (equal layouts: the same pixel for a map point)."""
        return (self.width_mm, self.height_mm, self.scale, self.margin_px, self.header_px,
                self.footer_px, self.x0_mm, self.y0_mm, self.width_px, self.height_px)

    @property
    def legend_items(self) -> list[tuple[str, Colour, str]]:
        """``(label, colour, kind)`` entries registered so far by the draw calls."""
        return list(self._legend)

    @classmethod
    def for_map(cls, bmap: Any, scale_px_per_m: float = 20.0, title: str | None = None,
                **kwargs: Any) -> MapView:
        """A view fitted to a :class:`~mikes.mapmodel.BuildingMap` (its area starts at the
        map's ``origin_mm``) with a label margin."""
        x0, y0 = getattr(bmap, "origin_mm", (0.0, 0.0))
        kwargs.setdefault("x0_mm", x0)
        kwargs.setdefault("y0_mm", y0)
        return cls(bmap.width_mm, bmap.height_mm, scale_px_per_m, title=title, **kwargs)

    # ---------------------------------------------------------------- transforms
    def to_px(self, x_mm, y_mm):
        """Pixel coordinates of map points (vectorised)."""
        x = np.asarray(x_mm, dtype=np.float64)
        y = np.asarray(y_mm, dtype=np.float64)
        px = self.ox + x * self.scale
        py = self.oy - y * self.scale
        if px.ndim == 0:
            return float(px), float(py)
        return px, py

    def to_world(self, px, py):
        """Map points (mm) of pixel coordinates (vectorised)."""
        x = (np.asarray(px, dtype=np.float64) - self.ox) / self.scale
        y = (self.oy - np.asarray(py, dtype=np.float64)) / self.scale
        return x, y

    def _rgb(self, colour: Colour) -> None:
        if len(colour) == 4:
            self.ctx.set_source_rgba(*colour)
        else:
            self.ctx.set_source_rgb(*colour)

    @contextlib.contextmanager
    def _bold(self) -> Iterator[None]:
        """Draw text in bold inside the block, the normal face again after it."""
        self.ctx.select_font_face(FONT, cairo.FONT_SLANT_NORMAL, cairo.FONT_WEIGHT_BOLD)
        try:
            yield
        finally:
            self.ctx.select_font_face(FONT, cairo.FONT_SLANT_NORMAL, cairo.FONT_WEIGHT_NORMAL)

    @property
    def _door_px(self) -> float:
        """Line width of a doorway (px)."""
        return float(np.clip(self.scale * 200, 3.0, 6.0))

    def _trace(self, x_mm, y_mm) -> None:
        """Add the polyline through map points to the current path (not closed, not drawn)."""
        px, py = self.to_px(x_mm, y_mm)
        self.ctx.move_to(px[0], py[0])
        for a, b in zip(px[1:], py[1:], strict=True):
            self.ctx.line_to(a, b)

    def _grid_lines(self, xs_mm, ys_mm, x_lo: float, x_hi: float, y_lo: float,
                    y_hi: float) -> None:
        """Add vertical lines at ``xs_mm`` (from y_lo to y_hi) and horizontal ones at ``ys_mm``
        (from x_lo to x_hi) to the current path (not drawn)."""
        ctx = self.ctx
        for x in xs_mm:
            px, top = self.to_px(x, y_hi)
            _, bottom = self.to_px(x, y_lo)
            ctx.move_to(px, top)
            ctx.line_to(px, bottom)
        for y in ys_mm:
            left, py = self.to_px(x_lo, y)
            right, _ = self.to_px(x_hi, y)
            ctx.move_to(left, py)
            ctx.line_to(right, py)

    def _paint_image(self, colour: Colour, alpha: np.ndarray) -> cairo.ImageSurface:
        """An image surface of ``colour`` with per-pixel ``alpha`` (rows, cols) in 0..1.

        Cairo ARGB32 is premultiplied, native-endian: bytes B, G, R, A on little-endian.
        """
        rows, cols = alpha.shape
        img = np.empty((rows, cols, 4), dtype=np.uint8)
        for channel, value in enumerate((colour[2], colour[1], colour[0], 1.0)):
            img[..., channel] = np.round(value * alpha * 255)
        return cairo.ImageSurface.create_for_data(
            memoryview(img).cast("B"), cairo.FORMAT_ARGB32, cols, rows, cols * 4
        )

    # ---------------------------------------------------------------- the map
    def draw_map(self, bmap: Any, grid: bool = False, labels: bool = True,
                 goals: bool = True) -> None:
        """Corridor, blocks, walls (black), doorways (coloured, labelled), optionally the grid."""
        ctx = self.ctx
        x0, y0 = self.to_px(self.x0_mm, self.y0_mm + self.height_mm)
        x1, y1 = self.to_px(self.x0_mm + self.width_mm, self.y0_mm)
        self._rgb(COLOURS["outside"])
        ctx.rectangle(x0, y0, x1 - x0, y1 - y0)
        ctx.fill()
        if bmap.corridor is not None:
            self._fill_geometry(bmap.corridor, COLOURS["corridor"])
            for poly in bmap.polygons[1:]:
                self._fill_ring(poly.vertices_mm, COLOURS["block"])
        elif getattr(bmap, "free_raster", None) is not None:
            free = np.asarray(bmap.free_raster, dtype=bool)
            self._paint_mask(free, bmap.raster_cell_mm, COLOURS["corridor"], bmap.origin_mm)
        if grid:
            self.draw_grid(bmap.grid)
        walls = np.asarray(bmap.walls_mm, dtype=np.float64)
        doors = np.asarray(bmap.door_mask, dtype=bool)
        self._segments(walls[~doors], COLOURS["wall"], float(np.clip(self.scale * 100, 1.5, 3.0)))
        ctx.set_line_cap(cairo.LINE_CAP_BUTT)
        door_px = self._door_px
        for d in bmap.doors:
            colour = COLOURS["glass_door"] if d.glass else COLOURS["door"]
            self._segments(d.segment_mm[None, :], colour, door_px)
        if goals:
            for d in bmap.doors:
                gx, gy = self.to_px(d.goal_mm[0], d.goal_mm[1])
                self._rgb(COLOURS["goal"])
                ctx.new_sub_path()
                ctx.arc(gx, gy, max(1.5, self.font_px * 0.18), 0, 2 * math.pi)
                ctx.fill()
        if labels:
            for d in bmap.doors:
                self._door_label(d)
        self._add_legend("wall", COLOURS["wall"], "line")
        if bmap.corridor is not None and len(bmap.polygons) > 1:
            self._add_legend("inside a block (rooms)", COLOURS["block"], "box")
        self._add_legend("outside the building", COLOURS["outside"], "box")
        if bmap.doors:
            self._add_legend("doorway (label = room)", COLOURS["door"], "thick")
        if any(d.glass for d in bmap.doors):
            self._add_legend("glass doorway", COLOURS["glass_door"], "thick")
        if goals and bmap.doors:
            self._add_legend("door goal point", COLOURS["goal"], "dot")
        if grid:
            self._add_legend(f"blocked cell ({bmap.grid.cell_mm / 10:g} cm)",
                             COLOURS["blocked_cell"], "box")

    def draw_grid(self, grid: Any) -> None:
        """Blocked planner cells (translucent) and the cell lines where they are legible."""
        inside = ~np.asarray(grid.outside, dtype=bool)
        gx0, gy0 = getattr(grid, "origin_mm", (0.0, 0.0))
        self._paint_mask(np.asarray(grid.blocked, dtype=bool) & inside, grid.cell_mm,
                         COLOURS["blocked_cell"], (gx0, gy0))
        cell_px = grid.cell_mm * self.scale
        step = max(1, int(math.ceil(4.0 / cell_px)))  # lines at least 4 px apart
        ctx = self.ctx
        self._rgb(COLOURS["grid_line"])
        ctx.set_line_width(0.5)
        rows, cols = grid.shape
        cell = grid.cell_mm
        self._grid_lines([gx0 + ix * cell for ix in range(0, cols + 1, step)],
                         [gy0 + iy * cell for iy in range(0, rows + 1, step)],
                         gx0, gx0 + cols * cell, gy0, gy0 + rows * cell)
        ctx.stroke()

    def _fill_ring(self, verts_mm: np.ndarray, colour: Colour) -> None:
        self._trace(verts_mm[:, 0], verts_mm[:, 1])
        self.ctx.close_path()
        self._rgb(colour)
        self.ctx.fill()

    def _fill_geometry(self, geom: Any, colour: Colour) -> None:
        """Fill a shapely (Multi)Polygon with its holes (even-odd)."""
        polys = list(getattr(geom, "geoms", [geom]))
        ctx = self.ctx
        ctx.set_fill_rule(cairo.FILL_RULE_EVEN_ODD)
        for poly in polys:
            for ring in [poly.exterior, *poly.interiors]:
                xy = np.asarray(ring.coords)
                self._trace(xy[:, 0], xy[:, 1])
                ctx.close_path()
        self._rgb(colour)
        ctx.fill()
        ctx.set_fill_rule(cairo.FILL_RULE_WINDING)

    def _paint_mask(self, mask: np.ndarray, cell_mm: float, colour: Colour,
                    origin_mm: tuple[float, float] = (0.0, 0.0)) -> None:
        """Paint the True cells of a (rows, cols) mask (row 0 at the bottom, its lower-left
        corner at ``origin_mm``) in one colour."""
        rows, cols = mask.shape
        if rows == 0 or cols == 0 or not mask.any():
            return
        a = colour[3] if len(colour) == 4 else 1.0
        surf = self._paint_image(colour, mask[::-1] * a)  # picture rows go down
        ctx = self.ctx
        ctx.save()
        x0, y0 = self.to_px(origin_mm[0], origin_mm[1] + rows * cell_mm)
        ctx.translate(x0, y0)
        ctx.scale(cell_mm * self.scale, cell_mm * self.scale)
        ctx.set_source_surface(surf, 0, 0)
        ctx.get_source().set_filter(cairo.FILTER_NEAREST)
        ctx.rectangle(0, 0, cols, rows)
        ctx.fill()
        ctx.restore()

    def _segments(self, segs_mm: np.ndarray, colour: Colour, width_px: float) -> None:
        if len(segs_mm) == 0:
            return
        ax, ay = self.to_px(segs_mm[:, 0], segs_mm[:, 1])
        bx, by = self.to_px(segs_mm[:, 2], segs_mm[:, 3])
        ctx = self.ctx
        for i in range(len(segs_mm)):
            ctx.move_to(ax[i], ay[i])
            ctx.line_to(bx[i], by[i])
        self._rgb(colour)
        ctx.set_line_width(width_px)
        ctx.set_line_cap(cairo.LINE_CAP_SQUARE)
        ctx.stroke()

    def _door_label(self, door: Any) -> None:
        """The door's name on the room side of the doorway (away from the corridor)."""
        with self._bold():
            ctx = self.ctx
            ctx.set_font_size(self.font_px)
            ext = ctx.text_extents(door.name)
            mx, my = self.to_px(door.mid_mm[0], door.mid_mm[1])
            # Room side: opposite the corridor normal; picture y is flipped.
            nx, ny = -float(door.normal[0]), float(door.normal[1])
            gap = 3.0 + self._door_px / 2
            # Place the label's box so its nearest edge is ``gap`` away from the doorway.
            cx = mx + nx * (gap + ext.width / 2)
            cy = my + ny * (gap + self.font_px / 2)
            tx = cx - ext.width / 2 - ext.x_bearing
            ty = cy + self.font_px * 0.35
            ctx.set_source_rgba(1, 1, 1, 0.75)
            ctx.rectangle(tx + ext.x_bearing - 1, ty + ext.y_bearing - 1, ext.width + 2,
                          ext.height + 2)
            ctx.fill()
            self._rgb(COLOURS["door_label"])
            ctx.move_to(tx, ty)
            ctx.show_text(door.name)

    # ---------------------------------------------------------------- what the robot thinks
    def draw_points(self, xy, weights=None, colour: Colour | None = None,
                    size_px: int = 3, label: str | None = None) -> None:
        """Points (e.g. particles, (N, 2) mm) as dots; darker where ``weights`` are higher.

        Vectorised: points are binned into pixels and painted as one image.
        """
        pts = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        if pts.shape[0] == 0:
            return
        colour = colour or COLOURS["particles"]
        px, py = self.to_px(pts[:, 0], pts[:, 1])
        ix = np.floor(px).astype(np.int64)
        iy = np.floor(py).astype(np.int64)
        ok = (ix >= 0) & (ix < self.width_px) & (iy >= 0) & (iy < self.height_px)
        w = np.ones(pts.shape[0]) if weights is None else np.asarray(weights, float).ravel()
        ix, iy, w = ix[ok], iy[ok], w[ok]
        if ix.size == 0:
            return
        # only the box around the points is binned and painted (a localized cloud covers a
        # few hundred pixels of a million)
        pad = size_px
        x0, y0 = max(int(ix.min()) - pad, 0), max(int(iy.min()) - pad, 0)
        bw = min(int(ix.max()) + pad + 1, self.width_px) - x0
        bh = min(int(iy.max()) + pad + 1, self.height_px) - y0
        acc = np.bincount((iy - y0) * bw + (ix - x0), weights=w, minlength=bw * bh)
        acc = acc.reshape(bh, bw)
        if acc.max() <= 0:
            return
        alpha = (acc > 0) * 0.35 + 0.65 * np.sqrt(acc / acc.max())
        if size_px > 1:
            alpha = ndimage.maximum_filter(alpha, size=size_px, mode="constant")
        surf = self._paint_image(colour, np.clip(alpha, 0, 1))
        self.ctx.set_source_surface(surf, x0, y0)
        self.ctx.paint()
        if label:
            self._add_legend(label, colour, "dot")

    def draw_path(self, xy, colour: Colour | None = None, width: float = 2.5,
                  label: str | None = None, dash_px: float | None = None) -> None:
        """A polyline through (N, 2) map points (mm); dashed with ``dash_px``."""
        pts = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        if pts.shape[0] < 2:
            return
        colour = colour or COLOURS["path"]
        ctx = self.ctx
        self._trace(pts[:, 0], pts[:, 1])
        self._rgb(colour)
        ctx.set_line_width(width)
        ctx.set_line_join(cairo.LINE_JOIN_ROUND)
        ctx.set_line_cap(cairo.LINE_CAP_BUTT if dash_px else cairo.LINE_CAP_ROUND)
        if dash_px:
            ctx.set_dash([dash_px, dash_px * 0.7])
        ctx.stroke()
        ctx.set_dash([])
        if label:
            self._add_legend(label, colour, "dash" if dash_px else "line")

    def draw_pose(self, pose: Any, colour: Colour | None = None, radius_mm: float = 250.0,
                  label: str | None = None) -> None:
        """The robot as a circle of ``radius_mm`` with a heading line (clockwise from map up)."""
        colour = colour or COLOURS["pose"]
        x, y, h = _pose_xyh(pose)
        cx, cy = self.to_px(x, y)
        r = max(radius_mm * self.scale, 4.0)
        ctx = self.ctx
        self._rgb(colour)
        ctx.set_line_width(2.0)
        ctx.new_sub_path()
        ctx.arc(cx, cy, r, 0, 2 * math.pi)
        ctx.stroke()
        ctx.move_to(cx, cy)
        ctx.line_to(cx + math.sin(h) * r * 1.6, cy - math.cos(h) * r * 1.6)
        ctx.stroke()
        if label:
            self._add_legend(label, colour, "pose")

    def draw_rays(self, pose: Any, scan: Any, colour: Colour | None = None,
                  lidar_offset_mm: float = 0.0, lines: bool = True,
                  label: str | None = None) -> None:
        """A lidar scan seen from ``pose``: beams (thin) to their endpoints (dots), valid only."""
        colour = colour or COLOURS["rays"]
        x, y, h = _pose_xyh(pose)
        lx = x + lidar_offset_mm * math.sin(h)
        ly = y + lidar_offset_mm * math.cos(h)
        ang = np.asarray(scan.angles_deg, dtype=np.float64)
        rng = np.asarray(scan.ranges_mm, dtype=np.float64)
        valid = np.asarray(getattr(scan, "valid", np.ones(ang.shape, bool)), dtype=bool)
        if valid.shape != ang.shape:
            valid = rng > 0
        a = h + np.radians(ang[valid])
        ex = lx + rng[valid] * np.sin(a)
        ey = ly + rng[valid] * np.cos(a)
        sx, sy = self.to_px(lx, ly)
        px, py = self.to_px(ex, ey)
        ctx = self.ctx
        if lines and px.size:
            # opaque beams, one stroke each, into a group clipped to their box, painted at 25 %:
            # the look of one translucent path, without Cairo working out how the 400 segments
            # of one path overlap (four times cheaper)
            ctx.save()
            x0, y0 = min(float(px.min()), sx) - 2.0, min(float(py.min()), sy) - 2.0
            ctx.rectangle(x0, y0, max(float(px.max()), sx) + 2.0 - x0,
                          max(float(py.max()), sy) + 2.0 - y0)
            ctx.clip()
            ctx.push_group()
            self._rgb(colour[:3])
            ctx.set_line_width(0.6)
            for a_, b_ in zip(px, py, strict=True):
                ctx.move_to(sx, sy)
                ctx.line_to(a_, b_)
                ctx.stroke()
            ctx.pop_group_to_source()
            ctx.paint_with_alpha(0.25)
            ctx.restore()
        self._rgb(colour)
        for a_, b_ in zip(px, py, strict=True):
            ctx.rectangle(a_ - 1.2, b_ - 1.2, 2.4, 2.4)
        ctx.fill()
        if label:
            self._add_legend(label, colour, "dot")

    def draw_text(self, x_mm: float, y_mm: float, text: str, colour: Colour | None = None,
                  size_px: float | None = None) -> None:
        """Text with its left baseline at a map point."""
        px, py = self.to_px(x_mm, y_mm)
        self.ctx.set_font_size(size_px or self.font_px)
        self._rgb(colour or COLOURS["text"])
        self.ctx.move_to(px, py)
        self.ctx.show_text(text)

    # ---------------------------------------------------------------- furniture
    def draw_title(self, text: str, subtitle: str | None = None) -> None:
        """The title (and an optional smaller line) in the header band."""
        ctx = self.ctx
        ctx.set_source_rgb(1, 1, 1)
        ctx.rectangle(0, 0, self.width_px, self.header_px)
        ctx.fill()
        with self._bold():
            ctx.set_font_size(min(18.0, self.header_px * 0.45))
            self._rgb(COLOURS["text"])
            ctx.move_to(10, self.header_px * 0.48)
            ctx.show_text(text)
        if subtitle:
            ctx.set_font_size(min(12.0, self.header_px * 0.3))
            ctx.move_to(10, self.header_px * 0.88)
            ctx.show_text(subtitle)

    def _add_legend(self, label: str, colour: Colour, kind: str) -> None:
        if all(item[0] != label for item in self._legend):
            self._legend.append((label, colour, kind))

    def draw_legend(self, items: Iterable[tuple[str, Colour] | tuple[str, Colour, str]]
                    | None = None, hidden: Iterable[str] = ()) -> None:
        """A legend in the footer: ``(label, colour[, kind])`` items, kind line/thick/dash/dot/
        ring/box/pose; without items, what the draw calls so far registered.

        Entries named in ``hidden`` keep their place but are left blank: a live picture lays
        out every entry it may ever show, so the legend does not reflow between frames, and
        shows only what this frame drew.
        """
        hidden = set(hidden)
        entries: list[tuple[str, Colour, str]] = list(self._legend)
        for item in items or []:
            kind = item[2] if len(item) > 2 else "line"  # type: ignore[misc]
            if all(e[0] != item[0] for e in entries):
                entries.append((item[0], item[1], kind))
        if not entries:
            return
        ctx = self.ctx
        left = 200.0
        right = self.width_px - 100.0  # the up arrow's corner
        # The largest font whose columns fit between the scale bar and the arrow.
        for fs in (12.0, 10.5, 9.0, 8.0):
            row_h = fs + 5
            per_col = max(1, int((self.footer_px - 10) // row_h))
            ctx.set_font_size(fs)
            cols = [entries[i : i + per_col] for i in range(0, len(entries), per_col)]
            widths = [max(26 + ctx.text_extents(e[0]).x_advance for e in col) for col in cols]
            if left + sum(widths) + 20 * (len(cols) - 1) <= right:
                break
        top = self.height_px - self.footer_px + 6
        x = left
        for col, width in zip(cols, widths, strict=True):
            for j, (label, colour, kind) in enumerate(col):
                y = top + j * row_h + row_h / 2
                self.legend_positions[label] = (x, y)
                if label in hidden:
                    continue
                self._legend_symbol(x, y, colour, kind)
                self._rgb(COLOURS["text"])
                ctx.move_to(x + 26, y + fs * 0.35)
                ctx.show_text(label)
            x += width + 20

    def _legend_symbol(self, x: float, y: float, colour: Colour, kind: str) -> None:
        ctx = self.ctx
        ctx.new_path()  # no stray line from the previous text's current point
        self._rgb(colour)
        if kind in ("line", "thick", "dash"):
            ctx.set_line_width(4.0 if kind == "thick" else 2.5)
            ctx.set_line_cap(cairo.LINE_CAP_BUTT)
            if kind == "dash":
                ctx.set_dash([5.0, 3.5])
            ctx.move_to(x, y)
            ctx.line_to(x + 20, y)
            ctx.stroke()
            ctx.set_dash([])
        elif kind == "ring":
            ctx.set_line_width(2.0)
            ctx.set_dash([3.0, 2.0])
            ctx.new_sub_path()
            ctx.arc(x + 10, y, 6, 0, 2 * math.pi)
            ctx.stroke()
            ctx.set_dash([])
        elif kind == "box":
            ctx.rectangle(x + 4, y - 6, 12, 12)
            ctx.fill_preserve()
            ctx.set_source_rgba(0.4, 0.4, 0.4, 0.8)
            ctx.set_line_width(0.8)
            ctx.stroke()
        elif kind == "pose":
            ctx.set_line_width(2.0)
            ctx.new_sub_path()
            ctx.arc(x + 10, y, 6, 0, 2 * math.pi)
            ctx.stroke()
            ctx.move_to(x + 10, y)
            ctx.line_to(x + 10, y - 10)
            ctx.stroke()
        else:
            ctx.new_sub_path()
            ctx.arc(x + 10, y, 3.5, 0, 2 * math.pi)
            ctx.fill()

    def draw_scale_bar(self, length_m: float | None = None) -> None:
        """A scale bar in the footer's left corner (a round length of about 150 px)."""
        if length_m is None:
            fits = [c for c in _SCALE_BAR_M if c * 1000.0 * self.scale <= 170.0]
            length_m = fits[-1] if fits else _SCALE_BAR_M[0]
        px_len = length_m * 1000.0 * self.scale
        ctx = self.ctx
        x0 = 15.0
        y0 = self.height_px - self.footer_px / 2
        ctx.set_line_width(1.0)
        halves = 2
        for i in range(halves):
            ctx.rectangle(x0 + i * px_len / halves, y0, px_len / halves, 6)
            if i % 2 == 0:
                ctx.set_source_rgb(0, 0, 0)
                ctx.fill_preserve()
            ctx.set_source_rgb(0, 0, 0)
            ctx.stroke()
        ctx.set_font_size(12.0)
        ctx.move_to(x0, y0 - 5)
        ctx.show_text("0")
        label = f"{length_m:g} m" if length_m >= 1 else f"{length_m * 100:g} cm"
        ext = ctx.text_extents(label)
        ctx.move_to(x0 + px_len - ext.width / 2, y0 - 5)
        ctx.show_text(label)

    def draw_north_arrow(self) -> None:
        """An arrow labelled "N / map up" in the footer's right corner (heading 0 = up)."""
        ctx = self.ctx
        cx = self.width_px - 45.0
        base = self.height_px - 14.0
        tip = self.height_px - self.footer_px + 22.0
        ctx.set_source_rgb(0, 0, 0)
        ctx.set_line_width(2.5)
        ctx.move_to(cx, base)
        ctx.line_to(cx, tip + 8)
        ctx.stroke()
        ctx.move_to(cx, tip)
        ctx.line_to(cx - 7, tip + 14)
        ctx.line_to(cx + 7, tip + 14)
        ctx.close_path()
        ctx.fill()
        with self._bold():
            ctx.set_font_size(12.0)
            label = "N / map up"
            ext = ctx.text_extents(label)
            ctx.move_to(min(cx - ext.width / 2, self.width_px - ext.width - 4), tip - 5)
            ctx.show_text(label)

    def finish(self) -> None:
        """Footer furniture: scale bar, legend and up arrow."""
        self.draw_scale_bar()
        self.draw_legend()
        self.draw_north_arrow()

    # ---------------------------------------------------------------- output
    def png_bytes(self) -> bytes:
        """The picture as PNG bytes (for the web page)."""
        from mikes.render.png import encode_png

        return encode_png(self.surface)

    def save_png(self, path: str | os.PathLike[str], encoder: Any = None) -> Path:
        """Write the picture, replacing ``path`` atomically (temp file + ``os.replace``);
        ``encoder``: a :class:`~mikes.render.png.PngEncoder` kept for a picture redrawn often."""
        return save_surface_png(self.surface, path, encoder)


def save_surface_png(surface: cairo.ImageSurface, path: str | os.PathLike[str],
                     encoder: Any = None) -> Path:
    """Write any Cairo image surface as a PNG, replacing ``path`` atomically (a temp file in
    the same directory, then ``os.replace``: a reader never sees half a picture)."""
    from mikes.render.png import encode_png

    data = encoder.encode(surface) if encoder is not None else encode_png(surface)
    return write_png_bytes(data, path)


def write_png_bytes(data: bytes, path: str | os.PathLike[str]) -> Path:
    """Write encoded PNG bytes to ``path`` atomically (a temp file in the same directory, then
    ``os.replace``: a reader never sees half a picture)."""
    from mikes.errors import MikesError

    dest = Path(path)
    try:
        dest.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{dest.name}.", suffix=".tmp", dir=dest.parent)
    except OSError as exc:
        raise MikesError(f"{dest}: cannot write the picture: {exc.strerror or exc}") from None
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, dest)
    except BaseException as exc:
        if os.path.exists(tmp):
            os.unlink(tmp)
        if isinstance(exc, OSError):
            raise MikesError(f"{dest}: cannot write the picture: {exc.strerror or exc}") \
                from None
        raise
    return dest


def _words(surface: cairo.ImageSurface) -> np.ndarray:
    """The surface's pixel memory as (rows, stride) bytes, writable (call ``flush`` first)."""
    return np.ndarray((surface.get_height(), surface.get_stride()), dtype=np.uint8,
                      buffer=surface.get_data())


def _pose_xyh(pose: Any) -> tuple[float, float, float]:
    """``(x_mm, y_mm, heading_rad)`` of a Pose or a ``[x, y, heading_rad]`` sequence."""
    if hasattr(pose, "x_mm"):
        return float(pose.x_mm), float(pose.y_mm), float(pose.heading_rad)
    seq: Sequence[float] = pose
    return float(seq[0]), float(seq[1]), float(seq[2])


def _frame_note(bmap: Any) -> str:
    """Where the map's world frame is: robot.md's lower-left origin, or a ROS map's corner."""
    ox, oy = getattr(bmap, "origin_mm", (0.0, 0.0))
    if ox == 0.0 and oy == 0.0:
        return "origin lower-left, y up"
    return f"lower-left corner ({ox / 1000:g}, {oy / 1000:g}) m"


def render_map(bmap: Any, scale_px_per_m: float = 20.0, grid: bool = False,
               labels: bool = True, title: str | None = None) -> MapView:
    """The standard map picture: title, map, labels, scale bar, legend and up arrow."""
    name = Path(bmap.source).name
    view = MapView.for_map(bmap, scale_px_per_m)
    view.draw_title(
        title or f"{name} — {bmap.width_mm / 1000:.1f} m × {bmap.height_mm / 1000:.1f} m",
        (f"{len(bmap.doors)} doorways, named on the room side · " if bmap.doors else "")
        + "corridor white · " + _frame_note(bmap),
    )
    view.draw_map(bmap, grid=grid, labels=labels)
    view.finish()
    return view


def draw_trajectory_png(xy_mm, path: str | os.PathLike[str], title: str | None = None,
                        bmap: Any = None, size_px: int = 800,
                        colour: Colour | None = None) -> Path:
    """A trajectory (N, 2) mm as a PNG: on ``bmap`` if given, else on a metre grid fitted to it.

    For experiments such as the thesis's "simulated motion" printout; points in the map frame.
    """
    pts = np.asarray(xy_mm, dtype=np.float64).reshape(-1, 2)
    if bmap is not None:
        view = MapView.for_map(bmap, 20.0)
        view.draw_map(bmap, labels=True)
    else:
        lo = pts.min(axis=0) if len(pts) else np.zeros(2)
        hi = pts.max(axis=0) if len(pts) else np.ones(2)
        span = np.maximum(hi - lo, 200.0)
        pad = 0.1 * span.max()
        lo, span = lo - pad, span + 2 * pad
        scale = float(np.clip(size_px / (span.max() / 1000.0), 1.0, 2000.0))
        view = MapView(span[0], span[1], scale, margin_px=30, x0_mm=lo[0], y0_mm=lo[1])
        ctx = view.ctx
        step_mm = 1000.0 if span.max() > 1500 else 100.0
        ctx.set_source_rgb(0.85, 0.85, 0.9)
        ctx.set_line_width(1.0)
        view._grid_lines(
            np.arange(math.ceil(lo[0] / step_mm) * step_mm, lo[0] + span[0], step_mm),
            np.arange(math.ceil(lo[1] / step_mm) * step_mm, lo[1] + span[1], step_mm),
            lo[0], lo[0] + span[0], lo[1], lo[1] + span[1])
        ctx.stroke()
        view._add_legend(f"grid {step_mm / 1000:g} m", (0.85, 0.85, 0.9), "line")
    view.draw_title(title or "trajectory", f"{len(pts)} points, map frame mm, y up")
    view.draw_path(pts, colour or COLOURS["path"], width=2.5, label="trajectory")
    if len(pts):
        view.draw_points(pts, colour=colour or COLOURS["path"], size_px=5)
        sx, sy = view.to_px(pts[0, 0], pts[0, 1])
        view.ctx.set_source_rgb(0, 0, 0)
        view.ctx.new_sub_path()
        view.ctx.arc(sx, sy, 5, 0, 2 * math.pi)
        view.ctx.stroke()
        view._add_legend("start", (0, 0, 0), "pose")
    view.finish()
    return view.save_png(path)
