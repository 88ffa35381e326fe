"""Odometry motion model: sample_motion_model_odometry (Probabilistic Robotics, table 5.6).

A motion is decomposed into a first rotation ``rot1`` (toward the direction of travel), a
translation ``trans`` and a second rotation ``rot2``; each is perturbed by zero-mean Gaussian
noise whose variance grows with the motion:

- var(rot1) = α1·rot1² + α2·trans²   (``rotation_noise_from_rotation`` α1,
  ``rotation_noise_from_translation`` α2)
- var(trans) = α3·trans² + α4·(rot1² + rot2²)   (``translation_noise_from_translation`` α3,
  ``translation_noise_from_rotation`` α4)
- var(rot2) = α1·rot2² + α2·trans²

Translations enter the variances in metres (the α units in MclParams). As in nav2's
differential model, a turn in place has no ``rot1`` (the bearing of a zero translation is
meaningless) and driving backwards is a negative translation, not a half-turn.
"""

from __future__ import annotations

import math

import numpy as np

from mikes.geometry import wrap_angle
from mikes.odometry import OdometryDelta
from mikes.params import MclParams

#: Translations shorter than this (mm) are a turn in place for the decomposition.
IN_PLACE_MM = 1.0


def decompose(delta: OdometryDelta) -> tuple[float, float, float]:
    """``(rot1_rad, trans_mm, rot2_rad)`` of a motion; backwards motion has ``trans < 0``."""
    trans = delta.translation_mm
    if trans < IN_PLACE_MM:
        return 0.0, trans, float(wrap_angle(delta.turn_rad))
    rot1 = math.atan2(delta.right_mm, delta.forward_mm)  # clockwise from the heading
    if abs(rot1) > math.pi / 2:  # reversing: a backward translation
        rot1 = float(wrap_angle(rot1 - math.pi))
        trans = -trans
    rot2 = float(wrap_angle(delta.turn_rad - rot1))
    return rot1, trans, rot2


class DifferentialMotionModel:
    """The four-alpha odometry model over an (N, 3) particle array."""

    def __init__(self, params: MclParams) -> None:
        self.a1 = params.rotation_noise_from_rotation
        self.a2 = params.rotation_noise_from_translation
        self.a3 = params.translation_noise_from_translation
        self.a4 = params.translation_noise_from_rotation

    def noise_std(self, delta: OdometryDelta) -> tuple[float, float, float]:
        """Standard deviations ``(rot1_rad, trans_mm, rot2_rad)`` for this motion."""
        rot1, trans, rot2 = decompose(delta)
        t_m = trans / 1000.0
        s_rot1 = math.sqrt(self.a1 * rot1 * rot1 + self.a2 * t_m * t_m)
        s_trans = 1000.0 * math.sqrt(self.a3 * t_m * t_m + self.a4 * (rot1 * rot1 + rot2 * rot2))
        s_rot2 = math.sqrt(self.a1 * rot2 * rot2 + self.a2 * t_m * t_m)
        return s_rot1, s_trans, s_rot2

    def sample(self, particles: np.ndarray, delta: OdometryDelta,
               rng: np.random.Generator | None) -> np.ndarray:
        """Move every particle by ``delta`` with sampled noise (none when ``rng`` is None).

        Works in place on ``particles`` and returns it.
        """
        n = particles.shape[0]
        rot1, trans, rot2 = decompose(delta)
        if rot1 == 0.0 and trans == 0.0 and rot2 == 0.0:
            return particles
        if rng is None:
            r1, tr, r2 = rot1, trans, rot2
        else:
            # rot1 + s1·noise etc., computed in the noise's own rows (the same values)
            s1, st, s2 = self.noise_std(delta)
            noise = rng.standard_normal((3, n))
            r1, tr, r2 = noise
            r1 *= s1
            r1 += rot1
            tr *= st
            tr += trans
            r2 *= s2
            r2 += rot2
        h = particles[:, 2] + r1  # (a contiguous copy: the same values, faster to work on)
        step = np.sin(h)
        step *= tr
        particles[:, 0] += step
        step = np.cos(h)
        step *= tr
        particles[:, 1] += step
        h += r2
        particles[:, 2] = wrap_angle(h)
        return particles
