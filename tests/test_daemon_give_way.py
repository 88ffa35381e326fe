"""The pictures give way to the localizer: a frame starts once the newest scan's control step
and update are done, and pauses between its steps while a newer scan waits for them."""

from __future__ import annotations

import dataclasses
import threading
import time
import types

import numpy as np
import pytest

from mikes.config import Config
from mikes.daemon.history import UpdateTrace
from mikes.daemon.pose import PoseFusion
from mikes.daemon.render_thread import RenderThread
from mikes.daemon.threads import MclThread
from mikes.geometry import Pose
from mikes.mapmodel import load_map
from mikes.mcl.estimate import Estimate
from mikes.navigation.follower import FollowState
from mikes.records import Scan
from mikes.render.scene import SceneRenderer
from mikes.state import LatestScan, SharedState

START = Pose(0.0, 0.0, 0.0)


class _Filter:
    """Takes every scan; records the order of the calls."""

    def __init__(self, calls: list[str]) -> None:
        self.calls = calls
        self.particles = np.zeros((1, 3))
        self.weights = np.ones(1)

    def predict(self, delta) -> None:
        self.calls.append("predict")

    def update(self, scan, compass_deg=None, force=False) -> bool:
        self.calls.append("update")
        return True

    def estimate(self) -> Estimate:
        return Estimate(START, 1.0, 1.0, 1.0, False, 1, 0.0, [])

    def finish_update(self) -> None:
        self.calls.append("resample")

    def draw_ahead(self) -> None:
        self.calls.append("ahead")


def _localizer(calls: list[str]) -> tuple[MclThread, SharedState, types.SimpleNamespace]:
    state = SharedState(START)
    d = types.SimpleNamespace(config=Config(), state=state, fusion=PoseFusion(state, START),
                              stopping=threading.Event(), bmap=None, start_pose=START,
                              nav=types.SimpleNamespace(state=FollowState.IDLE, wants_scans=False),
                              odometry_thread=types.SimpleNamespace(pose_at=lambda t: START))
    mcl = MclThread(d)
    mcl.mcl = _Filter(calls)
    mcl.is_alive = lambda: True  # (not started: its steps are run by hand)
    d.mcl_thread = mcl
    return mcl, state, d


def _scan(state: SharedState, i: int) -> None:
    state.scan.set(LatestScan(Scan(0.1 * i, np.zeros(1), np.zeros(1)), count=i))


def test_a_scan_is_pending_until_the_localizer_has_done_its_step():
    mcl, state, _ = _localizer([])
    assert not mcl.scan_pending() and mcl.wait_idle(0.0)
    _scan(state, 1)
    assert mcl.scan_pending()
    assert not mcl.wait_idle(0.01)  # bounded: returns when the time is up
    mcl.step()
    assert not mcl.scan_pending() and mcl.wait_idle(0.0)
    _scan(state, 2)
    _scan(state, 3)  # two scans in, one step takes the newest: nothing left pending
    mcl.step()
    assert not mcl.scan_pending()


def test_a_step_that_fails_still_releases_the_waiters():
    mcl, state, _ = _localizer([])

    def broken(delta):
        raise RuntimeError("boom")

    mcl.mcl.predict = broken
    _scan(state, 1)
    with pytest.raises(RuntimeError):
        mcl.step()
    assert not mcl.scan_pending()


def test_the_pictures_wait_for_the_update_of_a_pending_scan():
    calls: list[str] = []
    mcl, state, d = _localizer(calls)
    render = RenderThread(d)
    render.YIELD_MAX_S = 30.0  # (a loaded machine's slack: the step below ends the wait)
    render.give_way()  # nothing pending: no wait
    assert render.gave_way == 0
    _scan(state, 1)

    def localize_later() -> None:
        time.sleep(0.03)
        mcl.step()

    t = threading.Thread(target=localize_later)
    t.start()
    render.give_way()
    calls.append("drawn")
    t.join(5)
    assert calls == ["predict", "update", "resample", "ahead", "drawn"]
    assert render.gave_way == 1 and render.gave_way_s > 0


def test_the_pictures_do_not_wait_for_a_stuck_localizer_longer_than_the_bound():
    mcl, state, d = _localizer([])
    render = RenderThread(d)
    render.YIELD_MAX_S = 0.02
    _scan(state, 1)
    t0 = time.monotonic()
    render.give_way()
    assert time.monotonic() - t0 < 5.0  # (the bound plus a loaded machine's slack)
    assert render.gave_way == 1 and mcl.scan_pending()
    mcl.is_alive = lambda: False  # a localizer that ended is not waited for
    render.give_way()
    assert render.gave_way == 1


def test_a_frame_pauses_between_its_steps_and_between_the_maps_bands(tmp_path):
    cfg = Config()
    cfg = dataclasses.replace(cfg, render=dataclasses.replace(cfg.render,
                                                              output_dir=str(tmp_path)))
    renderer = SceneRenderer(load_map(cfg.map.path, cfg.map, cfg.robot), cfg)
    pauses = []
    renderer.pause = lambda: pauses.append(1)
    snap = {k: None for k in ("pose", "localization", "scan", "base", "plan", "driver",
                              "true_pose")} | {"trajectory": np.zeros((0, 2))}
    renderer.render_map(snap)
    first = len(pauses)
    bands = renderer._map_png.last_recompressed
    assert bands > 1 and first >= 2 + bands  # drawn, then one before each band compressed
    pauses.clear()
    renderer.render(snap)
    assert len(pauses) >= 5  # the map, then around the lidar and compass pictures
    assert sorted(p.name for p in tmp_path.iterdir()) == ["compass.png", "lidar.png", "map.png"]


