"""Helpers the simulated experiments share: the lockstep step, random start poses, pose errors
and a wandering heading."""

from __future__ import annotations

import math

import numpy as np

from mikes.geometry import Pose, wrap_angle

#: One board loop: each step yields at most one status line and one scan, in time order, so
#: the odometry is exactly at the scan's time when the scan is used.
STEP_S = 0.02


def open_heading(scan, pose: Pose) -> float:
    """Map heading of the most open direction within ±100° of the front (wandering)."""
    a = np.radians(np.asarray(scan.angles_deg))
    r = np.where(np.asarray(scan.valid, dtype=bool) & (scan.ranges_mm > 0),
                 np.asarray(scan.ranges_mm), 8000.0)
    cand = np.radians(np.arange(-100, 101, 10))
    rel = wrap_angle(a[None, :] - cand[:, None])
    near = np.abs(rel) < math.radians(12)
    score = np.where(near, np.minimum(r[None, :], 5000.0), np.nan)
    with np.errstate(all="ignore"):
        mean = np.nanmean(score, axis=1)
    mean = np.nan_to_num(mean, nan=0.0) - 8.0 * np.degrees(np.abs(cand))  # prefer straight on
    return float(wrap_angle(pose.heading_rad + cand[int(np.argmax(mean))]))


def start_pose(bmap, rng: np.random.Generator, clearance_mm: float = 500.0) -> Pose:
    """A random corridor pose at least ``clearance_mm`` from every wall."""
    while True:
        xy = bmap.sample_free(1, rng)[0]
        if bmap.distance.lookup(xy[0], xy[1]) >= clearance_mm:
            return Pose(float(xy[0]), float(xy[1]), float(rng.uniform(-math.pi, math.pi)))


def errors(est_pose: Pose, true: Pose) -> tuple[float, float]:
    return (math.hypot(est_pose.x_mm - true.x_mm, est_pose.y_mm - true.y_mm),
            abs(math.degrees(wrap_angle(est_pose.heading_rad - true.heading_rad))))


def true_odometry_error(world) -> dict[str, float]:
    """The simulated world's own odometry error, in the calibration's terms
    (:mod:`mikes.mcl.calibration`): travel scale, heading drift per metre, turn scale."""
    nominal = world.robot.wheel_perimeter_mm / 360.0
    left, right = (float(v) / nominal - 1.0 for v in world.wheel_mm_per_deg)
    slip = world.p.turn_slip_bias_frac
    return {"scale": 1.0 + 0.5 * (left + right),
            "drift_deg_per_m": math.degrees((left - right) * (1.0 - slip)
                                            / world.robot.wheel_base_mm * 1000.0),
            "turn_scale": (1.0 + 0.5 * (left + right)) * (1.0 - slip)}


_LOADED: dict = {}


def loaded_map(config, map_path) -> tuple:
    """The map at ``map_path`` and its MCL distance field, loaded once per process (the
    experiments' worker processes run many seeds on one map)."""
    if map_path not in _LOADED:
        from mikes.mapmodel import load_map
        from mikes.mcl.sensor import refined_distance_field

        bmap = load_map(map_path, config.map, config.robot)
        _LOADED[map_path] = (bmap, refined_distance_field(bmap))
    return _LOADED[map_path]
