"""Raw-byte recordings of the two serial links (``mikes record`` / ``mikes replay``).

A recording keeps every byte each link read and wrote, with the host's receive/send time, so a
session can be fed back through the codecs later (tests, debugging, tuning) exactly as it
arrived. The links tee their bytes into a :class:`Recorder`.

File format, version 1 (all integers little-endian)::

    header:
        8 bytes   magic  b"MIKESREC"
        u16       format version (1)
        u32       H, length of the JSON text that follows
        H bytes   UTF-8 JSON object: {"version": 1, "created_utc": "...",
                  "devices": {"base": {...}, "lidar": {...}}, ...free metadata}
    then records until the end of the file, each:
        f64       t_s, seconds since the recording started (host monotonic clock)
        u8        device: 0 = base board, 1 = lidar
        u8        direction: 0 = rx (device → host), 1 = tx (host → device),
                  2 = event (ASCII text from the link: "open DEVICE BAUD", "close REASON",
                  "baud N")
        u32       N, length of the payload
        N bytes   payload: the raw bytes exactly as read or written (or the event text)

A record is one ``read()`` or ``write()`` of the link (chunks, not lines or packets). A file cut
short (a killed recorder) is still readable: :func:`read_recording` stops at the last whole
record and reports ``truncated``. An ``open`` event means a fresh connection: replay starts a
fresh decoder there, as the link does.
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import struct
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

from mikes.errors import MikesError
from mikes.protocol.base import BaseDecoder, CommandParser
from mikes.protocol.rplidar import Descriptor, RequestParser, RplidarDecoder
from mikes.records import Scan

MAGIC = b"MIKESREC"
VERSION = 1
_HEAD = struct.Struct("<8sHI")
_REC = struct.Struct("<dBBI")

DEVICES = ("base", "lidar")
DIRECTIONS = ("rx", "tx", "event")
_MAX_RECORD = 1 << 24


class RecordingError(MikesError):
    """A recording file that cannot be read (names the file and the byte offset)."""


@dataclass(frozen=True)
class RecordEntry:
    """One record of a recording: a chunk of bytes of one device in one direction."""

    t_s: float
    device: str  # "base" | "lidar"
    direction: str  # "rx" | "tx" | "event"
    data: bytes


class Recorder:
    """Write a recording; thread-safe ``record()`` (both links call it from their threads).

    Parameters
    ----------
    path:
        Output file (written through, flushed every ``flush_s``; closed by :meth:`close`).
    meta:
        Extra header metadata (JSON-serialisable), e.g. device paths and firmware variant.
    t0_s:
        Monotonic time of the recording's start (default: now); record times are relative to it.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        meta: dict[str, Any] | None = None,
        t0_s: float | None = None,
        flush_s: float = 0.5,
    ) -> None:
        self.path = Path(path)
        self.t0_s = time.monotonic() if t0_s is None else t0_s
        self.flush_s = flush_s
        self._lock = threading.Lock()
        header = {
            "version": VERSION,
            "created_utc": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
            **(meta or {}),
        }
        text = json.dumps(header, sort_keys=True).encode()
        try:
            self._f: BinaryIO | None = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        except OSError as exc:
            raise RecordingError(f"{self.path}: cannot write recording: {exc.strerror}") from None
        self._f.write(_HEAD.pack(MAGIC, VERSION, len(text)) + text)
        self._last_flush = time.monotonic()
        self.records = 0
        self.bytes = 0

    def record(self, device: str, direction: str, data: bytes, t_s: float) -> None:
        """Append one chunk (``t_s`` is ``time.monotonic()`` of the read/write)."""
        dev = DEVICES.index(device)
        dirn = DIRECTIONS.index(direction)
        data = bytes(data)
        with self._lock:
            if self._f is None:
                return
            self._f.write(_REC.pack(t_s - self.t0_s, dev, dirn, len(data)) + data)
            self.records += 1
            self.bytes += len(data)
            now = time.monotonic()
            if now - self._last_flush >= self.flush_s:
                self._f.flush()
                self._last_flush = now

    def close(self) -> None:
        """Flush and close the file (further records are ignored)."""
        with self._lock:
            if self._f is not None:
                self._f.close()
                self._f = None

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@dataclass
class Recording:
    """A whole recording in memory."""

    header: dict[str, Any]
    records: list[RecordEntry] = field(default_factory=list)
    truncated: bool = False

    @property
    def duration_s(self) -> float:
        """Time from the first to the last record."""
        if not self.records:
            return 0.0
        return self.records[-1].t_s - self.records[0].t_s

    def select(self, device: str, direction: str = "rx") -> list[RecordEntry]:
        """The records of one device and direction, in order."""
        return [r for r in self.records if r.device == device and r.direction == direction]

    def stream(self, device: str, direction: str = "rx") -> bytes:
        """All bytes of one device and direction, concatenated."""
        return b"".join(r.data for r in self.select(device, direction))


