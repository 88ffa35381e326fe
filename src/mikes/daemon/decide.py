"""The control step's decision, pure: inputs and memory in → decision and new memory out.

:func:`decide` is the safety gate and the mode logic of the control thread; it reads nothing but
its arguments and touches no lock, port or clock, so a table of cases tests it without threads.
When it answers :attr:`Action.NAVIGATE`, the control thread steps the navigator (under the
navigator's lock) and :func:`after_navigation` turns the navigator's answer into the decision.

The rules, in order:

1. stale or missing data (:func:`safety_reason`) → halt, ``stopped``, the reason (``starting``
   while the links have never been up, for ``STARTUP_GRACE_S`` after the start);
2. a keyboard wish → drive it on every new scan (forward only when nothing is inside the stop
   distance ahead); a held wish the page stopped repeating (:meth:`TeleopWish.expired`) → halt;
3. autopilot off → halt, ``idle``;
4. no goal → halt, with how the last goal list ended (arrived, arrived unconfirmed, STOP
   pressed, given up) or idle;
5. the pose may be driven on when localized or drivable (sure across the corridor and in
   heading while unsure along it: :attr:`mikes.state.Localization.steerable`); neither while
   driving: carry on by odometry for ``safety.lost_max_s``, then stand still for
   ``RELOCALIZE_PAUSE_S``, then turn in place until it may be driven on again; never localized
   → no driving on a guess: from a known start pose stand still for ``LOCALIZE_STILL_S`` after
   the goal (the localizer converges at rest), else (or after that) turn in place;
6. the route not planned yet → halt, ``planning``; no path → halt, ``failed``;
7. otherwise, on a new scan, navigate; the navigator's answer: arrived, arrived but not
   confirmed from the scan (``unconfirmed``, not counted as arrived), given up, or drive.

A halt sends ``@S`` on the transition from moving and then every ``STOP_REPEAT_S`` (a lost byte
costs nothing).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from enum import StrEnum

from mikes.daemon.motors import moves
from mikes.navigation.follower import FollowState
from mikes.params import SafetyParams
from mikes.records import MotorPower, Velocity
from mikes.state import Mode, Plan, RouteEnd, TeleopWish

RELOCALIZE_PAUSE_S = 1.0  # after "localization lost", stand still this long, then turn
STOP_REPEAT_S = 1.0  # while stopped, @S is repeated this often
STARTUP_GRACE_S = 10.0  # links not up this long after the start: a fault, no longer "starting"
LOCALIZE_STILL_S = 5.0  # not localized this long after a goal (start pose known): turn in place
FORWARD_REFUSED = "obstacle ahead: forward refused"
TELEOP_RELEASED = "teleop released: the page stopped repeating the command"


def safety_reason(
    now_s: float,
    params: SafetyParams,
    *,
    scan_t_s: float | None,
    base_t_s: float | None,
    lidar_up: bool,
    base_up: bool,
) -> str | None:
    """Why the motors must not move now (None: the data is fresh enough to act on).

    ``scan_t_s`` / ``base_t_s``: host receive times of the newest scan and status line (None:
    none yet); ``lidar_up`` / ``base_up``: the links' ports are open.
    """
    checks = (
        (base_up, base_t_s, params.base_max_age_ms, "base link down",
         "no status from the base board yet", "base link stale ({:.0f} ms without a status line)"),
        (lidar_up, scan_t_s, params.scan_max_age_ms, "lidar link down", "no lidar scan yet",
         "lidar scan too old ({:.0f} ms)"),
    )
    for up, t_s, max_ms, down, never, stale in checks:
        if not up:
            return down
        if t_s is None:
            return never
        age_ms = (now_s - t_s) * 1000.0
        if age_ms > max_ms:
            return stale.format(age_ms)
    return None


class Action(StrEnum):
    """What the control thread does with a decision."""

    HALT = "halt"  # motors stopped; ``@S`` when ``Decision.send_stop``
    DRIVE = "drive"  # send ``Decision.command``
    NAVIGATE = "navigate"  # step the navigator, then :func:`after_navigation`
    WAIT = "wait"  # nothing new to act on (no new scan): the motors keep the last command


@dataclass(frozen=True)
class Decision:
    action: Action
    mode: Mode
    reason: str = ""
    command: Velocity | MotorPower | None = None
    send_stop: bool = False


@dataclass(frozen=True)
class ControlInputs:
    """One step's view of the world (copied out of the shared state by the thread)."""

    now_s: float
    scan_t_s: float | None  # receive time of the newest scan (None: none yet)
    new_scan: bool  # a scan the last step did not see
    base_t_s: float | None  # receive time of the newest status line
    lidar_up: bool
    base_up: bool
    plan: Plan
    teleop: TeleopWish = TeleopWish()
    forward_clear: bool = True  # nothing inside the stop distance straight ahead
    autopilot: bool = True
    localized: bool = True
    #: not localized, but sure across the corridor and in heading (the navigator confirms the
    #: place along it at the goal): good enough to steer by
    drivable: bool = False
    ever_localized: bool = True
    trust_start_pose: bool = True  # the configured start pose is where the robot stands
    since_start_s: float = math.inf  # since the control loop started


