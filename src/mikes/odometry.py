"""Wheel odometry: encoder ticks → pose, with the exact differential-drive kinematics.

Conventions (robot.md): positions in mm in the map frame, headings in radians clockwise from map
up, so a robot at heading ``h`` moving forward goes along ``(sin h, cos h)``. For wheel travels
``dL, dR`` (mm) over one step and wheel base ``b``:

- straight when ``dL == dR``: the pose moves ``dL`` along its heading;
- in place when ``dL == -dR``: only the heading changes;
- otherwise an arc about the instantaneous centre of curvature (ICC), which lies on the axle line
  at signed distance ``r = (b/2)·(dL+dR)/(dL−dR)`` to the right of the axle centre; the robot
  turns about it by ``dθ = (dL−dR)/b`` (clockwise positive: the left wheel travelling farther
  turns the robot right and increases the heading).

These are the forward kinematics of the thesis (section 1.4, Dudek & Jenkin) rewritten for the
clockwise-from-up heading. Everything here is pure: no clock, no I/O.

Counter discontinuities (the contract with the base link)
---------------------------------------------------------
The base board's counters are cumulative signed 32-bit integers. :class:`Odometry` integrates the
*difference* between consecutive status lines, so it must be told when the counters stop being
continuous:

- the first status after construction (or after :meth:`Odometry.reset_reference`) only sets the
  reference and moves nothing;
- when the link knows the counters jumped (it sent ``@R``, the board rebooted, the port was
  reopened), it passes ``discontinuity=True`` with the first status after the jump (or calls
  :meth:`Odometry.reset_reference` before it): that status becomes the new reference, the pose is
  kept, and the travel in that one status period is lost;
- a difference larger than ``max_jump_ticks`` in one step is treated the same way (logged, and
  counted in :attr:`Odometry.discontinuities`) — no wheel turns that fast, so it is a counter
  reset the link did not report;
- the 32-bit wrap of the counters is handled by differencing modulo 2³².
"""

from __future__ import annotations

import logging
import math
from collections import deque
from dataclasses import dataclass

from mikes.geometry import Pose, wrap_angle
from mikes.params import OdometryParams, RobotParams
from mikes.records import BaseStatus

log = logging.getLogger(__name__)

#: The tick steps that reproduce the thesis's printout (ch. 7.1.1): forward 30 ticks twice, a
#: right turn in place, forward, turn, forward, turn, forward.
THESIS_TICKS = "30,30 30,30 74,-74 30,30 75,-75 30,30 74,-74 30,30"

#: Below this |dL − dR| (mm) a step is integrated as straight (the arc formula divides by it).
STRAIGHT_EPS_MM = 1e-9


def mm_per_tick(robot: RobotParams) -> float:
    """Wheel travel of one encoder tick: wheel perimeter / ticks per revolution (493/144 mm)."""
    return robot.wheel_perimeter_mm / robot.ticks_per_revolution


def integrate_wheels(pose: Pose, d_left_mm: float, d_right_mm: float,
                     wheel_base_mm: float) -> Pose:
    """The pose after the wheels travelled ``d_left_mm`` and ``d_right_mm`` from ``pose``.

    Exact for a step with constant wheel-speed ratio (straight, in place, or one arc about the
    ICC). The heading of the result is wrapped into [-π, π).
    """
    x, y, h = pose.x_mm, pose.y_mm, pose.heading_rad
    diff = d_left_mm - d_right_mm
    if abs(diff) <= STRAIGHT_EPS_MM:  # straight: r = ∞, no rotation
        return Pose(x + d_left_mm * math.sin(h), y + d_left_mm * math.cos(h), wrap_angle(h))
    d_theta = diff / wheel_base_mm
    # Signed distance of the ICC to the right of the axle centre (0 for a turn in place).
    r = 0.5 * wheel_base_mm * (d_left_mm + d_right_mm) / diff
    # Right-hand unit vector of heading h is (cos h, −sin h).
    icc_x = x + r * math.cos(h)
    icc_y = y - r * math.sin(h)
    # Rotate the axle centre about the ICC clockwise by dθ.
    vx, vy = x - icc_x, y - icc_y
    c, s = math.cos(d_theta), math.sin(d_theta)
    return Pose(icc_x + vx * c + vy * s, icc_y - vx * s + vy * c, wrap_angle(h + d_theta))


