"""The building map: wall segments, the corridor, named doorways, a planner grid, a distance field.

Two file formats load into the same :class:`BuildingMap` (:func:`load_map` picks by extension):

* **The lab's SVG** (thesis 5.1.1): ``<line x1 y1 x2 y2 lineId="N"/>`` elements in centimetres,
  SVG y growing downward. A line with a ``lineId`` is a wall; one that also has ``doors="NAME"``
  is a doorway (still a wall for the lidar: a closed door reflects). Lines without ``lineId``
  (drawing aids such as a grey grid), comments and every other element are ignored. The walls
  form closed polygons, assembled from endpoint connectivity (endpoints closer than
  ``snap_tolerance_mm`` are the same point). The largest polygon is the corridor's outer
  boundary; the others are blocks inside it. The corridor, where the robot may be, is inside the
  first and outside the others.
* **A ROS map_server map**: a YAML file (``image``, ``resolution``, ``origin``, ``negate``,
  ``occupied_thresh``, ``free_thresh``, ``mode``) and its PGM image. Free cells are the corridor;
  the edges of occupied cells are the walls. Doors are empty unless the YAML has a ``doors``
  list of ``{name: I1, segment: [x1, y1, x2, y2]}`` in ROS world metres.

Frame: the map's own world frame, millimetres, x right, y up; every pose, goal, wall and cell of
a loaded map is in it, so nothing converts at the boundaries (config, command line, web API,
logs, pictures). An SVG's world frame is robot.md's: origin at the drawing's lower-left corner,
SVG ``(x, y)`` cm becomes ``(10·x, 10·(height − y))`` mm. A ROS map's is its REP 105 ``map``
frame: the image's lower-left corner lies at the ROS ``origin`` (``BuildingMap.origin_mm``), and
the grid, the distance field and the free raster carry that origin (a rotated ``origin`` is
refused). The map area is ``origin_mm`` + ``[0, width_mm] × [0, height_mm]``.

The occupancy grid follows the thesis: a cell is blocked where any wall segment crosses or
touches it, or when its centre is outside the corridor; then blocked cells are grown by
``inflation_cells`` (square neighbourhood) so that the robot's body fits. The distance field
holds, for every fine cell, the distance from its centre to the nearest wall (Euclidean distance
transform of a rasterised wall image), capped.
"""

from __future__ import annotations

import difflib
import math
import os
import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import shapely
from scipy import ndimage
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from mikes.errors import MikesError
from mikes.params import MapParams, RobotParams
from mikes.yamltext import parse_yaml

#: Step (mm) used when searching a door's goal point along the doorway's normal.
GOAL_STEP_MM = 10.0
#: Farthest (mm) a door's goal point may lie from the doorway.
GOAL_MAX_DEPTH_MM = 3000.0


class MapError(MikesError):
    """A map file that cannot be used; the message is one line naming the file and the problem."""


class UnknownDoor(MikesError):  # noqa: N818 - the name is the interface
    """A door name that is not in the map; the message names the map file and lists the
    closest names, ``public`` says the same without the file (for web clients)."""

    def __init__(self, message: str, public: str | None = None) -> None:
        super().__init__(message)
        self.public = public or message


# --------------------------------------------------------------------------------------------
# The parts of a map


@dataclass(frozen=True, eq=False)
class Door:
    """A named doorway.

    ``name`` is the unique key (``wc``, ``wc#2`` for the second doorway labelled ``wc``);
    ``label`` is the name as written in the file; ``segment_mm`` is ``x1, y1, x2, y2``;
    ``mid_mm`` its middle; ``normal`` the unit vector from the doorway into the corridor;
    ``goal_mm`` the point in the corridor in front of the middle where the robot stops: the
    first point along ``normal`` clear of walls by the robot's radius (plus margin) and on a
    free grid cell, so for a doorway at the back of a door niche narrower than the robot it
    lies out in the corridor in front of the niche; ``wall_index`` its row in
    ``BuildingMap.walls_mm``; ``glass`` whether lidar beams pass through it.
    """

    name: str
    label: str
    segment_mm: np.ndarray
    mid_mm: np.ndarray
    normal: np.ndarray
    goal_mm: np.ndarray
    wall_index: int
    glass: bool = False

    @property
    def width_mm(self) -> float:
        """Length of the doorway segment."""
        s = self.segment_mm
        return float(math.hypot(s[2] - s[0], s[3] - s[1]))


