"""Scenarios: YAML loading with one-line errors, shapes, walking people, random placement."""

from __future__ import annotations

import numpy as np
import pytest

from mikes.mapmodel import load_map
from mikes.params import Config
from mikes.sim.scenario import (
    Person,
    ScenarioError,
    circle_box,
    load_scenario,
    random_obstacles,
    rect_box,
    scenario_from_dict,
)

CFG = Config()

GOOD = """
boxes:
  - rect: {x_mm: 5000, y_mm: 3000, width_mm: 600, depth_mm: 400, angle_deg: 30}
  - polygon: [[1000, 1000], [1500, 1000], [1500, 1400]]
  - circle: {x_mm: 8000, y_mm: 2500, radius_mm: 200}
people:
  - {waypoints: [[2000, 2000], [9000, 2000]], speed_mm_s: 900}
glass_doors: [I1]
compass_disturbances:
  - {x_mm: 6000, y_mm: 2500, radius_mm: 1500, offset_deg: -20}
"""


def test_yaml_scenario_loads(tmp_path):
    path = tmp_path / "s.yaml"
    path.write_text(GOOD, encoding="utf-8")
    s = load_scenario(path)
    assert len(s.boxes) == 3 and len(s.people) == 1
    assert s.glass_doors == ["I1"]
    assert s.compass_disturbances[0].offset_deg == -20
    assert s.people[0].radius_mm == 250.0
    assert load_scenario(tmp_path / "s.yaml").boxes[0].vertices_mm.shape == (4, 2)


def test_absent_disturbances_mean_random_and_empty_means_none():
    assert scenario_from_dict({}).compass_disturbances is None
    assert scenario_from_dict({"compass_disturbances": []}).compass_disturbances == []


@pytest.mark.parametrize(
    ("data", "needle"),
    [
        ({"boxs": []}, "boxs: unknown key"),
        ({"boxes": [{"rect": {"x_mm": 1}}]}, "boxes[0].rect.depth_mm: missing"),
        ({"boxes": [{"square": {}}]}, "boxes[0]: unknown shape 'square'"),
        ({"boxes": [{"polygon": [[0, 0], [1, 1]]}]}, "boxes[0].polygon: expected a list"),
        ({"people": [{"waypoints": [[0, 0]]}]}, "people[0].waypoints"),
        ({"people": [{"waypoints": [[0, 0], [1, "a"]]}]}, "expected a number, got 'a'"),
        ({"glass_doors": [3]}, "glass_doors[0]: expected a door name"),
        ([1, 2], "top level: expected a mapping"),
    ],
)
def test_bad_scenarios_give_one_line_errors(data, needle):
    with pytest.raises(ScenarioError) as err:
        scenario_from_dict(data, source="s.yaml")
    msg = str(err.value)
    assert needle in msg and msg.startswith("s.yaml: ") and "\n" not in msg


def test_unreadable_and_invalid_files(tmp_path):
    with pytest.raises(ScenarioError, match="cannot read scenario"):
        load_scenario(tmp_path / "missing.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("boxes: [\n", encoding="utf-8")
    with pytest.raises(ScenarioError, match="not valid YAML at line"):
        load_scenario(bad)


def test_shapes():
    r = rect_box(0, 0, 200, 100, 90)  # rotated a quarter turn clockwise: 100 wide, 200 deep
    assert np.ptp(r.vertices_mm[:, 0]) == pytest.approx(100)
    assert np.ptp(r.vertices_mm[:, 1]) == pytest.approx(200)
    c = circle_box(10, 20, 100)
    assert np.all(np.hypot(c.vertices_mm[:, 0] - 10, c.vertices_mm[:, 1] - 20) >= 100)
    assert c.segments().shape == (16, 4)


def test_person_walks_back_and_forth():
    p = Person(np.array([[0.0, 0.0], [1000.0, 0.0], [1000.0, 1000.0]]), 500.0)
    assert p.position(0.0) == (0.0, 0.0)
    assert p.position(3.0) == pytest.approx((1000.0, 500.0))
    assert p.position(4.0) == pytest.approx((1000.0, 1000.0))
    assert p.position(5.0) == pytest.approx((1000.0, 500.0))  # and back
    assert p.position(8.0) == pytest.approx((0.0, 0.0))


def test_random_obstacles_are_seeded_in_the_corridor_away_from_doors():
    bmap = load_map("tests/fixtures/maps/lab_small.svg", CFG.map, CFG.robot)
    start = (2000.0, 1000.0)
    a = random_obstacles(bmap, np.random.default_rng(3), 3, 2, keep_clear_xy=[start])
    b = random_obstacles(bmap, np.random.default_rng(3), 3, 2, keep_clear_xy=[start])
    assert len(a.boxes) >= 1 and len(a.people) >= 1
    for x, y in zip(a.boxes, b.boxes, strict=True):
        assert np.array_equal(x.vertices_mm, y.vertices_mm)
    goals = np.array([d.goal_mm for d in bmap.doors])
    for box in a.boxes:
        c = box.vertices_mm.mean(axis=0)
        assert bmap.contains(c[0], c[1])
        assert np.min(np.hypot(*(goals - c).T)) >= 1200
        assert np.hypot(c[0] - start[0], c[1] - start[1]) >= 1200
    for person in a.people:
        for t in (0.0, 3.0, 7.0):
            x, y = person.position(t)
            assert bmap.contains(x, y)


def test_random_boxes_narrow_a_narrow_corridor_but_never_close_it(tmp_path):
    """In a 1.7 m corridor (the lab's side corridors) every box leaves ``min_gap_mm`` free
    between it and the wall across; without that rule some of the same draws close it."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    from corridor_map import corridor_svg, load_corridor

    _, bmap, _ = load_corridor(tmp_path, corridor_svg(3000, 170, 1455, 1545))

    def gaps(min_gap_mm: float) -> list[float]:
        out = []
        for seed in range(12):
            scen = random_obstacles(bmap, np.random.default_rng(seed), 4, 0,
                                    min_gap_mm=min_gap_mm)
            for box in scen.boxes:
                y = box.vertices_mm[:, 1]
                out.append(max(float(y.min()), 1700.0 - float(y.max())))
        return out

    kept = gaps(800.0)
    assert kept and min(kept) >= 800.0 - 1.0
    assert min(gaps(0.0)) < 800.0
