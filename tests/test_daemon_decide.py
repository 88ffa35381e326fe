"""The control step's decision as a table: inputs and memory in, decision and memory out (no
threads, no clock, no ports)."""

from __future__ import annotations

import dataclasses

import pytest

from mikes.daemon.decide import (
    FORWARD_REFUSED,
    LOCALIZE_STILL_S,
    RELOCALIZE_PAUSE_S,
    STARTUP_GRACE_S,
    STOP_REPEAT_S,
    TELEOP_RELEASED,
    Action,
    ControlInputs,
    ControlMemory,
    ControlParams,
    after_navigation,
    decide,
)
from mikes.navigation.follower import FollowState
from mikes.params import SafetyParams
from mikes.records import Velocity
from mikes.state import Mode, Plan, RouteEnd, TeleopWish

NOW = 100.0
P = ControlParams.from_teleop_turn(SafetyParams(), teleop_turn_dps=100)
PLANNED = Plan(queue=("I2",), version=3, planned_version=3)
MOVING = ControlMemory(moving=True, last_stop_s=NOW - 5.0)
STILL = ControlMemory(moving=False, last_stop_s=NOW - 0.1)


def inputs(**kw) -> ControlInputs:
    """Fresh data from both links, a new scan, a planned goal, localized."""
    base = dict(now_s=NOW, scan_t_s=NOW - 0.05, new_scan=True, base_t_s=NOW - 0.01,
                lidar_up=True, base_up=True, plan=PLANNED)
    base.update(kw)
    return ControlInputs(**base)


# (case, inputs, memory, action, mode, words in the reason, @S now)
CASES = [
    ("fresh data, planned goal, new scan", inputs(), MOVING,
     Action.NAVIGATE, Mode.DRIVING, "", False),
    ("no new scan: leave the command", inputs(new_scan=False), MOVING,
     Action.WAIT, Mode.DRIVING, "", False),
    ("old scan", inputs(scan_t_s=NOW - 0.35), MOVING,
     Action.HALT, Mode.STOPPED, "lidar scan too old", True),
    ("stale base", inputs(base_t_s=NOW - 0.3), MOVING,
     Action.HALT, Mode.STOPPED, "base link stale", True),
    ("lidar link down", inputs(lidar_up=False), MOVING,
     Action.HALT, Mode.STOPPED, "lidar link down", True),
    ("no scan yet", inputs(scan_t_s=None), STILL,
     Action.HALT, Mode.STOPPED, "no lidar scan", False),
    ("stopped a moment ago: no repeat yet", inputs(plan=Plan()), STILL,
     Action.HALT, Mode.IDLE, "no goal", False),
    ("stopped long ago: @S repeated", inputs(plan=Plan()),
     ControlMemory(last_stop_s=NOW - STOP_REPEAT_S - 0.01),
     Action.HALT, Mode.IDLE, "no goal", True),
    ("arrived", inputs(plan=Plan(ended=RouteEnd.ARRIVED, ended_reason="arrived at I2")), MOVING,
     Action.HALT, Mode.ARRIVED, "arrived at I2", True),
    ("arrived, unconfirmed: not counted as arrived",
     inputs(plan=Plan(ended=RouteEnd.UNCONFIRMED,
                      ended_reason="at I4: arrived, unconfirmed: ±900 mm along the corridor")),
     MOVING, Action.HALT, Mode.UNCONFIRMED, "arrived, unconfirmed", True),
    ("STOP pressed", inputs(plan=Plan(ended=RouteEnd.STOPPED, ended_reason="STOP pressed")),
     STILL, Action.HALT, Mode.STOPPED, "STOP pressed", False),
    ("given up", inputs(plan=Plan(ended=RouteEnd.FAILED, ended_reason="gave up: no progress")),
     STILL, Action.HALT, Mode.FAILED, "gave up", False),
    ("autopilot off", inputs(autopilot=False), MOVING,
     Action.HALT, Mode.IDLE, "autopilot off", True),
    ("not planned yet", inputs(plan=dataclasses.replace(PLANNED, planned_version=2)), MOVING,
     Action.HALT, Mode.PLANNING, "planning", True),
    ("no path", inputs(plan=dataclasses.replace(PLANNED, error="no free path")), STILL,
     Action.HALT, Mode.FAILED, "no path: no free path", False),
    ("teleop forward, clear", inputs(teleop=TeleopWish(200, 200, True)), STILL,
     Action.DRIVE, Mode.TELEOP, "", False),
    ("teleop forward into an obstacle",
     inputs(teleop=TeleopWish(200, 200, True), forward_clear=False), MOVING,
     Action.HALT, Mode.TELEOP, FORWARD_REFUSED, True),
    ("teleop backward ignores what is ahead",
     inputs(teleop=TeleopWish(-200, -200, True), forward_clear=False), STILL,
     Action.DRIVE, Mode.TELEOP, "", False),
    ("teleop without a new scan", inputs(teleop=TeleopWish(200, 200, True), new_scan=False),
     MOVING, Action.WAIT, Mode.TELEOP, "", False),
    ("held teleop wish not repeated in time", inputs(teleop=TeleopWish.held(200, 200, NOW - 1.0,
                                                                           0.5)),
     MOVING, Action.HALT, Mode.TELEOP, TELEOP_RELEASED, True),
    ("held teleop wish still fresh", inputs(teleop=TeleopWish.held(200, 200, NOW - 0.1, 0.5)),
     STILL, Action.DRIVE, Mode.TELEOP, "", False),
    ("stale data beats teleop", inputs(teleop=TeleopWish(200, 200, True), lidar_up=False),
     MOVING, Action.HALT, Mode.STOPPED, "lidar link down", True),
    ("global start, not localized yet: turn",
     inputs(localized=False, ever_localized=False, trust_start_pose=False), STILL,
     Action.DRIVE, Mode.LOCALIZING, "turning in place to localize", False),
    ("known start pose, never localized, goal just given: stand still for it",
     inputs(localized=False, ever_localized=False,
            plan=dataclasses.replace(PLANNED, t_s=NOW - 1.0)), MOVING,
     Action.HALT, Mode.LOCALIZING, "waiting for a sure position", True),
    ("known start pose, never localized for too long: turn",
     inputs(localized=False, ever_localized=False,
            plan=dataclasses.replace(PLANNED, t_s=NOW - LOCALIZE_STILL_S - 0.1)), STILL,
     Action.DRIVE, Mode.LOCALIZING, "turning in place to localize", False),
    ("links coming up after the start", inputs(lidar_up=False, since_start_s=2.0), STILL,
     Action.HALT, Mode.STARTING, "bringing up the links: lidar link down", False),
    ("links never up long after the start: a fault",
     inputs(lidar_up=False, since_start_s=STARTUP_GRACE_S + 1), STILL,
     Action.HALT, Mode.STOPPED, "lidar link down", False),
    ("links down again after they were up: a fault", inputs(lidar_up=False, since_start_s=2.0),
     dataclasses.replace(MOVING, links_ready=True),
     Action.HALT, Mode.STOPPED, "lidar link down", True),
    ("lost while standing: stop",
     inputs(localized=False), STILL,
     Action.HALT, Mode.STOPPED, "localization lost", False),
    ("not localized but drivable (sure across the corridor): drive on",
     inputs(localized=False, drivable=True), STILL,
     Action.NAVIGATE, Mode.DRIVING, "", False),
    ("never localized but drivable from the start: drive on",
     inputs(localized=False, drivable=True, ever_localized=False,
            plan=dataclasses.replace(PLANNED, t_s=NOW - 1.0)), STILL,
     Action.NAVIGATE, Mode.DRIVING, "", False),
]


