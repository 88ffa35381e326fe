"""The daemon's shared state: small lock-guarded structs, copied out under the lock.

Every piece of state that crosses threads is a frozen dataclass held in a :class:`Cell`. A
writer builds a new value (or ``update(**changes)``) and swaps it in under the cell's lock; a
reader takes the current value under the lock and works on it outside (it is immutable, so the
copy is the reference). Arrays stored in these structs are private copies and are never written
after they are published. One lock per cell: no thread ever holds two cells' locks, so there is no
lock order to get wrong (the pose fusion's anchor lock is taken before the pose cell's, never
after: :mod:`mikes.daemon.pose`).

Times are ``time.monotonic()`` seconds (the links stamp records with it).
"""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any, Generic, TypeVar

import numpy as np

from mikes.geometry import Pose
from mikes.records import BaseStatus, Scan, replaced

T = TypeVar("T")


class Cell(Generic[T]):
    """One guarded value: ``get()`` copies out, ``set()``/``update()`` swap in, under a lock.

    Waiters (:meth:`wait_newer`) are woken on every change; a change nobody waits for costs
    no notification (the base link changes two cells 50 times a second)."""

    def __init__(self, value: T) -> None:
        self._lock = threading.Lock()
        self._value = value
        self._version = 0
        self._changed = threading.Condition(self._lock)
        self._waiting = 0  # threads in wait_newer (changed under the lock)

    def get(self) -> T:
        """The current value (immutable: safe to use outside the lock)."""
        with self._lock:
            return self._value

    def get_versioned(self) -> tuple[T, int]:
        """The current value and its version (bumped on every change)."""
        with self._lock:
            return self._value, self._version

    def _bump(self) -> None:
        """(Holding the lock.) A new value is in: a new version, the waiters woken."""
        self._version += 1
        if self._waiting:
            self._changed.notify_all()

    def set(self, value: T) -> None:
        """Replace the value and wake waiters."""
        with self._lock:
            self._value = value
            self._bump()

    def update(self, **changes: Any) -> T:
        """Replace some fields of the dataclass value; return the new value."""
        with self._lock:
            self._value = replaced(self._value, **changes)
            self._bump()
            return self._value

    def modify(self, fn: Callable[[T], T]) -> T:
        """Replace the value by ``fn(old)`` atomically (``fn`` must be quick); return it."""
        with self._lock:
            self._value = fn(self._value)
            self._bump()
            return self._value

    def wait_newer(self, version: int, timeout_s: float) -> tuple[T, int]:
        """Wait up to ``timeout_s`` for a version newer than ``version``; (value, version)."""
        with self._lock:
            if self._version == version:
                self._waiting += 1
                try:
                    self._changed.wait(timeout_s)
                finally:
                    self._waiting -= 1
            return self._value, self._version


# --------------------------------------------------------------------------------------------
# The structs


class Mode(StrEnum):
    """What the robot is doing (``DriverState.mode``, the status JSON's ``mode``)."""

    STARTING = "starting"  # the links coming up
    IDLE = "idle"
    PLANNING = "planning"
    LOCALIZING = "localizing"
    DRIVING = "driving"
    ARRIVED = "arrived"
    UNCONFIRMED = "unconfirmed"  # at the door's goal point, the scan did not confirm the place
    STOPPED = "stopped"  # a safety stop or the STOP button; the reason says which
    FAILED = "failed"  # the goal was given up
    TELEOP = "teleop"
    SHUTDOWN = "shutdown"


class RouteEnd(StrEnum):
    """How the last goal list ended (``Plan.ended``, with an empty queue)."""

    NONE = ""  # not ended (or never given)
    ARRIVED = "arrived"
    UNCONFIRMED = "unconfirmed"  # at the goal point, the place not confirmed from the scan
    STOPPED = "stopped"  # the STOP button
    FAILED = "failed"  # given up; ``Plan.ended_reason`` says why


@dataclass(frozen=True)
class RobotPose:
    """Where the daemon believes the robot is, and where that belief comes from.

    ``source``: ``"start"`` (config start pose, nothing better yet), ``"odometry"`` (dead
    reckoning since the last localized fix) or ``"mcl"`` (set from a localized MCL estimate).
    """

    pose: Pose
    source: str = "start"
    t_s: float = 0.0


