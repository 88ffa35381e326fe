"""``mikes map info`` and ``mikes map render``: look at a building map.

``mikes map info MAP [--json]`` prints what the loader made of the map. The JSON object
(``--json``) has these keys (lengths in mm, areas in m², points ``[x_mm, y_mm]`` in the map's
world frame, y up: the SVG's lower-left corner at 0, 0; a ROS map's REP 105 ``map`` frame):

- ``map``: the file as given; ``format``: ``"svg"`` or ``"ros"``
- ``width_mm``, ``height_mm``: size of the map area
- ``origin_mm``: position of the map area's lower-left corner (a ROS map's ``origin``; 0, 0 for
  an SVG); the area is ``origin_mm`` + ``[0, width_mm] × [0, height_mm]``
- ``wall_segments``: every wall segment, doorways included; ``door_segments``: doorways only
- ``polygons``: list of ``{role, vertices, corners, area_m2, first_line_id, last_line_id}``;
  ``role`` is ``"outer"`` (corridor boundary) or ``"inner"`` (a block); ``vertices`` counts chain
  points (a doorway splits a wall), ``corners`` the points where the outline turns (SVG only;
  empty for ROS maps)
- ``corridor_area_m2``: where the robot may be
- ``doors``: list, in the map's stable order, of ``{name, label, mid_mm, goal_mm, width_mm,
  glass, reachable}`` (``name`` is unique: the second ``wc`` is ``wc#2``)
- ``door_count``: ``len(doors)``
- ``grid``: ``{cell_mm, cols, rows, free_cells, blocked_cells, inflation_cells}``
- ``distance_field``: ``{cell_mm, cols, rows, max_mm}``
- ``all_door_goals_reachable``: every door goal lies in one 8-connected component of free grid
  cells; ``unreachable_doors``: names of doors whose goal is not in the component holding most
  goals

``mikes map render MAP -o out.png [--grid] [--scale PX_PER_M] [--no-labels]`` draws the map with
labelled doorways, a scale bar, a "N / map up" arrow and a legend.
"""

from __future__ import annotations

import argparse
import json
from collections import Counter
from typing import Any

