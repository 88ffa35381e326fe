"""Pure pieces of the daemon: state cells, the safety rule, the motor gate."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from mikes.config import ConfigError, config_from_dict
from mikes.daemon.decide import safety_reason
from mikes.daemon.motors import Motors
from mikes.geometry import Pose
from mikes.params import SafetyParams
from mikes.records import BaseStatus, Stop, Velocity
from mikes.state import BaseState, Cell, Plan, SharedState, Trajectory

S = SafetyParams()


def fresh(**kw):
    args = dict(scan_t_s=9.95, base_t_s=9.99, lidar_up=True, base_up=True)
    args.update(kw)
    return safety_reason(10.0, S, **args)


def test_fresh_data_is_safe():
    assert fresh() is None


@pytest.mark.parametrize("kw, words", [
    ({"scan_t_s": 9.6}, "lidar scan too old"),
    ({"scan_t_s": None}, "no lidar scan"),
    ({"lidar_up": False}, "lidar link down"),
    ({"base_t_s": 9.7}, "base link stale"),
    ({"base_t_s": None}, "no status"),
    ({"base_up": False}, "base link down"),
])
def test_stale_or_missing_data_stops(kw, words):
    assert words in fresh(**kw)


def test_scan_age_threshold_is_the_config_value():
    assert fresh(scan_t_s=10.0 - 0.299) is None
    assert fresh(scan_t_s=10.0 - 0.301) is not None


def test_safety_thresholds_cannot_be_switched_off():
    for key, value in (("scan_max_age_ms", 0), ("scan_max_age_ms", 1e9),
                       ("base_max_age_ms", -1), ("check_period_ms", 10000)):
        with pytest.raises(ConfigError):
            config_from_dict({"safety": {key: value}})


def test_cell_copy_out_and_wait():
    cell = Cell(Plan())
    value, version = cell.get_versioned()
    done = threading.Event()

    def writer():
        cell.update(queue=("I17",))
        done.set()

    threading.Timer(0.05, writer).start()
    new, v2 = cell.wait_newer(version, 5.0)
    assert v2 > version and new.queue == ("I17",)
    assert value.queue == ()  # the old copy is untouched


def test_goal_queue_versions():
    st = SharedState(Pose(0, 0, 0))
    a = st.set_goals(["I17"], 1.0)
    b = st.set_goals(["I17"], 2.0)
    assert b.version == a.version + 1 and b.queue == ("I17",)


def test_trajectory_is_bounded_and_thinned():
    tr = Trajectory(max_points=10, min_step_mm=50)
    for i in range(100):
        tr.add(i * 10.0, 0.0)  # 10 mm steps: every 5th kept
    arr = tr.array()
    assert len(arr) == 10 and arr.shape == (10, 2)
    assert np.all(np.diff(arr[:, 0]) >= 50)
    assert arr[-1, 0] == 950.0 and arr[0, 0] == 500.0  # the newest ten, oldest first
    tr.add(955.0, 0.0)  # within 50 mm of the newest: not kept
    assert len(tr) == 10 and tr.array()[-1, 0] == 950.0
    tr.clear()
    assert len(tr) == 0 and tr.array().shape == (0, 2)
    tr.add(1.0, 2.0)
    assert tr.array().tolist() == [[1.0, 2.0]]


class FakeLink:
    """Records what the gate hands the link (the real link only queues it)."""

    def __init__(self):
        self.sent = []

    def send(self, cmd, tag=None):
        self.sent.append(cmd)
        return True


def test_motors_gate_sends_stop_then_nothing():
    link = FakeLink()
    m = Motors(link)
    assert m.send(Velocity(100, 100))
    m.shutdown()
    m.shutdown()
    assert not m.send(Velocity(100, 100))
    assert link.sent == [Velocity(100, 100), Stop()]


def test_a_command_computed_before_a_stop_is_refused():
    link = FakeLink()
    m = Motors(link)
    epoch = m.epoch  # the control step reads it before its inputs
    m.stop()  # the STOP button meanwhile
    assert not m.send(Velocity(100, 100), epoch=epoch)
    assert m.send(Velocity(100, 100), epoch=m.epoch)
    assert link.sent == [Stop(), Velocity(100, 100)] and m.refused == 1


def test_hold_sends_stop_first_and_refuses_motion_until_released_and_after():
    link = FakeLink()
    m = Motors(link)
    with m.hold():
        epoch = m.epoch  # read while held: still stale once the hold ends
        assert link.sent == [Stop()]
        assert not m.send(Velocity(100, 100))
    assert not m.send(Velocity(100, 100), epoch=epoch)
    assert m.send(Velocity(50, 50), epoch=m.epoch)
    assert link.sent == [Stop(), Velocity(50, 50)]


def test_signals_only_wake_the_main_thread():
    import signal

    from mikes.daemon.lifecycle import STOP_SIGNALS, SignalPipe, wake_only

    pipe = SignalPipe()
    pipe.install()
    try:
        for s in STOP_SIGNALS:
            assert signal.getsignal(s) is wake_only  # no Python code but a no-op
        assert wake_only.__code__.co_names == ()  # it calls, locks and logs nothing
        signal.raise_signal(signal.SIGTERM)
        assert pipe.wait(1.0) == signal.SIGTERM
        assert pipe.wait(0.0) is None
    finally:
        pipe.uninstall()
    assert signal.getsignal(signal.SIGTERM) is not wake_only


def test_after_start_the_stop_signals_still_only_wake(tmp_path):
    """The daemon's start (links, threads, web server, emulators) installs no handler of its
    own over the lifecycle's."""
    import signal

    from daemon_harness import base_config

    from mikes.daemon.core import Daemon
    from mikes.daemon.lifecycle import STOP_SIGNALS, SignalPipe, wake_only

    pipe = SignalPipe()
    pipe.install()
    daemon = Daemon(config_from_dict(base_config(tmp_path, 1.0, False)), sim=True, web_port=0)
    try:
        daemon.start()
        assert all(signal.getsignal(s) is wake_only for s in STOP_SIGNALS)
    finally:
        daemon.shutdown()
        pipe.uninstall()


