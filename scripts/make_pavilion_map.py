#!/usr/bin/env python3
"""Write maps/pavilion_i_model.svg: our own model of pavilion I in the lab's SVG line format.

Usage: ``python scripts/make_pavilion_map.py [-o maps/pavilion_i_model.svg]`` (deterministic:
running it again gives the same file byte for byte). The robot's map is the lab's own
(``maps/pavilion_i.svg``); this tidy model (door niches, wide corridors, look-alike stretches
made on purpose) is kept for the tests and experiments that need its regularity.

The format is the lab's (thesis 5.1.1): one ``<line>`` per wall segment in centimetres, SVG y
growing downward, ``style="stroke:rgb(0,0,0);stroke-width:2"`` and a running ``lineId``;
doorways are stroke-width 4 with ``doors="NAME"``. A grey drawing-aid grid (lines without
``lineId``) and comments are included, as in the lab's file; the loader ignores both.

The model (not a survey: the layout is ours, made from robot.md and the thesis): a 4578×4303 cm
drawing with three closed polygons —

* the outer boundary of the corridor, a rectilinear outline whose outside is the offices along
  the façade (doors on it lead to them);
* the block of the computer rooms H3/H6 in the west, with a corridor ring around it;
* the atrium with its offices in the east, with a corridor ring around it; the two rings share
  the corridor between the blocks. The atrium block has a copier alcove (kopirka) in its east
  side and a lift lobby (vytah, wc) in its south side.

Corridors are 2.5 m wide between the straight walls (2.8 m in the east). The façade walls on
the drawing's border run 25 cm inside it, so that what is recessed into them stays inside the
drawing.

Every doorway sits at the back of a door niche: the wall steps back ``NICHE_DEPTH_CM`` away from
the corridor (into the room) over the door's width plus ``NICHE_SIDE_CM`` on each side, so a
lidar sees the niche's sides along otherwise flat walls. Niches only widen a corridor. A few
shallow recesses (``JOGS``, 15–20 cm, at irregular spacing) break up the long north and south
façades. The long east and west stretches with evenly spaced doors have no jogs: look-alike
corridors on purpose, as the real building has.
"""

from __future__ import annotations

import argparse
from pathlib import Path

WIDTH_CM = 4578
HEIGHT_CM = 4303
DOOR_CM = 90
NICHE_SIDE_CM = 15  # niche wider than the doorway by this on each side
NICHE_DEPTH_CM = 25  # how far the wall steps back at a doorway
GRID_STEP_CM = 100
BORDER_CM = 25  # façade walls on the drawing's border run this far inside it

B = BORDER_CM
# Each polygon: its corners in SVG cm (y down), in order, and for each edge (corner i to i+1)
# the doors on it as (centre coordinate along the edge's varying axis, label).
OUTER = [(1700, B), (WIDTH_CM - B, B), (WIDTH_CM - B, HEIGHT_CM - B), (1700, HEIGHT_CM - B),
         (1700, 3100), (B, 3100), (B, 1200), (1700, 1200)]
OUTER_DOORS: list[list[tuple[int, str]]] = [
    [(2100, "I1"), (2600, "I2"), (3100, "I3"), (3600, "I4"), (4100, "I5")],  # north façade
    [(450, "I6"), (950, "I7"), (1450, "I8"), (1950, "I9"), (2450, "I10"), (2950, "I11"),
     (3450, "I12"), (3950, "I13")],  # east façade: eight doors 5 m apart
    [(4000, "I14"), (2200, "I15")],  # south façade
    [(3700, "I16")],  # west of the south-east wing
    [(1300, "I17"), (800, "I18"), (350, "I19")],  # south of the H ring
    [(2650, "I20"), (2150, "I21"), (1650, "I22")],  # west façade
    [(350, "I23"), (800, "I24"), (1300, "I25")],  # north of the H ring
    [(600, "I26")],  # west of the north-east wing
]
# Shallow recesses in the outer façade walls: edge index → (from, to, depth) along the edge.
OUTER_JOGS: dict[int, list[tuple[int, int, int]]] = {
    0: [(2735, 2890, 20), (3720, 3810, 15)],  # north façade, between I2/I3 and I4/I5
    2: [(3480, 3860, 15), (2710, 2790, 20), (1800, 1980, 18)],  # the long south façade
    5: [(1300, 1480, 18)],  # west façade, north of I22
}
ATRIUM = [(1950, 250 + B), (4298 - B, 250 + B), (4298 - B, 1800), (4098 - B, 1800),
          (4098 - B, 2200), (4298 - B, 2200), (4298 - B, 4053 - B), (3400, 4053 - B),
          (3400, 3750), (2600, 3750), (2600, 4053 - B), (1950, 4053 - B)]
