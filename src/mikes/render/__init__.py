"""PNG pictures with Cairo: the map and what the robot thinks (see :mod:`mikes.render.mapview`).

Everyone draws with these primitives; nobody writes their own map drawing::

    view = MapView.for_map(bmap, scale_px_per_m=20, title="MCL")
    view.draw_map(bmap, grid=False, labels=True)
    view.draw_points(particles[:, :2], weights)
    view.draw_pose(estimate_pose, label="estimate")
    view.finish()            # scale bar, legend, "N / map up" arrow
    view.save_png("out/mcl.png")   # atomic replace
"""

from mikes.render.mapview import (
    COLOURS,
    MapView,
    draw_trajectory_png,
    render_map,
    save_surface_png,
)

__all__ = ["COLOURS", "MapView", "draw_trajectory_png", "render_map", "save_surface_png"]