def test_mcl_thread_pairs_each_scan_with_the_odometry_at_its_time_stamp():
    """Status lines newer than a scan are integrated already when it is processed: the
    increment fed to the localizer ends at the scan's own stamp, not at the newest odometry."""
    import types

    from mikes.config import Config
    from mikes.daemon.pose import PoseFusion
    from mikes.daemon.threads import MclThread, OdometryModule
    from mikes.geometry import Pose
    from mikes.navigation.follower import FollowState
    from mikes.records import BaseStatus, Scan
    from mikes.state import LatestScan, SharedState

    cfg = Config()
    start = Pose(0.0, 0.0, 0.0)
    state = SharedState(start)
    d = types.SimpleNamespace(config=cfg, state=state, fusion=PoseFusion(state, start),
                              stopping=threading.Event(), bmap=None, start_pose=start,
                              nav=types.SimpleNamespace(state=FollowState.IDLE, wants_scans=False))
    odo = OdometryModule(d)
    d.odometry_thread = odo

    def status(t_s: float, ticks: int) -> BaseStatus:
        return BaseStatus(t_s, None, ticks, ticks, 0, 0, (0, 0, 0), 0, 0, (0, 0, 0), (0, 0, 0))

    for i in range(11):  # straight ahead, 10 ticks per 0.1 s
        odo.push(status(0.1 * i, 10 * i))  # integrated at once
    fed = []

    class Recorder:
        particles = np.zeros((1, 3))

        def predict(self, delta):
            fed.append(delta)

        def update(self, scan, compass_deg=None, force=False):
            return True

        def estimate(self):
            from mikes.mcl.estimate import Estimate
            return Estimate(start, 1.0, 1.0, 1.0, False, 1, 0.0, [])

        def finish_update(self):
            pass

        def draw_ahead(self):
            pass

    mcl = MclThread(d)
    mcl.mcl = Recorder()
    per_tick = cfg.robot.wheel_perimeter_mm / cfg.robot.ticks_per_revolution
    for t_s in (0.2, 0.5):
        state.scan.set(LatestScan(Scan(t_s, np.zeros(1), np.zeros(1)), count=len(fed) + 1))
        mcl.step()
    # the second increment is the motion from 0.2 s to 0.5 s (30 ticks), though the odometry
    # has integrated up to 1.0 s
    assert fed[1].forward_mm == pytest.approx(30 * per_tick, rel=1e-6)
    assert odo.odometry.pose.y_mm == pytest.approx(100 * per_tick, rel=1e-6)


