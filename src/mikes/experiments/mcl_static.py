"""Experiment 6.1.3, MCL without motion: the filter iterates on scans of a robot standing still.

At each place the filter starts global (uniform over the corridor, headings from the compass)
and is updated ``--iterations`` times with fresh scans (``force``: the robot does not move).
The strongest hypotheses are then compared with the true place. As in the thesis, one place
is given with its look-alike (``--pair``: two poses whose surroundings look nearly the same);
the expectation there is that the top hypotheses sit at the true place and at the look-alike,
and nowhere else.

Places are ``x,y,heading_deg`` triples; the default pair was found on the bundled pavilion map
by :func:`find_lookalike` (scan similarity under the likelihood field). Prints JSON, writes one
PNG per place.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from mikes.geometry import Pose


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--places", nargs="*", default=None,
                        help="x,y,heading_deg places (default: --random seeded corridor poses)")
    parser.add_argument("--random", type=int, default=4,
                        help="number of seeded random places when --places is not given")
    parser.add_argument("--pair", default="auto",
                        help='"x,y,h x,y,h": a place and its look-alike, or "auto" (search)')
    parser.add_argument("--iterations", type=int, default=60, help="updates per place")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--top", type=int, default=5, help="hypotheses reported per place")


def parse_place(text: str) -> Pose:
    x, y, h = (float(v) for v in text.split(","))
    return Pose.from_deg(x, y, h)


def find_lookalike(bmap, config, rng: np.random.Generator, mcl_field,
                   candidates: int = 150) -> tuple[Pose, Pose]:
    """A place and its look-alike: two poses more than 3 m apart whose simulated scans score
    nearly the same at each other's pose under the likelihood field, while every other
    candidate place scores clearly worse (a pair, not a whole family of look-alikes).

    Candidates are seeded corridor poses at least 700 mm from walls, headings along the map
    axes; each is scored against all candidates with its own scan.
    """
    from mikes.experiments.shared import start_pose
    from mikes.mcl import Mcl
    from mikes.sim.lockstep import LockstepSim

    mcl = Mcl(bmap, config.mcl, config.robot, rng, mcl_field)
    poses = []
    for i in range(candidates):
        p = start_pose(bmap, rng, 700.0)
        poses.append(Pose(p.x_mm, p.y_mm, (i % 4) * math.pi / 2))
    # Every corridor point on a 250 mm lattice is a possible look-alike.
    x0, y0, x1, y1 = bmap.bounds_mm
    gx, gy = np.meshgrid(np.arange(x0 + 125.0, x1, 250.0), np.arange(y0 + 125.0, y1, 250.0))
    grid = np.column_stack([gx.ravel(), gy.ravel()])
    grid = grid[bmap.contains(grid[:, 0], grid[:, 1])]
    best = None
    for i, pose in enumerate(poses):
        sim = LockstepSim(bmap, config, 1000 + i, pose, through_codecs=False)
        _, scans = sim.advance(0.3)
        beams = mcl.beams(scans[-1])
        own = float(mcl.sensor.log_likelihood(pose.as_array()[None], beams, coarse=False)[0])
        cand = np.column_stack([grid, np.full(len(grid), pose.heading_rad)])
        ll = mcl.sensor.log_likelihood(cand, beams, coarse=False)
        far = np.hypot(grid[:, 0] - pose.x_mm, grid[:, 1] - pose.y_mm) > 3000
        if not far.any():
            continue
        j = int(np.flatnonzero(far)[np.argmax(ll[far])])
        rest = far & (np.hypot(grid[:, 0] - grid[j, 0], grid[:, 1] - grid[j, 1]) > 3000)
        if not rest.any():
            continue
        twin_gap = own - ll[j]  # small: j looks like i
        third_gap = ll[j] - float(ll[rest].max())  # large: nothing else does
        score = third_gap - abs(twin_gap)
        if best is None or score > best[0]:
            best = (score, pose, Pose(float(grid[j, 0]), float(grid[j, 1]), pose.heading_rad))
    assert best is not None
    return best[1], best[2]


def run_place(bmap, config, pose: Pose, seed: int, iterations: int, top: int, mcl_field):
    from mikes.mcl import Mcl
    from mikes.sim.lockstep import LockstepSim

    sim = LockstepSim(bmap, config, seed, pose, through_codecs=False)
    mcl = Mcl(bmap, config.mcl, config.robot, np.random.default_rng(seed), mcl_field)
    statuses, _ = sim.advance(0.2)
    mcl.init_global(compass_deg=statuses[-1].compass_deg)
    for _ in range(iterations):
        statuses, scans = sim.advance(0.1)
        for scan in scans:
            mcl.update(scan, compass_deg=statuses[-1].compass_deg, force=True)
    hyps = mcl.hypotheses(top)
    return mcl, hyps


def _describe(h, true: Pose, other: Pose | None) -> dict:
    d_true = math.hypot(h.pose.x_mm - true.x_mm, h.pose.y_mm - true.y_mm)
    out = {"x_mm": round(h.pose.x_mm), "y_mm": round(h.pose.y_mm),
           "heading_deg": round(h.pose.heading_deg, 1), "weight": round(h.weight, 4),
           "count": h.count, "from_true_mm": round(d_true)}
    if other is not None:
        out["from_lookalike_mm"] = round(math.hypot(h.pose.x_mm - other.x_mm,
                                                    h.pose.y_mm - other.y_mm))
    return out


def run(args: argparse.Namespace, config) -> int:
    from mikes.mapmodel import load_map
    from mikes.mcl.sensor import refined_distance_field
    from mikes.render import MapView

    bmap = load_map(config.map.path, config.map, config.robot)
    mcl_field = refined_distance_field(bmap)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(args.seed)
    if args.pair == "auto":
        a, b = find_lookalike(bmap, config, rng, mcl_field)
    else:
        a, b = (parse_place(t) for t in args.pair.split())
    from mikes.experiments.shared import start_pose

    places = ([parse_place(t) for t in args.places] if args.places is not None
              else [start_pose(bmap, rng, 700.0) for _ in range(args.random)])
    jobs = [(p, None) for p in places] + [(a, b), (b, a)]
    results = []
    for k, (pose, other) in enumerate(jobs):
        print(f"\r6.1.3: place {k + 1}/{len(jobs)}", file=sys.stderr, end="", flush=True)
        mcl, hyps = run_place(bmap, config, pose, args.seed + k, args.iterations, args.top,
                              mcl_field)
        desc = [_describe(h, pose, other) for h in hyps]
        ok_near = [(d["from_true_mm"] <= 500 or (other is not None
                                                 and d["from_lookalike_mm"] <= 500))
                   for d in desc]
        significant = [d["weight"] >= 0.05 for d in desc]
        entry = {
            "place": {"x_mm": round(pose.x_mm), "y_mm": round(pose.y_mm),
                      "heading_deg": round(pose.heading_deg, 1)},
            "lookalike": None if other is None else {
                "x_mm": round(other.x_mm), "y_mm": round(other.y_mm)},
            "hypotheses": desc,
            "top_is_true": bool(desc) and desc[0]["from_true_mm"] <= 500,
            "significant_hypotheses_all_at_true_or_lookalike": all(
                o for o, s in zip(ok_near, significant, strict=True) if s),
            "weight_at_true_or_lookalike": round(sum(
                d["weight"] for d, o in zip(desc, ok_near, strict=True) if o), 4),
        }
        results.append(entry)
        view = MapView.for_map(bmap, 20.0)
        view.draw_title(f"6.1.3 MCL without motion — place {k + 1}",
                        "particles shaded by weight · true pose black · look-alike grey")
        view.draw_map(bmap, labels=False)
        view.draw_points(mcl.particles[:, :2], mcl.weights, label="particles")
        view.draw_pose(pose, (0.0, 0.0, 0.0), label="true pose")
        if other is not None:
            view.draw_pose(other, (0.5, 0.5, 0.5), label="look-alike")
        for h in hyps[:3]:
            view.draw_pose(h.pose, label=None)
        view.finish()
        view.save_png(out / f"6.1.3_place{k + 1}.png")
    print(file=sys.stderr)
    print(json.dumps({"experiment": "6.1.3", "iterations": args.iterations,
                      "places": results}))
    return 0
