"""CARMEN laser logs (``FLASER``, ``ROBOTLASER1``; plain text or ``.gz``) as mikes records.

The format (one message a line, fields separated by blanks; ``/work/shared/data/carmen/README``):

* ``FLASER n r1 … rn x y theta odom_x odom_y odom_theta ipc_timestamp hostname logger_timestamp``:
  ``n`` ranges in metres, beams counter-clockwise from −90° of the robot's front. CARMEN does
  not store the beam spacing: it follows from ``n`` as CARMEN's own readers have it (180 or 181
  beams: 1°, 360 or 361: 0.5°, 400 or 401: 0.25°, otherwise 180° / (n − 1)). ``x y theta`` is
  the (in corrected logs: SLAM-corrected) pose of the laser, metres and radians
  counter-clockwise from +x.
* ``ROBOTLASER1 type start_angle fov angular_res max_range accuracy remission_mode n r1 … rn
  m e1 … em laser_x laser_y laser_theta robot_x robot_y robot_theta tv rv fwd_safety
  side_safety turn_axis timestamp hostname logger_timestamp``: the beams start at
  ``start_angle`` and step by ``angular_res``; ``laser_*`` is the pose of the laser.

Every other message (``ODOM``, ``PARAM``, ``NEFF``, ``SYNC``, ``RAWLASER…``), ``#`` comments and
blank lines are skipped, except ``PARAM robot_front_laser_max``: the range at and beyond which
a ``FLASER`` reading means "no return". A line that does not start with a message name is
garbage.

What a scan becomes (:class:`LogScan`): a :class:`~mikes.records.Scan` in mikes' conventions
(beam angles clockwise from the front in [0, 360), sorted; millimetres; 0 and ``valid`` False
for no return) and the laser's pose in the log's world frame as a :class:`~mikes.geometry.Pose`
(x, y in mm, heading clockwise from +y: ``heading = π/2 − theta``). Scans are of the laser, so
the pose is where the beams start (no mounting offset).

Real logs are messy and still read: a time stamp that goes backwards or stands still counts as one
typical scan period after the previous one, so ``t_s`` always increases
(:attr:`CarmenLog.repaired_stamps` counts them, :attr:`LogScan.log_t_s` keeps the raw stamp);
big turns and long gaps between scans are data, not errors. A line that cannot be read (too few
fields, a field that is not a number, a count that does not match, a gzip stream cut short) and
a log without a single laser message raise :class:`CarmenLogError`, one line naming the file
and the line.

``duration_s``: CARMEN does not record how long a sweep took. The default,
:data:`SICK_SWEEP_S`, is one mirror revolution of the SICK LMS 2xx that recorded these logs
(75 Hz); give the real figure for another scanner.
"""

from __future__ import annotations

import gzip
import math
import os
import re
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from mikes.errors import MikesError
from mikes.geometry import Pose, wrap_angle
from mikes.records import Scan

#: Sweep time of a SICK LMS 2xx scan: one turn of its mirror at 75 Hz (the scanner of the
#: Radish/CARMEN logs). Not the time between scans (0.2–1 s in these logs).
SICK_SWEEP_S = 1.0 / 75.0
#: Range (m) at and beyond which a FLASER reading is "no return" when the log has no
#: ``PARAM robot_front_laser_max`` (CARMEN's default maximum for the front laser).
DEFAULT_MAX_RANGE_M = 50.0
#: Forward steps between stamps longer than this (s) are pauses, not the scan period.
MAX_TYPICAL_STEP_S = 10.0
#: Scan period (s) assumed for repairs in a log without a single usable forward step.
FALLBACK_STEP_S = 1.0


class CarmenLogError(MikesError):
    """A log that cannot be used; the message is one line naming the file and the line."""


@dataclass(frozen=True, eq=False)
class LogScan:
    """One laser message: the scan, the laser's pose (log world frame) and where it came from."""

    scan: Scan
    pose: Pose
    log_t_s: float  # the message's own time stamp, as written
    line: int  # 1-based line number in the log
    kind: str  # "FLASER" or "ROBOTLASER1"


