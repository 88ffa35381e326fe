"""A straight corridor in the lab's SVG format, for the tests (no tests here): featureless along
its length but for one door in the north wall, the look-alike case of the lab's map."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from mikes.config import Config
from mikes.geometry import Pose
from mikes.mapmodel import load_map
from mikes.mcl.sensor import refined_distance_field
from mikes.raycast import cast
from mikes.records import Scan


def corridor_svg(length_cm: int, width_cm: int, door_from_cm: int, door_to_cm: int) -> str:
    """The corridor's four walls; the north wall's part from ``door_from_cm`` to ``door_to_cm``
    is the doorway "D"."""
    lines = [(0, 0, door_from_cm, 0, None), (door_from_cm, 0, door_to_cm, 0, "D"),
             (door_to_cm, 0, length_cm, 0, None), (length_cm, 0, length_cm, width_cm, None),
             (length_cm, width_cm, 0, width_cm, None), (0, width_cm, 0, 0, None)]
    rows = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{length_cm}" height="{width_cm}">']
    for i, (x1, y1, x2, y2, door) in enumerate(lines):
        extra = f' doors="{door}"' if door else ""
        rows.append(f'<line x1="{x1}" y1="{y1}" x2="{x2}" y2="{y2}" lineId="{i}"{extra}/>')
    rows.append("</svg>")
    return "\n".join(rows)


def load_corridor(folder: Path, svg: str):
    """(default Config, the loaded map, its refined distance field) of ``svg`` written to
    ``folder``."""
    path = folder / "corridor.svg"
    path.write_text(svg, encoding="utf-8")
    cfg = Config()
    bmap = load_map(path, cfg.map, cfg.robot)
    return cfg, bmap, refined_distance_field(bmap)


def mid_y(bmap, x_mm: float, y_from_mm: float, y_to_mm: float) -> float:
    """The middle of the corridor that crosses ``x_mm`` between ``y_from_mm`` and ``y_to_mm``."""
    ys = np.arange(y_from_mm, y_to_mm, 10.0)
    inside = ys[np.asarray(bmap.contains(np.full_like(ys, x_mm), ys), dtype=bool)]
    return float(inside.mean())


def cast_scan(bmap, pose: Pose, t_s: float = 0.0) -> Scan:
    """A noise-free 720-beam scan of ``bmap`` from the lidar of a robot at ``pose`` (8 m range;
    beams that reach nothing are invalid)."""
    angles = np.arange(720) * 0.5
    ox, oy = pose.forward(Config().robot.lidar_offset_mm)
    r = cast(bmap.walls_mm, ox, oy, pose.heading_rad + np.radians(angles), 8000.0)
    valid = r < 8000.0
    return Scan(t_s, angles, np.where(valid, r, 0.0), np.zeros(len(angles), np.uint8), valid)


def tight_cloud(pose: Pose, n: int, rng: np.random.Generator) -> np.ndarray:
    """(n, 3) particles about ``pose``: σ 40 mm along x, 20 mm along y, 0.5° in heading."""
    parts = np.empty((n, 3))
    parts[:, 0] = pose.x_mm + 40.0 * rng.standard_normal(n)
    parts[:, 1] = pose.y_mm + 20.0 * rng.standard_normal(n)
    parts[:, 2] = pose.heading_rad + math.radians(0.5) * rng.standard_normal(n)
    return parts
