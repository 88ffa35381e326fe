"""Plain records that cross module boundaries: what the codecs produce and the core consumes.

Frozen dataclasses with units in their names. Device units are converted once, in the codecs.
Times: ``t_s`` is the host's monotonic receive time in seconds (``time.monotonic()`` in the
daemon, simulated time in the lockstep runner); ``board_us`` is the base board's own clock.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, TypeVar

import numpy as np

from mikes.geometry import in_sector

_D = TypeVar("_D")


def replaced(value: _D, **changes: Any) -> _D:
    """``dataclasses.replace`` for plain frozen records, a few times cheaper: the fields are
    copied as they are, without calling ``__init__`` again (the base link and the shared state
    do this 50 times a second). A record with a ``__post_init__`` or slots, or a name that is
    not one of its fields, goes through ``dataclasses.replace`` (which checks and raises)."""
    cls = type(value)
    fields = getattr(cls, "__dataclass_fields__", None)
    if (fields is None or hasattr(cls, "__post_init__") or not hasattr(value, "__dict__")
            or any(name not in fields for name in changes)):
        return dataclasses.replace(value, **changes)  # type: ignore[type-var]
    new = object.__new__(cls)
    attrs = new.__dict__  # a frozen dataclass forbids setattr, not its instance dict
    attrs.update(value.__dict__)
    attrs.update(changes)
    return new

# --------------------------------------------------------------------------------------------
# Base board → host


@dataclass(frozen=True)
class BaseStatus:
    """One status line of the base board (base-protocol.md), decoded."""

    t_s: float
    board_us: int | None  # board micros(), None on the 2016/2017 firmware
    ticks_left: int
    ticks_right: int
    speed_left_dps: int  # wheel rotation, degrees per second
    speed_right_dps: int
    ir_raw: tuple[int, int, int]  # SHARP 2Y0A21 ADC readings 0..1023
    cube_raw: int
    compass_deg: int  # magnetic heading 0..359
    accel: tuple[int, int, int]  # m/s², integers
    gyro: tuple[int, int, int]  # deg/s, integers
    debug: int | None = None  # 2016 firmware's trailing bitmask


# --------------------------------------------------------------------------------------------
# Host → base board commands (each encodes to exactly one command of base-protocol.md)


@dataclass(frozen=True)
class MotorPower:
    """``@M``: open-loop power, each wheel −90..90."""

    left: int
    right: int


@dataclass(frozen=True)
class Velocity:
    """``@V``: regulated wheel speeds in degrees of wheel rotation per second, −999..999."""

    left_dps: int
    right_dps: int


@dataclass(frozen=True)
class FollowAzimuth:
    """``@A``: steer toward a compass heading 0..359 at the mean of the last ``@M`` powers."""

    heading_deg: int


@dataclass(frozen=True)
class CancelAzimuth:
    """``@X``: leave azimuth mode (does not stop the wheels)."""


@dataclass(frozen=True)
class Stop:
    """``@S``: ramp both motors to zero within about 0.5 s."""


@dataclass(frozen=True)
class ResetCounters:
    """``@R``: zero both tick counters."""


@dataclass(frozen=True)
class PauseStatus:
    """``@-``: stop sending status lines."""


@dataclass(frozen=True)
class ResumeStatus:
    """``@+``: send status lines again."""


@dataclass(frozen=True)
class Laziness:
    """``@L XX``: 1/acceleration of the velocity regulator, 1..99 (default 7; 0 is refused)."""

    value: int


@dataclass(frozen=True)
class StopAfterTicks:
    """``@DXXX``: stop once either counter advanced this many ticks, 0..999 (newer firmware)."""

    ticks: int


BaseCommand = (
    MotorPower | Velocity | FollowAzimuth | CancelAzimuth | Stop | ResetCounters | PauseStatus
    | ResumeStatus | Laziness | StopAfterTicks
)


# --------------------------------------------------------------------------------------------
# Lidar → host


@dataclass(frozen=True)
class LidarInfo:
    """GET_INFO answer."""

    model: int
    firmware_major: int
    firmware_minor: int
    hardware: int
    serial_hex: str


@dataclass(frozen=True)
class LidarHealth:
    """GET_HEALTH answer: status 0 good, 1 warning, 2 error (protection stop)."""

    status: int
    error_code: int


@dataclass(frozen=True)
class LidarSampleRate:
    """GET_SAMPLERATE answer: microseconds per sample in standard and in express scans."""

    standard_us: int
    express_us: int


@dataclass(frozen=True)
class LidarFlags:
    """GET_ACC_BOARD_FLAG answer: a u32 bit set; bit 0 = motor PWM control supported."""

    flags: int

    @property
    def motor_pwm_supported(self) -> bool:
        return bool(self.flags & 1)


@dataclass(frozen=True, eq=False)
class Scan:
    """One lidar revolution, sorted by angle.

    Arrays of equal length (at most 720): ``angles_deg`` clockwise from the robot's front in
    [0, 360), ``ranges_mm`` (0 where there was no return), ``quality`` (0..63; express scans
    carry none: like SLAMTEC's SDK the codec reports 47 for a return, 0 for none) and ``valid``
    (a usable return). ``duration_s`` is how long the sweep took from its first sample to its
    last (0.1 s for the A2 at 10 Hz; a few ms for a scanner that sweeps fast and reports
    seldom); ``None`` when unknown, and then de-skewing assumes the time since the previous scan.
    The geometry is any: the localizer accepts scans of any count and field of view.
    """

    t_s: float
    angles_deg: np.ndarray
    ranges_mm: np.ndarray
    quality: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.uint8))
    valid: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    duration_s: float | None = None

    def __len__(self) -> int:
        return int(self.angles_deg.shape[0])

    def usable(self, rear_sector_deg, min_range_mm: float = 0.0) -> np.ndarray:
        """Bool mask of the returns worth using: finite, longer than ``min_range_mm``, marked
        valid (when the scan carries validity) and outside the occluded rear sector."""
        r = np.asarray(self.ranges_mm, dtype=np.float64)
        ok = np.isfinite(r) & (r > min_range_mm)
        if len(self.valid) == len(r):
            ok &= np.asarray(self.valid, dtype=bool)
        return ok & ~in_sector(np.asarray(self.angles_deg, dtype=np.float64), rear_sector_deg)
