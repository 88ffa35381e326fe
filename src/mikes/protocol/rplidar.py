"""Codec of the SLAMTEC RPLidar A2 serial protocol (docs: rplidar-protocol.md).

Host side: :func:`encode_request` (and helpers for the requests with a payload) and the
push-based :class:`RplidarDecoder`, a state machine fed with received chunks of any size that
returns events: :class:`Descriptor`, :class:`~mikes.records.LidarInfo`,
:class:`~mikes.records.LidarHealth`, :class:`~mikes.records.LidarSampleRate`,
:class:`~mikes.records.LidarFlags` and complete revolutions as :class:`~mikes.records.Scan`.
Standard nodes and express capsules are decoded with numpy over whole chunks; the byte-wise
resynchronisation only runs around damage.

Device side (for the emulator): :func:`encode_descriptor`, :func:`encode_info`,
:func:`encode_health`, :func:`encode_samplerate`, :func:`encode_flags`,
:func:`encode_standard_nodes`, :class:`ExpressEncoder` / :func:`encode_express_capsules` and
:class:`RequestParser`.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from numbers import Integral

import numpy as np

from mikes.records import LidarFlags, LidarHealth, LidarInfo, LidarSampleRate, Scan

# --------------------------------------------------------------------------------------------
# Constants

SYNC_BYTE = 0xA5  #: first byte of every request and of every response descriptor
SYNC_BYTE2 = 0x5A  #: second byte of a response descriptor
CMD_FLAG_HAS_PAYLOAD = 0x80  #: commands with this bit carry LEN, payload and checksum

CMD_STOP = 0x25
CMD_RESET = 0x40
CMD_SCAN = 0x20
CMD_FORCE_SCAN = 0x21
CMD_EXPRESS_SCAN = 0x82
CMD_GET_INFO = 0x50
CMD_GET_HEALTH = 0x52
CMD_GET_SAMPLERATE = 0x59
CMD_GET_ACC_BOARD_FLAG = 0xFF
CMD_SET_MOTOR_PWM = 0xF0

ANS_TYPE_MEASUREMENT = 0x81  #: standard 5-byte nodes
ANS_TYPE_EXPRESS = 0x82  #: legacy express 84-byte capsules
ANS_TYPE_INFO = 0x04
ANS_TYPE_HEALTH = 0x06
ANS_TYPE_SAMPLERATE = 0x15
ANS_TYPE_ACC_BOARD_FLAG = 0xFF  #: not in the document's table; the SDK's value

MODE_SINGLE = 0
MODE_MULTIPLE = 1

DESCRIPTOR_LEN = 7
INFO_LEN = 20
HEALTH_LEN = 3
SAMPLERATE_LEN = 4
FLAGS_LEN = 4
NODE_LEN = 5
CAPSULE_LEN = 84
CABINS_PER_CAPSULE = 16
SAMPLES_PER_CAPSULE = 32

HEALTH_GOOD = 0
HEALTH_WARNING = 1
HEALTH_ERROR = 2

MOTOR_PWM_MAX = 1023
MOTOR_PWM_DEFAULT = 660  #: about 10 Hz on an A2
EXPRESS_MODE_LEGACY = 0

MAX_SCAN_SAMPLES = 720  #: a Scan never holds more samples than this
EXPRESS_QUALITY = 47  #: quality reported for an express return (the SDK's 0x2F)

ANGLE_FULL_Q6 = 360 * 64  #: 360° in the protocol's degrees×64
MAX_RANGE_MM_STANDARD = 65535 / 4  #: largest distance a standard node can carry
MAX_RANGE_MM_EXPRESS = 16383  #: largest distance an express cabin can carry

#: RESET answer: an undocumented ASCII banner (~64 bytes, ~0.7 s after the request). This text
#: is illustrative (what an A2 prints looks like it); hosts must only wait for quiet and flush.
RESET_BANNER = b"RP LIDAR System.\r\nFirmware Ver 1.29 - rtm, HW Ver 6\r\nModel: 2C\r\n"


# --------------------------------------------------------------------------------------------
# Requests (host → lidar)


@dataclass(frozen=True)
class Request:
    """One request as the device reads it: command code and payload (empty when none)."""

    cmd: int
    payload: bytes = b""


def encode_request(cmd: int, payload: bytes = b"") -> bytes:
    """The bytes of one request: ``A5 CMD``, or ``A5 CMD LEN PAYLOAD… XOR`` for commands with
    the payload flag (0x80), where XOR is the xor of every earlier byte.

    Raises ValueError for a command code outside 0..255, a payload on a command without the
    payload flag, or a payload longer than 255 bytes.
    """
    if isinstance(cmd, bool) or not isinstance(cmd, Integral) or not 0 <= int(cmd) <= 255:
        raise ValueError(f"lidar command code must be an int 0..255, got {cmd!r}")
    cmd = int(cmd)
    payload = bytes(payload)
    if not cmd & CMD_FLAG_HAS_PAYLOAD:
        if payload:
            raise ValueError(f"lidar command 0x{cmd:02X} takes no payload")
        return bytes((SYNC_BYTE, cmd))
    if len(payload) > 255:
        raise ValueError(f"lidar request payload too long ({len(payload)} > 255 bytes)")
    head = bytes((SYNC_BYTE, cmd, len(payload))) + payload
    checksum = 0
    for b in head:
        checksum ^= b
    return head + bytes((checksum,))


def request_express_scan(working_mode: int = EXPRESS_MODE_LEGACY) -> bytes:
    """EXPRESS_SCAN with ``working_mode`` (0 = legacy express), flags and param zero."""
    if isinstance(working_mode, bool) or not isinstance(working_mode, Integral) or not (
        0 <= int(working_mode) <= 255
    ):
        raise ValueError(f"express working mode must be an int 0..255, got {working_mode!r}")
    return encode_request(CMD_EXPRESS_SCAN, bytes((int(working_mode), 0, 0, 0, 0)))


def request_set_motor_pwm(pwm: int) -> bytes:
    """SET_MOTOR_PWM with ``pwm`` 0..1023 (660 ≈ 10 Hz, 0 stops the motor)."""
    if isinstance(pwm, bool) or not isinstance(pwm, Integral) or not 0 <= int(pwm) <= 1023:
        raise ValueError(f"motor PWM must be an int 0..{MOTOR_PWM_MAX}, got {pwm!r}")
    return encode_request(CMD_SET_MOTOR_PWM, int(pwm).to_bytes(2, "little"))


def request_board_flag() -> bytes:
    """GET_ACC_BOARD_FLAG with its u32 zero payload."""
    return encode_request(CMD_GET_ACC_BOARD_FLAG, bytes(4))


class RequestParser:
    """Device side: host bytes → :class:`Request` records, as the lidar reads them.

    Waits for ``A5``, reads the command byte, and for commands with the payload flag reads LEN,
    the payload and the checksum; a request with a wrong checksum is dropped (counted in
    ``bad_checksum``). Bytes outside requests are counted in ``garbage_bytes``. Chunks may be
    split anywhere; memory is bounded by the longest request (259 bytes).
    """

    def __init__(self) -> None:
        self._buf = bytearray()
        self.requests = 0
        self.bad_checksum = 0
        self.garbage_bytes = 0

    def feed(self, data: bytes) -> list[Request]:
        """Consume host bytes; return the complete requests, in order."""
        buf = self._buf
        buf += data
        out: list[Request] = []
        pos = 0
        n = len(buf)
        while pos < n:
            if buf[pos] != SYNC_BYTE:
                nxt = buf.find(SYNC_BYTE, pos)
                if nxt < 0:
                    self.garbage_bytes += n - pos
                    pos = n
                    break
                self.garbage_bytes += nxt - pos
                pos = nxt
            if n - pos < 2:
                break
            cmd = buf[pos + 1]
            if not cmd & CMD_FLAG_HAS_PAYLOAD:
                out.append(Request(cmd))
                self.requests += 1
                pos += 2
                continue
            if n - pos < 3:
                break
            length = buf[pos + 2]
            total = 3 + length + 1
            if n - pos < total:
                break
            checksum = 0
            for b in buf[pos : pos + total - 1]:
                checksum ^= b
            if checksum == buf[pos + total - 1]:
                out.append(Request(cmd, bytes(buf[pos + 3 : pos + 3 + length])))
                self.requests += 1
                pos += total
            else:
                self.bad_checksum += 1
                self.garbage_bytes += 1
                pos += 1  # resynchronise on the next A5
        del buf[:pos]
        return out


# --------------------------------------------------------------------------------------------
# Descriptors and single answers


@dataclass(frozen=True)
class Descriptor:
    """A response descriptor: length of ONE response, mode (0 single, 1 multiple), data type."""

    length: int
    mode: int
    data_type: int


def encode_descriptor(length: int, mode: int, data_type: int) -> bytes:
    """``A5 5A`` + u32 (length in the low 30 bits, mode in the top 2) + type byte."""
    if not 0 <= length < 2**30 or not 0 <= mode <= 3 or not 0 <= data_type <= 255:
        raise ValueError(f"bad descriptor fields length={length} mode={mode} type={data_type}")
    word = (length & 0x3FFFFFFF) | (mode << 30)
    return bytes((SYNC_BYTE, SYNC_BYTE2)) + word.to_bytes(4, "little") + bytes((data_type,))


def parse_descriptor(data: bytes) -> Descriptor | None:
    """The descriptor in 7 bytes, or None if they do not start with ``A5 5A``."""
    if len(data) < DESCRIPTOR_LEN or data[0] != SYNC_BYTE or data[1] != SYNC_BYTE2:
        return None
    word = int.from_bytes(data[2:6], "little")
    return Descriptor(word & 0x3FFFFFFF, word >> 30, data[6])


DESCRIPTOR_SCAN = encode_descriptor(NODE_LEN, MODE_MULTIPLE, ANS_TYPE_MEASUREMENT)
DESCRIPTOR_EXPRESS = encode_descriptor(CAPSULE_LEN, MODE_MULTIPLE, ANS_TYPE_EXPRESS)
DESCRIPTOR_INFO = encode_descriptor(INFO_LEN, MODE_SINGLE, ANS_TYPE_INFO)
DESCRIPTOR_HEALTH = encode_descriptor(HEALTH_LEN, MODE_SINGLE, ANS_TYPE_HEALTH)
DESCRIPTOR_SAMPLERATE = encode_descriptor(SAMPLERATE_LEN, MODE_SINGLE, ANS_TYPE_SAMPLERATE)
DESCRIPTOR_FLAGS = encode_descriptor(FLAGS_LEN, MODE_SINGLE, ANS_TYPE_ACC_BOARD_FLAG)

#: the descriptor the device sends in answer to each request that has one
DESCRIPTOR_FOR_REQUEST: dict[int, bytes] = {
    CMD_SCAN: DESCRIPTOR_SCAN,
    CMD_FORCE_SCAN: DESCRIPTOR_SCAN,
    CMD_EXPRESS_SCAN: DESCRIPTOR_EXPRESS,
    CMD_GET_INFO: DESCRIPTOR_INFO,
    CMD_GET_HEALTH: DESCRIPTOR_HEALTH,
    CMD_GET_SAMPLERATE: DESCRIPTOR_SAMPLERATE,
    CMD_GET_ACC_BOARD_FLAG: DESCRIPTOR_FLAGS,
}

# (length, mode, type) of every descriptor the decoder understands → what follows it
_STANDARD, _EXPRESS = "standard", "express"
_KNOWN_DESCRIPTORS: dict[tuple[int, int, int], str] = {
    (NODE_LEN, MODE_MULTIPLE, ANS_TYPE_MEASUREMENT): _STANDARD,
    (CAPSULE_LEN, MODE_MULTIPLE, ANS_TYPE_EXPRESS): _EXPRESS,
    (INFO_LEN, MODE_SINGLE, ANS_TYPE_INFO): "info",
    (HEALTH_LEN, MODE_SINGLE, ANS_TYPE_HEALTH): "health",
    (SAMPLERATE_LEN, MODE_SINGLE, ANS_TYPE_SAMPLERATE): "samplerate",
    (FLAGS_LEN, MODE_SINGLE, ANS_TYPE_ACC_BOARD_FLAG): "flags",
}


def _u(name: str, value: object, bits: int) -> int:
    if isinstance(value, bool) or not isinstance(value, Integral) or not (
        0 <= int(value) < 2**bits
    ):
        raise ValueError(f"{name} must be an unsigned {bits}-bit int, got {value!r}")
    return int(value)


def encode_info(info: LidarInfo, with_descriptor: bool = True) -> bytes:
    """GET_INFO answer: model, firmware minor, firmware major, hardware, 16-byte serial."""
    serial = bytes.fromhex(info.serial_hex)
    if len(serial) != 16:
        raise ValueError(f"serial number must be 16 bytes of hex, got {info.serial_hex!r}")
    body = bytes((
        _u("model", info.model, 8),
        _u("firmware_minor", info.firmware_minor, 8),
        _u("firmware_major", info.firmware_major, 8),
        _u("hardware", info.hardware, 8),
    )) + serial
    return (DESCRIPTOR_INFO if with_descriptor else b"") + body


def parse_info(payload: bytes) -> LidarInfo:
    """The 20-byte GET_INFO payload as a record (serial printed in byte order, upper hex)."""
    return LidarInfo(
        model=payload[0],
        firmware_major=payload[2],
        firmware_minor=payload[1],
        hardware=payload[3],
        serial_hex=bytes(payload[4:20]).hex().upper(),
    )


def encode_health(health: LidarHealth, with_descriptor: bool = True) -> bytes:
    """GET_HEALTH answer: status u8, error code u16 little-endian."""
    body = bytes((_u("status", health.status, 8),)) + _u(
        "error_code", health.error_code, 16
    ).to_bytes(2, "little")
    return (DESCRIPTOR_HEALTH if with_descriptor else b"") + body


def parse_health(payload: bytes) -> LidarHealth:
    """The 3-byte GET_HEALTH payload (byte 1 is the error code's LOW byte)."""
    return LidarHealth(status=payload[0], error_code=payload[1] | (payload[2] << 8))


def encode_samplerate(rate: LidarSampleRate, with_descriptor: bool = True) -> bytes:
    """GET_SAMPLERATE answer: µs per sample, standard then express, u16 each."""
    body = _u("standard_us", rate.standard_us, 16).to_bytes(2, "little") + _u(
        "express_us", rate.express_us, 16
    ).to_bytes(2, "little")
    return (DESCRIPTOR_SAMPLERATE if with_descriptor else b"") + body


def parse_samplerate(payload: bytes) -> LidarSampleRate:
    return LidarSampleRate(
        standard_us=payload[0] | (payload[1] << 8), express_us=payload[2] | (payload[3] << 8)
    )


def encode_flags(flags: LidarFlags | int, with_descriptor: bool = True) -> bytes:
    """GET_ACC_BOARD_FLAG answer: u32 little-endian (bit 0 = motor PWM control)."""
    value = flags.flags if isinstance(flags, LidarFlags) else flags
    body = _u("flags", value, 32).to_bytes(4, "little")
    return (DESCRIPTOR_FLAGS if with_descriptor else b"") + body


def parse_flags(payload: bytes) -> LidarFlags:
    return LidarFlags(int.from_bytes(bytes(payload[:4]), "little"))


_ANSWER_PARSERS = {
    "info": parse_info,
    "health": parse_health,
    "samplerate": parse_samplerate,
    "flags": parse_flags,
}


# --------------------------------------------------------------------------------------------
# Standard nodes (device side)


def encode_standard_nodes(
    angles_deg: np.ndarray,
    ranges_mm: np.ndarray,
    quality: np.ndarray | int,
    first_is_new_scan: bool | np.ndarray = True,
) -> bytes:
    """Standard 5-byte nodes for samples in the given order.

    ``angles_deg`` any real angles (wrapped into [0, 360) and rounded to 1/64°), ``ranges_mm``
    0..16383.75 (0 = no return, rounded to 1/4 mm), ``quality`` 0..63 (scalar or per sample).
    ``first_is_new_scan`` sets S on the first node (a bool) or on every node where the given
    bool array is True. Raises ValueError for lengths that differ, non-finite values or values
    out of range.
    """
    a = np.asarray(angles_deg, dtype=np.float64).ravel()
    r = np.asarray(ranges_mm, dtype=np.float64).ravel()
    n = a.shape[0]
    if r.shape[0] != n:
        raise ValueError(f"{n} angles but {r.shape[0]} ranges")
    q = np.broadcast_to(np.asarray(quality), (n,))
    if not np.issubdtype(q.dtype, np.integer) or (n and (q.min() < 0 or q.max() > 63)):
        raise ValueError("quality must be integers 0..63")
    if not (np.isfinite(a).all() and np.isfinite(r).all()):
        raise ValueError("angles and ranges must be finite")
    if n and (r.min() < 0 or r.max() > MAX_RANGE_MM_STANDARD):
        raise ValueError(f"ranges must be 0..{MAX_RANGE_MM_STANDARD} mm")
    if isinstance(first_is_new_scan, bool | np.bool_):
        new = np.zeros(n, dtype=bool)
        if n:
            new[0] = bool(first_is_new_scan)
    else:
        new = np.asarray(first_is_new_scan, dtype=bool).ravel()
        if new.shape[0] != n:
            raise ValueError(f"{n} samples but {new.shape[0]} new-scan flags")
    q6 = np.rint(a * 64.0).astype(np.int64) % ANGLE_FULL_Q6
    q2 = np.rint(r * 4.0).astype(np.int64)
    out = np.empty((n, NODE_LEN), dtype=np.uint8)
    s = new.astype(np.int64)
    out[:, 0] = (q.astype(np.int64) << 2) | ((1 - s) << 1) | s
    raw = (q6 << 1) | 1
    out[:, 1] = raw & 0xFF
    out[:, 2] = raw >> 8
    out[:, 3] = q2 & 0xFF
    out[:, 4] = q2 >> 8
    return out.tobytes()


# --------------------------------------------------------------------------------------------
# Express capsules (device side)


class ExpressEncoder:
    """Device side: streams samples as legacy express capsules, keeping the sequence state.

    Push samples in the order the device measures them (angles increasing, wrapping at 360°,
    steps below 180°) with :meth:`encode`; it returns the capsules that became complete. A
    capsule is written once the first sample of the NEXT capsule is known, because its angle
    offsets are relative to the line from its start angle to the next capsule's (the decoder's
    rule): the capsule's start angle is its first sample's angle plus ``lead_deg``, and each
    sample's offset dθ = nominal − actual is rounded to 1/8° and clipped to 0..63/8°, so samples
    spaced unevenly by more than ``lead_deg`` lose accuracy. Ranges are rounded to whole mm
    (0..16383; 0 = no return). The first capsule after construction or :meth:`restart` carries
    the S flag.
    """

    def __init__(self, lead_deg: float = 3.0) -> None:
        if not 0.0 <= lead_deg <= 7.5:
            raise ValueError("lead_deg must be within 0..7.5 degrees")
        self.lead_deg = lead_deg
        self.restart()

    def restart(self) -> None:
        """Forget buffered samples; the next capsule starts a new scan (S flag)."""
        self._u = np.zeros(0, dtype=np.float64)  # unwrapped angles of buffered samples
        self._r = np.zeros(0, dtype=np.int64)
        self._last_a: float | None = None
        self._last_u = 0.0
        self._new_scan = True

    @property
    def buffered(self) -> int:
        """Samples waiting for their capsule to be completed."""
        return int(self._u.shape[0])

    def encode(self, angles_deg: np.ndarray, ranges_mm: np.ndarray) -> bytes:
        """Add samples; return the bytes of every capsule whose successor's start is known."""
        a = np.asarray(angles_deg, dtype=np.float64).ravel()
        r = np.asarray(ranges_mm, dtype=np.float64).ravel()
        if a.shape != r.shape:
            raise ValueError(f"{a.shape[0]} angles but {r.shape[0]} ranges")
        if not (np.isfinite(a).all() and np.isfinite(r).all()):
            raise ValueError("angles and ranges must be finite")
        if a.size and (r.min() < 0 or r.max() > MAX_RANGE_MM_EXPRESS + 0.5):
            raise ValueError(f"ranges must be 0..{MAX_RANGE_MM_EXPRESS} mm")
        if a.size:
            prev = a[0] if self._last_a is None else self._last_a
            steps = np.diff(a, prepend=prev)
            steps = (steps + 180.0) % 360.0 - 180.0
            u = self._last_u + np.cumsum(steps)
            if self._last_a is None:
                u += a[0] - u[0]
            self._last_a = float(a[-1])
            self._last_u = float(u[-1])
            if self._last_u > 1e6:  # keep the unwrapped angles small (hours of streaming)
                shift = 360.0 * np.floor(self._last_u / 360.0)
                self._last_u -= shift
                u = u - shift
                self._u = self._u - shift
            self._u = np.concatenate([self._u, u])
            self._r = np.concatenate([self._r, np.rint(r).astype(np.int64)])
        m = (self._u.shape[0] - 1) // SAMPLES_PER_CAPSULE
        if m <= 0:
            return b""
        k = m * SAMPLES_PER_CAPSULE
        data = self._capsules(self._u[:k], self._r[:k], self._u[k :: SAMPLES_PER_CAPSULE][:1])
        self._u = self._u[k:]
        self._r = self._r[k:]
        return data

    def flush(self) -> bytes:
        """Write the buffered whole capsules, guessing the next start from the mean spacing.

        Leftover samples that do not fill a capsule are dropped. The decoder still needs one
        more capsule after these to decode the last one.
        """
        m = self._u.shape[0] // SAMPLES_PER_CAPSULE
        if m <= 0:
            self._u = self._u[:0]
            self._r = self._r[:0]
            return b""
        k = m * SAMPLES_PER_CAPSULE
        u = self._u[:k]
        step = float(np.mean(np.diff(u))) if k > 1 else 0.0
        data = self._capsules(u, self._r[:k], np.array([u[-1] + step]))
        self._u = self._u[:0]
        self._r = self._r[:0]
        return data

    def _capsules(self, u: np.ndarray, r: np.ndarray, next_first: np.ndarray) -> bytes:
        m = u.shape[0] // SAMPLES_PER_CAPSULE
        u = u.reshape(m, SAMPLES_PER_CAPSULE)
        r = r.reshape(m, SAMPLES_PER_CAPSULE)
        firsts = np.concatenate([u[:, 0], next_first])
        w = np.rint((firsts + self.lead_deg) * 64.0).astype(np.int64)  # unwrapped start, q6
        delta = np.clip(np.diff(w), 0, ANGLE_FULL_Q6 - 1)
        k = np.arange(SAMPLES_PER_CAPSULE, dtype=np.float64)
        nominal = (w[:-1, None] + delta[:, None] * k / SAMPLES_PER_CAPSULE) / 64.0
        dth = np.clip(np.rint((nominal - u) * 8.0), 0, 63).astype(np.int64)
        d = (r << 2) | (dth >> 4)
        out = np.empty((m, CAPSULE_LEN), dtype=np.uint8)
        start = w[:-1] % ANGLE_FULL_Q6
        if self._new_scan:
            start[0] |= 0x8000
            self._new_scan = False
        out[:, 2] = start & 0xFF
        out[:, 3] = start >> 8
        cab = out[:, 4:].reshape(m, CABINS_PER_CAPSULE, 5)
        d1 = d[:, 0::2]
        d2 = d[:, 1::2]
        cab[:, :, 0] = d1 & 0xFF
        cab[:, :, 1] = d1 >> 8
        cab[:, :, 2] = d2 & 0xFF
        cab[:, :, 3] = d2 >> 8
        cab[:, :, 4] = (dth[:, 0::2] & 0xF) | ((dth[:, 1::2] & 0xF) << 4)
        out[:, 4:] = cab.reshape(m, CAPSULE_LEN - 4)
        chk = np.bitwise_xor.reduce(out[:, 2:], axis=1)
        out[:, 0] = 0xA0 | (chk & 0xF)
        out[:, 1] = 0x50 | (chk >> 4)
        return out.tobytes()


def encode_express_capsules(
    angles_deg: np.ndarray, ranges_mm: np.ndarray, first_is_new_scan: bool = True,
    lead_deg: float = 3.0,
) -> bytes:
    """One-shot: all whole capsules of these samples (see :class:`ExpressEncoder`)."""
    enc = ExpressEncoder(lead_deg)
    enc._new_scan = first_is_new_scan
    return enc.encode(angles_deg, ranges_mm) + enc.flush()


# --------------------------------------------------------------------------------------------
# Host-side decoder

#: what :meth:`RplidarDecoder.feed` returns
LidarEvent = Descriptor | LidarInfo | LidarHealth | LidarSampleRate | LidarFlags | Scan

_WAIT_DESCRIPTOR, _ANSWER = "descriptor", "answer"

# plausibility of consecutive standard nodes: forward step < 30°, backward step < 10°
_MAX_FWD_Q6 = 30 * 64
_MAX_BACK_Q6 = 10 * 64
# standard nodes kept undecoded at the end of each chunk until the next one confirms them
_HOLD_NODES = 2
# a standard node as numpy reads it straight from the received bytes (packed, little-endian)
_NODE_DTYPE = np.dtype([("b0", "u1"), ("angle", "<u2"), ("dist", "<u2")])
# an express capsule likewise: sync/checksum bytes, start angle word, 16 cabins
_CABIN_DTYPE = np.dtype([("d1", "<u2"), ("d2", "<u2"), ("off", "u1")])
_CAPSULE_DTYPE = np.dtype(
    [("s0", "u1"), ("s1", "u1"), ("start", "<u2"), ("cabins", _CABIN_DTYPE, (16,))]
)
_K32 = np.arange(32, dtype=np.float64) / 32.0  # sample k's share of the capsule's Δ
# after damage, the search for the alignment runs once this many bytes beyond the minimum have
# arrived, so that a byte-by-byte trickle of garbage costs one search per 64 bytes, not per byte
_SEARCH_SLACK = 64
# a revolution that travels this far without a start has lost its start (S flag or crossing)
_MAX_TRAVEL_DEG = 380.0
#: bytes_before_due() takes the next capsules' Δ this much larger than the newest one: a motor
#: speeding up within a revolution by less than this never delays a scan
_DUE_SPEED_MARGIN = 0.03


class RplidarDecoder:
    """Push-based decoder of everything the lidar sends; ``feed(data, t_s)`` returns events.

    States: waiting for a descriptor (bytes that are not one, e.g. the RESET banner, are skipped
    and counted), a single answer of the descriptor's length, or a stream of standard nodes or
    express capsules that lasts until :meth:`reset` — the link calls it whenever it sends a
    request (after STOP and a flush), because the stream itself cannot announce its end.

    Standard nodes: a batch is checked with numpy (S ≠ !S, C = 1, angle < 360°, angle step from
    the previous node plausible); at the first failing node the decoder drops one byte at a time
    until a run of ``run_nodes`` plausible nodes (at most one S among them, angles advancing)
    starts there, and locks on it once ``lock_nodes`` plausible nodes follow (it waits for them
    if the data is shorter), so a misaligned run that passes by chance is not taken.

    Express capsules: sync nibbles, checksum and start angle < 360° are checked per capsule. A
    capsule is decoded when its successor arrives (angle = ω + Δ·k/32 − dθk with the unsigned dθ
    subtracted, distance = d >> 2); until then it stays in the buffer. It is discarded instead
    when its successor is bad, carries the S flag, or starts far more than the usual Δ later
    (a whole capsule was lost: ``lost_capsules``). After a bad capsule the decoder searches, from
    just after the start of the capsule before it, for the next position where the checks hold
    for a capsule AND its successor.

    Revolutions begin at the S flag (standard) or where the interpolated angle crosses 360°
    (express); a revolution that travels beyond 380° without one is cut there (``missed_starts``).
    The first, partial revolution after a descriptor or an express S flag is dropped. A complete
    revolution becomes a :class:`Scan` stamped with the ``t_s`` of the chunk that completed it,
    sorted by angle, thinned evenly to at most ``max_samples``. It counts as an overrun when its
    largest angle gap exceeds max(``min_gap_deg``, ``gap_factor`` × 360°/samples) or it has
    fewer than ``short_ratio`` × the median sample count of recent revolutions.
    """

    def __init__(
        self,
        max_samples: int = MAX_SCAN_SAMPLES,
        run_nodes: int = 6,
        lock_nodes: int = 16,
        min_gap_deg: float = 3.0,
        gap_factor: float = 4.0,
        short_ratio: float = 0.8,
    ) -> None:
        if not 1 <= max_samples <= MAX_SCAN_SAMPLES:
            raise ValueError(f"max_samples must be 1..{MAX_SCAN_SAMPLES}")
        if not 2 <= run_nodes <= lock_nodes:
            raise ValueError("need 2 <= run_nodes <= lock_nodes")
        self.max_samples = max_samples
        self.run_nodes = run_nodes
        self.lock_nodes = lock_nodes
        self.min_gap_deg = min_gap_deg
        self.gap_factor = gap_factor
        self.short_ratio = short_ratio
        self._counts: deque[int] = deque(maxlen=10)
        # counters (never reset)
        self.samples = 0
        self.revolutions = 0
        self.overruns = 0
        self.gap_revolutions = 0
        self.short_revolutions = 0
        self.partial_revolutions = 0
        self.missed_starts = 0
        self.thinned_revolutions = 0
        self.oversize_dropped = 0
        self.resync_events = 0
        self.resync_bytes = 0
        self.bad_capsules = 0
        self.discarded_capsules = 0
        self.lost_capsules = 0
        self.garbage_bytes = 0
        self.unknown_descriptors = 0
        self.reset()

    # -- public ------------------------------------------------------------------------------

    def reset(self) -> None:
        """Wait for a new descriptor, forgetting buffered bytes and the revolution in progress."""
        self._state = _WAIT_DESCRIPTOR
        self._answer: tuple[str, int] | None = None
        self._buf = b""
        self._locked = False
        self._prev_q6 = -1
        self._searching = False  # express: looking for capsule alignment after damage
        self._delta_ref = 0.0  # express: usual Δ between capsule start angles, degrees×64
        self._last_delta = 0.0  # express: the newest decoded capsule's Δ, degrees×64
        self._last_nominal = -1.0
        self._clear_revolution(started=False)

    @property
    def mode(self) -> str:
        """``descriptor``, ``answer``, ``standard`` or ``express``: what is expected next."""
        return self._state

    def counters(self) -> dict[str, int]:
        """All counters as a dict (for logs and the state page)."""
        names = (
            "samples", "revolutions", "overruns", "gap_revolutions", "short_revolutions",
            "partial_revolutions", "missed_starts", "thinned_revolutions", "oversize_dropped",
            "resync_events", "resync_bytes", "bad_capsules", "discarded_capsules",
            "lost_capsules", "garbage_bytes", "unknown_descriptors",
        )
        return {k: int(getattr(self, k)) for k in names}

    def bytes_before_due(self) -> int:
        """How many more bytes the decoder can take before the revolution in progress could
        complete: a reader may wait for that many at once, instead of decoding every small
        chunk, without delaying a :class:`Scan`.

        Express capsules, in a steady stream: from the start angle of the capsule held back and
        the newest Δ (made :data:`_DUE_SPEED_MARGIN` larger, for the speed to vary), the
        capsule in which the angle crosses 360° (the held one, when its start angle is below
        the last decoded one); the revolution completes once its successor is in, so that many
        bytes, and usually not one read more, complete it. Otherwise (and
        for standard nodes): the shortest of the recent revolutions' sample counts minus the
        samples already in (held-back capsule or nodes included), less a twentieth of a
        revolution and one record (capsule or node); at least the rest of the record in
        progress, which nothing can be decoded without. 1 when it cannot tell (not in a
        stream, resynchronising).
        """
        if self._state == _EXPRESS and not self._searching:
            record, per_record = CAPSULE_LEN, SAMPLES_PER_CAPSULE
        elif self._state == _STANDARD and self._locked:
            record, per_record = NODE_LEN, 1
        else:
            return 1
        partial = len(self._buf) % record
        rest = record - partial
        if record == CAPSULE_LEN and self._rev_started and self._last_delta > 0 \
                and len(self._buf) >= CAPSULE_LEN:
            b = self._buf
            omega = (b[2] | (b[3] << 8)) & 0x7FFF  # the held capsule's start angle, deg×64
            if omega < self._last_nominal * 64.0:  # it starts the next revolution itself
                capsules = 1
            else:
                delta = self._last_delta * (1.0 + _DUE_SPEED_MARGIN)
                first_next = math.ceil((ANGLE_FULL_Q6 - omega) * SAMPLES_PER_CAPSULE / delta)
                capsules = first_next // SAMPLES_PER_CAPSULE + 1  # to the crossing's successor
            return max(rest, capsules * CAPSULE_LEN - partial)
        if not self._counts or not self._rev_started:
            return rest
        typical = min(self._counts)
        samples_in = self._rev_count + (len(self._buf) // record) * per_record
        left = typical - samples_in - 0.05 * typical - per_record
        return max(rest, int(left / per_record) * record - partial)

    def feed(self, data: bytes, t_s: float) -> list[LidarEvent]:
        """Consume received bytes; return the events they complete, in order."""
        buf = self._buf + bytes(data) if self._buf else bytes(data)
        self._buf = b""
        events: list[LidarEvent] = []
        pos = 0
        while True:
            if self._state == _WAIT_DESCRIPTOR:
                pos = self._descriptor(buf, pos, events)
                if self._state == _WAIT_DESCRIPTOR:
                    break
            elif self._state == _ANSWER:
                assert self._answer is not None
                kind, length = self._answer
                if len(buf) - pos < length:
                    break
                events.append(_ANSWER_PARSERS[kind](buf[pos : pos + length]))
                pos += length
                self._state = _WAIT_DESCRIPTOR
                self._answer = None
            elif self._state == _STANDARD:
                pos = self._standard(buf, pos, t_s, events)
                break
            else:
                pos = self._express(buf, pos, t_s, events)
                break
        self._buf = buf[pos:]
        return events

    # -- descriptors -------------------------------------------------------------------------

    def _descriptor(self, buf: bytes, pos: int, events: list[LidarEvent]) -> int:
        n = len(buf)
        while True:
            i = buf.find(b"\xa5\x5a", pos)
            if i < 0:
                keep = n - 1 if n > pos and buf[n - 1] == SYNC_BYTE else n
                self.garbage_bytes += keep - pos
                return keep
            if n - i < DESCRIPTOR_LEN:
                self.garbage_bytes += i - pos
                return i
            d = parse_descriptor(buf[i : i + DESCRIPTOR_LEN])
            assert d is not None
            kind = _KNOWN_DESCRIPTORS.get((d.length, d.mode, d.data_type))
            if kind is None:
                self.unknown_descriptors += 1
                self.garbage_bytes += i + 1 - pos
                pos = i + 1
                continue
            self.garbage_bytes += i - pos
            events.append(d)
            pos = i + DESCRIPTOR_LEN
            if kind in (_STANDARD, _EXPRESS):
                self._state = kind
                self._locked = False
                self._prev_q6 = -1
                self._searching = False
                self._delta_ref = 0.0
                self._last_delta = 0.0
                self._last_nominal = -1.0
                self._clear_revolution(started=False)
            else:
                self._state = _ANSWER
                self._answer = (kind, d.length)
            return pos

    # -- standard nodes ----------------------------------------------------------------------

    def _standard(self, buf: bytes, pos: int, t_s: float, events: list[LidarEvent]) -> int:
        b = np.frombuffer(buf, dtype=np.uint8)
        total = b.shape[0]
        hold = _HOLD_NODES
        while True:
            if not self._locked:
                found, pos = self._find_run(b, pos)
                if not found:
                    return pos
                self._locked = True
                self._prev_q6 = -1
            n = (total - pos) // NODE_LEN
            if n <= hold:
                return pos
            nodes = np.frombuffer(buf, dtype=_NODE_DTYPE, count=n, offset=pos)
            b0 = nodes["b0"]
            raw = nodes["angle"]
            q6 = (raw >> 1).astype(np.int32)
            ok = ((b0 ^ (b0 >> 1)) & raw & 1).astype(bool)  # S ≠ !S and C = 1
            ok &= q6 < ANGLE_FULL_Q6
            step = np.empty(n, dtype=np.int32)
            np.subtract(q6[1:], q6[:-1], out=step[1:])
            step[0] = 0 if self._prev_q6 < 0 else q6[0] - self._prev_q6
            step %= ANGLE_FULL_Q6
            ok &= (step < _MAX_FWD_Q6) | (step > ANGLE_FULL_Q6 - _MAX_BACK_Q6)
            if ok.all():
                # the last nodes are held back: if the next chunk shows they were misaligned
                # garbage that passed the checks by chance, they are still ours to drop
                self._take_nodes(nodes, q6, n - hold, t_s, events)
                return pos + (n - hold) * NODE_LEN
            bad = int(np.argmin(ok))
            self.resync_events += 1
            lo = max(0, bad - hold)
            verdict, q = self._back_search(b, pos, lo, bad)
            if verdict is None:  # a shifted alignment looks possible: wait for more bytes
                self._take_nodes(nodes, q6, lo, t_s, events)
                return pos + lo * NODE_LEN
            if verdict:  # a byte was lost or added in the nodes before the bad one
                k = (q - pos) // NODE_LEN
                self._take_nodes(nodes, q6, k, t_s, events)
                self.resync_bytes += q - (pos + k * NODE_LEN)
                pos = q
                self._prev_q6 = -1
                continue
            self._take_nodes(nodes, q6, bad, t_s, events)
            pos += bad * NODE_LEN
            self._locked = False

    def _take_nodes(
        self, nodes: np.ndarray, q6: np.ndarray, k: int, t_s: float, events: list[LidarEvent]
    ) -> None:
        """Decode the first k (already checked) nodes into samples."""
        if k <= 0:
            return
        b0 = nodes["b0"][:k]
        dist_q2 = nodes["dist"][:k]
        self._ingest(
            q6[:k] * (1.0 / 64.0),
            dist_q2 * 0.25,
            b0 >> 2,
            dist_q2 > 0,
            (b0 & 1).astype(bool),
            t_s,
            events,
        )
        self._prev_q6 = int(q6[k - 1])

    def _back_search(self, b: np.ndarray, pos: int, lo: int, bad: int) -> tuple[bool | None, int]:
        """Look for a confirmed alignment at the shifted offsets between node ``lo`` and the bad
        node (a lost byte there shifts every later node): (True, offset), (None, 0) to wait for
        more bytes, or (False, 0)."""
        for q in range(pos + lo * NODE_LEN + 1, pos + bad * NODE_LEN):
            if (q - pos) % NODE_LEN == 0:
                continue
            verdict = self._confirm(b, q)
            if verdict is None:
                return None, 0
            if verdict:
                return True, q
        return False, 0

    def _find_run(self, b: np.ndarray, pos: int) -> tuple[bool, int]:
        """First offset ≥ pos where ``run_nodes`` plausible nodes start; bytes before it are
        dropped (counted). Returns (found, new position); when not found, the position keeps
        the tail that could still begin a run."""
        run = self.run_nodes
        span = run * NODE_LEN
        total = b.shape[0]
        window = 4096
        start = pos
        while True:
            w = b[pos : min(total, pos + window + span)]
            if w.shape[0] < span + _SEARCH_SLACK:  # search once a few more bytes are in
                self.resync_bytes += pos - start
                return False, pos
            m = w.shape[0] - (NODE_LEN - 1)
            b0 = w[:m]
            b1 = w[1 : m + 1]
            q6 = (b1.astype(np.int32) | (w[2 : m + 2].astype(np.int32) << 8)) >> 1
            ok1 = ((b0 ^ (b0 >> 1)) & 1).astype(bool) & (b1 & 1).astype(bool)
            ok1 &= q6 < ANGLE_FULL_Q6
            s1 = (b0 & 1).astype(np.int32)
            signed = (q6[NODE_LEN:] - q6[:-NODE_LEN] + ANGLE_FULL_Q6 // 2) % ANGLE_FULL_Q6
            signed -= ANGLE_FULL_Q6 // 2  # step to the node 5 bytes later, in -180..180°
            cont = (signed < _MAX_FWD_Q6) & (signed > -_MAX_BACK_Q6)
            c = m - NODE_LEN * (run - 1)  # candidate offsets with a whole run inside w
            good = ok1[:c].copy()
            s_count = s1[:c].copy()
            advance = np.zeros(c, dtype=np.int32)
            for k in range(1, run):
                o = k * NODE_LEN
                good &= ok1[o : o + c]
                good &= cont[o - NODE_LEN : o - NODE_LEN + c]
                s_count += s1[o : o + c]
                advance += signed[o - NODE_LEN : o - NODE_LEN + c]
            good &= (s_count <= 1) & (advance > 0)
            for hit in np.flatnonzero(good):
                p = pos + int(hit)
                verdict = self._confirm(b, p)
                if verdict is None:  # plausible so far, too few bytes to be sure: wait
                    self.resync_bytes += p - start
                    return False, p
                if verdict:
                    self.resync_bytes += p - start
                    return True, p
            pos += c

    def _confirm(self, b: np.ndarray, p: int) -> bool | None:
        """Whether ``lock_nodes`` plausible nodes start at p (None: plausible up to the end of
        the data, which is too short to tell)."""
        k = min(self.lock_nodes, (b.shape[0] - p) // NODE_LEN)
        nodes = b[p : p + k * NODE_LEN].reshape(k, NODE_LEN)
        b0 = nodes[:, 0]
        q6 = (nodes[:, 1].astype(np.int32) | (nodes[:, 2].astype(np.int32) << 8)) >> 1
        ok = ((b0 ^ (b0 >> 1)) & 1).astype(bool) & (nodes[:, 1] & 1).astype(bool)
        ok &= q6 < ANGLE_FULL_Q6
        step = np.zeros(k, dtype=np.int32)
        step[1:] = (q6[1:] - q6[:-1]) % ANGLE_FULL_Q6
        ok &= (step < _MAX_FWD_Q6) | (step > ANGLE_FULL_Q6 - _MAX_BACK_Q6)
        ok &= np.cumsum(b0 & 1) <= 1
        run = k if ok.all() else int(np.argmin(ok))
        if run >= self.lock_nodes:
            return True
        return None if run == k else False

    # -- express capsules --------------------------------------------------------------------

    def _express(self, buf: bytes, pos: int, t_s: float, events: list[LidarEvent]) -> int:
        b = np.frombuffer(buf, dtype=np.uint8)
        total = b.shape[0]
        while True:
            if self._searching:
                p, confirmed = self._find_capsule(b, pos)
                self.resync_bytes += p - pos
                pos = p
                if not confirmed:
                    return pos
                self._searching = False
            n = (total - pos) // CAPSULE_LEN
            if n == 0:
                return pos
            # the capsule at pos is the first one not yet decoded: it waits (held back in the
            # buffer) for a valid successor, whose start angle its decoding needs
            caps = b[pos : pos + n * CAPSULE_LEN].reshape(n, CAPSULE_LEN)
            ok = _capsules_ok(caps)
            good = n if ok.all() else int(np.argmin(ok))
            if good >= 2:
                rec = np.frombuffer(buf, dtype=_CAPSULE_DTYPE, count=good, offset=pos)
                self._decode_capsules(rec, t_s, events)
            if good == n:
                return pos + (n - 1) * CAPSULE_LEN
            self.bad_capsules += 1
            self.resync_events += 1
            if good >= 1:
                self.discarded_capsules += 1  # valid, but its successor is not
            # search from just after the start of the last valid capsule: a byte lost at its
            # very end may have left it valid by chance (1 in 256) and hidden the next start
            pos += max(good - 1, 0) * CAPSULE_LEN + 1
            self.resync_bytes += 1
            self._searching = True

    def _find_capsule(self, b: np.ndarray, pos: int) -> tuple[int, bool]:
        """(offset, True): the first offset ≥ pos where a valid capsule and a valid successor
        start; (offset, False): nothing sure yet, keep the bytes from offset on and wait."""
        total = b.shape[0]
        if total - pos < 2 * CAPSULE_LEN + _SEARCH_SLACK:  # search once a few more bytes are in
            return pos, False
        last = total - CAPSULE_LEN  # last offset with a whole capsule
        if last >= pos:
            hi = b[pos : last + 2] >> 4
            cands = np.flatnonzero((hi[:-1] == 0xA) & (hi[1:] == 0x5)) + pos
            for p in cands:
                p = int(p)
                cap = b[p : p + CAPSULE_LEN].reshape(1, CAPSULE_LEN)
                if not _capsules_ok(cap)[0]:
                    continue
                if p + 2 * CAPSULE_LEN > total:
                    return p, False  # wait for its successor before trusting it
                nxt = b[p + CAPSULE_LEN : p + 2 * CAPSULE_LEN].reshape(1, CAPSULE_LEN)
                if _capsules_ok(nxt)[0]:
                    return p, True
        return max(pos, last + 1), False

    def _decode_capsules(self, caps: np.ndarray, t_s: float, events: list[LidarEvent]) -> None:
        """Decode capsules 0..m-2 of m consecutive valid capsules (a ``_CAPSULE_DTYPE`` array),
        each with its successor's start angle (the last one waits for its own successor)."""
        m = caps.shape[0]
        start = caps["start"].astype(np.int32)
        sflag = start >= 0x8000
        omega = start & 0x7FFF
        cab = caps["cabins"][:-1]
        d1 = cab["d1"]
        d2 = cab["d2"]
        off = cab["off"]
        d = np.empty((m - 1, CABINS_PER_CAPSULE, 2), dtype=np.uint16)
        d[:, :, 0] = d1
        d[:, :, 1] = d2
        d = d.reshape(m - 1, SAMPLES_PER_CAPSULE)  # cabin order: first, second sample
        dth = np.empty((m - 1, CABINS_PER_CAPSULE, 2), dtype=np.uint16)
        dth[:, :, 0] = off & 0xF
        dth[:, :, 1] = off >> 4
        dth = dth.reshape(m - 1, SAMPLES_PER_CAPSULE) | ((d & 3) << 4)  # degrees×8, unsigned
        delta = (omega[1:] - omega[:-1]) % ANGLE_FULL_Q6  # Δ, with 360° added when negative
        # a whole capsule lost (a tty overrun of a multiple of 84 bytes keeps the alignment)
        # shows as a Δ far above the usual one: the capsule before the hole is not decodable
        ref = self._delta_ref
        if ref <= 0 and delta.shape[0] >= 3:
            ref = float(np.median(delta))
        lost = delta > 1.5 * ref + 64 if ref > 0 else None
        nominal = omega[:-1, None] + delta[:, None] * _K32  # degrees×64
        nominal *= 1.0 / 64.0
        angles = nominal - dth * 0.125  # the SDK SUBTRACTS the unsigned offset
        angles %= 360.0
        nominal %= 360.0
        dmm = d >> 2
        any_lost = lost is not None and bool(lost.any())
        if any_lost:
            assert lost is not None
            self.lost_capsules += int(np.count_nonzero(lost))
            if not lost.all():
                self._delta_ref = float(delta[~lost].mean())
        else:
            self._delta_ref = float(delta.mean())
        self._last_delta = 0.0 if any_lost and lost[-1] else float(delta[-1])
        if not any_lost and not sflag[1:].any() and not sflag[0]:
            self._ingest_express(nominal, angles, dmm, t_s, events)
            return
        # a capsule followed by an S capsule (a new scan) is discarded; a decoded S capsule
        # begins the new scan
        decodable = ~sflag[1:]
        self.discarded_capsules += int(np.count_nonzero(sflag[1:]))
        if any_lost:
            decodable &= ~lost
        rows = np.flatnonzero(decodable)
        if rows.size == 0:
            return
        nominal, angles, dmm = nominal[rows], angles[rows], dmm[rows]
        restarts = np.flatnonzero(sflag[rows])
        bounds = [0, *restarts.tolist(), rows.size]
        for j in range(len(bounds) - 1):
            lo, hi = bounds[j], bounds[j + 1]
            if j > 0:
                self._express_restart()
            if hi > lo:
                self._ingest_express(nominal[lo:hi], angles[lo:hi], dmm[lo:hi], t_s, events)

    def _express_restart(self) -> None:
        self._delta_ref = 0.0
        self._last_delta = 0.0
        if self._rev_count:
            self.partial_revolutions += 1
        self._clear_revolution(started=False)
        self._last_nominal = -1.0

    def _ingest_express(
        self, nominal: np.ndarray, angles: np.ndarray, dmm: np.ndarray, t_s: float,
        events: list[LidarEvent],
    ) -> None:
        nom = nominal.ravel()
        starts = np.empty(nom.shape[0], dtype=bool)
        np.less(nom[1:], nom[:-1], out=starts[1:])  # the interpolated angle crossed 360°
        starts[0] = 0.0 <= nom[0] < self._last_nominal
        self._last_nominal = float(nom[-1])
        d = dmm.ravel()
        valid = d > 0
        quality = valid.astype(np.uint8) * np.uint8(EXPRESS_QUALITY)
        self._ingest(angles.ravel(), d.astype(np.float64), quality, valid, starts, t_s, events)

    # -- revolutions -------------------------------------------------------------------------

    def _clear_revolution(self, started: bool) -> None:
        self._rev_parts: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []
        self._rev_count = 0
        self._rev_started = started
        self._travel = 0.0
        self._last_angle: float | None = None

    def _ingest(
        self,
        angles: np.ndarray,
        ranges: np.ndarray,
        quality: np.ndarray,
        valid: np.ndarray,
        starts: np.ndarray,
        t_s: float,
        events: list[LidarEvent],
    ) -> None:
        """Append decoded samples; ``starts`` marks samples that begin a revolution."""
        n = angles.shape[0]
        if n == 0:
            return
        self.samples += n
        step = np.empty(n, dtype=np.float64)
        step[1:] = angles[1:] - angles[:-1]
        step[0] = 0.0 if self._last_angle is None else angles[0] - self._last_angle
        step += 180.0
        step %= 360.0
        step -= 180.0
        t = np.cumsum(step)  # angular travel since the first sample of this batch
        cut = np.flatnonzero(starts)
        t_max = float(t.max())
        # any sample's travel since its revolution start is at most this bound
        if max(t_max - min(float(t.min()), 0.0), t_max + self._travel) > _MAX_TRAVEL_DEG:
            starts = starts.copy()
            idx = np.arange(n)
            while True:
                last_start = np.maximum.accumulate(np.where(starts, idx, -1))
                base = np.where(last_start >= 0, t[np.maximum(last_start, 0)], -self._travel)
                over = np.flatnonzero(t - base > _MAX_TRAVEL_DEG)
                if over.size == 0:
                    break
                starts[over[0]] = True  # the revolution start was lost: cut here
                self.missed_starts += 1
            cut = np.flatnonzero(starts)
        self._travel = float(t[-1] - t[cut[-1]]) if cut.size else self._travel + float(t[-1])
        self._last_angle = float(angles[-1])
        prev = 0
        for c in cut:
            c = int(c)
            if c > prev:
                self._append(angles[prev:c], ranges[prev:c], quality[prev:c], valid[prev:c])
            self._finish_revolution(t_s, events)
            self._rev_started = True
            prev = c
        if prev < n:
            self._append(angles[prev:], ranges[prev:], quality[prev:], valid[prev:])

    def _append(self, a: np.ndarray, r: np.ndarray, q: np.ndarray, v: np.ndarray) -> None:
        self._rev_parts.append((a, r, q, v))
        self._rev_count += a.shape[0]
        if self._rev_count > 4 * self.max_samples:  # no revolution start for far too long
            self.oversize_dropped += 1
            self._rev_parts = []
            self._rev_count = 0
            self._rev_started = False

    def _finish_revolution(self, t_s: float, events: list[LidarEvent]) -> None:
        parts, count, started = self._rev_parts, self._rev_count, self._rev_started
        self._rev_parts = []
        self._rev_count = 0
        if count == 0:
            return
        if not started:
            self.partial_revolutions += 1
            return
        if len(parts) == 1:
            a, r, q, v = parts[0]
        else:
            a = np.concatenate([p[0] for p in parts])
            r = np.concatenate([p[1] for p in parts])
            q = np.concatenate([p[2] for p in parts])
            v = np.concatenate([p[3] for p in parts])
        order = np.argsort(a, kind="stable")
        if count > self.max_samples:
            order = order[np.linspace(0, count - 1, self.max_samples).round().astype(np.int64)]
            self.thinned_revolutions += 1
        a = a[order]
        overrun = False
        if a.shape[0] >= 2:
            gaps = np.diff(a)
            max_gap = max(float(gaps.max()), float(a[0] + 360.0 - a[-1]))
        else:
            max_gap = 360.0
        if max_gap > max(self.min_gap_deg, self.gap_factor * 360.0 / count):
            self.gap_revolutions += 1
            overrun = True
        if len(self._counts) >= 3 and count < self.short_ratio * _median(self._counts):
            self.short_revolutions += 1
            overrun = True
        self._counts.append(count)
        if overrun:
            self.overruns += 1
        self.revolutions += 1
        events.append(Scan(t_s, a, r[order], q[order], v[order]))


def _median(values) -> float:
    """The median of a few numbers (``np.median``'s value, without its array machinery)."""
    v = sorted(values)
    m = len(v) // 2
    return float(v[m]) if len(v) % 2 else (v[m - 1] + v[m]) / 2.0


def _capsules_ok(caps: np.ndarray) -> np.ndarray:
    """Per capsule: sync nibbles 0xA/0x5, checksum, start angle below 360°."""
    ok = ((caps[:, 0] >> 4) == 0xA) & ((caps[:, 1] >> 4) == 0x5)
    chk = (caps[:, 0] & 0xF) | ((caps[:, 1] & 0xF) << 4)
    ok &= np.bitwise_xor.reduce(caps[:, 2:], axis=1) == chk
    start = (caps[:, 2].astype(np.int32) | (caps[:, 3].astype(np.int32) << 8)) & 0x7FFF
    ok &= start < ANGLE_FULL_Q6
    return ok