@dataclass(frozen=True)
class Localization:
    """The localizer's latest estimate, plus a thinned copy of its particles for pictures."""

    pose: Pose | None = None
    spread_mm: float = float("inf")
    spread_deg: float = float("inf")
    localized: bool = False
    particles: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    weights: np.ndarray = field(default_factory=lambda: np.zeros(0))
    updates: int = 0
    n_particles: int = 0
    update_ms: float = 0.0
    t_s: float = 0.0
    #: The estimate itself (:class:`mikes.mcl.estimate.Estimate`: covariance, hypotheses), for
    #: the navigator's trust in the pose and its arrival check; None before the first.
    estimate: Any = None
    #: Good enough to steer by although not localized: placed across the corridor and in
    #: heading while unsure along it (:func:`mikes.navigation.navigator.drivable`).
    drivable: bool = False
    #: The odometry's learned scale and its σ (:class:`mikes.mcl.calibration.CalibrationFigure`)
    #: at this estimate; None before the localizer started.
    odometry_calibration: Any = None

    @property
    def steerable(self) -> bool:
        """Localized, or drivable: the pose may be driven on."""
        return self.localized or self.drivable


@dataclass(frozen=True)
class LatestScan:
    """The newest complete lidar scan and when the host received it (``scan.t_s``)."""

    scan: Scan | None = None
    count: int = 0


@dataclass(frozen=True)
class BaseState:
    """The newest base-board status line and the link's health."""

    status: BaseStatus | None = None
    count: int = 0

    @property
    def last_s(self) -> float:
        """Receive time of the newest status line (0: none yet)."""
        return self.status.t_s if self.status is not None else 0.0


@dataclass(frozen=True)
class LinkHealth:
    """Health of both serial links as the daemon sees it (the newest status line's receive
    time is :attr:`BaseState.last_s`: the base link does not touch this cell per line)."""

    base_connected: bool = False
    lidar_connected: bool = False
    lidar_last_s: float = 0.0  # receive time of the newest scan (0: never)
    base_detail: str = ""
    lidar_detail: str = ""


@dataclass(frozen=True)
class Plan:
    """Where the robot is sent and how it gets there.

    ``queue`` holds the door names still to visit, the first being the current goal; ``path_xy``
    is the driving path (mm, (K,2)) toward that goal; ``version`` grows with every new goal list,
    so the planner notices a change even when the names repeat.
    """

    queue: tuple[str, ...] = ()
    goal_xy: tuple[float, float] | None = None
    path_xy: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    later_xy: tuple[np.ndarray, ...] = ()  # driving paths of the legs after the current one
    path_length_mm: float = 0.0
    version: int = 0
    planned_version: int = -1
    replan: bool = False
    error: str = ""
    arrived: tuple[str, ...] = ()
    ended: RouteEnd = RouteEnd.NONE  # with an empty queue: how the last list ended
    ended_reason: str = ""  # "arrived at I17", "STOP pressed", "gave up: …"
    t_s: float = 0.0


@dataclass(frozen=True)
class DriverState:
    """What the driving thread is doing and, when stopped, why.

    ``mode``: a :class:`Mode` (``starting`` while the links come up); when stopped, ``reason``
    says why.
    """

    mode: Mode = Mode.IDLE
    reason: str = ""
    autopilot: bool = True
    last_command: str = ""
    commands_sent: int = 0
    distance_to_goal_mm: float | None = None
    remaining_mm: float | None = None
    eta_s: float | None = None
    follower_state: str = ""
    t_s: float = 0.0


@dataclass(frozen=True)
class TeleopWish:
    """Wheel speeds wished by hand (deg/s of wheel rotation), from ``t_s``; inactive: no wish.

    The console keyboard's wish latches (``until_s`` None: until the next key; it is on the
    robot itself). The web page's is held: it lasts until ``until_s`` unless the page repeats it,
    so a page that lost its connection cannot leave the robot driving."""

    left_dps: int = 0
    right_dps: int = 0
    active: bool = False
    t_s: float = 0.0
    until_s: float | None = None

    @classmethod
    def held(cls, left_dps: int, right_dps: int, now_s: float, hold_s: float | None
             ) -> TeleopWish:
        """A wish lasting ``hold_s`` from ``now_s`` (None: latched until the next one)."""
        return cls(left_dps, right_dps, True, now_s, None if hold_s is None else now_s + hold_s)

    def expired(self, now_s: float) -> bool:
        """True for a held wish whose time has run out: the motors must stop."""
        return self.active and self.until_s is not None and now_s >= self.until_s


