"""RPLidar codec: the worked bytes of rplidar-protocol.md, descriptors, answers, standard nodes,
express capsules (the SDK's angle rule), revolutions, resynchronisation and round trips."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mikes.protocol import rplidar as rp
from mikes.protocol.rplidar import (
    Descriptor,
    ExpressEncoder,
    Request,
    RequestParser,
    RplidarDecoder,
    encode_descriptor,
    encode_express_capsules,
    encode_flags,
    encode_health,
    encode_info,
    encode_request,
    encode_samplerate,
    encode_standard_nodes,
)
from mikes.records import LidarFlags, LidarHealth, LidarInfo, LidarSampleRate, Scan

FIXTURES = Path(__file__).parent / "fixtures" / "protocol"


def h(text: str) -> bytes:
    return bytes.fromhex(text)


def scans(events) -> list[Scan]:
    return [e for e in events if isinstance(e, Scan)]


# ---------------------------------------------------------------------------------------------
# Requests: the document's worked bytes


def test_worked_request_bytes():
    assert rp.request_express_scan() == h("A5 82 05 00 00 00 00 00 22")
    assert encode_request(rp.CMD_EXPRESS_SCAN, bytes(5)) == h("A5 82 05 00 00 00 00 00 22")
    assert rp.request_set_motor_pwm(660) == h("A5 F0 02 94 02 C1")
    assert encode_request(rp.CMD_SET_MOTOR_PWM, (660).to_bytes(2, "little")) == h(
        "A5 F0 02 94 02 C1"
    )
    assert rp.request_set_motor_pwm(0) == h("A5 F0 02 00 00 57")
    assert rp.request_board_flag() == h("A5 FF 04 00 00 00 00 5E")


@pytest.mark.parametrize(
    ("cmd", "wire"),
    [
        (rp.CMD_STOP, "A5 25"),
        (rp.CMD_RESET, "A5 40"),
        (rp.CMD_SCAN, "A5 20"),
        (rp.CMD_FORCE_SCAN, "A5 21"),
        (rp.CMD_GET_INFO, "A5 50"),
        (rp.CMD_GET_HEALTH, "A5 52"),
        (rp.CMD_GET_SAMPLERATE, "A5 59"),
    ],
)
def test_requests_without_payload(cmd, wire):
    assert encode_request(cmd) == h(wire)


def test_request_refusals():
    with pytest.raises(ValueError):
        encode_request(rp.CMD_STOP, b"\x00")
    with pytest.raises(ValueError):
        encode_request(256)
    with pytest.raises(ValueError):
        encode_request(True)
    with pytest.raises(ValueError):
        encode_request(rp.CMD_SET_MOTOR_PWM, bytes(256))
    for pwm in (-1, 1024, 660.0, True):
        with pytest.raises(ValueError):
            rp.request_set_motor_pwm(pwm)


def test_request_parser_reads_every_request_split_anywhere():
    wire = (
        b"junk"
        + encode_request(rp.CMD_STOP)
        + encode_request(rp.CMD_RESET)
        + encode_request(rp.CMD_GET_INFO)
        + encode_request(rp.CMD_GET_HEALTH)
        + encode_request(rp.CMD_GET_SAMPLERATE)
        + rp.request_board_flag()
        + rp.request_set_motor_pwm(660)
        + encode_request(rp.CMD_SCAN)
        + encode_request(rp.CMD_FORCE_SCAN)
        + rp.request_express_scan()
        + rp.request_set_motor_pwm(0)
    )
    expected = [
        Request(rp.CMD_STOP),
        Request(rp.CMD_RESET),
        Request(rp.CMD_GET_INFO),
        Request(rp.CMD_GET_HEALTH),
        Request(rp.CMD_GET_SAMPLERATE),
        Request(rp.CMD_GET_ACC_BOARD_FLAG, bytes(4)),
        Request(rp.CMD_SET_MOTOR_PWM, h("94 02")),
        Request(rp.CMD_SCAN),
        Request(rp.CMD_FORCE_SCAN),
        Request(rp.CMD_EXPRESS_SCAN, bytes(5)),
        Request(rp.CMD_SET_MOTOR_PWM, h("00 00")),
    ]
    for cut in range(len(wire) + 1):
        p = RequestParser()
        assert p.feed(wire[:cut]) + p.feed(wire[cut:]) == expected
        assert p.garbage_bytes == 4


def test_request_parser_drops_bad_checksum():
    p = RequestParser()
    bad = bytearray(rp.request_set_motor_pwm(660))
    bad[-1] ^= 1
    assert p.feed(bytes(bad) + encode_request(rp.CMD_STOP)) == [Request(rp.CMD_STOP)]
    assert p.bad_checksum == 1


# ---------------------------------------------------------------------------------------------
# Descriptors: every row of the document's table


@pytest.mark.parametrize(
    ("cmd", "wire", "length", "mode", "dtype"),
    [
        (rp.CMD_SCAN, "A5 5A 05 00 00 40 81", 5, 1, 0x81),
        (rp.CMD_FORCE_SCAN, "A5 5A 05 00 00 40 81", 5, 1, 0x81),
        (rp.CMD_EXPRESS_SCAN, "A5 5A 54 00 00 40 82", 84, 1, 0x82),
        (rp.CMD_GET_INFO, "A5 5A 14 00 00 00 04", 20, 0, 0x04),
        (rp.CMD_GET_HEALTH, "A5 5A 03 00 00 00 06", 3, 0, 0x06),
        (rp.CMD_GET_SAMPLERATE, "A5 5A 04 00 00 00 15", 4, 0, 0x15),
    ],
)
def test_descriptor_table(cmd, wire, length, mode, dtype):
    assert encode_descriptor(length, mode, dtype) == h(wire)
    assert rp.DESCRIPTOR_FOR_REQUEST[cmd] == h(wire)
    assert rp.parse_descriptor(h(wire)) == Descriptor(length, mode, dtype)
    dec = RplidarDecoder()
    assert dec.feed(h(wire), 0.0) == [Descriptor(length, mode, dtype)]
    expected_mode = {0x81: "standard", 0x82: "express"}.get(dtype, "answer")
    assert dec.mode == expected_mode


# ---------------------------------------------------------------------------------------------
# Single answers

INFO = LidarInfo(
    model=0x28, firmware_major=1, firmware_minor=29, hardware=7,
    serial_hex="00112233445566778899AABBCCDDEEFF",
)


def test_info_answer_bytes_and_decoding():
    wire = encode_info(INFO)
    assert wire == h("A5 5A 14 00 00 00 04 28 1D 01 07 00112233445566778899AABBCCDDEEFF")
    assert RplidarDecoder().feed(wire, 1.0) == [Descriptor(20, 0, 4), INFO]


def test_health_error_code_is_little_endian():
    wire = h("A5 5A 03 00 00 00 06 02 34 12")
    assert RplidarDecoder().feed(wire, 0.0)[1] == LidarHealth(status=2, error_code=0x1234)
    assert encode_health(LidarHealth(2, 0x1234)) == wire
    assert encode_health(LidarHealth(0, 0), with_descriptor=False) == h("00 00 00")


def test_samplerate_and_flags_answers():
    rate = LidarSampleRate(standard_us=500, express_us=250)
    wire = encode_samplerate(rate)
    assert wire == h("A5 5A 04 00 00 00 15 F4 01 FA 00")
    flags = encode_flags(LidarFlags(1))
    assert flags == h("A5 5A 04 00 00 00 FF 01 00 00 00")
    ev = RplidarDecoder().feed(wire + flags, 0.0)
    assert ev[1] == rate
    assert ev[3] == LidarFlags(1) and ev[3].motor_pwm_supported


def test_answers_split_at_every_offset_after_reset_banner():
    wire = rp.RESET_BANNER + encode_info(INFO) + encode_health(LidarHealth(0, 0)) + encode_flags(1)
    expected = RplidarDecoder().feed(wire, 0.0)
    assert [type(e) for e in expected] == [
        Descriptor, LidarInfo, Descriptor, LidarHealth, Descriptor, LidarFlags,
    ]
    for cut in range(len(wire) + 1):
        dec = RplidarDecoder()
        assert dec.feed(wire[:cut], 0.0) + dec.feed(wire[cut:], 0.0) == expected
        assert dec.garbage_bytes == len(rp.RESET_BANNER)


def test_unknown_descriptor_is_skipped():
    dec = RplidarDecoder()
    wire = encode_descriptor(132, 1, 0x84) + encode_health(LidarHealth(1, 7))
    assert dec.feed(wire, 0.0)[-1] == LidarHealth(1, 7)
    assert dec.unknown_descriptors == 1


# ---------------------------------------------------------------------------------------------
# Standard nodes


def test_standard_node_bit_layout():
    # quality 47, S=1: 47<<2 | 0<<1 | 1 = 0xBD; angle 90° = 5760 q6 → (5760<<1)|1 = 0x2D01;
    # distance 1000.25 mm = 4001 q2 = 0x0FA1
    assert encode_standard_nodes([90.0], [1000.25], 47, True) == h("BD 01 2D A1 0F")
    assert encode_standard_nodes([90.0], [1000.25], 47, False) == h("BE 01 2D A1 0F")


def revolution(rng, n=400, start=357.5, jitter=0.05):
    """Angles as the device sends them: S a few degrees before 0°, slightly out of order."""
    a = (start + np.arange(n) * 360.0 / n + rng.normal(0, jitter, n)) % 360.0
    r = rng.uniform(100.0, 9000.0, n)
    r[rng.random(n) < 0.03] = 0.0
    return a, r


def standard_stream(revs):
    return rp.DESCRIPTOR_SCAN + b"".join(
        encode_standard_nodes(a, r, np.where(r > 0, 40, 0), True) for a, r in revs
    )


def quantised_sorted(a, r):
    qa = (np.rint(a * 64) % 23040) / 64
    qr = np.rint(r * 4) / 4
    order = np.argsort(qa, kind="stable")
    return qa[order], qr[order]


def test_standard_revolutions_assembled_sorted():
    rng = np.random.default_rng(3)
    revs = [revolution(rng) for _ in range(4)]
    dec = RplidarDecoder()
    out = scans(dec.feed(standard_stream(revs), 2.5))
    assert len(out) == 3  # the last revolution is complete only when the next S arrives
    for s, (a, r) in zip(out, revs, strict=False):
        qa, qr = quantised_sorted(a, r)
        assert len(s) == 400 and s.t_s == 2.5
        assert np.all(np.diff(s.angles_deg) >= 0)
        assert np.all((s.angles_deg >= 0) & (s.angles_deg < 360))
        np.testing.assert_array_equal(s.angles_deg, qa)
        np.testing.assert_array_equal(s.ranges_mm, qr)
        np.testing.assert_array_equal(s.valid, qr > 0)
        np.testing.assert_array_equal(s.quality, np.where(qr > 0, 40, 0))
    assert dec.overruns == 0 and dec.resync_events == 0


def test_standard_stream_split_at_every_offset():
    rng = np.random.default_rng(4)
    revs = [revolution(rng, n=40) for _ in range(3)]
    data = standard_stream(revs)
    ref = scans(RplidarDecoder().feed(data, 0.0))
    assert len(ref) == 2
    for cut in range(len(data) + 1):
        dec = RplidarDecoder()
        out = scans(dec.feed(data[:cut], 0.0) + dec.feed(data[cut:], 0.0))
        assert len(out) == 2
        for s, t in zip(out, ref, strict=True):
            np.testing.assert_array_equal(s.angles_deg, t.angles_deg)
            np.testing.assert_array_equal(s.ranges_mm, t.ranges_mm)


def test_standard_resync_after_lost_byte():
    rng = np.random.default_rng(5)
    revs = [revolution(rng) for _ in range(4)]
    data = bytearray(standard_stream(revs))
    del data[7 + 5 * 450 + 2]  # a byte lost inside the 51st node of the second revolution
    dec = RplidarDecoder()
    out = scans(dec.feed(bytes(data), 0.0))
    assert len(out) == 3
    assert len(out[1]) in (398, 399)
    np.testing.assert_array_equal(out[2].angles_deg, quantised_sorted(*revs[2])[0])
    assert dec.resync_events >= 1 and 1 <= dec.resync_bytes <= 10


def test_standard_garbage_prefix_after_descriptor():
    rng = np.random.default_rng(6)
    revs = [revolution(rng) for _ in range(3)]
    data = standard_stream(revs)
    garbage = bytes(rng.integers(0, 256, 37, dtype=np.uint8))
    dec = RplidarDecoder()
    out = scans(dec.feed(data[:7] + garbage + data[7:], 0.0))
    assert len(out) == 2
    np.testing.assert_array_equal(out[0].angles_deg, quantised_sorted(*revs[0])[0])


def test_missing_new_scan_flag_never_merges_two_revolutions():
    rng = np.random.default_rng(8)
    revs = [revolution(rng) for _ in range(5)]
    data = rp.DESCRIPTOR_SCAN + b"".join(
        encode_standard_nodes(a, r, 30, i != 2) for i, (a, r) in enumerate(revs)
    )
    dec = RplidarDecoder()
    out = scans(dec.feed(data, 0.0))
    assert all(len(s) <= 720 for s in out)
    assert dec.missed_starts == 1
    assert all(np.ptp(s.angles_deg) < 360 for s in out)


def test_scan_never_exceeds_720_samples():
    rng = np.random.default_rng(9)
    revs = [revolution(rng, n=900, jitter=0.01) for _ in range(3)]
    dec = RplidarDecoder()
    out = scans(dec.feed(standard_stream(revs), 0.0))
    assert len(out) == 2 and all(len(s) == 720 for s in out)
    assert all(np.all(np.diff(s.angles_deg) >= 0) for s in out)
    assert dec.thinned_revolutions == 2


def test_overrun_detected_from_angle_gap_and_sample_count():
    rng = np.random.default_rng(10)
    revs = [revolution(rng) for _ in range(8)]
    a, r = revs[5]
    keep = np.ones(400, bool)
    keep[100:190] = False  # 90 samples lost, as when the tty buffer overflows
    revs[5] = (a[keep], r[keep])
    dec = RplidarDecoder()
    out = scans(dec.feed(standard_stream(revs), 0.0))
    assert len(out) == 7
    assert dec.gap_revolutions == 1 and dec.short_revolutions == 1 and dec.overruns == 1


# ---------------------------------------------------------------------------------------------
# Express capsules


def make_capsule(start_q6: int, dist_mm, dtheta_q3, s_flag: bool = False) -> bytes:
    """One capsule built by hand from the document's layout (independent of the encoder)."""
    body = bytearray()
    word = start_q6 | (0x8000 if s_flag else 0)
    body += word.to_bytes(2, "little")
    for c in range(16):
        d1 = (dist_mm[2 * c] << 2) | (dtheta_q3[2 * c] >> 4)
        d2 = (dist_mm[2 * c + 1] << 2) | (dtheta_q3[2 * c + 1] >> 4)
        off = (dtheta_q3[2 * c] & 0xF) | ((dtheta_q3[2 * c + 1] & 0xF) << 4)
        body += d1.to_bytes(2, "little") + d2.to_bytes(2, "little") + bytes((off,))
    chk = 0
    for b in body:
        chk ^= b
    return bytes((0xA0 | (chk & 0xF), 0x50 | (chk >> 4))) + bytes(body)


