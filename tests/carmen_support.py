"""Synthetic CARMEN logs for the tests: a room with a block in it, in a ROS world frame whose
origin is far from (0, 0), scanned by ray casting (mikes.raycast) from a path through it."""

from __future__ import annotations

import gzip
import math
from pathlib import Path

import numpy as np

from mikes.raycast import cast

#: Walls (metres, world frame): a 10 × 6 m room at x −13…−3, y 20…26, and a 2 × 1 m block.
ROOM_M = [(-13, 20, -3, 20), (-3, 20, -3, 26), (-3, 26, -13, 26), (-13, 26, -13, 20),
          (-9, 22, -7, 22), (-7, 22, -7, 23), (-7, 23, -9, 23), (-9, 23, -9, 22)]


def room_walls_mm() -> np.ndarray:
    return np.asarray(ROOM_M, dtype=np.float64) * 1000.0


def path_poses(n: int = 60) -> np.ndarray:
    """(n, 3) CARMEN poses [x_m, y_m, theta_rad]: a loop around the block, theta along travel."""
    t = np.linspace(0.0, 2.0 * math.pi, n, endpoint=False)
    x = -8.0 + 3.5 * np.cos(t)
    y = 22.5 + 1.8 * np.sin(t)
    theta = np.arctan2(1.8 * np.cos(t), -3.5 * np.sin(t))
    return np.column_stack([x, y, theta])


def flaser_ranges(pose_m, n_beams: int = 181, max_m: float = 50.0) -> np.ndarray:
    """Ranges (m) of a FLASER scan from the CARMEN pose: beams −90…+90° counter-clockwise."""
    x, y, th = pose_m
    step = math.pi / 180.0 if n_beams in (180, 181) else math.pi / (n_beams - 1)
    ccw = th - math.pi / 2.0 + step * np.arange(n_beams)
    r = cast(room_walls_mm(), x * 1000.0, y * 1000.0, math.pi / 2.0 - ccw, max_m * 1000.0)
    return np.minimum(r / 1000.0, max_m)


def flaser_line(pose_m, t_s: float, ranges_m) -> str:
    x, y, th = pose_m
    rs = " ".join(f"{v:.3f}" for v in ranges_m)
    return (f"FLASER {len(ranges_m)} {rs} {x:.6f} {y:.6f} {th:.6f} {x:.6f} {y:.6f} {th:.6f} "
            f"{t_s:.6f} testhost {t_s:.6f}")


def write_log(path: Path, poses_m: np.ndarray | None = None, compress: bool = True,
              period_s: float = 0.5) -> Path:
    poses_m = path_poses() if poses_m is None else poses_m
    lines = ["# synthetic log", "PARAM robot_front_laser_max 50 nohost 0"]
    for i, p in enumerate(poses_m):
        lines.append(f"ODOM 0 0 0 0 0 0 {i * period_s:.6f} testhost {i * period_s:.6f}")
        lines.append(flaser_line(p, 100.0 + i * period_s, flaser_ranges(p)))
    text = "\n".join(lines) + "\n"
    if compress:
        with gzip.open(path, "wt") as f:
            f.write(text)
    else:
        path.write_text(text)
    return path