class Trajectory:
    """The driven trajectory: a bounded ring of (x_mm, y_mm), thinned by distance.

    Preallocated (numpy): its memory is taken once, not a tuple per point until it is full
    (5000 points: ~14 minutes of driving, which a long run's memory slope saw grow).
    """

    def __init__(self, max_points: int, min_step_mm: float = 50.0) -> None:
        self._lock = threading.Lock()
        self._xy = np.zeros((max(1, int(max_points)), 2))
        self._n = 0  # points added since the last clear
        self._last: tuple[float, float] | None = None  # the newest point (the thinning's)
        self._min_step_mm = min_step_mm

    def add(self, x_mm: float, y_mm: float) -> None:
        """Append a point unless it is within ``min_step_mm`` of the previous one."""
        with self._lock:
            last = self._last
            if last is not None and ((last[0] - x_mm) ** 2 + (last[1] - y_mm) ** 2
                                     < self._min_step_mm**2):
                return
            self._last = (float(x_mm), float(y_mm))
            self._xy[self._n % len(self._xy)] = self._last
            self._n += 1

    def clear(self) -> None:
        with self._lock:
            self._n = 0
            self._last = None

    def array(self) -> np.ndarray:
        """A copy as a (K,2) float array, oldest point first."""
        with self._lock:
            n, size = self._n, len(self._xy)
            if n <= size:
                return self._xy[:n].copy()
            i = n % size
            return np.concatenate([self._xy[i:], self._xy[:i]])

    def __len__(self) -> int:
        with self._lock:
            return min(self._n, len(self._xy))


class ErrorLog:
    """The last few errors and warnings people should see (bounded)."""

    def __init__(self, max_items: int = 20) -> None:
        self._lock = threading.Lock()
        self._items: deque[tuple[float, str]] = deque(maxlen=max_items)

    def add(self, t_s: float, message: str) -> None:
        with self._lock:
            self._items.append((t_s, message))

    def items(self) -> list[tuple[float, str]]:
        with self._lock:
            return list(self._items)


class SharedState:
    """All the daemon's shared state, one :class:`Cell` per struct."""

    def __init__(self, start_pose: Pose, trajectory_points: int = 5000) -> None:
        self.pose: Cell[RobotPose] = Cell(RobotPose(start_pose, "start"))
        self.localization: Cell[Localization] = Cell(Localization())
        self.scan: Cell[LatestScan] = Cell(LatestScan())
        self.base: Cell[BaseState] = Cell(BaseState())
        self.links: Cell[LinkHealth] = Cell(LinkHealth())
        self.plan: Cell[Plan] = Cell(Plan())
        self.driver: Cell[DriverState] = Cell(DriverState())
        self.teleop: Cell[TeleopWish] = Cell(TeleopWish())
        self.true_pose: Cell[Pose | None] = Cell(None)  # simulation only
        self.trajectory = Trajectory(trajectory_points)
        self.errors = ErrorLog()
        self.exit_requested = threading.Event()
        self._exit_lock = threading.Lock()
        self.exit_code = 0
        self.exit_reason = ""

    def request_exit(self, code: int, reason: str) -> None:
        """Ask the main thread to shut down; the first non-zero code wins."""
        with self._exit_lock:
            if code != 0 and self.exit_code == 0:
                self.exit_code = code
            if not self.exit_reason:
                self.exit_reason = reason
        self.exit_requested.set()

    def set_goals(self, doors: list[str], t_s: float, ended: RouteEnd = RouteEnd.NONE,
                  reason: str = "") -> Plan:
        """Replace the goal queue (an empty list clears it, ``ended`` and ``reason`` saying
        why, and keeps the list of doors already reached; a new list starts a new one)."""
        return self.plan.modify(
            lambda old: Plan(queue=tuple(doors), version=old.version + 1, ended=ended,
                             ended_reason=reason, t_s=t_s, arrived=() if doors else old.arrived)
        )