def test_express_sdk_angle_rule_subtracts_unsigned_offset():
    dist = list(range(1000, 1032))
    dth = [(5 * k) % 64 for k in range(32)]
    c0 = make_capsule(int(10.0 * 64), dist, dth, s_flag=True)
    c1 = make_capsule(int(26.0 * 64), [0] * 32, [0] * 32)  # Δ = 16°
    dec = RplidarDecoder()
    dec.feed(rp.DESCRIPTOR_EXPRESS, 0.0)
    dec.feed(c0, 0.0)
    assert dec.samples == 0  # decoded only when the next capsule arrives
    dec.feed(c1, 0.0)
    assert dec.samples == 32
    # reach into the revolution in progress: 32 samples of capsule 0
    a = np.concatenate([p[0] for p in dec._rev_parts])
    r = np.concatenate([p[1] for p in dec._rev_parts])
    k = np.arange(32)
    expected = (10.0 + 16.0 * k / 32 - np.array(dth) / 8.0) % 360.0
    np.testing.assert_allclose(a, expected, atol=1e-9)
    np.testing.assert_array_equal(r, dist)


def test_express_wraps_delta_and_negative_angles():
    # start 359°, next 5°: Δ = 6°; offsets push the first samples below 0 → wrapped to ~358°
    c0 = make_capsule(359 * 64, [500] * 32, [16] * 32)
    c1 = make_capsule(5 * 64, [500] * 32, [0] * 32)
    dec = RplidarDecoder()
    dec.feed(rp.DESCRIPTOR_EXPRESS + c0 + c1, 0.0)
    a = np.concatenate([p[0] for p in dec._rev_parts])
    k = np.arange(32)
    expected = (359.0 + 6.0 * k / 32 - 2.0) % 360.0
    n_before = int(np.count_nonzero(359.0 + 6.0 * k / 32 < 360.0))
    # the samples before the crossing of 360° end the (partial, dropped) first revolution
    np.testing.assert_allclose(a, expected[n_before:], atol=1e-9)
    assert dec.partial_revolutions == 1


