"""Pure pieces of the daemon: state cells, the safety rule, distances along a path, motors."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from mikes.config import ConfigError, config_from_dict
from mikes.daemon import Motors, safety_reason
from mikes.geometry import Pose
from mikes.params import SafetyParams
from mikes.records import Stop, Velocity
from mikes.state import Cell, Plan, SharedState, Trajectory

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


class FakeLink:
    def __init__(self):
        self.sent = []

    def send(self, cmd):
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


# --------------------------------------------------------------------------------------------
# The control thread's decisions, with a fake navigator and a fake motor link


class FakeNav:
    """Always drives forward (a stand-in for the Navigator)."""

    def __init__(self):
        from mikes.navigation.driver import Driver

        self.driver = Driver()
        self.leg = 0
        self.goal_names = ["I2"]
        self.route = None
        self.current_path = np.array([[0.0, 0.0], [0.0, 5000.0]])

    def step(self, pose, scan, t_s, new_scan=True, estimate=None):
        from mikes.navigation.follower import FollowerOutput, FollowState
        from mikes.navigation.navigator import NavStatus

        out = FollowerOutput(FollowState.FOLLOWING, 0.0, 1.0, remaining_mm=4000.0,
                             goal_distance_mm=4000.0)
        return Velocity(200, 200), NavStatus(FollowState.FOLLOWING, "", False, out)


def make_control():
    import types

    from mikes.config import Config
    from mikes.daemon import ControlThread
    from mikes.records import Scan
    from mikes.state import LatestScan, Localization

    cfg = Config()
    st = SharedState(Pose(0, 0, 0))
    link = FakeLink()
    d = types.SimpleNamespace(config=cfg, state=st, motors=Motors(link), nav=FakeNav(),
                              nav_lock=threading.Lock(),
                              fusion=types.SimpleNamespace(ever_localized=True),
                              trust_start_pose=True, stopping=threading.Event(),
                              goal_failed=lambda *a: None)
    ctl = ControlThread(d)
    now = [100.0]

    def feed(scan_age_s=0.0, base_age_s=0.0, localized=True):
        t = now[0]
        scan = Scan(t - scan_age_s, np.arange(0, 360, 1.0), np.full(360, 3000.0),
                    np.full(360, 47, np.uint8), np.ones(360, bool))
        old = st.scan.get()
        st.scan.set(LatestScan(scan, old.count + 1))
        st.links.update(base_connected=True, lidar_connected=True, base_last_s=t - base_age_s,
                        lidar_last_s=t - scan_age_s)
        st.localization.set(Localization(pose=Pose(0, 0, 0), localized=localized))
        ctl.clock = lambda: t
        ctl.step()
        now[0] += 0.1

    plan = st.set_goals(["I2"], 0.0)
    st.plan.update(planned_version=plan.version, path_xy=d.nav.current_path)
    return ctl, st, link, feed, now


def test_control_drives_on_fresh_data():
    ctl, st, link, feed, _ = make_control()
    feed()
    assert link.sent[-1] == Velocity(200, 200)
    assert st.driver.get().mode == "driving"


@pytest.mark.parametrize("kw, words", [
    ({"scan_age_s": 0.35}, "lidar scan too old"),
    ({"base_age_s": 0.3}, "base link stale"),
])
def test_control_stops_on_stale_data(kw, words):
    ctl, st, link, feed, _ = make_control()
    feed()
    feed(**kw)
    assert link.sent[-1] == Stop()
    drv = st.driver.get()
    assert drv.mode == "stopped" and words in drv.reason


def test_control_stops_when_localization_is_lost_while_driving():
    ctl, st, link, feed, _ = make_control()
    feed()
    feed(localized=False)  # a short loss: carry on by odometry
    assert link.sent[-1] == Velocity(200, 200)
    for _ in range(6):  # 0.6 s > safety.lost_max_s
        feed(localized=False)
    assert link.sent[-1] == Stop()
    drv = st.driver.get()
    assert drv.mode == "stopped" and drv.reason == "localization lost"


def test_control_turns_in_place_to_relocalize_after_the_pause():
    ctl, st, link, feed, _ = make_control()
    feed()
    for _ in range(20):  # 2 s lost > lost_max_s + the pause
        feed(localized=False)
    left, right = link.sent[-1].left_dps, link.sent[-1].right_dps
    assert left == -right and left > 0  # in place, no travel
    drv = st.driver.get()
    assert drv.mode == "localizing" and "relocalize" in drv.reason
    feed()  # localized again: back to driving
    assert link.sent[-1] == Velocity(200, 200)