@dataclass(frozen=True, eq=False)
class OccupancyGrid:
    """The planner's grid: ``blocked[iy, ix]`` with ``iy`` counted from the bottom (y up).

    Cell ``(ix, iy)`` covers ``ox + [ix·cell, (ix+1)·cell) × oy + [iy·cell, (iy+1)·cell)`` mm,
    ``(ox, oy) = origin_mm`` (the map area's lower-left corner: 0, 0 for an SVG map).
    ``walls`` marks the cells a wall crosses (before inflation), ``outside`` the cells whose
    centre is outside the corridor.
    """

    cell_mm: float
    blocked: np.ndarray
    walls: np.ndarray
    outside: np.ndarray
    origin_mm: tuple[float, float] = (0.0, 0.0)

    @property
    def shape(self) -> tuple[int, int]:
        """``(rows, cols)``."""
        return self.blocked.shape

    @property
    def rows(self) -> int:
        return self.blocked.shape[0]

    @property
    def cols(self) -> int:
        return self.blocked.shape[1]

    @property
    def free(self) -> np.ndarray:
        """Bool array (rows, cols): cells the robot's centre may occupy."""
        return ~self.blocked

    @property
    def free_cells(self) -> int:
        """How many cells are free."""
        return int(np.count_nonzero(~self.blocked))

    def to_cell(self, x_mm, y_mm):
        """Cell indices ``(ix, iy)`` (int arrays or ints) holding the points; may be off-grid."""
        ox, oy = self.origin_mm
        ix = np.floor((np.asarray(x_mm, dtype=np.float64) - ox) / self.cell_mm).astype(np.int64)
        iy = np.floor((np.asarray(y_mm, dtype=np.float64) - oy) / self.cell_mm).astype(np.int64)
        if ix.ndim == 0:
            return int(ix), int(iy)
        return ix, iy

    def to_world(self, ix, iy):
        """Centres ``(x_mm, y_mm)`` of cells ``(ix, iy)``."""
        x = self.origin_mm[0] + (np.asarray(ix, dtype=np.float64) + 0.5) * self.cell_mm
        y = self.origin_mm[1] + (np.asarray(iy, dtype=np.float64) + 0.5) * self.cell_mm
        if x.ndim == 0:
            return float(x), float(y)
        return x, y

    def in_bounds(self, ix, iy):
        """Whether cell indices lie on the grid (vectorised)."""
        ix = np.asarray(ix)
        iy = np.asarray(iy)
        return (ix >= 0) & (ix < self.cols) & (iy >= 0) & (iy < self.rows)

    def is_free(self, ix, iy):
        """Whether cells are on the grid and free (vectorised; off-grid is not free)."""
        ix = np.asarray(ix, dtype=np.int64)
        iy = np.asarray(iy, dtype=np.int64)
        ok = self.in_bounds(ix, iy)
        res = np.zeros(np.broadcast(ix, iy).shape, dtype=bool)
        ixb, iyb = np.broadcast_arrays(ix, iy)
        res[ok] = ~self.blocked[iyb[ok], ixb[ok]]
        return bool(res) if res.ndim == 0 else res

    def is_free_xy(self, x_mm, y_mm):
        """Whether the cells holding the points are free (vectorised)."""
        ix, iy = self.to_cell(x_mm, y_mm)
        return self.is_free(ix, iy)


@dataclass(frozen=True, eq=False)
class DistanceField:
    """Distance (mm) from each fine cell's centre to the nearest wall, capped at ``max_mm``.

    Cell ``(ix, iy)`` starts at ``origin_mm + (ix, iy)·cell_mm`` (the map area's lower-left
    corner: 0, 0 for an SVG map)."""

    cell_mm: float
    values_mm: np.ndarray
    max_mm: float
    origin_mm: tuple[float, float] = (0.0, 0.0)

    @property
    def shape(self) -> tuple[int, int]:
        return self.values_mm.shape

    def lookup(self, x_mm, y_mm):
        """Distance to the nearest wall at the points (vectorised); off the map → ``max_mm``."""
        x = np.asarray(x_mm, dtype=np.float64)
        y = np.asarray(y_mm, dtype=np.float64)
        ix, iy, ok = _cells_of(x, y, self.cell_mm, self.origin_mm, self.values_mm.shape)
        res = np.where(ok, self.values_mm[iy, ix].astype(np.float64), self.max_mm)
        return float(res) if res.ndim == 0 else res


@dataclass(frozen=True, eq=False)
class Polygon:
    """One closed wall polygon: its vertices (mm, in chain order) and the lineIds of its edges."""

    vertices_mm: np.ndarray
    line_ids: tuple[str, ...]
    area_m2: float
    role: str  # "outer" (corridor boundary) or "inner" (a block inside it)

    @property
    def vertex_count(self) -> int:
        """Chain vertices, including the points where a doorway splits a straight wall."""
        return int(self.vertices_mm.shape[0])

    @property
    def corner_count(self) -> int:
        """Vertices where the outline turns (collinear chain points left out)."""
        v = self.vertices_mm
        a = np.roll(v, 1, axis=0) - v
        b = np.roll(v, -1, axis=0) - v
        cross = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
        scale = np.hypot(*a.T) * np.hypot(*b.T)
        return int(np.count_nonzero(np.abs(cross) > 1e-6 * np.maximum(scale, 1e-12)))