def test_express_s_flag_discards_cached_capsule():
    c0 = make_capsule(10 * 64, [100] * 32, [0] * 32)
    c1 = make_capsule(30 * 64, [200] * 32, [0] * 32, s_flag=True)
    c2 = make_capsule(50 * 64, [300] * 32, [0] * 32)
    dec = RplidarDecoder()
    dec.feed(rp.DESCRIPTOR_EXPRESS + c0 + c1 + c2, 0.0)
    assert dec.samples == 32 and dec.discarded_capsules == 1
    r = np.concatenate([p[1] for p in dec._rev_parts])
    np.testing.assert_array_equal(r, [200] * 32)


def test_express_bad_checksum_skipped_and_resynchronised():
    caps = [make_capsule((10 + 20 * i) * 64, [100 + i] * 32, [0] * 32) for i in range(6)]
    bad = bytearray(caps[2])
    bad[40] ^= 0x10
    dec = RplidarDecoder()
    dec.feed(rp.DESCRIPTOR_EXPRESS + b"".join(caps[:2]) + bytes(bad) + b"".join(caps[3:]), 0.0)
    r = np.concatenate([p[1] for p in dec._rev_parts])
    # capsule 0 decoded (with 1); 1 discarded (its successor was bad); 3 and 4 decoded; 5 cached
    np.testing.assert_array_equal(r, [100] * 32 + [103] * 32 + [104] * 32)
    assert dec.bad_capsules == 1 and dec.discarded_capsules == 1


