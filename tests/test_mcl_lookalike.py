"""Far look-alikes (mcl/lookalike.py) on a hand-built map of two translated copies of a
corridor, 22 m apart: copy A is 12 m long, copy B 14 m (it reaches 2 m farther west). Within
8 m of their east ends, and more than 8 m from their west ends, the two see the same scan; only
nearer the west end do they differ (A's end wall is nearer)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from corridor_map import cast_scan, load_corridor, mid_y, tight_cloud

from mikes.geometry import Pose
from mikes.mcl import Mcl
from mikes.mcl.lookalike import FAR_MM, NEAR_MM, SEPARATE_MM, LookalikeTable
from mikes.odometry import OdometryDelta

OFFSET_MM = 22000.0  # copy B's east end from copy A's
A_WEST_MM, A_EAST_MM = 10000.0, 22000.0
WEST = -math.pi / 2  # heading towards −x (0 is +y, clockwise)
#: The outer wall (cm, SVG frame): A from x 1000 to 2200 and B from 3000 to 4400, both 170 cm
#: wide; a 50 cm passage behind solid walls joins A's west end to B's west end (one polygon),
#: out of the lidar's sight from the places the tests use.
RING_CM = [(1000, 170), (1000, 110), (250, 110), (250, 650), (2750, 650), (2750, 60),
           (3000, 60), (3000, 0), (4400, 0), (4400, 170), (3000, 170), (3000, 110), (2800, 110),
           (2800, 700), (200, 700), (200, 60), (1000, 60), (1000, 0), (2200, 0), (2200, 170),
           (1000, 170)]


def _two_copies_svg() -> str:
    rows = ['<svg xmlns="http://www.w3.org/2000/svg" width="4400" height="700">']
    for i, ((ax, ay), (bx, by)) in enumerate(zip(RING_CM, RING_CM[1:], strict=False)):
        rows.append(f'<line x1="{ax}" y1="{ay}" x2="{bx}" y2="{by}" lineId="{i}"/>')
    rows.append("</svg>")
    return "\n".join(rows)




@pytest.fixture(scope="module")
def copies(tmp_path_factory):
    return load_corridor(tmp_path_factory.mktemp("maps"), _two_copies_svg())




def test_the_table_finds_the_translated_copy(copies):
    cfg, bmap, _ = copies
    table = LookalikeTable.of(bmap, cfg.mcl.range_max_mm)
    assert LookalikeTable.of(bmap, cfg.mcl.range_max_mm) is table  # built once per map
    y = mid_y(bmap, 20000.0, 3000.0, 7000.0)
    # 1.5 m from A's east end: its copy in B, carried by the same offset from the grid
    x = A_EAST_MM - 1500.0
    places = table.lookalikes(x, y)
    d = np.hypot(places[:, 0] - (x + OFFSET_MM), places[:, 1] - y)
    assert len(places) and d.min() < 300.0
    # the candidates are other places (beyond the rivals' 3 m grid), distinct in each band
    away = np.hypot(places[:, 0] - x, places[:, 1] - y)
    assert np.all(away > NEAR_MM)
    for band in (places[away <= FAR_MM], places[away > FAR_MM]):
        gaps = np.hypot(*(band[:, None, :] - band[None, :, :]).transpose(2, 0, 1))
        assert np.all(gaps[np.triu_indices(len(band), 1)] > SEPARATE_MM)
    # off the corridor: nothing
    assert len(table.lookalikes(26000.0, y)) == 0


@pytest.mark.parametrize("mode", ["after_kidnap", "off"])
def test_no_commitment_while_the_copy_fits_as_well(copies, mode):
    """After a kidnapping (a place was held: init_pose) the whole cloud lands on copy B of the
    true place in A: no place within the lidar's range tells them apart. With the look-alike
    test the true place is kept as a rival and nothing is claimed while both fit; driving
    west, the scans tell them apart (A's west wall and its passage come into range 2 m before
    B's) and the filter commits to the true place. Without it (``off``) the filter commits to
    the copy."""
    cfg, bmap, field = copies
    p = dataclasses.replace(cfg.mcl, lookalike_test=mode)
    mcl = Mcl(bmap, p, cfg.robot, np.random.default_rng(5), field)
    y = mid_y(bmap, 20000.0, 3000.0, 7000.0)
    true = Pose(A_EAST_MM - 1500.0, y, WEST)
    copy = Pose(true.x_mm + OFFSET_MM, y, WEST)
    mcl.init_pose(Pose(A_WEST_MM + 3000.0, y, WEST), spread_mm=40.0, spread_deg=0.5)
    mcl.particles = tight_cloud(copy, p.particles_min, np.random.default_rng(6))
    mcl.weights = np.full(p.particles_min, 1.0 / p.particles_min)
    mcl._fine = True
    wrong = right = 0
    step = OdometryDelta(forward_mm=100.0)
    for i in range(95):  # 9.5 m west, to 1 m from A's west end
        if i:
            mcl.predict(step)
            true = step.apply(true)
        mcl.update(cast_scan(bmap, true, t_s=0.1 * i), force=True)
        est = mcl.estimate()
        off = math.hypot(est.pose.x_mm - true.x_mm, est.pose.y_mm - true.y_mm)
        wrong += bool(est.localized and off > 500.0)
        right += bool(est.localized and off <= 500.0)
        if mode == "after_kidnap" and true.x_mm > A_WEST_MM + 9000.0:
            assert not est.localized  # both copies fit: unsure, not wrong
    if mode == "off":
        assert wrong and mcl.lookalike_held == 0
        return
    assert wrong == 0 and mcl.lookalike_held >= 1
    assert right  # the drive told them apart


def test_a_global_start_is_not_tested_after_kidnap_only(copies):
    """``after_kidnap``: the first place after a global start, and the place given to
    init_pose, are not tested (the uniform cloud holds every copy; a given place is known);
    ``always`` tests them too."""
    cfg, bmap, field = copies
    for mode, due in (("after_kidnap", False), ("always", True)):
        mcl = Mcl(bmap, dataclasses.replace(cfg.mcl, lookalike_test=mode), cfg.robot,
                  np.random.default_rng(1), field)
        mcl.init_global()
        far = Pose(A_EAST_MM - 1500.0, mid_y(bmap, 20000.0, 3000.0, 7000.0), WEST)
        assert mcl._lookalike_due(far) is due
        # a given start place is no find; a far place after it is
        start = Pose(A_WEST_MM + 3000.0, mid_y(bmap, 20000.0, 3000.0, 7000.0), WEST)
        mcl.init_pose(start)
        assert mcl._lookalike_due(start) is due
        assert mcl._lookalike_due(far)


def test_a_big_building_gets_a_coarser_grid(copies, monkeypatch):
    """The pairs compared stay bounded: past MAX_POSITIONS the grid's step grows, and the
    copy is still found (the online search's grid grows with it)."""
    cfg, bmap, _ = copies
    from mikes.mcl import lookalike

    full = lookalike.LookalikeTable(bmap, cfg.mcl.range_max_mm)
    monkeypatch.setattr(lookalike, "MAX_POSITIONS", len(full.positions) // 4)
    small = lookalike.LookalikeTable(bmap, cfg.mcl.range_max_mm)
    assert small.step_mm > 1.5 * full.step_mm
    assert len(small.positions) <= 0.5 * len(full.positions)
    x, y = A_EAST_MM - 1500.0, mid_y(bmap, 20000.0, 3000.0, 7000.0)
    places = small.lookalikes(x, y)
    assert len(places) and np.hypot(places[:, 0] - (x + OFFSET_MM), places[:, 1] - y).min() < 500.0


def test_a_build_stops_when_asked_and_keeps_nothing(tmp_path):
    """The daemon's start-up build stops at its shutdown (between blocks), and a stopped build
    leaves no table: the next use builds a whole one."""
    import threading

    from mikes.mcl import lookalike

    cfg, bmap, _ = load_corridor(tmp_path, _two_copies_svg())  # (a map no test built one for)
    stop = threading.Event()
    stop.set()
    with pytest.raises(lookalike.BuildStoppedError):
        LookalikeTable.of(bmap, cfg.mcl.range_max_mm, stop)
    table = LookalikeTable.of(bmap, cfg.mcl.range_max_mm, threading.Event())
    assert len(table.positions) and (table.alike >= 0).any()
