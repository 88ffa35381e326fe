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

from mikes.geometry import Pose
from mikes.mcl.sensor import LikelihoodFieldModel, refined_distance_field, select_beams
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
