"""Offline localization of a recording: odometry and MCL fed as the daemon feeds them.

``mikes replay FILE --localize`` decodes a ``mikes record`` file (:func:`mikes.recording.replay`)
and runs :func:`localize`: every base status line goes into :class:`~mikes.odometry.Odometry` in
time order (a counter reset or a reconnect of the board is a discontinuity, as in the link);
each lidar scan is paired with ``Odometry.pose_at(scan.t_s)``, the odometry at the scan's own
time stamp, and given to the filter with the newest compass reading not after it. The filter
starts the way the daemon's does (``daemon.localize_from``: around ``start_pose`` with
``daemon.start_spread_*``, or globally) with the config's seed, so a replay repeats exactly.
This is how the filter is tuned on recordings of the real robot without driving it again.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mikes.geometry import Pose


@dataclass(frozen=True)
class Update:
    """One scan through the filter: what it believed afterwards (map frame)."""

    t_s: float
    updated: bool  # False: skipped (the robot had not moved enough)
    x_mm: float
    y_mm: float
    heading_deg: float
    localized: bool
    spread_mm: float
    spread_deg: float
    particles: int
    odom_x_mm: float
    odom_y_mm: float
    odom_heading_deg: float
    update_ms: float


def localize(statuses: list[Any], scans: list[Any], bmap, config,
             events: list[tuple[float, str, str]] = (),
             commands: list[tuple[float, Any]] = ()) -> list[Update]:
    """Odometry + MCL over decoded status lines and scans (see the module docstring)."""
    from mikes.mcl import Mcl
    from mikes.odometry import Odometry, OdometryDelta

    rng = np.random.default_rng(config.seed)
    mcl = Mcl(bmap, config.mcl, config.robot, rng)
    dp = config.daemon
    sp = config.start_pose
    start = Pose.from_deg(sp.x_mm, sp.y_mm, sp.heading_deg)
    first_compass = statuses[0].compass_deg if statuses else None
    if dp.localize_from == "global" or not bmap.contains(start.x_mm, start.y_mm):
        mcl.init_global(compass_deg=first_compass)
    else:
        mcl.init_pose(start, dp.start_spread_mm, dp.start_spread_deg)
    odo = Odometry(config.robot, config.odometry)
    from mikes.records import ResetCounters

    # The counters jump where the link knows it: a (re)opened port, an @R it sent.
    jumps = sorted([t for t, dev, text in events if dev == "base" and text.startswith("open ")]
                   + [t for t, cmd in commands if isinstance(cmd, ResetCounters)])
    out: list[Update] = []
    si = 0
    compass = None
    prev: Pose | None = None
    for scan in sorted(scans, key=lambda s: s.t_s):
        while si < len(statuses) and statuses[si].t_s <= scan.t_s:
            st = statuses[si]
            jumped = si > 0 and any(statuses[si - 1].t_s < t <= st.t_s for t in jumps)
            odo.update(st, discontinuity=jumped)
            compass = st.compass_deg
            si += 1
        if si == 0:
            continue  # no odometry yet: the daemon waits for the base board too
        now = odo.pose_at(scan.t_s)
        t0 = time.perf_counter()
        if prev is not None:
            mcl.predict(OdometryDelta.between(prev, now))
        prev = now
        used = mcl.update(scan, compass_deg=compass)
        e = mcl.estimate()
        dt = time.perf_counter() - t0
        out.append(Update(
            t_s=round(float(scan.t_s), 6), updated=bool(used), x_mm=round(e.pose.x_mm, 1),
            y_mm=round(e.pose.y_mm, 1), heading_deg=round(e.pose.heading_deg, 2),
            localized=bool(e.localized), spread_mm=round(float(e.spread_mm), 1),
            spread_deg=round(float(e.spread_deg), 2), particles=int(e.n_particles),
            odom_x_mm=round(now.x_mm, 1), odom_y_mm=round(now.y_mm, 1),
            odom_heading_deg=round(now.heading_deg, 2), update_ms=round(dt * 1e3, 3)))
    return out


def summarise(updates: list[Update]) -> dict[str, Any]:
    """Counts and times of a replay (what ``--localize`` prints and writes)."""
    used = [u for u in updates if u.updated]
    ms = np.array([u.update_ms for u in used]) if used else np.zeros(0)
    first = next((u for u in updates if u.localized), None)
    last = updates[-1] if updates else None
    return {
        "scans": len(updates), "updates": len(used),
        "localized_fraction": round(sum(u.localized for u in used) / len(used), 3) if used
        else 0.0,
        "first_localized_t_s": first.t_s if first else None,
        "final_pose": ({"x_mm": last.x_mm, "y_mm": last.y_mm, "heading_deg": last.heading_deg,
                        "localized": last.localized} if last else None),
        "update_ms": {"median": round(float(np.median(ms)), 2) if len(ms) else None,
                      "p95": round(float(np.quantile(ms, 0.95)), 2) if len(ms) else None},
    }


def write_outputs(updates: list[Update], summary: dict[str, Any], bmap, out_dir: Path,
                  stem: str) -> dict[str, Path]:
    """``STEM-updates.jsonl`` (one JSON object per scan), ``STEM-summary.json`` and
    ``STEM-trajectory.png`` (map, estimated and odometry paths) in ``out_dir``."""
    from mikes.render.mapview import MapView

    out_dir.mkdir(parents=True, exist_ok=True)
    paths = {"updates": out_dir / f"{stem}-updates.jsonl",
             "summary": out_dir / f"{stem}-summary.json",
             "png": out_dir / f"{stem}-trajectory.png"}
    tmp = paths["updates"].with_name(paths["updates"].name + ".tmp")
    tmp.write_text("".join(json.dumps(asdict(u)) + "\n" for u in updates), encoding="utf-8")
    os.replace(tmp, paths["updates"])
    tmp = paths["summary"].with_name(paths["summary"].name + ".tmp")
    tmp.write_text(json.dumps(summary, indent=1) + "\n", encoding="utf-8")
    os.replace(tmp, paths["summary"])
    view = MapView.for_map(bmap, 20.0)
    view.draw_map(bmap, labels=False)
    est = np.array([[u.x_mm, u.y_mm] for u in updates]) if updates else np.zeros((0, 2))
    if updates:
        # odometry drawn from the first estimate, to compare shapes
        o = np.array([[u.odom_x_mm, u.odom_y_mm] for u in updates])
        view.draw_path(o - o[0] + est[0], (0.6, 0.6, 0.6), width=1.5,
                       label="odometry (from the first estimate)")
        view.draw_path(est, (0.0, 0.45, 0.85), width=2.0, label="MCL estimate")
        loc = np.array([u.localized for u in updates])
        if loc.any():
            view.draw_points(est[loc], colour=(0.0, 0.6, 0.2), size_px=4, label="localized")
        u = updates[-1]
        view.draw_pose(Pose.from_deg(u.x_mm, u.y_mm, u.heading_deg), label="last estimate")
    view.draw_title(f"{stem}: replay through odometry and MCL",
                    f"{len(updates)} scans, map frame, y up")
    view.finish()
    view.save_png(paths["png"])
    return paths
