"""Recording files (format round trip, damage) and the codecs run against recorded fixtures."""

from __future__ import annotations

import struct
import threading
from pathlib import Path

import numpy as np
import pytest

from mikes.io.base_link import CounterTracker
from mikes.recording import Recorder, RecordingError, read_recording, replay
from mikes.records import ResetCounters, Stop, Velocity

FIXTURES = Path(__file__).parent / "fixtures" / "recordings"
BRINGUP = ["STOP", "GET_INFO", "GET_HEALTH", "GET_ACC_BOARD_FLAG", "SET_MOTOR_PWM"]


def test_round_trip_from_two_threads(tmp_path):
    path = tmp_path / "r.rec"
    with Recorder(path, meta={"devices": {"base": {"firmware": "2017"}}}, t0_s=100.0) as rec:
        def writer(device: str) -> None:
            for i in range(200):
                rec.record(device, "rx", bytes([i % 256]) * (i % 7), 100.0 + i * 0.001)
        threads = [threading.Thread(target=writer, args=(d,)) for d in ("base", "lidar")]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        rec.record("lidar", "event", b"open /dev/lidar 115200", 101.0)
    r = read_recording(path)
    assert r.header["version"] == 1 and r.header["devices"]["base"]["firmware"] == "2017"
    assert len(r.records) == 401 and not r.truncated
    base = r.select("base")
    assert [x.data for x in base] == [bytes([i]) * (i % 7) for i in range(200)]
    assert base[5].t_s == pytest.approx(0.005)
    assert r.records[-1].direction == "event" and r.records[-1].t_s == pytest.approx(1.0)


def test_a_cut_file_reads_up_to_the_last_whole_record(tmp_path):
    path = tmp_path / "r.rec"
    with Recorder(path) as rec:
        for i in range(10):
            rec.record("base", "tx", b"@S", float(i))
    data = path.read_bytes()
    (tmp_path / "cut.rec").write_bytes(data[:-1])
    r = read_recording(tmp_path / "cut.rec")
    assert r.truncated and len(r.records) == 9


def test_bad_files_are_named_in_one_line(tmp_path):
    (tmp_path / "x.rec").write_bytes(b"hello world, not a recording")
    with pytest.raises(RecordingError, match="x.rec: not a mikes recording"):
        read_recording(tmp_path / "x.rec")
    with pytest.raises(RecordingError, match="cannot read"):
        read_recording(tmp_path / "missing.rec")
    good = tmp_path / "g.rec"
    with Recorder(good) as rec:
        rec.record("base", "rx", b"$", 0.0)
    raw = bytearray(good.read_bytes())
    (tmp_path / "v.rec").write_bytes(raw[:8] + struct.pack("<H", 9) + raw[10:])
    with pytest.raises(RecordingError, match="version 9"):
        read_recording(tmp_path / "v.rec")
    raw[-2 - 4 - 1] = 7  # the record's device byte → no such device
    (tmp_path / "b.rec").write_bytes(bytes(raw))
    with pytest.raises(RecordingError, match="bad record at byte"):
        read_recording(tmp_path / "b.rec")


# --------------------------------------------------------------------------------------------
# Fixtures recorded from the emulators (scripts/record_fixtures.py)


@pytest.mark.parametrize("name", ["driving.rec", "static_scan.rec", "unplug.rec"])
def test_fixtures_are_small_and_clean(name):
    path = FIXTURES / name
    assert path.stat().st_size < 300_000
    s = replay(path)
    assert not s.truncated
    assert s.base_counters["malformed"] == 0 and s.base_counters["garbage_bytes"] == 0
    assert s.lidar_counters["overruns"] == 0 and s.lidar_counters["bad_capsules"] == 0
    assert s.lidar_counters["resync_events"] == 0
    assert len(s.statuses) >= 50 and len(s.scans) >= 8
    assert s.lidar_requests and [n for _, n in s.lidar_requests][:5] == BRINGUP
    assert all(len(x) <= 720 for x in s.scans)


