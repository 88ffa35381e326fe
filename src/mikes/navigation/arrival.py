"""Arrival checked, not assumed: does the scan put the robot at the door?

At a door the position along the corridor is what matters, and it is what a lidar in a long
straight corridor sees least. The check slides the believed pose along the door's wall (the
corridor's direction there) by up to ``FollowerParams.arrival_search_mm`` either way, scores the
scan at every shifted pose (and a few headings around the believed one) under the localizer's
likelihood field, and turns the best score per shift into a profile over the shift, tempered by
``mcl.likelihood_exponent`` as the filter tempers its updates. The place is confirmed when the
profile is sharp (standard deviation below ``arrival_sigma_mm``) and centred on the believed
pose (mean within ``arrival_offset_mm``): something within the lidar's range — the doorway seen
through glass or an open door, a corner, a junction, a jog in the wall, the end of the
corridor — fixes where along the corridor the robot is. Otherwise the scan cannot tell, or tells
that the robot is elsewhere, and the arrival is unconfirmed.

Pure: a map, a scan and a pose in, a :class:`ArrivalCheck` out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from mikes.geometry import Pose, in_sector
from mikes.mcl.calibration import OdometryCalibration
from mikes.mcl.sensor import LikelihoodFieldModel, refined_distance_field, select_beams
from mikes.odometry import OdometryDelta
from mikes.params import FollowerParams, MclParams, RobotParams
from mikes.records import Scan

SHIFT_STEP_MM = 50.0
CHECK_BEAMS = 720
HEADINGS_DEG = (-2.0, -1.0, 0.0, 1.0, 2.0)


@dataclass(frozen=True)
class ArrivalCheck:
    """What the scan says about the place along the corridor at a door.

    ``offset_mm``: where along the corridor (the door wall's direction ``along_rad``, map frame,
    counter-clockwise from +x) the scan puts the robot relative to the believed pose (profile
    mean); ``sigma_mm``: how sharply (profile standard deviation; about ``search/√3`` when the
    scan cannot tell); ``confirmed``: sharp and centred.
    """

    confirmed: bool
    offset_mm: float
    sigma_mm: float
    along_rad: float
    beams: int

    def describe(self) -> str:
        if self.confirmed:
            return (f"confirmed by the scan ({self.offset_mm:+.0f} mm ± {self.sigma_mm:.0f} mm "
                    f"along the corridor)")
        if self.sigma_mm <= 0 or not math.isfinite(self.sigma_mm):
            return "the scan has no usable returns"
        return (f"the scan puts the robot {self.offset_mm:+.0f} mm ± {self.sigma_mm:.0f} mm along "
                f"the corridor from where it believes it is")


def along_direction_rad(door) -> float:
    """Direction (map frame, rad counter-clockwise from +x) of the wall a door sits in."""
    nx, ny = float(door.normal[0]), float(door.normal[1])
    return math.atan2(-nx, ny)  # the normal turned by −90°


class ArrivalChecker:
    """Scores scans at shifted poses with the localizer's likelihood field (fine sigmas)."""

    def __init__(self, bmap, follower: FollowerParams, mcl: MclParams, robot: RobotParams,
                 field: tuple | None = None) -> None:
        self.p = follower
        # Every usable beam: a corner or the end of the corridor is hit by a handful of them.
        self.mcl = replace(mcl, beams=CHECK_BEAMS)
        self.robot = robot
        values, cell, origin = field if field is not None else refined_distance_field(bmap)
        # The plain field (no corridor mask): the check asks where the walls fit best.
        self.model = LikelihoodFieldModel(values, cell, mcl, origin)
        n = int(round(follower.arrival_search_mm / SHIFT_STEP_MM))
        self.shifts_mm = np.arange(-n, n + 1) * SHIFT_STEP_MM

    def check(self, pose: Pose, scan: Scan, along_rad: float) -> ArrivalCheck:
        beams = select_beams(scan, self.mcl, self.robot)
        if len(beams) == 0:
            return ArrivalCheck(False, 0.0, math.inf, along_rad, 0)
        ux, uy = math.cos(along_rad), math.sin(along_rad)
        s = self.shifts_mm
        heads = np.radians(HEADINGS_DEG)
        cand = np.empty((len(s) * len(heads), 3))
        cand[:, 0] = np.repeat(pose.x_mm + s * ux, len(heads))
        cand[:, 1] = np.repeat(pose.y_mm + s * uy, len(heads))
        cand[:, 2] = np.tile(pose.heading_rad + heads, len(s))
        ll = self.model.log_likelihood(cand, beams, coarse=False)
        best = ll.reshape(len(s), len(heads)).max(axis=1)
        w = np.exp(self.mcl.likelihood_exponent * (best - best.max()))
        w /= w.sum()
        mean = float(np.dot(w, s))
        sigma = float(math.sqrt(max(float(np.dot(w, (s - mean) ** 2)), 0.0)))
        ok = sigma <= self.p.arrival_sigma_mm and abs(mean) <= self.p.arrival_offset_mm
        return ArrivalCheck(bool(ok), mean, sigma, along_rad, len(beams))


