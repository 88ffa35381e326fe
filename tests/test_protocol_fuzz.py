"""Fuzz tests of both codecs (hypothesis): random bytes, valid streams with bytes dropped,
inserted and flipped, truncated records. No exception escapes, nothing hangs, memory stays
bounded, and the first valid record after the damage is decoded."""

from __future__ import annotations

import os

import numpy as np
from codec_support import random_status
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mikes.protocol import rplidar as rp
from mikes.protocol.base import BaseDecoder, CommandParser, encode_command, format_status
from mikes.protocol.rplidar import ExpressEncoder, RequestParser, RplidarDecoder
from mikes.records import (
    FollowAzimuth,
    Laziness,
    MotorPower,
    Scan,
    Stop,
    StopAfterTicks,
    Velocity,
)

# MIKES_FUZZ_EXAMPLES=2000 runs a deeper search (the default keeps the file well under 30 s)
FUZZ = settings(
    deadline=None,
    max_examples=int(os.environ.get("MIKES_FUZZ_EXAMPLES", "60")),
    suppress_health_check=[HealthCheck.too_slow],
)

# ---------------------------------------------------------------------------------------------
# Damage: a list of (kind, where in [0, 1), byte) applied to a region of a stream

damage_ops = st.lists(
    st.tuples(
        st.sampled_from(["drop", "insert", "flip", "cut"]),
        st.floats(0.0, 1.0, exclude_max=True),
        st.integers(0, 255),
        st.integers(1, 40),
    ),
    min_size=1,
    max_size=6,
)


def damage(data: bytes, ops) -> bytes:
    """``data`` with bytes dropped, inserted, flipped or a run cut out."""
    buf = bytearray(data)
    for kind, where, byte, length in ops:
        if not buf:
            buf.append(byte)
            continue
        i = int(where * len(buf))
        if kind == "drop":
            del buf[i]
        elif kind == "insert":
            buf.insert(i, byte)
        elif kind == "flip":
            buf[i] ^= 1 << (byte % 8)
        else:
            del buf[i : i + length]
    return bytes(buf)


def feed_in_chunks(dec, data: bytes, sizes: list[int], t_s: float = 0.0) -> list:
    out = []
    i = 0
    k = 0
    while i < len(data):
        n = sizes[k % len(sizes)]
        out += dec.feed(data[i : i + n], t_s)
        i += n
        k += 1
        assert len(dec._buf if hasattr(dec, "_buf") else dec._pending) < 512
    return out


chunk_sizes = st.lists(st.integers(1, 700), min_size=1, max_size=5)

# ---------------------------------------------------------------------------------------------
# Base board


firmwares = st.sampled_from(["current", "2017", "2016"])


@FUZZ
@given(st.binary(max_size=3000), firmwares, chunk_sizes)
def test_base_random_bytes(data, firmware, sizes):
    dec = BaseDecoder(firmware, max_line=160)
    for s in feed_in_chunks(dec, data, sizes):
        assert 0 <= s.compass_deg <= 359
    assert len(dec._pending) <= 160


@FUZZ
@given(firmwares, damage_ops, chunk_sizes, st.integers(0, 2**32 - 1), st.booleans())
def test_base_first_line_after_damage_is_decoded(firmware, ops, sizes, seed, newest_only):
    rng = np.random.default_rng(seed)
    statuses = [random_status(rng, firmware) for _ in range(10)]
    lines = [format_status(s, firmware) for s in statuses]
    data = damage(b"".join(lines[:5]), ops) + b"".join(lines[5:])
    dec = BaseDecoder(firmware, newest_only=newest_only)
    out = feed_in_chunks(dec, data, sizes)
    if newest_only:
        assert out[-1] == statuses[-1]
    else:
        assert out[-5:] == statuses[5:]


@FUZZ
@given(firmwares, st.integers(0, 200), st.integers(0, 2**32 - 1))
def test_base_truncated_line_then_clean(firmware, cut, seed):
    rng = np.random.default_rng(seed)
    statuses = [random_status(rng, firmware) for _ in range(3)]
    lines = [format_status(s, firmware) for s in statuses]
    truncated = lines[0][: min(cut, len(lines[0]) - 1)]
    dec = BaseDecoder(firmware)
    assert dec.feed(truncated + lines[1] + lines[2], 0.0) == statuses[1:]