def test_localizer_publishes_only_after_an_update():
    """A scan the filter skips (too little motion) costs a predict and nothing else: no
    estimate, no copy of the particles, the published localization unchanged."""
    import types

    from mikes.config import Config
    from mikes.daemon.pose import PoseFusion
    from mikes.daemon.threads import MclThread
    from mikes.geometry import Pose
    from mikes.mcl.estimate import Estimate
    from mikes.navigation.follower import FollowState
    from mikes.records import Scan
    from mikes.state import LatestScan, SharedState

    start = Pose(0.0, 0.0, 0.0)
    state = SharedState(start)
    d = types.SimpleNamespace(config=Config(), state=state, fusion=PoseFusion(state, start),
                              stopping=threading.Event(), bmap=None, start_pose=start,
                              nav=types.SimpleNamespace(state=FollowState.IDLE, wants_scans=False),
                              odometry_thread=types.SimpleNamespace(pose_at=lambda t: start))
    calls = []

    class Filter:
        particles = np.zeros((1, 3))
        weights = np.ones(1)
        take = False

        def predict(self, delta):
            calls.append("predict")

        def update(self, scan, compass_deg=None, force=False):
            calls.append("update")
            return self.take

        def estimate(self):
            calls.append("estimate")
            return Estimate(start, 1.0, 1.0, 1.0, False, 1, 0.0, [])

        def finish_update(self):
            calls.append("resample")

        def draw_ahead(self):
            calls.append("ahead")

    mcl = MclThread(d)
    mcl.mcl = Filter()
    version = state.localization.get_versioned()[1]
    for i, take in enumerate((False, True)):
        mcl.mcl.take = take
        state.scan.set(LatestScan(Scan(0.1 * i, np.zeros(1), np.zeros(1)), count=i + 1))
        mcl.step()
        if not take:
            assert calls == ["predict", "update", "ahead"]  # (the next motion noise)
            assert state.localization.get_versioned()[1] == version
    # the resampling after the estimate is published, then the next motion noise
    assert calls[3:] == ["predict", "update", "estimate", "resample", "ahead"]
    assert state.localization.get_versioned()[1] > version
    assert state.localization.get().updates == 1 and len(mcl.update_ms_log) == 1


def _control():
    """A control thread (not started) on a bare daemon: config, state, a stop event."""
    import types

    from mikes.config import Config
    from mikes.daemon import ControlThread

    st = SharedState(Pose(0, 0, 0))
    d = types.SimpleNamespace(config=Config(), state=st, stopping=threading.Event())
    return ControlThread(d), st