from mikes.commands import plain


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("map", help="inspect or draw a building map (SVG or ROS YAML)",
                       description=plain(__doc__),
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    s = p.add_subparsers(dest="map_command", required=True, metavar="ACTION")
    i = s.add_parser("info", help="size, walls, polygons, doors with goal points, grid, "
                     "reachability")
    i.add_argument("map", nargs="?", help="map file (default: map.path of the config, "
                   "also looked for next to the config file)")
    i.add_argument("--json", action="store_true", help="print one JSON object (keys: see "
                   "`mikes map --help`)")
    i.set_defaults(func=run_info)
    r = s.add_parser("render", help="draw the map to a PNG")
    r.add_argument("map", nargs="?", help="map file (default: map.path of the config, "
                   "also looked for next to the config file)")
    r.add_argument("-o", "--output", default="out/map.png", help="PNG to write (default "
                   "out/map.png; replaced atomically)")
    r.add_argument("--grid", action="store_true", help="show the planner grid's blocked cells")
    r.add_argument("--scale", type=float, metavar="PX_PER_M",
                   help="pixels per metre (default: render.scale_px_per_m of the config)")
    r.add_argument("--no-labels", action="store_true", help="leave the door names out")
    r.set_defaults(func=run_render)


def _load(args: argparse.Namespace):
    from mikes.config import find_config, load_args_config
    from mikes.mapmodel import load_map, resolve_map_path

    config = load_args_config(args)
    # A map on the command line is used as typed; the config's map.path is also looked for
    # next to the config file.
    path = args.map or resolve_map_path(config.map.path,
                                        find_config(getattr(args, "config", None)))
    return config, load_map(path, config.map, config.robot)


def map_summary(bmap: Any, map_params: Any = None) -> dict[str, Any]:
    """The ``mikes map info --json`` object of a loaded map (keys in the module docstring)."""
    from mikes.mapmodel import goals_connected

    ok, comp = goals_connected(bmap)
    counts = Counter(c for c in comp.values() if c)
    main = counts.most_common(1)[0][0] if counts else None
    unreachable = [n for n, c in comp.items() if c == 0 or c != main]
    grid = bmap.grid
    return {
        "map": bmap.source,
        "format": bmap.kind,
        "width_mm": round(bmap.width_mm, 1),
        "height_mm": round(bmap.height_mm, 1),
        "origin_mm": [round(v, 1) for v in bmap.origin_mm],
        "wall_segments": int(bmap.walls_mm.shape[0]),
        "door_segments": int(bmap.door_mask.sum()),
        "polygons": [
            {
                "role": p.role,
                "vertices": p.vertex_count,
                "corners": p.corner_count,
                "area_m2": round(p.area_m2, 2),
                "first_line_id": p.line_ids[0],
                "last_line_id": p.line_ids[-1],
            }
            for p in bmap.polygons
        ],
        "corridor_area_m2": round(bmap.corridor_area_m2, 2),
        "door_count": len(bmap.doors),
        "doors": [
            {
                "name": d.name,
                "label": d.label,
                "mid_mm": [round(float(v), 1) for v in d.mid_mm],
                "goal_mm": [round(float(v), 1) for v in d.goal_mm],
                "width_mm": round(d.width_mm, 1),
                "glass": d.glass,
                "reachable": d.name not in unreachable,
            }
            for d in bmap.doors
        ],
        "grid": {
            "cell_mm": grid.cell_mm,
            "cols": grid.cols,
            "rows": grid.rows,
            "free_cells": grid.free_cells,
            "blocked_cells": int(grid.blocked.size - grid.free_cells),
            "inflation_cells": None if map_params is None else map_params.inflation_cells,
        },
        "distance_field": {
            "cell_mm": bmap.distance.cell_mm,
            "cols": bmap.distance.shape[1],
            "rows": bmap.distance.shape[0],
            "max_mm": bmap.distance.max_mm,
        },
        "all_door_goals_reachable": ok,
        "unreachable_doors": unreachable,
    }


def run_info(args: argparse.Namespace) -> int:
    config, bmap = _load(args)
    s = map_summary(bmap, config.map)
    if args.json:
        print(json.dumps(s, indent=2, ensure_ascii=False))
        return 0
    g = s["grid"]
    out = [
        f"map        {s['map']} ({s['format']})",
        f"size       {s['width_mm'] / 1000:.2f} m × {s['height_mm'] / 1000:.2f} m "
        f"({s['width_mm']:g} × {s['height_mm']:g} mm)",
        f"origin     lower-left corner at ({s['origin_mm'][0] / 1000:g}, "
        f"{s['origin_mm'][1] / 1000:g}) m; poses and points are in the file's world frame",
        f"segments   {s['wall_segments']} walls, of them {s['door_segments']} doorways",
    ]
    for j, p in enumerate(s["polygons"]):
        out.append(f"polygon {j}  {p['role']:5}  {p['vertices']:3} vertices ({p['corners']} "
                   f"corners)  {p['area_m2']:8.1f} m²  lineIds {p['first_line_id']}…"
                   f"{p['last_line_id']}")
    out.append(f"corridor   {s['corridor_area_m2']:.1f} m²")
    out.append(f"grid       {g['cols']}×{g['rows']} cells of {g['cell_mm'] / 10:g} cm, "
               f"{g['free_cells']} free, {g['blocked_cells']} blocked "
               f"(walls grown by {g['inflation_cells']} cell)")
    d = s["distance_field"]
    out.append(f"distance   {d['cols']}×{d['rows']} cells of {d['cell_mm'] / 10:g} cm, capped at "
               f"{d['max_mm']:g} mm")
    verdict = "yes" if s["all_door_goals_reachable"] else (
        "NO — unreachable: " + ", ".join(s["unreachable_doors"]))
    if not s["doors"]:
        verdict = "yes (the map has no doors)"
    out.append(f"reachable  all door goals mutually reachable: {verdict}")
    out.append(f"doors      {s['door_count']}")
    out.append(f"  {'name':<9} {'mid x':>8} {'mid y':>8}   {'goal x':>8} {'goal y':>8}  (mm)")
    for door in s["doors"]:
        flags = (" glass" if door["glass"] else "") + ("" if door["reachable"] else " UNREACHABLE")
        out.append(f"  {door['name']:<9} {door['mid_mm'][0]:8.0f} {door['mid_mm'][1]:8.0f}   "
                   f"{door['goal_mm'][0]:8.0f} {door['goal_mm'][1]:8.0f}{flags}")
    print("\n".join(out))
    return 0


def run_render(args: argparse.Namespace) -> int:
    from mikes.paths import output_file
    from mikes.render import render_map

    output_file(args.output, "-o")
    config, bmap = _load(args)
    scale = args.scale if args.scale is not None else config.render.scale_px_per_m
    if not 1 <= scale <= 500:
        from mikes.errors import MikesError

        raise MikesError(f"--scale {scale:g}: expected 1..500 px per metre")
    view = render_map(bmap, scale, grid=args.grid, labels=not args.no_labels)
    path = view.save_png(args.output)
    print(f"wrote {path} ({view.width_px}×{view.height_px} px, {scale:g} px/m)")
    return 0
