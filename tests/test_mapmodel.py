"""Map model: the lab's SVG and ROS maps into one interface; grid, distance field, ray casting."""

from __future__ import annotations

import importlib.util
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import shapely

from mikes import raycast
from mikes.mapmodel import (
    MapError,
    UnknownDoor,
    goals_connected,
    load_map,
    resolve_map_path,
    segment_distance,
)
from mikes.params import MapParams, RobotParams

ROOT = Path(__file__).resolve().parents[1]
FIXTURE = ROOT / "tests" / "fixtures" / "maps" / "lab_small.svg"
PAVILION = ROOT / "maps" / "pavilion_i.svg"  # the lab's own map: the robot's default
# Our tidy model of the building (scripts/make_pavilion_map.py): its door niches, wide corridors
# and look-alike stretches made on purpose are what the generator tests check.
MODEL = ROOT / "maps" / "pavilion_i_model.svg"
MP = MapParams()
RP = RobotParams()


@pytest.fixture(scope="module")
def small():
    return load_map(FIXTURE, MP, RP)


@pytest.fixture(scope="module")
def pavilion():
    return load_map(PAVILION, MP, RP)


@pytest.fixture(scope="module")
def model():
    return load_map(MODEL, MP, RP)


# -------------------------------------------------------------------------- the lab's format


def test_fixture_walls_doors_and_aids(small):
    # 16 lines with lineId; the 7 grey grid lines, the comments and the <text> are ignored.
    assert small.walls_mm.shape == (16, 4)
    assert small.width_mm == 10000 and small.height_mm == 8000
    assert [d.name for d in small.doors] == ["I1", "I2", "wc", "wc#2"]
    assert [d.label for d in small.doors] == ["I1", "I2", "wc", "wc"]
    assert int(small.door_mask.sum()) == 4
    assert not small.glass_door_mask.any()


def test_fixture_frame_is_mm_y_up(small):
    i1 = small.door("I1")
    # SVG x=0, y 265..352 cm → map x=0, y=(800-352)*10..(800-265)*10 mm.
    assert np.allclose(sorted(i1.segment_mm[[1, 3]]), [4480, 5350])
    assert np.allclose(i1.mid_mm, [0, 4915])
    assert np.allclose(i1.normal, [1, 0])  # into the corridor, away from the x=0 wall


def test_fixture_polygons_from_connectivity(small):
    assert [p.role for p in small.polygons] == ["outer", "inner"]
    outer, block = small.polygons
    assert outer.area_m2 == pytest.approx(80.0)
    assert block.area_m2 == pytest.approx(8.0)
    assert block.corner_count == 4
    assert small.corridor_area_m2 == pytest.approx(72.0)
    # lineId 7 ended 0.4 cm off the corner (0, 0): snapped, so the outline is exact.
    assert np.isclose(np.abs(small.walls_mm[:, :2]).sum(axis=1), 0).any()


def test_door_goals_in_front_clear_and_free(small, pavilion):
    for bmap in (small, pavilion):
        goals = np.array([d.goal_mm for d in bmap.doors])
        assert bmap.contains(goals[:, 0], goals[:, 1]).all()
        clear = segment_distance(goals, bmap.walls_mm)
        assert (clear >= RP.radius_mm + MP.door_goal_margin_mm - 1e-6).all()
        assert bmap.grid.is_free_xy(goals[:, 0], goals[:, 1]).all()
        for d in bmap.doors:  # on the doorway's normal through its middle
            off = d.goal_mm - d.mid_mm
            assert abs(off[0] * d.normal[1] - off[1] * d.normal[0]) < 1e-6
            assert off @ d.normal > 0


def test_duplicate_names_addressable_and_unknown_lists_close(small):
    assert small.door("wc").mid_mm[1] > small.door("wc#2").mid_mm[1]
    assert small.door("WC#2") is small.door("wc#2")
    with pytest.raises(UnknownDoor) as info:
        small.door("I3")
    assert "I1" in str(info.value) and "\n" not in str(info.value)


