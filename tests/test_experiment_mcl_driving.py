"""Experiment 6.1.4's diagnosis of the late runs (experiments/mcl_driving.py): the split of the
runs not localized at the right place within 10 m, and the fit comparison it rests on."""

from __future__ import annotations

import math

import numpy as np
from corridor_map import corridor_svg, load_corridor

from mikes.config import Config
from mikes.experiments.mcl_driving import RunResult, _late_split
from mikes.geometry import Pose
from mikes.mcl import Mcl
from mikes.raycast import cast
from mikes.records import Scan

WEST = -math.pi / 2


def _run(seed: int, localized_m: float | None, holding, right: bool = True) -> RunResult:
    r = RunResult(seed, localized_travel_m=localized_m, localized_right=right)
    r.holding = list(holding)
    return r


def test_the_late_runs_are_split_by_what_held_the_filter():
    on_time = _run(1, 4.0, [(1.0, "wrong", 9.0, 9.0), (3.0, "confirm", 0.0, 0.0)])
    # right for the last 6 m before the mark, held by a rival: the filter was cautious
    cautious = _run(2, 12.0, [(m, "wrong", 1.0, 1.0) for m in (1.0, 2.0, 3.0)]
                    + [(m, "rival", 0.0, 0.0) for m in (4.0, 7.0, 10.0)])
    # wrong at the mark, the scans favouring the true place by 30 in all, over every place
    # in view too: observable, and the search had lost it
    observable = _run(3, 15.0, [(m, "wrong", 3.0, 2.0) for m in range(10)])
    # right only for the last 1 m, the scans hardly telling the places apart
    ambiguous = _run(4, None, [(m, "wrong", 0.1, 0.1) for m in range(9)]
                     + [(9.5, "coarse", 0.0, 0.0)])
    # localized early, but at the wrong place: late too
    wrong_first = _run(5, 2.0, [(1.0, "wrong", 0.5, 0.5)], right=False)
    # the strongest place far worse than the true one, but a rival fits as well as the true
    # place: observable against the strongest, not lost from view
    tied = _run(6, None, [(m, "wrong", 5.0, -0.5) for m in range(10)])
    # ... and the strongest place's own refined fit as good as the true place's
    tied.holding = [(*h, -0.1) for h in tied.holding]
    split = _late_split([on_time, cautious, observable, ambiguous, wrong_first, tied],
                        drop_llr=4.6)
    assert split["late_runs"] == 5
    assert split["late_strongest_right_runs"] == {"rival": 1}
    assert split["late_strongest_wrong_or_changing"] == 4
    assert split["late_wrong_but_observable"] == 2
    assert split["late_wrong_truth_lost_from_view"] == 1
    by_seed = {r["seed"]: r for r in split["late"]}
    assert by_seed[2]["right_since_m"] == 4.0 and by_seed[2]["at_mark"] == "rival"
    assert by_seed[3]["truth_margin_llr"] == 30.0 and by_seed[3]["wrong_share"] == 1.0
    assert by_seed[3]["truth_margin_in_view_llr"] == 20.0
    assert by_seed[6]["truth_margin_in_view_llr"] == -5.0
    assert by_seed[6]["truth_margin_fit_llr"] == -1.0 and by_seed[3]["truth_margin_fit_llr"] == 0


def test_the_fit_comparison_favours_the_place_that_sees_what_the_scan_sees(tmp_path):
    """Near the west end of a 30 m corridor the scan sees the end wall; a place 8 m east of it
    does not: the true place fits better, by a margin the summed evidence can use."""
    cfg, bmap, field = load_corridor(tmp_path, corridor_svg(3000, 170, 200, 290))
    mcl = Mcl(bmap, cfg.mcl, cfg.robot, np.random.default_rng(1), field)
    ys = np.arange(0.0, 3000.0, 10.0)
    y = float(ys[np.asarray(bmap.contains(np.full_like(ys, 15000.0), ys), dtype=bool)].mean())
    true, look = Pose(4500.0, y, WEST), Pose(12500.0, y, WEST)
    angles = np.arange(720) * 0.5
    ox, oy = true.forward(Config().robot.lidar_offset_mm)
    r = cast(bmap.walls_mm, ox, oy, true.heading_rad + np.radians(angles), 8000.0)
    valid = r < 8000.0
    scan = Scan(0.0, angles, np.where(valid, r, 0.0), np.zeros(len(angles), np.uint8), valid)
    at_true, at_look = mcl.rivals.fits(mcl.sensor, [true, look], mcl.beams(scan),
                                       np.random.default_rng(2))
    assert at_true - at_look > cfg.mcl.rival_drop_llr
