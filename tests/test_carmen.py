"""The CARMEN log reader on hand-made snippets of both laser messages, and on bad logs."""

from __future__ import annotations

import gzip
import math

import numpy as np
import pytest

from mikes.carmen import CarmenLogError, beam_step_rad, read_log


def write(tmp_path, text: str, name: str = "log.txt"):
    p = tmp_path / name
    p.write_text(text)
    return p


# FLASER with 4 beams: CARMEN spaces them 180°/3 = 60° from −90° (counter-clockwise).
FLASER = ("FLASER 4 1.0 2.0 50.0 4.0 1.5 -2.0 0.0 1.5 -2.0 0.0 12.5 host 12.6\n")


def test_flaser_becomes_a_scan_in_mikes_conventions(tmp_path):
    log = read_log(write(tmp_path, "# comment\nODOM 0 0 0 0 0 0 1 h 1\n" + FLASER))
    (s,) = log.scans
    assert s.kind == "FLASER" and s.line == 3 and s.log_t_s == 12.5
    # counter-clockwise −90, −30, 30, 90 → clockwise 90, 30, 330, 270; sorted by angle
    np.testing.assert_allclose(s.scan.angles_deg, [30.0, 90.0, 270.0, 330.0])
    np.testing.assert_allclose(s.scan.ranges_mm, [2000.0, 1000.0, 4000.0, 0.0])
    assert s.scan.valid.tolist() == [True, True, True, False]  # 50 m: the maximum, no return
    assert s.scan.t_s == 12.5 and s.scan.duration_s == pytest.approx(1 / 75)
    # pose: metres, theta 0 = facing +x → heading 90° clockwise from +y
    assert (s.pose.x_mm, s.pose.y_mm) == (1500.0, -2000.0)
    assert s.pose.heading_deg == pytest.approx(90.0)


def test_beam_spacing_follows_carmen():
    assert beam_step_rad(180) == beam_step_rad(181) == pytest.approx(math.radians(1.0))
    assert beam_step_rad(360) == beam_step_rad(361) == pytest.approx(math.radians(0.5))
    assert beam_step_rad(401) == pytest.approx(math.radians(0.25))
    assert beam_step_rad(91) == pytest.approx(math.radians(2.0))


def test_robotlaser1_uses_its_own_geometry_and_laser_pose(tmp_path):
    # type start fov res max acc mode | n ranges | m remissions | laser pose | robot pose |
    # tv rv fwd side turn | timestamp host logger
    line = ("ROBOTLASER1 0 -0.785398 1.570796 0.785398 8.0 0.01 0 3 1.0 9.0 2.0 2 0.5 0.5 "
            "3.0 4.0 1.570796 2.9 4.0 1.570796 0.3 0.0 0.5 0.2 0.0 7.25 host 7.3\n")
    (s,) = read_log(write(tmp_path, line)).scans
    # −45, 0, +45 counter-clockwise → clockwise 45, 0, 315; 9 m ≥ its max range 8 m: no return
    np.testing.assert_allclose(s.scan.angles_deg, [0.0, 45.0, 315.0], atol=1e-4)
    np.testing.assert_allclose(s.scan.ranges_mm, [0.0, 1000.0, 2000.0])
    assert s.scan.valid.tolist() == [False, True, True]
    assert (s.pose.x_mm, s.pose.y_mm) == pytest.approx((3000.0, 4000.0))
    assert s.pose.heading_deg == pytest.approx(0.0, abs=1e-4)  # facing +y
    assert s.scan.t_s == 7.25


def test_time_stamps_that_go_back_or_stand_still_are_repaired(tmp_path):
    stamps = [10.0, 10.5, 10.5, 10.2, 11.0, 11.5]
    text = "".join(FLASER.replace("12.5 host", f"{t} host") for t in stamps)
    log = read_log(write(tmp_path, text))
    t = [s.scan.t_s for s in log.scans]
    assert all(b > a for a, b in zip(t, t[1:], strict=False))
    assert log.repaired_stamps == 2
    assert [s.log_t_s for s in log.scans] == stamps


def test_gzip_and_front_laser_max_param(tmp_path):
    p = tmp_path / "log.gz"
    with gzip.open(p, "wt") as f:
        f.write("PARAM robot_front_laser_max 3.5 host 0\n" + FLASER)
    (s,) = read_log(p).scans
    assert s.scan.valid.tolist() == [True, True, False, False]  # 4 m and 50 m ≥ 3.5 m


@pytest.mark.parametrize("text, needle", [
    (FLASER + FLASER[:40] + "\n", "line 2: FLASER line cut short"),
    (FLASER + "FLASER 4 1.0 x 3.0 4.0 0 0 0 0 0 0 1 h 1\n", "line 2: 'x' is not a number"),
    ("\x00\x17garbage\n" + FLASER, "line 1: not a CARMEN message"),
    ("FLASER four 1 2\n", "line 1: beam count 'four' is not a whole number"),
    ("PARAM a b\nODOM 0 0 0 0 0 0 1 h 1\n", "no laser lines (FLASER or ROBOTLASER1)"),
])
def test_bad_logs_name_the_file_and_the_line(tmp_path, text, needle):
    p = write(tmp_path, text)
    with pytest.raises(CarmenLogError) as exc:
        read_log(p)
    msg = str(exc.value)
    assert str(p) in msg and needle in msg and "\n" not in msg


def test_truncated_gzip_is_an_error(tmp_path):
    p = tmp_path / "cut.gz"
    data = gzip.compress((FLASER * 200).encode())
    p.write_bytes(data[: len(data) // 2])
    with pytest.raises(CarmenLogError, match="cut short or damaged"):
        read_log(p)