def test_generated_names_never_collide_with_literal_ones(tmp_path):
    text = FIXTURE.read_text(encoding="utf-8").replace('doors="I2"', 'doors="wc#2"')
    path = tmp_path / "names.svg"
    path.write_text(text, encoding="utf-8")
    bmap = load_map(path, MP, RP)
    assert bmap.door_names == ["I1", "wc#2", "wc", "wc#3"]
    assert bmap.door("wc#3").label == "wc"


def test_glass_doors_from_params(tmp_path):
    bmap = load_map(FIXTURE, replace(MP, glass_doors=["wc"]), RP)
    assert [d.name for d in bmap.doors if d.glass] == ["wc", "wc#2"]
    assert int(bmap.glass_door_mask.sum()) == 2
    assert (bmap.glass_door_mask <= bmap.door_mask).all()
    with pytest.raises(MapError, match="glass_doors names 'I9'"):
        load_map(FIXTURE, replace(MP, glass_doors=["I9"]), RP)


def test_namespaces_and_prefixed_attributes(tmp_path):
    text = FIXTURE.read_text(encoding="utf-8").replace(
        '<svg xmlns="http://www.w3.org/2000/svg"',
        '<svg:svg xmlns:svg="http://www.w3.org/2000/svg"').replace("</svg>", "</svg:svg>")
    text = text.replace("<line ", "<svg:line ")
    path = tmp_path / "ns.svg"
    path.write_text(text, encoding="utf-8")
    bmap = load_map(path, MP, RP)
    assert len(bmap.doors) == 4 and bmap.walls_mm.shape == (16, 4)


# -------------------------------------------------------------------------- the bundled map


def test_pavilion_acceptance(pavilion):
    # The lab's map: 54 doorways under 51 names (wc, I14 and I32 twice, the second of each
    # addressable as NAME#2; the shared README's "52 distinct names" miscounts), 3 polygons, a
    # 184 × 173 grid.
    assert pavilion.grid.shape == (173, 184)  # rows × cols: 184×173 cells
    assert (pavilion.grid.cols, pavilion.grid.rows) == (184, 173)
    assert len(pavilion.polygons) == 3
    assert len(pavilion.doors) == 54
    labels = [d.label for d in pavilion.doors]
    assert len(set(labels)) == 51
    for name in ("I1", "I13", "I24A", "I24B", "I33ab", "I33b", "I45", "H3", "H6", "vytah",
                 "kopirka", "m"):
        assert name in labels
    for name in ("wc", "I14", "I32"):
        assert labels.count(name) == 2 and f"{name}#2" in pavilion.door_names
    assert len(set(pavilion.door_names)) == 54
    ok, comp = goals_connected(pavilion)
    assert ok and len(set(comp.values())) == 1


def test_pavilion_corridors_are_narrow(pavilion):
    # The lab's corridors are 1.4-1.8 m wide and the middle corridor is entered through necks
    # 1.14 m and 1.19 m wide: eroding by 0.6 m cuts it off, by 0.55 m the corridor stays one
    # piece; the 25 cm grid still keeps a lane through every neck (all goals reachable above).
    assert pavilion.corridor.buffer(-600).geom_type == "MultiPolygon"
    assert pavilion.corridor.buffer(-550).geom_type == "Polygon"


def test_model_acceptance(model):
    assert (model.grid.cols, model.grid.rows) == (184, 173)
    assert len(model.polygons) == 3
    assert len(model.doors) >= 50
    labels = [d.label for d in model.doors]
    for name in [f"I{i}" for i in range(1, 46)] + ["H3", "H6", "vytah", "kopirka"]:
        assert name in labels
    assert labels.count("wc") == 2 and "wc#2" in model.door_names
    ok, comp = goals_connected(model)
    assert ok and len(set(comp.values())) == 1


