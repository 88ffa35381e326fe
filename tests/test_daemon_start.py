"""Starting the daemon as a new user would: a port in use, a missing device, a healthy start that
logs no warning, not driving before it is localized, the first ETA, STOP and the goal API."""

from __future__ import annotations

import dataclasses
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml
from daemon_harness import REPO, SimDaemon, free_port, http_call


def _config(tmp_path: Path, **extra) -> Path:
    cfg = {"log_dir": str(tmp_path / "logs"), "render": {"output_dir": str(tmp_path / "out")},
           "lidar": {"spinup_s": 0.2}} | extra
    path = tmp_path / "mikes.yaml"
    path.write_text(yaml.safe_dump(cfg), encoding="utf-8")
    return path

def _run(*args, cwd: Path, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "mikes", *args], capture_output=True, text=True,
                          timeout=timeout, check=False, cwd=cwd)

def _one_line(proc, *needles) -> str:
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    for needle in needles:
        assert needle in lines[0], lines[0]
    return lines[0]

def test_port_taken_is_one_line_exit_2_and_logged(tmp_path):
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        cfg = _config(tmp_path, web={"port": port})
        proc = _run("--config", str(cfg), "--sim", cwd=tmp_path)
    _one_line(proc, f"web.port {port}", "already in use")
    log = (tmp_path / "logs" / "last").read_text(encoding="utf-8")
    assert "already in use" in log  # the log of the failed start says why
    assert sorted(p.name for p in tmp_path.iterdir()) == ["logs", "mikes.yaml", "out"]

def test_web_port_0_picks_a_free_port_and_prints_it(tmp_path):
    d = SimDaemon(tmp_path, extra={"web": {"port": 0}}, own_sim=False, args=("--sim",))
    try:
        deadline = time.monotonic() + 30
        url = None
        while time.monotonic() < deadline and url is None:
            for line in d.output().splitlines():
                if line.startswith("mikes: web page at http://127.0.0.1:"):
                    url = line.split(" at ", 1)[1].split("#", 1)[0].rstrip("/")
            time.sleep(0.1)
        assert url is not None and not url.endswith(":0"), d.output()
        code, _, _ = http_call(url, "/api/status")
        assert code == 200
    finally:
        d.close()

def test_no_device_names_it_and_suggests_sim(tmp_path):
    cfg = _config(tmp_path, base={"device": str(tmp_path / "ttyNOPE")},
                  web={"port": free_port()})
    line = _one_line(_run("--config", str(cfg), cwd=tmp_path), "base.device",
                     str(tmp_path / "ttyNOPE"), "no such device", "--sim")
    assert line.startswith("mikes: ")
    assert "no such device" in (tmp_path / "logs" / "last").read_text(encoding="utf-8")

