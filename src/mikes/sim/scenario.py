"""What the simulated world holds beyond the map: boxes, walking people, glass doors, magnets.

A :class:`Scenario` is plain data. It is written by hand (YAML, keys below), or drawn at random
in the corridor with :func:`random_obstacles` (seeded, away from the door goals). All positions
are in mm in the map frame (the map file's world frame, y up).

YAML keys (every key optional)::

    boxes:                          # unmapped static obstacles
      - rect: {x_mm: 5000, y_mm: 3000, width_mm: 600, depth_mm: 400, angle_deg: 30}
      - polygon: [[1000, 1000], [1500, 1000], [1500, 1400]]     # vertices, mm
      - circle: {x_mm: 8000, y_mm: 2500, radius_mm: 200}        # a bin, a pillar
    people:                         # walking back and forth along their waypoints
      - {waypoints: [[2000, 2000], [9000, 2000]], speed_mm_s: 900, radius_mm: 250,
         start_mm: 0}
    glass_doors: [I12, wc]          # door names (of the map) whose doorway is glass
    compass_disturbances:           # local magnetic disturbances; [] = none,
      - {x_mm: 6000, y_mm: 2500, radius_mm: 1500, offset_deg: 20}   # absent = random ones

A malformed file raises :class:`ScenarioError` with one line naming the file and the key.
"""

from __future__ import annotations

import bisect
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mikes.errors import MikesError
from mikes.yamltext import parse_yaml


class ScenarioError(MikesError):
    """A scenario file or value that cannot be used (one line naming file and key)."""


@dataclass(frozen=True, eq=False)
class Box:
    """A static unmapped obstacle: a closed polygon, vertices (M, 2) in mm."""

    vertices_mm: np.ndarray

    def segments(self) -> np.ndarray:
        """The polygon's edges as (M, 4) rows x1, y1, x2, y2."""
        v = self.vertices_mm
        return np.hstack([v, np.roll(v, -1, axis=0)])


@dataclass(frozen=True, eq=False)
class Person:
    """A walking person: a circle that walks along its waypoints and back, forever.

    ``position(t)`` is the walk alone; in the world (:class:`mikes.sim.world.World`) a person
    who ``avoids_robot`` also slows down when the robot is ahead in the way and steps aside,
    as people in a corridor do.
    """

    waypoints_mm: np.ndarray  # (P, 2), P >= 2
    speed_mm_s: float = 900.0
    radius_mm: float = 250.0
    start_mm: float = 0.0  # distance already walked at time 0
    avoids_robot: bool = True

    def __post_init__(self) -> None:
        w = np.asarray(self.waypoints_mm, dtype=np.float64).reshape(-1, 2)
        if len(w) < 1:
            raise ValueError("a person needs at least one waypoint")
        pts = [(float(x), float(y)) for x, y in w]
        cum = [0.0]
        for (x0, y0), (x1, y1) in zip(pts[:-1], pts[1:], strict=True):
            cum.append(cum[-1] + math.hypot(x1 - x0, y1 - y0))
        object.__setattr__(self, "waypoints_mm", w)
        object.__setattr__(self, "_pts", pts)  # plain floats: position() runs every step
        object.__setattr__(self, "_cum", cum)

    def position(self, t_s: float) -> tuple[float, float]:
        """Centre (x_mm, y_mm) at time ``t_s`` (walking at full speed all the time)."""
        x, y, _, _ = self.at(self.start_mm + self.speed_mm_s * t_s)
        return x, y

    def at(self, walked_mm: float) -> tuple[float, float, float, float]:
        """Centre (x_mm, y_mm) and unit walking direction (ux, uy) after walking this far."""
        pts, cum = self._pts, self._cum
        total = cum[-1]
        if total <= 0.0:
            return pts[0][0], pts[0][1], 0.0, 0.0
        s = walked_mm % (2.0 * total)
        back = s > total
        if back:
            s = 2.0 * total - s
        i = min(bisect.bisect_right(cum, s) - 1, len(pts) - 2)
        seg = cum[i + 1] - cum[i]
        f = (s - cum[i]) / seg if seg > 0 else 0.0
        (x0, y0), (x1, y1) = pts[i], pts[i + 1]
        ux, uy = ((x1 - x0) / seg, (y1 - y0) / seg) if seg > 0 else (0.0, 0.0)
        if back:
            ux, uy = -ux, -uy
        return x0 + f * (x1 - x0), y0 + f * (y1 - y0), ux, uy