ATRIUM_DOORS: list[list[tuple[int, str]]] = [
    [(2350, "I27"), (2850, "I28"), (3350, "I29"), (3850, "I30")],  # north side
    [(700, "I31"), (1250, "I32")],  # east side, north of the alcove
    [],  # alcove
    [(2000, "kopirka")],  # back wall of the copier alcove
    [],
    [(2700, "I33"), (3200, "I34"), (3650, "I35")],  # east side, south of the alcove
    [(3850, "I36")],  # south side, east of the lobby
    [],
    [(3245, "wc"), (2950, "vytah")],  # back wall of the lift lobby
    [],
    [(2250, "I37")],  # south side, west of the lobby
    [(3550, "I38"), (3050, "I39"), (2550, "I40"), (2050, "I41"), (1550, "I42"),
     (1050, "I43"), (600, "I44")],  # west side: seven doors 5 m apart
]
COMPUTER_ROOMS = [(250 + B, 1450), (1700, 1450), (1700, 2850), (250 + B, 2850)]
COMPUTER_DOORS: list[list[tuple[int, str]]] = [
    [(700, "H3"), (1350, "I45")],  # north side
    [(2150, "wc")],  # east side
    [(900, "H6")],  # south side
    [],
]

WALL = 'style="stroke:rgb(0,0,0);stroke-width:2"'
DOORWAY = 'style="stroke:rgb(0,0,0);stroke-width:4"'
GREY = 'style="stroke:rgb(200,200,200);stroke-width:1"'


def room_sides(corners, outer: bool) -> list[tuple[int, int]]:
    """For each edge, the unit step (dx, dy) away from the corridor (into the rooms).

    The corridor is inside the outer polygon and outside the blocks.
    """
    n = len(corners)
    area2 = sum(corners[i][0] * corners[(i + 1) % n][1] - corners[(i + 1) % n][0] * corners[i][1]
                for i in range(n))
    sides = []
    for i, (x1, y1) in enumerate(corners):
        x2, y2 = corners[(i + 1) % n]
        dx, dy = (x2 > x1) - (x2 < x1), (y2 > y1) - (y2 < y1)
        left = (-dy, dx)  # the interior side when area2 > 0
        inward = left if area2 > 0 else (dy, -dx)
        sides.append((-inward[0], -inward[1]) if outer else inward)
    return sides


def edge_pieces(a, b, doors, jogs, room):
    """Split the edge a→b into wall and doorway pieces: [(p, q, label or None), ...].

    Each door gets a niche stepping ``room`` by NICHE_DEPTH_CM with the doorway across its
    back; each jog ``(from, to, depth)`` steps the wall back by ``depth`` between the two.
    """
    (x1, y1), (x2, y2) = a, b
    vertical = x1 == x2
    lo, hi = (y1, y2) if vertical else (x1, x2)
    sign = 1 if hi > lo else -1
    half = DOOR_CM // 2 + NICHE_SIDE_CM
    feats = []  # (start, end, depth, label, centre) in travel order
    for centre, label in doors:
        feats.append((centre - sign * half, centre + sign * half, NICHE_DEPTH_CM, label, centre))
    for p, q, depth in jogs:
        s, e = (p, q) if sign * (q - p) > 0 else (q, p)
        feats.append((s, e, depth, None, None))
    feats.sort(key=lambda f: sign * f[0])
    prev = lo
    for s, e, _depth, label, _c in feats:
        what = f"door {label}" if label else f"jog {s}…{e}"
        if not (sign * prev < sign * s and sign * e < sign * hi):
            raise SystemExit(f"{what} does not fit on edge {a}→{b} (overlaps or off the end)")
        prev = e

    def point(v, off=0):
        x, y = (x1, v) if vertical else (v, y1)
        return (x + room[0] * off, y + room[1] * off)

    pieces = []
    pos = lo
    for s, e, depth, label, centre in feats:
        pieces.append((point(pos), point(s), None))
        pieces.append((point(s), point(s, depth), None))
        if label is None:
            pieces.append((point(s, depth), point(e, depth), None))
        else:
            ds, de = centre - sign * DOOR_CM // 2, centre + sign * DOOR_CM // 2
            pieces.append((point(s, depth), point(ds, depth), None))
            pieces.append((point(ds, depth), point(de, depth), label))
            pieces.append((point(de, depth), point(e, depth), None))
        pieces.append((point(e, depth), point(e), None))
        pos = e
    pieces.append((point(pos), point(hi), None))
    return [(p, q, label) for p, q, label in pieces if p != q]


