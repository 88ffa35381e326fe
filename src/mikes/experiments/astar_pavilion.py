"""Experiment 6.2.2, A* on the pavilion grid (thesis 7.2.2, fig. 7.6): a route drawn on the map.

From a start (a point in mm or a door; default: the config's start pose) to a goal door, on the
map's 25 cm grid with the wall term. Writes ``6.2.2_astar_pavilion.png`` (grid, blocked cells,
the A* cells and the driving path) and prints the route's figures as JSON.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from mikes.mapmodel import load_map
from mikes.navigation.planner import plan_to, resolve_goal


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--from", dest="start", default=None, metavar="X,Y|DOOR",
                        help="start (default: the config's start pose)")
    parser.add_argument("--to", default="I14", metavar="DOOR",
                        help="goal door (default: across the building)")
    parser.add_argument("--via", action="append", default=[], metavar="DOOR",
                        help="stops on the way, in order")
    parser.add_argument("--map", help="map file (default: the config's map.path)")


def run(args: argparse.Namespace, config) -> int:
    from mikes.render.route import draw_route  # cairo: only when run

    path = args.map or config.map.path
    bmap = load_map(path, config.map, config.robot)
    start = args.start or f"{config.start_pose.x_mm:g},{config.start_pose.y_mm:g}"
    t0 = time.perf_counter()
    route = plan_to(bmap, start, [*args.via, args.to], config.planner)
    first_ms = (time.perf_counter() - t0) * 1e3
    start_xy, start_name = resolve_goal(bmap, start)
    names = [start_name, *route.stops]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    png = out / "6.2.2_astar_pavilion.png"
    draw_route(bmap, route, start_xy, names, png, config,
               title=f"6.2.2 A* on the pavilion grid: {' → '.join(names)}")
    cells = sum(len(leg.cells) for leg in route.legs)
    print(f"6.2.2: {' → '.join(names)}: {cells} cells, cost {route.cost:.0f} mm, cell path "
          f"{route.length_mm:.0f} mm, driving path "
          f"{sum(leg.driving_length_mm for leg in route.legs):.0f} mm; planner built and "
          f"queried in {first_ms:.0f} ms; wrote {png}")
    print(json.dumps({
        "experiment": "6.2.2", "map": str(path), "route": names, "cells": cells,
        "cost_mm": round(route.cost, 1), "cell_path_mm": round(route.length_mm, 1),
        "driving_path_mm": round(sum(leg.driving_length_mm for leg in route.legs), 1),
        "goal_cell_in_path": all(
            tuple(int(v) for v in leg.cells[-1]) == tuple(bmap.grid.to_cell(*leg.goal_mm))
            for leg in route.legs),
        "first_query_ms_incl_precompute": round(first_ms, 1), "png": str(png),
    }))
    return 0
