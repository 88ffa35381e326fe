"""Poses, angles and frame conversions: the one place where units and frames change.

Internal convention, the same as what a person reads (robot.md) but in radians: positions in
millimetres in the map frame (the map file's world frame: an SVG's lower-left corner at 0, 0, a
ROS map's REP 105 ``map`` frame; x right, y up); headings in radians clockwise
from map up (+y). A direction ``a`` in that convention points along ``(sin a, cos a)``. Lidar beam
angles are clockwise from the robot's front, so a beam at ``b`` from a robot at heading ``h``
points along the map direction ``h + b``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class Pose:
    """A pose in the map frame: x, y in mm, heading in radians clockwise from map up."""

    x_mm: float
    y_mm: float
    heading_rad: float

    @property
    def heading_deg(self) -> float:
        """Heading in degrees 0..360, clockwise from map up, as a compass reads."""
        return heading_rad_to_deg(self.heading_rad)

    @classmethod
    def from_deg(cls, x_mm: float, y_mm: float, heading_deg: float) -> Pose:
        """Build from a heading in degrees (the way configs and people give it)."""
        return cls(float(x_mm), float(y_mm), math.radians(heading_deg))

    def as_array(self) -> np.ndarray:
        """``[x_mm, y_mm, heading_rad]`` as a float64 array (one particle's layout)."""
        return np.array([self.x_mm, self.y_mm, self.heading_rad], dtype=np.float64)

    def forward(self, distance_mm: float) -> tuple[float, float]:
        """The map point ``distance_mm`` ahead of this pose."""
        return (
            self.x_mm + distance_mm * math.sin(self.heading_rad),
            self.y_mm + distance_mm * math.cos(self.heading_rad),
        )

    def __str__(self) -> str:
        return f"x={self.x_mm:.0f} mm y={self.y_mm:.0f} mm heading={self.heading_deg:.1f}°"


def wrap_angle(a):
    """Wrap an angle (scalar or array, radians) into [-π, π).

    ``(a + π) mod 2π − π``; for an array already within one turn of the range (the usual
    case: particle headings) the modulo, which alone costs as much as 50 additions, is
    skipped, since it returns its argument there (same values); within one turn more on
    either side (differences of two wrapped angles) it is one added or subtracted turn, which
    is what the modulo computes there (its remainder is exact; same values).
    """
    if isinstance(a, np.ndarray) and a.size:
        t = a + math.pi
        lo, hi = t.min(), t.max()
        if lo >= 0.0 and hi < TWO_PI:  # (False with a NaN: the full formula)
            t -= math.pi
            return t
        if lo >= -TWO_PI and hi < 2.0 * TWO_PI:
            below, above = t < 0.0, t >= TWO_PI  # both from t: −ε + 2π may round to 2π
            t[below] += TWO_PI
            t[above] -= TWO_PI
            t -= math.pi
            return t
        return t % TWO_PI - math.pi
    return (a + math.pi) % TWO_PI - math.pi


def mod_2pi(a: np.ndarray) -> np.ndarray:
    """``np.mod(a, 2π)`` of an array: angles in [0, 2π); a cheap exact path for angles within
    one turn of zero (a negative one plus 2π, as the modulo does)."""
    a = np.asarray(a, dtype=np.float64)
    if a.size and a.min() > -TWO_PI and a.max() < TWO_PI:
        return np.where(a < 0.0, a + TWO_PI, a)
    return np.mod(a, TWO_PI)


def heading_rad_to_deg(h_rad: float) -> float:
    """Internal heading (radians, clockwise from up) → degrees in [0, 360)."""
    deg = math.degrees(h_rad) % 360.0
    return 0.0 if deg >= 360.0 else deg


def direction(a_rad):
    """Unit vector(s) ``(dx, dy)`` of a map direction clockwise from +y (scalar or array)."""
    return np.sin(a_rad), np.cos(a_rad)


def angle_of(dx, dy):
    """Map direction (radians clockwise from +y) of the vector ``(dx, dy)``."""
    return np.arctan2(dx, dy)


def in_sector(angles_deg, sector_deg) -> np.ndarray:
    """Which angles (degrees clockwise from the front) lie in ``[from, to]`` (wraps past 360)."""
    a = np.mod(angles_deg, 360.0)
    lo, hi = float(sector_deg[0]) % 360.0, float(sector_deg[1]) % 360.0
    if lo <= hi:
        return (a >= lo) & (a <= hi)
    return (a >= lo) | (a <= hi)