def express_revolutions(rng, count, n=400):
    revs = []
    for _ in range(count):
        a = (np.arange(n) * 360.0 / n + rng.normal(0, 0.05, n)) % 360.0
        r = np.rint(rng.uniform(100.0, 9000.0, n))
        r[rng.random(n) < 0.03] = 0.0
        revs.append((a, r))
    return revs


def match_samples(scan: Scan, all_a: np.ndarray, all_r: np.ndarray) -> None:
    """Every decoded sample is an encoded one: same range, angle within the 1/16° offset step."""
    for x, y in zip(scan.angles_deg, scan.ranges_mm, strict=True):
        d = np.abs((all_a - x + 180.0) % 360.0 - 180.0)
        cand = np.flatnonzero((d < 0.07) & (all_r == y))
        assert cand.size, (x, y)


def test_express_encoder_decoder_round_trip_streaming():
    rng = np.random.default_rng(11)
    revs = express_revolutions(rng, 6)
    enc = ExpressEncoder()
    data = rp.DESCRIPTOR_EXPRESS + b"".join(enc.encode(a, r) for a, r in revs)
    dec = RplidarDecoder()
    out = []
    for i in range(0, len(data), 1000):
        out += scans(dec.feed(data[i : i + 1000], 1.0))
    assert len(out) == 4  # the first revolution is partial, the last one not yet complete
    all_a = np.concatenate([a for a, _ in revs])
    all_r = np.concatenate([r for _, r in revs])
    for s in out[:4]:
        assert 395 <= len(s) <= 405
        assert np.all(np.diff(s.angles_deg) >= 0)
        match_samples(s, all_a, all_r)
        np.testing.assert_array_equal(s.valid, s.ranges_mm > 0)
        np.testing.assert_array_equal(s.quality, np.where(s.valid, rp.EXPRESS_QUALITY, 0))
    assert dec.overruns == 0 and dec.bad_capsules == 0


