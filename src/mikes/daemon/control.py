"""The control thread: a thin loop around the pure decision (:mod:`mikes.daemon.decide`).

It sleeps until it is woken (:meth:`ControlThread.wake`: a new scan, a link opening or closing,
new goals, STOP, the keyboard) or until the decision could change without new data (the newest
scan or status line going stale, a lost-localization timer, the ``@S`` repeat): it never polls,
and stale data stops the motors the moment it is stale. Then it copies its inputs out of the
shared state, asks
:func:`~mikes.daemon.decide.decide`, steps the navigator when told to, sends the one motor
command through the gate and publishes the mode and reason. A web teleop wish that was not
repeated in time (:meth:`~mikes.state.TeleopWish.expired`) → ``@S`` on the next step.

A motion command carries the gate's epoch read before the inputs: a stop that came in while
the step ran (the STOP button, a new goal) makes the gate refuse the command.
"""

from __future__ import annotations

import dataclasses
import logging
import threading
import time
from typing import TYPE_CHECKING

import numpy as np

from mikes.daemon.decide import (
    RELOCALIZE_PAUSE_S,
    STOP_REPEAT_S,
    Action,
    ControlInputs,
    ControlMemory,
    ControlParams,
    Decision,
    after_navigation,
    decide,
    safety_reason,
)
from mikes.daemon.history import History
from mikes.daemon.motors import command_text
from mikes.daemon.threads import ModuleThread, later_legs_xy
from mikes.geometry import Pose
from mikes.navigation.follower import FollowState
from mikes.records import Scan
from mikes.state import Mode, Plan, RouteEnd

if TYPE_CHECKING:
    from mikes.daemon.core import Daemon

log = logging.getLogger(__name__)

ETA_PRIOR_S = 10.0  # the ETA's speed: the cruising speed counts as this much driving already
DUE_SLACK_S = 0.001  # wake this long after a deadline, so that the data is past it


