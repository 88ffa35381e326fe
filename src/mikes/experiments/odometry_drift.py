"""Experiment 6.1.2, driving on odometry only: how far the odometry drifts from the truth.

The simulated robot starts at a known pose (the odometry is set to it) and wanders with the
NAVIGATION helper's :class:`~mikes.navigation.driver.Driver` toward the most open direction (the
thesis: drive forward, avoid obstacles and walls). The true and the odometry trajectories are
drawn on the map; the drift (position and heading error of the odometry) is reported per run at
every ``--report-m`` metres of travel, as JSON.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from mikes.experiments.shared import STEP_S, errors, open_heading, start_pose
from mikes.odometry import Odometry


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--runs", type=int, default=5, help="number of seeded runs")
    parser.add_argument("--seed", type=int, default=1, help="seed of the first run")
    parser.add_argument("--travel-m", type=float, default=40.0, help="travel per run")
    parser.add_argument("--report-m", type=float, default=10.0, help="report drift every")


def run(args: argparse.Namespace, config) -> int:
    from mikes.mapmodel import load_map
    from mikes.navigation.driver import Driver
    from mikes.render import MapView
    from mikes.sim.lockstep import LockstepSim

    bmap = load_map(config.map.path, config.map, config.robot)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    runs = []
    for i in range(args.runs):
        seed = args.seed + i
        rng = np.random.default_rng(seed)
        start = start_pose(bmap, rng)
        sim = LockstepSim(bmap, config, seed, start, through_codecs=False)
        odo = Odometry(config.robot, config.odometry, start=start)
        driver = Driver(config.driver, config.robot, config.safety)
        true_xy, odo_xy, marks = [], [], []
        next_mark = args.report_m
        while odo.distance_mm < 1000 * args.travel_m and sim.t_s < 900:
            statuses, scans = sim.advance(STEP_S)
            for s in statuses:
                odo.update(s)
            true = sim.true_pose
            true_xy.append((true.x_mm, true.y_mm))
            odo_xy.append((odo.pose.x_mm, odo.pose.y_mm))
            if odo.distance_mm >= 1000 * next_mark:
                pe, he = errors(odo.pose, true)
                marks.append({"travel_m": round(next_mark, 1), "position_drift_mm": round(pe),
                              "heading_drift_deg": round(he, 2)})
                next_mark += args.report_m
            for scan in scans:
                sim.send(driver.step(open_heading(scan, odo.pose), odo.pose, scan,
                                     t_s=sim.t_s))
        pe, he = errors(odo.pose, sim.true_pose)
        runs.append({"seed": seed, "travel_m": round(odo.distance_mm / 1000, 1),
                     "final_position_drift_mm": round(pe), "final_heading_drift_deg":
                     round(he, 2), "drift": marks, "contacts": sim.contacts})
        print(f"\r6.1.2: run {i + 1}/{args.runs}: drift {pe:.0f} mm {he:.1f}° after "
              f"{odo.distance_mm / 1000:.1f} m", file=sys.stderr, flush=True)
        view = MapView.for_map(bmap, 20.0)
        view.draw_title(f"6.1.2 driving on odometry only — seed {seed}",
                        "true trajectory green · odometry red")
        view.draw_map(bmap, labels=False)
        view.draw_path(np.array(true_xy), (0.0, 0.6, 0.2), label="true")
        view.draw_path(np.array(odo_xy), (0.85, 0.1, 0.1), width=1.5, label="odometry")
        view.finish()
        view.save_png(out / f"6.1.2_run{seed}.png")
    drifts = [r["final_position_drift_mm"] for r in runs]
    per_m = [r["final_position_drift_mm"] / max(r["travel_m"], 1e-9) for r in runs]
    print(json.dumps({"experiment": "6.1.2", "runs": runs,
                      "final_position_drift_mm_median": float(np.median(drifts)),
                      "drift_mm_per_m_median": round(float(np.median(per_m)), 1),
                      "final_heading_drift_deg_median": float(np.median(
                          [r["final_heading_drift_deg"] for r in runs])),
                      "note": "odometry alone drifts without bound; compare 6.1.4"}))
    return 0
