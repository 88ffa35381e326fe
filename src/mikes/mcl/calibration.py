"""Odometry self-calibration from the localizer's pinned fixes: travel scale, drift, turn scale.

Along a featureless corridor the position along it comes from odometry only, and the odometry's
travel has a *systematic* scale error (the wheel perimeter is the old code's integer of 157·π;
the tyres are not the drawing). The filter's motion noise is independent per step, so its spread
grows with √distance and never covers that error. But where the localizer is sure at both ends
of a stretch, the stretch's true motion is known, and comparing it with the odometry's tells
the odometry's error. This module estimates, online, three parameters ``θ``:

- ``scale``: true travel / odometry travel (both wheels' common perimeter error);
- ``drift``: heading change per mm of travel that the odometry does not see (the wheels'
  mismatch curves a drive the odometry reads as straight), rad/mm;
- ``turn_scale``: true turn / odometry turn (slip in turns, the wheel base).

An odometry increment ``(rot1, trans, rot2)`` (:func:`~mikes.mcl.motion.decompose`) becomes
``(c·rot1 + k·trans/2, s·trans, c·rot2 + k·trans/2)``: :meth:`OdometryCalibration.correct`, what
the filter's ``predict`` receives (the daemon and the experiments 6.1.4 / 6.2.3 call
:meth:`OdometryCalibration.predict`, which also records the raw increment).

Estimator: an extended Kalman filter over ``θ`` with its own covariance ``P``. A *stretch* runs
from one *pinned* fix to the next: an update whose estimate is localized, dominant, with a
heading spread below ``calibration_pin_deg`` and a position σ below ``calibration_pin_sigma_mm``
(checked along the stretch's chord at both ends once it is known). At the stretch's end the
measurement is the motion between the two fixes, in the first fix's frame; the model is the
raw increments of the stretch composed under ``θ`` (Jacobian by finite differences). Its noise
is the two fixes' covariances (with a floor: a particle cloud's spread is no truth), their
heading spreads, and the odometry's random travel and heading noise over the stretch.

Robust to a wrong fix: a stretch is used only when both ends are pinned, it is at least
``calibration_min_stretch_mm`` long, and nothing in between says the filter was unsure where it
was (an update without a dominant hypothesis, a jump held off or taken by the jump gate, an
estimate more than ``calibration_jump_mm`` from the last one moved on by the odometry, a
re-initialisation: a kidnapping, a recovery); its misfit (Mahalanobis², 3 dof) must be below
``calibration_gate_chi2``, else it is counted as rejected. The learned values stay within the
configured bounds of the prior.

:meth:`OdometryCalibration.figure` is the figure to show and log (``scale`` and ``scale_sigma``
…); :meth:`OdometryCalibration.along_sigma_mm` bounds the along-track error that the remaining
scale uncertainty and the random travel noise add over a distance ``D`` since the last fix.
Pure and steppable: no clock, no I/O.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from mikes.geometry import Pose, wrap_angle
from mikes.mcl.motion import decompose
from mikes.odometry import OdometryDelta
from mikes.params import OdometryParams

#: A stretch is dropped when an update in between has no hypothesis holding this share of the
#: weight: the filter was weighing other places (a look-alike, a kidnapping).
DOUBT_WEIGHT = 0.5

#: Finite-difference steps of the Jacobian, per parameter (scale, drift rad/mm, turn scale).
_EPS = (1e-4, 1e-8, 1e-4)


@dataclass(frozen=True)
class CalibrationFigure:
    """The calibration's state as a figure (status JSON, logs, experiments)."""

    scale: float  #: true travel / odometry travel
    scale_sigma: float  #: its standard deviation (fraction)
    drift_deg_per_m: float  #: heading drift per metre of travel the odometry does not see
    drift_sigma_deg_per_m: float
    turn_scale: float  #: true turn / odometry turn
    turn_scale_sigma: float
    stretches_used: int
    stretches_rejected: int  #: misfits (a wrong fix) — the others are never measured
    stretches_dropped: int  #: unsure in between, or too long without a pinned end
    calibrated_m: float  #: travel over the stretches used
    travel_noise_frac: float = 0.02  #: the odometry's random travel σ over 1 m (the config's)
    #: travel since the last pinned fix (inf before the first): the D of :meth:`along_sigma_mm`
    travel_since_pin_mm: float = math.inf

    def along_sigma_mm(self, distance_mm: float) -> float:
        """σ (mm) of the along-track error the odometry adds over ``distance_mm`` of travel
        since the last fix that pinned the position along the track: the remaining scale
        uncertainty (systematic, ``scale_sigma · D``) and the random travel noise
        (``travel_noise_frac · √(D / 1 m)``), independent. An arrival check bounds the
        along-corridor error after D of featureless corridor by k times this."""
        d = abs(float(distance_mm))
        return math.hypot(self.scale_sigma * d,
                          self.travel_noise_frac * 1000.0 * math.sqrt(d / 1000.0))

    @property
    def along_sigma_now_mm(self) -> float:
        """:meth:`along_sigma_mm` over the travel since the last pinned fix (inf before one)."""
        return self.along_sigma_mm(self.travel_since_pin_mm)

    def as_dict(self) -> dict:
        """JSON-ready (rounded; an infinite value is None)."""
        out: dict = {}
        for k, v in asdict(self).items():
            if isinstance(v, float):
                v = round(v, 6) if math.isfinite(v) else None
            out[k] = v
        d = self.along_sigma_now_mm
        out["along_sigma_now_mm"] = round(d, 1) if math.isfinite(d) else None
        return out


