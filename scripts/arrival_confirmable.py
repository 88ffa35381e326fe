#!/usr/bin/env python3
"""Which doors can the arrival check confirm? One simulated scan at each door's goal point,
the robot facing along the door's wall, matched by :class:`mikes.navigation.arrival.ArrivalChecker`.

Usage: ``python scripts/arrival_confirmable.py [MAP]`` (default: the config's map). Prints one
line per door (confirmed or not, the scan's offset and spread along the corridor) and the count.
"""

from __future__ import annotations

import math
import sys

from mikes.config import Config
from mikes.geometry import Pose
from mikes.mapmodel import load_map
from mikes.mcl.sensor import refined_distance_field
from mikes.navigation.arrival import ArrivalChecker, along_direction_rad
from mikes.sim.lockstep import LockstepSim


def main() -> int:
    cfg = Config()
    path = sys.argv[1] if len(sys.argv) > 1 else cfg.map.path
    bmap = load_map(path, cfg.map, cfg.robot)
    checker = ArrivalChecker(bmap, cfg.follower, cfg.mcl, cfg.robot, refined_distance_field(bmap))
    confirmed = 0
    for i, door in enumerate(bmap.doors):
        along = along_direction_rad(door)
        pose = Pose(float(door.goal_mm[0]), float(door.goal_mm[1]), math.pi / 2 - along)
        sim = LockstepSim(bmap, cfg, 7 + i, pose, through_codecs=False)
        _, scans = sim.advance(0.35)
        check = checker.check(pose, scans[-1], along)
        confirmed += check.confirmed
        print(f"{door.name:8s} {'confirmed' if check.confirmed else 'no       '} "
              f"{check.offset_mm:+6.0f} mm ± {check.sigma_mm:4.0f} mm along the corridor")
    print(f"{path}: {confirmed} of {len(bmap.doors)} doors confirmed from one scan at the goal")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
