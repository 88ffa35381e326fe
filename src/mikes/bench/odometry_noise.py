"""Seeded odometry made from reference poses: the increments (rot1, trans, rot2) plus noise.

Logs with SLAM-corrected poses carry no real odometry. This makes it the way the four-alpha
odometry motion model of Probabilistic Robotics (table 5.6) describes odometry error: each
increment between two reference poses is split into a turn toward the direction of travel
(``rot1``), a straight move (``trans``) and a final turn (``rot2``); each gets zero-mean
Gaussian noise of variance

* rotations: ``α1·rot² + α2·trans²``,
* translation: ``α3·trans² + α4·(rot1² + rot2²)``,

with ``trans`` in metres and rotations in radians. The defaults α = (0.01, 0.002, 0.01, 0.002)
are about 10 % of each motion; :meth:`NoiseAlphas.scaled` multiplies all four (``--noise K``).

A motion backwards is a negative ``trans`` with small turns (not a half-turn, a move and a
half-turn back), and a move shorter than :data:`MIN_TRANS_MM` is a turn in place (its bearing
means nothing), so the noise model treats both as a real differential drive would.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mikes.geometry import wrap_angle

#: Below this translation (mm) an increment is a turn in place: rot1 = 0, rot2 = the turn.
MIN_TRANS_MM = 1.0


@dataclass(frozen=True)
class NoiseAlphas:
    """The four variances of the odometry noise (see the module docstring for the units)."""

    rot_from_rot: float = 0.01  # α1, rad²/rad²
    rot_from_trans: float = 0.002  # α2, rad²/m²
    trans_from_trans: float = 0.01  # α3, m²/m²
    trans_from_rot: float = 0.002  # α4, m²/rad²

    def scaled(self, k: float) -> NoiseAlphas:
        """All four multiplied by ``k`` (``k = 0``: perfect odometry)."""
        if not k >= 0:
            raise ValueError(f"noise scale must be ≥ 0, got {k}")
        return NoiseAlphas(self.rot_from_rot * k, self.rot_from_trans * k,
                           self.trans_from_trans * k, self.trans_from_rot * k)


def decompose(poses: np.ndarray) -> np.ndarray:
    """``(N−1, 3)`` of ``[rot1_rad, trans_mm, rot2_rad]`` between consecutive ``(N, 3)`` poses
    ``[x_mm, y_mm, heading_rad]`` (headings clockwise from +y, as everywhere in mikes)."""
    p = np.asarray(poses, dtype=np.float64)
    dx, dy = np.diff(p[:, 0]), np.diff(p[:, 1])
    turn = wrap_angle(np.diff(p[:, 2]))
    trans = np.hypot(dx, dy)
    rot1 = wrap_angle(np.arctan2(dx, dy) - p[:-1, 2])
    back = np.abs(rot1) > math.pi / 2.0
    rot1 = np.where(back, wrap_angle(rot1 + math.pi), rot1)
    trans = np.where(back, -trans, trans)
    still = np.abs(trans) < MIN_TRANS_MM
    rot1 = np.where(still, 0.0, rot1)
    rot2 = wrap_angle(turn - rot1)
    return np.column_stack([rot1, trans, rot2])


def add_noise(increments: np.ndarray, alphas: NoiseAlphas,
              rng: np.random.Generator) -> np.ndarray:
    """The ``(M, 3)`` increments ``[rot1, trans_mm, rot2]`` with the model's Gaussian noise."""
    inc = np.asarray(increments, dtype=np.float64)
    rot1, rot2 = inc[:, 0], inc[:, 2]
    t_m = inc[:, 1] / 1000.0
    a = alphas
    sd_rot1 = np.sqrt(a.rot_from_rot * rot1**2 + a.rot_from_trans * t_m**2)
    sd_rot2 = np.sqrt(a.rot_from_rot * rot2**2 + a.rot_from_trans * t_m**2)
    sd_trans_m = np.sqrt(a.trans_from_trans * t_m**2 + a.trans_from_rot * (rot1**2 + rot2**2))
    z = rng.standard_normal((len(inc), 3))
    return np.column_stack([
        rot1 + sd_rot1 * z[:, 0],
        inc[:, 1] + 1000.0 * sd_trans_m * z[:, 1],
        rot2 + sd_rot2 * z[:, 2],
    ])


def compose(start: np.ndarray, increments: np.ndarray) -> np.ndarray:
    """The ``(M+1, 3)`` poses reached from ``start`` by the ``(M, 3)`` increments in turn."""
    inc = np.asarray(increments, dtype=np.float64)
    out = np.empty((len(inc) + 1, 3))
    out[0] = start
    x, y, h = (float(v) for v in start)
    for i, (r1, t, r2) in enumerate(inc.tolist(), start=1):
        d = h + r1
        x += t * math.sin(d)
        y += t * math.cos(d)
        h = float(wrap_angle(d + r2))
        out[i] = (x, y, h)
    return out


def noisy_odometry(poses: np.ndarray, alphas: NoiseAlphas,
                   rng: np.random.Generator) -> np.ndarray:
    """Odometry poses ``(N, 3)`` for the reference ``poses``: their increments with noise, put
    together from the first pose (the odometry frame; only increments matter to the filter)."""
    p = np.asarray(poses, dtype=np.float64)
    if len(p) < 2:
        return p.copy()
    return compose(p[0], add_noise(decompose(p), alphas, rng))
