"""The lockstep runner: rates, the codec path, commands, teleport, determinism."""

from __future__ import annotations

import numpy as np
import pytest

from mikes.geometry import Pose
from mikes.mapmodel import load_map
from mikes.params import Config
from mikes.records import PauseStatus, ResumeStatus, Stop, Velocity
from mikes.sim.lockstep import LockstepSim
from mikes.sim.scenario import Scenario

CFG = Config()


@pytest.fixture(scope="module")
def bmap():
    return load_map("tests/fixtures/maps/lab_small.svg", CFG.map, CFG.robot)


def start(bmap) -> Pose:
    x, y = bmap.sample_free(1, np.random.default_rng(0))[0]
    return Pose(float(x), float(y), 0.0)


@pytest.mark.parametrize("through", [True, False])
def test_50_status_lines_and_10_scans_a_second(bmap, through):
    sim = LockstepSim(bmap, CFG, 1, start(bmap), through_codecs=through)
    statuses, scans = sim.advance(2.0)
    assert len(statuses) == 100
    assert len(scans) in (18, 19)  # the first revolution completes 20 ms into the second
    st2, sc2 = sim.advance(1.0)
    assert len(st2) == 50 and len(sc2) == 10
    assert sim.t_s == pytest.approx(3.0)
    times = np.array([s.t_s for s in statuses])
    assert np.allclose(np.diff(times), 0.02)
    assert statuses[-1].board_us == 2_000_000
    for scan in sc2:
        assert 390 <= len(scan) <= 410
        assert scan.valid.any()
        assert np.all(np.diff(scan.angles_deg) >= 0)


def test_odd_steps_keep_the_rates(bmap):
    sim = LockstepSim(bmap, CFG, 1, start(bmap))
    n_st = n_sc = 0
    for _ in range(300):
        st, sc = sim.advance(0.007)
        n_st += len(st)
        n_sc += len(sc)
    assert sim.t_s == pytest.approx(2.1)
    assert n_st == 105
    assert n_sc in (19, 20)


def test_commands_drive_the_robot_through_the_codec(bmap):
    p0 = start(bmap)
    sim = LockstepSim(bmap, CFG, 2, p0)
    sim.send(Velocity(200, 200))
    statuses, _ = sim.advance(1.5)
    assert statuses[-1].ticks_left > 50
    assert statuses[-1].speed_left_dps == pytest.approx(200, abs=15)
    sim.send(Stop())
    sim.advance(1.0)
    moved = sim.true_pose.y_mm - p0.y_mm
    assert moved > 100
    sim.send(PauseStatus())
    st, sc = sim.advance(0.5)
    assert st == [] and len(sc) == 5
    sim.send(ResumeStatus())
    st, _ = sim.advance(0.1)
    assert len(st) == 5


def test_status_lines_survive_the_wire_unchanged(bmap):
    a = LockstepSim(bmap, CFG, 3, start(bmap), through_codecs=True)
    b = LockstepSim(bmap, CFG, 3, start(bmap), through_codecs=False)
    for sim in (a, b):
        sim.send(Velocity(150, 100))
    sa, _ = a.advance(1.0)
    sb, _ = b.advance(1.0)
    assert sa == sb


def test_teleport_moves_the_true_pose(bmap):
    sim = LockstepSim(bmap, CFG, 4, start(bmap))
    sim.advance(0.2)
    target = Pose(5000.0, 1000.0, 1.0)
    sim.teleport(target)
    assert sim.true_pose.x_mm == target.x_mm
    statuses, _ = sim.advance(0.2)
    assert len(statuses) == 10


def test_same_seed_same_run(bmap):
    def run(seed: int):
        sim = LockstepSim(bmap, CFG, seed, start(bmap), scenario=Scenario())
        sim.send(Velocity(250, 200))
        st, sc = sim.advance(1.0)
        return [s.ticks_left for s in st], [s.ranges_mm.tolist() for s in sc], sim.true_pose

    assert run(5) == run(5)
    assert run(5) != run(6)


@pytest.mark.parametrize("mode", ["express", "standard"])
def test_scans_through_the_lidar_codec_match_the_direct_ones(bmap, mode):
    import dataclasses

    cfg = dataclasses.replace(CFG, lidar=dataclasses.replace(CFG.lidar, scan_mode=mode))
    wire = LockstepSim(bmap, cfg, 7, start(bmap), through_codecs=True)
    direct = LockstepSim(bmap, cfg, 7, start(bmap), through_codecs=False)
    _, sw = wire.advance(1.0)
    _, sd = direct.advance(1.0)
    assert len(sw) >= 8 and len(sd) >= 8
    expect = 400 if mode == "express" else 200  # standard nodes: 2 k samples/s at 115200
    for scan in sw[1:]:
        assert abs(len(scan) - expect) <= 4
    a, b = sw[-1], next(s for s in sd if s.t_s == sw[-1].t_s)
    j = np.searchsorted(b.angles_deg, a.angles_deg).clip(1, len(b) - 1)
    j = np.where(np.abs(b.angles_deg[j - 1] - a.angles_deg) < np.abs(b.angles_deg[j] -
                                                                      a.angles_deg), j - 1, j)
    same = np.abs(b.ranges_mm[j] - a.ranges_mm) <= 1.0
    assert same.mean() > 0.95
    assert np.abs(b.angles_deg[j] - a.angles_deg)[same].max() < 0.2


def test_a_scan_was_taken_before_it_arrived(bmap):
    from mikes.sim.lockstep import SCAN_MID_AGE_S

    sim = LockstepSim(bmap, CFG, 8, start(bmap), through_codecs=False)
    sim.send(Velocity(300, 300))
    sim.advance(1.0)
    _, scans = sim.advance(0.1)
    (scan,) = scans
    assert scan.t_s == pytest.approx(1.02)
    mid = sim.true_pose_at(scan.t_s - SCAN_MID_AGE_S)
    arrival = sim.true_pose_at(scan.t_s)
    assert 20 < arrival.y_mm - mid.y_mm < 40  # about 0.4 m/s × 70 ms ahead of the scan's pose


@pytest.mark.parametrize("firmware", ["current", "2017", "2016"])
def test_every_firmware_variant_goes_through_the_decoder(bmap, firmware):
    import dataclasses

    cfg = dataclasses.replace(CFG, base=dataclasses.replace(CFG.base, firmware=firmware))
    sim = LockstepSim(bmap, cfg, 1, start(bmap))
    statuses, _ = sim.advance(0.5)
    assert len(statuses) == 25
    assert sim.base_decoder.malformed == 0
    assert (statuses[-1].board_us is None) == (firmware != "current")


def test_contacts_are_reported_by_kind(bmap):
    sim = LockstepSim(bmap, CFG, 2, start(bmap))
    sim.send(Velocity(400, 400))
    sim.advance(30.0)  # straight up until a wall stops it
    assert sim.contacts == 1
    assert sim.contact_events[0][1] == "wall"


def test_speed_benchmark_entry_prints_figures(capsys):
    import argparse
    import json

    from mikes.sim import lockstep

    ap = argparse.ArgumentParser()
    lockstep.add_arguments(ap)
    assert lockstep.run(ap.parse_args(["--seconds", "0.3"]), CFG) == 0
    figures = json.loads(capsys.readouterr().out)
    assert figures["codecs_status_per_s"] == pytest.approx(50, abs=4)
    assert figures["codecs_x_real_time"] > 0
