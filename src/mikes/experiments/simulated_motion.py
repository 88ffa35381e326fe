"""Experiment 6.1.1, simulated motion: odometry on a fixed tick sequence, printed per step.

The thesis's printout (ch. 7.1.1) is reproduced by the default tick steps
``30,30 30,30 74,-74 30,30 75,-75 30,30 74,-74 30,30`` (30 ticks of both wheels ≈ 102.71 mm; 74
and 75 ticks in place ≈ 89.33° and 90.53° right turns). Prints the lines, then one JSON object
with the poses and how far they are from the thesis's printed values.
"""

from __future__ import annotations

import argparse
import json
import math
import re
from pathlib import Path

from mikes.odometry import THESIS_TICKS, Odometry, format_pose_line, parse_tick_steps

#: The printout of ch. 7.1.1 (x mm, y mm, heading deg), step by step.
THESIS_POSES = [
    (0.00, 102.71, 0.00), (0.00, 205.42, 0.00), (0.00, 205.42, 89.33), (102.70, 206.62, 89.33),
    (102.70, 206.62, 179.86), (102.95, 103.91, 179.86), (102.95, 103.91, 269.19),
    (0.25, 102.46, 269.19),
]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--ticks", default=THESIS_TICKS, help='tick steps "L,R L,R ..."')


def run(args: argparse.Namespace, config) -> int:
    odo = Odometry(config.robot)
    poses = []
    for n, (left, right) in enumerate(parse_tick_steps(args.ticks)):
        odo.step(left, right)
        line = format_pose_line(n, odo.pose)
        print(line)
        poses.append([float(v) for v in re.findall(r"-?\d+\.\d+", line.split(":")[1])])
    metrics: dict = {"experiment": "6.1.1", "ticks": args.ticks, "poses": poses}
    if args.ticks == THESIS_TICKS:
        metrics["max_abs_diff_to_thesis_mm"] = max(
            max(abs(a[0] - b[0]), abs(a[1] - b[1])) for a, b in zip(poses, THESIS_POSES,
                                                                     strict=True))
        metrics["max_abs_diff_to_thesis_deg"] = max(
            abs(math.remainder(a[2] - b[2], 360)) for a, b in zip(poses, THESIS_POSES,
                                                                  strict=True))
    png = _draw(poses, Path(args.out))
    if png:
        metrics["png"] = png
    print(json.dumps(metrics))
    return 0


def _draw(poses: list[list[float]], out: Path) -> str | None:
    """The trajectory as a PNG with the MAP helper's primitives (skipped if not available)."""
    try:
        from mikes.render import draw_trajectory_png
    except ImportError:
        return None
    out.mkdir(parents=True, exist_ok=True)
    path = out / "6.1.1_simulated_motion.png"
    draw_trajectory_png([(0.0, 0.0)] + [(p[0], p[1]) for p in poses], path)
    return str(path)