@dataclass(frozen=True)
class Disturbance:
    """A local magnetic disturbance: the compass reads ``offset_deg`` more inside half the
    radius, tapering linearly to nothing at ``radius_mm``."""

    x_mm: float
    y_mm: float
    radius_mm: float
    offset_deg: float

    def offset_at(self, x_mm: float, y_mm: float) -> float:
        """Compass offset in degrees at a point."""
        r = math.hypot(x_mm - self.x_mm, y_mm - self.y_mm) / max(self.radius_mm, 1e-9)
        if r >= 1.0:
            return 0.0
        return self.offset_deg * min(1.0, 2.0 * (1.0 - r))


@dataclass(frozen=True, eq=False)
class Scenario:
    """Everything unmapped in a simulated world.

    ``compass_disturbances`` None means "place SimParams.compass_disturbances at random";
    an empty list means none at all.
    """

    boxes: list[Box] = field(default_factory=list)
    people: list[Person] = field(default_factory=list)
    glass_doors: list[str] = field(default_factory=list)
    compass_disturbances: list[Disturbance] | None = None


# --------------------------------------------------------------------------------------------
# Shapes


def rect_box(x_mm: float, y_mm: float, width_mm: float, depth_mm: float,
             angle_deg: float = 0.0) -> Box:
    """A rectangle centred at (x, y), ``width`` along x and ``depth`` along y before rotating
    clockwise by ``angle_deg``."""
    a = math.radians(angle_deg)
    c, s = math.cos(a), math.sin(a)
    hw, hd = width_mm / 2.0, depth_mm / 2.0
    corners = np.array([[-hw, -hd], [hw, -hd], [hw, hd], [-hw, hd]])
    rot = np.array([[c, s], [-s, c]])  # clockwise rotation
    return Box(corners @ rot.T + np.array([x_mm, y_mm]))


def circle_box(x_mm: float, y_mm: float, radius_mm: float, sides: int = 16) -> Box:
    """A circle as a regular polygon that holds the circle (vertices just outside it)."""
    r = radius_mm / math.cos(math.pi / sides)
    a = np.arange(sides) * (2.0 * math.pi / sides)
    return Box(np.column_stack([x_mm + r * np.sin(a), y_mm + r * np.cos(a)]))


def circle_segments(x_mm: float, y_mm: float, radius_mm: float, sides: int = 12) -> np.ndarray:
    """The edges (sides, 4) of a polygon around a circle (for ray casting a person)."""
    return circle_box(x_mm, y_mm, radius_mm, sides).segments()


# --------------------------------------------------------------------------------------------
# YAML


