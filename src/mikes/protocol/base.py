"""Codec of the Arduino base board's ASCII protocol (docs: base-protocol.md).

Host side: :class:`BaseDecoder` turns received bytes into :class:`~mikes.records.BaseStatus`
records (incremental, resynchronising on ``$``, bounded memory) and :func:`encode_command` turns
command records into the exact command shapes of the firmware, refusing anything else.

Device side (for the emulator): :func:`format_status` writes a status line byte for byte as the
firmware does, and :class:`CommandParser` reads host bytes the way the firmware does (blindly).
"""

from __future__ import annotations

import re
from numbers import Integral
from typing import Literal

from mikes.records import (
    BaseCommand,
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

Firmware = Literal["current", "2017", "2016"]

#: the status-line variants and their number of integer fields (base-protocol.md)
FIRMWARES: tuple[str, ...] = ("current", "2017", "2016")
FIELD_COUNTS: dict[str, int] = {"current": 16, "2017": 15, "2016": 16}

#: default bound of one status line in bytes, ``$`` and ``\n`` included; a real line is < 140
DEFAULT_MAX_LINE = 256

UINT32 = (0, 2**32 - 1)
INT32 = (-(2**31), 2**31 - 1)
INT16 = (-(2**15), 2**15 - 1)
HEADING = (0, 359)
#: the 2016 firmware's debug bitmask: printed as a C integer of unknown width, so any value that
#: fits 32 bits (signed or unsigned) is accepted
DEBUG = (-(2**31), 2**32 - 1)

# field ranges of the 15 common fields, in line order (after the timestamp, if any)
_COMMON_RANGES: tuple[tuple[int, int], ...] = (
    INT32, INT32,  # CA CB
    INT16, INT16,  # VA VB
    INT16, INT16, INT16, INT16,  # D1 D2 D3 CUBE
    HEADING,  # HEADING
    INT16, INT16, INT16,  # AX AY AZ
    INT16, INT16, INT16,  # GX GY GZ
)
_RANGES: dict[str, tuple[tuple[int, int], ...]] = {
    "current": (UINT32, *_COMMON_RANGES),
    "2017": _COMMON_RANGES,
    "2016": (*_COMMON_RANGES, DEBUG),
}

# a line body may hold only digits, minus signs, spaces and tabs (one optional \r before \n)
_BODY_RE = re.compile(rb"[-0-9 \t]*\r?")
_INT_RE = re.compile(rb"-?[0-9]{1,11}")
#: a whole valid line body of each variant: its number of such integers, separated by spaces or
#: tabs (what the checks below accept, in one match)
_LINE_RE = {
    fw: re.compile(rb"[ \t]*-?[0-9]{1,11}(?:[ \t]+-?[0-9]{1,11}){%d}[ \t]*\r?" % (n - 1))
    for fw, n in FIELD_COUNTS.items()
}


def _check_firmware(firmware: str) -> str:
    if firmware not in FIELD_COUNTS:
        raise ValueError(f"unknown base firmware {firmware!r}: expected one of {FIRMWARES}")
    return firmware


# --------------------------------------------------------------------------------------------
# Host side: status lines → records


class BaseDecoder:
    """Incremental decoder of status lines for one configured firmware variant.

    ``feed(data, t_s)`` accepts chunks of any size, split anywhere, and returns the status
    records of the lines completed by this chunk, all stamped with ``t_s`` (the host's receive
    time of the chunk). A line starts at ``$`` and ends at ``\\n``; a ``$`` inside a line abandons
    the partial line (resynchronisation). Bytes outside lines are skipped. A line is accepted only
    if it has exactly the variant's number of fields, each a plain decimal integer within its
    type's range; anything else is dropped and counted, never guessed. A line longer than
    ``max_line`` bytes is dropped without being stored, so memory stays bounded.

    With ``newest_only`` a chunk yields at most one record, the newest valid line; the older
    valid lines of the chunk are counted as ``skipped`` (the old driver drained to the last line
    when it fell behind).

    Counters (plain ints, never reset): ``lines`` decoded, ``malformed`` dropped lines (bad
    fields, wrong count, truncated by ``$``, overlong), ``skipped`` (newest_only),
    ``garbage_bytes`` outside any line. ``last_error`` says why the last line was dropped.
    """

    def __init__(
        self,
        firmware: Firmware | str = "current",
        max_line: int = DEFAULT_MAX_LINE,
        newest_only: bool = False,
    ) -> None:
        self.firmware = _check_firmware(firmware)
        if not isinstance(max_line, int) or max_line < 8:
            raise ValueError(f"max_line must be an int >= 8, got {max_line!r}")
        self.max_line = max_line
        self.newest_only = newest_only
        self._count = FIELD_COUNTS[self.firmware]
        self._ranges = _RANGES[self.firmware]
        self._pending = b""  # an unfinished line, starting with b"$" (or empty)
        self.lines = 0
        self.malformed = 0
        self.skipped = 0
        self.garbage_bytes = 0
        self.last_error = ""

    def reset(self) -> None:
        """Forget any partial line (e.g. after the port was reopened). Counters are kept."""
        self._pending = b""

    def counters(self) -> dict[str, int]:
        """The counters as a dict (for logs and the state page)."""
        return {
            "lines": self.lines,
            "malformed": self.malformed,
            "skipped": self.skipped,
            "garbage_bytes": self.garbage_bytes,
        }

    def feed(self, data: bytes, t_s: float) -> list[BaseStatus]:
        """Consume received bytes; return the status records of the lines they complete."""
        buf = self._pending + bytes(data) if self._pending else bytes(data)
        self._pending = b""
        out: list[BaseStatus] = []
        pos = 0
        n = len(buf)
        while pos < n:
            start = buf.find(b"$", pos)
            if start < 0:
                self.garbage_bytes += n - pos
                break
            self.garbage_bytes += start - pos
            nl = buf.find(b"\n", start + 1)
            end = nl if nl >= 0 else n
            dollar = buf.find(b"$", start + 1, end)
            if dollar >= 0:  # a new line began before this one ended
                self._drop("truncated line (a '$' before its end)")
                pos = dollar
                continue
            if nl < 0:
                if n - start > self.max_line:
                    self._drop(f"line longer than {self.max_line} bytes")
                else:
                    self._pending = buf[start:]
                break
            pos = nl + 1
            if nl + 1 - start > self.max_line:
                self._drop(f"line longer than {self.max_line} bytes")
                continue
            status = self._parse(buf[start + 1 : nl], t_s)
            if status is not None:
                out.append(status)
        if self.newest_only and len(out) > 1:
            self.skipped += len(out) - 1
            out = out[-1:]
        return out

    def _drop(self, why: str) -> None:
        self.malformed += 1
        self.last_error = why

    def _parse(self, body: bytes, t_s: float) -> BaseStatus | None:
        values = parse_status_fields(body, self.firmware)
        if isinstance(values, str):
            self._drop(values)
            return None
        self.lines += 1
        return _status_from_values(values, self.firmware, t_s)


def parse_status_fields(body: bytes, firmware: str) -> list[int] | str:
    """The integer fields of one line body (between ``$`` and ``\\n``), or why it is invalid.

    A well-formed line (the usual one) is checked by one pattern of the whole line and then only
    converted and range-checked; anything else goes through the field-by-field checks that name
    what is wrong."""
    if _LINE_RE[firmware].fullmatch(body) is not None:
        values = [int(tok) for tok in body.split()]
        for v, (lo, hi) in zip(values, _RANGES[firmware], strict=True):
            if not lo <= v <= hi:
                break
        else:
            return values
    if _BODY_RE.fullmatch(body) is None:
        return "unexpected characters"
    tokens = body.split()
    count = FIELD_COUNTS[firmware]
    if len(tokens) != count:
        return f"{len(tokens)} fields, the {firmware} firmware sends {count}"
    values: list[int] = []
    for i, (tok, (lo, hi)) in enumerate(zip(tokens, _RANGES[firmware], strict=True)):
        if _INT_RE.fullmatch(tok) is None:
            return f"field {i + 1} {tok[:16]!r} is not an integer"
        v = int(tok)
        if not lo <= v <= hi:
            return f"field {i + 1} = {v} outside {lo}..{hi}"
        values.append(v)
    return values


def _status_from_values(v: list[int], firmware: str, t_s: float) -> BaseStatus:
    if firmware == "current":
        board_us: int | None = v[0]
        c = v[1:]
    else:
        board_us = None
        c = v
    return BaseStatus(
        t_s=t_s,
        board_us=board_us,
        ticks_left=c[0],
        ticks_right=c[1],
        speed_left_dps=c[2],
        speed_right_dps=c[3],
        ir_raw=(c[4], c[5], c[6]),
        cube_raw=c[7],
        compass_deg=c[8],
        accel=(c[9], c[10], c[11]),
        gyro=(c[12], c[13], c[14]),
        debug=c[15] if firmware == "2016" else None,
    )


# --------------------------------------------------------------------------------------------
# Host side: command records → bytes

#: allowed ranges of command arguments (the number of digits of each shape)
MOTOR_POWER_RANGE = (-90, 90)
VELOCITY_RANGE_DPS = (-999, 999)
HEADING_RANGE_DEG = (0, 359)
#: laziness is 1/acceleration: 0 would be a division by zero on the board, so 1..99
LAZINESS_RANGE = (1, 99)
STOP_TICKS_RANGE = (0, 999)


def _int_arg(name: str, value: object, lo: int, hi: int) -> int:
    """``value`` as an int in lo..hi, or ValueError (bools and floats are refused)."""
    if isinstance(value, bool) or not isinstance(value, Integral):
        raise ValueError(f"{name} must be an integer, got {type(value).__name__} {value!r}")
    v = int(value)
    if not lo <= v <= hi:
        raise ValueError(f"{name} = {v} outside {lo}..{hi}")
    return v


def _signed(v: int, digits: int) -> str:
    return ("-" if v < 0 else " ") + f"{abs(v):0{digits}d}"


def encode_command(cmd: BaseCommand) -> bytes:
    """The exact bytes of one command (base-protocol.md), without a line terminator.

    Raises ValueError, before producing anything, for a value out of range, a non-integer value
    (``True`` is not an int here) or an object that is not a command record.
    """
    if isinstance(cmd, MotorPower):
        left = _int_arg("MotorPower.left", cmd.left, *MOTOR_POWER_RANGE)
        right = _int_arg("MotorPower.right", cmd.right, *MOTOR_POWER_RANGE)
        return ("@M" + _signed(left, 2) + _signed(right, 2)).encode("ascii")
    if isinstance(cmd, Velocity):
        left = _int_arg("Velocity.left_dps", cmd.left_dps, *VELOCITY_RANGE_DPS)
        right = _int_arg("Velocity.right_dps", cmd.right_dps, *VELOCITY_RANGE_DPS)
        return ("@V" + _signed(left, 3) + _signed(right, 3)).encode("ascii")
    if isinstance(cmd, FollowAzimuth):
        h = _int_arg("FollowAzimuth.heading_deg", cmd.heading_deg, *HEADING_RANGE_DEG)
        return f"@A{h:03d}".encode("ascii")
    if isinstance(cmd, Laziness):
        v = _int_arg("Laziness.value", cmd.value, *LAZINESS_RANGE)
        return f"@L {v:02d}".encode("ascii")
    if isinstance(cmd, StopAfterTicks):
        v = _int_arg("StopAfterTicks.ticks", cmd.ticks, *STOP_TICKS_RANGE)
        return f"@D{v:03d}".encode("ascii")
    simple = _SIMPLE_COMMANDS.get(type(cmd))
    if simple is not None:
        return simple
    raise ValueError(f"not a base board command: {type(cmd).__name__}")


_SIMPLE_COMMANDS: dict[type, bytes] = {
    CancelAzimuth: b"@X",
    Stop: b"@S",
    ResetCounters: b"@R",
    PauseStatus: b"@-",
    ResumeStatus: b"@+",
}


# --------------------------------------------------------------------------------------------
# Device side: records → status line


def format_status(status: BaseStatus, firmware: Firmware | str = "current") -> bytes:
    """One status line exactly as the firmware prints it (separators as in the document).

    ``$TS CA CB<TAB>VA VB<TAB>D1 D2 D3 CUBE<TAB>HEADING<TAB>AX AY AZ<TAB>GX GY GZ \\n``; the 2017
    variant drops ``TS ``; the 2016 variant drops it too and appends ``<TAB>DEBUG`` after GZ
    (the document gives no separator for it; any space or tab parses). Raises ValueError for a
    field outside its type's range (the emulator must wrap ``board_us`` to 32 bits itself) or a
    missing timestamp on the current firmware.
    """
    firmware = _check_firmware(firmware)
    s = status
    common = [
        s.ticks_left, s.ticks_right, s.speed_left_dps, s.speed_right_dps, *s.ir_raw, s.cube_raw,
        s.compass_deg, *s.accel, *s.gyro,
    ]
    if len(common) != 15:
        raise ValueError("BaseStatus ir_raw, accel and gyro must have three values each")
    if firmware == "current":
        if s.board_us is None:
            raise ValueError("the current firmware's status line needs board_us")
        values = [s.board_us, *common]
    elif firmware == "2016":
        values = [*common, 0 if s.debug is None else s.debug]
    else:
        values = common
    names = _FIELD_NAMES[firmware]
    for name, v, (lo, hi) in zip(names, values, _RANGES[firmware], strict=True):
        _int_arg(f"BaseStatus {name}", v, lo, hi)
    t = [str(int(v)) for v in values]
    if firmware == "current":
        head, c = t[0] + " ", t[1:]
    else:
        head, c = "", t
    line = (
        f"${head}{c[0]} {c[1]}\t{c[2]} {c[3]}\t{c[4]} {c[5]} {c[6]} {c[7]}\t{c[8]}\t"
        f"{c[9]} {c[10]} {c[11]}\t{c[12]} {c[13]} {c[14]}"
    )
    if firmware == "2016":
        line += f"\t{c[15]}"
    return (line + " \n").encode("ascii")


_COMMON_NAMES = (
    "ticks_left", "ticks_right", "speed_left_dps", "speed_right_dps", "ir_raw[0]", "ir_raw[1]",
    "ir_raw[2]", "cube_raw", "compass_deg", "accel[0]", "accel[1]", "accel[2]", "gyro[0]",
    "gyro[1]", "gyro[2]",
)
_FIELD_NAMES = {
    "current": ("board_us", *_COMMON_NAMES),
    "2017": _COMMON_NAMES,
    "2016": (*_COMMON_NAMES, "debug"),
}


# --------------------------------------------------------------------------------------------
# Device side: host bytes → command records, as the firmware reads them


# characters read after each command letter (base-protocol.md shapes)
_ARG_LENGTHS: dict[int, int] = {
    ord("M"): 6,  # sLLsRR
    ord("V"): 8,  # sLLLsRRR
    ord("A"): 3,  # XXX
    ord("L"): 3,  # space XX
    ord("D"): 3,  # XXX
    ord("X"): 0,
    ord("S"): 0,
    ord("R"): 0,
    ord("-"): 0,
    ord("+"): 0,
}
_DIGITS = frozenset(b"0123456789")


class CommandParser:
    """Device side: host bytes → command records, read the way the firmware reads them.

    ``@`` always resets the parser. After ``@`` comes one command letter; an unknown letter makes
    the parser ignore everything up to the next ``@`` (counted in ``unknown``). Bytes outside a
    command (e.g. a harmless ``\\n``) are ignored. The argument characters are then read BLINDLY,
    like the firmware: a sign slot is negative when it is ``-`` and positive otherwise, and each
    digit slot contributes ``ord(c) - ord('0')`` whatever ``c`` is. So a malformed command is not
    rejected: it yields a record with whatever value the firmware would compute (possibly far out
    of range, which the simulated board must then treat as the real one would), and is counted in
    ``malformed`` so the emulator can log it. A ``@`` before the argument is complete abandons the
    command (counted in ``abandoned``). Chunks may be split anywhere.
    """

    def __init__(self) -> None:
        self._letter: int | None = None  # command letter being read, None when idle
        self._args = bytearray()
        self._ignoring = False  # after an unknown letter, until the next '@'
        self._after_at = False  # '@' seen, letter not yet
        self.commands = 0
        self.malformed = 0
        self.abandoned = 0
        self.unknown = 0
        self.ignored_bytes = 0

    def feed(self, data: bytes) -> list[BaseCommand]:
        """Consume host bytes; return the commands they complete, in order."""
        out: list[BaseCommand] = []
        for byte in bytes(data):
            if byte == 0x40:  # '@'
                if self._letter is not None:
                    self.abandoned += 1
                self._letter = None
                self._args.clear()
                self._ignoring = False
                self._after_at = True
                continue
            if self._after_at:
                self._after_at = False
                length = _ARG_LENGTHS.get(byte)
                if length is None:
                    self.unknown += 1
                    self._ignoring = True
                    continue
                if length == 0:
                    out.append(self._build(byte, b""))
                    continue
                self._letter = byte
                continue
            if self._letter is not None:
                self._args.append(byte)
                if len(self._args) == _ARG_LENGTHS[self._letter]:
                    out.append(self._build(self._letter, bytes(self._args)))
                    self._letter = None
                    self._args.clear()
                continue
            self.ignored_bytes += 1
        return out

    def _build(self, letter: int, args: bytes) -> BaseCommand:
        self.commands += 1
        bad = False

        def sign(c: int) -> int:
            nonlocal bad
            if c not in (0x2D, 0x20):
                bad = True
            return -1 if c == 0x2D else 1

        def digits(chunk: bytes) -> int:
            nonlocal bad
            v = 0
            for c in chunk:
                if c not in _DIGITS:
                    bad = True
                v = v * 10 + (c - 0x30)
            return v

        cmd: BaseCommand
        if letter == ord("M"):
            cmd = MotorPower(sign(args[0]) * digits(args[1:3]), sign(args[3]) * digits(args[4:6]))
        elif letter == ord("V"):
            cmd = Velocity(sign(args[0]) * digits(args[1:4]), sign(args[4]) * digits(args[5:8]))
        elif letter == ord("A"):
            cmd = FollowAzimuth(digits(args))
        elif letter == ord("L"):
            if args[0] != 0x20:
                bad = True
            cmd = Laziness(digits(args[1:3]))
        elif letter == ord("D"):
            cmd = StopAfterTicks(digits(args))
        else:
            cmd = {
                ord("X"): CancelAzimuth,
                ord("S"): Stop,
                ord("R"): ResetCounters,
                ord("-"): PauseStatus,
                ord("+"): ResumeStatus,
            }[letter]()
        if bad:
            self.malformed += 1
        return cmd