def test_driving_fixture_commands_and_counters():
    s = replay(FIXTURES / "driving.rec")
    assert [c for _, c in s.commands] == [Velocity(150, 150), Velocity(120, -120), Stop(),
                                          ResetCounters()]
    ticks = np.array([(x.ticks_left, x.ticks_right) for x in s.statuses])
    t_cmd = [t for t, _ in s.commands]
    before_reset = ticks[[x.t_s < t_cmd[3] for x in s.statuses]]
    assert before_reset[-1, 0] > 80  # forward then the left wheel forward in the turn
    assert before_reset[-1, 0] > before_reset[-1, 1] + 40  # ... and the right one backward
    assert ticks[-1].tolist() == [0, 0] or abs(ticks[-1]).max() < 5  # @R zeroed them
    boards = np.array([x.board_us for x in s.statuses])
    assert np.all(np.diff(boards) > 0)
    assert [n for _, n in s.lidar_requests][5] == "EXPRESS_SCAN"
    assert all(380 <= len(x) <= 420 for x in s.scans)
    # the link's tracker turns the @R into a reset event and keeps the counters continuous
    tr = CounterTracker(600.0)
    tr.note_reset_sent(t_cmd[3])
    out = [tr.update(x) for x in s.statuses]
    assert [ev.kind for _, ev in out if ev is not None] == ["reset"]
    cont = np.array([x.ticks_left for x, _ in out])
    assert np.all(np.diff(cont) >= 0)


def test_static_fixture_scans_agree_with_each_other():
    s = replay(FIXTURES / "static_scan.rec")
    assert [n for _, n in s.lidar_requests][5] == "SCAN"
    assert all(195 <= len(x) <= 205 for x in s.scans)
    grid = np.arange(0.0, 360.0, 2.0)
    profiles = []
    for scan in s.scans:
        v = scan.valid
        profiles.append(np.interp(grid, scan.angles_deg[v], scan.ranges_mm[v], period=360.0))
    profiles = np.array(profiles)
    front = (grid < 110) | (grid > 250)
    spread = np.abs(profiles[:, front] - np.median(profiles[:, front], axis=0))
    assert np.median(spread) < 0.02 * np.median(profiles[:, front])


def test_unplug_fixture_reconnects_and_counters_stay_continuous():
    s = replay(FIXTURES / "unplug.rec")
    assert s.connects == {"base": 2, "lidar": 2}
    opens = [t for t, d, text in s.events if d == "base" and text.startswith("open")]
    after = [x for x in s.statuses if x.t_s > opens[1]]
    assert len(after) >= 20
    lidar_open = [t for t, d, text in s.events if d == "lidar" and text.startswith("open")][1]
    assert any(x.t_s > lidar_open for x in s.scans)
    assert [n for _, n in s.lidar_requests].count("GET_INFO") == 2  # bring-up repeated
    # the board rebooted: raw counters fall back, the tracker hides it
    tr = CounterTracker(600.0)
    cont = []
    for x in s.statuses:
        status, _ = tr.update(x, new_connection=x is after[0])
        cont.append(status.ticks_left)
    assert after[0].ticks_left < s.statuses[len(s.statuses) - len(after) - 1].ticks_left
    assert np.all(np.diff(cont) >= 0)


@pytest.mark.parametrize("name", ["driving.rec", "unplug.rec"])
def test_fixture_bytes_in_other_chunkings_decode_the_same(name):
    from mikes.protocol.base import BaseDecoder
    from mikes.protocol.rplidar import RplidarDecoder
    from mikes.records import Scan

    rec = read_recording(FIXTURES / name)
    base = rec.stream("base")
    rng = np.random.default_rng(5)
    dec = BaseDecoder()
    cuts = np.sort(rng.choice(len(base), 300, replace=False))
    lines = sum(len(dec.feed(part, 0.0)) for part in np.split(np.frombuffer(base, np.uint8),
                                                              cuts))
    assert lines == len(replay(rec).statuses)
    # lidar: the scanning stream of the first connection (from the scan request to the next
    # request), fed in random chunks
    recs = rec.records
    start = next(i for i, r in enumerate(recs) if r.device == "lidar" and r.direction == "tx"
                 and r.data[:2] in (b"\xa5\x82", b"\xa5\x20"))
    end = next(i for i in range(start + 1, len(recs))
               if recs[i].device == "lidar" and recs[i].direction != "rx")
    stream = b"".join(r.data for r in recs[start:end]
                      if r.device == "lidar" and r.direction == "rx")
    whole = [e for e in RplidarDecoder().feed(stream, 0.0) if isinstance(e, Scan)]
    dec = RplidarDecoder()
    cuts = np.sort(rng.choice(len(stream), 200, replace=False))
    parts = np.split(np.frombuffer(stream, np.uint8), cuts)
    chunked = [e for p in parts for e in dec.feed(p.tobytes(), 0.0) if isinstance(e, Scan)]
    assert len(whole) >= 5 and len(chunked) == len(whole)
    for a, b in zip(whole, chunked, strict=True):
        assert np.array_equal(a.angles_deg, b.angles_deg)
        assert np.array_equal(a.ranges_mm, b.ranges_mm)
