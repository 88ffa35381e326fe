"""The simulated robot in its building: diff-drive physics under the firmware's commands.

What the Arduino base board does (base-protocol.md), as the firmware does it:

- ``@M`` open-loop powers −90..90: a wheel's speed follows power × max_wheel_speed_dps / 90
  (600 deg/s at power 90 by default, about 0.82 m/s on the 157 mm wheels) with a first-order
  motor lag; the left power is scaled by ``left_power_scale`` (1.09) first, so equal powers
  drive a right-hand arc.
- ``@V`` regulated wheel speeds (deg/s): a regulator whose setpoint follows the wish with a time
  constant of laziness × ``laziness_time_constant_s`` (``@L``, default 7); the regulation hides
  the motors' asymmetry.
- ``@A`` steers on the (noisy, disturbed) compass at the mean of the last ``@M`` powers;
  ``@X`` leaves it with the wheels as they are; ``@S`` ramps both wheels linearly to zero in
  ``stop_ramp_s`` (< 0.5 s); ``@D N`` cuts the motors once either counter advanced N ticks;
  ``@R`` zeroes the counters. Mode rules: @M cancels @V; @V cancels @M and @A; @A cancels @V;
  @S cancels all; an @M during @A only changes the speed used by @A.

What the world adds to that: per-wheel travel scale errors, travel noise and slip on turns (the
encoders count wheel rotation, not ground travel), 144-tick encoders with int32 counters,
velocities measured like the firmware (every 8 ticks, 0 after 250 ms without a tick), a compass
(true heading + map azimuth + noise + local disturbances), accelerometer, gyroscope and SHARP
infrared readings, and contact: the robot's circle (``RobotParams.radius_mm``) cannot move into a
wall, box or person — the motion is blocked, the wheels stall, and the contact is counted.

Pure and steppable: :meth:`World.step` advances simulated time; no clock, no threads; every
random draw comes from the generator given to the constructor.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any

import numpy as np

from mikes.geometry import Pose, wrap_angle
from mikes.params import RobotParams, SimParams
from mikes.records import (
    BaseStatus,
    CancelAzimuth,
    FollowAzimuth,
    Laziness,
    MotorPower,
    PauseStatus,
    ResetCounters,
    ResumeStatus,
    Scan,
    Stop,
    StopAfterTicks,
    Velocity,
)
from mikes.sim.lidar_model import LidarModel, LidarSamples, empty_samples
from mikes.sim.scenario import Scenario, circle_segments, random_disturbances

BOARD_PERIOD_S = 0.02  # the firmware's loop: one status line, one compass read, every 20 ms
VELOCITY_TICKS = 8  # the firmware measures a wheel's velocity every 8 ticks
VELOCITY_TIMEOUT_S = 0.25  # ... and reports 0 after 250 ms without a tick
KIND_WALL, KIND_BOX, KIND_PERSON = "wall", "box", "person"
PERSON_LOOK_MM = 3000.0  # a person reacts to the robot this far ahead
PERSON_PASS_GAP_MM = 150.0  # and passes it with this much room, stepping aside for it
PERSON_SIDESTEP_MM_S = 400.0  # at this lateral speed
PERSON_GIVE_WAY_S = 3.0  # standing in the robot's way this long (no room to pass): turns back
PERSON_YIELD_S = 20.0  # ... and for this long does not walk into the robot's way again
IR_PERIOD_S = 0.038  # a SHARP 2Y0A21 measures every 38 ms; the board reads the last value
_HISTORY_S = 0.5  # poses kept for the lidar's per-sample pose (motion skew)


def _int32(v: int) -> int:
    return ((v + 2**31) % 2**32) - 2**31


def _int16(v: float) -> int:
    return int(max(-32768, min(32767, round(v))))


def _segment_distances(px: float, py: float, segs: np.ndarray) -> np.ndarray:
    """Distances from a point to each segment row x1, y1, x2, y2."""
    ax, ay = segs[:, 0], segs[:, 1]
    dx, dy = segs[:, 2] - ax, segs[:, 3] - ay
    den = dx * dx + dy * dy
    t = np.clip(((px - ax) * dx + (py - ay) * dy) / np.where(den > 0, den, 1.0), 0.0, 1.0)
    return np.hypot(ax + t * dx - px, ay + t * dy - py)


def door_wall_mask(bmap: Any, names: list[str]) -> np.ndarray:
    """(K,) mask over ``bmap.walls_mm`` of the doorway segments of the named doors."""
    walls = np.asarray(bmap.walls_mm, dtype=np.float64).reshape(-1, 4)
    mask = np.zeros(len(walls), dtype=bool)
    for name in names:
        door = bmap.door(name)
        if getattr(door, "wall_index", None) is not None:
            mask[int(door.wall_index)] = True
            continue
        seg = np.asarray(door.segment_mm, dtype=np.float64)
        same = np.all(np.abs(walls - seg) < 1e-6, axis=1)
        same |= np.all(np.abs(walls - seg[[2, 3, 0, 1]]) < 1e-6, axis=1)
        mask |= same
    return mask


class World:
    """One robot in one building, advanced by :meth:`step`.

    ``bmap`` needs ``walls_mm`` (K, 4) (and ``glass_door_mask``, ``door(name)``,
    ``sample_free(n, rng)`` when the scenario names glass doors / leaves compass disturbances
    to chance). Time starts at 0; ``t_s`` is simulated seconds.
    """

    def __init__(self, bmap: Any, sim_params: SimParams, robot_params: RobotParams,
                 rng: np.random.Generator, pose: Pose, scenario: Scenario | None = None) -> None:
        self.p = sim_params
        self.robot = robot_params
        self.bmap = bmap
        self.scenario = scenario if scenario is not None else Scenario()
        setup_rng, self._rng_motion, self._rng_sensors, lidar_rng = rng.spawn(4)
        self.lidar = LidarModel(sim_params, robot_params, lidar_rng)

        walls = np.asarray(bmap.walls_mm, dtype=np.float64).reshape(-1, 4)
        glass = np.zeros(len(walls), dtype=bool)
        map_glass = getattr(bmap, "glass_door_mask", None)
        if map_glass is not None and len(map_glass) == len(walls):
            glass |= np.asarray(map_glass, dtype=bool)
        if self.scenario.glass_doors:
            glass |= door_wall_mask(bmap, self.scenario.glass_doors)
        box_segs = [b.segments() for b in self.scenario.boxes]
        boxes = np.vstack(box_segs) if box_segs else np.zeros((0, 4))
        self._lidar_solid = np.vstack([walls[~glass], boxes])  # people are added per instant
        people = self.scenario.people
        self._people_walked = [person.start_mm for person in people]
        self._people_aside = [0.0] * len(people)
        self._people_dir = [1.0] * len(people)  # -1: walking its round the other way
        self._people_held_s = [0.0] * len(people)  # standing in the robot's way
        self._people_yield_s = [0.0] * len(people)  # gave way: waits while the robot comes
        self._box_segs = boxes  # a sidestep keeps off them as off the walls
        self._people_xy = [person.position(0.0) for person in people]
        self._lidar_glass = walls[glass]
        self._contact_segs = np.vstack([walls, boxes])  # glass is glass: the robot hits it
        self._contact_kind = np.array([KIND_WALL] * len(walls) + [KIND_BOX] * len(boxes))
        self._near_centre = (math.inf, math.inf)
        self._near_idx = np.zeros(0, dtype=np.int64)
        self._near_solid = self._lidar_solid  # lidar/IR geometry near the robot (IR casts)
        self._near_solid_centre = (math.inf, math.inf)
        self._free_at = (math.inf, math.inf, 0.0)  # (x, y, static clearance there)
        self._ir: tuple[int, int, int] | None = None
        self._ir_t = -math.inf

        if self.scenario.compass_disturbances is not None:
            self.disturbances = list(self.scenario.compass_disturbances)
        elif sim_params.compass_disturbances > 0 and hasattr(bmap, "sample_free"):
            self.disturbances = random_disturbances(
                bmap, setup_rng, sim_params.compass_disturbances,
                sim_params.compass_disturbance_deg, sim_params.compass_disturbance_radius_mm)
        else:
            self.disturbances = []
        scale = setup_rng.normal(0.0, sim_params.wheel_scale_error_frac) + setup_rng.normal(
            0.0, sim_params.wheel_mismatch_frac, 2)
        #: true mm of ground travel per degree of wheel rotation, left and right
        self.wheel_mm_per_deg = (robot_params.wheel_perimeter_mm / 360.0) * (1.0 + scale)
        self.tick_deg = 360.0 / robot_params.ticks_per_revolution

        self.t_s = 0.0
        self._x, self._y, self._h = float(pose.x_mm), float(pose.y_mm), float(pose.heading_rad)
        self._history: deque[tuple[float, float, float, float]] = deque()
        self._history.append((0.0, self._x, self._y, self._h))
        # board state
        self.mode = "idle"  # idle, power, velocity, azimuth, stopping, braking
        self._last_m = (0, 0)  # the last @M powers (the speed @A uses)
        self._applied = (0.0, 0.0)  # powers driving the motors in power / azimuth mode
        self._wish = (0.0, 0.0)  # @V wish, deg/s
        self._setpoint = [0.0, 0.0]  # @V regulator setpoint, deg/s
        self._azimuth_deg = 0
        self.laziness = 7
        self._ramp_from = (0.0, 0.0)
        self._ramp_t = 0.0
        self._stop_after: int | None = None
        self._stop_ref = (0, 0)
        self.status_enabled = True
        self._next_board_s = 0.0
        self._compass_deg = 0
        # wheels
        self._wheel = [0.0, 0.0]  # actual rotation speed, deg/s
        self._rot = [0.0, 0.0]  # accumulated wheel rotation, deg
        self._raw = [0, 0]  # raw tick counts (never reset)
        self._tick_offset = [0, 0]
        self._meas_ticks = [0, 0]
        self._meas_t = [0.0, 0.0]
        self._last_tick_t = [0.0, 0.0]
        self._speed_meas = [0.0, 0.0]
        self._v_mm_s = 0.0
        self._accel_mm_s2 = 0.0
        self._omega_rad_s = 0.0  # clockwise positive
        # contact
        self.contacts = 0
        self.contact_events: list[tuple[float, str]] = []
        self.in_contact = False

    # ------------------------------------------------------------------ state

    @property
    def true_pose(self) -> Pose:
        """Where the robot really is."""
        return Pose(self._x, self._y, float(wrap_angle(self._h)))

    @property
    def ticks(self) -> tuple[int, int]:
        """The tick counters as the board reports them (signed 32-bit)."""
        return (_int32(self._raw[0] - self._tick_offset[0]),
                _int32(self._raw[1] - self._tick_offset[1]))

    @property
    def wheel_speeds_dps(self) -> tuple[float, float]:
        """True wheel rotation speeds (deg/s), left and right."""
        return self._wheel[0], self._wheel[1]

    def true_pose_at(self, t_s: float) -> Pose:
        """The true pose at a recent time (the last 0.5 s are kept; clamped to that span).

        A scan's samples are taken over the revolution before it arrives, so the truth to
        compare a scan-based estimate with is the pose at the scan's mid time, not "now".
        """
        hist = np.array(self._history)
        x, y, h = (float(np.interp(t_s, hist[:, 0], hist[:, k])) for k in (1, 2, 3))
        return Pose(x, y, float(wrap_angle(h)))

    def teleport(self, pose: Pose) -> None:
        """Move the robot (kidnapping); wheels and counters are untouched."""
        self._x, self._y, self._h = float(pose.x_mm), float(pose.y_mm), float(pose.heading_rad)
        self._history.clear()
        self._history.append((self.t_s, self._x, self._y, self._h))
        self.in_contact = False
        self._ir = None

    def people_xy(self, t_s: float | None = None) -> np.ndarray:
        """(P, 2) centres of the scenario's people now (they react to the robot, so only the
        present is known; ``t_s`` within the last step reads the same)."""
        if not self.scenario.people:
            return np.zeros((0, 2))
        return np.array(self._people_xy)

    def _walk_people(self, dt: float) -> None:
        """People walk their rounds; one who avoids the robot slows down while the robot is
        ahead in the way (to a quarter of the speed at 0.7 m, standing when about to touch it)
        and steps aside, away from it, to pass it with ``PERSON_PASS_GAP_MM`` of room as far as
        the walls and boxes let it, and back onto its walk after. Standing in the robot's way
        for ``PERSON_GIVE_WAY_S`` (no room to pass; the robot waits for it as it waits for the
        robot) it gives way: turns back, walks its round the other way, and for
        ``PERSON_YIELD_S`` stands (stepping aside if it can) rather than walk into the robot's
        way again."""
        for i, person in enumerate(self.scenario.people):
            way = self._people_dir[i]
            x, y, ux, uy = person.at(self._people_walked[i])
            ux, uy = way * ux, way * uy
            speed, target = person.speed_mm_s, 0.0
            held = False
            if person.avoids_robot:
                rx, ry = self._x - x, self._y - y
                ahead = rx * ux + ry * uy
                left = -rx * uy + ry * ux  # the robot's offset to the person's left
                gap = math.hypot(rx, ry) - person.radius_mm - self.robot.radius_mm
                bodies = person.radius_mm + self.robot.radius_mm
                side_gap = abs(left - self._people_aside[i]) - bodies
                if 0.0 < ahead < PERSON_LOOK_MM and side_gap < PERSON_PASS_GAP_MM:
                    # in the way: slower the closer, stands when it would touch, steps aside
                    speed *= min(1.0, max(0.25, (gap - 200.0) / 1500.0))
                    if self._people_yield_s[i] > 0.0:
                        speed = 0.0  # gave way: lets the robot come past first
                    elif gap < 250.0 and side_gap < 50.0:
                        speed, held = 0.0, True
                    target = -math.copysign(bodies + PERSON_PASS_GAP_MM,
                                            left if left != 0 else 1.0) + left
            self._people_held_s[i] = self._people_held_s[i] + dt if held else 0.0  # standing
            self._people_yield_s[i] = max(0.0, self._people_yield_s[i] - dt)
            if self._people_held_s[i] >= PERSON_GIVE_WAY_S:  # gives way: turns back
                self._people_dir[i] = way = -way
                self._people_yield_s[i] = PERSON_YIELD_S
                self._people_aside[i] = -self._people_aside[i]  # the same place, seen so
                self._people_held_s[i] = 0.0
                speed = 0.0
            self._people_walked[i] += way * speed * dt
            x, y, ux, uy = person.at(self._people_walked[i])
            ux, uy = way * ux, way * uy
            aside = self._people_aside[i]
            step = PERSON_SIDESTEP_MM_S * dt
            aside += max(-step, min(step, target - aside))
            # a sidestep stops where the walls leave the person no room
            px, py = x - uy * aside, y + ux * aside
            room = float(self.bmap.distance.lookup(px, py)) if hasattr(self.bmap, "distance") \
                else math.inf
            if len(self._box_segs):
                room = min(room, float(_segment_distances(px, py, self._box_segs).min()))
            if room < person.radius_mm + 50.0 and abs(aside) > abs(self._people_aside[i]):
                aside = self._people_aside[i]
                px, py = x - uy * aside, y + ux * aside
            self._people_aside[i] = aside
            self._people_xy[i] = (px, py)

    # ------------------------------------------------------------------ commands

    def apply(self, cmd: Any) -> None:
        """Obey one base-board command record as the firmware does."""
        if isinstance(cmd, MotorPower):
            self._last_m = (int(cmd.left), int(cmd.right))
            if self.mode != "azimuth":  # during @A a new @M only changes the speed
                self.mode = "power"
                self._applied = (float(cmd.left), float(cmd.right))
        elif isinstance(cmd, Velocity):
            lim = self.p.max_wheel_speed_dps
            self._wish = (max(-lim, min(lim, float(cmd.left_dps))),
                          max(-lim, min(lim, float(cmd.right_dps))))
            if self.mode != "velocity":
                self._setpoint = list(self._wheel)
            self.mode = "velocity"
        elif isinstance(cmd, FollowAzimuth):
            self._azimuth_deg = int(cmd.heading_deg) % 360
            if self.mode != "azimuth":
                self._applied = (float(self._last_m[0]), float(self._last_m[1]))
            self.mode = "azimuth"
        elif isinstance(cmd, CancelAzimuth):
            if self.mode == "azimuth":
                self.mode = "power"  # the wheels keep the last steering powers
        elif isinstance(cmd, Stop):
            self.mode = "stopping"
            self._ramp_from = (self._wheel[0], self._wheel[1])
            self._ramp_t = 0.0
        elif isinstance(cmd, ResetCounters):
            self._tick_offset = list(self._raw)
            self._stop_ref = (self._raw[0], self._raw[1])
        elif isinstance(cmd, PauseStatus):
            self.status_enabled = False
        elif isinstance(cmd, ResumeStatus):
            self.status_enabled = True
        elif isinstance(cmd, Laziness):
            self.laziness = max(0, int(cmd.value))
        elif isinstance(cmd, StopAfterTicks):
            self._stop_after = int(cmd.ticks) if cmd.ticks > 0 else None
            self._stop_ref = (self._raw[0], self._raw[1])
        else:
            raise TypeError(f"not a base-board command: {cmd!r}")

    # ------------------------------------------------------------------ physics

    def step(self, dt_s: float) -> None:
        """Advance simulated time by ``dt_s`` seconds (in physics steps ≤ physics_step_s)."""
        if dt_s <= 0.0:
            return
        n = max(1, math.ceil(dt_s / self.p.physics_step_s - 1e-9))
        h = dt_s / n
        for _ in range(n):
            self._step(h)

    def _power_dps(self, left: float, right: float) -> tuple[float, float]:
        k = self.p.max_wheel_speed_dps / 90.0
        lp = max(-90.0, min(90.0, left * self.p.left_power_scale))
        rp = max(-90.0, min(90.0, right))
        return lp * k, rp * k

    def _board_tick(self) -> None:
        """What the firmware does once a loop: read the compass, steer in @A."""
        self._compass_deg = self.compass_reading()
        if self.mode == "azimuth":
            err = (self._azimuth_deg - self._compass_deg + 180) % 360 - 180
            p = self.p
            corr = max(-p.azimuth_max_correction_power,
                       min(p.azimuth_max_correction_power, p.azimuth_gain_power_per_deg * err))
            base = 0.5 * (self._last_m[0] + self._last_m[1])
            self._applied = (max(-90.0, min(90.0, base + corr)),
                             max(-90.0, min(90.0, base - corr)))

    def _wheel_targets(self, dt: float) -> None:
        p = self.p
        old = self._wheel
        if self.mode == "stopping":
            self._ramp_t += dt
            f = max(0.0, 1.0 - self._ramp_t / p.stop_ramp_s) if p.stop_ramp_s > 0 else 0.0
            self._wheel = [self._ramp_from[0] * f, self._ramp_from[1] * f]
            if f == 0.0:
                self.mode = "idle"
            return
        if self.mode == "velocity":
            tau = self.laziness * p.laziness_time_constant_s
            a = 1.0 - math.exp(-dt / tau) if tau > 0 else 1.0
            for i in range(2):
                self._setpoint[i] += (self._wish[i] - self._setpoint[i]) * a
            target = self._setpoint
            tau_m = p.motor_time_constant_s
        elif self.mode in ("power", "azimuth"):
            target = self._power_dps(*self._applied)
            tau_m = p.motor_time_constant_s
        elif self.mode == "braking":
            target, tau_m = (0.0, 0.0), p.brake_time_constant_s
        else:
            target, tau_m = (0.0, 0.0), p.motor_time_constant_s
        a = 1.0 - math.exp(-dt / tau_m) if tau_m > 0 else 1.0
        self._wheel = [old[0] + (target[0] - old[0]) * a, old[1] + (target[1] - old[1]) * a]
        if self.mode == "braking" and abs(self._wheel[0]) + abs(self._wheel[1]) < 0.5:
            self._wheel = [0.0, 0.0]
            self.mode = "idle"

    def _static_clearance(self, x: float, y: float) -> tuple[float, str]:
        """Distance from a point to the nearest wall or box segment, and its kind."""
        cx, cy = self._near_centre
        if math.hypot(x - cx, y - cy) > 1000.0:  # refresh the nearby segments
            reach = 1000.0 + self.robot.radius_mm + 1500.0
            d = _segment_distances(x, y, self._contact_segs) if len(self._contact_segs) else (
                np.zeros(0))
            self._near_idx = np.nonzero(d < reach)[0]
            self._near_centre = (x, y)
        if not len(self._near_idx):
            return 1500.0 + self.robot.radius_mm, KIND_WALL  # nothing within reach
        d = _segment_distances(x, y, self._contact_segs[self._near_idx])
        i = int(np.argmin(d))
        return float(d[i]), str(self._contact_kind[self._near_idx[i]])

    def _clearance(self, x: float, y: float, t_s: float) -> tuple[float, str]:
        """Distance from the robot's centre to the nearest wall, box or person's edge."""
        fx, fy, fc = self._free_at
        bound = fc - math.hypot(x - fx, y - fy)  # the clearance here is at least this
        if bound >= self.robot.radius_mm + 20.0:
            best, kind = bound, KIND_WALL  # surely free: skip the exact distance
        else:
            best, kind = self._static_clearance(x, y)
            self._free_at = (x, y, best)
        for (px, py), person in zip(self._people_xy, self.scenario.people, strict=True):
            d = math.hypot(x - px, y - py) - person.radius_mm
            if d < best:
                best, kind = d, KIND_PERSON
        return best, kind

    def _step(self, dt: float) -> None:
        p = self.p
        t_new = self.t_s + dt
        if self.scenario.people:
            self._walk_people(dt)
        if self.t_s >= self._next_board_s - 1e-12:
            self._board_tick()
            self._next_board_s += BOARD_PERIOD_S
        old = self._wheel
        self._wheel_targets(dt)
        drot = [0.5 * (old[i] + self._wheel[i]) * dt for i in range(2)]

        travel = [drot[i] * self.wheel_mm_per_deg[i] for i in range(2)]
        moving = drot[0] != 0.0 or drot[1] != 0.0
        v_nominal = 0.5 * (travel[0] + travel[1]) / dt  # for the IMU: the noise is ground slip
        w_nominal = (travel[0] - travel[1]) / self.robot.wheel_base_mm / dt
        if moving:
            z = self._rng_motion.standard_normal(3)
            mean = 0.5 * (travel[0] + travel[1])
            diff = 0.5 * (travel[0] - travel[1])
            # noise σ ∝ √distance (per-metre figures), clipped so a step never reverses
            root_mean = math.sqrt(abs(mean) * 1000.0)
            lim = 0.9 * abs(mean)
            mean += max(-lim, min(lim, z[0] * p.wheel_travel_noise_frac * root_mean))
            lim_d = abs(diff) + lim
            slip = z[1] * p.turn_slip_noise_frac * math.sqrt(abs(diff) * 1000.0) + z[2] * (
                math.radians(p.heading_noise_deg) * 0.5 * self.robot.wheel_base_mm / 1000.0
                * root_mean)
            diff = diff * (1.0 - p.turn_slip_bias_frac) + max(-lim_d, min(lim_d, slip))
            dth = 2.0 * diff / self.robot.wheel_base_mm
            mid = self._h + 0.5 * dth
            nx, ny, nh = self._x + mean * math.sin(mid), self._y + mean * math.cos(mid), (
                self._h + dth)
        else:
            mean, dth, nx, ny, nh = 0.0, 0.0, self._x, self._y, self._h

        radius = self.robot.radius_mm
        blocked = False
        if moving and (nx != self._x or ny != self._y):
            after, kind = self._clearance(nx, ny, t_new)
            if after < radius and after < self._clearance(self._x, self._y, self.t_s)[0]:
                blocked = True
                if not self.in_contact:
                    self._contact(t_new, kind)
            elif after >= radius + 5.0:
                self.in_contact = False
        elif self.scenario.people or self.in_contact:
            now, kind = self._clearance(self._x, self._y, t_new)
            if now < radius and not self.in_contact:
                self._contact(t_new, kind)
            elif now >= radius + 5.0:
                self.in_contact = False

        if blocked:  # the robot stands against the obstacle: wheels stall
            self._wheel = [0.0, 0.0]
        rot_before = list(self._rot)
        if not blocked:
            self._x, self._y, self._h = nx, ny, nh
            for i in range(2):
                self._rot[i] += drot[i]
        v, w = (0.0, 0.0) if blocked else (v_nominal, w_nominal)
        self._accel_mm_s2 = (v - self._v_mm_s) / dt
        self._v_mm_s = v
        self._omega_rad_s = w
        self.t_s = t_new
        self._encoders(t_new, dt, rot_before)
        self._history.append((t_new, self._x, self._y, self._h))
        while self._history and self._history[0][0] < t_new - _HISTORY_S:
            self._history.popleft()

    def _contact(self, t_s: float, kind: str) -> None:
        self.in_contact = True
        self.contacts += 1
        self.contact_events.append((t_s, kind))

    def _encoders(self, t: float, dt: float, rot_before: list[float]) -> None:
        for i in range(2):
            raw = math.floor(self._rot[i] / self.tick_deg + 1e-9)
            if raw != self._raw[i]:
                # the firmware times ticks in an interrupt: find when the last edge was passed
                edge = (raw if raw > self._raw[i] else raw + 1) * self.tick_deg
                span = self._rot[i] - rot_before[i]
                f = (edge - rot_before[i]) / span if span != 0.0 else 1.0
                self._raw[i] = raw
                self._last_tick_t[i] = t - dt + dt * min(1.0, max(0.0, f))
            moved = raw - self._meas_ticks[i]
            if abs(moved) >= VELOCITY_TICKS:
                span_t = self._last_tick_t[i] - self._meas_t[i]
                self._speed_meas[i] = moved * self.tick_deg / span_t if span_t > 0 else 0.0
                self._meas_ticks[i] = raw
                self._meas_t[i] = self._last_tick_t[i]
            elif t - self._last_tick_t[i] > VELOCITY_TIMEOUT_S:
                self._speed_meas[i] = 0.0
                self._meas_ticks[i] = raw
                self._meas_t[i] = t
        if (self._stop_after is not None and self.mode not in ("idle", "braking")
                and max(abs(self._raw[0] - self._stop_ref[0]),
                        abs(self._raw[1] - self._stop_ref[1])) >= self._stop_after):
            self.mode = "braking"
            self._stop_after = None

    # ------------------------------------------------------------------ sensors

    def compass_reading(self) -> int:
        """One compass read: magnetic heading in whole degrees 0..359."""
        deg = math.degrees(self._h) + self.p.map_azimuth_deg
        for d in self.disturbances:
            deg += d.offset_at(self._x, self._y)
        deg += self._rng_sensors.normal(0.0, self.p.compass_noise_deg)
        return int(round(deg)) % 360

    def _solid_now(self, t_s: float) -> np.ndarray:
        if not self.scenario.people:
            return self._lidar_solid
        people = [circle_segments(x, y, person.radius_mm)
                  for (x, y), person in zip(self.people_xy(t_s), self.scenario.people,
                                            strict=True)]
        return np.vstack([self._lidar_solid, *people])

    def _ir_geometry(self) -> np.ndarray:
        """Segments within reach of the infrared sensors (walls, boxes, people now)."""
        cx, cy = self._near_solid_centre
        if math.hypot(self._x - cx, self._y - cy) > 800.0:
            segs = self._lidar_solid
            if len(segs):
                d = _segment_distances(self._x, self._y, segs)
                segs = segs[d < 800.0 + self.p.ir_mount_mm + 2000.0]
            self._near_solid = segs
            self._near_solid_centre = (self._x, self._y)
        if not self.scenario.people:
            return self._near_solid
        people = [circle_segments(x, y, person.radius_mm)
                  for (x, y), person in zip(self.people_xy(), self.scenario.people, strict=True)]
        return np.vstack([self._near_solid, *people])

    def status(self, t_s: float | None = None) -> BaseStatus:
        """The status line the board would send now (``t_s`` defaults to the world's time)."""
        t = self.t_s if t_s is None else t_s
        rng, p = self._rng_sensors, self.p
        pose = np.array([self._x, self._y, self._h])
        if self._ir is None or t - self._ir_t >= IR_PERIOD_S - 1e-9:
            self._ir = self.lidar.ir_raw(pose, self._ir_geometry())
            self._ir_t = t
        ir = self._ir
        cube = int(np.clip(round(p.cube_raw + rng.normal(0.0, p.ir_noise_adc)), 0, 1023))
        acc = rng.normal(0.0, p.accel_noise_mps2, 3)
        gyr = rng.normal(0.0, p.gyro_noise_dps, 3)
        ax = self._accel_mm_s2 / 1000.0 + acc[0]
        ay = self._v_mm_s * self._omega_rad_s / 1000.0 + acc[1]  # centripetal, to the right
        az = 9.81 + acc[2]
        gz = -math.degrees(self._omega_rad_s) + gyr[2]  # sensor z up: counter-clockwise > 0
        ticks = self.ticks
        return BaseStatus(
            t_s=t,
            board_us=(p.board_clock_start_us + int(round(t * 1e6))) % 2**32,
            ticks_left=ticks[0],
            ticks_right=ticks[1],
            speed_left_dps=_int16(self._speed_meas[0]),
            speed_right_dps=_int16(self._speed_meas[1]),
            ir_raw=ir,
            cube_raw=cube,
            compass_deg=self.compass_reading(),
            accel=(_int16(ax), _int16(ay), _int16(az)),
            gyro=(_int16(gyr[0]), _int16(gyr[1]), _int16(gz)),
        )

    def _poses_at(self, times: np.ndarray) -> np.ndarray:
        """(n, 3) poses at sample times, interpolated in the recent history (skew on)."""
        if not self.p.lidar_motion_skew or len(self._history) < 2:
            return np.tile([self._x, self._y, self._h], (len(times), 1))
        hist = np.array(self._history)
        return np.column_stack([np.interp(times, hist[:, 0], hist[:, k]) for k in (1, 2, 3)])

    def scan_samples(self, t0_s: float, t1_s: float) -> LidarSamples:
        """The lidar samples taken in (t0_s, t1_s] (call after stepping to t1_s), in send order."""
        g = self.lidar.sample_indices(t0_s, t1_s)
        if len(g) == 0:
            return empty_samples()
        poses = self._poses_at(g * self.lidar.sample_dt_s)
        return self.lidar.measure(g, poses, self._solid_now(t1_s), self._lidar_glass)

    def scan(self, t_s: float | None = None) -> Any:
        """The last complete revolution before ``t_s`` (default now) as a sorted Scan."""
        t = self.t_s if t_s is None else t_s
        k = max(0, math.floor(t * self.p.lidar_rate_hz + 1e-9) - 1)
        g = np.arange(k * self.lidar.n, (k + 1) * self.lidar.n, dtype=np.int64)
        poses = self._poses_at(g * self.lidar.sample_dt_s)
        s = self.lidar.measure(g, poses, self._solid_now(t), self._lidar_glass)
        order = np.argsort(s.angles_deg, kind="stable")
        ranges = s.ranges_mm[order]
        return Scan(t, s.angles_deg[order], ranges, s.quality[order], ranges > 0)