def test_model_corridors_are_wide(model):
    # Eroding the corridor by 1.245 m leaves it in one piece with both blocks still as holes:
    # no corridor is narrower than 2.49 m (door niches and jogs only widen it).
    core = model.corridor.buffer(-1245)
    assert core.geom_type == "Polygon"
    assert len(core.interiors) == 2
    # The 25 cm grid with one cell of inflation keeps a lane in every corridor.
    assert model.grid.free_cells * 0.0625 > 0.6 * model.corridor_area_m2


NICHE_DEPTH_MM = 250.0
NICHE_SIDE_MM = 150.0


def test_model_doorways_sit_in_niches(model):
    # Half-way into each niche the corridor reaches past the doorway's ends by the niche's side
    # width and no farther; beyond the niche's mouth the corridor runs along the wall.
    for d in model.doors:
        t = np.array([-d.normal[1], d.normal[0]])
        half = d.width_mm / 2
        inside, beyond, past = [], [], []
        for side in (-1, 1):
            inside.append(d.mid_mm + d.normal * NICHE_DEPTH_MM / 2
                          + side * t * (half + NICHE_SIDE_MM - 50))
            beyond.append(d.mid_mm + d.normal * NICHE_DEPTH_MM / 2
                          + side * t * (half + NICHE_SIDE_MM + 50))
            past.append(d.mid_mm + d.normal * (NICHE_DEPTH_MM + 100)
                        + side * t * (half + NICHE_SIDE_MM + 200))
        for pts, want in ((inside, True), (beyond, False), (past, True)):
            pts = np.array(pts)
            assert (model.contains(pts[:, 0], pts[:, 1]) == want).all(), (d.name, want)


def test_model_goals_in_front_of_the_niches(model):
    # The goal is out of the niche, in the corridor on the door's side, and the straight line
    # from it to the doorway's middle meets no wall before the doorway.
    for d in model.doors:
        off = d.goal_mm - d.mid_mm
        assert off @ d.normal > NICHE_DEPTH_MM, d.name
        dist = float(np.hypot(*off))
        heading = math.atan2(-off[0], -off[1])  # clockwise from +y, towards the doorway
        r = raycast.cast(model.walls_mm, d.goal_mm[0], d.goal_mm[1], heading, 10000.0)
        assert r == pytest.approx(dist, abs=1.0), d.name
        assert off @ d.normal < NICHE_DEPTH_MM + 1250, d.name  # on the door's half of it


def test_model_east_corridor_looks_alike(model):
    # The east façade's doors are 5 m apart with nothing else on the stretch: the view from its
    # corridor repeats every 5 m (look-alike places for the localizer, on purpose) ...
    i7, i8 = model.door("I7"), model.door("I8")
    assert i7.mid_mm[1] - i8.mid_mm[1] == pytest.approx(5000)
    x = i7.goal_mm[0]
    ys = np.arange(i8.mid_mm[1] - 2500, i8.mid_mm[1] + 2500, 100.0)
    ang = np.linspace(-math.pi, math.pi, 90, endpoint=False)
    a = raycast.cast(model.walls_mm, x, ys[:, None], ang[None, :], 2000.0)
    b = raycast.cast(model.walls_mm, x, ys[:, None] + 5000.0, ang[None, :], 2000.0)
    assert np.allclose(a, b)
    # ... while the north façade's jogs make its stretches differ.
    i2, i3 = model.door("I2"), model.door("I3")
    y = i2.goal_mm[1]
    xs = np.arange(i2.mid_mm[0], i3.mid_mm[0], 100.0)
    a = raycast.cast(model.walls_mm, xs[:, None], y, ang[None, :], 2000.0)
    b = raycast.cast(model.walls_mm, xs[:, None] - 5000.0, y, ang[None, :], 2000.0)
    assert not np.allclose(a, b)


