"""The jump gate: keep the chosen hypothesis, move to another only after consistent evidence.

A particle filter's strongest hypothesis can hop to a look-alike place for a few updates (a
stretch of corridor that matches as well for a while) and back. Acting on each hop throws the
robot's belief across the building. The gate tracks one pose, the *chosen* hypothesis, moved by
the odometry between updates. A new strongest hypothesis within ``jump_mm`` of it is the same
one, taken at once. One farther away is taken only after it has stayed the strongest for
``confirm`` updates in a row, each within ``jump_mm`` of the previous (it is a consistent place,
not noise). Meanwhile the chosen hypothesis is what is reported, never as localized: the filter's
weight is elsewhere, so the pose is not to be trusted either. With nothing chosen yet (a global
start) the first place needs the same evidence: ``confirm`` consistent localized updates.

Committing to a place (the first one, or a far jump) also wants each update of that run to
explain ``commit_min_inliers`` of the scan there (the share of beams ending near a wall seen from
it, given by the filter). Being localized only asks for half: a place already held may see
clutter for a while, but a place chosen from nothing has no history to vouch for it, and a
look-alike that won the weight because the true place had no particles left (a sparse uniform
start) typically explains 50-80 % of a scan where the true place explains 90-100 %.

Used by :class:`~mikes.mcl.filter.Mcl` (its :meth:`~mikes.mcl.filter.Mcl.estimate` is gated),
by the daemon and the experiments through it, and by experiment 6.2.3 (:meth:`JumpGate.accept`
against the robot's believed pose). ``jump_mm`` ≤ 0 switches the gate off.
"""

from __future__ import annotations

import math
from dataclasses import replace

from mikes.geometry import Pose
from mikes.mcl.estimate import Estimate
from mikes.odometry import OdometryDelta


def _distance_mm(a: Pose, b: Pose) -> float:
    return math.hypot(a.x_mm - b.x_mm, a.y_mm - b.y_mm)


class JumpGate:
    """Steppable gate over estimates: :meth:`reset`, :meth:`predict`, :meth:`filter`."""

    def __init__(self, jump_mm: float, confirm: int, commit_min_inliers: float = 0.0) -> None:
        self.jump_mm = float(jump_mm)
        self.confirm = max(1, int(confirm))
        self.commit_min_inliers = float(commit_min_inliers)
        self.pose: Pose | None = None  # the chosen hypothesis (None: nothing chosen yet)
        self.rejected = 0  # updates on which a far strongest hypothesis was held off
        self.switches = 0  # jumps taken after confirmation
        self._run = 0
        self._last: Pose | None = None

    def reset(self, pose: Pose | None = None) -> None:
        """Forget the chosen hypothesis (or choose ``pose``, e.g. a known start)."""
        self.pose = pose
        self._run, self._last = 0, None

    def predict(self, delta: OdometryDelta) -> None:
        """Move the chosen pose by an odometry increment."""
        if self.pose is not None:
            self.pose = delta.apply(self.pose)
        if self._last is not None:
            self._last = delta.apply(self._last)

    def accept(self, candidate: Pose, current: Pose, inliers: float = 1.0) -> bool:
        """Whether ``candidate`` may replace ``current``: near it, or far but confirmed by
        ``confirm`` consecutive consistent candidates (counted by the calls), each explaining
        ``commit_min_inliers`` of its scan (``inliers``; a poorer one breaks the run)."""
        if self.jump_mm <= 0 or _distance_mm(candidate, current) <= self.jump_mm:
            self._run, self._last = 0, None
            return True
        if inliers < self.commit_min_inliers:
            self._run, self._last = 0, None
            self.rejected += 1
            return False
        if self._last is not None and _distance_mm(candidate, self._last) <= self.jump_mm:
            self._run += 1
        else:
            self._run = 1
        self._last = candidate
        if self._run >= self.confirm:
            self._run, self._last = 0, None
            self.switches += 1
            return True
        self.rejected += 1
        return False

    def filter(self, est: Estimate, step: bool = True, inliers: float = 1.0) -> Estimate:
        """The estimate to report for the filter's ``est``, the chosen pose updated.

        ``step`` counts ``est`` as evidence (once per filter update); ``False`` only reads (an
        estimate after a prediction, between updates). ``inliers``: the share of the scan that
        ``est.pose`` explains (see :attr:`commit_min_inliers`).
        """
        if self.jump_mm <= 0 or not est.hypotheses:
            return est
        if self.pose is None:
            # Nothing chosen yet (a global start): the first place is chosen on the same
            # evidence as a jump, ``confirm`` consistent localized updates; until then the
            # estimate is reported, not localized.
            if est.localized and step and inliers >= self.commit_min_inliers:
                run_on = self._last is not None and (
                    _distance_mm(est.pose, self._last) <= self.jump_mm)
                self._run = self._run + 1 if run_on else 1
                self._last = est.pose
                if self._run >= self.confirm:
                    self.pose = est.pose
                    self._run, self._last = 0, None
                    return est
            elif step:
                self._run, self._last = 0, None
            return replace(est, localized=False) if est.localized else est
        near = _distance_mm(est.pose, self.pose) <= self.jump_mm
        if near or (step and self.accept(est.pose, self.pose, inliers)):
            if near and step:
                self._run, self._last = 0, None
            self.pose = est.pose
            return est
        held = next((h for h in est.hypotheses[1:]
                     if _distance_mm(h.pose, self.pose) <= self.jump_mm), None)
        if held is None:  # no particles left there: report it dead-reckoned, unknown spread
            return replace(est, pose=self.pose, spread_mm=math.inf, spread_deg=180.0,
                           weight=0.0, localized=False, cov_mm2=(math.inf, 0.0, math.inf))
        self.pose = held.pose
        return replace(est, pose=held.pose, spread_mm=held.spread_mm,
                       spread_deg=held.spread_deg, weight=held.weight, localized=False,
                       cov_mm2=held.cov_mm2)