def load_scenario(path: str | os.PathLike[str]) -> Scenario:
    """Read a scenario YAML file (keys in the module docstring)."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ScenarioError(f"{path}: cannot read scenario: {exc.strerror}") from None
    data = parse_yaml(text, path, ScenarioError)
    return scenario_from_dict({} if data is None else data, source=str(path))


def scenario_from_dict(data: Any, source: str = "<scenario>") -> Scenario:
    """Build a :class:`Scenario` from plain data, naming the bad key in a one-line error."""

    def bad(key: str, problem: str) -> ScenarioError:
        return ScenarioError(f"{source}: {key}: {problem}")

    if not isinstance(data, dict):
        raise bad("top level", "expected a mapping")
    known = {"boxes", "people", "glass_doors", "compass_disturbances"}
    for key in data:
        if key not in known:
            raise bad(str(key), f"unknown key (known: {', '.join(sorted(known))})")

    def number(key: str, value: Any) -> float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise bad(key, f"expected a number, got {value!r}")
        return float(value)

    def mapping(key: str, value: Any, required: set[str], optional: set[str]) -> dict:
        if not isinstance(value, dict):
            raise bad(key, "expected a mapping")
        for k in value:
            if k not in required | optional:
                raise bad(f"{key}.{k}", "unknown key")
        for k in sorted(required):
            if k not in value:
                raise bad(f"{key}.{k}", "missing")
        return {k: number(f"{key}.{k}", v) for k, v in value.items() if k != "waypoints"}

    def points(key: str, value: Any, least: int) -> np.ndarray:
        if not isinstance(value, list) or len(value) < least:
            raise bad(key, f"expected a list of at least {least} [x_mm, y_mm] points")
        for i, p in enumerate(value):
            if not isinstance(p, list) or len(p) != 2:
                raise bad(f"{key}[{i}]", "expected [x_mm, y_mm]")
            for v in p:
                number(f"{key}[{i}]", v)
        return np.asarray(value, dtype=np.float64)

    def items(key: str) -> list:
        value = data.get(key, [])
        if value is None:
            return []
        if not isinstance(value, list):
            raise bad(key, "expected a list")
        return value

    boxes: list[Box] = []
    for i, item in enumerate(items("boxes")):
        key = f"boxes[{i}]"
        if not isinstance(item, dict) or len(item) != 1:
            raise bad(key, "expected one of rect:, polygon:, circle:")
        kind, value = next(iter(item.items()))
        if kind == "rect":
            v = mapping(f"{key}.rect", value, {"x_mm", "y_mm", "width_mm", "depth_mm"},
                        {"angle_deg"})
            boxes.append(rect_box(v["x_mm"], v["y_mm"], v["width_mm"], v["depth_mm"],
                                  v.get("angle_deg", 0.0)))
        elif kind == "circle":
            v = mapping(f"{key}.circle", value, {"x_mm", "y_mm", "radius_mm"}, set())
            boxes.append(circle_box(v["x_mm"], v["y_mm"], v["radius_mm"]))
        elif kind == "polygon":
            boxes.append(Box(points(f"{key}.polygon", value, 3)))
        else:
            raise bad(key, f"unknown shape {kind!r} (rect, polygon, circle)")

    people: list[Person] = []
    for i, item in enumerate(items("people")):
        key = f"people[{i}]"
        v = mapping(key, item, {"waypoints"}, {"speed_mm_s", "radius_mm", "start_mm"})
        people.append(Person(points(f"{key}.waypoints", item["waypoints"], 2),
                             v.get("speed_mm_s", 900.0), v.get("radius_mm", 250.0),
                             v.get("start_mm", 0.0)))

    glass = items("glass_doors")
    for i, name in enumerate(glass):
        if not isinstance(name, str) or not name:
            raise bad(f"glass_doors[{i}]", f"expected a door name, got {name!r}")

    disturbances: list[Disturbance] | None = None
    if "compass_disturbances" in data:
        disturbances = []
        for i, item in enumerate(items("compass_disturbances")):
            v = mapping(f"compass_disturbances[{i}]", item,
                        {"x_mm", "y_mm", "radius_mm", "offset_deg"}, set())
            disturbances.append(Disturbance(v["x_mm"], v["y_mm"], v["radius_mm"],
                                            v["offset_deg"]))
    return Scenario(boxes, people, list(glass), disturbances)


# --------------------------------------------------------------------------------------------
# Random scenarios


def random_disturbances(bmap: Any, rng: np.random.Generator, count: int, offset_deg: float,
                        radius_mm: float) -> list[Disturbance]:
    """``count`` magnetic disturbances centred in the corridor, offsets ±``offset_deg``."""
    if count <= 0:
        return []
    centres = np.asarray(bmap.sample_free(count, rng), dtype=np.float64).reshape(-1, 2)
    signs = rng.choice([-1.0, 1.0], size=len(centres))
    return [Disturbance(float(x), float(y), radius_mm, float(s * offset_deg))
            for (x, y), s in zip(centres, signs, strict=True)]


def _point_segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    ab = b - a
    denom = float(ab @ ab)
    t = 0.0 if denom == 0.0 else min(1.0, max(0.0, float((p - a) @ ab) / denom))
    return float(np.hypot(*(a + t * ab - p)))


def _gap_across_mm(bmap: Any, c: np.ndarray, box: Box) -> float:
    """The free width ``box`` (centred at ``c``) leaves for passing it: over eight axes
    through ``c``, the wider of the two sides' free lengths (range to the mapped walls minus
    the box's own reach that way), and of those the narrowest — across a corridor that is the
    gap beside the box, whichever wall the box stands by."""
    from mikes.raycast import cast

    a = np.radians(np.arange(0.0, 360.0, 22.5))  # clockwise from map up
    u = np.column_stack([np.sin(a), np.cos(a)])
    reach = np.max((box.vertices_mm - c) @ u.T, axis=0)
    free = np.asarray(cast(bmap.walls_mm, c[0], c[1], a, 20000.0)) - reach
    half = len(a) // 2
    return float(np.min(np.maximum(free[:half], free[half:])))


def random_obstacles(
    bmap: Any,
    rng: np.random.Generator,
    n_boxes: int,
    n_people: int,
    *,
    keep_clear_xy: list[tuple[float, float]] | np.ndarray = (),
    keep_clear_mm: float = 1200.0,
    box_size_mm: tuple[float, float] = (350.0, 700.0),
    person_radius_mm: float = 250.0,
    person_speed_mm_s: tuple[float, float] = (500.0, 1200.0),
    walk_length_mm: tuple[float, float] = (3000.0, 9000.0),
    glass_doors: list[str] | None = None,
    attempts: int = 2000,
    min_gap_mm: float = 800.0,
) -> Scenario:
    """Boxes and walking people placed at random in the corridor.

    Boxes stand near a wall (their centre 0.1–0.5 m farther from the wall than their own
    half-diagonal) and leaves at least ``min_gap_mm`` free between it and the wall across (the
    lab's 1.7 m corridors: a 0.7 m box 0.5 m off one wall would close one), so a corridor is
    narrowed, not closed, and no box comes within
    ``keep_clear_mm`` of a door goal or of a ``keep_clear_xy`` point (a start pose); no
    person's walk passes within ``keep_clear_mm`` of a ``keep_clear_xy`` point. People walk
    back and forth on a straight line of sight clear of the walls. When the corridor is too
    crowded, fewer are placed (never an endless loop).
    """
    starts = np.array([np.asarray(p, dtype=np.float64) for p in keep_clear_xy]).reshape(-1, 2)
    goals = np.array([np.asarray(d.goal_mm, dtype=np.float64)
                      for d in getattr(bmap, "doors", [])]).reshape(-1, 2)
    clear_arr = np.vstack([goals, starts])

    def far_from_clear(p: np.ndarray, extra: float) -> bool:
        if len(clear_arr) == 0:
            return True
        return bool(np.min(np.hypot(*(clear_arr - p).T)) >= keep_clear_mm + extra)

    boxes: list[Box] = []
    tries = 0
    while len(boxes) < n_boxes and tries < attempts:
        tries += 1
        c = np.asarray(bmap.sample_free(1, rng), dtype=np.float64).reshape(2)
        w, d = rng.uniform(*box_size_mm, size=2)
        half_diag = 0.5 * math.hypot(w, d)
        wall = float(bmap.distance.lookup(c[0], c[1]))
        if not (half_diag + 100.0 <= wall <= half_diag + 500.0):
            continue
        if not far_from_clear(c, half_diag):
            continue
        if any(np.min(np.hypot(*(b.vertices_mm - c).T)) < half_diag + 800.0 for b in boxes):
            continue
        box = rect_box(c[0], c[1], w, d, float(rng.uniform(0.0, 180.0)))
        if _gap_across_mm(bmap, c, box) < min_gap_mm:
            continue
        boxes.append(box)

    people: list[Person] = []
    tries = 0
    while len(people) < n_people and tries < attempts:
        tries += 1
        a, b = np.asarray(bmap.sample_free(2, rng), dtype=np.float64).reshape(2, 2)
        length = float(np.hypot(*(b - a)))
        if not (walk_length_mm[0] <= length <= walk_length_mm[1]):
            continue
        f = np.linspace(0.0, 1.0, max(2, int(length / 100.0) + 1))
        line = a + f[:, None] * (b - a)
        if np.any(np.asarray(bmap.distance.lookup(line[:, 0], line[:, 1]))
                  < person_radius_mm + 100.0):
            continue
        if len(starts) and min(_point_segment_distance(p, a, b) for p in starts) < (
                keep_clear_mm + person_radius_mm):
            continue
        people.append(Person(np.vstack([a, b]), float(rng.uniform(*person_speed_mm_s)),
                             person_radius_mm, float(rng.uniform(0.0, 2.0 * length))))
    return Scenario(boxes, people, list(glass_doors or []), None)