def compose(steps: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """The motion ``(forward_mm, right_mm, turn_rad)`` of ``steps`` (rows ``rot1, trans,
    rot2``) composed under calibration ``theta`` (scale, drift rad/mm, turn scale), in the
    frame of the start pose."""
    if len(steps) == 0:
        return np.zeros(3)
    t, chord, turn = _corrected(steps, theta)
    return np.array([float(np.dot(t, np.cos(chord))), float(np.dot(t, np.sin(chord))),
                     float(np.sum(turn))])


def _corrected(steps: np.ndarray, theta: np.ndarray) -> tuple[np.ndarray, ...]:
    """Per step under ``theta``: travel (mm), chord bearing from the start heading and turn
    (rad)."""
    s, k, c = float(theta[0]), float(theta[1]), float(theta[2])
    rot1, trans, rot2 = steps[:, 0], steps[:, 1], steps[:, 2]
    r1 = c * rot1 + 0.5 * k * trans
    turn = r1 + c * rot2 + 0.5 * k * trans
    chord = np.concatenate([[0.0], np.cumsum(turn)[:-1]]) + r1
    return s * trans, chord, turn


def _frame_cov(cov_mm2: tuple[float, float, float], heading_rad: float) -> np.ndarray:
    """A map-frame x/y covariance ``(xx, xy, yy)`` in the (forward, right) frame of a heading."""
    xx, xy, yy = cov_mm2
    c = np.array([[xx, xy], [xy, yy]])
    s, co = math.sin(heading_rad), math.cos(heading_rad)
    rot = np.array([[s, co], [co, -s]])  # rows: forward, right in map x/y
    return rot @ c @ rot.T


@dataclass
class _Fix:
    pose: Pose
    cov_mm2: tuple[float, float, float]
    spread_rad: float


class OdometryCalibration:
    """The online estimator: :meth:`predict` per odometry increment, :meth:`update` per filter
    update, :meth:`abort` when the filter is re-initialised."""

    def __init__(self, params: OdometryParams | None = None,
                 step_alphas: tuple[float, float, float, float] | None = None) -> None:
        """``step_alphas``: (α1, α2, α3, α4) of an odometry whose noise is per step (the
        motion model's units: rad²/rad², rad²/m², m²/m², m²/rad²), added to the config's
        per-√m noise in the measurement's covariance."""
        p = params or OdometryParams()
        self.params = p
        self.step_alphas = step_alphas
        self.enabled = bool(p.calibration)
        self.prior = np.array([p.calibration_scale, 0.0, 1.0])
        self.theta = self.prior.copy()
        self.P = np.diag([p.calibration_scale_sigma ** 2,
                          (math.radians(p.calibration_drift_sigma_deg_per_m) / 1000.0) ** 2,
                          p.calibration_turn_scale_sigma ** 2])
        self.used = self.rejected = self.dropped = 0
        self.calibrated_mm = 0.0
        self._start: _Fix | None = None
        self._steps: list[tuple[float, float, float]] = []
        self._travel_mm = 0.0
        self._gate_seen: tuple[int, int] | None = None
        #: the last update's pose moved on by the corrected increments since (a jump check)
        self._dead: Pose | None = None
        self._pinned_run = 0  # consecutive pinned updates
        self._since_pin_mm = math.inf
        #: what became of the last stretch (for logs and tests), and the drops by reason
        self.last_outcome = ""
        self.drop_reasons: dict[str, int] = {}

    # ------------------------------------------------------------------ correction
    def correct(self, delta: OdometryDelta) -> OdometryDelta:
        """The increment as the calibrated odometry sees it (unchanged when disabled)."""
        theta = self.theta  # one read: the localizer's thread replaces it (the daemon's track)
        if not self.enabled or (theta[0] == 1.0 and theta[1] == 0.0 and theta[2] == 1.0):
            return delta  # nothing learned yet (and the prior is exact): the increment as is
        rot1, trans, rot2 = decompose(delta)
        if rot1 == 0.0 and trans == 0.0 and rot2 == 0.0:
            return delta
        s, k, c = theta
        r1 = c * rot1 + 0.5 * k * trans
        r2 = c * rot2 + 0.5 * k * trans
        t = s * trans
        return OdometryDelta(t * math.cos(r1), t * math.sin(r1), float(wrap_angle(r1 + r2)))

    def predict(self, delta: OdometryDelta) -> OdometryDelta:
        """Record the raw increment in the current stretch; returns it corrected."""
        self._since_pin_mm += abs(delta.translation_mm)
        if self.enabled and self._start is not None:
            rot1, trans, rot2 = decompose(delta)
            if rot1 != 0.0 or trans != 0.0 or rot2 != 0.0:
                self._steps.append((rot1, trans, rot2))
                self._travel_mm += abs(trans)
                if self._travel_mm > self.params.calibration_max_stretch_mm:
                    self._drop("stretch too long without a pinned end")
        corrected = self.correct(delta)
        if self._dead is not None:
            self._dead = corrected.apply(self._dead)
        return corrected

    # ------------------------------------------------------------------ learning
    def abort(self, reason: str = "filter re-initialised") -> None:
        """Forget the current stretch (a kidnapping, a recovery, a new start)."""
        if self._start is not None and self._travel_mm > 0:
            self._drop(reason)
        self._start, self._steps, self._travel_mm = None, [], 0.0
        self._gate_seen = self._dead = None
        self._since_pin_mm = math.inf

    def _drop(self, reason: str) -> None:
        self._drop_quiet(reason)
        self._start, self._steps, self._travel_mm = None, [], 0.0

    def _pinned(self, est) -> bool:
        """Localized, a small heading spread, and sure in every direction within 1.5 × the pin
        σ (the stretch's own direction, known at its end, is held to the pin σ itself)."""
        p = self.params
        return (bool(est.localized) and bool(est.hypotheses)
                and math.radians(est.spread_deg) <= math.radians(p.calibration_pin_deg)
                and est.sigma_major_mm <= p.calibration_pin_sigma_mm * 1.5)

    def update(self, est, gate=None) -> bool:
        """One filter update's estimate (after its :meth:`predict`); ``gate`` the filter's
        :class:`~mikes.mcl.gate.JumpGate` (its counters tell a jump). Returns True when a
        stretch ended here was used. Disabled, it only tracks the travel since a pin."""
        if not self.enabled:
            if self._pinned(est):
                self._since_pin_mm = 0.0
            return False
        seen = (gate.switches, gate.rejected) if gate is not None else None
        jumped = seen is not None and self._gate_seen is not None and seen != self._gate_seen
        self._gate_seen = seen
        p = self.params
        # the estimate moved against the odometry since the last update: a recovery, a jump
        if self._dead is not None and math.hypot(
                est.pose.x_mm - self._dead.x_mm,
                est.pose.y_mm - self._dead.y_mm) > p.calibration_jump_mm:
            jumped = True
        self._dead = est.pose
        if jumped:
            self._since_pin_mm = math.inf  # the last pin was another place's
        if self._start is not None and jumped:
            self._drop("the estimate jumped")
        elif self._start is not None and (not est.hypotheses or est.weight < DOUBT_WEIGHT):
            self._drop("no dominant hypothesis")
        if not self._pinned(est):
            self._pinned_run = 0
            return False
        self._pinned_run += 1
        self._since_pin_mm = 0.0
        fix = _Fix(est.pose, tuple(est.cov_mm2), math.radians(est.spread_deg))
        # the first pinned fixes after a featureless stretch still lag toward the odometry's
        # belief: the end is the calibration_pin_updates-th pinned update in a row
        if (self._start is None or self._travel_mm < p.calibration_min_stretch_mm
                or self._pinned_run < p.calibration_pin_updates):
            if self._start is None:
                self._start, self._steps, self._travel_mm = fix, [], 0.0
            return False
        used = self._measure(self._start, fix, np.array(self._steps))
        self._start, self._steps, self._travel_mm = fix, [], 0.0
        return used

    def _measure(self, a: _Fix, b: _Fix, steps: np.ndarray) -> bool:
        p = self.params
        z = _between(a.pose, b.pose)
        chord = math.atan2(z[1], z[0])  # chord direction in a's frame, from forward
        dist = math.hypot(z[0], z[1])
        # both ends must be sure along the chord (the direction the scale is measured in)
        along = [_sigma_dir(_frame_cov(f.cov_mm2, a.pose.heading_rad), chord) for f in (a, b)]
        if max(along) > p.calibration_pin_sigma_mm:
            self._drop_quiet("an end not pinned along the stretch")
            return False
        if dist < 0.5 * p.calibration_min_stretch_mm:
            self._drop_quiet("the stretch ends near its start")
            return False
        # In polar form (chord length, bearing, turn): the scale is measured by the length,
        # which the odometry's random sideways wander hardly changes.
        f0 = _polar(compose(steps, self.theta))
        H = np.empty((3, 3))
        for j, eps in enumerate(_EPS):
            th = self.theta.copy()
            th[j] += eps
            d = _polar(compose(steps, th)) - f0
            d[1:] = wrap_angle(d[1:])
            H[:, j] = d / eps
        r = _polar(z) - f0
        r[1:] = wrap_angle(r[1:])
        u0, u1 = z[0] / dist, z[1] / dist
        J = np.array([[u0, u1, 0.0], [-u1 / dist, u0 / dist, 0.0], [0.0, 0.0, 1.0]])
        R = J @ self._noise(a, b, z, steps) @ J.T
        # the scale may change slowly (tyres, load): process noise over the stretch's travel
        travel_km = float(np.sum(np.abs(steps[:, 1]))) / 1e6
        P = self.P.copy()
        P[0, 0] += (p.calibration_scale_drift_per_km ** 2) * travel_km
        S = H @ P @ H.T + R
        try:
            Sinv = np.linalg.inv(S)
        except np.linalg.LinAlgError:
            self._drop_quiet("singular innovation")
            return False
        d2 = float(r @ Sinv @ r)
        if d2 > p.calibration_gate_chi2:
            self.rejected += 1
            self.last_outcome = f"rejected: misfit {d2:.1f} > {p.calibration_gate_chi2:g}"
            return False
        K = P @ H.T @ Sinv
        theta = self.theta + K @ r
        ikh = np.eye(3) - K @ H
        self.P = ikh @ P @ ikh.T + K @ R @ K.T  # Joseph form: stays symmetric and positive
        lo, hi = self._bounds()
        self.theta = np.clip(theta, lo, hi)
        self.used += 1
        self.calibrated_mm += travel_km * 1e6
        self.last_outcome = f"used: {dist / 1000.0:.1f} m, misfit {d2:.1f}"
        return True

    def _drop_quiet(self, reason: str) -> None:
        self.dropped += 1
        self.last_outcome = f"dropped: {reason}"
        self.drop_reasons[reason] = self.drop_reasons.get(reason, 0) + 1

    def _bounds(self) -> tuple[np.ndarray, np.ndarray]:
        p = self.params
        m = p.calibration_max_scale_error
        k = math.radians(p.calibration_max_drift_deg_per_m) / 1000.0
        return (np.array([self.prior[0] * (1 - m), -k, 1 - m]),
                np.array([self.prior[0] * (1 + m), k, 1 + m]))

    def _noise(self, a: _Fix, b: _Fix, z: np.ndarray, steps: np.ndarray) -> np.ndarray:
        """Covariance of the measured motion ``z`` (in ``a``'s frame) minus the composed one:
        the two fixes (floored) and the odometry's random noise over the stretch."""
        p = self.params
        floor = p.calibration_fix_floor_mm ** 2
        R = np.zeros((3, 3))
        # a's heading error turns the whole frame; b's only the end heading
        for f, j in ((a, np.array([z[1], -z[0], -1.0])), (b, np.array([0.0, 0.0, 1.0]))):
            R[:2, :2] += _frame_cov(f.cov_mm2, a.pose.heading_rad) + floor * np.eye(2)
            R += max(f.spread_rad, math.radians(0.2)) ** 2 * np.outer(j, j)
        R += self._odometry_noise(steps)
        return R

    def _odometry_noise(self, steps: np.ndarray) -> np.ndarray:
        """Covariance of the composed motion from the odometry's random error, each step's
        propagated to the stretch's end (linearised): a step's travel error moves the end along
        that step's chord, a heading error turns everything after it. Per step: travel
        variance ``f²·|t|`` and heading variance ``h²·|t|`` (the config's per-√m figures), plus
        the four-alpha terms of ``step_alphas`` when given (an odometry whose noise is per
        step, e.g. the bench's)."""
        p = self.params
        rot1, trans, rot2 = steps[:, 0], steps[:, 1], steps[:, 2]
        t, chord, _ = _corrected(steps, self.theta)
        fwd = np.cumsum(t * np.cos(chord))
        right = np.cumsum(t * np.sin(chord))
        t_m = np.abs(trans) / 1000.0
        var_t = (p.calibration_travel_noise_frac * 1000.0) ** 2 * t_m
        var_h = math.radians(p.calibration_heading_noise_deg) ** 2 * t_m
        if self.step_alphas is not None:
            a1, a2, a3, a4 = self.step_alphas
            var_t = var_t + 1e6 * (a3 * t_m ** 2 + a4 * (rot1 ** 2 + rot2 ** 2))
            var_h = var_h + a1 * (rot1 ** 2 + rot2 ** 2) + 2.0 * a2 * t_m ** 2
        u = np.column_stack([np.cos(chord), np.sin(chord), np.zeros(len(t))])
        g = np.column_stack([-(right[-1] - right), fwd[-1] - fwd, np.ones(len(t))])
        return (u * var_t[:, None]).T @ u + (g * var_h[:, None]).T @ g

    # ------------------------------------------------------------------ reading out
    @property
    def scale(self) -> float:
        return float(self.theta[0])

    @property
    def scale_sigma(self) -> float:
        return math.sqrt(max(float(self.P[0, 0]), 0.0))

    def along_sigma_mm(self, distance_mm: float) -> float:
        """:meth:`CalibrationFigure.along_sigma_mm` of the current figure."""
        return self.figure().along_sigma_mm(distance_mm)

    def figure(self) -> CalibrationFigure:
        sd = np.sqrt(np.maximum(np.diag(self.P), 0.0))
        k = 1000.0 * 180.0 / math.pi  # rad/mm → deg/m
        return CalibrationFigure(
            scale=float(self.theta[0]), scale_sigma=float(sd[0]),
            drift_deg_per_m=float(self.theta[1]) * k, drift_sigma_deg_per_m=float(sd[1]) * k,
            turn_scale=float(self.theta[2]), turn_scale_sigma=float(sd[2]),
            stretches_used=self.used, stretches_rejected=self.rejected,
            stretches_dropped=self.dropped, calibrated_m=self.calibrated_mm / 1000.0,
            travel_noise_frac=self.params.calibration_travel_noise_frac,
            travel_since_pin_mm=self._since_pin_mm)


def _polar(v: np.ndarray) -> np.ndarray:
    """``(forward, right, turn)`` → ``(chord length, chord bearing, turn)``."""
    return np.array([math.hypot(v[0], v[1]), math.atan2(v[1], v[0]), v[2]])


def _between(a: Pose, b: Pose) -> np.ndarray:
    d = OdometryDelta.between(a, b)
    return np.array([d.forward_mm, d.right_mm, d.turn_rad])


def _sigma_dir(cov2: np.ndarray, angle: float) -> float:
    """σ along ``angle`` (from forward toward right) of a (forward, right) covariance."""
    u = np.array([math.cos(angle), math.sin(angle)])
    return math.sqrt(max(float(u @ cov2 @ u), 0.0))
