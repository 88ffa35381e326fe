"""Look-alike places kept in view until the scans tell them apart from the strongest one.

On a map with look-alike stretches (the lab's corridors: places 6–9 m apart along one corridor
explain 98–100 % of the same scans) the share of weight a hypothesis holds says little: it
follows how many particles happened to land there and how loosely the scan pins the pose there
(a wider basin gathers more weight), not which place the scans favour. A true place with 6 % of
the weight can dwindle below any share bar over 30 updates that it explains as well as the
strongest one, die out, and leave the filter localized at the wrong place.

A *rival* is a place, more than ``jump_gate_mm`` from the strongest hypothesis, that explained
``commit_min_inliers`` of a scan from its own pose. It is kept, dead-reckoned by the odometry
and refined by a small local search, until the scans have said which of the two they prefer:
the log-likelihood ratio of the two places' best poses, summed over updates (with the filter's
``likelihood_exponent``), beyond ``rival_drop_llr`` drops it. While a rival lives the filter
does not switch to its sharp model (so it is not localized and commits to nothing), and the
resampling keeps ``rival_keep_particles`` particles there, so that when a scan prefers the
rival the weight can move to it.

A cluster can also sit a metre or more along a corridor from where the scan fits best (its
particles came from a look-alike, or a kept cloud). A wider probe (±1.5 m) around the strongest
place and each rival finds a pose that explains the scan better by the same margin: a rival
near the strongest place, or the rival's better pose. Without it the sharp model pinned such a
cloud in its poorer fit (6.1.4 tuning seed 9102: localized 1.4 m off, 85–90 % of the beams
explained).

Before the filter commits to a place (and on the first updates after the jump gate took one),
:meth:`Rivals.challenger` scans the places the cloud has no particles at: the lines along and
across the scan's axis out to the lidar's range and a grid within 3 m. One the scan favours
becomes a rival (6.1.4 tuning seed 9131: committed 1.55 m along and 0.4 m across from a place
the two committing scans favoured by 14 and 6 of log-likelihood, and no later scan did).
"""

from __future__ import annotations

import math

import numpy as np

from mikes.geometry import Pose, wrap_angle
from mikes.odometry import OdometryDelta
from mikes.params import MclParams

#: Poses of the local search around a place (its own pose included).
SEARCH_POSES = 24
#: Spread of the local search (position, heading).
SEARCH_MM = 60.0
SEARCH_DEG = 1.5
#: The wider probe around a place (poses, spread in position and heading).
PROBE_POSES = 48
PROBE_MM = 1500.0
PROBE_DEG = 3.0
#: The probe along a place's corridor before committing to it: poses on the lines through it
#: along and across the scan's axis, this far out either way, this far apart, and on a grid
#: of NEAR_STEP_MM within NEAR_MM (its own place excluded: nearer than ``jump_gate_mm`` is the
#: same place); the best few are refined.
ALONG_MM = 8000.0
ALONG_STEP_MM = 50.0
ALONG_REFINE = 5
NEAR_MM = 3000.0
NEAR_STEP_MM = 100.0
#: Spread of the particles kept at a rival: its place along a corridor is known no better
#: than a cluster's (a tight cloud would look compact wherever it sits).
KEEP_MM = 250.0
KEEP_DEG = 3.0


def _distance_mm(a: Pose, b: Pose) -> float:
    return math.hypot(a.x_mm - b.x_mm, a.y_mm - b.y_mm)


def _scan_axis(pose: Pose, beams) -> tuple[float, float]:
    """The unit vector (map frame) of the principal axis of the scan's endpoints seen from
    ``pose``: along a corridor, the corridor's axis (the robot's heading need not follow it)."""
    sh, ch = math.sin(pose.heading_rad), math.cos(pose.heading_rad)
    f = np.asarray(beams.forward_mm, dtype=np.float64)
    r = np.asarray(beams.right_mm, dtype=np.float64)
    x = f * sh + r * ch  # the sensor's frame convention (LikelihoodFieldModel._frame)
    y = f * ch - r * sh
    x -= x.mean()
    y -= y.mean()
    angle = 0.5 * math.atan2(2.0 * float(np.dot(x, y)), float(np.dot(x, x) - np.dot(y, y)))
    return math.cos(angle), math.sin(angle)


