"""The particle filter: composes motion, sensor, compass, resampling, KLD and the estimate.

Augmented MCL (Probabilistic Robotics table 8.3, the thesis's algorithm 3): short- and long-term
averages ``w_fast``/``w_slow`` of the measurement likelihood; when the short-term one drops
below the long-term one (the robot was kidnapped, or converged to a wrong place), each resampled
particle is replaced with probability ``max(0, 1 − w_fast/w_slow)`` (capped by
``injection_max_fraction``) by a random one: uniform over the corridor, heading from the compass
when there is a reading. The likelihood averaged is the per-beam geometric mean
``exp(log p(z|x) / B)``, so it does not depend on how many beams an update used.

Particles outside the corridor get zero weight. If every weight is zero (all particles outside,
or a scan that nothing explains), the weights fall back to uniform (as nav2's ``pf.c``) and the
count is kept in :attr:`Mcl.zero_weight_updates`.

Typical use (the daemon, the experiments)::

    mcl = Mcl(bmap, config.mcl, config.robot, np.random.default_rng(config.seed))
    mcl.init_global(compass_deg=status.compass_deg)      # or mcl.init_pose(pose)
    # for every scan, in time order: first every status line up to the scan's time ...
    odometry.update(status)
    # ... then the odometry increment since the previous scan, and the scan itself
    mcl.predict(OdometryDelta.between(odom_pose_at_previous_scan, odometry.pose))
    mcl.update(scan, compass_deg=status.compass_deg)     # False: skipped (robot did not move)
    est = mcl.estimate()  # est.localized → est.pose (at scan.t_s) is trustworthy

The scan is de-skewed with the increment given to ``predict`` since the previous scan
(``deskew``), so feed ``predict`` with the odometry *at the scan's time stamp*.
"""

from __future__ import annotations

import dataclasses
import logging
import math

import numpy as np

from mikes.geometry import Pose, wrap_angle
from mikes.mcl.ahead import DrawAhead
from mikes.mcl.compass import CompassModel
from mikes.mcl.estimate import Estimate, Hypothesis, estimate, hypotheses
from mikes.mcl.gate import JumpGate
from mikes.mcl.kld import bin_labels, keeps_minimum, kld_count
from mikes.mcl.lookalike import LookalikeTable
from mikes.mcl.motion import DifferentialMotionModel
from mikes.mcl.resample import should_resample, systematic
from mikes.mcl.rivals import Rivals
from mikes.mcl.sensor import (
    BeamModel,
    Beams,
    LikelihoodFieldModel,
    refined_distance_field,
    select_beams,
)
from mikes.odometry import OdometryDelta
from mikes.params import MclParams, RobotParams
from mikes.records import Scan

log = logging.getLogger(__name__)


class CorridorMask:
    """Vectorised "inside the corridor" on a raster (the distance field's cells) with a ring."""

    def __init__(self, inside: np.ndarray, cell_mm: float,
                 origin_mm: tuple[float, float] = (0.0, 0.0)) -> None:
        rows, cols = inside.shape
        padded = np.zeros((rows + 2, cols + 2), dtype=bool)
        padded[1:-1, 1:-1] = inside
        self.flat = padded.ravel()
        self.rows, self.cols, self.cell_mm = rows, cols, float(cell_mm)
        self.origin_mm = origin_mm

    @classmethod
    def from_map(cls, bmap, cell_mm: float, shape: tuple[int, int],
                 origin_mm: tuple[float, float] = (0.0, 0.0)) -> CorridorMask:
        rows, cols = shape
        xs = origin_mm[0] + (np.arange(cols) + 0.5) * cell_mm
        ys = origin_mm[1] + (np.arange(rows) + 0.5) * cell_mm
        gx, gy = np.meshgrid(xs, ys)
        inside = np.asarray(bmap.contains(gx.ravel(), gy.ravel()), dtype=bool).reshape(shape)
        return cls(inside, cell_mm, origin_mm)

    @property
    def inside(self) -> np.ndarray:
        return self.flat.reshape(self.rows + 2, self.cols + 2)[1:-1, 1:-1]

    def contains(self, x_mm: np.ndarray, y_mm: np.ndarray) -> np.ndarray:
        ix = np.floor((np.asarray(x_mm) - self.origin_mm[0]) / self.cell_mm) + 1
        iy = np.floor((np.asarray(y_mm) - self.origin_mm[1]) / self.cell_mm) + 1
        ix = np.clip(ix, 0, self.cols + 1).astype(np.int64)
        iy = np.clip(iy, 0, self.rows + 1).astype(np.int64)
        return self.flat[iy * (self.cols + 2) + ix]


