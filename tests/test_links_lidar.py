"""The lidar link over a pty against the lidar emulator: bring-up, geometry, recovery."""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
import pytest
from links_support import fast_config, raw_port, sim, wait_until

from mikes.io.lidar_link import LidarLink
from mikes.raycast import cast
from mikes.records import LidarHealth

BRINGUP = ["STOP", "GET_INFO", "GET_HEALTH", "GET_ACC_BOARD_FLAG", "SET_MOTOR_PWM"]


def lidar_params(session, **kw):
    _, lidar = session.link_params(fast_config())
    return dataclasses.replace(lidar, **kw)


def expected_ranges(session, scan) -> np.ndarray:
    """Noise-free ranges of the scan's beams from the true pose (lidar 70 mm ahead)."""
    world = session.robot.world
    pose = session.robot.true_pose
    offset = world.robot.lidar_offset_mm
    ox = pose.x_mm + offset * math.sin(pose.heading_rad)
    oy = pose.y_mm + offset * math.cos(pose.heading_rad)
    beams = pose.heading_rad + np.radians(scan.angles_deg)
    return np.asarray(cast(world.bmap.walls_mm, ox, oy, beams, 20000.0))


@pytest.mark.parametrize("mode", ["express", "standard"])
def test_scan_matches_the_simulated_geometry(mode):
    with sim(("lidar",)) as s, LidarLink(lidar_params(s, scan_mode=mode)) as link:
        assert link.wait_scan(5.0, after_t_s=0.0) is not None
        scan = link.wait_scan(2.0)  # a whole revolution after the first
        assert scan is not None
        assert link.scan_mode == mode
        n = len(scan)
        assert (380 <= n <= 420) if mode == "express" else (190 <= n <= 210)
        assert np.all(np.diff(scan.angles_deg) >= 0)
        assert 0.5 < scan.valid.mean() < 0.75  # 120° rear sector hidden, 2 % dropouts
        exp = expected_ranges(s, scan)
        v = scan.valid
        err = np.abs(scan.ranges_mm[v] - exp[v]) / exp[v]
        assert np.median(err) < 0.02
        assert np.mean(err < 0.06) > 0.9
        # the rear sector (120°..240°) is occluded by the robot's own frame
        rear = (scan.angles_deg > 121) & (scan.angles_deg < 239)
        assert not scan.valid[rear].any()
        assert link.counters["overruns"] == 0


def test_bringup_order_seen_by_the_device():
    with sim(("lidar",)) as s:
        with LidarLink(lidar_params(s)) as link:
            assert link.wait_scan(5.0, after_t_s=0.0) is not None
            assert s.lidar.request_names() == [*BRINGUP, "EXPRESS_SCAN"]
            assert s.lidar.pwm == 660
            assert link.info is not None and link.info.firmware_major == 1
            assert link.health == LidarHealth(0, 0)
            assert link.baud == 115200
        # close(): STOP, ~200 ms, PWM 0
        assert wait_until(lambda: s.lidar.request_names()[-2:] == ["STOP", "SET_MOTOR_PWM"],
                          1.0) is not None
        stop_t, pwm_t = s.lidar.requests[-2][0], s.lidar.requests[-1][0]
        assert pwm_t - stop_t >= 0.15
        assert wait_until(lambda: s.lidar.pwm == 0, 1.0) is not None


def test_standard_scan_when_express_is_not_answered():
    with sim(("lidar",), express_supported=False) as s, LidarLink(lidar_params(s)) as link:
        assert link.wait_scan(6.0, after_t_s=0.0) is not None
        assert link.scan_mode == "standard"
        assert s.lidar.request_names() == [*BRINGUP, "EXPRESS_SCAN", "STOP", "SCAN"]


def test_health_error_is_cleared_by_one_reset():
    with sim(("lidar",), health=LidarHealth(2, 0x8001)) as s, \
            LidarLink(lidar_params(s)) as link:
        assert link.wait_scan(6.0, after_t_s=0.0) is not None
        names = s.lidar.request_names()
        assert names[:4] == ["STOP", "GET_INFO", "GET_HEALTH", "RESET"]
        assert names[4] == "GET_HEALTH" and names.count("RESET") == 1
        assert link.health == LidarHealth(0, 0)


def test_persistent_health_error_keeps_the_link_down_and_says_why():
    bad = LidarHealth(2, 0x8001)
    with sim(("lidar",), health=bad, health_after_reset=bad) as s, \
            LidarLink(lidar_params(s, reconnect_min_s=5.0)) as link:
        assert wait_until(lambda: link.last_error is not None, 6.0) is not None
        assert "health error code 0x8001" in link.last_error
        assert link.stale and link.last_scan is None
        assert "SET_MOTOR_PWM" not in s.lidar.request_names()


def test_baud_probe_finds_an_a2m12_at_256000():
    with sim(("lidar",), baud=256000) as s:
        params = lidar_params(s, bauds=[115200, 256000])
        with LidarLink(params) as link:
            assert link.wait_scan(6.0, after_t_s=0.0) is not None
            assert link.baud == 256000
            assert link.info.hardware == 6
        assert s.lidar.ignored_requests >= 1  # the GET_INFO at 115200 met silence