def test_generator_reproduces_the_bundled_map():
    spec = importlib.util.spec_from_file_location("make_map", ROOT / "scripts" /
                                                  "make_pavilion_map.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    assert module.build() == MODEL.read_text(encoding="utf-8")


# -------------------------------------------------------------------------- queries


def test_contains_vectorised_agrees_with_scalar_and_shapely(pavilion):
    rng = np.random.default_rng(7)
    pts = rng.uniform((-1000, -1000), (pavilion.width_mm + 1000, pavilion.height_mm + 1000),
                      size=(400, 2))
    vec = pavilion.contains(pts[:, 0], pts[:, 1])
    assert vec.dtype == bool and vec.shape == (400,)
    scalar = [pavilion.contains(float(x), float(y)) for x, y in pts]
    assert all(isinstance(s, bool) for s in scalar)
    assert list(vec) == scalar
    ref = [pavilion.corridor.contains(shapely.Point(x, y)) for x, y in pts]
    assert list(vec) == ref
    assert 0 < vec.sum() < 400
    grid2 = pavilion.contains(pts[:, 0].reshape(20, 20), pts[:, 1].reshape(20, 20))
    assert grid2.shape == (20, 20)


def test_sample_free_in_corridor_and_seeded(pavilion):
    a = pavilion.sample_free(500, np.random.default_rng(1))
    b = pavilion.sample_free(500, np.random.default_rng(1))
    assert a.shape == (500, 2) and np.array_equal(a, b)
    assert pavilion.contains(a[:, 0], a[:, 1]).all()


def test_distance_field_known_geometry(small):
    df = small.distance
    assert df.shape == (160, 200) and df.cell_mm == 50
    # Corridor point 1.5 m from the west wall, far from everything else.
    assert df.lookup(1500, 4000) == pytest.approx(1500, abs=df.cell_mm)
    # Between the block's west side (x=3000) and the outer wall: nearest is 1 m away.
    assert df.lookup(2000, 4000) == pytest.approx(1000, abs=df.cell_mm)
    # Inside the block, 1 m from its north and south sides.
    assert df.lookup(5000, 4000) == pytest.approx(1000, abs=df.cell_mm)
    # On a wall: about zero; off the map: the cap.
    assert df.lookup(0, 4000) <= df.cell_mm
    assert df.lookup(-5, 4000) == df.max_mm
    assert df.lookup(20000, 4000) == df.max_mm
    xs = np.array([1500.0, 2000.0, np.nan, -1.0])
    out = df.lookup(xs, np.full(4, 4000.0))
    assert out.shape == (4,) and out[2] == df.max_mm and out[3] == df.max_mm
    # Against exact segment distances at random corridor points: within a fine cell.
    pts = small.sample_free(300, np.random.default_rng(2))
    exact = np.minimum(segment_distance(pts, small.walls_mm), df.max_mm)
    assert np.abs(df.lookup(pts[:, 0], pts[:, 1]) - exact).max() <= df.cell_mm * 1.5


def test_distance_field_is_capped(small):
    capped = load_map(FIXTURE, replace(MP, distance_field_max_mm=500), RP)
    assert capped.distance.values_mm.max() == 500
    assert capped.distance.lookup(1500, 4000) == 500


def test_grid_cells_blocked_by_walls_outside_and_inflation(small):
    g = small.grid
    assert g.shape == (32, 40) and g.cell_mm == 250
    bare = load_map(FIXTURE, replace(MP, inflation_cells=0), RP).grid
    # The block's south wall y=3000 lies on a cell border: both neighbouring rows are wall cells.
    ix, _ = bare.to_cell(4000, 3000)
    assert bare.walls[11, ix] and bare.walls[12, ix]
    assert not bare.walls[10, ix]
    # Inside the block is outside the corridor.
    assert bare.blocked[15, 20] and bare.outside[15, 20]
    # Inflation grows by exactly one cell.
    assert not bare.blocked[10, ix] and g.blocked[10, ix] and not g.blocked[9, ix]
    assert g.free_cells < bare.free_cells
    # Conversions.
    assert g.to_cell(260.0, 510.0) == (1, 2)
    assert g.to_world(1, 2) == (375.0, 625.0)
    ixs, iys = g.to_cell(np.array([0.0, 9999.0]), np.array([0.0, 7999.0]))
    assert list(ixs) == [0, 39] and list(iys) == [0, 31]
    assert not g.is_free(-1, 5) and not g.is_free(40, 5)


# -------------------------------------------------------------------------- bad input


def _write(tmp_path, name, text):
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


SVG_HEAD = '<svg xmlns="http://www.w3.org/2000/svg" width="1000" height="800">\n'


def _line(lid, x1, y1, x2, y2, door=None):
    d = f' doors="{door}"' if door is not None else ""
    return (f'<line x1="{x1}" y1="{y1}" x2="{x2}" y2="{y2}" '
            f'style="stroke:rgb(0,0,0);stroke-width:2" lineId="{lid}"{d} />\n')


SQUARE = [(0, 0, 1000, 0), (1000, 0, 1000, 800), (1000, 800, 0, 800), (0, 800, 0, 0)]


@pytest.mark.parametrize(
    ("name", "text", "needle"),
    [
        ("truncated.svg", FIXTURE.read_text(encoding="utf-8")[:1500], "not valid SVG/XML at line"),
        ("letters.svg", SVG_HEAD + _line(0, "zero", 0, 1000, 0) + "</svg>",
         "lineId='0' attribute x1 is not a number: 'zero'"),
        ("missing.svg", SVG_HEAD + '<line x1="0" y1="0" x2="5" lineId="3"/>' + "</svg>",
         "lineId='3' attribute y2 is missing"),
        ("nowalls.svg", SVG_HEAD + '<line x1="0" y1="0" x2="5" y2="5"/>' + "</svg>",
         "no wall lines"),
        ("open.svg", SVG_HEAD + "".join(_line(i, *s) for i, s in enumerate(SQUARE[:3]))
         + "</svg>", "polygon not closed"),
        ("gap.svg", SVG_HEAD + "".join(_line(i, *s) for i, s in enumerate(SQUARE[:3]))
         + _line(3, 0, 800, 0, 5) + "</svg>", "polygon not closed: line lineId="),
        ("emptydoor.svg", SVG_HEAD + _line(0, 0, 0, 500, 0) + _line(1, 500, 0, 590, 0, door="")
         + "</svg>", "lineId='1' is a doorway with an empty name"),
        ("blankdoor.svg", SVG_HEAD + _line(0, 0, 0, 500, 0) + _line(1, 500, 0, 590, 0, door="  ")
         + "</svg>", "empty name"),
        ("branch.svg", SVG_HEAD + "".join(_line(i, *s) for i, s in enumerate(SQUARE))
         + _line(9, 0, 0, 500, 400) + _line(10, 500, 400, 1000, 0) + "</svg>", "branch at (0, 0)"),
        ("notsvg.svg", "<html><line x1='0'/></html>", "root element is <html>"),
        ("outside.svg", SVG_HEAD + _line(0, 0, 0, 2000, 0) + "</svg>", "outside the drawing"),
        ("map.png", "x", "unknown map format '.png'"),
    ],
)
def test_bad_svg_one_line(tmp_path, name, text, needle):
    path = _write(tmp_path, name, text)
    with pytest.raises(MapError) as info:
        load_map(path, MP, RP)
    msg = str(info.value)
    assert msg.startswith(str(path)), msg
    assert needle in msg, msg
    assert "\n" not in msg


def test_missing_file(tmp_path):
    with pytest.raises(MapError, match="no such map file"):
        load_map(tmp_path / "nope.svg", MP, RP)
    with pytest.raises(MapError, match="no such map file"):
        load_map(tmp_path / "nope.yaml", MP, RP)


# -------------------------------------------------------------------------- ROS map_server


def _pgm_room(free=254, occ=0, unknown=205):
    """A 40×30 px room (0.1 m/px): occupied border, free inside, a 6×4 occupied pillar, and an
    unknown patch outside the room's east wall."""
    img = np.full((30, 40), free, dtype=np.uint8)
    img[0, :] = img[-1, :] = occ
    img[:, 0] = img[:, 33] = occ
    img[:, 34:] = unknown
    img[10:14, 15:21] = occ  # picture rows 10..13 (from the top), columns 15..20
    return img


def _write_pgm(path, img, binary=True):
    h, w = img.shape
    if binary:
        path.write_bytes(f"P5\n# made by a test\n{w} {h}\n255\n".encode() + img.tobytes())
    else:
        body = "\n".join(" ".join(str(v) for v in row) for row in img)
        path.write_text(f"P2\n{w} {h}\n255\n{body}\n", encoding="ascii")


def _ros(tmp_path, img, extra="", binary=True, name="room"):
    _write_pgm(tmp_path / f"{name}.pgm", img, binary)
    return _write(tmp_path, f"{name}.yaml",
                  f"image: {name}.pgm\nresolution: 0.1\norigin: [-2.0, -1.0, 0.0]\nnegate: 0\n"
                  f"occupied_thresh: 0.65\nfree_thresh: 0.196\n{extra}")


@pytest.mark.parametrize("binary", [True, False])
def test_ros_map_loads_into_the_same_interface(tmp_path, binary):
    path = _ros(tmp_path, _pgm_room(), "mode: trinary\ndoors:\n  - {name: lab, segment: "
                "[-1.9, 0.5, -1.9, 1.3]}\n", binary=binary)
    bmap = load_map(path, MP, RP)
    assert bmap.kind == "ros"
    assert (bmap.width_mm, bmap.height_mm) == (4000, 3000)
    # Everything is in the ROS world frame: the image's lower-left corner is at the origin.
    assert bmap.origin_mm == (-2000.0, -1000.0)
    assert bmap.bounds_mm == (-2000.0, -1000.0, 2000.0, 2000.0)
    assert bmap.in_bounds(-1999.0, -999.0) and not bmap.in_bounds(-2001.0, 0.0)
    # Inside the room, not in the pillar (picture rows 10..13 → y 600..1000 mm), not outside.
    assert bmap.contains(-1000, 0)
    assert not bmap.contains(-200, 800)
    assert not bmap.contains(1600, 500)  # unknown patch
    assert bmap.contains(np.array([-1000.0, -200.0]), np.array([0.0, 800.0])).tolist() == [
        True, False]
    assert bmap.corridor_area_m2 == pytest.approx((32 * 28 - 24) * 0.01)
    # Walls along the occupied cells: a ray east from (-1000, -500) hits the inner face of the
    # east border column (x = -2000 + 3300) at 2300 mm.
    r = raycast.cast(bmap.walls_mm, -1000.0, -500.0, math.pi / 2, 8000.0)
    assert r == pytest.approx(2300.0)
    # North from under the pillar: its south face is at y = -1000 + (30-14)·100 = 600 mm.
    assert raycast.cast(bmap.walls_mm, -200.0, -500.0, 0.0, 8000.0) == pytest.approx(1100.0)
    assert bmap.distance.lookup(-1000, 0) == pytest.approx(781, abs=75)  # pillar corner
    assert bmap.distance.lookup(5000, 5000) == bmap.distance.max_mm  # off the map
    assert bmap.grid.shape == (12, 16)
    assert bmap.grid.to_cell(-1999.0, -999.0) == (0, 0)
    assert bmap.grid.to_world(0, 0) == pytest.approx((-1875.0, -875.0))
    assert bmap.grid.is_free_xy(-1000.0, 0.0) and not bmap.grid.is_free_xy(1000.0, 0.0)
    pts = bmap.sample_free(200, np.random.default_rng(3))
    assert bmap.contains(pts[:, 0], pts[:, 1]).all() and pts[:, 0].min() < 0
    # The door given in ROS world metres stays there.
    door = bmap.door("lab")
    assert np.allclose(door.mid_mm, [-1900.0, 900.0])
    assert bmap.contains(*door.goal_mm)


def test_ros_negate_scale_raw(tmp_path):
    img = _pgm_room()
    neg = load_map(_ros(tmp_path, 255 - img, "negate: 1\n", name="neg"), MP, RP)
    assert neg.contains(-1000, 0) and not neg.contains(-200, 800)
    scale = load_map(_ros(tmp_path, img, "mode: scale\n", name="scale"), MP, RP)
    assert scale.contains(-1000, 0) and not scale.contains(-200, 800)
    raw_img = np.where(img == 254, 0, np.where(img == 0, 100, 255)).astype(np.uint8)
    raw = load_map(_ros(tmp_path, raw_img, "mode: raw\n", name="raw"), MP, RP)
    assert raw.contains(-1000, 0) and not raw.contains(-200, 800)
    assert not raw.contains(1600, 500)


@pytest.mark.parametrize(
    ("yaml_text", "needle"),
    [
        ("image: room.pgm\nresolution: [\n", "not valid YAML"),
        ("- 1\n", "expected a mapping"),
        ("resolution: 0.1\n", "key 'image' is missing"),
        ("image: gone.pgm\nresolution: 0.1\n", "gone.pgm' not found"),
        ("image: room.pgm\n", "key 'resolution' is missing"),
        ("image: room.pgm\nresolution: fine\n", "resolution: expected a number"),
        ("image: room.pgm\nresolution: 0.1\nmode: fancy\n", "mode: expected trinary"),
        ("image: room.pgm\nresolution: 0.1\norigin: [0, 0, 0.5]\n", "yaw 0.5 rad (a rotated map)"),
        ("image: room.pgm\nresolution: 0.1\ndoors: [{name: '', segment: [0,0,1,1]}]\n",
         "empty name"),
    ],
)
def test_bad_ros_one_line(tmp_path, yaml_text, needle):
    _write_pgm(tmp_path / "room.pgm", _pgm_room())
    path = _write(tmp_path, "bad.yaml", yaml_text)
    with pytest.raises(MapError) as info:
        load_map(path, MP, RP)
    msg = str(info.value)
    assert str(path) in msg and needle in msg and "\n" not in msg, msg


def test_truncated_pgm(tmp_path):
    path = _ros(tmp_path, _pgm_room())
    data = (tmp_path / "room.pgm").read_bytes()
    (tmp_path / "room.pgm").write_bytes(data[:200])
    with pytest.raises(MapError, match="truncated"):
        load_map(path, MP, RP)


# -------------------------------------------------------------------------- ray casting


def _cast_reference(walls, ox, oy, angle, max_range):
    """One ray, one segment at a time (plain Python): the reference for the vectorised cast."""
    dx, dy = math.sin(angle), math.cos(angle)
    best = max_range
    for x1, y1, x2, y2 in walls:
        sx, sy = x2 - x1, y2 - y1
        den = dx * sy - dy * sx
        if den == 0:
            continue
        wx, wy = x1 - ox, y1 - oy
        t = (wx * sy - wy * sx) / den
        u = (wx * dy - wy * dx) / den
        if t >= 0 and 0 <= u <= 1:
            best = min(best, t)
    return best


def test_raycast_known_segments():
    walls = np.array([[-1000, 1000, 1000, 1000],  # a wall 1 m north
                      [2000, -500, 2000, 500]])  # a wall 2 m east
    angles = np.array([0.0, math.pi / 2, math.pi, -math.pi / 2, math.atan2(1, 1)])
    r = raycast.cast(walls, 0.0, 0.0, angles, 5000.0)
    assert r == pytest.approx([1000, 2000, 5000, 5000, math.sqrt(2) * 1000])
    # Short max range clips; parallel rays along a wall do not hit it.
    assert raycast.cast(walls, 0.0, 0.0, 0.0, 600.0) == 600.0
    assert raycast.cast(walls, -2000.0, 1000.0, math.pi / 2, 5000.0) == 5000.0
    assert raycast.cast(np.zeros((0, 4)), 0.0, 0.0, angles, 10.0).tolist() == [10.0] * 5


def test_raycast_broadcasts_and_matches_reference(pavilion, monkeypatch):
    rng = np.random.default_rng(11)
    pts = pavilion.sample_free(40, rng)
    ang = rng.uniform(-math.pi, math.pi, size=(40, 9))
    out = raycast.cast(pavilion.walls_mm, pts[:, :1], pts[:, 1:], ang, 8000.0)
    assert out.shape == (40, 9) and out.dtype == np.float64
    ref = np.array([[_cast_reference(pavilion.walls_mm, pts[i, 0], pts[i, 1], ang[i, j], 8000.0)
                     for j in range(9)] for i in range(40)])
    assert np.allclose(out, ref)
    # Small chunks (the memory bound) give the same answer.
    monkeypatch.setattr(raycast, "CHUNK_ELEMENTS", 300)
    assert np.allclose(raycast.cast(pavilion.walls_mm, pts[:, :1], pts[:, 1:], ang, 8000.0), ref)
    # From inside the corridor every ray hits a wall within the building's diagonal.
    far = raycast.cast(pavilion.walls_mm, pts[:, :1], pts[:, 1:], ang, 1e6)
    assert (far < 63000).all()


# -------------------------------------------------------------------------- map.path lookup


def test_resolve_map_path_given_then_config_dir_then_parent(tmp_path, monkeypatch):
    etc = tmp_path / "etc" / "mikes"
    etc.mkdir(parents=True)
    cfg = etc / "mikes.yaml"
    cfg.write_text("map: {path: maps/lab.svg}\n", encoding="utf-8")
    elsewhere = tmp_path / "work"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    # Next to the config's directory (/etc/maps/lab.svg for /etc/mikes/mikes.yaml).
    (tmp_path / "etc" / "maps").mkdir()
    parent_map = tmp_path / "etc" / "maps" / "lab.svg"
    parent_map.write_text(FIXTURE.read_text(encoding="utf-8"), encoding="utf-8")
    assert resolve_map_path("maps/lab.svg", cfg) == parent_map
    # In the config's directory wins over its parent.
    (etc / "maps").mkdir()
    own_map = etc / "maps" / "lab.svg"
    own_map.write_text(FIXTURE.read_text(encoding="utf-8"), encoding="utf-8")
    assert resolve_map_path("maps/lab.svg", cfg) == own_map
    # Relative to the current directory wins over both; kept as given.
    (elsewhere / "maps").mkdir()
    (elsewhere / "maps" / "lab.svg").write_text("x", encoding="utf-8")
    assert resolve_map_path("maps/lab.svg", cfg) == Path("maps/lab.svg")
    # Absolute paths are used as they are; the found path loads.
    assert resolve_map_path(own_map, cfg) == own_map
    assert len(load_map(resolve_map_path(own_map, cfg), MP, RP).doors) == 4


def test_resolve_map_path_lists_the_places_tried(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    cfg = tmp_path / "etc" / "mikes" / "mikes.yaml"
    with pytest.raises(MapError) as info:
        resolve_map_path("maps/nope.svg", cfg)
    msg = str(info.value)
    assert "\n" not in msg and "no such map file" in msg
    for place in ("maps/nope.svg", str(tmp_path / "etc" / "mikes" / "maps" / "nope.svg"),
                  str(tmp_path / "etc" / "maps" / "nope.svg")):
        assert place in msg, msg
    with pytest.raises(MapError, match=r"tried maps/nope.svg, \S*mikes/data/maps/nope.svg\)"):
        resolve_map_path("maps/nope.svg", None)  # no config file: as given, then bundled
    with pytest.raises(MapError, match="no such map file"):
        resolve_map_path(tmp_path / "abs.svg", cfg)