commands = st.one_of(
    st.builds(MotorPower, st.integers(-90, 90), st.integers(-90, 90)),
    st.builds(Velocity, st.integers(-999, 999), st.integers(-999, 999)),
    st.builds(FollowAzimuth, st.integers(0, 359)),
    st.builds(Laziness, st.integers(1, 99)),
    st.builds(StopAfterTicks, st.integers(0, 999)),
    st.just(Stop()),
)


@FUZZ
@given(st.binary(max_size=500), st.lists(commands, min_size=1, max_size=5), chunk_sizes)
def test_command_parser_garbage_then_commands(garbage, cmds, sizes):
    p = CommandParser()
    data = garbage + b"".join(encode_command(c) for c in cmds)
    out = []
    i = 0
    for k in range(len(data)):
        n = sizes[k % len(sizes)]
        out += p.feed(data[i : i + n])
        i += n
        if i >= len(data):
            break
    # '@' resets the parser, so whatever the garbage left half-read, the commands come through
    assert out[-len(cmds) :] == cmds


@FUZZ
@given(st.binary(max_size=2000))
def test_request_parser_random_bytes(data):
    p = RequestParser()
    for r in p.feed(data):
        assert 0 <= r.cmd <= 255 and len(r.payload) <= 255
    assert len(p._buf) <= 259


# ---------------------------------------------------------------------------------------------
# RPLidar


def check_scan(s: Scan) -> None:
    n = len(s)
    assert 0 < n <= rp.MAX_SCAN_SAMPLES
    assert s.ranges_mm.shape == s.quality.shape == s.valid.shape == (n,)
    assert np.all((s.angles_deg >= 0) & (s.angles_deg < 360))
    assert np.all(np.diff(s.angles_deg) >= 0)
    assert np.all(np.isfinite(s.ranges_mm)) and np.all(s.ranges_mm >= 0)


prefixes = st.sampled_from([b"", rp.DESCRIPTOR_SCAN, rp.DESCRIPTOR_EXPRESS])


@FUZZ
@given(prefixes, st.binary(max_size=6000), chunk_sizes)
def test_rplidar_random_bytes(prefix, data, sizes):
    dec = RplidarDecoder()
    for ev in feed_in_chunks(dec, prefix + data, sizes):
        if isinstance(ev, Scan):
            check_scan(ev)
    assert len(dec._buf) < 512


@FUZZ
@given(st.integers(0, 2**32 - 1), chunk_sizes)
def test_rplidar_random_plausible_nodes(seed, sizes):
    """Random bytes with the node check bits set: the worst case for resynchronisation."""
    rng = np.random.default_rng(seed)
    raw = rng.integers(0, 256, (2000, 5), dtype=np.uint8)
    s = rng.random(2000) < 0.01
    raw[:, 0] = (raw[:, 0] & 0xFC) | np.where(s, 1, 2)
    raw[:, 1] |= 1
    dec = RplidarDecoder()
    for ev in feed_in_chunks(dec, rp.DESCRIPTOR_SCAN + raw.tobytes(), sizes):
        if isinstance(ev, Scan):
            check_scan(ev)


def id_revolutions(rng: np.random.Generator, count: int, n: int = 200, start: float = 357.0):
    """Revolutions whose ranges identify each sample (sample i has range 100 + 4 i mm)."""
    revs = []
    for j in range(count):
        a = (start + np.arange(n) * 360.0 / n + rng.normal(0, 0.05, n)) % 360.0
        r = 100.0 + 4.0 * (j * n + np.arange(n))
        revs.append((a, r))
    return revs


def decoded_ranges(events) -> set[float]:
    return {float(x) for e in events if isinstance(e, Scan) for x in e.ranges_mm}