@dataclass(frozen=True, eq=False)
class CarmenLog:
    """A whole log: its laser scans in file order and what reading it had to repair."""

    path: str
    scans: list[LogScan]
    repaired_stamps: int = 0  # stamps that went backwards or stood still
    max_range_m: float = DEFAULT_MAX_RANGE_M
    counts: dict[str, int] = field(default_factory=dict)  # messages seen, by type

    @property
    def poses(self) -> np.ndarray:
        """``(N, 3)`` of ``[x_mm, y_mm, heading_rad]``, world frame, one row per scan."""
        return np.array([[s.pose.x_mm, s.pose.y_mm, s.pose.heading_rad] for s in self.scans])

    @property
    def travel_mm(self) -> float:
        """Path length of the reference poses."""
        p = self.poses
        return float(np.hypot(*np.diff(p[:, :2], axis=0).T).sum()) if len(p) > 1 else 0.0


def beam_step_rad(n: int) -> float:
    """Spacing of the ``n`` beams of a FLASER message (CARMEN stores none; see the module doc)."""
    if n in (180, 181):
        return math.pi / 180.0
    if n in (360, 361):
        return math.pi / 360.0
    if n in (400, 401):
        return math.pi / 720.0
    return math.pi / max(n - 1, 1)


def carmen_pose(x_m: float, y_m: float, theta_rad: float) -> Pose:
    """A CARMEN/ROS pose (metres, radians counter-clockwise from +x) as a mikes Pose."""
    return Pose(x_m * 1000.0, y_m * 1000.0, float(wrap_angle(math.pi / 2.0 - theta_rad)))


def scan_from_ranges(t_s: float, ranges_m: np.ndarray, start_rad: float, step_rad: float,
                     max_range_m: float, duration_s: float) -> Scan:
    """A :class:`Scan` from CARMEN beams (counter-clockwise from ``start_rad``, metres)."""
    r = np.asarray(ranges_m, dtype=np.float64)
    ccw = start_rad + step_rad * np.arange(len(r))
    angles = np.mod(-np.degrees(ccw), 360.0)
    angles[angles >= 360.0] = 0.0
    valid = np.isfinite(r) & (r > 0.0) & (r < max_range_m)
    order = np.argsort(angles, kind="stable")
    ranges_mm = np.where(valid, r * 1000.0, 0.0)
    return Scan(
        t_s=t_s,
        angles_deg=angles[order],
        ranges_mm=ranges_mm[order],
        quality=np.where(valid[order], 47, 0).astype(np.uint8),
        valid=valid[order],
        duration_s=duration_s,
    )


def _open_lines(path: Path) -> Iterator[str]:
    with path.open("rb") as raw:
        head = raw.read(2)
    opener = gzip.open if head == b"\x1f\x8b" else open
    with opener(path, "rt", encoding="latin-1", newline=None) as f:
        yield from f