@dataclass(frozen=True)
class ControlMemory:
    """What the control step remembers between steps."""

    lost_since_s: float | None = None  # localization lost since (while it had been localized)
    turning: bool = False  # turning in place to (re)localize
    moving: bool = False  # the last command turned a wheel
    last_stop_s: float = -math.inf  # when @S went out last
    links_ready: bool = False  # both links have been up (the start is over)


@dataclass(frozen=True)
class ControlParams:
    safety: SafetyParams
    turn_dps: int  # wheel speed of the in-place turn that gives the localizer new views

    @classmethod
    def from_teleop_turn(cls, safety: SafetyParams, teleop_turn_dps: int) -> ControlParams:
        return cls(safety, max(10, teleop_turn_dps // 2))


def halt(now_s: float, mem: ControlMemory, mode: Mode, reason: str,
         force: bool = False) -> tuple[Decision, ControlMemory]:
    """Motors stopped: ``@S`` on the transition (or ``force``), then every ``STOP_REPEAT_S``."""
    send = mem.moving or force or now_s - mem.last_stop_s >= STOP_REPEAT_S
    new = dataclasses.replace(mem, moving=False,
                              last_stop_s=now_s if send else mem.last_stop_s)
    return Decision(Action.HALT, mode, reason, send_stop=send), new


def drive(now_s: float, mem: ControlMemory, cmd: Velocity | MotorPower | None, mode: Mode,
          reason: str) -> tuple[Decision, ControlMemory]:
    """Send ``cmd``; a missing or zero command is a halt."""
    if cmd is None or not moves(cmd):
        return halt(now_s, mem, mode, reason or "holding still")
    return Decision(Action.DRIVE, mode, reason, cmd), dataclasses.replace(mem, moving=True)


def _ended(plan: Plan) -> tuple[Mode, str]:
    """The mode and reason of an empty goal queue: how the last list ended."""
    mode = {RouteEnd.ARRIVED: Mode.ARRIVED, RouteEnd.UNCONFIRMED: Mode.UNCONFIRMED,
            RouteEnd.STOPPED: Mode.STOPPED, RouteEnd.FAILED: Mode.FAILED}.get(plan.ended, Mode.IDLE)
    return mode, plan.ended_reason or ("no goal" if mode is Mode.IDLE else str(plan.ended))


def _turn(inp: ControlInputs, mem: ControlMemory, params: ControlParams,
          reason: str) -> tuple[Decision, ControlMemory]:
    """Turn in place (safe anywhere for a round robot): new views for the localizer."""
    mem = dataclasses.replace(mem, turning=True)
    if not inp.new_scan:
        return Decision(Action.WAIT, Mode.LOCALIZING, reason), mem
    w = params.turn_dps
    return drive(inp.now_s, mem, Velocity(w, -w), Mode.LOCALIZING, reason)


def decide(inp: ControlInputs, mem: ControlMemory,
           params: ControlParams) -> tuple[Decision, ControlMemory]:
    """The control step's decision (the rules of the module docstring)."""
    now = inp.now_s
    reason = safety_reason(now, params.safety, scan_t_s=inp.scan_t_s, base_t_s=inp.base_t_s,
                           lidar_up=inp.lidar_up, base_up=inp.base_up)
    if reason is not None:
        if not mem.links_ready and inp.since_start_s < STARTUP_GRACE_S:
            # the normal seconds of the links' bring-up (the lidar spins up): not a fault
            return halt(now, mem, Mode.STARTING, f"bringing up the links: {reason}")
        return halt(now, mem, Mode.STOPPED, reason)
    if not mem.links_ready:
        mem = dataclasses.replace(mem, links_ready=True)
    wish = inp.teleop
    if wish.active:
        if wish.expired(now):  # the page stopped repeating it (let go, or lost)
            return halt(now, mem, Mode.TELEOP, TELEOP_RELEASED)
        if not inp.new_scan:
            return Decision(Action.WAIT, Mode.TELEOP), mem
        forward = wish.left_dps + wish.right_dps > 0
        if forward and not inp.forward_clear:
            return drive(now, mem, None, Mode.TELEOP, FORWARD_REFUSED)
        return drive(now, mem, Velocity(int(wish.left_dps), int(wish.right_dps)), Mode.TELEOP,
                     "")
    if not inp.autopilot:
        return halt(now, mem, Mode.IDLE, "autopilot off")
    plan = inp.plan
    if not plan.queue:
        mode, why = _ended(plan)
        return halt(now, mem, mode, why)
    if inp.localized or inp.drivable:
        mem = dataclasses.replace(mem, lost_since_s=None)
    elif inp.ever_localized:
        if mem.lost_since_s is None:
            mem = dataclasses.replace(mem, lost_since_s=now)
        lost_for = now - mem.lost_since_s
        lost_max = params.safety.lost_max_s
        if lost_for > lost_max or not mem.moving or mem.turning:
            if lost_for <= lost_max + RELOCALIZE_PAUSE_S and not mem.turning:
                return halt(now, mem, Mode.STOPPED, "localization lost")
            return _turn(inp, mem, params, "localization lost: turning in place to relocalize")
        # a loss shorter than lost_max_s while driving: carry on by odometry
    else:
        # Never localized: no driving on a guess. From a known start pose the localizer
        # converges standing still (forced updates); without one, or when that takes too
        # long, turning in place gives it new views.
        if inp.trust_start_pose and now - plan.t_s < LOCALIZE_STILL_S:
            return halt(now, mem, Mode.LOCALIZING, "waiting for a sure position")
        return _turn(inp, mem, params, "turning in place to localize")
    mem = dataclasses.replace(mem, turning=False)
    if plan.planned_version != plan.version:
        return halt(now, mem, Mode.PLANNING, "planning the route")
    if plan.error:
        return halt(now, mem, Mode.FAILED, f"no path: {plan.error}")
    if not inp.new_scan:
        return Decision(Action.WAIT, Mode.DRIVING), mem
    return Decision(Action.NAVIGATE, Mode.DRIVING), mem


def after_navigation(now_s: float, mem: ControlMemory, state: FollowState, reason: str,
                     cmd: Velocity | MotorPower | None,
                     last_stop: str) -> tuple[Decision, ControlMemory]:
    """The decision from the navigator's step: arrived / arrived unconfirmed / gave up (``@S``
    at once) or drive."""
    if state is FollowState.ARRIVED:
        return halt(now_s, mem, Mode.ARRIVED, f"arrived at {last_stop}" if last_stop
                    else "arrived", force=True)
    if state is FollowState.UNCONFIRMED:
        return halt(now_s, mem, Mode.UNCONFIRMED, reason, force=True)
    if state is FollowState.FAILED:
        return halt(now_s, mem, Mode.FAILED, f"gave up: {reason}", force=True)
    return drive(now_s, mem, cmd, Mode.DRIVING, reason)