def polygon_lines(corners, doors, jogs, outer, first_id):
    lines = []
    lid = first_id
    sides = room_sides(corners, outer)
    for i, a in enumerate(corners):
        b = corners[(i + 1) % len(corners)]
        for p, q, label in edge_pieces(a, b, doors[i], jogs.get(i, []), sides[i]):
            if label is None:
                lines.append(f'<line x1="{p[0]}" y1="{p[1]}" x2="{q[0]}" y2="{q[1]}" {WALL} '
                             f'lineId="{lid}" />')
            else:
                lines.append(f'<line x1="{p[0]}" y1="{p[1]}" x2="{q[0]}" y2="{q[1]}" {DOORWAY} '
                             f'lineId="{lid}" doors="{label}"/>')
            lid += 1
    return lines, lid


def build() -> str:
    out = [
        '<?xml version="1.0" encoding="UTF-8" standalone="no"?>',
        "<!-- Pavilion I, FMFI UK: a model for the robot Mikes, drawn in the lab's format.",
        "     Units: centimetres, y grows downward. Lines with lineId are walls; lines with",
        "     doors=\"NAME\" are doorways. Grey lines without lineId are a drawing-aid grid.",
        f"     Each doorway sits at the back of a {NICHE_DEPTH_CM} cm deep door niche.",
        "     Generated by scripts/make_pavilion_map.py; edit that script, not this file. -->",
        f'<svg xmlns="http://www.w3.org/2000/svg" height="{HEIGHT_CM}" width="{WIDTH_CM}">',
        f"<!-- drawing aid: grey grid every {GRID_STEP_CM} cm (not walls) -->",
    ]
    for x in range(GRID_STEP_CM, WIDTH_CM, GRID_STEP_CM):
        out.append(f'<line x1="{x}" y1="0" x2="{x}" y2="{HEIGHT_CM}" {GREY} />')
    for y in range(GRID_STEP_CM, HEIGHT_CM, GRID_STEP_CM):
        out.append(f'<line x1="0" y1="{y}" x2="{WIDTH_CM}" y2="{y}" {GREY} />')
    lid = 0
    for title, corners, doors, jogs, outer in (
        ("outer boundary of the corridor", OUTER, OUTER_DOORS, OUTER_JOGS, True),
        ("the atrium and its offices", ATRIUM, ATRIUM_DOORS, {}, False),
        ("the computer rooms H3 and H6", COMPUTER_ROOMS, COMPUTER_DOORS, {}, False),
    ):
        out.append(f"<!-- {title} -->")
        lines, lid = polygon_lines(corners, doors, jogs, outer, lid)
        out.extend(lines)
    out.append("</svg>")
    return "\n".join(out) + "\n"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    root = Path(__file__).resolve().parents[1]
    parser.add_argument("-o", "--output", default=str(root / "maps" / "pavilion_i_model.svg"))
    args = parser.parse_args()
    Path(args.output).parent.mkdir(parents=True, exist_ok=True)
    Path(args.output).write_text(build(), encoding="utf-8")
    print(f"wrote {args.output}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
