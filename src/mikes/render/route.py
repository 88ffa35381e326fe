"""A planned route drawn on the map (``mikes plan -o``, experiment 6.2.2)."""

from __future__ import annotations

from mikes.navigation.planner import planner_for_map
from mikes.render.mapview import COLOURS, MapView


def draw_route(bmap, route, start_xy, names, output, config, scale: float | None = None,
               title: str | None = None) -> None:
    """The route on the map (grid shown): A* cells, driving path, start and stops (PNG)."""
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
