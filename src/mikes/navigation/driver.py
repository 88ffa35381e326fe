"""Obstacle-avoiding driving, the thesis's "vodič" (steering, 5.1.11), with tuned coefficients.

From the desired heading (the follower's), the pose's heading and the newest lidar scan, one
base-board command per step:

- heading error ≤ ``arc_max_error_deg``: drive an arc — turn rate proportional to the error
  (capped, so it does not over-turn), speed falling with the error;
  larger: turn in place toward the desired heading until the error is below ``turn_exit_deg``;
- something close on one side: curve away from it (obstacle on the left → the right wheel
  slows, the robot bends right), in proportion to how close it is and to the speed;
- the arc is checked against the scan: the robot's circle is swept along the commanded arc and
  the free travel until it would touch a return is measured. Less than ``stop_distance_mm`` of
  free travel → no forward motion at all: stand and wait ``block_wait_s`` (a person walks
  on; one who walks into the robot, closer than ``reverse_gap_mm`` to its front, makes it back
  off at ``reverse_speed_mm_s``, at most ``reverse_max_mm``, the way it came), then turn in place
  toward the side with more room (the mean range of the front-left vs the front-right beams);
  less than ``slow_distance_mm`` → slower. So it never commands forward motion toward an
  obstacle inside the stop distance, whatever part of the body would meet it (the whole
  footprint is swept, the lidar's offset ahead of the axle is applied);
- speed lowered near the goal by the caller's ``speed_scale``;
- no scan, or an old one: stop.

Output: ``Velocity`` (``@V``, wheel degrees per second) by default, ``MotorPower`` (``@M``) when
``DriverParams.command`` is ``"power"``. Robot frame here: x forward, y to the right (mm, from
the axle centre); turn rate ω > 0 turns right (the heading grows clockwise), i.e. the left wheel
runs faster: v_left = v + ω·b/2, v_right = v − ω·b/2 (robot.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from mikes.geometry import Pose, wrap_angle
from mikes.params import DriverParams, RobotParams, SafetyParams
from mikes.records import MotorPower, Scan, Velocity


class DriveMode(StrEnum):
    """What the driver decided in its last step."""

    STOP = "stop"  # no heading wanted (idle, arrived) or no usable scan
    ARC = "arc"  # driving an arc toward the desired heading
    TURN = "turn"  # turning in place toward the desired heading
    BLOCKED = "blocked"  # obstacle within the stop distance: turning in place toward room
    WAIT = "wait"  # obstacle within the stop distance: standing, waiting for it to go
    REVERSE = "reverse"  # something walked into the robot's front: backing off


@dataclass(frozen=True)
class DriveDecision:
    """Diagnostics of one step: mode, chosen speed (mm/s) and turn rate (rad/s, + = right),
    free travel along the chosen arc and the side gaps (mm from the body's edge)."""

    mode: DriveMode
    speed_mm_s: float
    turn_rate_rad_s: float
    free_travel_mm: float
    left_gap_mm: float
    right_gap_mm: float
    heading_error_rad: float


class Driver:
    """The steering module: ``step(desired, pose, scan, …) -> Velocity | MotorPower``."""

    def __init__(self, params: DriverParams | None = None, robot: RobotParams | None = None,
                 safety: SafetyParams | None = None) -> None:
        self.p = params or DriverParams()
        self.robot = robot or RobotParams()
        self.safety = safety or SafetyParams()
        self._turning = False
        self._blocked_dir = 0.0
        self._blocked_since_s: float | None = None
        self._reversed_mm = 0.0
        self._last_t_s: float | None = None
        self.last: DriveDecision | None = None

    # -- outputs -------------------------------------------------------------------------------

    def stop(self) -> Velocity | MotorPower:
        """The zero command of the configured kind."""
        self._turning = False
        self._blocked_dir = 0.0
        self._blocked_since_s = None
        return self._command(0.0, 0.0)

    def turn_in_place(self, heading_rad: float, pose: Pose) -> Velocity | MotorPower:
        """Turn on the spot toward ``heading_rad`` (its turn rate, slowing over the last 10°);
        the stop command once within 2° (a round robot turns without sweeping anything)."""
        err = float(wrap_angle(heading_rad - pose.heading_rad))
        if abs(err) <= math.radians(2.0):
            return self.stop()
        w = self._turn_rate(err)
        self.last = DriveDecision(DriveMode.TURN, 0.0, w, 0.0, math.inf, math.inf, err)
        return self._command(0.0, w)

    def _turn_rate(self, err_rad: float) -> float:
        """The turn in place's rate toward a heading error: ``turn_rate_deg_s``, slowing over
        the last 10°."""
        w = math.copysign(math.radians(self.p.turn_rate_deg_s), err_rad)
        if abs(err_rad) < math.radians(10.0):
            w *= abs(err_rad) / math.radians(10.0)
        return w

    def _command(self, v_mm_s: float, w_rad_s: float) -> Velocity | MotorPower:
        half = 0.5 * self.robot.wheel_base_mm
        left = v_mm_s + w_rad_s * half
        right = v_mm_s - w_rad_s * half
        dps_per_mm = 360.0 / self.robot.wheel_perimeter_mm
        if self.p.command == "power":
            k = self.p.power_per_dps * dps_per_mm
            return MotorPower(_clamp_int(left * k, 90), _clamp_int(right * k, 90))
        return Velocity(_clamp_int(left * dps_per_mm, 999), _clamp_int(right * dps_per_mm, 999))

    # -- the scan in the robot frame ------------------------------------------------------------

    def scan_points(self, scan: Scan) -> np.ndarray:
        """Usable returns as (n, 2) points ``[forward, right]`` mm from the axle centre."""
        a = np.asarray(scan.angles_deg, dtype=np.float64)
        r = np.asarray(scan.ranges_mm, dtype=np.float64)
        ok = scan.usable(self.robot.lidar_rear_sector_deg, self.p.min_range_mm)
        rad = np.radians(a[ok])
        return np.column_stack([self.robot.lidar_offset_mm + r[ok] * np.cos(rad),
                                r[ok] * np.sin(rad)])

    def forward_clear(self, scan: Scan, distance_mm: float | None = None) -> bool:
        """Whether the robot can drive straight ahead ``distance_mm`` (default: the stop
        distance) without anything of ``scan`` coming within its clearance."""
        d = self.p.stop_distance_mm if distance_mm is None else distance_mm
        return self.free_travel(self.scan_points(scan), 1.0, 0.0, d) >= d

    def free_travel(self, pts: np.ndarray, v_sign: float, curvature_per_mm: float,
                    horizon_mm: float) -> float:
        """How far (mm, ≤ horizon) the robot's circle can travel along an arc before a point
        comes within ``radius + clearance_mm`` of its centre; points it is already that close
        to count only when the motion brings it closer still."""
        if len(pts) == 0 or horizon_mm <= 0:
            return horizon_mm
        reach = self.robot.radius_mm + self.p.clearance_mm
        step = 25.0
        s = np.arange(step, horizon_mm + step, step)
        k = curvature_per_mm
        if abs(k) < 1e-9:
            cx, cy = v_sign * s, np.zeros_like(s)
        else:
            th = v_sign * s * k
            cx = np.sin(th) / k
            cy = (1.0 - np.cos(th)) / k
        d0 = np.hypot(pts[:, 0], pts[:, 1])
        # Only points the arc can come within reach of are measured against every step: it
        # stays within s[-1] of the centre, and on its circle (centre 0, 1/k; a straight line
        # for k = 0), so a point farther than the reach from either is never hit (1 mm of
        # slack for the rounding).
        near = d0 < s[-1] + reach
        if abs(k) < 1e-9:
            near &= np.abs(pts[:, 1]) < reach + 1.0
        else:
            near &= np.abs(np.hypot(pts[:, 0], pts[:, 1] - 1.0 / k) - 1.0 / abs(k)) < reach + 1.0
        pts, d0 = pts[near], d0[near]
        d = np.hypot(pts[None, :, 0] - cx[:, None], pts[None, :, 1] - cy[:, None])
        hit = (d < reach) & (d < d0[None, :] - 1.0)
        rows = np.flatnonzero(hit.any(axis=1))
        if rows.size == 0:
            return horizon_mm
        return float(s[rows[0]] - step)

    # -- the step ------------------------------------------------------------------------------

    def step(self, desired_heading_rad: float | None, pose: Pose, scan: Scan | None,
             speed_scale: float = 1.0, t_s: float | None = None) -> Velocity | MotorPower:
        """One command toward ``desired_heading_rad`` (None → stop) avoiding what ``scan`` sees.

        ``speed_scale`` in [0, 1] (the follower's slow-down near the goal); ``t_s`` the current
        time, for the scan-age check (``SafetyParams.scan_max_age_ms``).
        """
        p = self.p
        if desired_heading_rad is None or scan is None or (
            t_s is not None and (t_s - scan.t_s) * 1000.0 > self.safety.scan_max_age_ms
        ):
            self.last = DriveDecision(DriveMode.STOP, 0.0, 0.0, 0.0, math.inf, math.inf, 0.0)
            return self.stop()
        pts = self.scan_points(scan)
        err = float(wrap_angle(desired_heading_rad - pose.heading_rad))
        left_gap, right_gap = self._side_gaps(pts)
        vmax = p.max_speed_mm_s * float(np.clip(speed_scale, 0.0, 1.0))
        arc_max = math.radians(p.arc_max_error_deg)
        if self._turning and abs(err) < math.radians(p.turn_exit_deg):
            self._turning = False
        if abs(err) > arc_max:
            self._turning = True
        if self._turning:
            w = self._turn_rate(err)
            self.last = DriveDecision(DriveMode.TURN, 0.0, w, 0.0, left_gap, right_gap, err)
            self._blocked_dir = 0.0
            return self._command(0.0, w)
        # Arc toward the heading; speed falls with the error.
        w_max = math.radians(p.max_arc_rate_deg_s)
        w = float(np.clip(p.heading_gain_per_s * err, -w_max, w_max))
        v = max(vmax * (1.0 - abs(err) / arc_max), min(p.creep_speed_mm_s, vmax))
        # Curve away from a close side: + turns right (away from the left).
        side = 0.0
        if left_gap < p.side_distance_mm:
            side += 1.0 - max(left_gap, 0.0) / p.side_distance_mm
        if right_gap < p.side_distance_mm:
            side -= 1.0 - max(right_gap, 0.0) / p.side_distance_mm
        w += v * side * p.side_gain_per_m / 1000.0
        w = float(np.clip(w, -w_max, w_max))
        horizon = p.slow_distance_mm
        free = self.free_travel(pts, 1.0, w / v if v > 0 else 0.0, horizon)
        dt = 0.0 if t_s is None or self._last_t_s is None else max(t_s - self._last_t_s, 0.0)
        self._last_t_s = t_s
        if self.last is not None and self.last.mode is DriveMode.REVERSE:
            self._reversed_mm += -self.last.speed_mm_s * min(dt, 0.5)
        if free < p.stop_distance_mm:
            # Blocked ahead: no forward motion. Back off from what walks into the front, wait
            # for it to go, then turn toward the side with more room (keep the side once
            # chosen, so it does not dither).
            now = t_s if t_s is not None else 0.0
            if self._blocked_since_s is None:
                self._blocked_since_s = now
            if (t_s is not None and self._front_gap(pts) < p.reverse_gap_mm
                    and self._reversed_mm < p.reverse_max_mm):
                self.last = DriveDecision(DriveMode.REVERSE, -p.reverse_speed_mm_s, 0.0, free,
                                          left_gap, right_gap, err)
                return self._command(-p.reverse_speed_mm_s, 0.0)
            if t_s is not None and now - self._blocked_since_s < p.block_wait_s:
                self.last = DriveDecision(DriveMode.WAIT, 0.0, 0.0, free, left_gap, right_gap,
                                          err)
                return self._command(0.0, 0.0)
            if self._blocked_dir == 0.0:
                self._blocked_dir = self._roomier_side(pts, err)
            wt = self._blocked_dir * math.radians(p.turn_rate_deg_s)
            self.last = DriveDecision(DriveMode.BLOCKED, 0.0, wt, free, left_gap, right_gap, err)
            return self._command(0.0, wt)
        self._blocked_dir = 0.0
        self._blocked_since_s = None
        self._reversed_mm = 0.0
        span = max(p.slow_distance_mm - p.stop_distance_mm, 1.0)
        frac = (free - p.stop_distance_mm) / span
        v_obst = p.creep_speed_mm_s + frac * (p.max_speed_mm_s - p.creep_speed_mm_s)
        if v > v_obst:
            w *= v_obst / v  # keep the arc's curvature, only slower
            v = v_obst
        self.last = DriveDecision(DriveMode.ARC, v, w, free, left_gap, right_gap, err)
        return self._command(v, w)

    def _side_gaps(self, pts: np.ndarray) -> tuple[float, float]:
        """Gap (mm) from the body's edge to the nearest return on the left and on the right,
        looking at the sides and the front quarters (bearing 20°..150° either way)."""
        if len(pts) == 0:
            return math.inf, math.inf
        bearing = np.degrees(np.arctan2(pts[:, 1], pts[:, 0]))
        gap = np.hypot(pts[:, 0], pts[:, 1]) - self.robot.radius_mm
        left = (bearing <= -20.0) & (bearing >= -150.0)
        right = (bearing >= 20.0) & (bearing <= 150.0)
        lg = float(gap[left].min()) if left.any() else math.inf
        rg = float(gap[right].min()) if right.any() else math.inf
        return lg, rg

    def _front_gap(self, pts: np.ndarray) -> float:
        """Gap (mm) from the body's edge to the nearest return ahead (bearing within ±60°)."""
        if len(pts) == 0:
            return math.inf
        bearing = np.degrees(np.arctan2(pts[:, 1], pts[:, 0]))
        front = np.abs(bearing) <= 60.0
        if not front.any():
            return math.inf
        return float((np.hypot(pts[front, 0], pts[front, 1]) - self.robot.radius_mm).min())

    def _roomier_side(self, pts: np.ndarray, err: float) -> float:
        """+1 (turn right) or −1 (left): the side whose front beams reach farther on average."""
        if len(pts) == 0:
            return 1.0 if err >= 0 else -1.0
        bearing = np.degrees(np.arctan2(pts[:, 1], pts[:, 0]))
        dist = np.hypot(pts[:, 0], pts[:, 1])
        right = (bearing > 0) & (bearing < 100)
        left = (bearing < 0) & (bearing > -100)
        mr = float(dist[right].mean()) if right.any() else self.p.slow_distance_mm * 4
        ml = float(dist[left].mean()) if left.any() else self.p.slow_distance_mm * 4
        if abs(mr - ml) < 50.0:
            return 1.0 if err >= 0 else -1.0
        return 1.0 if mr > ml else -1.0


def _clamp_int(x: float, lim: int) -> int:
    return int(max(-lim, min(lim, round(x))))
