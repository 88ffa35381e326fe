"""Base board codec: the worked examples of base-protocol.md, every status variant, split at every
offset, garbage, resynchronisation, range checks and encoder ↔ parser round trips."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from codec_support import random_status

from mikes.protocol.base import (
    BaseDecoder,
    CommandParser,
    encode_command,
    format_status,
)
from mikes.records import (
    BaseStatus,
    CancelAzimuth,
    FollowAzimuth,
    Laziness,
    MotorPower,
    PauseStatus,
    ResetCounters,
    ResumeStatus,
    Stop,
    StopAfterTicks,
    Velocity,
)

FIXTURES = Path(__file__).parent / "fixtures" / "protocol"

# ---------------------------------------------------------------------------------------------
# Commands: the document's worked examples and shapes


@pytest.mark.parametrize(
    ("cmd", "wire"),
    [
        (MotorPower(10, 10), b"@M 10 10"),
        (MotorPower(10, -5), b"@M 10-05"),
        (MotorPower(0, 0), b"@M 00 00"),
        (MotorPower(-90, 90), b"@M-90 90"),
        (Velocity(120, -45), b"@V 120-045"),
        (Velocity(0, 0), b"@V 000 000"),
        (Velocity(-999, 999), b"@V-999 999"),
        (FollowAzimuth(45), b"@A045"),
        (FollowAzimuth(0), b"@A000"),
        (FollowAzimuth(359), b"@A359"),
        (CancelAzimuth(), b"@X"),
        (Stop(), b"@S"),
        (ResetCounters(), b"@R"),
        (PauseStatus(), b"@-"),
        (ResumeStatus(), b"@+"),
        (Laziness(7), b"@L 07"),
        (Laziness(99), b"@L 99"),
        (StopAfterTicks(123), b"@D123"),
        (StopAfterTicks(0), b"@D000"),
    ],
)
def test_encode_command_exact_shapes(cmd, wire):
    assert encode_command(cmd) == wire
    # what the firmware reads back is the same command
    parser = CommandParser()
    assert parser.feed(wire) == [cmd]
    assert parser.malformed == 0


@pytest.mark.parametrize(
    "cmd",
    [
        MotorPower(91, 0),
        MotorPower(0, -91),
        MotorPower(True, 0),
        MotorPower(1.0, 0),
        MotorPower("10", 0),
        Velocity(1000, 0),
        Velocity(0, -1000),
        Velocity(0, False),
        FollowAzimuth(360),
        FollowAzimuth(-1),
        FollowAzimuth(45.0),
        Laziness(0),
        Laziness(100),
        StopAfterTicks(1000),
        StopAfterTicks(-1),
        StopAfterTicks(None),
        "@S",
        None,
    ],
)
def test_encode_command_refuses(cmd):
    with pytest.raises(ValueError):
        encode_command(cmd)


def test_encode_command_accepts_numpy_integers():
    assert encode_command(MotorPower(np.int64(10), np.int32(-5))) == b"@M 10-05"


def test_every_valid_motor_power_round_trips():
    parser = CommandParser()
    cmds = [MotorPower(left, right) for left in range(-90, 91) for right in (-90, -1, 0, 7)]
    assert parser.feed(b"".join(encode_command(c) for c in cmds)) == cmds


def test_every_valid_velocity_and_heading_round_trips():
    vals = list(range(-999, 1000, 37)) + [999, -999, 0]
    wire = b"".join(encode_command(Velocity(v, -v)) for v in vals)
    wire += b"".join(encode_command(FollowAzimuth(h)) for h in range(360))
    cmds = CommandParser().feed(wire)
    assert cmds == [Velocity(v, -v) for v in vals] + [FollowAzimuth(h) for h in range(360)]


# ---------------------------------------------------------------------------------------------
# Command parser (device side): '@' resets, blind digits, split anywhere


def test_command_parser_split_at_every_offset():
    wire = b"@M 10-05\n@V 120-045@A045@X@S@R@-@+@L 07@D123"
    expected = CommandParser().feed(wire)
    assert len(expected) == 10
    for cut in range(len(wire) + 1):
        p = CommandParser()
        assert p.feed(wire[:cut]) + p.feed(wire[cut:]) == expected


def test_command_parser_at_abandons_half_command():
    p = CommandParser()
    assert p.feed(b"@M 1@S") == [Stop()]
    assert p.abandoned == 1


def test_command_parser_reads_digits_blindly():
    p = CommandParser()
    # 'x' is ord('x') - ord('0') = 72 in the tens slot, like the firmware's arithmetic
    assert p.feed(b"@M x0 10") == [MotorPower(720, 10)]
    assert p.malformed == 1
    # an unknown letter is ignored up to the next '@'
    assert p.feed(b"@Q123@S") == [Stop()]
    assert p.unknown == 1
    # a bad sign slot counts as positive
    assert p.feed(b"@M+10 10") == [MotorPower(10, 10)]
    assert p.malformed == 2


# ---------------------------------------------------------------------------------------------
# Status lines

STATUS = BaseStatus(
    t_s=0.0,
    board_us=4_000_000_123,
    ticks_left=-123456,
    ticks_right=2_147_483_647,
    speed_left_dps=-720,
    speed_right_dps=715,
    ir_raw=(0, 512, 1023),
    cube_raw=300,
    compass_deg=359,
    accel=(0, -1, 9),
    gyro=(-2000, 3, 2000),
)

DOC_LINES = {
    # the document's field layout: spaces inside groups, tabs between them, ' \n' at the end
    "current": b"$4000000123 -123456 2147483647\t-720 715\t0 512 1023 300\t359\t0 -1 9\t"
    b"-2000 3 2000 \n",
    "2017": b"$-123456 2147483647\t-720 715\t0 512 1023 300\t359\t0 -1 9\t-2000 3 2000 \n",
    "2016": b"$-123456 2147483647\t-720 715\t0 512 1023 300\t359\t0 -1 9\t-2000 3 2000\t5 \n",
}


def expected_status(firmware: str, t_s: float = 1.5) -> BaseStatus:
    return BaseStatus(
        t_s=t_s,
        board_us=STATUS.board_us if firmware == "current" else None,
        ticks_left=STATUS.ticks_left,
        ticks_right=STATUS.ticks_right,
        speed_left_dps=STATUS.speed_left_dps,
        speed_right_dps=STATUS.speed_right_dps,
        ir_raw=STATUS.ir_raw,
        cube_raw=STATUS.cube_raw,
        compass_deg=STATUS.compass_deg,
        accel=STATUS.accel,
        gyro=STATUS.gyro,
        debug=5 if firmware == "2016" else None,
    )


@pytest.mark.parametrize("firmware", ["current", "2017", "2016"])
def test_format_status_exact_bytes(firmware):
    status = expected_status(firmware)
    assert format_status(status, firmware) == DOC_LINES[firmware]


@pytest.mark.parametrize("firmware", ["current", "2017", "2016"])
def test_decode_each_variant(firmware):
    dec = BaseDecoder(firmware)
    assert dec.feed(DOC_LINES[firmware], 1.5) == [expected_status(firmware)]
    assert dec.lines == 1 and dec.malformed == 0


@pytest.mark.parametrize("firmware", ["current", "2017", "2016"])
def test_decode_split_at_every_offset(firmware):
    line = DOC_LINES[firmware]
    data = line * 3
    for cut in range(len(data) + 1):
        dec = BaseDecoder(firmware)
        out = dec.feed(data[:cut], 1.5) + dec.feed(data[cut:], 1.5)
        assert out == [expected_status(firmware)] * 3, cut
        assert dec.malformed == 0


def test_decode_byte_by_byte():
    dec = BaseDecoder("current")
    out = []
    for b in DOC_LINES["current"] * 2:
        out += dec.feed(bytes((b,)), 1.5)
    assert out == [expected_status("current")] * 2


def test_garbage_prefix_and_half_line_are_skipped():
    dec = BaseDecoder("current")
    garbage = b"\x00\xff noise\n 12 34\t56\n"
    half = DOC_LINES["current"][:30]  # a line cut short by a reconnect: the next '$' resyncs
    out = dec.feed(garbage + half + DOC_LINES["current"], 1.5)
    assert out == [expected_status("current")]
    assert dec.malformed == 1
    assert dec.garbage_bytes == len(garbage)


def test_tabs_and_spaces_are_interchangeable():
    dec = BaseDecoder("2017")
    line = b"$1 2 3 4 5 6 7 8 90 1 2 3 4 5 6 \n"
    alt = b"$1\t2\t3\t4\t5 6 7\t8\t90\t1 2\t3 4\t5 6\t\n"
    a, b = dec.feed(line + alt, 0.0)
    assert a == b
    assert a.compass_deg == 90 and a.gyro == (4, 5, 6)


@pytest.mark.parametrize(
    "line",
    [
        b"$1 2 3 4 5 6 7 8 9 10 11 12 13 14 15 \n",  # 15 fields on the current firmware
        b"$1 2 3 4 5 6 7 8 9 10 11 12 13 14 15 16 17 \n",  # 17 fields
        b"$1 2 3 4 5 6 7 8 9 360 11 12 13 14 15 16 \n",  # heading 360
        b"$1 2 3 4 5 6 7 8 9 -1 11 12 13 14 15 16 \n",  # heading -1
        b"$-1 2 3 4 5 6 7 8 9 10 11 12 13 14 15 16 \n",  # negative timestamp
        b"$4294967296 2 3 4 5 6 7 8 9 10 11 12 13 14 15 16 \n",  # timestamp beyond 32 bits
        b"$1 2147483648 3 4 5 6 7 8 9 10 11 12 13 14 15 16 \n",  # counter beyond int32
        b"$1 2 3 32768 5 6 7 8 9 10 11 12 13 14 15 16 \n",  # velocity beyond int16
        b"$1 2 3 4 5 6 7 8 9 10 11 12 13 14 15 -32769 \n",  # gyro beyond int16
        b"$1 2 3 4 5 6 7 8 9 10 11 12 13 14 15 1x \n",  # not a number
        b"$1 2 3 4 5 6 7 8 9 10 11 12 13 14 15 1-6 \n",  # a minus inside a number
        b"$1 2 3 4 5 6 7 8 9 10 11 12 13 14 15 +6 \n",  # a plus sign is not printed
        b"$1 2 3 4 5 6 7 8 9 10 11 12 13 14 15 16 \x0b\n",  # odd whitespace
        b"$\n",
    ],
)
def test_malformed_lines_are_dropped_and_counted(line):
    dec = BaseDecoder("current")
    good = DOC_LINES["current"]
    assert dec.feed(line + good, 1.5) == [expected_status("current")]
    assert dec.malformed == 1
    assert dec.last_error


def test_variant_mismatch_is_never_guessed():
    # a 2017 line (15 fields) on a decoder configured for the current firmware is dropped
    dec = BaseDecoder("current")
    assert dec.feed(DOC_LINES["2017"], 0.0) == []
    assert dec.malformed == 1
    dec = BaseDecoder("2017")
    assert dec.feed(DOC_LINES["current"] + DOC_LINES["2016"], 0.0) == []
    assert dec.malformed == 2


def test_line_without_terminator_keeps_memory_bounded():
    dec = BaseDecoder("current", max_line=200)
    for _ in range(1000):
        assert dec.feed(b"1234567890 " * 10, 0.0) == []
    dec.feed(b"$" + b"1 " * 500, 0.0)
    assert len(dec._pending) <= 200
    assert dec.feed(b"\n" + DOC_LINES["current"], 1.5) == [expected_status("current")]
    assert dec.malformed >= 1


def test_overlong_complete_line_is_dropped():
    dec = BaseDecoder("2017", max_line=64)
    line = b"$" + b"0 " * 14 + b"0" + b" " * 80 + b"\n"
    assert dec.feed(line, 0.0) == []
    assert dec.malformed == 1


def test_newest_only_returns_the_newest_line_and_counts_skipped():
    dec = BaseDecoder("current", newest_only=True)
    lines = [
        format_status(
            BaseStatus(0.0, 1000 * i, i, -i, 0, 0, (0, 0, 0), 0, i % 360, (0, 0, 0), (0, 0, 0))
        )
        for i in range(5)
    ]
    out = dec.feed(b"".join(lines) + lines[0][:10], 2.0)
    assert len(out) == 1 and out[0].ticks_left == 4 and out[0].t_s == 2.0
    assert dec.skipped == 4
    out = dec.feed(lines[0][10:], 3.0)
    assert len(out) == 1 and out[0].ticks_left == 0


def test_format_status_refuses_out_of_range():
    with pytest.raises(ValueError):
        format_status(BaseStatus(0.0, 2**32, 0, 0, 0, 0, (0, 0, 0), 0, 0, (0, 0, 0), (0, 0, 0)))
    with pytest.raises(ValueError):
        format_status(BaseStatus(0.0, None, 0, 0, 0, 0, (0, 0, 0), 0, 0, (0, 0, 0), (0, 0, 0)))
    with pytest.raises(ValueError):
        format_status(BaseStatus(0.0, 1, 0, 0, 0, 0, (0, 0, 0), 0, 360, (0, 0, 0), (0, 0, 0)))
    with pytest.raises(ValueError):
        format_status(BaseStatus(0.0, 1, 0, 0, 0, 0, (0, 0, 0), 0, 0, (0, 0, 0), (0, 0, 40000)))
    with pytest.raises(ValueError):
        BaseDecoder("2018")


@pytest.mark.parametrize("firmware", ["current", "2017", "2016"])
def test_format_decode_round_trip_random(firmware):
    rng = np.random.default_rng(7)
    statuses = [random_status(rng, firmware, t_s=0.25, debug_max=2**16) for _ in range(200)]
    data = b"".join(format_status(s, firmware) for s in statuses)
    dec = BaseDecoder(firmware)
    out = []
    for i in range(0, len(data), 97):
        out += dec.feed(data[i : i + 97], 0.25)
    assert out == statuses


def test_fixture_stream_decodes():
    data = (FIXTURES / "base_current.txt").read_bytes()
    dec = BaseDecoder("current")
    out = dec.feed(data, 0.0)
    assert [s.ticks_left for s in out] == [0, 3, 7, 12]
    assert dec.malformed == 2


def test_carriage_return_before_newline_is_tolerated_and_counters_add_up():
    dec = BaseDecoder("2017")
    line = DOC_LINES["2017"]
    out = dec.feed(b"xx" + line[:-1] + b"\r\n" + b"$1 2\n" + line, 0.0)
    assert len(out) == 2 and out[0] == out[1]
    assert dec.counters() == {"lines": 2, "malformed": 1, "skipped": 0, "garbage_bytes": 2}
    dec.reset()
    assert dec.feed(line[5:] + line, 0.0) == [out[0]]  # after reset, the half line is garbage