def test_the_localizer_traces_its_updates_when_asked():
    """With ``trace_threads`` each update records wall ms, own CPU ms, ms without a core, the
    other threads' CPU meanwhile and the times it was given a core (the bench's breakdown)."""
    mcl, state, _ = _localizer([])
    mcl.trace_threads = True
    _scan(state, 1)
    mcl.step()
    assert len(mcl.update_ms_log) == len(mcl.update_cpu_ms_log) == len(mcl.update_trace) == 1
    wall_ms, cpu_ms, queued_ms, scheduled = mcl.update_trace.numbers[0]
    assert wall_ms >= 0 and cpu_ms >= 0 and queued_ms >= 0 and scheduled >= 0
    assert mcl.update_trace.worst[0][:3] == (wall_ms, cpu_ms, queued_ms)
    others = mcl.update_trace.worst[0][3]
    assert isinstance(others, dict) and "mcl" not in others


def _trace(slow_ms: float, worst: int = 5) -> UpdateTrace:
    trace = UpdateTrace(100, slow_ms, worst)
    trace.append(3.0, 2.9, 0.0, {"render": 0.0}, 1)
    trace.append(9.0, 4.0, 3.0, {"render": 1.0, "base-link": 0.2}, 4)
    trace.append(7.0, 4.0, 1.0, {"render": 3.0}, 2)
    return trace


def test_the_bench_splits_the_slow_updates_wall_time():
    from mikes.bench.daemon import _mcl_waits

    slow = _mcl_waits(_trace(5.0))
    assert slow["updates"] == 2 and slow["wall_ms_mean"] == 8.0 and slow["cpu_ms_mean"] == 4.0
    assert slow["runqueue_ms_mean"] == 2.0 and slow["lock_wait_ms_mean"] == 2.0
    assert slow["others_cpu_ms_mean"] == {"render": 2.0, "base-link": 0.1}
    assert _mcl_waits(_trace(10.0)) == {"updates": 0}


def test_the_update_trace_keeps_its_memory_bounded():
    """Every update's numbers in a ring of fixed size; the other threads' CPU only summed over
    the slow updates and kept for the slowest few (no dict per update)."""
    trace = _trace(5.0, worst=2)
    assert len(trace) == 3 and trace.numbers[1].tolist() == [9.0, 4.0, 3.0, 4.0]
    assert [t[0] for t in trace.worst] == [9.0, 7.0]
    assert trace.worst[0][3] == {"render": 1.0, "base-link": 0.2}
    for _ in range(500):
        trace.append(1.0, 1.0, 0.0, {"render": 0.1}, 1)
    assert len(trace) == 100 and len(trace.worst) == 2 and trace.slow == 2
    trace.clear()
    assert len(trace) == 0 and trace.slow == 0 and not trace.worst and not trace.slow_others


def test_shutdown_releases_a_frame_waiting_for_the_localizer():
    mcl, state, d = _localizer([])
    render = RenderThread(d)
    render.YIELD_MAX_S = 30.0
    _scan(state, 1)
    t = threading.Thread(target=render.give_way)
    t.start()
    time.sleep(0.05)
    d.stopping.set()  # the daemon's shutdown order: the stop flag, then the pictures' thread
    render.stop_waiting()
    t.join(5.0)
    assert not t.is_alive()
    render.give_way()  # once stopping, a pause does not wait at all


def test_the_web_backend_gives_way_to_a_pending_update(monkeypatch):
    from mikes.daemon import backend as backend_module
    from mikes.daemon.backend import Backend

    monkeypatch.setattr(backend_module, "WEB_GIVE_WAY_S", 30.0)  # (a loaded machine's slack)
    calls: list[str] = []
    mcl, state, d = _localizer(calls)
    backend = Backend(d)
    backend.give_way()  # nothing pending: returns at once
    _scan(state, 1)
    t = threading.Thread(target=lambda: (time.sleep(0.02), mcl.step()))
    t.start()
    backend.give_way()
    calls.append("answered")
    t.join(5)
    assert calls == ["predict", "update", "resample", "ahead", "answered"]


def test_the_localizer_settles_the_allocator_at_its_first_fix(monkeypatch):
    """The start's mmap threshold (mikes.memory) until the place is found, then the steady
    state's, once; the trim at the fix comes after it."""
    import mikes.daemon.threads as threads

    calls: list[str] = []
    monkeypatch.setattr(threads, "settle_allocator", lambda: calls.append("settle") or True)
    monkeypatch.setattr(threads, "trim", lambda: calls.append("trim") or True)
    mcl, state, _ = _localizer([])
    localized = [False]
    mcl.mcl.estimate = lambda: Estimate(START, 1.0, 1.0, 1.0, localized[0], 1, 0.0, [])
    for i in range(1, 3):
        _scan(state, i)
        mcl.step()
    assert calls == []  # searching: still the start
    localized[0] = True
    for i in range(3, 6):
        _scan(state, i)
        mcl.step()
    assert calls == ["settle", "trim"]
    localized[0] = False  # lost, and found again: a trim, the allocator stays settled
    _scan(state, 6)
    mcl.step()
    localized[0] = True
    _scan(state, 7)
    mcl.step()
    assert calls == ["settle", "trim", "trim"]


def test_a_global_search_settles_the_allocator_at_its_first_update(monkeypatch):
    import mikes.daemon.threads as threads

    calls: list[str] = []
    monkeypatch.setattr(threads, "settle_allocator", lambda: calls.append("settle") or True)
    mcl, state, _ = _localizer([])
    n = threads.SETTLE_ABOVE_PARTICLES + 1
    mcl.mcl.estimate = lambda: Estimate(START, 1.0, 1.0, 1.0, False, n, 0.0, [])
    for i in range(1, 4):
        _scan(state, i)
        mcl.step()
    assert calls == ["settle"]