def test_control_sleeps_until_the_newest_data_would_go_stale():
    """No polling: the control thread sleeps until its scan or status line would be too old
    (the safety limits), a lost-localization timer runs out, or the @S repeat while stopped."""
    import dataclasses

    from mikes.records import Scan
    from mikes.state import LatestScan

    ctl, st = _control()
    safety = ctl.d.config.safety
    scan = Scan(100.0, np.arange(0, 360, 1.0), np.full(360, 3000.0))
    st.scan.set(LatestScan(scan, 1))
    st.links.update(base_connected=True, lidar_connected=True)
    st.base.set(BaseState(BaseStatus(100.0, None, 0, 0, 0, 0, (0, 0, 0), 0, 0, (0, 0, 0),
                                     (0, 0, 0)), 1))
    ctl.memory = dataclasses.replace(ctl.memory, moving=True)
    first = min(safety.scan_max_age_ms, safety.base_max_age_ms) / 1000.0
    assert ctl.wait_s(100.0) == pytest.approx(first, abs=0.002)
    ctl.memory = dataclasses.replace(ctl.memory, lost_since_s=100.0)  # lost while driving
    assert ctl.wait_s(100.0) == pytest.approx(min(first, safety.lost_max_s), abs=0.002)
    # stopped and everything stale: only the @S repeat is due, a second after the stop
    ctl.memory = dataclasses.replace(ctl.memory, moving=False, lost_since_s=None,
                                     last_stop_s=100.0)
    assert ctl.wait_s(100.4) == pytest.approx(0.6, abs=0.002)
    ctl.wake()
    started = time.monotonic()
    ctl.wait_trigger()  # a wake (new scan, link change, goals, STOP) returns at once
    assert time.monotonic() - started < 0.5


def test_the_localizer_waits_for_the_control_step_of_its_scan():
    ctl, st = _control()
    started = time.monotonic()
    ctl.wait_handled(1, 0.05)  # nothing acted on yet: gives up after the bound
    assert time.monotonic() - started >= 0.04

    def boom():
        ctl._scan_count = 1
        raise RuntimeError("a failing step")

    ctl._decide = boom
    with pytest.raises(RuntimeError):
        ctl.step()
    started = time.monotonic()
    ctl.wait_handled(1, 5.0)  # even a failed step releases the localizer
    assert time.monotonic() - started < 1.0


def test_an_idle_control_loop_sleeps_through_scans_until_a_wish_or_the_stop_repeat():
    """Standing without a goal, with fresh data, a new scan changes nothing: it does not wake
    the control thread, the localizer does not wait for a step, and the thread sleeps until
    the @S repeat; a goal, a link change or a stop (wake) still wakes it at once."""
    import dataclasses

    from mikes.daemon.decide import Action, ControlInputs, ControlMemory, Decision
    from mikes.state import Mode, Plan, TeleopWish

    ctl, st = _control()
    fresh = dict(now_s=100.0, scan_t_s=99.95, new_scan=True, base_t_s=99.99, lidar_up=True,
                 base_up=True)
    halt = Decision(Action.HALT, Mode.IDLE, "no goal")
    ctl.memory = ControlMemory(links_ready=True, last_stop_s=99.6)
    assert ctl._idle_after(ControlInputs(plan=Plan(), **fresh), halt)
    # not idle: a goal, teleop, moving, stale data, or a step that drove
    assert not ctl._idle_after(ControlInputs(plan=Plan(queue=("I2",)), **fresh), halt)
    assert not ctl._idle_after(ControlInputs(plan=Plan(), teleop=TeleopWish(10, 10, True, 99.0),
                                             **fresh), halt)
    assert not ctl._idle_after(ControlInputs(plan=Plan(), **(fresh | {"scan_t_s": 99.0})), halt)
    assert not ctl._idle_after(ControlInputs(plan=Plan(), **fresh),
                               Decision(Action.DRIVE, Mode.TELEOP))
    ctl.memory = dataclasses.replace(ctl.memory, moving=True)
    assert not ctl._idle_after(ControlInputs(plan=Plan(), **fresh), halt)

    ctl.memory = ControlMemory(links_ready=True, last_stop_s=99.6)
    ctl.idle = True
    ctl.wake_for_scan()
    assert not ctl._wake.is_set()  # a scan does not wake an idle loop
    assert ctl.wait_s(100.0) == pytest.approx(0.6, abs=0.002)  # the @S repeat is next
    started = time.monotonic()
    ctl.wait_handled(5, 5.0)  # no step will come for the scan: the localizer goes on
    assert time.monotonic() - started < 0.5
    ctl.wake()  # a goal, STOP, teleop or a link change
    assert ctl._wake.is_set()
    ctl._wake.clear()
    ctl.idle = False
    ctl.wake_for_scan()  # driving: every scan wakes it
    assert ctl._wake.is_set()


