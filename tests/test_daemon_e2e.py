"""End-to-end: the daemon against the emulators over ptys; web goals; signals; faults."""

from __future__ import annotations

import time

import pytest
from daemon_harness import SLACK, SimDaemon

from mikes.records import Stop, Velocity

pytestmark = pytest.mark.realtime


@pytest.fixture
def daemon(tmp_path):
    d = SimDaemon(tmp_path)
    yield d
    d.close()


def drive_toward(d: SimDaemon, door: str, seconds: float) -> None:
    """Send a goal and wait until the robot has been driving for ``seconds``."""
    code, body = d.request("POST", "/api/goal", {"doors": [door]})
    assert code == 200, body
    d.wait_status(lambda s: s["mode"] == "driving", 15, f"driving toward {door}")
    time.sleep(seconds)
    assert d.status()["mode"] == "driving"


def test_goal_through_the_web_arrives_and_sigterm_stops_first(daemon):
    d = daemon
    d.wait_ready()
    # the page's door list is the lab map's: 54 doorways, 51 labels, duplicates addressable
    code, body = d.request("GET", "/api/doors")
    names = [x["name"] for x in body["doors"]]
    assert code == 200 and len(names) == len(set(names)) == 54
    assert len({x["label"] for x in body["doors"]}) == 51
    assert {"wc#2", "I14#2", "I32#2"} <= set(names)
    assert d.request("POST", "/api/goal", {"doors": ["I2"]}, token=None)[0] == 401
    code, body = d.request("POST", "/api/goal", {"doors": ["I99"]})
    assert code == 404 and "I99" in body["error"]
    code, body = d.request("POST", "/api/goal", {"doors": ["I2"]})
    assert code == 200 and body["queue"] == ["I2"]
    s = d.wait_status(lambda s: s["mode"] == "arrived", 40, "arrival at I2")
    assert s["arrived"] == ["I2"] and s["goal"] is None
    assert d.true_distance_to("I2") < 300.0  # the simulated robot is really there
    # the status shows the odometry's self-calibration: a scale within its bounds, its σ
    cal = s["odometry_calibration"]
    assert 0.9 <= cal["scale"] <= 1.1 and 0.0 < cal["scale_sigma"] <= 0.03
    assert any(isinstance(c, Velocity) and c.left_dps > 0 for c in d.received_after(0.0))

    # mid-drive toward the next door: SIGTERM → the board's next command is @S, exit 0 < 2 s
    drive_toward(d, "I3", 1.0)
    d.wait_next_command()  # signal between two driving commands, none in flight
    t_signal = time.monotonic()
    rc, elapsed = d.terminate()
    after = d.wait_received_after(t_signal)
    assert after and isinstance(after[0], Stop), after[:3]
    assert rc == 0, f"exit status {rc}\n{d.output()}"
    assert elapsed < 2.0 * SLACK
    # the lidar was stopped in order: STOP, motor PWM 0
    assert "STOP" in [name for _, name in list(d.sim.lidar.requests)[-3:]]
    assert d.sim.lidar.pwm == 0


def test_lidar_killed_mid_drive_stops_the_motors(daemon):
    d = daemon
    d.wait_ready()
    drive_toward(d, "I3", 1.0)
    t_kill = time.monotonic()
    d.sim.lidar.close()  # the lidar (and its pty) is gone
    deadline = time.monotonic() + 3
    while d.first_stop_wall_after(t_kill) is None and time.monotonic() < deadline:
        time.sleep(0.01)
    t_stop = d.first_stop_wall_after(t_kill)
    assert t_stop is not None, d.output()
    assert t_stop - t_kill <= 0.3 * SLACK, d.output()
    s = d.wait_status(lambda s: s["mode"] == "stopped", 3, "a safety stop")
    assert "lidar" in s["reason"]
    moving = [c for c in d.received_after(t_stop) if not isinstance(c, Stop)]
    assert moving == []
    rc, _ = d.terminate()
    assert rc == 0, f"exit status {rc}\n{d.output()}"


def test_exception_in_a_module_thread_stops_motors_and_exits_nonzero(tmp_path):
    trigger = tmp_path / "fault-now"
    d = SimDaemon(tmp_path, env={"MIKES_FAULT": f"odometry:@{trigger}"})
    try:
        d.wait_ready()
        drive_toward(d, "I3", 0.5)
        t_fault = time.monotonic()
        trigger.touch()
        rc = d.proc.wait(5)
        assert rc not in (0, None)
        after = d.wait_received_after(t_fault)
        assert after and isinstance(after[-1], Stop), after[-3:]  # the motors were stopped
        out = d.output()
        assert "thread odometry died" in out and "Traceback" in out
    finally:
        d.close()


def test_sim_mode_runs_its_own_emulators(tmp_path):
    d = SimDaemon(tmp_path, own_sim=False, args=("--sim",))
    try:
        s = d.wait_ready()
        assert s["true_pose"] is not None  # the built-in simulator reports the truth
        rc, elapsed = d.terminate()
        assert rc == 0, f"exit status {rc}\n{d.output()}"
        assert elapsed < 2.0 * SLACK
    finally:
        d.close()


def test_autostart_disabled_in_config_exits_at_once(tmp_path):
    import subprocess
    import sys

    cfg = tmp_path / "c.yaml"
    cfg.write_text(f"autostart: false\nlog_dir: {tmp_path}/logs\n", encoding="utf-8")
    r = subprocess.run([sys.executable, "-m", "mikes", "autostart", "--config", str(cfg)],
                       capture_output=True, timeout=30, cwd=tmp_path)
    assert r.returncode == 0


def test_global_localization_turns_in_place_then_drives(tmp_path):
    d = SimDaemon(tmp_path, extra={"daemon": {"localize_from": "global"}})
    try:
        d.wait_ready()
        assert d.request("POST", "/api/goal", {"doors": ["I2"]})[0] == 200
        s = d.wait_status(lambda s: s["mode"] == "localizing", 10, "localizing")
        assert "turning" in s["reason"]
        t = time.monotonic()
        d.wait_status(lambda s: s["mode"] == "localizing" and d.received_after(t), 5, "turning")
        turns = [c for c in d.received_after(t) if isinstance(c, Velocity)]
        assert turns and all(c.left_dps == -c.right_dps for c in turns)  # in place
        s = d.wait_status(lambda s: s["localized"] and s["mode"] == "driving", 30,
                          "localized and driving")
        assert s["pose"]["source"] == "mcl"
        rc, _ = d.terminate()
        assert rc == 0, f"exit status {rc}\n{d.output()}"
    finally:
        d.close()