@pytest.mark.parametrize("case, inp, mem, action, mode, words, stop", CASES,
                         ids=[c[0] for c in CASES])
def test_decision_table(case, inp, mem, action, mode, words, stop):
    d, new = decide(inp, mem, P)
    assert (d.action, d.mode) == (action, mode)
    assert words in d.reason
    assert d.send_stop is stop
    if action is Action.HALT:
        assert not new.moving
    if action is Action.DRIVE:
        assert new.moving and d.command is not None


def test_teleop_drives_the_wished_speeds():
    d, _ = decide(inputs(teleop=TeleopWish(120, -80, True)), STILL, P)
    assert d.command == Velocity(120, -80)


def test_a_short_loss_while_driving_carries_on_then_stops_then_turns():
    lost_max = P.safety.lost_max_s
    mem = MOVING
    d, mem = decide(inputs(localized=False), mem, P)  # the loss begins: carry on
    assert d.action is Action.NAVIGATE and mem.lost_since_s == NOW
    t = NOW + lost_max + 0.05  # longer than lost_max_s: stand still
    d, mem = decide(inputs(now_s=t, scan_t_s=t, base_t_s=t, localized=False), mem, P)
    assert (d.action, d.mode, d.reason) == (Action.HALT, Mode.STOPPED, "localization lost")
    assert d.send_stop  # it was moving
    t = NOW + lost_max + RELOCALIZE_PAUSE_S + 0.05  # the pause is over: turn in place
    d, mem = decide(inputs(now_s=t, scan_t_s=t, base_t_s=t, localized=False), mem, P)
    assert d.action is Action.DRIVE and d.mode is Mode.LOCALIZING
    assert d.command.left_dps == -d.command.right_dps > 0 and mem.turning
    d, mem = decide(inputs(now_s=t + 0.1, scan_t_s=t + 0.1, base_t_s=t + 0.1), mem, P)
    assert d.action is Action.NAVIGATE and not mem.turning and mem.lost_since_s is None


@pytest.mark.parametrize("state, cmd, action, mode, words", [
    (FollowState.ARRIVED, None, Action.HALT, Mode.ARRIVED, "arrived at I2"),
    (FollowState.FAILED, None, Action.HALT, Mode.FAILED, "gave up: stuck"),
    (FollowState.UNCONFIRMED, None, Action.HALT, Mode.UNCONFIRMED, "arrived, unconfirmed"),
    (FollowState.CONFIRMING, None, Action.HALT, Mode.DRIVING, "confirming the place"),
    (FollowState.FOLLOWING, Velocity(200, 180), Action.DRIVE, Mode.DRIVING, ""),
    (FollowState.FOLLOWING, Velocity(0, 0), Action.HALT, Mode.DRIVING, "holding still"),
])
def test_after_navigation(state, cmd, action, mode, words):
    reason = {FollowState.FAILED: "stuck",
              FollowState.UNCONFIRMED: "arrived, unconfirmed: ±900 mm along the corridor",
              FollowState.CONFIRMING: "confirming the place"}.get(state, "")
    d, new = after_navigation(NOW, STILL, state, reason, cmd, "I2")
    assert (d.action, d.mode) == (action, mode) and words in d.reason
    if state in (FollowState.ARRIVED, FollowState.FAILED, FollowState.UNCONFIRMED):
        assert d.send_stop  # at once, even right after another @S