class ControlThread(ModuleThread):
    """Safety + navigator (follower, temporary obstacles, driver): the one motor command."""

    def __init__(self, daemon: Daemon) -> None:
        cfg = daemon.config
        super().__init__(daemon, "control", cfg.safety.check_period_ms / 1000.0)
        self.params = ControlParams.from_teleop_turn(cfg.safety, cfg.daemon.teleop_turn_dps)
        self.memory = ControlMemory()
        self._scan_count = 0
        #: scan-to-command latency (ms) of every driving command, measured when the base link's
        #: writer has written it (see :meth:`note_written`)
        self.latencies_ms = History(20000)
        #: (step start, receive time of the new scan it acts on), monotonic s (for the bench)
        self.scan_steps = History(20000, 2)
        self.clock = time.monotonic  # what "now" is (tests step it by hand)
        self._started_s = self.clock()
        # the ETA's measured speed: distance and time driven for the current goal list
        self._eta_version = -1
        self._driven_mm = 0.0
        self._driven_s = 0.0
        self._last_sample: tuple[float, float, float] | None = None
        self._wake = threading.Event()
        self._handled = 0  # count of the newest scan a step has looked at
        self._handled_cond = threading.Condition()
        #: the last step found nothing a new scan could change (see :meth:`_idle_after`)
        self.idle = False

    def wake(self) -> None:
        """Decide now: new data or a new wish (called from other threads)."""
        self._wake.set()

    def wake_for_scan(self) -> None:
        """A new scan (from the lidar link's thread): decide now, unless idle; an idle robot
        sleeps until a deadline or a wish (goals, STOP, teleop, a link change) wakes it."""
        if not self.idle:
            self._wake.set()

    def wait_trigger(self) -> None:
        self._wake.wait(self.wait_s(self.clock()))
        self._wake.clear()

    def wait_s(self, now: float) -> float:
        """How long the decision cannot change without new data (which wakes the thread): until
        the newest scan or status line goes stale, a lost-localization timer runs out or the
        ``@S`` repeat is due; ``period_s`` when none of these is pending, at most
        STOP_REPEAT_S."""
        p = self.d.config.safety
        mem = self.memory
        due = [] if mem.moving else [mem.last_stop_s + STOP_REPEAT_S]
        if self.idle:
            # standing without a goal: the motors are stopped and nothing moves them without
            # a wish, which wakes the thread; a link going stale shows at the @S repeat
            return min(max(min(due) - now, 0.0) + DUE_SLACK_S, STOP_REPEAT_S)
        scan = self.d.state.scan.get().scan
        if scan is not None:
            due.append(scan.t_s + p.scan_max_age_ms / 1000.0)
        base_t = self.d.state.base.get().last_s
        if base_t:
            due.append(base_t + p.base_max_age_ms / 1000.0)
        if mem.lost_since_s is not None:
            due.append(mem.lost_since_s + p.lost_max_s)
            due.append(mem.lost_since_s + p.lost_max_s + RELOCALIZE_PAUSE_S)
        future = [t for t in due if t >= now]
        wait = min(future) - now + DUE_SLACK_S if future else self.period_s
        return min(wait, STOP_REPEAT_S)

    def wait_handled(self, count: int, timeout_s: float) -> None:
        """Block until the scan numbered ``count`` has been acted on (at most ``timeout_s``).

        The localizer waits for this before its update of the same scan: both wake on every
        scan, and the motor command, which needs the interpreter lock for a millisecond or
        two, would otherwise queue behind the update's several milliseconds for it."""
        if self.idle:
            return  # no step will act on the scan (see wake_for_scan)
        deadline = time.monotonic() + timeout_s
        with self._handled_cond:
            while self._handled < count and not self.idle:
                left = deadline - time.monotonic()
                if left <= 0:
                    return
                self._handled_cond.wait(left)

    def note_written(self, _cmd, tag: object, t_s: float) -> None:
        """From the base writer: a command tagged with its scan's receive time went out."""
        if isinstance(tag, float):
            self.latencies_ms.append((t_s - tag) * 1000.0)

    # -- the loop step --------------------------------------------------------------------------
    def step(self) -> None:
        try:
            self._decide()
        finally:
            with self._handled_cond:
                self._handled = self._scan_count
                self._handled_cond.notify_all()

    def _decide(self) -> None:
        d = self.d
        epoch = d.motors.epoch  # before the inputs: a later stop voids this step's command
        now = self.clock()
        latest = d.state.scan.get()
        scan = latest.scan
        new_scan = scan is not None and latest.count != self._scan_count
        self._scan_count = latest.count
        if new_scan:
            self.scan_steps.append((time.monotonic(), scan.t_s))
        inp = self._inputs(now, scan, new_scan)
        was_ready = self.memory.links_ready
        decision, self.memory = decide(inp, self.memory, self.params)
        if self.memory.links_ready and not was_ready:
            log.info("links up after %.1f s", now - self._started_s)
        if decision.action is Action.NAVIGATE:
            decision = self._navigate(now, inp.plan, scan)
        self._apply(now, decision, epoch, scan)
        self.idle = self._idle_after(inp, decision)

    def _idle_after(self, inp: ControlInputs, decision: Decision) -> bool:
        """Whether only time or a wish can change the next decision: halted and still, no
        goal, no teleop, the links up and fresh. A new scan then changes nothing, so it does
        not wake the thread (10 wake-ups a second while the robot waits for a goal)."""
        return (decision.action is Action.HALT and not self.memory.moving
                and self.memory.links_ready and not inp.plan.queue and not inp.teleop.active
                and safety_reason(inp.now_s, self.params.safety, scan_t_s=inp.scan_t_s,
                                  base_t_s=inp.base_t_s, lidar_up=inp.lidar_up,
                                  base_up=inp.base_up) is None)

    def _inputs(self, now: float, scan: Scan | None, new_scan: bool) -> ControlInputs:
        st = self.d.state
        links = st.links.get()
        teleop = st.teleop.get()
        loc = st.localization.get()
        forward_clear = True
        if teleop.active and new_scan and teleop.left_dps + teleop.right_dps > 0:
            forward_clear = self.d.nav.driver.forward_clear(scan)
        return ControlInputs(
            now_s=now, scan_t_s=scan.t_s if scan is not None else None, new_scan=new_scan,
            base_t_s=st.base.get().last_s or None, lidar_up=links.lidar_connected,
            base_up=links.base_connected, plan=st.plan.get(), teleop=teleop,
            forward_clear=forward_clear, autopilot=st.driver.get().autopilot,
            localized=loc.localized, drivable=loc.drivable,
            ever_localized=self.d.fusion.ever_localized,
            trust_start_pose=self.d.trust_start_pose, since_start_s=now - self._started_s,
        )

    def _navigate(self, now: float, plan: Plan, scan: Scan) -> Decision:
        """Step the navigator (under its lock, shared with the planner) and publish progress."""
        d = self.d
        with d.nav_lock:
            if d.state.plan.get().version != plan.version:  # replaced meanwhile: not this one
                return Decision(Action.WAIT, Mode.DRIVING)
            pose = d.state.pose.get().pose
            estimate = d.state.localization.get().estimate  # the pose's trust, arrival check
            mcl = getattr(d, "mcl_thread", None)  # its odometry calibration, for the track
            cmd, st = d.nav.step(pose, scan, now, new_scan=True, estimate=estimate,
                                 odometry=d.fusion.odometry_pose(),
                                 calibration=mcl.calibration if mcl is not None else None)
            prog = d.nav.progress()
            later_xy = later_legs_xy(d.nav) if prog.arrived != plan.arrived or st.replanned else ()
        if prog.arrived != plan.arrived or st.replanned:
            for name in prog.arrived[len(plan.arrived):]:
                log.info("arrived at %s", name)
            done = st.state is FollowState.ARRIVED and prog.goal_names
            ended = RouteEnd.ARRIVED if done else RouteEnd.NONE
            why = f"arrived at {prog.goal_names[-1]}" if done else ""
            xy, version = prog.path_xy, plan.version
            d.state.plan.modify(lambda p: p if p.version != version else dataclasses.replace(
                p, queue=prog.queue, arrived=prog.arrived, path_xy=xy, ended=ended,
                ended_reason=why, later_xy=later_xy,
                goal_xy=tuple(float(v) for v in xy[-1]) if len(xy) else None))
        last = prog.goal_names[-1] if prog.goal_names else ""
        if st.state is FollowState.UNCONFIRMED:
            # standing at the door's goal point, but the scan did not confirm the place: said
            # so, not counted as arrived
            log.warning("at %s: %s", last, st.reason)
            d.state.set_goals([], time.monotonic(), ended=RouteEnd.UNCONFIRMED,
                              reason=f"unconfirmed at {last}: {st.reason}")
        elif st.state is FollowState.FAILED:
            d.goal_failed(", ".join(prog.queue), st.reason)
        elif prog.remaining_mm is not None and st.state is not FollowState.ARRIVED:
            d.state.driver.update(distance_to_goal_mm=prog.goal_distance_mm,
                                  remaining_mm=prog.remaining_mm,
                                  eta_s=prog.remaining_mm / self._speed_mm_s(now, pose,
                                                                             plan.version),
                                  follower_state=str(st.state.value))
        decision, self.memory = after_navigation(now, self.memory, st.state, st.reason, cmd, last)
        return decision

    def _apply(self, now: float, decision: Decision, epoch: int, scan: Scan | None) -> None:
        """Send the decision's command (or ``@S``) and publish the mode and reason."""
        if decision.action is Action.WAIT:
            return
        motors = self.d.motors
        if decision.action is Action.DRIVE:
            motors.send(decision.command, epoch=epoch, tag=scan.t_s if scan else None)
            last = command_text(decision.command)
        else:
            if decision.send_stop:
                motors.stop()
            last = "Stop"
        drv = self.d.state.driver.get()
        changed = drv.mode != decision.mode or drv.reason != decision.reason
        if changed:
            if decision.mode is Mode.STOPPED and decision.action is Action.HALT:
                log.warning("safety stop: %s", decision.reason)
            else:
                log.info("driver: %s%s", decision.mode,
                         f" ({decision.reason})" if decision.reason else "")
        if changed or decision.action is Action.DRIVE:
            self.d.state.driver.update(mode=decision.mode, reason=decision.reason,
                                       last_command=last, commands_sent=motors.sent, t_s=now)

    def _speed_mm_s(self, now: float, pose: Pose, version: int) -> float:
        """The speed the ETA divides by: the driver's cruising speed at first, moving to the
        robot's measured average speed on this goal list as it drives (the cruising speed
        weighs as ETA_PRIOR_S seconds of driving, so the slow first metres and a turn at a stop
        do not make the ETA jump; pauses between navigation steps are not counted)."""
        if version != self._eta_version:
            self._eta_version = version
            self._driven_mm = self._driven_s = 0.0
            self._last_sample = None
        last = self._last_sample
        if last is not None and 0.0 < now - last[0] < 0.5:
            self._driven_s += now - last[0]
            self._driven_mm += float(np.hypot(pose.x_mm - last[1], pose.y_mm - last[2]))
        self._last_sample = (now, pose.x_mm, pose.y_mm)
        nominal = self.d.config.driver.max_speed_mm_s
        speed = (nominal * ETA_PRIOR_S + self._driven_mm) / (ETA_PRIOR_S + self._driven_s)
        return max(speed, 50.0)
