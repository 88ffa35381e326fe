"""mikes plan MAP --from X,Y|DOOR --to DOOR [--via DOOR …] [--json] [-o out.png].

Plans with mikes.navigation.planner on the map's grid: from a point (mm, in the map's world frame:
a ROS map's REP 105 ``map`` frame, e.g. ``--from -11000,21000``) or a door, via the given doors in
order, to the last door (or point). Prints each leg (cost, lengths, waypoints in mm), or one JSON
object with ``--json``; ``-o`` draws the route on the map (PNG).
"""

from __future__ import annotations

import argparse
import json
import sys


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("plan", help="plan a route to a door (A*)",
                       description="Plan a route on a map with A*: from a point or door, via "
                       "doors in order, to a door.")
    p.add_argument("map", metavar="MAP", help="map file (SVG or ROS YAML)")
    p.add_argument("--from", dest="start", required=True, metavar="X,Y|DOOR",
                   help="start: a point in mm (the map's world frame) or a door name")
    p.add_argument("--to", required=True, metavar="DOOR", help="the last stop: a door (or X,Y)")
    p.add_argument("--via", action="append", default=[], metavar="DOOR",
                   help="a stop on the way (repeat for several, visited in the given order)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("-o", "--output", metavar="PNG", help="draw the route on the map")
    p.add_argument("--scale", type=float, default=None, help="picture scale in px/m")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from mikes.config import load_args_config
    from mikes.mapmodel import load_map
    from mikes.navigation.planner import plan_to, resolve_goal
    from mikes.paths import output_file

    config = load_args_config(args)
    if args.output:
        output_file(args.output, "-o")
    bmap = load_map(args.map, config.map, config.robot)
    stops = [*args.via, args.to]
    route = plan_to(bmap, args.start, stops, config.planner)
    start_xy, start_name = resolve_goal(bmap, args.start)
    names = [start_name, *route.stops]
    legs = []
    for i, leg in enumerate(route.legs):
        legs.append({
            "from": names[i], "to": names[i + 1],
            "goal_mm": [round(v, 1) for v in leg.goal_mm],
            "cost_mm": round(leg.cost, 1),
            "cell_path_length_mm": round(leg.length_mm, 1),
            "driving_length_mm": round(leg.driving_length_mm, 1),
            "cells": leg.cells.tolist(),
            "waypoints_mm": [[round(x, 1), round(y, 1)] for x, y in leg.waypoints_mm],
            "expanded": leg.expanded,
        })
    out = {"map": args.map, "start_mm": [round(v, 1) for v in start_xy], "stops": names[1:],
           "cost_mm": round(route.cost, 1),
           "driving_length_mm": round(sum(leg.driving_length_mm for leg in route.legs), 1),
           "legs": legs}
    if args.output:
        from mikes.render.route import draw_route  # cairo: only when drawing

        draw_route(bmap, route, start_xy, names, args.output, config, args.scale)
        out["png"] = args.output
    if args.json:
        print(json.dumps(out))
        return 0
    print(f"route {' → '.join(names)}: cost {route.cost:.0f} mm, driving path "
          f"{out['driving_length_mm']:.0f} mm")
    for leg in legs:
        print(f"  {leg['from']} → {leg['to']}: {len(leg['cells'])} cells, cell path "
              f"{leg['cell_path_length_mm']:.0f} mm, driving path {leg['driving_length_mm']:.0f} mm"
              f" through {len(leg['waypoints_mm'])} waypoints")
        print("    waypoints (mm): " + " ".join(f"({x:.0f},{y:.0f})"
                                                for x, y in leg["waypoints_mm"]))
    if args.output:
        print(f"wrote {args.output}", file=sys.stderr)
    return 0

