"""mikes plan MAP --from X,Y|DOOR --to DOOR [--via DOOR …] [--json] [-o out.png].

Plans with mikes.planner on the map's grid: from a point (mm, map frame) or a door, via the
given doors in order, to the last door (or point). Prints each leg (cost, lengths, waypoints in
mm), or one JSON object with ``--json``; ``-o`` draws the route on the map (PNG).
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
                   help="start: a point in mm (map frame) or a door name")
    p.add_argument("--to", required=True, metavar="DOOR", help="the last stop: a door (or X,Y)")
    p.add_argument("--via", action="append", default=[], metavar="DOOR",
                   help="a stop on the way (repeat for several, visited in the given order)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("-o", "--output", metavar="PNG", help="draw the route on the map")
    p.add_argument("--scale", type=float, default=None, help="picture scale in px/m")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from mikes.cli import load_args_config
    from mikes.mapmodel import load_map
    from mikes.paths import output_file
    from mikes.planner import plan_to, resolve_goal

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


def draw_route(bmap, route, start_xy, names, output, config, scale: float | None = None,
               title: str | None = None) -> None:
    """The route on the map (grid shown): A* cells, driving path, start and stops (PNG)."""
    from mikes.planner import planner_for_map
    from mikes.render import COLOURS, MapView

    planner = planner_for_map(bmap, config.planner)
    view = MapView.for_map(bmap, scale or config.render.scale_px_per_m)
    view.draw_title(title or f"A* route {' → '.join(names)}",
                    f"cost {route.cost / 1000:.1f} m · {planner.cols}×{planner.rows} cells of "
                    f"{planner.cell_mm:g} mm · wall cost weight "
                    f"{config.planner.wall_cost_weight:g}")
    view.draw_map(bmap, grid=True, labels=True)
    for i, leg in enumerate(route.legs):
        cx, cy = bmap.grid.to_world(leg.cells[:, 0], leg.cells[:, 1])
        view.draw_points(list(zip(cx, cy, strict=True)), colour=(0.55, 0.7, 1.0), size_px=3,
                         label="A* cells" if i == 0 else None)
        view.draw_path(leg.waypoints_mm, colour=COLOURS.get("path"), width=2.5,
                       label="driving path" if i == 0 else None)
        view.draw_text(leg.goal_mm[0], leg.goal_mm[1], f" {i + 1}")
    view.draw_points([start_xy], colour=(0.1, 0.6, 0.1), size_px=9, label="start")
    view.draw_points([leg.goal_mm for leg in route.legs], colour=(0.8, 0.1, 0.1), size_px=9,
                     label="stops")
    view.finish()
    view.save_png(output)