def test_express_one_shot_encoder_sets_s_flag():
    data = encode_express_capsules(np.linspace(0, 40, 64, endpoint=False), np.full(64, 1000.0))
    assert len(data) == 2 * 84
    assert data[3] & 0x80 and not data[84 + 3] & 0x80


def test_express_stream_split_at_every_offset():
    rng = np.random.default_rng(12)
    revs = express_revolutions(rng, 4, n=64)
    enc = ExpressEncoder()
    data = rp.DESCRIPTOR_EXPRESS + b"".join(enc.encode(a, r) for a, r in revs)
    ref = scans(RplidarDecoder().feed(data, 0.0))
    assert len(ref) == 1
    for cut in range(0, len(data) + 1):
        dec = RplidarDecoder()
        out = scans(dec.feed(data[:cut], 0.0) + dec.feed(data[cut:], 0.0))
        assert len(out) == 1
        np.testing.assert_array_equal(out[0].angles_deg, ref[0].angles_deg)


def test_reset_then_new_descriptor_switches_stream():
    rng = np.random.default_rng(13)
    dec = RplidarDecoder()
    dec.feed(standard_stream([revolution(rng) for _ in range(2)]), 0.0)
    assert dec.mode == "standard"
    dec.reset()
    ev = dec.feed(encode_health(LidarHealth(0, 0)), 0.0)
    assert ev == [Descriptor(3, 0, 6), LidarHealth(0, 0)]


