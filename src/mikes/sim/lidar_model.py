"""A simulated SLAMTEC RPLidar A2 and the base board's SHARP infrared sensors.

The lidar spins at ``lidar_rate_hz`` (10 Hz) taking ``lidar_samples_per_rev`` (400) samples a
revolution at evenly spaced times; a revolution starts a degree or so before 0° (as the real
one's start flag does), angles are clockwise from the robot's front with a small jitter. The
sensor sits ``RobotParams.lidar_offset_mm`` ahead of the axle centre; beams into the rear sector
(``RobotParams.lidar_rear_sector_deg``) hit the robot's own frame and return nothing. Ranges are
ray cast with :func:`mikes.raycast.cast` against the map's walls plus the scenario's boxes and
people, then made as bad as the real device: noise σ = 1 % of the range (2 % beyond 3 m), 2 % of
samples lost at random, nothing beyond the maximum range. A glass doorway lets a beam through
(it hits what lies behind) or swallows it. A lost sample has range 0 and quality 0.

Pure: no clock, no threads; every random draw comes from the injected generator.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mikes.geometry import in_sector
from mikes.params import RobotParams, SimParams
from mikes.protocol import rplidar as rp
from mikes.raycast import cast


@dataclass(frozen=True, eq=False)
class LidarSamples:
    """Samples in the order the device sends them (what the emulator encodes).

    ``t_s`` sample times, ``angles_deg`` in [0, 360) clockwise from the robot's front,
    ``ranges_mm`` (0 = no return), ``quality`` 0..63, ``new_scan`` true on the first sample of
    a revolution (the protocol's S flag).
    """

    t_s: np.ndarray
    angles_deg: np.ndarray
    ranges_mm: np.ndarray
    quality: np.ndarray
    new_scan: np.ndarray

    def __len__(self) -> int:
        return int(self.t_s.shape[0])

    @staticmethod
    def concat(parts: list[LidarSamples]) -> LidarSamples:
        """Join consecutive sample chunks."""
        if not parts:
            return empty_samples()
        return LidarSamples(*(np.concatenate([getattr(p, f) for p in parts]) for f in
                              ("t_s", "angles_deg", "ranges_mm", "quality", "new_scan")))


def empty_samples() -> LidarSamples:
    """No samples."""
    return LidarSamples(np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(0, dtype=np.uint8),
                        np.zeros(0, dtype=bool))


def sharp_adc(distance_mm: np.ndarray) -> np.ndarray:
    """Raw 10-bit ADC (5 V reference) of a SHARP 2Y0A21-like sensor at a distance.

    The usual fit of its curve, V = (29.988 / d_cm)^(1/1.173), from 10 cm (≈2.6 V) to 80 cm
    (≈0.4 V); nearer than 10 cm the voltage falls again (the sensor's ambiguity); far targets
    read as at 150 cm (≈0.25 V).
    """
    d_cm = np.clip(np.asarray(distance_mm, dtype=np.float64) / 10.0, 0.5, 150.0)
    volts = (29.988 / np.maximum(d_cm, 10.0)) ** (1.0 / 1.173)
    volts = np.where(d_cm < 10.0, volts * d_cm / 10.0, volts)
    return volts / 5.0 * 1023.0


class LidarModel:
    """Sample timing, angles and noise of the lidar; the world supplies poses and obstacles."""

    def __init__(self, sim_params: SimParams, robot_params: RobotParams,
                 rng: np.random.Generator) -> None:
        self.p = sim_params
        self.robot = robot_params
        self.rng = rng
        self.period_s = 1.0 / sim_params.lidar_rate_hz
        self.n = int(sim_params.lidar_samples_per_rev)
        self.sample_dt_s = self.period_s / self.n

    # ---------------------------------------------------------------- timing and angles

    def sample_indices(self, t0_s: float, t1_s: float) -> np.ndarray:
        """Global sample numbers g (sample g is taken at g·period/n) with time in (t0, t1]."""
        first = math.floor(t0_s / self.sample_dt_s + 1e-9) + 1
        last = math.floor(t1_s / self.sample_dt_s + 1e-9)
        return np.arange(max(first, 0), last + 1, dtype=np.int64)

    def nominal_angles_deg(self, g: np.ndarray) -> np.ndarray:
        """Angles of samples g without jitter: each revolution starts 1–1.5° before 0°."""
        rev = g // self.n
        j = g % self.n
        start = -1.0 - 0.5 * ((rev * 0.6180339887) % 1.0)
        return start + j * (360.0 / self.n)

    # ---------------------------------------------------------------- measurement

    def measure(self, g: np.ndarray, poses: np.ndarray, solid_mm: np.ndarray,
                glass_mm: np.ndarray) -> LidarSamples:
        """Noisy samples g taken at ``poses`` (len(g), 3) [x_mm, y_mm, heading_rad] among
        ``solid_mm`` (K, 4) and glass ``glass_mm`` (G, 4) wall segments."""
        p, rng = self.p, self.rng
        m = len(g)
        times = g * self.sample_dt_s
        nominal = self.nominal_angles_deg(g)
        angles = (nominal + rng.normal(0.0, p.lidar_angle_jitter_deg, m)) % 360.0
        h = poses[:, 2]
        ox = poses[:, 0] + self.robot.lidar_offset_mm * np.sin(h)
        oy = poses[:, 1] + self.robot.lidar_offset_mm * np.cos(h)
        beam = h + np.radians(angles)
        far = p.lidar_max_range_mm * 1.2  # room for noise to push a return past the limit
        solid = np.asarray(cast(solid_mm, ox, oy, beam, far), dtype=np.float64)
        ranges = solid
        swallowed = np.zeros(m, dtype=bool)
        if len(glass_mm):
            everything = np.asarray(cast(np.vstack([solid_mm, glass_mm]), ox, oy, beam, far),
                                    dtype=np.float64)
            through_glass = everything < solid - 1.0
            swallowed = through_glass & (rng.random(m) < p.lidar_glass_no_return_frac)
        sigma = np.where(ranges > p.lidar_far_mm, p.lidar_range_noise_far_frac,
                         p.lidar_range_noise_frac) * ranges
        ranges = ranges + rng.normal(0.0, 1.0, m) * sigma
        lost = (
            swallowed
            | (rng.random(m) < p.lidar_dropout_frac)
            | (ranges > p.lidar_max_range_mm)
            | (ranges < p.lidar_min_range_mm)
            | in_sector(angles, self.robot.lidar_rear_sector_deg)
        )
        ranges = np.where(lost, 0.0, np.round(ranges * 4.0) / 4.0)  # quarter-mm resolution
        quality = np.clip(np.round(47.0 - ranges / p.lidar_max_range_mm * 30.0
                                   + rng.normal(0.0, 2.0, m)), 1, 63)
        quality = np.where(lost, 0, quality).astype(np.uint8)
        return LidarSamples(times, angles, ranges, quality, (g % self.n) == 0)

    def ir_raw(self, pose: np.ndarray, solid_mm: np.ndarray) -> tuple[int, int, int]:
        """D1, D2, D3 raw ADC readings of the infrared sensors at ``pose``."""
        a = pose[2] + np.radians(np.asarray(self.p.ir_angles_deg, dtype=np.float64))
        ox = pose[0] + self.p.ir_mount_mm * np.sin(a)
        oy = pose[1] + self.p.ir_mount_mm * np.cos(a)
        d = np.asarray(cast(solid_mm, ox, oy, a, 2000.0), dtype=np.float64)
        adc = sharp_adc(d) + self.rng.normal(0.0, self.p.ir_noise_adc, len(a))
        vals = np.clip(np.round(adc), 0, 1023).astype(int)
        padded = list(vals[:3]) + [0] * (3 - min(3, len(vals)))
        return int(padded[0]), int(padded[1]), int(padded[2])


class WireEncoder:
    """The device side of the lidar's wire: samples → the bytes an A2 sends in a scan.

    Shared by the pty emulator and the lockstep simulator so both send what the device does:
    a scan's first sample is a revolution start (samples before the first S flag are not
    sent); a standard scan carries every other sample (2 k samples/s at 115200 baud; S samples
    always kept), an express scan every sample in capsules. Ranges are capped at each format's
    maximum. ``samples`` counts the samples encoded.
    """

    def __init__(self, mode: str = "standard") -> None:
        self.rp = rp
        self.express = rp.ExpressEncoder()
        self.mode = mode
        self.samples = 0
        self._started = False
        self._odd = False  # standard: the next kept sample is at an odd index

    def begin(self, mode: str) -> None:
        """A new scan (``standard`` or ``express``): wait for a revolution start again."""
        self.mode = mode
        self._started = False
        if mode == "express":
            self.express.restart()

    def encode(self, s: LidarSamples) -> bytes | None:
        """The bytes of ``s``; None while no revolution start has come yet."""
        rp = self.rp
        angles, ranges, quality, new = s.angles_deg, s.ranges_mm, s.quality, s.new_scan
        if not self._started:  # the device's first sample of a scan opens a revolution
            first = np.flatnonzero(new)
            if first.size == 0:
                return None
            k = int(first[0])
            angles, ranges, quality, new = angles[k:], ranges[k:], quality[k:], new[k:]
            self._started = True
        if self.mode == "express":
            self.samples += len(angles)
            return self.express.encode(angles, np.minimum(ranges, rp.MAX_RANGE_MM_EXPRESS))
        # 2 k samples/s: every other sample of the model's 4 k/s, always keeping S samples
        idx = np.arange(len(angles))
        keep = ((idx + (1 if self._odd else 0)) % 2 == 0) | new
        self._odd = (len(angles) % 2 == 1) != self._odd
        self.samples += int(np.count_nonzero(keep))
        return rp.encode_standard_nodes(
            angles[keep], np.minimum(ranges[keep], rp.MAX_RANGE_MM_STANDARD),
            quality[keep].astype(np.int64), new[keep])
