"""`mikes map info` / `mikes map render` as a user runs them: exit codes, one-line errors, JSON."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FIXTURE = ROOT / "tests" / "fixtures" / "maps" / "lab_small.svg"

JSON_KEYS = {
    "map", "format", "width_mm", "height_mm", "origin_mm", "wall_segments", "door_segments",
    "polygons",
    "corridor_area_m2", "door_count", "doors", "grid", "distance_field",
    "all_door_goals_reachable", "unreachable_doors",
}


def mikes(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "mikes", *args], cwd=ROOT, capture_output=True,
                          text=True, timeout=120)


def test_info_json_of_the_bundled_map():
    res = mikes("map", "info", "maps/pavilion_i.svg", "--json")
    assert res.returncode == 0, res.stderr
    info = json.loads(res.stdout)
    assert set(info) == JSON_KEYS
    assert (info["grid"]["cols"], info["grid"]["rows"]) == (184, 173)
    assert len(info["polygons"]) == 3
    assert info["polygons"][0]["role"] == "outer"
    assert set(info["polygons"][0]) == {"role", "vertices", "corners", "area_m2",
                                        "first_line_id", "last_line_id"}
    assert info["door_count"] == len(info["doors"]) >= 50
    assert set(info["doors"][0]) == {"name", "label", "mid_mm", "goal_mm", "width_mm", "glass",
                                     "reachable"}
    assert info["all_door_goals_reachable"] is True
    assert info["unreachable_doors"] == []
    assert info["door_segments"] == info["door_count"]
    assert set(info["grid"]) == {"cell_mm", "cols", "rows", "free_cells", "blocked_cells",
                                 "inflation_cells"}
    assert set(info["distance_field"]) == {"cell_mm", "cols", "rows", "max_mm"}


def test_info_text_of_the_fixture():
    res = mikes("map", "info", str(FIXTURE))
    assert res.returncode == 0, res.stderr
    out = res.stdout
    assert "40×32 cells of 25 cm" in out
    assert "mutually reachable: yes" in out
    for name in ("I1", "I2", "wc", "wc#2"):
        assert f"\n  {name} " in out


def test_render_writes_a_png(tmp_path):
    out = tmp_path / "sub" / "map.png"
    res = mikes("map", "render", str(FIXTURE), "-o", str(out), "--grid", "--scale", "30")
    assert res.returncode == 0, res.stderr
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "wrote" in res.stdout
    assert [p.name for p in out.parent.iterdir()] == ["map.png"]  # no temp file left behind


TRUNCATED = FIXTURE.read_text(encoding="utf-8")[:1200]
HEAD = '<svg xmlns="http://www.w3.org/2000/svg" width="100" height="100">'
OPEN = (HEAD + '<line x1="0" y1="0" x2="100" y2="0" lineId="0"/>'
        '<line x1="100" y1="0" x2="100" y2="100" lineId="1"/>'
        '<line x1="100" y1="100" x2="0" y2="100" lineId="2"/></svg>')
EMPTY_DOOR = (HEAD + '<line x1="0" y1="0" x2="100" y2="0" lineId="0" doors=""/></svg>')


@pytest.mark.parametrize(
    ("name", "text", "needle"),
    [
        ("truncated.svg", TRUNCATED, "not valid SVG/XML"),
        ("open.svg", OPEN, "polygon not closed"),
        ("emptydoor.svg", EMPTY_DOOR, "empty name"),
    ],
)
@pytest.mark.parametrize("action", ["info", "render"])
def test_bad_map_one_line_exit_2(tmp_path, name, text, needle, action):
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    res = mikes("map", action, str(path), "-o", str(tmp_path / "x.png")) if action == "render" \
        else mikes("map", action, str(path))
    assert res.returncode == 2
    assert "Traceback" not in res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1, res.stderr
    assert str(path) in lines[0] and needle in lines[0]
    assert not (tmp_path / "x.png").exists()


def test_missing_map_file(tmp_path):
    res = mikes("map", "info", str(tmp_path / "nope.svg"))
    assert res.returncode == 2 and "no such map file" in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1


def test_config_map_path_resolves_next_to_the_config(tmp_path):
    # /etc/mikes/mikes.yaml with map.path maps/lab.svg, run from an unrelated directory.
    etc = tmp_path / "etc" / "mikes"
    (tmp_path / "etc" / "maps").mkdir(parents=True)
    etc.mkdir(parents=True)
    (tmp_path / "etc" / "maps" / "lab.svg").write_text(FIXTURE.read_text(encoding="utf-8"),
                                                       encoding="utf-8")
    cfg = etc / "mikes.yaml"
    cfg.write_text("map:\n  path: maps/lab.svg\n", encoding="utf-8")
    run = tmp_path / "run"
    run.mkdir()
    res = subprocess.run([sys.executable, "-m", "mikes", "--config", str(cfg), "map", "info"],
                         cwd=run, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert str(tmp_path / "etc" / "maps" / "lab.svg") in res.stdout
    cfg.write_text("map:\n  path: maps/gone.svg\n", encoding="utf-8")
    res = subprocess.run([sys.executable, "-m", "mikes", "--config", str(cfg), "map", "info"],
                         cwd=run, capture_output=True, text=True, timeout=120)
    assert res.returncode == 2 and "Traceback" not in res.stderr
    line = res.stderr.strip()
    assert "\n" not in line and "tried" in line and str(etc / "maps" / "gone.svg") in line
