#!/usr/bin/env python3
"""Regenerate tests/fixtures/recordings/: short recordings of both links against the emulators.

    .venv/bin/python scripts/record_fixtures.py [--out DIR]

- ``driving.rec``: about 3 s of both links while the robot drives forward (@V 150 150), turns
  in place (@V 120-120), stops (@S) and zeroes its counters (@R), the lidar in express mode;
- ``static_scan.rec``: about 1.5 s standing still, the lidar in standard mode;
- ``unplug.rec``: driving forward, both devices unplugged for 0.6 s and plugged back in (the
  base board rebooted: counters and clock restart), the links reconnecting.

Beside each, ``NAME.truth.json``: the simulator's true pose every 20 ms on the recording's clock
(what ``mikes replay --localize`` is checked against).

Each file stays well under 300 kB. The world is seeded (config seed), but the recordings depend
on real-time scheduling, so regenerating gives similar, not identical, bytes.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

from mikes.commands.record_cmd import capture  # noqa: E402
from mikes.geometry import Pose  # noqa: E402
from mikes.params import Config  # noqa: E402
from mikes.records import ResetCounters, Stop, Velocity  # noqa: E402

START = Pose.from_deg(23500.0, 41780.0, 90.0)  # north corridor, facing east


def config(scan_mode: str) -> Config:
    c = Config()
    return dataclasses.replace(
        c, lidar=dataclasses.replace(c.lidar, spinup_s=0.3, scan_mode=scan_mode))


SIM = {"pose": START, "lidar_options": {"spinup_s": 0.3}}


def send(cmd):
    return lambda ctx: ctx.base_link.send(cmd)


def unplug(ctx) -> None:
    ctx.sim.base.unplug()
    ctx.sim.lidar.unplug()


def replug(ctx) -> None:
    ctx.sim.base.replug(reset=True)
    ctx.sim.lidar.replug()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default=str(ROOT / "tests/fixtures/recordings"))
    ap.add_argument("names", nargs="*", help="only these files (default: all)")
    args = ap.parse_args()
    logging.basicConfig(level=logging.ERROR)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    jobs = {
        "driving.rec": (config("express"), 3.2, [
            (0.1, send(Velocity(150, 150))), (1.6, send(Velocity(120, -120))),
            (2.4, send(Stop())), (3.0, send(ResetCounters()))]),
        "static_scan.rec": (config("standard"), 1.5, []),
        "unplug.rec": (config("express"), 3.0, [
            (0.1, send(Velocity(150, 150))), (0.8, unplug), (1.4, replug)]),
    }
    for name, (cfg, seconds, actions) in jobs.items():
        if args.names and name not in args.names:
            continue
        path = out / name
        stats = capture(cfg, path, seconds, sim=True, actions=actions, sim_options=SIM,
                        wait_for_data_s=5.0, truth_every_s=0.02)
        truth = path.with_suffix(".truth.json")
        truth.write_text(json.dumps({
            "about": "the simulator's true pose while recording " + name + ", map frame",
            "columns": ["t_s", "x_mm", "y_mm", "heading_rad"],
            "poses": [[round(v, 6) for v in row] for row in stats["truth"]]}) + "\n")
        print(f"{path}: {path.stat().st_size} bytes, {stats['records']} chunks; "
              f"base {stats['base']['statuses']} statuses, lidar {stats['lidar']['scans']} scans")
    return 0


if __name__ == "__main__":
    sys.exit(main())