def test_fixture_bring_up_transcript():
    """A hand-built transcript: RESET banner, info, health, flags, samplerate answers."""
    data = (FIXTURES / "rplidar_bringup.hex").read_text()
    wire = bytes.fromhex("".join(line.split("#")[0] for line in data.splitlines()))
    ev = RplidarDecoder().feed(wire, 0.0)
    kinds = [type(e).__name__ for e in ev if not isinstance(e, Descriptor)]
    assert kinds == ["LidarInfo", "LidarHealth", "LidarFlags", "LidarSampleRate"]
    info = ev[1]
    assert info.model == 0x28 and info.hardware == 7 and info.firmware_major == 1
    assert ev[3] == LidarHealth(status=0, error_code=0)


def test_express_whole_capsule_lost_is_not_decoded_with_a_wrong_delta():
    """A tty overrun of exactly one capsule keeps the alignment; the capsule before the hole
    would be spread over twice its angle, so it is dropped instead."""
    n = 320
    revs = [
        ((np.arange(n) * 360.0 / n) % 360.0, 100.0 + 4.0 * (j * n + np.arange(n)))
        for j in range(5)
    ]
    enc = ExpressEncoder()
    stream = b"".join(enc.encode(a, r) for a, r in revs)
    hole = 15 * 84
    data = rp.DESCRIPTOR_EXPRESS + stream[:hole] + stream[hole + 84 :]
    dec = RplidarDecoder()
    out = scans(dec.feed(data, 0.0))
    assert dec.lost_capsules == 1 and dec.bad_capsules == 0
    all_a = np.concatenate([a for a, _ in revs])
    all_r = np.concatenate([r for _, r in revs])
    for s in out:
        match_samples(s, all_a, all_r)  # no sample at a wrong angle
    got = {float(x) for s in out for x in s.ranges_mm}
    assert not {float(x) for x in all_r[14 * 32 : 16 * 32]} & got  # capsules 14 and 15 gone
    assert {float(x) for x in all_r[16 * 32 : 3 * n]} <= got
    assert dec.gap_revolutions == 1