def _floats(fields: list[str], where: str) -> np.ndarray:
    try:
        vals = np.array([float(v) for v in fields], dtype=np.float64)
    except ValueError:
        bad = next(v for v in fields if not _is_number(v))
        raise CarmenLogError(f"{where}: {bad!r} is not a number") from None
    return vals


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _count(text: str, where: str, what: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise CarmenLogError(f"{where}: {what} {text!r} is not a whole number") from None
    if n < 0:
        raise CarmenLogError(f"{where}: {what} {n} is negative")
    return n


def _need(fields: list[str], k: int, where: str, kind: str) -> None:
    if len(fields) < k:
        raise CarmenLogError(f"{where}: {kind} line cut short ({len(fields)} fields, "
                             f"expected {k})")


def _parse_flaser(fields: list[str], where: str):
    _need(fields, 2, where, "FLASER")
    n = _count(fields[1], where, "beam count")
    _need(fields, 2 + n + 9, where, "FLASER")
    vals = _floats(fields[2 : 2 + n + 7], where)
    ranges = vals[:n]
    x, y, th = vals[n : n + 3]
    t = vals[n + 6]
    return ranges, -math.pi / 2.0, beam_step_rad(n), None, (x, y, th), t


def _parse_robotlaser1(fields: list[str], where: str):
    _need(fields, 9, where, "ROBOTLASER1")
    head = _floats(fields[1:8], where)
    start, _fov, res, max_range = head[1], head[2], head[3], head[4]
    n = _count(fields[8], where, "beam count")
    _need(fields, 9 + n + 1, where, "ROBOTLASER1")
    ranges = _floats(fields[9 : 9 + n], where)
    m = _count(fields[9 + n], where, "remission count")
    rest = 10 + n + m
    _need(fields, rest + 14, where, "ROBOTLASER1")
    tail = _floats(fields[rest : rest + 12], where)
    lx, ly, lth = tail[0:3]
    t = tail[11]
    if not res > 0:
        raise CarmenLogError(f"{where}: angular resolution {res} is not positive")
    return ranges, float(start), float(res), float(max_range), (lx, ly, lth), float(t)


#: A message name: what every line that is not a comment starts with (FLASER, ODOM, PARAM…).
_MESSAGE_NAME = re.compile(r"^[A-Z][A-Z0-9_]*$")

_PARSERS = {"FLASER": _parse_flaser, "ROBOTLASER1": _parse_robotlaser1}


def read_log(path: str | os.PathLike[str], duration_s: float = SICK_SWEEP_S,
             max_range_m: float | None = None) -> CarmenLog:
    """Read a CARMEN log's laser messages (see the module docstring).

    ``max_range_m`` overrides the log's ``robot_front_laser_max`` (FLASER) and each
    ROBOTLASER1's own maximum. Raises :class:`CarmenLogError` on a bad line or no laser line.
    """
    p = Path(path)
    if not p.is_file():
        raise CarmenLogError(f"{p}: no such log file")
    if not duration_s >= 0:
        raise CarmenLogError(f"{p}: scan duration must be ≥ 0 s, got {duration_s}")
    front_max = DEFAULT_MAX_RANGE_M
    scans: list[LogScan] = []
    counts: dict[str, int] = {}
    raw: list[LogScan] = []
    lineno = 0
    try:
        for lineno, line in enumerate(_open_lines(p), start=1):  # noqa: B007 - used after
            fields = line.split()
            if not fields or fields[0].startswith("#"):
                continue
            kind = fields[0]
            if not _MESSAGE_NAME.match(kind):
                raise CarmenLogError(f"{p}: line {lineno}: not a CARMEN message "
                                     f"(starts with {kind[:20]!r})")
            counts[kind] = counts.get(kind, 0) + 1
            where = f"{p}: line {lineno}"
            if kind == "PARAM" and len(fields) >= 3 and fields[1] == "robot_front_laser_max":
                if _is_number(fields[2]) and float(fields[2]) > 0:
                    front_max = float(fields[2])
                continue
            parser = _PARSERS.get(kind)
            if parser is None:
                continue
            ranges, start, step, own_max, (x, y, th), t = parser(fields, where)
            if not all(math.isfinite(v) for v in (x, y, th, t)):
                raise CarmenLogError(f"{where}: {kind} pose or time stamp is not finite")
            limit = max_range_m or own_max or front_max
            scan = scan_from_ranges(float(t), ranges, start, step, limit, duration_s)
            raw.append(LogScan(scan, carmen_pose(x, y, th), float(t), lineno, kind))
    except (EOFError, zlib.error, gzip.BadGzipFile) as exc:
        raise CarmenLogError(f"{p}: line {lineno + 1}: compressed data cut short or "
                             f"damaged ({exc})") from None
    except OSError as exc:
        raise CarmenLogError(f"{p}: cannot read the log: {exc}") from None
    if not raw:
        raise CarmenLogError(f"{p}: no laser lines (FLASER or ROBOTLASER1) in {lineno} lines")
    scans, repaired = _monotonic(raw)
    return CarmenLog(str(p), scans, repaired, max_range_m or front_max, counts)


def _monotonic(raw: list[LogScan]) -> tuple[list[LogScan], int]:
    """The scans with increasing ``t_s``: every forward step of the log's stamps is kept, a step
    backwards or of zero becomes the log's typical scan period (the median of its forward steps
    under :data:`MAX_TYPICAL_STEP_S`, else :data:`FALLBACK_STEP_S`). Returns the scans and how
    many steps were repaired."""
    t = np.array([s.log_t_s for s in raw])
    steps = np.diff(t)
    ok = steps[(steps > 0) & (steps < MAX_TYPICAL_STEP_S)]
    typical = float(np.median(ok)) if ok.size else FALLBACK_STEP_S
    bad = ~(steps > 0)
    fixed = np.concatenate([[t[0]], t[0] + np.cumsum(np.where(bad, typical, steps))])
    out = [s if fixed[i] == s.scan.t_s
           else LogScan(replace(s.scan, t_s=float(fixed[i])), s.pose, s.log_t_s, s.line, s.kind)
           for i, s in enumerate(raw)]
    return out, int(bad.sum())