@dataclass(frozen=True)
class TrackBound:
    """The place along the corridor carried by odometry from where the localizer pinned it.

    ``offset_mm``: the carried place minus the believed one, along ``along_rad`` (map frame);
    ``bound_mm``: a bound on the carried place's error (:class:`AlongTrack`); ``pin_sigma_mm``:
    the localizer's standard deviation along the corridor at the pin; ``driven_mm``: odometry
    travel since the pin; ``scale_sigma_mm`` / ``travel_sigma_mm`` / ``heading_sigma_mm``: the
    σ of the scale, random travel and heading terms in the bound. ``bound_mm`` is infinite
    before the first pin.
    """

    offset_mm: float
    bound_mm: float
    pin_sigma_mm: float
    driven_mm: float
    scale_sigma_mm: float = 0.0
    travel_sigma_mm: float = 0.0
    heading_sigma_mm: float = 0.0
    by_scan: bool = False  #: the pin was the arrival check's (a look), not the localizer's

    @property
    def pinned(self) -> bool:
        return math.isfinite(self.bound_mm)

    def describe(self) -> str:
        if not self.pinned:
            return "no place on the way pinned the position along the corridor"
        return (f"the track from a pin{' by the scan' if self.by_scan else ''} "
                f"{self.driven_mm / 1000.0:.1f} m back (±"
                f"{self.pin_sigma_mm:.0f} mm there) puts the robot {self.offset_mm:+.0f} mm "
                f"± {self.bound_mm:.0f} mm along the corridor from where it believes it is "
                f"(σ of the scale {self.scale_sigma_mm:.0f}, travel {self.travel_sigma_mm:.0f}, "
                f"heading {self.heading_sigma_mm:.0f} mm)")