def _scan_offsets(data: bytes, read_size) -> tuple[list[int], list[Scan], list[int]]:
    """Feed ``data`` in reads of ``read_size(decoder)`` bytes: (stream offset at which each
    scan came out, the scans, the number of reads done when each scan came out)."""
    dec = RplidarDecoder()
    offsets, out, reads_at, pos, reads = [], [], [], 0, 0
    while pos < len(data):
        n = read_size(dec)
        got = scans(dec.feed(data[pos : pos + n], 0.0))
        pos += n
        reads += 1
        offsets += [min(pos, len(data))] * len(got)
        reads_at += [reads] * len(got)
        out += got
    return offsets, out, reads_at


@pytest.mark.parametrize("mode", ["express", "standard"])
def test_reading_bytes_before_due_never_delays_a_scan(mode):
    """A reader that waits for ``bytes_before_due()`` bytes at once gets every scan at the same
    byte as one that decodes byte by byte, with a fraction of the decoder calls; the speed
    varies by ±6 % from revolution to revolution."""
    rng = np.random.default_rng(21)
    revs = []
    for n in rng.integers(376, 425, 12):
        a, r = revolution(rng, n=int(n), start=357.5 if mode == "standard" else 0.0)
        revs.append((a, np.rint(r)))
    if mode == "standard":
        data = standard_stream(revs)
    else:
        enc = ExpressEncoder()
        data = rp.DESCRIPTOR_EXPRESS + b"".join(enc.encode(a, r) for a, r in revs)
    ref_at, ref, _ = _scan_offsets(data, lambda dec: 1)
    at, out, reads_at = _scan_offsets(data, lambda dec: dec.bytes_before_due())
    assert len(out) == len(ref) >= 9
    assert at == ref_at
    for s, t in zip(out, ref, strict=True):
        np.testing.assert_array_equal(s.angles_deg, t.angles_deg)
        np.testing.assert_array_equal(s.ranges_mm, t.ranges_mm)
    # once a revolution has been seen, a few reads per revolution (12.5 capsules, 400 nodes):
    # express capsules about one (the crossing of 360° is foreseen from the start angles),
    # a second one when the speed changed
    per_revolution = (reads_at[-1] - reads_at[0]) / (len(out) - 1)
    assert per_revolution <= (2 if mode == "express" else 40)


def test_bytes_before_due_is_one_outside_a_steady_stream():
    dec = RplidarDecoder()
    assert dec.bytes_before_due() == 1  # waiting for a descriptor
    rng = np.random.default_rng(22)
    data = standard_stream([revolution(rng) for _ in range(3)])
    dec.feed(data[: -200 * 5], 0.0)  # two revolutions and half of the third
    assert 100 * 5 < dec.bytes_before_due() < 200 * 5
    dec.feed(b"\xff" * 40, 0.0)  # damage: resynchronising
    assert dec.bytes_before_due() == 1
    dec.reset()
    assert dec.bytes_before_due() == 1