@dataclass(frozen=True, eq=False)
class BuildingMap:
    """A loaded map; see the module docstring. Everything in mm, in the map's world frame."""

    source: str
    kind: str  # "svg" or "ros"
    width_mm: float
    height_mm: float
    walls_mm: np.ndarray  # (K, 4) every wall segment, doorways included
    door_mask: np.ndarray  # (K,) bool, rows of walls_mm that are doorways
    glass_door_mask: np.ndarray  # (K,) bool, rows of walls_mm that are glass doorways
    line_ids: tuple[str, ...]  # (K,) lineId of each wall (SVG) or "" (ROS)
    doors: list[Door]
    polygons: list[Polygon]
    corridor: Any  # shapely geometry of the corridor (SVG), or None (ROS: raster below)
    corridor_area_m2: float
    grid: OccupancyGrid
    distance: DistanceField
    origin_mm: tuple[float, float] = (0.0, 0.0)  # lower-left corner (ROS ``origin``; SVG 0, 0)
    free_raster: np.ndarray | None = None  # ROS: (rows, cols) bool, row 0 at the bottom
    raster_cell_mm: float = 0.0
    _door_index: dict[str, Door] = field(default_factory=dict, repr=False, compare=False)

    @property
    def door_names(self) -> list[str]:
        return [d.name for d in self.doors]

    def door(self, name: str) -> Door:
        """The door with this unique name (case-insensitive fallback); UnknownDoor otherwise."""
        d = self._door_index.get(name)
        if d is not None:
            return d
        folded = [x for x in self.doors if x.name.casefold() == name.casefold()]
        if len(folded) == 1:
            return folded[0]
        close = difflib.get_close_matches(name, self.door_names, n=5, cutoff=0.5)
        hint = f"; closest: {', '.join(close)}" if close else ""
        raise UnknownDoor(f"unknown door {name!r} in {self.source}{hint}",
                          public=f"unknown door {name!r}{hint}")

    @property
    def bounds_mm(self) -> tuple[float, float, float, float]:
        """The map area ``(x_min, y_min, x_max, y_max)`` in the map's world frame."""
        ox, oy = self.origin_mm
        return ox, oy, ox + self.width_mm, oy + self.height_mm

    def in_bounds(self, x_mm, y_mm):
        """Whether points lie in the map area (vectorised; scalars give a bool)."""
        x0, y0, x1, y1 = self.bounds_mm
        x = np.asarray(x_mm, dtype=np.float64)
        y = np.asarray(y_mm, dtype=np.float64)
        res = (x >= x0) & (x < x1) & (y >= y0) & (y < y1)
        return bool(res) if res.ndim == 0 else res

    def contains(self, x_mm, y_mm):
        """Whether points are in the corridor (vectorised; scalars give a bool)."""
        x = np.asarray(x_mm, dtype=np.float64)
        y = np.asarray(y_mm, dtype=np.float64)
        if self.free_raster is not None:
            res = _raster_lookup(self.free_raster, self.raster_cell_mm, x, y, self.origin_mm)
        else:
            res = shapely.contains_xy(self.corridor, x, y)
        res = np.asarray(res, dtype=bool)
        return bool(res) if res.ndim == 0 else res

    def sample_free(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """``(n, 2)`` points drawn uniformly over the corridor (rejection sampling)."""
        out = np.empty((0, 2))
        frac = max(self.corridor_area_m2 * 1e6 / (self.width_mm * self.height_mm), 1e-3)
        x0, y0, x1, y1 = self.bounds_mm
        while out.shape[0] < n:
            m = int((n - out.shape[0]) / frac * 1.2) + 16
            pts = rng.uniform((x0, y0), (x1, y1), size=(m, 2))
            pts = pts[self.contains(pts[:, 0], pts[:, 1])]
            out = np.vstack([out, pts])
        return out[:n]


def _cells_of(x: np.ndarray, y: np.ndarray, cell_mm: float, origin_mm: tuple[float, float],
              shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(column, row, inside) of the points on a raster of ``shape`` (rows, cols): a point off
    the raster (or NaN) is ``inside`` False and gets cell 0, 0 (to be masked by the caller)."""
    rows, cols = shape
    with np.errstate(invalid="ignore"):
        fx = np.floor((x - origin_mm[0]) / cell_mm)
        fy = np.floor((y - origin_mm[1]) / cell_mm)
        ok = (fx >= 0) & (fx < cols) & (fy >= 0) & (fy < rows)
    # inside the raster the floors are already valid indices: no clipping needed
    return (np.where(ok, fx, 0.0).astype(np.intp), np.where(ok, fy, 0.0).astype(np.intp), ok)


def _raster_lookup(raster: np.ndarray, cell_mm: float, x: np.ndarray, y: np.ndarray,
                   origin_mm: tuple[float, float] = (0.0, 0.0)):
    ix, iy, ok = _cells_of(x, y, cell_mm, origin_mm, raster.shape)
    return ok & raster[iy, ix]


# --------------------------------------------------------------------------------------------
# Loading


def load_map(path: str | os.PathLike[str], map_params: MapParams,
             robot_params: RobotParams) -> BuildingMap:
    """Load the lab's SVG (``.svg``) or a ROS map_server map (``.yaml``/``.yml``).

    Raises :class:`MapError` (one line naming the file and the problem) on any bad input.
    """
    p = Path(path)
    ext = p.suffix.lower()
    if ext in (".yaml", ".yml"):
        return _load_ros(p, map_params, robot_params)
    if ext == ".svg":
        return _load_svg(p, map_params, robot_params)
    raise MapError(f"{p}: unknown map format {ext or '(no extension)'!r}; expected .svg or .yaml")


def resolve_map_path(path: str | os.PathLike[str],
                     config_path: str | os.PathLike[str] | None = None) -> Path:
    """Find the map file named by ``map.path`` of a config.

    Tried in order: ``path`` as given (absolute, or relative to the current directory; ``~``
    expanded), then, for a relative ``path``, relative to the directory of ``config_path`` and
    to that directory's parent (so ``/etc/mikes/mikes.yaml`` with ``maps/pavilion_i.svg``
    finds ``/etc/mikes/maps/…`` or ``/etc/maps/…``, and the repo's ``config/mikes.yaml`` finds
    the repo's ``maps/``), and last among the package's bundled files (so the default
    ``maps/pavilion_i.svg`` is found from any folder, by an installed wheel too). Returns the
    first existing file; raises :class:`MapError` listing every place tried.
    """
    from mikes.paths import bundled

    given = Path(path).expanduser()
    tried = [given]
    if not given.is_absolute() and config_path is not None:
        cdir = Path(config_path).expanduser().absolute().parent
        tried += [cdir / given, cdir.parent / given]
    if not given.is_absolute():
        tried.append(bundled(given))
    seen: list[Path] = []
    for cand in tried:
        if cand in seen:
            continue
        seen.append(cand)
        if cand.is_file():
            return cand
    places = ", ".join(str(c) for c in seen)
    raise MapError(f"{given}: no such map file (tried {places})")


_NUMBER = re.compile(r"^\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*(px|cm)?\s*$")


def _local(tag: str) -> str:
    """Element or attribute name without its XML namespace."""
    return tag.rsplit("}", 1)[-1] if isinstance(tag, str) else ""


def _attrs(el: ET.Element) -> dict[str, str]:
    return {_local(k): v for k, v in el.attrib.items()}


def _number(text: str | None, what: str, src: Path) -> float:
    if text is None:
        raise MapError(f"{src}: {what} is missing")
    m = _NUMBER.match(text)
    if not m:
        raise MapError(f"{src}: {what} is not a number: {text!r}")
    v = float(m.group(1))
    if not math.isfinite(v):
        raise MapError(f"{src}: {what} is not a finite number: {text!r}")
    return v


def _load_svg(src: Path, mp: MapParams, rp: RobotParams) -> BuildingMap:
    try:
        tree = ET.parse(src)
    except FileNotFoundError:
        raise MapError(f"{src}: no such map file") from None
    except IsADirectoryError:
        raise MapError(f"{src}: is a directory, not a map file") from None
    except PermissionError:
        raise MapError(f"{src}: cannot read the map file (permission denied)") from None
    except ET.ParseError as exc:
        line, col = exc.position
        msg = str(exc).split(":")[0]
        raise MapError(f"{src}: not valid SVG/XML at line {line}, column {col} ({msg})") from None
    root = tree.getroot()
    if _local(root.tag) != "svg":
        raise MapError(f"{src}: the root element is <{_local(root.tag)}>, not <svg>")

    ra = _attrs(root)
    segs_cm: list[tuple[float, float, float, float]] = []
    ids: list[str] = []
    labels: list[str | None] = []
    for el in root.iter():
        if _local(el.tag) != "line":
            continue
        a = _attrs(el)
        if "lineId" not in a:
            continue  # a drawing aid
        lid = a["lineId"].strip()
        what = f"line lineId={lid!r}"
        coords = tuple(_number(a.get(k), f"{what} attribute {k}", src)
                       for k in ("x1", "y1", "x2", "y2"))
        label = None
        if "doors" in a:
            label = a["doors"].strip()
            if not label:
                raise MapError(f"{src}: {what} is a doorway with an empty name (doors=\"\")")
        segs_cm.append(coords)  # type: ignore[arg-type]
        ids.append(lid)
        labels.append(label)
    if not segs_cm:
        raise MapError(f"{src}: no wall lines (<line> elements with a lineId)")

    seg = np.asarray(segs_cm, dtype=np.float64)
    if "width" in ra and "height" in ra:
        w_cm = _number(ra["width"], "<svg> attribute width", src)
        h_cm = _number(ra["height"], "<svg> attribute height", src)
    elif "viewBox" in ra:
        parts = ra["viewBox"].replace(",", " ").split()
        if len(parts) != 4:
            raise MapError(f"{src}: <svg> viewBox is not four numbers: {ra['viewBox']!r}")
        w_cm = _number(parts[2], "<svg> viewBox width", src)
        h_cm = _number(parts[3], "<svg> viewBox height", src)
    else:
        w_cm = float(max(seg[:, [0, 2]].max(), 1.0))
        h_cm = float(max(seg[:, [1, 3]].max(), 1.0))
    if w_cm <= 0 or h_cm <= 0:
        raise MapError(f"{src}: <svg> width and height must be positive, got {w_cm}×{h_cm}")
    tol_cm = mp.snap_tolerance_mm / 10.0
    lo = seg.min(axis=0)
    hi = seg.max(axis=0)
    if (min(lo[0], lo[2]) < -tol_cm or min(lo[1], lo[3]) < -tol_cm
            or max(hi[0], hi[2]) > w_cm + tol_cm or max(hi[1], hi[3]) > h_cm + tol_cm):
        bad = np.nonzero((seg[:, [0, 2]] < -tol_cm).any(1) | (seg[:, [1, 3]] < -tol_cm).any(1)
                         | (seg[:, [0, 2]] > w_cm + tol_cm).any(1)
                         | (seg[:, [1, 3]] > h_cm + tol_cm).any(1))[0][0]
        raise MapError(f"{src}: line lineId={ids[bad]!r} lies outside the drawing "
                       f"(width {w_cm:g}, height {h_cm:g} cm)")

    walls = np.empty_like(seg)
    walls[:, 0] = seg[:, 0] * 10.0
    walls[:, 1] = (h_cm - seg[:, 1]) * 10.0
    walls[:, 2] = seg[:, 2] * 10.0
    walls[:, 3] = (h_cm - seg[:, 3]) * 10.0
    width_mm, height_mm = w_cm * 10.0, h_cm * 10.0

    walls, polys = _assemble_polygons(walls, ids, src, mp.snap_tolerance_mm, h_cm)
    outer = polys[0]
    corridor = shapely.Polygon(outer.vertices_mm)
    for inner in polys[1:]:
        ring = shapely.Polygon(inner.vertices_mm)
        if not corridor.buffer(mp.snap_tolerance_mm).covers(ring):
            raise MapError(f"{src}: the polygon of lineIds {inner.line_ids[0]}… is not inside "
                           f"the outer boundary (lineIds {outer.line_ids[0]}…)")
        corridor = corridor.difference(ring)
    shapely.prepare(corridor)
    corridor_area = float(corridor.area) / 1e6

    def contains(x, y):
        return shapely.contains_xy(corridor, x, y)

    grid = build_grid(walls, width_mm, height_mm, contains, mp)
    dist = build_distance_field(walls, width_mm, height_mm, mp)
    door_mask = np.array([lb is not None for lb in labels], dtype=bool)
    doors = _make_doors(walls, labels, contains, grid, rp, mp, src)
    glass = _glass_mask(doors, len(ids), mp, src)
    doors = [Door(d.name, d.label, d.segment_mm, d.mid_mm, d.normal, d.goal_mm, d.wall_index,
                  bool(glass[d.wall_index])) for d in doors]
    walls.setflags(write=False)
    return BuildingMap(
        source=str(src), kind="svg", width_mm=width_mm, height_mm=height_mm, walls_mm=walls,
        door_mask=door_mask, glass_door_mask=glass, line_ids=tuple(ids), doors=doors,
        polygons=polys, corridor=corridor, corridor_area_m2=corridor_area, grid=grid,
        distance=dist, _door_index={d.name: d for d in doors},
    )


def _assemble_polygons(walls: np.ndarray, ids: list[str], src: Path, tol_mm: float,
                       h_cm: float) -> tuple[np.ndarray, list[Polygon]]:
    """Snap endpoints closer than ``tol_mm``, then walk the closed chains of segments.

    Returns the walls with snapped endpoints and the polygons, outer (largest) first, then the
    others in the order their first line appears in the file.
    """
    k = walls.shape[0]
    pts = walls.reshape(2 * k, 2)
    pairs = cKDTree(pts).query_pairs(r=tol_mm, output_type="ndarray")
    n = pts.shape[0]
    if len(pairs):
        graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
        _, node_of = connected_components(graph, directed=False)
    else:
        node_of = np.arange(n)
    # Each node sits at the first endpoint that mapped to it.
    _, first = np.unique(node_of, return_index=True)
    uniq_nodes = np.unique(node_of)
    node_xy = np.empty((node_of.max() + 1, 2))
    node_xy[uniq_nodes] = pts[first]
    snapped = node_xy[node_of].reshape(k, 4)
    a = node_of[0::2]
    b = node_of[1::2]

    def cm(node: int) -> str:
        x, y = node_xy[node]
        return f"({x / 10:g}, {h_cm - y / 10:g}) cm"

    keep = a != b  # zero-length segments carry no edge
    edges: dict[tuple[int, int], int] = {}
    for i in np.nonzero(keep)[0]:
        key = (min(a[i], b[i]), max(a[i], b[i]))
        edges.setdefault(key, int(i))  # an exact duplicate segment is one edge
    adj: dict[int, list[int]] = {}
    for (u, v), i in edges.items():
        adj.setdefault(u, []).append(i)
        adj.setdefault(v, []).append(i)
    for node, lst in adj.items():
        if len(lst) == 1:
            i = lst[0]
            raise MapError(f"{src}: polygon not closed: line lineId={ids[i]!r} ends at "
                           f"{cm(node)} where no other wall line starts")
    for node, lst in adj.items():
        if len(lst) > 2:
            names = ", ".join(ids[i] for i in lst)
            raise MapError(f"{src}: wall lines branch at {cm(node)} (lineIds {names}); each "
                           "corner must join exactly two lines")

    used: set[int] = set()
    polys: list[tuple[int, np.ndarray, tuple[str, ...], float]] = []
    for (u0, _v0), i0 in sorted(edges.items(), key=lambda kv: kv[1]):
        if i0 in used:
            continue
        chain_nodes = [u0]
        chain_ids = []
        i, node = i0, u0
        while True:
            used.add(i)
            chain_ids.append(ids[i])
            nxt = b[i] if a[i] == node else a[i]
            if nxt == u0:
                break
            chain_nodes.append(nxt)
            e1, e2 = adj[nxt]
            i = e2 if e1 == i else e1
            node = nxt
        verts = node_xy[chain_nodes]
        if len(verts) < 3:
            raise MapError(f"{src}: lines {', '.join(chain_ids)} close a polygon of fewer than "
                           "three corners")
        poly = shapely.Polygon(verts)
        if not poly.is_valid:
            raise MapError(f"{src}: the polygon of lineIds {chain_ids[0]}…{chain_ids[-1]} "
                           "crosses itself")
        polys.append((i0, verts, tuple(chain_ids), float(poly.area) / 1e6))
    if not polys:
        raise MapError(f"{src}: the wall lines form no closed polygon")
    outer_at = max(range(len(polys)), key=lambda j: polys[j][3])
    ordered = [polys[outer_at]] + [p for j, p in enumerate(polys) if j != outer_at]
    result = [Polygon(v, lids, area, "outer" if j == 0 else "inner")
              for j, (_, v, lids, area) in enumerate(ordered)]
    return snapped, result


def _make_doors(walls: np.ndarray, labels: list[str | None], contains, grid: OccupancyGrid,
                rp: RobotParams, mp: MapParams, src: Path, probe_mm: float = 20.0) -> list[Door]:
    """Doors in file order; the n-th doorway with the same label is named ``label#n``.

    The corridor side is the one where a point ``probe_mm`` from the middle is in the corridor
    (a ROS map's walls are cells thick, so its doorways are probed two cells out)."""
    seen: dict[str, int] = {}
    taken: set[str] = set()
    doors: list[Door] = []
    clear_mm = rp.radius_mm + mp.door_goal_margin_mm
    depths = np.arange(clear_mm, GOAL_MAX_DEPTH_MM + GOAL_STEP_MM, GOAL_STEP_MM)
    for i, label in enumerate(labels):
        if label is None:
            continue
        seen[label] = seen.get(label, 0) + 1
        name = label if seen[label] == 1 else f"{label}#{seen[label]}"
        while name in taken:  # a literal "wc#2" in the file must not collide
            seen[label] += 1
            name = f"{label}#{seen[label]}"
        taken.add(name)
        s = walls[i]
        mid = np.array([(s[0] + s[2]) / 2, (s[1] + s[3]) / 2])
        d = np.array([s[2] - s[0], s[3] - s[1]])
        length = float(np.hypot(*d))
        if length == 0:
            raise MapError(f"{src}: doorway {name!r} has zero length")
        nrm = np.array([-d[1], d[0]]) / length
        probe = probe_mm
        side_a = bool(contains(mid[0] + nrm[0] * probe, mid[1] + nrm[1] * probe))
        side_b = bool(contains(mid[0] - nrm[0] * probe, mid[1] - nrm[1] * probe))
        if side_b and not side_a:
            nrm = -nrm
        elif not side_a:
            raise MapError(f"{src}: doorway {name!r} does not face the corridor")
        cand = mid[None, :] + depths[:, None] * nrm[None, :]
        ok = (segment_distance(cand, walls) >= clear_mm) & contains(cand[:, 0], cand[:, 1])
        ok &= grid.is_free_xy(cand[:, 0], cand[:, 1])
        hits = np.nonzero(ok)[0]
        if hits.size == 0:
            raise MapError(f"{src}: doorway {name!r}: no point in front of it within "
                           f"{GOAL_MAX_DEPTH_MM:g} mm is clear of walls by {clear_mm:g} mm")
        goal = cand[hits[0]]
        doors.append(Door(name, label, s.copy(), mid, nrm, goal, i))
    return doors


def _glass_mask(doors: list[Door], k: int, mp: MapParams, src: Path) -> np.ndarray:
    glass = np.zeros(k, dtype=bool)
    for g in mp.glass_doors:
        match = [d for d in doors if d.name == g or d.label == g]
        if not match:
            raise MapError(f"{src}: map.glass_doors names {g!r}, which is not a door of the map")
        for d in match:
            glass[d.wall_index] = True
    return glass


# --------------------------------------------------------------------------------------------
# Grid, distance field, geometry helpers (shared by both formats)


def sample_segments(walls_mm: np.ndarray, step_mm: float) -> np.ndarray:
    """Points along every segment no farther apart than ``step_mm`` (ends included), (P, 2)."""
    w = np.asarray(walls_mm, dtype=np.float64).reshape(-1, 4)
    if w.shape[0] == 0:
        return np.empty((0, 2))
    length = np.hypot(w[:, 2] - w[:, 0], w[:, 3] - w[:, 1])
    counts = np.ceil(length / step_mm).astype(np.int64) + 1
    seg_of = np.repeat(np.arange(w.shape[0]), counts)
    starts = np.cumsum(counts) - counts
    k = np.arange(seg_of.size) - starts[seg_of]
    t = k / np.maximum(counts[seg_of] - 1, 1)
    x = w[seg_of, 0] + t * (w[seg_of, 2] - w[seg_of, 0])
    y = w[seg_of, 1] + t * (w[seg_of, 3] - w[seg_of, 1])
    return np.column_stack([x, y])


def segment_distance(points_mm: np.ndarray, walls_mm: np.ndarray) -> np.ndarray:
    """Distance (mm) from each of the (N, 2) points to the nearest of the (K, 4) segments."""
    p = np.asarray(points_mm, dtype=np.float64).reshape(-1, 2)
    w = np.asarray(walls_mm, dtype=np.float64).reshape(-1, 4)
    if w.shape[0] == 0:
        return np.full(p.shape[0], np.inf)
    ax, ay = w[:, 0][None, :], w[:, 1][None, :]
    dx, dy = (w[:, 2] - w[:, 0])[None, :], (w[:, 3] - w[:, 1])[None, :]
    px, py = p[:, 0][:, None], p[:, 1][:, None]
    ll = dx * dx + dy * dy
    with np.errstate(invalid="ignore", divide="ignore"):
        t = np.where(ll > 0, ((px - ax) * dx + (py - ay) * dy) / ll, 0.0)
    t = np.clip(t, 0.0, 1.0)
    ex = ax + t * dx - px
    ey = ay + t * dy - py
    return np.sqrt(ex * ex + ey * ey).min(axis=1)


def _mark_cells(pts: np.ndarray, cell: float, rows: int, cols: int, eps: float) -> np.ndarray:
    """Cells holding the points; a point within ``eps`` of a cell border marks both sides."""
    mask = np.zeros((rows, cols), dtype=bool)
    for ex in (-eps, eps):
        for ey in (-eps, eps):
            ix = np.floor((pts[:, 0] + ex) / cell).astype(np.int64)
            iy = np.floor((pts[:, 1] + ey) / cell).astype(np.int64)
            ok = (ix >= 0) & (ix < cols) & (iy >= 0) & (iy < rows)
            mask[iy[ok], ix[ok]] = True
    return mask


def _wall_raster(walls_mm: np.ndarray, width_mm: float, height_mm: float, cell: float,
                 step_mm: float, eps: float,
                 origin_mm: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
    """Cells of ``cell`` mm over the map area (lower-left corner ``origin_mm``) that a wall
    passes through (walls sampled every ``step_mm``; see :func:`_mark_cells` for ``eps``),
    shape (rows, cols)."""
    cols = int(math.ceil(width_mm / cell - 1e-9))
    rows = int(math.ceil(height_mm / cell - 1e-9))
    pts = sample_segments(walls_mm, step_mm) - np.asarray(origin_mm, dtype=np.float64)
    return _mark_cells(pts, cell, rows, cols, eps=eps)


def build_grid(walls_mm: np.ndarray, width_mm: float, height_mm: float, contains,
               mp: MapParams, origin_mm: tuple[float, float] = (0.0, 0.0)) -> OccupancyGrid:
    """The planner grid (thesis 5.1.1): wall cells + cells outside the corridor, inflated.

    The grid covers ``origin_mm`` + ``[0, width_mm] × [0, height_mm]``."""
    cell = float(mp.grid_cell_mm)
    wall_cells = _wall_raster(walls_mm, width_mm, height_mm, cell, cell / 8.0, eps=1.0,
                              origin_mm=origin_mm)
    rows, cols = wall_cells.shape
    cx = origin_mm[0] + (np.arange(cols) + 0.5) * cell
    cy = origin_mm[1] + (np.arange(rows) + 0.5) * cell
    gx, gy = np.meshgrid(cx, cy)
    outside = ~np.asarray(contains(gx, gy), dtype=bool)
    blocked = wall_cells | outside
    if mp.inflation_cells > 0:
        size = 2 * mp.inflation_cells + 1
        blocked = ndimage.binary_dilation(blocked, structure=np.ones((size, size), dtype=bool))
    for arr in (blocked, wall_cells, outside):
        arr.setflags(write=False)
    return OccupancyGrid(cell, blocked, wall_cells, outside,
                         (float(origin_mm[0]), float(origin_mm[1])))


def build_distance_field(walls_mm: np.ndarray, width_mm: float, height_mm: float,
                         mp: MapParams,
                         origin_mm: tuple[float, float] = (0.0, 0.0)) -> DistanceField:
    """Distance from each fine cell's centre to the nearest wall cell's centre, capped; the
    field covers ``origin_mm`` + ``[0, width_mm] × [0, height_mm]``."""
    cell = float(mp.distance_field_cell_mm)
    wall = _wall_raster(walls_mm, width_mm, height_mm, cell, cell / 3.0, eps=1e-6,
                        origin_mm=origin_mm)
    rows, cols = wall.shape
    # float32 (a millimetre field needs no more; the map keeps it for its lifetime)
    if wall.any():
        values = np.minimum(ndimage.distance_transform_edt(~wall) * cell,
                            mp.distance_field_max_mm).astype(np.float32)
    else:
        values = np.full((rows, cols), float(mp.distance_field_max_mm), dtype=np.float32)
    values.setflags(write=False)
    return DistanceField(cell, values, float(mp.distance_field_max_mm),
                         (float(origin_mm[0]), float(origin_mm[1])))


def goals_connected(bmap: BuildingMap) -> tuple[bool, dict[str, int]]:
    """Whether every door goal lies in one 8-connected component of free cells (no doors: True).

    Returns the verdict and the component label of each door's goal cell (0 = blocked cell).
    """
    labels, _ = ndimage.label(bmap.grid.free, structure=np.ones((3, 3), dtype=bool))
    comp: dict[str, int] = {}
    for d in bmap.doors:
        ix, iy = bmap.grid.to_cell(d.goal_mm[0], d.goal_mm[1])
        comp[d.name] = int(labels[iy, ix]) if bmap.grid.in_bounds(ix, iy) else 0
    values = set(comp.values())
    ok = 0 not in values and len(values) <= 1  # vacuously true without doors
    return ok, comp


# --------------------------------------------------------------------------------------------
# ROS map_server maps


def _read_pgm(path: Path, yaml_src: Path) -> np.ndarray:
    """An 8- or 16-bit PGM (P5 binary or P2 text) as an integer array, row 0 at the top."""
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise MapError(f"{yaml_src}: image {str(path)!r} not found") from None
    except OSError as exc:
        raise MapError(f"{yaml_src}: cannot read image {str(path)!r}: {exc.strerror}") from None
    magic = data[:2]
    if magic not in (b"P5", b"P2"):
        raise MapError(f"{path}: not a PGM image (starts with {data[:2]!r}, expected P5 or P2)")
    # Header: magic, width, height, maxval, separated by whitespace, '#' comments allowed.
    tokens: list[bytes] = []
    pos = 2
    while len(tokens) < 3:
        while pos < len(data) and data[pos : pos + 1].isspace():
            pos += 1
        if pos < len(data) and data[pos : pos + 1] == b"#":
            while pos < len(data) and data[pos : pos + 1] not in (b"\n", b"\r"):
                pos += 1
            continue
        start = pos
        while pos < len(data) and not data[pos : pos + 1].isspace():
            pos += 1
        if start == pos:
            raise MapError(f"{path}: PGM header is truncated")
        tokens.append(data[start:pos])
    try:
        w, h, maxval = (int(t) for t in tokens)
    except ValueError:
        raise MapError(f"{path}: PGM header is not numeric: {tokens!r}") from None
    if w <= 0 or h <= 0 or not 0 < maxval < 65536:
        raise MapError(f"{path}: PGM header out of range (width {w}, height {h}, max {maxval})")
    if magic == b"P5":
        pos += 1  # exactly one whitespace byte ends the header
        dtype = np.dtype(">u2") if maxval > 255 else np.dtype("u1")
        need = w * h * dtype.itemsize
        body = data[pos : pos + need]
        if len(body) < need:
            raise MapError(f"{path}: PGM pixel data is truncated ({len(body)} of {need} bytes)")
        img = np.frombuffer(body, dtype=dtype).reshape(h, w).astype(np.int64)
    else:
        try:
            vals = np.array(data[pos:].split(), dtype=np.int64)
        except ValueError:
            raise MapError(f"{path}: PGM pixel data is not numeric") from None
        if vals.size < w * h:
            raise MapError(f"{path}: PGM pixel data is truncated ({vals.size} of {w * h} values)")
        img = vals[: w * h].reshape(h, w)
    if maxval != 255:
        img = np.round(img * (255.0 / maxval)).astype(np.int64)
    return img


def _occupied_edges(occ: np.ndarray, free: np.ndarray, cell: float) -> np.ndarray:
    """Wall segments (mm, row 0 at the bottom) along the borders of occupied cells.

    A border is a wall where an occupied cell meets a non-occupied one, and where a free cell
    meets the image edge. Runs of collinear unit edges are merged into one segment.
    """
    rows, cols = occ.shape
    pad_occ = np.pad(occ, 1, constant_values=False)
    pad_free = np.pad(free, 1, constant_values=False)
    segs = []
    # Horizontal borders between padded rows j and j+1 (y = j·cell in the unpadded frame).
    lo_o, hi_o = pad_occ[:-1, 1:-1], pad_occ[1:, 1:-1]
    lo_f, hi_f = pad_free[:-1, 1:-1], pad_free[1:, 1:-1]
    edge_h = (lo_o != hi_o) | ((lo_f | hi_f) & ~(lo_f & hi_f) & ~(lo_o | hi_o)
                               & _is_border(rows + 1, cols, axis=0))
    segs.append(_runs(edge_h, cell, horizontal=True))
    lo_o, hi_o = pad_occ[1:-1, :-1], pad_occ[1:-1, 1:]
    lo_f, hi_f = pad_free[1:-1, :-1], pad_free[1:-1, 1:]
    edge_v = (lo_o != hi_o) | ((lo_f | hi_f) & ~(lo_f & hi_f) & ~(lo_o | hi_o)
                               & _is_border(rows, cols + 1, axis=1))
    segs.append(_runs(edge_v.T, cell, horizontal=False))
    return np.vstack(segs) if segs else np.empty((0, 4))


def _is_border(n0: int, n1: int, axis: int) -> np.ndarray:
    m = np.zeros((n0, n1), dtype=bool)
    if axis == 0:
        m[0, :] = m[-1, :] = True
    else:
        m[:, 0] = m[:, -1] = True
    return m


def _runs(mask: np.ndarray, cell: float, horizontal: bool) -> np.ndarray:
    """Merge runs of True along axis 1 of ``mask`` into segments.

    ``mask[j, i]`` is the unit edge at line ``j`` spanning ``[i, i+1]`` cells along the line.
    """
    if not mask.any():
        return np.empty((0, 4))
    p = np.pad(mask, ((0, 0), (1, 1)), constant_values=False).astype(np.int8)
    d = np.diff(p, axis=1)
    sj, si = np.nonzero(d == 1)
    ej, ei = np.nonzero(d == -1)
    # nonzero is row-major, so starts and ends pair up in order.
    line = sj.astype(np.float64) * cell
    a = si.astype(np.float64) * cell
    b = ei.astype(np.float64) * cell
    if horizontal:
        return np.column_stack([a, line, b, line])
    return np.column_stack([line, a, line, b])


def _load_ros(src: Path, mp: MapParams, rp: RobotParams) -> BuildingMap:
    try:
        text = src.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise MapError(f"{src}: no such map file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise MapError(f"{src}: cannot read the map file: {exc}") from None
    meta = parse_yaml(text, src, MapError)
    if not isinstance(meta, dict):
        raise MapError(f"{src}: expected a mapping of map_server keys")

    def num(key: str, default: float | None = None) -> float:
        v = meta.get(key, default)
        if v is None:
            raise MapError(f"{src}: key {key!r} is missing")
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise MapError(f"{src}: {key}: expected a number, got {v!r}")
        return float(v)

    image = meta.get("image")
    if not isinstance(image, str) or not image.strip():
        raise MapError(f"{src}: key 'image' is missing or not a file name")
    res_m = num("resolution")
    if res_m <= 0:
        raise MapError(f"{src}: resolution must be positive, got {res_m}")
    origin = meta.get("origin", [0.0, 0.0, 0.0])
    if (not isinstance(origin, list) or len(origin) not in (2, 3)
            or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in origin)):
        raise MapError(f"{src}: origin: expected [x, y, yaw] numbers, got {origin!r}")
    if len(origin) == 3 and abs(float(origin[2])) > 1e-9:
        raise MapError(f"{src}: origin: yaw {origin[2]} rad (a rotated map) is not supported; "
                       "rotate the image instead and give yaw 0")
    if not all(math.isfinite(float(v)) for v in origin):
        raise MapError(f"{src}: origin: expected finite numbers, got {origin!r}")
    negate = meta.get("negate", 0)
    if negate not in (0, 1, True, False):
        raise MapError(f"{src}: negate: expected 0 or 1, got {negate!r}")
    occ_t = num("occupied_thresh", 0.65)
    free_t = num("free_thresh", 0.196)
    if not 0 <= free_t <= occ_t <= 1:
        raise MapError(f"{src}: thresholds must satisfy 0 ≤ free_thresh ≤ occupied_thresh ≤ 1")
    mode = meta.get("mode", "trinary")
    if mode not in ("trinary", "scale", "raw"):
        raise MapError(f"{src}: mode: expected trinary, scale or raw, got {mode!r}")

    img_path = Path(image) if os.path.isabs(image) else src.parent / image
    if img_path.suffix.lower() not in (".pgm", ""):
        raise MapError(f"{src}: image {image!r}: only PGM images are supported")
    img = _read_pgm(img_path, src)[::-1]  # row 0 at the bottom (y up)
    if mode == "raw":
        occ = (img >= occ_t * 100) & (img <= 100)
        free = img <= free_t * 100
    else:
        p = img / 255.0 if negate else (255 - img) / 255.0
        occ = p > occ_t
        free = p < free_t
    cell = res_m * 1000.0
    rows, cols = img.shape
    width_mm, height_mm = cols * cell, rows * cell
    if not free.any():
        raise MapError(f"{src}: the image has no free cells")
    ox_mm, oy_mm = float(origin[0]) * 1000.0, float(origin[1]) * 1000.0
    corner = (ox_mm, oy_mm)
    walls = _occupied_edges(occ, free, cell) + np.array([ox_mm, oy_mm, ox_mm, oy_mm])
    free.setflags(write=False)

    def contains(x, y):
        return _raster_lookup(free, cell, np.asarray(x, float), np.asarray(y, float), corner)

    grid = build_grid(walls, width_mm, height_mm, contains, mp, corner)
    dist = build_distance_field(walls, width_mm, height_mm, mp, corner)
    door_rows, labels = _ros_doors(meta.get("doors"), src)
    all_walls = np.vstack([walls, door_rows]) if len(door_rows) else walls
    all_labels: list[str | None] = [None] * len(walls) + labels
    doors = _make_doors(all_walls, all_labels, contains, grid, rp, mp, src,
                        probe_mm=max(20.0, 2.0 * cell))
    glass = _glass_mask(doors, len(all_walls), mp, src)
    doors = [Door(d.name, d.label, d.segment_mm, d.mid_mm, d.normal, d.goal_mm, d.wall_index,
                  bool(glass[d.wall_index])) for d in doors]
    door_mask = np.array([lb is not None for lb in all_labels], dtype=bool)
    all_walls.setflags(write=False)
    return BuildingMap(
        source=str(src), kind="ros", width_mm=width_mm, height_mm=height_mm, walls_mm=all_walls,
        door_mask=door_mask, glass_door_mask=glass, line_ids=("",) * len(all_walls),
        doors=doors, polygons=[], corridor=None,
        corridor_area_m2=float(free.sum()) * cell * cell / 1e6, grid=grid, distance=dist,
        origin_mm=(ox_mm, oy_mm), free_raster=free, raster_cell_mm=cell,
        _door_index={d.name: d for d in doors},
    )


def _ros_doors(spec: Any, src: Path):
    if spec is None:
        return np.empty((0, 4)), []
    if not isinstance(spec, list):
        raise MapError(f"{src}: doors: expected a list of {{name, segment}}")
    rows, labels = [], []
    for j, item in enumerate(spec):
        if not isinstance(item, dict):
            raise MapError(f"{src}: doors[{j}]: expected {{name: ..., segment: [x1,y1,x2,y2]}}")
        name = str(item.get("name", "")).strip()
        if not name:
            raise MapError(f"{src}: doors[{j}]: a doorway with an empty name")
        seg = item.get("segment")
        if (not isinstance(seg, list) or len(seg) != 4
                or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in seg)):
            raise MapError(f"{src}: doors[{j}] ({name}): segment must be four numbers (metres)")
        x1, y1, x2, y2 = (float(v) * 1000.0 for v in seg)
        rows.append([x1, y1, x2, y2])
        labels.append(name)
    return np.asarray(rows, dtype=np.float64), labels