def test_no_device_waits_when_configured(tmp_path):
    cfg = _config(tmp_path, base={"device": str(tmp_path / "ttyNOPE")},
                  lidar={"device": str(tmp_path / "ttyNOPE2")},
                  daemon={"wait_for_devices": True}, web={"port": free_port()})
    proc = subprocess.Popen([sys.executable, "-m", "mikes", "--config", str(cfg)], cwd=tmp_path,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    log = tmp_path / "logs" / "last"
    try:
        # Wait for the daemon to say it waits (on a loaded machine its imports alone can take
        # seconds; a SIGTERM before its handlers exist would end it by the default action).
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and proc.poll() is None:
            if log.exists() and "waiting for it" in log.read_text(encoding="utf-8"):
                break
            time.sleep(0.1)
        assert "waiting for it" in log.read_text(encoding="utf-8")
        time.sleep(1.0)
        assert proc.poll() is None  # still waiting for the hardware, not given up
    finally:
        proc.terminate()
        out, err = proc.communicate(timeout=10)
    assert proc.returncode == 0, err

def test_healthy_start_is_quiet_and_waits_to_be_localized(tmp_path):
    d = SimDaemon(tmp_path, extra={"lidar": {"spinup_s": 1.0}})
    try:
        modes = []
        deadline = time.monotonic() + 40
        while time.monotonic() < deadline:
            st = d.status()
            if st is not None:
                modes.append(st["mode"])
                assert st["mode"] != "stopped", st
                assert "down" not in st["links"].values() or st["mode"] == "starting", st
                if st["localized"] and st["links"]["lidar"] == "ok":
                    break
            time.sleep(0.05)
        assert modes and modes[0] == "starting", modes
        log = (tmp_path / "logs" / "last").read_text(encoding="utf-8")
        warnings = [line for line in log.splitlines() if " WARNING " in line or " ERROR " in line]
        assert warnings == [], warnings
        # the look-alike table is built at start, not by the localizer at its first use
        until = time.monotonic() + 30
        while "look-alike table: " not in log and time.monotonic() < until:
            time.sleep(0.2)
            log = (tmp_path / "logs" / "last").read_text(encoding="utf-8")
        assert "look-alike table: " in log, log[-3000:]
        # a goal now: planned from the localized pose
        code, body = d.request("POST", "/api/goal", {"doors": ["I4"]})
        assert code == 200, body
        st = d.wait_status(lambda s: s["eta_s"] is not None, 20, "a first ETA")
        # from standstill: the planned distance at the cruising speed, not a crawl
        assert st["eta_s"] <= 1.5 * st["remaining_mm"] / d.config.driver.max_speed_mm_s + 1, st
    finally:
        d.close()

def test_does_not_drive_before_it_is_localized(tmp_path):
    d = SimDaemon(tmp_path, args=("--goal", "I4"), extra={"lidar": {"spinup_s": 1.0}})
    try:
        d.wait_status(lambda s: s["mode"] == "driving", 60, "driving")
        log = (tmp_path / "logs" / "last").read_text(encoding="utf-8")
        localized = log.find("localized at")
        driving = log.find("driver: driving")
        assert 0 <= localized < driving, log[-3000:]
        assert "driver: localizing (waiting for a sure position)" in log
    finally:
        d.close()

@pytest.fixture(scope="module")
def backend():
    from mikes.config import Config
    from mikes.daemon import Daemon

    cfg = Config()
    return Daemon(cfg).backend

def test_goal_api_replaces_or_appends_without_repeating_a_stop(backend):
    assert backend.set_goals(["I4", "I4", "wc"]) == ["I4", "wc"]
    assert backend.set_goals(["wc", "I2"], append=True) == ["I4", "wc", "I2"]
    assert backend.set_goals(["I3"]) == ["I3"]

def test_no_figures_of_the_old_route_while_the_new_one_is_planned(backend):
    backend.set_goals(["I3"])
    backend.state.plan.modify(lambda p: dataclasses.replace(p, planned_version=p.version))
    backend.state.driver.update(distance_to_goal_mm=900.0, remaining_mm=900.0, eta_s=3.0)
    assert backend.status()["eta_s"] == 3.0
    backend.state.driver.update(remaining_mm=900.0, eta_s=3.0)  # as the control thread would
    backend.set_goals(["wc"])  # not planned yet: no planner thread runs here
    st = backend.status()
    assert st["mode"] == "planning"
    assert st["eta_s"] is None and st["remaining_mm"] is None and st["distance_to_goal_mm"] is None


def test_stop_keeps_the_arrived_list_and_shows_the_stop(backend):
    backend.set_goals(["I3", "I4"])
    backend.state.plan.modify(lambda p: dataclasses.replace(p, queue=("I4",),
                                                            arrived=("I3",)))
    backend.state.driver.update(last_command="V 240 240")
    backend.stop()
    st = backend.status()
    assert st["arrived"] == ["I3"] and st["queue"] == []
    assert st["last_command"] == "Stop" and st["mode"] == "stopped"

def test_unknown_door_answer_names_no_file(backend):
    from mikes.params import WebParams
    from mikes.web.server import WebServerThread

    web = WebServerThread(WebParams(token="t0ken-for-the-test"), backend, port=0)
    web.start()
    try:
        code, _, body = http_call(web.url.rstrip("/"), "/api/goal", {"doors": ["NOPE"]},
                                  token="t0ken-for-the-test")
    finally:
        web.stop()
    assert code == 404
    text = body.decode()
    assert "unknown door 'NOPE'" in text and "/" not in text.replace("\\/", "")
    assert str(REPO) not in text


def test_eta_speed_starts_at_cruising_and_moves_to_the_measured_average(backend):
    from mikes.daemon.control import ControlThread
    from mikes.geometry import Pose

    control = ControlThread(backend.d)
    nominal = backend.config.driver.max_speed_mm_s

    def drive(version: int, seconds: float, mm_s: float, t0: float, x0: float) -> float:
        speed = nominal
        for i in range(int(seconds * 10) + 1):
            speed = control._speed_mm_s(t0 + i * 0.1, Pose(x0 + mm_s * i * 0.1, 0.0, 0.0),
                                        version)
        return speed

    assert control._speed_mm_s(0.0, Pose(0.0, 0.0, 0.0), 1) == nominal  # from standstill
    slow_start = drive(1, 8.0, 100.0, 0.0, 0.0)  # the first metres, slowly
    assert 0.5 * nominal < slow_start < nominal  # no jump to a crawl's ETA
    long_run = drive(1, 300.0, 250.0, 10.0, 800.0)
    assert long_run == pytest.approx(250.0, rel=0.06)  # the measured average wins
    assert control._speed_mm_s(400.0, Pose(0.0, 0.0, 0.0), 2) == nominal  # a new route