def integrate_ticks(pose: Pose, ticks_left: int, ticks_right: int, robot: RobotParams) -> Pose:
    """:func:`integrate_wheels` for a step given in encoder ticks."""
    k = mm_per_tick(robot)
    return integrate_wheels(pose, ticks_left * k, ticks_right * k, robot.wheel_base_mm)


@dataclass(frozen=True)
class OdometryDelta:
    """A motion in the frame of the pose it starts from: what the MCL motion model consumes.

    ``forward_mm`` along the start heading, ``right_mm`` to its right, ``turn_rad`` the heading
    change (clockwise positive). Frame-free, so the odometry frame never has to agree with the
    map frame.
    """

    forward_mm: float = 0.0
    right_mm: float = 0.0
    turn_rad: float = 0.0

    @classmethod
    def between(cls, start: Pose, end: Pose) -> OdometryDelta:
        """The motion from ``start`` to ``end`` (two poses of one odometry frame)."""
        dx, dy = end.x_mm - start.x_mm, end.y_mm - start.y_mm
        s, c = math.sin(start.heading_rad), math.cos(start.heading_rad)
        return cls(dx * s + dy * c, dx * c - dy * s,
                   float(wrap_angle(end.heading_rad - start.heading_rad)))

    def apply(self, pose: Pose) -> Pose:
        """``pose`` moved by this delta (the inverse of :meth:`between`)."""
        s, c = math.sin(pose.heading_rad), math.cos(pose.heading_rad)
        return Pose(pose.x_mm + self.forward_mm * s + self.right_mm * c,
                    pose.y_mm + self.forward_mm * c - self.right_mm * s,
                    float(wrap_angle(pose.heading_rad + self.turn_rad)))

    def then(self, other: OdometryDelta) -> OdometryDelta:
        """This motion followed by ``other`` as one delta."""
        origin = Pose(0.0, 0.0, 0.0)
        return OdometryDelta.between(origin, other.apply(self.apply(origin)))

    @property
    def translation_mm(self) -> float:
        return math.hypot(self.forward_mm, self.right_mm)


def _diff32(now: int, before: int) -> int:
    """``now − before`` of two signed 32-bit counters, correct across the wrap."""
    d = (now - before) & 0xFFFFFFFF
    return d - 0x100000000 if d >= 0x80000000 else d


