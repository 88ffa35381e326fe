"""A straight corridor in the lab's SVG format, for the tests (no tests here): featureless along
its length but for one door in the north wall, the look-alike case of the lab's map."""

from __future__ import annotations

from pathlib import Path

from mikes.config import Config
from mikes.mapmodel import load_map
from mikes.mcl.sensor import refined_distance_field


def corridor_svg(length_cm: int, width_cm: int, door_from_cm: int, door_to_cm: int) -> str:
    """The corridor's four walls; the north wall's part from ``door_from_cm`` to ``door_to_cm``
    is the doorway "D"."""
    lines = [(0, 0, door_from_cm, 0, None), (door_from_cm, 0, door_to_cm, 0, "D"),
             (door_to_cm, 0, length_cm, 0, None), (length_cm, 0, length_cm, width_cm, None),
             (length_cm, width_cm, 0, width_cm, None), (0, width_cm, 0, 0, None)]
    rows = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{length_cm}" height="{width_cm}">']
    for i, (x1, y1, x2, y2, door) in enumerate(lines):
        extra = f' doors="{door}"' if door else ""
        rows.append(f'<line x1="{x1}" y1="{y1}" x2="{x2}" y2="{y2}" lineId="{i}"{extra}/>')
    rows.append("</svg>")
    return "\n".join(rows)


def load_corridor(folder: Path, svg: str):
    """(default Config, the loaded map, its refined distance field) of ``svg`` written to
    ``folder``."""
    path = folder / "corridor.svg"
    path.write_text(svg, encoding="utf-8")
    cfg = Config()
    bmap = load_map(path, cfg.map, cfg.robot)
    return cfg, bmap, refined_distance_field(bmap)