class Mcl:
    """Monte Carlo localization on a :class:`~mikes.mapmodel.BuildingMap`.

    ``bmap`` needs ``distance`` (a DistanceField: ``values_mm``, ``cell_mm``), ``contains``,
    ``sample_free``, ``walls_mm`` and ``glass_door_mask``. ``rng`` is the only randomness.
    ``field`` is a precomputed :func:`~mikes.mcl.sensor.refined_distance_field` of ``bmap``
    (building it takes a fraction of a second; experiments share one over many runs).
    """

    def __init__(self, bmap, params: MclParams, robot: RobotParams,
                 rng: np.random.Generator, field: tuple | None = None) -> None:
        self.bmap = bmap
        self.params = params
        self.robot = robot
        self.rng = rng
        walls = np.asarray(bmap.walls_mm, dtype=np.float64).reshape(-1, 4)
        glass_mask = np.asarray(getattr(bmap, "glass_door_mask", np.zeros(len(walls), bool)),
                                dtype=bool)
        if glass_mask.shape != (len(walls),):
            glass_mask = np.zeros(len(walls), dtype=bool)
        self.glass_segments = walls[glass_mask]
        if field is None:
            field = refined_distance_field(bmap)
        values, cell, origin = field
        self.corridor = CorridorMask.from_map(bmap, cell, values.shape, origin)
        if params.sensor_model == "beam":
            self.sensor = BeamModel(walls, params, glass_mask)
        else:
            self.sensor = LikelihoodFieldModel(values, cell, params, origin,
                                               corridor=self.corridor.inside,
                                               glass_segments_mm=self.glass_segments)
        self.motion = DifferentialMotionModel(params)
        self.compass = CompassModel(params)
        self.particles = np.zeros((0, 3))
        self.weights = np.zeros(0)
        self.w_slow = 0.0
        self.w_fast = 0.0
        self.t_s: float | None = None
        self.updates = 0
        self.resamples = 0
        self.injected_total = 0
        self.zero_weight_updates = 0
        self.tempered_updates = 0
        self._since_update_mm = 0.0
        self._since_update_rad = 0.0
        self._needs_update = True
        self._last_compass: float | None = None
        self._localized = False
        self._fine = False
        self._coarse_last = True  # the last update used the coarse model (or none was made)
        #: Share of the last update's beams that the strongest hypothesis explains (endpoint
        #: within two hit sigmas of a wall); a look-alike explains fewer than the true place.
        self.inlier_fraction = 0.0
        self._estimate: Estimate | None = None
        #: Keeps the chosen hypothesis against hops to look-alike places (mcl/gate.py).
        self.gate = JumpGate(params.jump_gate_mm, params.jump_gate_confirm,
                             params.commit_min_inliers)
        self._last_scan_t: float | None = None
        self._since_scan = OdometryDelta()
        #: Look-alike places kept against the strongest one until the scans decide
        #: (mcl/rivals.py); while one lives the sharp model is not entered.
        self.rivals = Rivals(params)
        #: Commitments held off because a place along the corridor came close (mcl/rivals.py).
        self.challenged = 0
        #: ... and because a far look-alike of the place fitted as well (mcl/lookalike.py).
        self.lookalike_held = 0
        #: ... and because the compass pointed elsewhere (``commit_max_compass_deg``).
        self.compass_refused = 0
        self._compass_inject = False  # the next resampling injects its most random particles
        #: Kidnappings noticed (the held place's share of explained beams fell at once and
        #: stayed down, :meth:`_kidnapped`) and the random particles their re-spreads put in.
        self.respreads = 0
        self.respread_particles = 0
        self._inlier_level: float | None = None  # the held place's recent share (a mean)
        self._drop_run = 0  # updates in a row with the share far below that level
        self._held_last = False  # the last update was localized or tracking the chosen place
        self._respread = False  # the next resampling re-spreads the cloud
        self._held_place = False  # a place was held since the start: a commitment is a re-find
        self._start_switches = 0  # the gate's switches at the start (a given place is no find)
        self._top_pose: Pose | None = None  # the last update's strongest place
        self.last_beams: Beams | None = None  # the beams the last update weighed
        # localized updates in a row at the chosen place that passed the probe, and the gate's
        # switch count when it was chosen
        self._vouched = 0
        self._vouched_switch = -1
        #: Leave an update's resampling for :meth:`finish_update` (the daemon publishes the
        #: estimate first: it is read from the weighted particles, before the resampling, which
        #: only prepares the next update). The same random numbers in the same order.
        self.defer_resampling = False
        self._resample_pending = False
        #: (the weights, their log) computed by draw_ahead for the next update
        self._logw_ahead: tuple[np.ndarray, np.ndarray] | None = None

    # ---------------------------------------------------------------- initialisation
    def _random_particles(self, n: int, compass_deg: float | None) -> np.ndarray:
        out = np.empty((n, 3))
        out[:, :2] = self.bmap.sample_free(n, self.rng)
        use = compass_deg if self.params.compass_enabled else None
        out[:, 2] = self.compass.sample(n, use, self.rng)
        return out

    def _reset_state(self) -> None:
        n = self.particles.shape[0]
        self.weights = np.full(n, 1.0 / n)
        self.w_slow = self.w_fast = 0.0
        self._needs_update = True
        self._localized = False
        self._fine = False
        self._coarse_last = True
        self._estimate = None
        self._top_pose = None
        self._vouched, self._vouched_switch = 0, -1
        self._compass_inject = False
        self._inlier_level, self._drop_run, self._respread = None, 0, False
        self._held_last = False
        self.rivals.reset()
        self._held_place = False
        self._start_switches = self.gate.switches

    def init_global(self, compass_deg: float | None = None, n: int | None = None) -> None:
        """Particles uniform over the corridor; headings from the compass reading if given
        (the mixture keeps some uniform), else uniform."""
        self.finish_update()  # (its random numbers drawn as they were)
        n = n or self.params.particles_max
        self._last_compass = compass_deg
        self.particles = self._random_particles(n, compass_deg)
        self._reset_state()
        self.gate.reset()

    def init_pose(self, pose: Pose, spread_mm: float | None = None,
                  spread_deg: float | None = None, n: int | None = None) -> None:
        """Particles Gaussian around ``pose`` (spreads default to init_spread_mm/_deg)."""
        self.finish_update()  # (its random numbers drawn as they were)
        p = self.params
        n = n or p.particles_min
        s_mm = p.init_spread_mm if spread_mm is None else spread_mm
        s_rad = math.radians(p.init_spread_deg if spread_deg is None else spread_deg)
        noise = self.rng.standard_normal((n, 3))
        self.particles = np.column_stack([
            pose.x_mm + s_mm * noise[:, 0],
            pose.y_mm + s_mm * noise[:, 1],
            wrap_angle(pose.heading_rad + s_rad * noise[:, 2]),
        ])
        self._reset_state()
        self._held_place = True
        self.gate.reset(pose)

    # ---------------------------------------------------------------- filter steps
    def finish_update(self) -> None:
        """The resampling of the last update, when :attr:`defer_resampling` left it for
        later (the next :meth:`predict` or :meth:`update` runs it first otherwise)."""
        if self._resample_pending:
            self._resample_pending = False
            self.resample()

    def draw_ahead(self) -> None:
        """Draw the next :meth:`predict`'s motion noise now (the daemon: after the publish, while
        it waits for the next scan), so that the update's path does not: the same random
        numbers in the same order (mcl/ahead.py). Nothing while a resampling is pending."""
        n = self.particles.shape[0]
        if self._resample_pending or not n:
            return
        if not isinstance(self.rng, DrawAhead):
            self.rng = DrawAhead(self.rng)
        self.rng.ahead((3, n))
        # ... and the log of the weights, which the next update starts from (a prediction
        # moves the particles, not their weights)
        if self._logw_ahead is None or self._logw_ahead[0] is not self.weights:
            self._logw_ahead = (self.weights, np.log(np.maximum(self.weights, 1e-300)))

    def predict(self, delta: OdometryDelta) -> None:
        """Move the particles by an odometry increment (robot frame) with motion noise."""
        self.finish_update()
        self._since_scan = self._since_scan.then(delta)
        if self.particles.shape[0] == 0:
            return
        self.motion.sample(self.particles, delta, self.rng)
        self.gate.predict(delta)
        self.rivals.predict(delta)
        self._estimate = None
        self._since_update_mm += delta.translation_mm
        self._since_update_rad += abs(delta.turn_rad)

    def beams(self, scan: Scan) -> Beams:
        """The beams of ``scan`` an update would use (de-skewed with the odometry's motion
        since the previous scan, when ``deskew`` and a previous scan exist)."""
        motion = None
        if self.params.deskew and self._last_scan_t is not None:
            period = scan.t_s - self._last_scan_t
            # Without the sweep's own duration the sweep is taken to fill the period, which
            # only holds for a lidar that spins at the scan rate (not over long gaps).
            if period > 0.0 and (scan.duration_s is not None or period < 1.0):
                d = self._since_scan
                motion = (d.forward_mm, d.right_mm, d.turn_rad, period)
        return select_beams(scan, self.params, self.robot,
                            include_max=self.params.sensor_model == "beam", motion=motion)

    def _scan_seen(self, scan: Scan) -> None:
        self._last_scan_t = scan.t_s
        self._since_scan = OdometryDelta()

    def update(self, scan: Scan, compass_deg: float | None = None, force: bool = False) -> bool:
        """Weigh the particles by ``scan`` (and the compass), resample when the ESS drops.

        Skipped (returns False) until the robot moved ``update_min_travel_mm`` or turned
        ``update_min_turn_deg`` since the last update (``update_min_travel_localized_mm`` and
        ``update_min_turn_localized_deg`` while the last update left it localized), unless
        ``force`` or nothing was updated since initialisation.
        """
        p = self.params
        if self.particles.shape[0] == 0:
            raise RuntimeError("Mcl.update before init_global/init_pose")
        self.finish_update()
        # Tracking a known place needs fewer updates than finding it (global localization,
        # a kidnapping noticed): the localized thresholds apply while the last update's
        # estimate was localized.
        travel_mm, turn_deg = ((p.update_min_travel_localized_mm, p.update_min_turn_localized_deg)
                               if self._localized else
                               (p.update_min_travel_mm, p.update_min_turn_deg))
        moved = (self._since_update_mm >= travel_mm
                 or math.degrees(self._since_update_rad) >= turn_deg)
        if not (force or moved or self._needs_update or self._unexplained(scan)):
            self._scan_seen(scan)
            return False
        self._needs_update = False
        self._since_update_mm = self._since_update_rad = 0.0
        self.t_s = scan.t_s
        self._last_compass = compass_deg
        beams = self.beams(scan)
        self.last_beams = beams
        self._scan_seen(scan)
        coarse = isinstance(self.sensor, LikelihoodFieldModel) and not self._fine
        if isinstance(self.sensor, LikelihoodFieldModel):
            self.sensor.coarse = coarse
        # the headings' sines and cosines: the sensor model and the clustering both use them
        headings = np.ascontiguousarray(self.particles[:, 2])
        sin_cos = np.sin(headings), np.cos(headings)
        if isinstance(self.sensor, LikelihoodFieldModel):
            ll_scan = self.sensor.log_likelihood(self.particles, beams, sin_cos=sin_cos)
        else:
            ll_scan = self.sensor.log_likelihood(self.particles, beams)
        inside = self.corridor.contains(self.particles[:, 0], self.particles[:, 1])
        # Beams are not independent: the exponent stands for the share of independent ones.
        # The coarse model's sigmas are global_sigma_scale times wider, so one pose error moves
        # that many more neighbouring endpoints alike: its exponent is that much smaller (and
        # a sparse global cloud does not lock onto the first look-alike that fits).
        exponent = p.likelihood_exponent
        if isinstance(self.sensor, LikelihoodFieldModel) and not self._fine:
            exponent /= p.global_sigma_scale
        ll = exponent * ll_scan
        if p.compass_enabled and compass_deg is not None:
            ll += p.compass_update_exponent * self.compass.log_likelihood(
                self.particles[:, 2], compass_deg)
        ll[~inside] = -np.inf
        # Augmented MCL: weighted mean of the per-beam geometric-mean likelihood.
        if len(beams):
            q = np.exp(ll_scan / len(beams))
            q[~inside] = 0.0
            w_avg = float(np.dot(self.weights, q))
            if self.w_slow <= 0.0:
                self.w_slow = self.w_fast = w_avg
            else:
                self.w_slow += p.alpha_slow * (w_avg - self.w_slow)
                self.w_fast += p.alpha_fast * (w_avg - self.w_fast)
        ahead, self._logw_ahead = self._logw_ahead, None
        logw = (ahead[1] if ahead is not None and ahead[0] is self.weights
                else np.log(np.maximum(self.weights, 1e-300)))
        scaled, weights = self._tempered(logw, ll)  # (weights: of logw + ll, when untempered)
        if weights is None:
            logw += scaled
            top = float(np.max(logw))
            if not np.isfinite(top):
                self.zero_weight_updates += 1
                log.warning("mcl: every particle has zero weight; weights reset to uniform")
                weights = np.full(self.particles.shape[0], 1.0 / self.particles.shape[0])
            else:
                w = np.exp(logw - top)
                weights = w / w.sum()
        self.weights = weights
        self.updates += 1
        # The estimate is read from the weighted posterior, before resampling and roughening
        # blur it (and it is what the next resampling's particle count depends on).
        # (while unsure, more hypotheses are sought: the look-alikes become rivals)
        raw = estimate(self.particles, self.weights, p, self.t_s,
                       k=2 if self._fine else 2 + p.rivals_max, sin_cos=sin_cos)
        # Certainty is only claimed from an update weighed with the sharp model: the coarse
        # one's posterior is smoothed by design, and a sparse global cloud that collapsed onto
        # one place under it has not yet been checked at the resolution the claim needs.
        self._coarse_last = coarse
        if isinstance(self.sensor, LikelihoodFieldModel) and raw.hypotheses:
            top = raw.pose
            self.inlier_fraction = self.sensor.inlier_fraction(
                np.array([top.x_mm, top.y_mm, top.heading_rad]), beams)
        if raw.localized and (coarse or self.inlier_fraction < p.localized_min_inliers):
            raw = dataclasses.replace(raw, localized=False)
        self._respread = self._respread or self._kidnapped(raw.pose, beams)
        self._localized = raw.localized
        compact = (raw.weight >= p.localized_min_weight
                   and raw.sigma_major_mm <= p.fine_max_spread_mm)
        # Entering the sharp model decides between the hypotheses: under it the one with more
        # particles nearly always holds the best-placed ones, so its share runs to 1 whatever
        # the scan says. That is only right once no rival is left that explains the scan as
        # well (a look-alike stretch); until then the coarse model keeps both alive and lets
        # the scans decide. Once sharp, a compact top hypothesis keeps it (tracking).
        swap = None
        if self._fine or not isinstance(self.sensor, LikelihoodFieldModel):
            self.rivals.reset()
        else:
            swap = self.rivals.observe(self.sensor, self.corridor, raw.hypotheses, beams,
                                       self.rng)
        if swap is not None:
            # The scans favoured a rival over the strongest place: its particles move there
            # (mcl/rivals.py), and this update's estimate is read again from them. The sharp
            # model is not entered on it: the next update weighs the moved cloud first.
            self.rivals.carry(self.particles, *swap)
            raw = estimate(self.particles, self.weights, p, self.t_s, k=2 + p.rivals_max)
            raw = dataclasses.replace(raw, localized=False)
            self._localized = compact = False
            if raw.hypotheses:
                top = raw.pose
                self.inlier_fraction = self.sensor.inlier_fraction(
                    np.array([top.x_mm, top.y_mm, top.heading_rad]), beams)
        self._fine = compact and (self._fine or not (self.rivals or self._rival(raw, beams)))
        unvouched = raw.localized and self._unvouched(raw.pose)
        if unvouched and self._compass_disagrees(raw.pose, compass_deg):
            # A turned copy of the place (after a kidnapping the old cloud's headings carry
            # over): the compass's small weight per update does not outvote the scans, so it
            # vetoes the commitment, and random particles headed by it look for the place.
            self.compass_refused += 1
            self._compass_inject = True
            raw = self._hold_off(raw)
        elif unvouched:
            # A commitment must also beat the places along its corridor that the cloud has no
            # particles at: one that comes close is kept as a rival, back under the coarse
            # model, until the scans tell the two apart.
            rival = self.rivals.challenger(self.sensor, self.corridor, raw.pose, beams,
                                           self.rng)
            alike = []
            if rival is None and self._lookalike_due(raw.pose):
                # ... and the map's far copies of the place (the lab's two wings)
                alike = LookalikeTable.of(self.bmap, p.range_max_mm).challengers(
                    self.sensor, self.corridor, raw.pose, beams, p)
                self.lookalike_held += bool(alike)
                rival = alike[0] if alike else None
            if rival is not None:
                for other in alike[1:]:
                    self.rivals.add(raw.pose, other)
                self.rivals.add(raw.pose, rival)
                self.challenged += 1
                raw = self._hold_off(raw)
            else:
                self._vouched += 1
        self._top_pose = raw.pose if raw.hypotheses else None
        est = self.gate.filter(raw, inliers=self.inlier_fraction)
        self._held_place = self._held_place or est.localized
        self._held_last = est.localized or self._tracking()
        if self._respread or should_resample(self.weights, p.resample_ess_ratio):
            if self.defer_resampling:
                self._resample_pending = True
            else:
                self.resample()
        self._estimate = est  # resampling redraws the same posterior
        return True

    #: Smoothing of the held place's recent share of explained beams (:meth:`_kidnapped`):
    #: about the last five localized updates.
    INLIER_LEVEL_ALPHA = 0.2

    def _kidnapped(self, top: Pose, beams: Beams) -> bool:
        """Whether this update's scan says the robot was carried off: the chosen place, held
        by the last update (localized or tracking; and through a run of low updates that
        followed), explains ``respread_drop`` less of the scan than its own recent level, on
        ``respread_confirm`` updates in a row. A tracked place explains its scans steadily; a
        kidnapping drops the share at once and for good, while a person or a box in view drops
        it partly and for a few scans. Costs ~nothing: while the strongest place ``top`` is the
        chosen one its share is the update's :attr:`inlier_fraction`; only when another place
        took the weight is the chosen one's share computed (one pose)."""
        p = self.params
        held = self.gate.pose
        if (p.respread_drop <= 0.0 or held is None or not (self._held_last or self._drop_run)
                or not isinstance(self.sensor, LikelihoodFieldModel)):
            self._inlier_level, self._drop_run = None, 0
            return False
        share = self.inlier_fraction
        if math.hypot(top.x_mm - held.x_mm, top.y_mm - held.y_mm) > self.gate.jump_mm:
            share = self.sensor.inlier_fraction(
                np.array([held.x_mm, held.y_mm, held.heading_rad]), beams)
        level = self._inlier_level
        if level is not None and share < level - p.respread_drop:
            self._drop_run += 1
            if self._drop_run < p.respread_confirm:
                return False
            self._inlier_level, self._drop_run = None, 0
            return True
        self._drop_run = 0
        self._inlier_level = share if level is None else (
            level + self.INLIER_LEVEL_ALPHA * (share - level))
        return False

    def _respread_cloud(self) -> None:
        """A kidnapping noticed (:meth:`_kidnapped`): the cloud becomes a global start's
        (``particles_max``, uniform over the corridor, headings from the compass), keeping
        ``particles_min`` drawn from the held place (were the drop clutter after all, it
        wins again on the next scans). The search runs under the coarse model, the old
        place's rivals forgotten; the chosen place stays, so the new one is a far jump that the
        gate, the probe and the look-alike test must vouch for."""
        p = self.params
        keep = min(p.particles_min, p.particles_max)
        kept = self.particles[systematic(self.weights, keep, self.rng)]
        fresh = self._random_particles(p.particles_max - keep, self._last_compass)
        self.particles = np.vstack([kept, fresh])
        self.weights = np.full(self.particles.shape[0], 1.0 / self.particles.shape[0])
        self.respreads += 1
        self.respread_particles += fresh.shape[0]
        self.resamples += 1
        self._respread = self._compass_inject = False
        self._fine = False
        self.rivals.reset()

    def _hold_off(self, raw: Estimate) -> Estimate:
        """A commitment refused (a rival, the compass): not localized, back under the coarse
        model, and the place's run of vouched updates starts again."""
        self._fine = False
        self._localized = False
        self._vouched = 0
        return dataclasses.replace(raw, localized=False)

    def _compass_disagrees(self, pose: Pose, compass_deg: float | None) -> bool:
        """Whether the compass reading points more than ``commit_max_compass_deg`` away from
        ``pose``'s heading (never without a compass or a reading)."""
        p = self.params
        if not p.compass_enabled or compass_deg is None or p.commit_max_compass_deg >= 180.0:
            return False
        off = wrap_angle(self.compass.map_heading(compass_deg) - pose.heading_rad)
        return abs(float(off)) > math.radians(p.commit_max_compass_deg)

    def _committing(self, pose: Pose) -> bool:
        """Whether the jump gate would count a localized estimate at ``pose`` toward a
        commitment: nothing chosen yet, or a place farther than ``jump_gate_mm`` from it."""
        chosen = self.gate.pose
        return (isinstance(self.sensor, LikelihoodFieldModel) and self.gate.jump_mm > 0
                and (chosen is None or math.hypot(pose.x_mm - chosen.x_mm,
                                                  pose.y_mm - chosen.y_mm) > self.gate.jump_mm))

    def _unvouched(self, pose: Pose) -> bool:
        """Whether a localized estimate at ``pose`` must still pass the probe along its
        corridor (:meth:`Rivals.challenger`): it is a commitment (:meth:`_committing`), or the
        chosen place has not yet passed it on ``jump_gate_confirm`` localized updates in a row
        since it was chosen (the gate also takes a far place while the filter is unsure)."""
        if not isinstance(self.sensor, LikelihoodFieldModel) or self.gate.jump_mm <= 0:
            return False
        if self._committing(pose):
            if self.gate.pose is None:  # the first place: its commitment's updates count
                self._vouched_switch = self.gate.switches
            return True
        if self._vouched_switch != self.gate.switches:
            self._vouched_switch, self._vouched = self.gate.switches, 0
        return self._vouched < self.gate.confirm

    def _lookalike_due(self, pose: Pose) -> bool:
        """Whether a commitment to ``pose`` is tested against the map's far look-alikes of
        its place (``lookalike_test``): always, or a place found after one was held (a
        kidnapping, a re-spread: the cloud that finds the new place is thin, and the first
        copy it lands on wins): a far jump, or a place the gate took by one. The place given
        to :meth:`init_pose` is not a find."""
        mode = self.params.lookalike_test
        return mode == "always" or (
            mode == "after_kidnap" and self._held_place
            and (self._committing(pose) or self.gate.switches != self._start_switches))

    def _tracking(self) -> bool:
        """Whether the last update's strongest place is the chosen one and explains
        ``localized_min_inliers`` of the scan: then the look-alikes are kept as rivals (each
        with its own particles) and a full global cloud is not needed, even while not
        localized. Finding a place (a global start, a kidnapping) is not tracking."""
        top = self._top_pose
        return (top is not None and not self._committing(top)
                and self.inlier_fraction >= self.params.localized_min_inliers)

    def _unexplained(self, scan: Scan) -> bool:
        """While localized, whether the chosen place explains fewer than
        ``localized_min_inliers`` of ``scan``'s beams: the robot may have been carried off
        (kidnapped), and the update that says so must not wait for the travel threshold."""
        pose = self.gate.pose
        if (not self._localized or pose is None
                or not isinstance(self.sensor, LikelihoodFieldModel)):
            return False
        fraction = self.sensor.inlier_fraction(
            np.array([pose.x_mm, pose.y_mm, pose.heading_rad]), self.beams(scan))
        return fraction < self.params.localized_min_inliers

    def _rival(self, raw: Estimate, beams: Beams) -> bool:
        """Whether the second hypothesis holds ``fine_rival_min_weight`` and explains
        ``commit_min_inliers`` of the scan from its own pose."""
        if len(raw.hypotheses) < 2 or not isinstance(self.sensor, LikelihoodFieldModel):
            return False
        second = raw.hypotheses[1]
        if second.weight < self.params.fine_rival_min_weight:
            return False
        pose = np.array([second.pose.x_mm, second.pose.y_mm, second.pose.heading_rad])
        return self.sensor.inlier_fraction(pose, beams) >= self.params.commit_min_inliers

    def _tempered(self, logw: np.ndarray, ll: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray | None]:
        """``ll`` scaled down (tempered) just enough that the weighted set keeps an effective
        sample size of ``min_ess_fraction``·N: a scan sharper than the particles can represent
        (a long step, a big turn) must not put all the weight on one particle, which would then
        look like certainty (a spread of millimetres) at whatever pose it happens to be.
        With ``ll`` itself, also the normalised weights of ``logw + ll`` (its test computed
        them: the same values as the update would)."""
        floor = self.params.min_ess_fraction * ll.shape[0]
        if floor <= 1.0 or not np.isfinite(ll).any():
            return ll, None
        whole: list = []

        def ess_of(beta: float) -> float:
            z = logw + beta * ll
            z -= np.max(z)
            w = np.exp(z)
            s1 = w.sum()
            if beta == 1.0:
                whole.append((w, s1))
            return float(s1 * s1 / np.dot(w, w))

        if ess_of(1.0) >= floor:
            w, s1 = whole[0]
            w /= s1
            return ll, w
        lo, hi = 0.0, 1.0
        for _ in range(12):
            mid = 0.5 * (lo + hi)
            if ess_of(mid) >= floor:
                lo = mid
            else:
                hi = mid
        self.tempered_updates += 1
        with np.errstate(invalid="ignore"):
            return np.where(np.isfinite(ll), lo * ll, -np.inf), None

    def injection_probability(self) -> float:
        """Augmented MCL's ``max(0, 1 − w_fast/w_slow)``, or, when larger, how far the strongest
        hypothesis falls short of explaining ``localized_min_inliers`` of the scan (w_slow only
        knows the past: a filter that converged to a wrong place from a uniform start never
        sees its likelihood drop); capped by injection_max_fraction."""
        p = self.params
        if not p.augmented:
            return 0.0
        drop = 1.0 - self.w_fast / self.w_slow if self.w_slow > 0.0 else 0.0
        miss = 0.0
        if p.localized_min_inliers > 0 and self.updates:
            miss = 1.0 - self.inlier_fraction / p.localized_min_inliers
            # A drop while the strongest hypothesis still explains the scan is clutter (people,
            # an opened door, a dark surface), not a kidnapping: a robot carried elsewhere
            # leaves a scan its old place does not explain. Injecting then only scatters a
            # filter that was right.
            if miss <= 0.0:
                drop = 0.0
        if self._compass_inject:  # the compass refused a commitment: look elsewhere
            return p.injection_max_fraction
        return min(max(0.0, drop, miss), p.injection_max_fraction)

    def resample(self) -> None:
        """Low-variance resampling to a KLD-chosen count, with augmented-MCL injection."""
        p = self.params
        if self._respread:
            self._respread_cloud()
            return
        lo = (p.particles_min if self._localized or self._tracking()
              else max(p.particles_min, p.particles_min_unlocalized))
        # KLD on a stream of candidate draws: start at twice what is needed now and double
        # only while the test wants more (a converged filter never draws particles_max).
        m = min(p.particles_max, 2 * max(lo, self.particles.shape[0]))
        labels, n_labels = bin_labels(self.particles, p)  # the draws' bins: their particles'
        while True:
            if m > lo and keeps_minimum(labels, n_labels, p, lo):
                # The test keeps ``lo`` whatever the draws are: the same random numbers are
                # drawn (systematic's offset, the permutation), the draws are not looked at.
                self.rng.random()
                self.rng.permutation(m)
                n = min(lo, p.particles_max)
                break
            draws = self.rng.permutation(systematic(self.weights, m, self.rng))
            n = kld_count(None, p, lo, labels=(labels[draws], n_labels))
            if n < m or m >= p.particles_max:
                break
            m = min(p.particles_max, 2 * m)
        new = self.particles[systematic(self.weights, n, self.rng)]
        # Roughening (the thesis's "noise every new hypothesis"): copies of one particle spread
        # out, so the filter can refine even while the robot stands still.
        scale = 1.0 if self._fine else p.global_sigma_scale
        if p.roughening_mm > 0 or p.roughening_deg > 0:
            jitter = self.rng.standard_normal((n, 3))
            new[:, 0] += scale * p.roughening_mm * jitter[:, 0]
            new[:, 1] += scale * p.roughening_mm * jitter[:, 1]
            new[:, 2] = wrap_angle(new[:, 2] + scale * math.radians(p.roughening_deg)
                                   * jitter[:, 2])
        p_inj = self.injection_probability()
        self._compass_inject = False
        n_inj = int(self.rng.binomial(n, p_inj)) if p_inj > 0 else 0
        if n_inj:
            where = self.rng.choice(n, n_inj, replace=False)
            new[where] = self._random_particles(n_inj, self._last_compass)
            self.injected_total += n_inj
        if self.rivals and not self._fine:
            self.rivals.keep_alive(new, self.rng)
        self.particles = new
        self.weights = np.full(n, 1.0 / n)
        self.resamples += 1

    # ---------------------------------------------------------------- reading out
    def estimate(self) -> Estimate:
        """The chosen hypothesis, its spread and whether the robot is localized.

        After an update: the weighted posterior's strongest hypothesis, through the jump gate
        (a far look-alike is reported only once it has stayed the strongest; until then the
        chosen one is, not localized). After a prediction: the same, from the moved particles.
        """
        if self._estimate is None:
            raw = estimate(self.particles, self.weights, self.params, self.t_s)
            if raw.localized and (self._coarse_last
                                  or self.inlier_fraction < self.params.localized_min_inliers):
                raw = dataclasses.replace(raw, localized=False)
            self._estimate = self.gate.filter(raw, step=False)
        return self._estimate

    @property
    def strongest_pose(self) -> Pose | None:
        """The last update's strongest place, before the jump gate (None before any)."""
        return self._top_pose

    @property
    def fine(self) -> bool:
        """Whether the next update weighs the cloud with the sharp model (not finding a place)."""
        return self._fine

    def raw_estimate(self) -> Estimate:
        """The filter's strongest hypothesis, without the jump gate."""
        return estimate(self.particles, self.weights, self.params, self.t_s)

    def hypotheses(self, k: int = 5) -> list[Hypothesis]:
        """The ``k`` strongest hypotheses (for pictures and experiment 6.1.3)."""
        return hypotheses(self.particles, self.weights, self.params, k=k)