def _read_header(f: BinaryIO, path: Path) -> dict[str, Any]:
    head = f.read(_HEAD.size)
    if len(head) < _HEAD.size or head[:8] != MAGIC:
        raise RecordingError(f"{path}: not a mikes recording (no MIKESREC header)")
    _, version, length = _HEAD.unpack(head)
    if version != VERSION:
        raise RecordingError(f"{path}: recording format version {version}, expected {VERSION}")
    text = f.read(length)
    try:
        header = json.loads(text.decode())
    except (UnicodeDecodeError, json.JSONDecodeError):
        raise RecordingError(f"{path}: header at byte {_HEAD.size} is not JSON") from None
    if not isinstance(header, dict):
        raise RecordingError(f"{path}: header at byte {_HEAD.size} is not a JSON object")
    return header


def iter_records(path: str | os.PathLike[str]) -> Iterator[RecordEntry]:
    """Yield the records of a recording lazily (a truncated tail is silently ignored)."""
    rec = read_recording(path)
    yield from rec.records


def read_recording(path: str | os.PathLike[str]) -> Recording:
    """Read a whole recording; raises :class:`RecordingError` naming file and byte offset."""
    path = Path(path)
    try:
        f = open(path, "rb")  # noqa: SIM115
    except OSError as exc:
        raise RecordingError(f"{path}: cannot read recording: {exc.strerror}") from None
    with f:
        header = _read_header(f, path)
        out = Recording(header)
        while True:
            offset = f.tell()
            head = f.read(_REC.size)
            if not head:
                break
            if len(head) < _REC.size:
                out.truncated = True
                break
            t_s, dev, dirn, length = _REC.unpack(head)
            if dev >= len(DEVICES) or dirn >= len(DIRECTIONS) or length > _MAX_RECORD:
                raise RecordingError(
                    f"{path}: bad record at byte {offset} (device {dev}, direction {dirn}, "
                    f"length {length})"
                )
            data = f.read(length)
            if len(data) < length:
                out.truncated = True
                break
            out.records.append(RecordEntry(t_s, DEVICES[dev], DIRECTIONS[dirn], data))
    return out


# --------------------------------------------------------------------------------------------
# Replay: a recording fed back through the codecs


@dataclass
class ReplaySummary:
    """What a recording holds once decoded (``mikes replay`` prints it)."""

    duration_s: float = 0.0
    truncated: bool = False
    bytes: dict[str, int] = field(default_factory=dict)  # "base rx" → byte count
    events: list[tuple[float, str, str]] = field(default_factory=list)  # (t, device, text)
    statuses: list[Any] = field(default_factory=list)  # BaseStatus, t_s = recording time
    commands: list[Any] = field(default_factory=list)  # (t, command record) sent to the base
    base_counters: dict[str, int] = field(default_factory=dict)
    scans: list[Any] = field(default_factory=list)  # Scan, t_s = recording time
    lidar_requests: list[tuple[float, str]] = field(default_factory=list)
    lidar_answers: list[Any] = field(default_factory=list)  # LidarInfo, LidarHealth, ...
    lidar_counters: dict[str, int] = field(default_factory=dict)

    @property
    def connects(self) -> dict[str, int]:
        """How many times each device was (re)opened."""
        out = {d: 0 for d in DEVICES}
        for _, device, text in self.events:
            if text.startswith("open "):
                out[device] += 1
        return out

    def lines(self) -> list[str]:
        """The human summary, one fact per line."""
        out = [f"span {self.duration_s:.2f} s" + (", file truncated" if self.truncated else "")]
        b = self.bytes
        c = self.base_counters
        out.append(
            f"base: {b.get('base rx', 0)} B received, {b.get('base tx', 0)} B sent; "
            f"{len(self.statuses)} status lines, {c.get('malformed', 0)} malformed, "
            f"{c.get('garbage_bytes', 0)} garbage bytes; {len(self.commands)} commands; "
            f"opened {self.connects['base']}x")
        if self.statuses:
            first, last = self.statuses[0], self.statuses[-1]
            out.append(
                f"base: ticks {first.ticks_left},{first.ticks_right} → "
                f"{last.ticks_left},{last.ticks_right}; compass {first.compass_deg}° → "
                f"{last.compass_deg}°")
        if self.scans:
            counts = [len(s) for s in self.scans]
            valid = sum(int(s.valid.sum()) for s in self.scans) / max(1, sum(counts))
            out.append(
                f"lidar: {b.get('lidar rx', 0)} B received, {b.get('lidar tx', 0)} B sent; "
                f"{len(self.scans)} scans of {min(counts)}..{max(counts)} samples "
                f"({valid:.0%} valid)")
        else:
            out.append(f"lidar: {b.get('lidar rx', 0)} B received, {b.get('lidar tx', 0)} B "
                       "sent; no complete scan")
        lc = self.lidar_counters
        if lc:
            keys = ("overruns", "resync_events", "bad_capsules", "garbage_bytes",
                    "partial_revolutions")
            out.append("lidar: " + ", ".join(f"{k} {lc.get(k, 0)}" for k in keys)
                       + f"; opened {self.connects['lidar']}x")
        if self.lidar_requests:
            out.append("lidar requests: " + " ".join(n for _, n in self.lidar_requests))
        for answer in self.lidar_answers:
            out.append(f"lidar answer: {answer}")
        for t, device, text in self.events:
            out.append(f"{t:8.3f} s {device}: {text}")
        return out