def test_allocator_tuning_takes_effect_where_the_c_library_is_glibc():
    import platform

    from mikes import memory

    if platform.libc_ver()[0] != "glibc":
        pytest.skip("not glibc: the tuning is a no-op")
    assert memory.tune_allocator()
    assert memory.settle_allocator()
    memory.trim()  # returns whether pages were given back; it must not fail either way


def test_the_periodic_trim_waits_until_the_heap_has_grown(monkeypatch):
    from mikes import memory

    calls = []
    monkeypatch.setattr(memory, "trim", lambda: calls.append(1) or True)
    t = memory.PeriodicTrim(growth_mb=2.0)
    assert not t.step(140.0) and t.at_mb == 140.0  # the first check: the baseline
    # the next updates take the same pages again: no trim, which would only make them fault
    assert not t.step(139.0) and not t.step(141.9)
    assert t.step(142.5) and t.at_mb == 142.5  # grown by more than 2 MB: trimmed
    assert not t.step(143.0)
    assert t.step(144.6) and t.at_mb == 144.6
    assert memory.resident_mb() is None or memory.resident_mb() > 1.0
    monkeypatch.setattr(memory, "resident_mb", lambda: None)
    assert t.step() and len(calls) == 3 and t.trims == 3  # no resident set to read: trims
    fresh = memory.PeriodicTrim(growth_mb=2.0)
    assert fresh.step() and len(calls) == 4  # nor at the first check


def test_the_localizer_trims_after_a_big_cloud_and_once_per_place_found():
    from mikes.daemon.threads import trim_due

    assert trim_due(2000, 10000, False, False)  # the global cloud shrank: its pages go back
    assert not trim_due(2000, 2000, False, False)  # searching at the floor: nothing to give
    assert trim_due(2000, 2000, True, False)  # the place found: the start's pages go back
    assert not trim_due(2000, 2000, True, True)  # tracking: its own pages stay in use
    assert trim_due(2000, 2400, True, False)  # found again after a kidnapping


def test_the_localizer_wakes_once_per_scan_from_the_control_step():
    """While control acts on scans, the localizer sleeps on the control step, not on the scan
    cell: a new scan alone does not end its wait (the bound does), the step that acted on it
    does; an idle control loop leaves it to wait for scans."""
    import types

    from mikes.daemon.threads import AFTER_CONTROL_MAX_S, MclThread
    from mikes.records import Scan
    from mikes.state import LatestScan

    ctl, st = _control()
    d = types.SimpleNamespace(config=ctl.d.config, state=st, stopping=threading.Event(),
                              control_thread=ctl)
    mcl = MclThread(d)
    st.scan.set(LatestScan(Scan(0.1, np.zeros(1), np.zeros(1)), count=1))
    started = time.monotonic()
    mcl.wait_trigger()  # the scan is in, no step acted on it: only the bound ends the wait
    assert time.monotonic() - started >= 0.8 * AFTER_CONTROL_MAX_S
    assert st.scan.get_versioned()[0].count == 1 and mcl._seen_count == 1

    def act():
        time.sleep(0.2)
        st.scan.set(LatestScan(Scan(0.2, np.zeros(1), np.zeros(1)), count=2))
        ctl._decide = lambda: setattr(ctl, "_scan_count", 2)
        ctl.step()

    ctl_wait = AFTER_CONTROL_MAX_S
    waker = threading.Thread(target=act)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr("mikes.daemon.threads.AFTER_CONTROL_MAX_S", 5.0)
        waker.start()
        started = time.monotonic()
        mcl.wait_trigger()  # the step for scan 2 wakes it
        took = time.monotonic() - started
    waker.join()
    assert 0.15 <= took < 4.0 and mcl._seen_count == 2
    ctl.idle = True  # idle: a scan is what ends the wait
    st.scan.set(LatestScan(Scan(0.3, np.zeros(1), np.zeros(1)), count=3))
    started = time.monotonic()
    mcl.wait_trigger()
    assert time.monotonic() - started < 0.5 + ctl_wait and mcl._seen_count == 3