class Odometry:
    """Integrates the base board's tick counters into a pose in the odometry frame.

    Feed every :class:`~mikes.records.BaseStatus` in order to :meth:`update` (or tick pairs to
    :meth:`update_ticks`); read :attr:`pose`. The odometry frame starts at ``start`` (default
    0, 0, 0); the MCL consumes frame-free increments (:class:`OdometryDelta`), e.g.
    ``OdometryDelta.between(pose_at_last_scan, odometry.pose)``. See the module docstring for the
    discontinuity contract.
    """

    def __init__(self, robot: RobotParams, params: OdometryParams | None = None,
                 start: Pose | None = None) -> None:
        self.robot = robot
        self.params = params or OdometryParams()
        self.pose: Pose = start or Pose(0.0, 0.0, 0.0)
        self.distance_mm = 0.0  # total travel of the axle centre (absolute), for metrics
        self.discontinuities = 0
        self._ref: tuple[int, int] | None = None
        self.t_s: float | None = None
        #: (t_s, pose) of the last status lines (about 2 s at 50 Hz), for :meth:`pose_at`.
        self.history: deque[tuple[float, Pose]] = deque(maxlen=100)

    def reset_reference(self) -> None:
        """The counters will jump (``@R`` sent, reconnect): the next status is a new reference."""
        self._ref = None

    def set_pose(self, pose: Pose) -> None:
        """Put the odometry frame's current pose (e.g. the localizer's estimate)."""
        self.pose = pose

    def update(self, status: BaseStatus, discontinuity: bool = False) -> OdometryDelta:
        """Integrate one status line; returns the motion since the previous one."""
        self.t_s = status.t_s
        delta = self.update_ticks(status.ticks_left, status.ticks_right, discontinuity)
        self.history.append((status.t_s, self.pose))
        return delta

    def pose_at(self, t_s: float) -> Pose:
        """The odometry pose at time ``t_s`` (linear between the status lines around it; the
        oldest/newest kept pose outside them): what the localizer should get for a scan
        stamped ``t_s`` when status lines newer than the scan were integrated already."""
        if not self.history:
            return self.pose
        if t_s >= self.history[-1][0]:
            return self.history[-1][1]
        prev_t, prev = self.history[0]
        if t_s <= prev_t:
            return prev
        for t, pose in self.history:
            if t >= t_s:
                f = (t_s - prev_t) / (t - prev_t) if t > prev_t else 1.0
                dh = float(wrap_angle(pose.heading_rad - prev.heading_rad))
                return Pose(prev.x_mm + f * (pose.x_mm - prev.x_mm),
                            prev.y_mm + f * (pose.y_mm - prev.y_mm),
                            float(wrap_angle(prev.heading_rad + f * dh)))
            prev_t, prev = t, pose
        return self.history[-1][1]

    def update_ticks(self, ticks_left: int, ticks_right: int,
                     discontinuity: bool = False) -> OdometryDelta:
        """Integrate cumulative counter values (as the board reports them)."""
        if discontinuity or self._ref is None:
            if discontinuity:
                self.discontinuities += 1
            self._ref = (ticks_left, ticks_right)
            return OdometryDelta()
        dl = _diff32(ticks_left, self._ref[0])
        dr = _diff32(ticks_right, self._ref[1])
        self._ref = (ticks_left, ticks_right)
        if max(abs(dl), abs(dr)) > self.params.max_jump_ticks:
            self.discontinuities += 1
            log.warning("odometry: counters jumped by %d, %d ticks in one step; taken as a "
                        "counter reset (pose kept)", dl, dr)
            return OdometryDelta()
        return self.step(dl, dr)

    def step(self, d_ticks_left: int, d_ticks_right: int) -> OdometryDelta:
        """Integrate one step given as tick increments; returns its motion."""
        before = self.pose
        self.pose = integrate_ticks(before, d_ticks_left, d_ticks_right, self.robot)
        k = mm_per_tick(self.robot)
        self.distance_mm += abs(0.5 * (d_ticks_left + d_ticks_right) * k)
        return OdometryDelta.between(before, self.pose)


def parse_tick_steps(text: str) -> list[tuple[int, int]]:
    """``"L,R L,R …"`` → list of (left, right) tick increments; raises ValueError naming the bad
    item."""
    steps: list[tuple[int, int]] = []
    for item in text.replace(";", " ").split():
        parts = item.split(",")
        if len(parts) != 2:
            raise ValueError(f"tick step {item!r} is not L,R")
        try:
            steps.append((int(parts[0]), int(parts[1])))
        except ValueError:
            raise ValueError(f"tick step {item!r} is not two integers L,R") from None
    return steps


def format_pose_line(n: int, pose: Pose) -> str:
    """One line of the thesis's printout: ``N. pose x y heading: X Y H`` (mm, degrees)."""
    x = round(pose.x_mm, 2) + 0.0  # + 0.0 turns -0.0 into 0.0
    y = round(pose.y_mm, 2) + 0.0
    h = round(pose.heading_deg, 2) % 360.0 + 0.0
    return f"{n}. pose x y heading: {x:.2f} {y:.2f} {h:.2f}"


def odometry_printout(ticks: str, robot: RobotParams) -> list[str]:
    """The 6.1.1 printout for ``"L,R L,R …"``: one line per step from pose 0, 0, 0."""
    odo = Odometry(robot)
    lines = []
    for n, (left, right) in enumerate(parse_tick_steps(ticks)):
        odo.step(left, right)
        lines.append(format_pose_line(n, odo.pose))
    return lines