class AlongTrack:
    """Carries the position along one direction (the goal door's corridor) from a pin by odometry.

    A *pin* is a localized estimate sharp along the direction (a junction, a corner or the end
    of a corridor in the lidar's range): its position there, with its standard deviation. From
    there each odometry increment, turned into the map frame by the believed heading (the walls
    keep that one sure), moves the carried position. The bound is two σ of the odometry's
    travel scale (σ = half of ``FollowerParams.arrival_odometry_scale_frac``, or the
    calibration's own σ, × distance: one constant factor over the stretch, so linear) plus two
    σ of the random parts: the pin's, the odometry's random travel error
    (``arrival_odometry_noise_frac`` × √distance, as the simulator draws it for the axle
    centre) and the heading's uncertainty (the estimate's heading spread, correlated over the
    stretch: summed linearly) times the travel across the direction. The scale's two σ are
    added, not taken in quadrature with the rest: in quadrature (tried) the bound held in only
    28 of 33 held-out 6.2.3 runs (the pins' and the early calibration's σ are not all true),
    added in 32 of 33. A later estimate whose own two σ are tighter than the carried bound pins
    again. 6.2.3 records the bound and the true error per run (``track_bound_exceeded``).

    Pure: odometry poses (any frame), believed poses and estimates in, :class:`TrackBound` out.
    """

    def __init__(self, params: FollowerParams) -> None:
        self.p = params
        self.reset(0.0)

    def reset(self, along_rad: float) -> None:
        """Forget the pin; track along ``along_rad`` (map frame, counter-clockwise from +x)."""
        self.along_rad = along_rad
        self._u = (math.cos(along_rad), math.sin(along_rad))
        self._last_odom: Pose | None = None
        self._along_mm = 0.0
        self._pin_sigma_mm = math.inf
        self._pin_by_scan = False
        self._driven_mm = 0.0
        self._scale_mm = 0.0
        self._heading_mm = 0.0
        self.refused = 0  # pins refused: the estimate disagreed with the carried place

    @property
    def bound_mm(self) -> float:
        """The carried position's error bound now (mm; infinite before the first pin)."""
        d = self._driven_mm
        noise_var = self.p.arrival_odometry_noise_frac ** 2 * 1000.0 * d
        # the scale's two σ added to the others' (not in quadrature: see the class docstring)
        return 2.0 * self._scale_mm + 2.0 * math.sqrt(
            self._pin_sigma_mm ** 2 + noise_var + self._heading_mm ** 2)

    def move(self, odometry: Pose, belief: Pose, heading_sigma_deg: float,
             calibration: OdometryCalibration | None = None) -> None:
        """The raw odometry moved to ``odometry`` while the robot believed it was at ``belief``.
        ``calibration`` (an enabled :class:`~mikes.mcl.calibration.OdometryCalibration`):
        carry the increment as it corrects it, the scale error's σ its scale's; None: the raw
        increment, σ half of ``FollowerParams.arrival_odometry_scale_frac`` (two σ)."""
        last, self._last_odom = self._last_odom, odometry
        if last is None:
            return
        delta = OdometryDelta.between(last, odometry)
        sigma_frac = 0.5 * self.p.arrival_odometry_scale_frac
        if calibration is not None and calibration.enabled:
            delta = calibration.correct(delta)
            sigma_frac = calibration.scale_sigma
        moved = delta.apply(Pose(0.0, 0.0, belief.heading_rad))
        ux, uy = self._u
        self._along_mm += moved.x_mm * ux + moved.y_mm * uy
        self._driven_mm += delta.translation_mm
        self._scale_mm += sigma_frac * delta.translation_mm  # σ of the scale error here
        across = abs(-moved.x_mm * uy + moved.y_mm * ux)
        # a heading error δ turns travel across the direction into δ × that along it (the
        # believed heading's errors are correlated over a stretch: σ summed, then squared)
        self._heading_mm += math.radians(heading_sigma_deg) * across

    def pin(self, belief: Pose, estimate) -> bool:
        """Pin at ``belief``, the pose just set from a localized ``estimate`` whose two σ along
        the direction are tighter than the carried bound; returns whether it pinned."""
        if estimate is None or not estimate.localized:
            return False
        sigma = estimate.sigma_along_mm(self.along_rad)
        bound = self.bound_mm
        if not math.isfinite(sigma) or 2.0 * sigma >= bound:
            return False
        ux, uy = self._u
        here = belief.x_mm * ux + belief.y_mm * uy
        if math.isfinite(bound) and abs(here - self._along_mm) > bound + 2.0 * sigma:
            # the estimate and the carried place disagree beyond both bounds: one is wrong
            # (boxes fitted the map 1.5 m off and made the localizer sure there, 6.2.3 seed
            # 6405); the pin is not moved to it, and the arrival check sees the disagreement
            self.refused += 1
            return False
        self._along_mm = here
        self._pin_sigma_mm = sigma
        self._pin_by_scan = False
        self._driven_mm = self._scale_mm = self._heading_mm = 0.0
        return True

    def pin_by_scan(self, belief: Pose, offset_mm: float, sigma_mm: float) -> bool:
        """Pin where a sharp arrival check (:meth:`ArrivalChecker.check` along this direction)
        puts the robot: ``offset_mm`` from ``belief`` along it, with its σ; only when its two σ
        are tighter than the carried bound. Returns whether it pinned."""
        if not math.isfinite(sigma_mm) or 2.0 * sigma_mm >= self.bound_mm:
            return False
        ux, uy = self._u
        self._along_mm = belief.x_mm * ux + belief.y_mm * uy + offset_mm
        self._pin_sigma_mm = sigma_mm
        self._pin_by_scan = True
        self._driven_mm = self._scale_mm = self._heading_mm = 0.0
        return True

    def result(self, belief: Pose) -> TrackBound:
        """Where the track puts the robot relative to ``belief``, and how surely."""
        ux, uy = self._u
        offset = self._along_mm - (belief.x_mm * ux + belief.y_mm * uy)
        bound = self.bound_mm
        travel = self.p.arrival_odometry_noise_frac * math.sqrt(1000.0 * self._driven_mm)
        return TrackBound(offset if math.isfinite(bound) else 0.0, bound, self._pin_sigma_mm,
                          self._driven_mm, self._scale_mm, travel, self._heading_mm,
                          self._pin_by_scan)