def test_unplug_marks_stale_at_once_and_replug_brings_scans_back_within_2_s():
    with sim(("lidar",)) as s, LidarLink(lidar_params(s)) as link:
        assert link.wait_scan(5.0, after_t_s=0.0) is not None
        s.lidar.unplug()
        stale_after = wait_until(lambda: link.stale, 1.0)
        assert stale_after is not None and stale_after <= 0.2
        time.sleep(0.8)
        s.lidar.replug()
        back_after = wait_until(lambda: not link.stale, 3.0)
        assert back_after is not None and back_after <= 2.0
        assert link.counters["connects"] == 2
        # the replugged device was power-cycled: the link ran the whole bring-up again
        assert s.lidar.request_names()[-6:] == [*BRINGUP, "EXPRESS_SCAN"]


def test_silent_device_is_reopened_after_the_read_timeout():
    with sim(("lidar",)) as s, LidarLink(lidar_params(s, read_timeout_s=0.3)) as link:
        assert link.wait_scan(5.0, after_t_s=0.0) is not None
        s.lidar.mode = "idle"  # the device stops streaming (as after a brown-out)
        assert wait_until(lambda: link.counters["disconnects"] >= 1, 3.0) is not None
        assert "no data" in (link.last_error or "")
        assert link.wait_scan(5.0) is not None  # bring-up repeated: scans again


def test_emulator_answers_every_request_of_the_document():
    from mikes.protocol import rplidar as rp

    with sim(("lidar",)) as s:
        port = raw_port(s.lidar_path, timeout_s=1.0, dtr=False)
        try:
            port.write(rp.encode_request(rp.CMD_GET_SAMPLERATE))
            assert port.read(11) == rp.DESCRIPTOR_SAMPLERATE + bytes([0xF4, 0x01, 0xFA, 0x00])
            port.write(rp.request_board_flag())
            assert port.read(11) == rp.DESCRIPTOR_FLAGS + bytes([1, 0, 0, 0])
            port.write(bytes.fromhex("A5 F0 02 94 02 C1"))  # PWM 660, the document's bytes
            assert wait_until(lambda: s.lidar.pwm == 660, 1.0) is not None
            port.write(rp.encode_request(rp.CMD_FORCE_SCAN))  # samples even before spin-up
            assert port.read(7) == rp.DESCRIPTOR_SCAN
            nodes = port.read(50)
            assert len(nodes) == 50
            port.write(rp.encode_request(rp.CMD_STOP))
            time.sleep(0.1)
            port.reset_input_buffer()
            port.write(rp.encode_request(rp.CMD_RESET))
            t0 = time.monotonic()
            banner = port.read(len(rp.RESET_BANNER))
            assert banner == rp.RESET_BANNER
            assert time.monotonic() - t0 >= 0.5  # the banner comes ~0.7 s later
            assert s.lidar.pwm == 0  # the reset stopped the motor
            port.write(bytes.fromhex("A5 82 05 00 00 00 00 00 22"))  # express, document bytes
            assert port.read(7) == rp.DESCRIPTOR_EXPRESS
        finally:
            port.close()
        assert s.lidar.request_names() == [
            "GET_SAMPLERATE", "GET_ACC_BOARD_FLAG", "SET_MOTOR_PWM", "FORCE_SCAN", "STOP",
            "RESET", "EXPRESS_SCAN"]


def test_emulated_byte_rate_fits_115200_baud():
    for mode in ("express", "standard"):
        with sim(("lidar",)) as s, LidarLink(lidar_params(s, scan_mode=mode)) as link:
            assert link.wait_scan(5.0, after_t_s=0.0) is not None
            b0, t0 = s.lidar.bytes_out, s.robot.now()
            time.sleep(1.0)
            rate = (s.lidar.bytes_out - b0) / (s.robot.now() - t0)
            # 115200 baud 8N1 = 11 520 B/s; express ≈ 10.5 kB/s, standard ≈ 10 kB/s
            assert 5000 < rate < 11520, (mode, rate)


def test_paced_reading_sleeps_until_most_of_the_revolution_is_in():
    """The scanning loop's pacer: no sleep before it knows the byte rate; then the time the
    missing bytes take at the rate of the last second, less the lead, at most PACE_MAX_S."""
    from mikes.io.lidar_link import PACE_LEAD_S, PACE_MAX_S, _Pacer

    pacer = _Pacer()
    assert pacer.sleep_s(1000) == 0.0  # rate unknown: read at once
    for i in range(60):  # 84 bytes every 10 ms: 8400 B/s
        pacer.note(i * 0.01, 84)
    assert pacer.rate_bps() == pytest.approx(8400.0)
    assert pacer.sleep_s(840) == pytest.approx(0.1 - PACE_LEAD_S)
    assert pacer.sleep_s(int(8400 * PACE_LEAD_S)) == 0.0  # due within the lead: read now
    assert pacer.sleep_s(100000) == PACE_MAX_S
    for i in range(200):  # the window keeps about the last second
        pacer.note(0.6 + i * 0.01, 168)
    assert pacer.rate_bps() == pytest.approx(16800.0)


def test_scans_keep_coming_at_the_revolution_rate_while_paced():
    """Paced reads lose no revolution: ten scans a second."""
    with sim(("lidar",)) as s, LidarLink(lidar_params(s)) as link:
        assert link.wait_scan(5.0, after_t_s=0.0) is not None
        time.sleep(1.0)  # the pacer knows the rate
        c0, t0 = link.counters, time.monotonic()
        time.sleep(2.0)
        c1, dt = link.counters, time.monotonic() - t0
        scans = c1["scans"] - c0["scans"]
        assert scans >= 0.8 * 10 * dt * s.robot.time_scale
        assert c1["overruns"] == c0["overruns"]
