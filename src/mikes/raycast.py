"""Vectorised ray casting against wall segments: the simulator's lidar and the beam model.

A ray starts at ``(ox, oy)`` (mm, map frame) and points along the map direction ``a`` (radians
clockwise from map up), i.e. along ``(sin a, cos a)``. Its range is the distance to the nearest
wall segment it crosses, or ``max_range_mm`` when it crosses none within that range.

Method: the ray ``p + t·d`` meets the segment ``q + u·s`` where ``t = (q−p)×s / d×s`` and
``u = (q−p)×d / d×s``; a hit needs ``t ≥ 0`` and ``0 ≤ u ≤ 1``. All rays × segments of a chunk
are computed at once in float64. Rays are grouped by where they start (cells of half the max
range); each group only tests the segments whose bounding box comes within ``max_range_mm`` of
its origins and is cut into chunks, so memory stays bounded and a short-range lidar in a big
building is cheap.
"""

from __future__ import annotations

import numpy as np

#: Upper bound on rays × segments evaluated at once (float64 temporaries of this many elements).
CHUNK_ELEMENTS = 1 << 20


def cast(
    walls_mm: np.ndarray,
    ox,
    oy,
    angles_rad,
    max_range_mm: float,
) -> np.ndarray:
    """Ranges (mm) from the origins along the angles to the nearest wall, ``max_range_mm`` if none.

    Parameters
    ----------
    walls_mm : (K, 4) array of segments ``x1, y1, x2, y2`` in mm (map frame).
    ox, oy : ray origins in mm; scalars or arrays broadcastable with ``angles_rad``.
    angles_rad : ray directions, radians clockwise from map up (+y).
    max_range_mm : the range returned for rays that hit nothing closer.

    Returns
    -------
    float64 array of the broadcast shape of ``ox, oy, angles_rad``.
    """
    walls = np.asarray(walls_mm, dtype=np.float64).reshape(-1, 4)
    ox_b, oy_b, ang_b = np.broadcast_arrays(
        np.asarray(ox, dtype=np.float64),
        np.asarray(oy, dtype=np.float64),
        np.asarray(angles_rad, dtype=np.float64),
    )
    shape = ang_b.shape
    px = ox_b.ravel()
    py = oy_b.ravel()
    ang = ang_b.ravel()
    n = ang.size
    out = np.full(n, float(max_range_mm), dtype=np.float64)
    if n == 0 or walls.shape[0] == 0:
        return out.reshape(shape)

    dx = np.sin(ang)
    dy = np.cos(ang)
    qx, qy = walls[:, 0], walls[:, 1]
    sx, sy = walls[:, 2] - walls[:, 0], walls[:, 3] - walls[:, 1]
    wx_lo = np.minimum(walls[:, 0], walls[:, 2])
    wx_hi = np.maximum(walls[:, 0], walls[:, 2])
    wy_lo = np.minimum(walls[:, 1], walls[:, 3])
    wy_hi = np.maximum(walls[:, 1], walls[:, 3])

    # Group rays by the cell (half the max range) their origin is in; each group only tests the
    # segments whose bounding box comes within max range of the group's origins.
    cell = max(float(max_range_mm) / 2.0, 1.0)
    if n > 1 and (np.ptp(px) > cell or np.ptp(py) > cell):
        key = np.floor(px / cell) * 1e6 + np.floor(py / cell)
        order = np.argsort(key, kind="stable")
        cuts = np.flatnonzero(np.diff(key[order])) + 1
        groups = np.split(order, cuts)
    else:
        groups = [np.arange(n)]

    for group in groups:
        gx, gy = px[group], py[group]
        lo_x, hi_x = gx.min() - max_range_mm, gx.max() + max_range_mm
        lo_y, hi_y = gy.min() - max_range_mm, gy.max() + max_range_mm
        near = np.flatnonzero((wx_hi >= lo_x) & (wx_lo <= hi_x)
                              & (wy_hi >= lo_y) & (wy_lo <= hi_y))
        if near.size == 0:
            continue
        size = max(1, CHUNK_ELEMENTS // near.size)
        for start in range(0, group.size, size):
            idx = group[start : start + size]
            out[idx] = _cast_chunk(px[idx], py[idx], dx[idx], dy[idx], qx[near], qy[near],
                                   sx[near], sy[near], max_range_mm)
    return out.reshape(shape)


def _cast_chunk(px, py, dx, dy, qx, qy, sx, sy, max_range_mm: float) -> np.ndarray:
    """Nearest hit distance for R rays against S segments (all (R,) and (S,) float64 arrays)."""
    wx = qx[None, :] - px[:, None]  # (R, S): vector from ray origin to segment start
    wy = qy[None, :] - py[:, None]
    denom = dx[:, None] * sy[None, :] - dy[:, None] * sx[None, :]
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / denom
        t = (wx * sy[None, :] - wy * sx[None, :]) * inv
        u = (wx * dy[:, None] - wy * dx[:, None]) * inv
    hit = (denom != 0.0) & (t >= 0.0) & (u >= 0.0) & (u <= 1.0)
    t = np.where(hit, t, np.inf)
    best = t.min(axis=1)
    return np.minimum(best, max_range_mm)