def replay(recording: Recording | str | os.PathLike[str],
           firmware: str | None = None) -> ReplaySummary:
    """Feed a recording's bytes through the codecs as the links would; summarise.

    The base board's bytes go through :class:`~mikes.protocol.base.BaseDecoder` (``firmware``,
    default the header's or ``current``), host commands through the device-side
    :class:`~mikes.protocol.base.CommandParser`; the lidar's through
    :class:`~mikes.protocol.rplidar.RplidarDecoder` (reset at each request, as the link does)
    and its requests through the device-side ``RequestParser``. An ``open`` event starts
    fresh decoders (a new connection).
    """
    rec = recording if isinstance(recording, Recording) else read_recording(recording)
    fw = firmware or rec.header.get("devices", {}).get("base", {}).get("firmware", "current")
    out = ReplaySummary(duration_s=rec.duration_s, truncated=rec.truncated)
    base_dec = BaseDecoder(fw)
    cmd_parser = CommandParser()
    lidar_dec = RplidarDecoder()
    req_parser = RequestParser()
    lidar_totals: dict[str, int] = {}
    names = {0x25: "STOP", 0x40: "RESET", 0x20: "SCAN", 0x21: "FORCE_SCAN",
             0x82: "EXPRESS_SCAN", 0x50: "GET_INFO", 0x52: "GET_HEALTH", 0x59: "GET_SAMPLERATE",
             0xFF: "GET_ACC_BOARD_FLAG", 0xF0: "SET_MOTOR_PWM"}

    def fold_lidar() -> None:
        for k, v in lidar_dec.counters().items():
            lidar_totals[k] = lidar_totals.get(k, 0) + v

    for r in rec.records:
        key = f"{r.device} {r.direction}"
        out.bytes[key] = out.bytes.get(key, 0) + len(r.data)
        if r.direction == "event":
            text = r.data.decode("ascii", "replace")
            out.events.append((r.t_s, r.device, text))
            if text.startswith("open "):
                if r.device == "base":
                    base_dec.reset()
                    cmd_parser = CommandParser()
                else:
                    fold_lidar()
                    lidar_dec = RplidarDecoder()
                    req_parser = RequestParser()
            continue
        if r.device == "base":
            if r.direction == "rx":
                out.statuses.extend(base_dec.feed(r.data, r.t_s))
            else:
                out.commands.extend((r.t_s, c) for c in cmd_parser.feed(r.data))
        elif r.direction == "tx":
            for req in req_parser.feed(r.data):
                out.lidar_requests.append((r.t_s, names.get(req.cmd, f"0x{req.cmd:02X}")))
            lidar_dec.reset()
        else:
            for ev in lidar_dec.feed(r.data, r.t_s):
                if isinstance(ev, Scan):
                    out.scans.append(ev)
                elif not isinstance(ev, Descriptor):
                    out.lidar_answers.append(ev)
    fold_lidar()
    out.base_counters = base_dec.counters()
    out.lidar_counters = lidar_totals
    return out
