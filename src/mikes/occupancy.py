"""An occupancy map from laser scans taken at known poses, written as a ROS map_server map.

For a log with SLAM-corrected poses (CARMEN) the map is the log's own: every scan is laid down at
its reference pose. Per cell of ``cell_mm`` (5 cm by default) it counts *hits* (beam endpoints)
and *passes* (a beam ran through it to a farther endpoint). A cell is occupied when it was hit
at least ``min_hits`` times and at least ``occupied_ratio`` of the beams that reached it ended
there (people walking by are passed through more often than hit); free when passed and not
occupied; unknown otherwise. Beams without a return mark nothing (glass, open doors and the
laser's reach are not known).

:func:`write_ros_map` writes ``NAME.yaml`` + ``NAME.pgm`` (trinary: occupied 0, free 254, unknown
205), ``origin`` the world-frame position of the image's lower-left corner, so the map loads with
:func:`mikes.mapmodel.load_map` (``mikes map info`` / ``mikes map render``) and in ROS.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mikes.geometry import Pose
from mikes.records import Scan

PGM_OCCUPIED = 0
PGM_FREE = 254
PGM_UNKNOWN = 205


@dataclass(frozen=True, eq=False)
class OccupancyMap:
    """``cells`` (rows, cols) int8: 1 occupied, 0 free, −1 unknown; row 0 at the bottom.

    ``origin_mm`` is the world-frame position of the lower-left corner of cell (0, 0).
    """

    cells: np.ndarray
    cell_mm: float
    origin_mm: tuple[float, float]

    @property
    def width_mm(self) -> float:
        return self.cells.shape[1] * self.cell_mm

    @property
    def height_mm(self) -> float:
        return self.cells.shape[0] * self.cell_mm


def _beams_world(pose: Pose, scan: Scan) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Valid beams of ``scan`` from ``pose``: (direction x, direction y, range mm)."""
    r = np.asarray(scan.ranges_mm, dtype=np.float64)
    ok = np.isfinite(r) & (r > 0)
    if len(scan.valid) == len(r):
        ok &= np.asarray(scan.valid, dtype=bool)
    a = pose.heading_rad + np.radians(np.asarray(scan.angles_deg, dtype=np.float64)[ok])
    return np.sin(a), np.cos(a), r[ok]


def build_occupancy(poses: Sequence[Pose], scans: Sequence[Scan], cell_mm: float = 50.0,
                    margin_mm: float = 1000.0, max_pass_mm: float = 30000.0,
                    min_hits: int = 1, occupied_ratio: float = 0.3,
                    batch: int = 64) -> OccupancyMap:
    """Count hits and passes of every scan at its pose (world frame) and classify the cells.

    The map covers the poses and the endpoints with ``margin_mm`` to spare. Passes are counted
    along each beam up to ``max_pass_mm`` (every half cell, stopping a cell short of the end).
    """
    if len(poses) != len(scans) or not len(poses):
        raise ValueError("build_occupancy needs one pose per scan, and at least one")
    ends = []
    for pose, scan in zip(poses, scans, strict=True):
        dx, dy, r = _beams_world(pose, scan)
        ends.append(np.column_stack([pose.x_mm + r * dx, pose.y_mm + r * dy]))
    pts = np.vstack(ends + [np.array([[p.x_mm, p.y_mm] for p in poses])])
    lo = np.floor((pts.min(axis=0) - margin_mm) / cell_mm) * cell_mm
    hi = np.ceil((pts.max(axis=0) + margin_mm) / cell_mm) * cell_mm
    cols, rows = (int(round(v)) for v in (hi - lo) / cell_mm)
    hits = np.zeros(rows * cols, dtype=np.int64)
    passes = np.zeros(rows * cols, dtype=np.int64)
    step = cell_mm / 2.0

    def index(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        ix = np.floor((x - lo[0]) / cell_mm).astype(np.int64)
        iy = np.floor((y - lo[1]) / cell_mm).astype(np.int64)
        return iy * cols + ix

    for b0 in range(0, len(poses), batch):
        hx, hy, px, py = [], [], [], []
        for pose, scan in zip(poses[b0 : b0 + batch], scans[b0 : b0 + batch], strict=True):
            dx, dy, r = _beams_world(pose, scan)
            hx.append(pose.x_mm + r * dx)
            hy.append(pose.y_mm + r * dy)
            reach = np.minimum(r - cell_mm, max_pass_mm)
            n = np.maximum(np.floor(reach / step).astype(np.int64), 0)
            beam = np.repeat(np.arange(len(r)), n)
            k = np.arange(beam.size) - np.repeat(np.cumsum(n) - n, n)
            d = (k + 0.5) * step
            px.append(pose.x_mm + d * dx[beam])
            py.append(pose.y_mm + d * dy[beam])
        hits += np.bincount(index(np.concatenate(hx), np.concatenate(hy)),
                            minlength=rows * cols)
        if px:
            cells = index(np.concatenate(px), np.concatenate(py))
            passes += np.bincount(cells, minlength=rows * cols)
    occ = (hits >= min_hits) & (hits >= occupied_ratio * (hits + passes))
    out = np.full(rows * cols, -1, dtype=np.int8)
    out[passes > 0] = 0
    out[occ] = 1
    return OccupancyMap(out.reshape(rows, cols), float(cell_mm), (float(lo[0]), float(lo[1])))


def write_ros_map(omap: OccupancyMap, yaml_path: str | os.PathLike[str]) -> Path:
    """Write ``omap`` as a map_server YAML and a binary PGM beside it (same stem)."""
    yp = Path(yaml_path)
    yp.parent.mkdir(parents=True, exist_ok=True)
    pgm = yp.with_suffix(".pgm")
    img = np.full(omap.cells.shape, PGM_UNKNOWN, dtype=np.uint8)
    img[omap.cells == 0] = PGM_FREE
    img[omap.cells == 1] = PGM_OCCUPIED
    rows, cols = img.shape
    tmp_pgm = pgm.with_name(pgm.name + ".tmp")
    tmp_pgm.write_bytes(f"P5\n# mikes occupancy map\n{cols} {rows}\n255\n".encode()
                        + img[::-1].tobytes())
    res_m = omap.cell_mm / 1000.0
    ox, oy = (v / 1000.0 for v in omap.origin_mm)
    text = (f"image: {pgm.name}\nresolution: {_num(res_m)}\n"
            f"origin: [{_num(ox)}, {_num(oy)}, 0.0]\nnegate: 0\noccupied_thresh: 0.65\n"
            "free_thresh: 0.196\nmode: trinary\n")
    tmp_yaml = yp.with_name(yp.name + ".tmp")
    tmp_yaml.write_text(text, encoding="utf-8")
    os.replace(tmp_pgm, pgm)
    os.replace(tmp_yaml, yp)
    return yp


def _num(v: float) -> str:
    """A float written exactly enough for YAML (no exponent surprises for map_server)."""
    if not math.isfinite(v):
        raise ValueError(f"not a finite number: {v}")
    return f"{v:.6f}".rstrip("0").rstrip(".") if v != 0 else "0.0"