@FUZZ
@given(damage_ops, chunk_sizes, st.integers(0, 2**32 - 1), st.floats(0.05, 0.7))
def test_standard_first_node_after_damage_is_decoded(ops, sizes, seed, where):
    rng = np.random.default_rng(seed)
    n = 200
    revs = id_revolutions(rng, 6, n)
    nodes = [rp.encode_standard_nodes(a, r, 30, True) for a, r in revs]
    # damage a stretch of revolution 1, then everything is clean
    rev1 = nodes[1]
    split = int(where * n) * 5
    damaged = damage(rev1[split : split + 100], ops)
    data = rp.DESCRIPTOR_SCAN + nodes[0] + rev1[:split] + damaged + rev1[split + 100 :]
    data += b"".join(nodes[2:])
    dec = RplidarDecoder()
    events = feed_in_chunks(dec, data, sizes)
    out = [e for e in events if isinstance(e, Scan)]
    for s in out:
        check_scan(s)
    got = decoded_ranges(events)
    # the first clean node after the damaged stretch, and every later one, is decoded
    first_clean = split // 5 + 20
    expect = {float(x) for x in revs[1][1][first_clean:]}
    expect |= {float(x) for a, r in revs[2:5] for x in r}
    assert expect <= got
    # the revolutions after the damaged one come out exactly
    for s, (a, r) in zip(out[-3:], revs[2:5], strict=True):
        qa = (np.rint(a * 64) % 23040) / 64
        order = np.argsort(qa, kind="stable")
        np.testing.assert_array_equal(s.angles_deg, qa[order])
        np.testing.assert_array_equal(s.ranges_mm, r[order])


@FUZZ
@given(damage_ops, chunk_sizes, st.integers(0, 2**32 - 1), st.integers(2, 20))
def test_express_first_capsule_after_damage_is_decoded(ops, sizes, seed, where):
    rng = np.random.default_rng(seed)
    n = 320  # ten capsules a revolution
    revs = id_revolutions(rng, 6, n, start=0.0)
    enc = ExpressEncoder()
    stream = b"".join(enc.encode(a, r) for a, r in revs)
    lo = where * rp.CAPSULE_LEN  # damage inside capsule `where`, in the second revolution
    region = stream[lo : lo + rp.CAPSULE_LEN]
    data = rp.DESCRIPTOR_EXPRESS + stream[:lo] + damage(region, ops) + stream[lo + 84 :]
    dec = RplidarDecoder()
    events = feed_in_chunks(dec, data, sizes)
    for e in events:
        if isinstance(e, Scan):
            check_scan(e)
    got = decoded_ranges(events)
    all_r = np.concatenate([r for _, r in revs])
    # samples of the capsule right after the damaged one, and of every later capsule up to the
    # last complete revolution, are decoded
    # (the first revolution is partial and dropped by design)
    first_clean = max((where + 1) * 32, n)
    expect = {float(x) for x in all_r[first_clean : 4 * n]}
    assert expect <= got


@FUZZ
@given(st.integers(0, 2**32 - 1), st.integers(1, 83), st.integers(0, 40))
def test_express_truncated_capsule_then_clean(seed, cut, which):
    rng = np.random.default_rng(seed)
    revs = id_revolutions(rng, 6, 320, start=0.0)
    enc = ExpressEncoder()
    stream = b"".join(enc.encode(a, r) for a, r in revs)
    lo = which * 84
    data = rp.DESCRIPTOR_EXPRESS + stream[: lo + cut] + stream[lo + 84 :]
    got = decoded_ranges(RplidarDecoder().feed(data, 0.0))
    all_r = np.concatenate([r for _, r in revs])
    expect = {float(x) for x in all_r[max((which + 1) * 32, 320) : 4 * 320]}
    assert expect <= got


@FUZZ
@given(st.integers(0, 2**32 - 1), st.binary(min_size=1, max_size=300), chunk_sizes)
def test_answers_after_garbage(seed, garbage, sizes):
    """A reply after any garbage (e.g. a RESET banner or stale nodes) is found and decoded
    as long as the garbage holds no well-formed descriptor of its own."""
    garbage = garbage.replace(b"\xa5\x5a", b"\xa5\x00")
    health = rp.encode_health(rp.LidarHealth(1, seed % 65536))
    dec = RplidarDecoder()
    events = feed_in_chunks(dec, garbage + health, sizes)
    assert events[-1] == rp.LidarHealth(1, seed % 65536)
