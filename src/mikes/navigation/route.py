"""What the planner gives: one leg (:class:`Path`), a multi-stop :class:`Route`, and the
planning errors."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mikes.errors import MikesError


class PlanError(MikesError):
    """A planning request that cannot be served (bad goal, nothing free nearby)."""


class NoPath(PlanError):  # noqa: N818 - the interface's name
    """No free path joins the start and the goal."""


@dataclass(frozen=True, eq=False)
class Path:
    """One planned leg.

    ``cells`` (n, 2) int ``(ix, iy)`` from the start cell to the goal cell, both included;
    ``cost`` the A* cost in mm (length weighted by the wall term); ``length_mm`` the geometric
    length of the cell path; ``waypoints_mm`` (m, 2) the driving path: the start point, the
    line-of-sight corners of the cell path, and the goal point; ``expanded`` nodes popped.
    """

    cells: np.ndarray
    cost: float
    length_mm: float
    waypoints_mm: np.ndarray
    start_mm: tuple[float, float]
    goal_mm: tuple[float, float]
    expanded: int = 0

    @property
    def driving_length_mm(self) -> float:
        """Length of the driving path (``waypoints_mm``)."""
        return polyline_length(self.waypoints_mm)


@dataclass(frozen=True, eq=False)
class Route:
    """A multi-stop route: one :class:`Path` per leg, in the order the stops were given."""

    legs: tuple[Path, ...]
    stops: tuple[str, ...] = field(default_factory=tuple)

    @property
    def waypoints_mm(self) -> np.ndarray:
        """The driving paths of all legs joined (shared stop points once)."""
        parts = [self.legs[0].waypoints_mm] + [leg.waypoints_mm[1:] for leg in self.legs[1:]]
        return np.vstack(parts)

    @property
    def cost(self) -> float:
        return float(sum(leg.cost for leg in self.legs))

    @property
    def length_mm(self) -> float:
        return float(sum(leg.length_mm for leg in self.legs))


def polyline_length(xy: np.ndarray) -> float:
    """Length of a polyline (n, 2) in its own unit."""
    xy = np.asarray(xy, dtype=float)
    if len(xy) < 2:
        return 0.0
    return float(np.hypot(*np.diff(xy, axis=0).T).sum())
