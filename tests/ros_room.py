"""A hand-made ROS map_server map (YAML + PGM) whose world frame is far from (0, 0): the room of
``carmen_support`` (10 × 6 m at x −13…−3, y 20…26 m, a 2 × 1 m block in it) with a doorway
``lab`` in its east wall, drawn at 5 cm per pixel with the image's lower-left corner at the ROS
``origin`` (−14, 19) m."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from carmen_support import room_walls_mm

from mikes.mapmodel import segment_distance

ORIGIN_M = (-14.0, 19.0)
RES_M = 0.05
SIZE_PX = (240, 160)  # 12 × 8 m
#: The doorway (world metres) in the east wall; its goal point lies west of it in the room.
DOOR_M = (-3.0, 24.4, -3.0, 25.4)


def write_ros_room(folder: Path, name: str = "room") -> Path:
    """Write ``NAME.yaml`` + ``NAME.pgm`` into ``folder``; returns the YAML's path."""
    cols, rows = SIZE_PX
    x = (ORIGIN_M[0] + (np.arange(cols) + 0.5) * RES_M) * 1000.0
    y = (ORIGIN_M[1] + (np.arange(rows) + 0.5) * RES_M) * 1000.0
    gx, gy = np.meshgrid(x, y)  # row 0 at the bottom (y up)
    pts = np.column_stack([gx.ravel(), gy.ravel()])
    wall = (segment_distance(pts, room_walls_mm()) <= 0.75 * RES_M * 1000.0).reshape(rows, cols)
    inside_room = (gx > -13000) & (gx < -3000) & (gy > 20000) & (gy < 26000)
    in_block = (gx > -9000) & (gx < -7000) & (gy > 22000) & (gy < 23000)
    img = np.full((rows, cols), 205, dtype=np.uint8)  # unknown
    img[inside_room & ~in_block] = 254
    img[wall] = 0
    pgm = folder / f"{name}.pgm"
    pgm.write_bytes(f"P5\n{cols} {rows}\n255\n".encode() + img[::-1].tobytes())
    d = ", ".join(f"{v:g}" for v in DOOR_M)
    path = folder / f"{name}.yaml"
    path.write_text(f"image: {name}.pgm\nresolution: {RES_M}\norigin: [{ORIGIN_M[0]:g}, "
                    f"{ORIGIN_M[1]:g}, 0.0]\nnegate: 0\noccupied_thresh: 0.65\n"
                    f"free_thresh: 0.196\ndoors:\n  - {{name: lab, segment: [{d}]}}\n",
                    encoding="utf-8")
    return path


def write_ros_from_map(bmap, folder: Path, origin_m: tuple[float, float],
                       name: str = "model") -> Path:
    """An SVG-loaded map drawn as a ROS map at 5 cm whose image corner lies at ``origin_m``:
    the same building, its world frame shifted by the origin (free = corridor, occupied = the
    wall cells of the map's distance field, the rest unknown)."""
    res_mm = 50.0
    cols, rows = int(np.ceil(bmap.width_mm / res_mm)), int(np.ceil(bmap.height_mm / res_mm))
    gx, gy = np.meshgrid((np.arange(cols) + 0.5) * res_mm, (np.arange(rows) + 0.5) * res_mm)
    img = np.full((rows, cols), 205, dtype=np.uint8)
    img[bmap.contains(gx, gy)] = 254
    img[bmap.distance.lookup(gx, gy) <= 0.75 * res_mm] = 0
    (folder / f"{name}.pgm").write_bytes(f"P5\n{cols} {rows}\n255\n".encode()
                                        + img[::-1].tobytes())
    path = folder / f"{name}.yaml"
    path.write_text(f"image: {name}.pgm\nresolution: {res_mm / 1000.0}\norigin: "
                    f"[{origin_m[0]:g}, {origin_m[1]:g}, 0.0]\nnegate: 0\n"
                    "occupied_thresh: 0.65\nfree_thresh: 0.196\n", encoding="utf-8")
    return path