#: The planned look: places along the door's corridor tried this far apart …
LOOK_STEP_MM = 500.0
#: … and a place counts as a look when a noise-free scan there fixes the place along the
#: corridor this much more sharply than ``arrival_sigma_mm`` asks (a real scan is noisier).
LOOK_SHARP_FRAC = 0.4


def expected_scan(bmap, pose: Pose, robot: RobotParams, range_max_mm: float,
                  step_deg: float = 0.9) -> Scan:
    """The noise-free scan the map predicts at ``pose``: the mapped walls (glass doors let the
    beams through), no return beyond ``range_max_mm`` nor in the robot's rear sector."""
    from mikes.raycast import cast

    walls = bmap.walls_mm[~np.asarray(bmap.glass_door_mask, dtype=bool)]
    angles = np.arange(0.0, 360.0, step_deg)
    h = pose.heading_rad
    ox = pose.x_mm + robot.lidar_offset_mm * math.sin(h)
    oy = pose.y_mm + robot.lidar_offset_mm * math.cos(h)
    ranges = np.asarray(cast(walls, ox, oy, h + np.radians(angles), range_max_mm * 1.2))
    sector = robot.lidar_rear_sector_deg
    rear = np.zeros(len(angles), dtype=bool)
    if sector and len(sector) == 2 and sector[0] != sector[1]:
        rear = in_sector(angles, sector)
    lost = rear | (ranges >= range_max_mm)
    ranges = np.where(lost, 0.0, ranges)
    return Scan(0.0, angles, ranges, np.where(lost, 0, 47).astype(np.uint8), ~lost)


def predicts_fix(bmap, checker: ArrivalChecker, xy: tuple[float, float], facing_rad: float,
                 along_rad: float, robot: RobotParams) -> bool:
    """Whether the noise-free scan the map predicts at ``xy`` facing ``facing_rad`` (clockwise
    from map up) fixes the position along ``along_rad`` (σ ``LOOK_SHARP_FRAC`` ×
    ``arrival_sigma_mm``, centred)."""
    pose = Pose(float(xy[0]), float(xy[1]), facing_rad)
    check = checker.check(pose, expected_scan(bmap, pose, robot, checker.mcl.range_max_mm),
                          along_rad)
    return (check.sigma_mm <= LOOK_SHARP_FRAC * checker.p.arrival_sigma_mm
            and abs(check.offset_mm) <= checker.p.arrival_offset_mm)


def look_place(bmap, checker: ArrivalChecker, goal_xy: tuple[float, float], along_rad: float,
               robot: RobotParams, max_mm: float, side: int = 0, toward_door: bool = False,
               ) -> tuple[tuple[float, float], float] | None:
    """Where to look from when a door cannot be confirmed: the place on the door's corridor
    line nearest the door point (either way, or only on ``side`` +1 / −1 of it along
    ``along_rad``; at most ``max_mm``, clear of the walls by the robot's radius) from which the
    map predicts a scan that fixes the position along it (a junction, a corner or the
    corridor's end comes within range), facing on along the corridor away from the door — or,
    ``toward_door``, facing the door (a place on the way there, passed on the approach). The
    localizer pins there, and the track carries the place back over that distance only.
    Returns ``(place, signed distance along along_rad)`` or None."""
    ux, uy = math.cos(along_rad), math.sin(along_rad)
    gx, gy = goal_xy
    clear = robot.radius_mm + 20.0
    n = int(max_mm // LOOK_STEP_MM)
    signs = (1, -1) if side == 0 else ((1,) if side > 0 else (-1,))
    blocked = {1: False, -1: False}
    for k in range(1, n + 1):
        for sign in signs:
            if blocked[sign]:
                continue
            s = sign * k * LOOK_STEP_MM
            x, y = gx + s * ux, gy + s * uy
            if not (0.0 <= x <= bmap.width_mm and 0.0 <= y <= bmap.height_mm) or float(
                    bmap.distance.lookup(x, y)) < clear:
                blocked[sign] = True  # the corridor ends (or narrows) there: no farther
                continue
            way = -sign if toward_door else sign
            facing = math.pi / 2 - math.atan2(way * uy, way * ux)  # clockwise from map up
            if predicts_fix(bmap, checker, (x, y), facing, along_rad, robot):
                return (x, y), s
    return None