class Rivals:
    """Steppable: :meth:`reset`, :meth:`predict`, :meth:`observe`, :meth:`keep_alive`; and
    :meth:`challenger` / :meth:`add` before a commitment."""

    def __init__(self, params: MclParams) -> None:
        self.params = params
        self.poses: list[Pose] = []
        self.llr: list[float] = []  # evidence for the strongest place over each rival
        # ... and its updates' squares summed, and their count (the evidence's spread)
        self.llr_sq: list[tuple[float, int]] = []
        self.dropped = 0  # rivals the scans told apart
        self.takeovers = 0  # rivals the scans favoured over the strongest place (it was dropped)
        self._top: Pose | None = None
        # the strongest place's best fit, refined update by update as a rival's pose is (with
        # ``rival_takeover``: the two are then weighed alike)
        self._top_fit: Pose | None = None

    @property
    def top_fit(self) -> Pose | None:
        """The strongest place's best fit so far (with ``rival_takeover``; else None)."""
        return self._top_fit

    def __bool__(self) -> bool:
        return bool(self.poses)

    def reset(self) -> None:
        self.poses, self.llr, self.llr_sq, self._top = [], [], [], None
        self._top_fit = None

    def predict(self, delta: OdometryDelta) -> None:
        self.poses = [delta.apply(p) for p in self.poses]
        if self._top is not None:
            self._top = delta.apply(self._top)
        if self._top_fit is not None:
            self._top_fit = delta.apply(self._top_fit)

    @staticmethod
    def _search_poses(pose: Pose, noise: np.ndarray) -> np.ndarray:
        """The local search's ``SEARCH_POSES`` poses around ``pose`` (its own first).
        ``noise`` ((SEARCH_POSES − 1, 3) standard normal) is the same for every place weighed
        against another on one scan: two places that fit alike then score alike, and the
        summed ratio does not random-walk on the search's luck."""
        cand = np.empty((SEARCH_POSES, 3))
        cand[0] = (pose.x_mm, pose.y_mm, pose.heading_rad)
        cand[1:, 0] = pose.x_mm + SEARCH_MM * noise[:, 0]
        cand[1:, 1] = pose.y_mm + SEARCH_MM * noise[:, 1]
        cand[1:, 2] = wrap_angle(pose.heading_rad + math.radians(SEARCH_DEG) * noise[:, 2])
        return cand

    def _searched(self, cand: np.ndarray, ll: np.ndarray) -> tuple[Pose, float]:
        """A local search's result from its poses' log-likelihoods under the sharp model: the
        likelihood-weighted mean of the searched poses (where the scan does not pin the pose,
        along a featureless corridor, it stays put instead of wandering with the best random
        draw) and the best log-likelihood found."""
        top = float(np.max(ll))
        w = np.exp(self.params.likelihood_exponent * (ll - top))
        w /= w.sum()
        heading = math.atan2(float(np.dot(w, np.sin(cand[:, 2]))),
                             float(np.dot(w, np.cos(cand[:, 2]))))
        return Pose(float(np.dot(w, cand[:, 0])), float(np.dot(w, cand[:, 1])), heading), top

    def _search_all(self, sensor, poses: list[Pose], beams, noise: np.ndarray
                     ) -> list[tuple[Pose, float]]:
        """The local searches around ``poses``, weighed in one lookup."""
        if not poses:
            return []
        cand = np.concatenate([self._search_poses(pose, noise) for pose in poses])
        ll = sensor.log_likelihood(cand, beams, coarse=False)
        return [self._searched(cand[i * SEARCH_POSES:(i + 1) * SEARCH_POSES],
                               ll[i * SEARCH_POSES:(i + 1) * SEARCH_POSES])
                for i in range(len(poses))]

    def fits(self, sensor, poses: list[Pose], beams, rng: np.random.Generator) -> list[float]:
        """The best log-likelihood (sharp model, ``likelihood_exponent`` applied) the local
        search finds around each of ``poses`` on ``beams``, with common draws: how well the
        scan fits each place, comparable between them (experiment 6.1.4's diagnosis)."""
        noise = rng.standard_normal((SEARCH_POSES - 1, 3))
        return [self.params.likelihood_exponent * ll
                for _, ll in self._search_all(sensor, poses, beams, noise)]

    @staticmethod
    def _probe_poses(pose: Pose, noise: np.ndarray) -> np.ndarray:
        """The wider probe's ``PROBE_POSES`` poses spread ``PROBE_MM`` around ``pose``
        (``noise``: (PROBE_POSES, 3) standard normal)."""
        cand = np.empty((PROBE_POSES, 3))
        cand[:, 0] = pose.x_mm + PROBE_MM * noise[:, 0]
        cand[:, 1] = pose.y_mm + PROBE_MM * noise[:, 1]
        cand[:, 2] = wrap_angle(pose.heading_rad + math.radians(PROBE_DEG) * noise[:, 2])
        return cand

    @staticmethod
    def _probed(cand: np.ndarray, ll: np.ndarray) -> tuple[Pose, float]:
        """The best-explained of a probe's poses and its log-likelihood (``ll`` −inf outside
        the corridor; −inf if none is inside)."""
        i = int(np.argmax(ll))
        return Pose(float(cand[i, 0]), float(cand[i, 1]), float(cand[i, 2])), float(ll[i])

    def _probe_all(self, sensor, corridor, poses: list[Pose], beams, noises: list[np.ndarray]
                   ) -> list[tuple[Pose, float]]:
        """The wider probes around ``poses`` (one noise draw each), weighed in one lookup,
        −inf outside the corridor."""
        if not poses:
            return []
        cand = np.concatenate([self._probe_poses(pose, noise)
                               for pose, noise in zip(poses, noises, strict=True)])
        ll = sensor.log_likelihood(cand, beams, coarse=False)
        ll[~corridor.contains(cand[:, 0], cand[:, 1])] = -np.inf
        return [self._probed(cand[i * PROBE_POSES:(i + 1) * PROBE_POSES],
                             ll[i * PROBE_POSES:(i + 1) * PROBE_POSES])
                for i in range(len(poses))]

    def challenger(self, sensor, corridor, pose: Pose, beams, rng: np.random.Generator
                   ) -> Pose | None:
        """Before committing to ``pose``: the best-explained place along or across its
        corridor, farther than ``jump_gate_mm``, if the scan favours it over ``pose`` or trails
        it by less than ``commit_margin_llr`` (likelihood_exponent applied); else None.

        The cloud's own hypotheses are no census of the look-alikes: a place 1.5 m along a
        corridor where no particle sits, that explains the scan better than the committed one
        (6.1.4: a cloud pinned in a poorer fit with 85-92 % of the beams explained) is found
        by this scan of the corridor's line."""
        p = self.params
        if not len(beams):
            return None
        offsets = np.arange(max(p.jump_gate_mm, ALONG_STEP_MM), ALONG_MM + 1.0, ALONG_STEP_MM)
        offsets = np.concatenate([offsets, -offsets])
        cand = []
        ax, ay = _scan_axis(pose, beams)
        for c, s in ((ax, ay), (-ay, ax)):
            line = np.empty((len(offsets), 3))
            line[:, 0] = pose.x_mm + offsets * c
            line[:, 1] = pose.y_mm + offsets * s
            line[:, 2] = pose.heading_rad
            cand.append(line)
        # ... and every place within NEAR_MM on a grid: a look-alike need not lie on the
        # corridor's line (where corridors meet, the scan's axis is skewed, and a shift along
        # and across can fit as well)
        g = np.arange(-NEAR_MM, NEAR_MM + 1.0, NEAR_STEP_MM)
        gx, gy = np.meshgrid(g, g)
        r2 = gx * gx + gy * gy
        ring = (r2 > p.jump_gate_mm ** 2) & (r2 <= NEAR_MM ** 2)
        near = np.empty((int(np.count_nonzero(ring)), 3))
        near[:, 0] = pose.x_mm + gx[ring]
        near[:, 1] = pose.y_mm + gy[ring]
        near[:, 2] = pose.heading_rad
        cand.append(near)
        cand = np.concatenate(cand)
        cand = cand[corridor.contains(cand[:, 0], cand[:, 1])]
        if not len(cand):
            return None
        ll = sensor.log_likelihood(cand, beams, coarse=False)
        noise = rng.standard_normal((SEARCH_POSES - 1, 3))
        refine = [Pose(*map(float, cand[i])) for i in np.argsort(ll)[::-1][:ALONG_REFINE]]
        (_, ll_top), *refined = self._search_all(sensor, [pose, *refine], beams, noise)
        margin = p.commit_margin_llr / p.likelihood_exponent
        best: Pose | None = None
        best_ll = ll_top - margin
        for at, ll_at in refined:
            if ll_at > best_ll and _distance_mm(at, pose) > p.jump_gate_mm:
                best, best_ll = at, ll_at
        return best

    def add(self, top: Pose, rival: Pose) -> None:
        """Keep ``rival`` against the strongest place ``top``, with no evidence yet."""
        if self._top is None or _distance_mm(top, self._top) > self.params.jump_gate_mm:
            self.poses, self.llr, self.llr_sq = [], [], []
        self._top = top
        if all(_distance_mm(rival, r) > self.params.jump_gate_mm for r in self.poses):
            self._append(rival)

    def _append(self, pose: Pose) -> None:
        self.poses.append(pose)
        self.llr.append(0.0)
        self.llr_sq.append((0.0, 0))

    def spread(self, i: int) -> float:
        """The spread of rival ``i``'s summed evidence: the root of its updates' summed
        squares (about √n times an update's size; evidence that keeps its sign then beats z
        spreads after z² updates, a sum that random-walks, two places fitting alike, seldom
        does). Not the deviations from their mean: evidence that comes after a tie (a corridor
        end comes into view) deviates from the tie's mean."""
        return math.sqrt(self.llr_sq[i][0])

    def _rebase(self, i: int) -> tuple[Pose, float, tuple[float, int]]:
        """Rival ``i`` taken out, every other one's evidence measured against it instead of
        the strongest place (the spreads add: a bound); returns its pose, evidence, spread."""
        pose, base, sq = self.poses.pop(i), self.llr.pop(i), self.llr_sq.pop(i)
        self.llr = [v - base for v in self.llr]
        self.llr_sq = [(v + sq[0], max(n, sq[1])) for v, n in self.llr_sq]
        return pose, base, sq

    def observe(self, sensor, corridor, hyps: list, beams, rng: np.random.Generator
                ) -> tuple[Pose, Pose] | None:
        """One update: take new rivals from the hypotheses ``hyps`` (strongest first), weigh
        each against the strongest, drop those the scans told apart or that merged with it.

        The verdict acts both ways (``rival_takeover``): when the scans favour a rival over
        the strongest place by ``rival_drop_llr`` (and beyond the evidence's spread, see
        :meth:`_takeover`), the rival becomes the strongest place, its evidence carried (every
        other rival is measured against it), the loser stays a rival, and ``(loser, winner)``
        is returned: the filter moves the loser's particles to the winner (:meth:`carry`). Under
        the coarse model the weight follows basin width and particle count, not the scans: a
        wrong place held 70 % of it while every rival beat it by e^300 (6.1.4, 8208)."""
        p = self.params
        if not hyps or not len(beams):
            return None
        top = hyps[0].pose
        if self._top is not None and _distance_mm(top, self._top) > p.jump_gate_mm:
            # A new strongest place. Was it a rival, its evidence carries over: the old
            # strongest one becomes a rival with the evidence turned round, every other rival
            # is measured against the new one. Otherwise the evidence starts over.
            was = next((i for i, r in enumerate(self.poses)
                        if _distance_mm(top, r) <= p.jump_gate_mm), None)
            if was is None:
                self.llr = [0.0] * len(self.poses)
                self.llr_sq = [(0.0, 0)] * len(self.poses)
            else:
                fit, base, sq = self._rebase(was)
                self._top_fit = fit if p.rival_takeover else None
                self.poses.append(self._top)
                self.llr.append(-base)
                self.llr_sq.append(sq)
        self._top = top
        means: dict[int, Pose] = {}  # rivals' cluster means, searched beside their own fit
        for h in hyps[1:]:
            if h.weight < p.rival_min_weight or _distance_mm(h.pose, top) <= p.jump_gate_mm:
                continue
            near = [i for i, r in enumerate(self.poses)
                    if _distance_mm(h.pose, r) <= p.jump_gate_mm]
            if near:
                if p.rival_takeover:
                    means[near[0]] = h.pose
                else:
                    self.poses[near[0]] = h.pose  # its particles place it better than the search
                continue
            if len(self.poses) >= p.rivals_max:
                continue
            pose = np.array([h.pose.x_mm, h.pose.y_mm, h.pose.heading_rad])
            if sensor.inlier_fraction(pose, beams) >= p.commit_min_inliers:
                self._append(h.pose)
        # A place's cluster may sit metres off along a corridor from where the scan fits best
        # (the sharp model then pins it in a poorer local fit): a wider probe around each
        # place finds the better fit, a new rival near the strongest one, the better pose of
        # a rival.
        margin = p.rival_drop_llr / p.likelihood_exponent
        # The searches and probes of all places are weighed together, a lookup for each stage
        # (the probes' noise drawn in the order of one place after the other).
        noise = rng.standard_normal((SEARCH_POSES - 1, 3))
        if p.rival_takeover:
            # Weighed as a rival is: a rival's pose is refined update by update (its search,
            # its probe), the strongest one's is its cluster's mean, which can sit off the best
            # fit; compared so, a rival beat the true place by 13 in 6 s (8507).
            fit = self._top_fit
            places = [top] if fit is None or _distance_mm(fit, top) > p.jump_gate_mm else [
                top, fit]
            top_fit, ll_top = max(self._search_all(sensor, places, beams, noise),
                                  key=lambda r: r[1])
            (probe, ll), = self._probe_all(sensor, corridor, [top_fit], beams,
                                           [rng.standard_normal((PROBE_POSES, 3))])
            if ll > ll_top + margin and _distance_mm(probe, top) <= p.jump_gate_mm:
                top_fit, ll_top = probe, ll
            self._top_fit = top_fit
        else:
            (_, ll_top), = self._search_all(sensor, [top], beams, noise)
            if len(self.poses) < p.rivals_max:
                (probe, ll), = self._probe_all(sensor, corridor, [top], beams,
                                               [rng.standard_normal((PROBE_POSES, 3))])
        if (len(self.poses) < p.rivals_max and ll > ll_top + margin
                and _distance_mm(probe, top) > p.jump_gate_mm
                and all(_distance_mm(probe, r) > p.jump_gate_mm for r in self.poses)):
            self._append(probe)
        if not self.poses:
            return None
        bests = self._search_all(sensor, self.poses, beams, noise)
        if means:
            # both the rival's own fit and its cluster's mean, as for the strongest place (two
            # searches for one and one for the other favour the first in a tie)
            at = sorted(means)
            for i, alt in zip(at, self._search_all(sensor, [means[i] for i in at], beams, noise),
                              strict=True):
                if alt[1] > bests[i][1]:
                    bests[i] = alt
        noises = [rng.standard_normal((PROBE_POSES, 3)) for _ in self.poses]
        probes = self._probe_all(sensor, corridor, [b for b, _ in bests], beams, noises)
        keep_p, keep_l, keep_s = [], [], []
        for llr, sq, (best, ll), (probe, ll_probe) in zip(self.llr, self.llr_sq, bests, probes,
                                                          strict=True):
            if ll_probe > ll + margin:
                best, ll = probe, ll_probe
            step = p.likelihood_exponent * (ll_top - ll)
            llr += step
            sq = (sq[0] + step * step, sq[1] + 1)
            dev = math.sqrt(sq[0])
            inside = bool(corridor.contains(np.array([best.x_mm]), np.array([best.y_mm]))[0])
            if (llr > max(p.rival_drop_llr, p.rival_drop_z * dev) or not inside
                    or _distance_mm(best, top) <= p.jump_gate_mm):
                self.dropped += 1
                continue
            keep_p.append(best)
            keep_l.append(llr)
            keep_s.append(sq)
        self.poses, self.llr, self.llr_sq = keep_p, keep_l, keep_s
        return self._takeover(top)

    def _takeover(self, top: Pose) -> tuple[Pose, Pose] | None:
        """The rival the scans favour most over the strongest place ``top``, if by
        ``rival_drop_llr`` and by ``rival_takeover_z`` times the spread of the evidence
        (:meth:`spread`), made the strongest one (see :meth:`observe`).

        Two places that fit alike trade small ratios whose sum random-walks: at the start
        the true place, strongest, lost 4.8 over a few updates to one 6 m along (6.1.4 tuning
        seeds 8507, 8511), and dropping it then committed to the wrong one. So the spread
        bar, and the loser stays in view as a rival with its evidence started over: it is
        dropped only when the scans tell it apart again."""
        p = self.params
        if not p.rival_takeover or not self.llr:
            return None
        i = int(np.argmin(self.llr))
        base = self.llr[i]
        if base >= -p.rival_drop_llr or -base < p.rival_takeover_z * self.spread(i):
            return None
        winner, _, _ = self._rebase(i)
        self._append(self._top_fit or top)
        self._top = self._top_fit = winner
        self.takeovers += 1
        return top, winner

    def carry(self, particles: np.ndarray, loser: Pose, winner: Pose) -> int:
        """Move the particles of the place ``loser`` (within ``cluster_radius_mm`` and
        ``cluster_radius_deg`` of it) rigidly to ``winner``, in place: the cloud keeps its
        shape and its weight, now at the place the scans favour. Returns how many moved."""
        p = self.params
        dx = particles[:, 0] - loser.x_mm
        dy = particles[:, 1] - loser.y_mm
        dh = wrap_angle(particles[:, 2] - loser.heading_rad)
        at = ((dx * dx + dy * dy <= p.cluster_radius_mm ** 2)
              & (np.abs(dh) <= math.radians(p.cluster_radius_deg)))
        turn = wrap_angle(winner.heading_rad - loser.heading_rad)
        c, s = math.cos(turn), math.sin(turn)
        # headings are clockwise from +y (robot.md): a clockwise turn by ``turn`` maps an
        # offset (x, y) to (x cos + y sin, −x sin + y cos)
        x, y = dx[at], dy[at]
        particles[at, 0] = winner.x_mm + x * c + y * s
        particles[at, 1] = winner.y_mm - x * s + y * c
        particles[at, 2] = wrap_angle(winner.heading_rad + dh[at])
        return int(np.count_nonzero(at))

    def keep_alive(self, particles: np.ndarray, rng: np.random.Generator) -> int:
        """Give each rival at least ``rival_keep_particles`` particles (replacing random ones
        of the freshly resampled set, in place); returns how many were placed."""
        p = self.params
        n = particles.shape[0]
        want = min(p.rival_keep_particles, n // (2 * max(1, len(self.poses))))
        placed = 0
        r2 = p.cluster_radius_mm ** 2
        near = []
        for pose in self.poses:
            dx = particles[:, 0] - pose.x_mm
            dy = particles[:, 1] - pose.y_mm
            near.append(dx * dx + dy * dy <= r2)
        free = np.flatnonzero(~np.logical_or.reduce(near)) if near else np.arange(n)
        for pose, at in zip(self.poses, near, strict=True):
            missing = min(want - int(np.count_nonzero(at)), len(free))
            if missing <= 0:
                continue
            pick = rng.choice(len(free), missing, replace=False)
            where = free[pick]
            free = np.delete(free, pick)
            noise = rng.standard_normal((missing, 3))
            particles[where, 0] = pose.x_mm + KEEP_MM * noise[:, 0]
            particles[where, 1] = pose.y_mm + KEEP_MM * noise[:, 1]
            particles[where, 2] = wrap_angle(pose.heading_rad
                                             + math.radians(KEEP_DEG) * noise[:, 2])
            placed += missing
        return placed
