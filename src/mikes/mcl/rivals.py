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
#: Spread of the particles kept at a rival: its place along a corridor is known no better
#: than a cluster's (a tight cloud would look compact wherever it sits).
KEEP_MM = 250.0
KEEP_DEG = 3.0


def _distance_mm(a: Pose, b: Pose) -> float:
    return math.hypot(a.x_mm - b.x_mm, a.y_mm - b.y_mm)


class Rivals:
    """Steppable: :meth:`reset`, :meth:`predict`, :meth:`observe`, :meth:`keep_alive`."""

    def __init__(self, params: MclParams) -> None:
        self.params = params
        self.poses: list[Pose] = []
        self.llr: list[float] = []  # evidence for the strongest place over each rival
        self.dropped = 0  # rivals the scans told apart
        self._top: Pose | None = None

    def __bool__(self) -> bool:
        return bool(self.poses)

    def reset(self) -> None:
        self.poses, self.llr, self._top = [], [], None

    def predict(self, delta: OdometryDelta) -> None:
        self.poses = [delta.apply(p) for p in self.poses]
        if self._top is not None:
            self._top = delta.apply(self._top)

    @staticmethod
    def _search_poses(pose: Pose, rng: np.random.Generator) -> np.ndarray:
        """The local search's ``SEARCH_POSES`` poses around ``pose`` (its own first)."""
        cand = np.empty((SEARCH_POSES, 3))
        cand[0] = (pose.x_mm, pose.y_mm, pose.heading_rad)
        noise = rng.standard_normal((SEARCH_POSES - 1, 3))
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

    @staticmethod
    def _weigh(sensor, corridor, cand: np.ndarray, beams, probes: bool) -> np.ndarray:
        """The sharp model's log-likelihoods of poses, in one lookup for all the places' searches
        (or probes: −inf outside the corridor)."""
        ll = sensor.log_likelihood(cand, beams, coarse=False)
        if probes:
            ll[~corridor.contains(cand[:, 0], cand[:, 1])] = -np.inf
        return ll

    def observe(self, sensor, corridor, hyps: list, beams, rng: np.random.Generator) -> None:
        """One update: take new rivals from the hypotheses ``hyps`` (strongest first), weigh
        each against the strongest, drop those the scans told apart or that merged with it."""
        p = self.params
        if not hyps or not len(beams):
            return
        top = hyps[0].pose
        if self._top is not None and _distance_mm(top, self._top) > p.jump_gate_mm:
            # A new strongest place. Was it a rival, its evidence carries over: the old
            # strongest one becomes a rival with the evidence turned round, every other rival
            # is measured against the new one. Otherwise the evidence starts over.
            was = next((i for i, r in enumerate(self.poses)
                        if _distance_mm(top, r) <= p.jump_gate_mm), None)
            if was is None:
                self.llr = [0.0] * len(self.poses)
            else:
                base = self.llr.pop(was)
                self.poses.pop(was)
                self.llr = [v - base for v in self.llr]
                self.poses.append(self._top)
                self.llr.append(-base)
        self._top = top
        for h in hyps[1:]:
            if h.weight < p.rival_min_weight or _distance_mm(h.pose, top) <= p.jump_gate_mm:
                continue
            near = [i for i, r in enumerate(self.poses)
                    if _distance_mm(h.pose, r) <= p.jump_gate_mm]
            if near:
                self.poses[near[0]] = h.pose  # its particles place it better than the search
                continue
            if len(self.poses) >= p.rivals_max:
                continue
            pose = np.array([h.pose.x_mm, h.pose.y_mm, h.pose.heading_rad])
            if sensor.inlier_fraction(pose, beams) >= p.commit_min_inliers:
                self.poses.append(h.pose)
                self.llr.append(0.0)
        # A place's cluster may sit metres off along a corridor from where the scan fits best
        # (the sharp model then pins it in a poorer local fit): a wider probe around each
        # place finds the better fit, a new rival near the strongest one, the better pose of
        # a rival.
        margin = p.rival_drop_llr / p.likelihood_exponent
        # The searches and probes of all places are weighed together, a lookup for each stage
        # (the poses drawn in the order of one place after the other: the same poses).
        cand = self._search_poses(top, rng)
        probe_top = len(self.poses) < p.rivals_max
        if probe_top:
            cand = np.concatenate([cand, self._probe_poses(
                top, rng.standard_normal((PROBE_POSES, 3)))])
        ll = self._weigh(sensor, corridor, cand, beams, False)
        _, ll_top = self._searched(cand[:SEARCH_POSES], ll[:SEARCH_POSES])
        if probe_top:
            pc, pl = cand[SEARCH_POSES:], ll[SEARCH_POSES:]
            pl[~corridor.contains(pc[:, 0], pc[:, 1])] = -np.inf
            probe, ll = self._probed(pc, pl)
            if (ll > ll_top + margin and _distance_mm(probe, top) > p.jump_gate_mm
                    and all(_distance_mm(probe, r) > p.jump_gate_mm for r in self.poses)):
                self.poses.append(probe)
                self.llr.append(0.0)
        if not self.poses:
            return
        searches, noises = [], []
        for pose in self.poses:
            searches.append(self._search_poses(pose, rng))
            noises.append(rng.standard_normal((PROBE_POSES, 3)))
        ll = self._weigh(sensor, corridor, np.concatenate(searches), beams, False)
        bests = [self._searched(c, ll[i * SEARCH_POSES:(i + 1) * SEARCH_POSES])
                 for i, c in enumerate(searches)]
        probes = [self._probe_poses(best, noise)
                  for (best, _), noise in zip(bests, noises, strict=True)]
        ll_probes = self._weigh(sensor, corridor, np.concatenate(probes), beams, True)
        keep_p, keep_l = [], []
        for i, (llr, (best, ll)) in enumerate(zip(self.llr, bests, strict=True)):
            probe, ll_probe = self._probed(
                probes[i], ll_probes[i * PROBE_POSES:(i + 1) * PROBE_POSES])
            if ll_probe > ll + margin:
                best, ll = probe, ll_probe
            llr += p.likelihood_exponent * (ll_top - ll)
            inside = bool(corridor.contains(np.array([best.x_mm]), np.array([best.y_mm]))[0])
            if (llr > p.rival_drop_llr or not inside
                    or _distance_mm(best, top) <= p.jump_gate_mm):
                self.dropped += 1
                continue
            keep_p.append(best)
            keep_l.append(llr)
        self.poses, self.llr = keep_p, keep_l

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
