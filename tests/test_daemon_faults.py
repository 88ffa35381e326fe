"""The stop path under deterministic faults: the real daemon on the emulators, a fault switched
on by a file (tests/fault_daemon.py), then SIGTERM. Each ends with ``@S`` as the first command
after the signal and the process gone within 2 s (times SLACK for a loaded machine)."""

from __future__ import annotations

import os
import socket
import time
from pathlib import Path

import pytest
from daemon_harness import SLACK, SimDaemon
from fault_daemon import read_base_writes, signal_taken

from mikes.protocol.base import encode_command
from mikes.records import Stop

pytestmark = pytest.mark.realtime

STOP = encode_command(Stop())


def wait_file(path: Path, timeout_s: float = 10.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not path.exists():
        assert time.monotonic() < deadline, f"{path.name} did not appear"
        time.sleep(0.005)


def drive(d: SimDaemon, door: str = "I3") -> None:
    d.wait_ready()
    code, body = d.request("POST", "/api/goal", {"doors": [door]})
    assert code == 200, body
    d.wait_status(lambda s: s["mode"] == "driving", 20, f"driving toward {door}")


def assert_stop_first(d: SimDaemon, faults: Path, t_signal: float) -> None:
    """The first write the daemon began after it took the signal is @S, nothing but @S
    follows, and the board's last command is @S (the daemon's own write log: an emulator
    thread starved on a loaded machine may read late what was written before the signal)."""
    t_taken = signal_taken(faults)
    assert t_taken is not None and t_taken >= t_signal
    writes = [w[3] for w in read_base_writes(faults) if w[0] >= t_taken]
    assert writes[:1] == [STOP] and set(writes) == {STOP}, writes[:3]
    assert d.wait_received_after(t_signal)[-1:] == [Stop()]


def fill_tty(path: str) -> None:
    """Write newlines (harmless to the board) toward the board until the tty takes no more:
    the kernel moves a buffer on to the reader's side once, so fill until a round after a
    pause takes nothing."""
    fd = os.open(path, os.O_WRONLY | os.O_NONBLOCK | os.O_NOCTTY)
    try:
        for _ in range(50):
            taken = 0
            try:
                while True:
                    taken += os.write(fd, b"\n" * 256)
            except BlockingIOError:
                pass
            if not taken:
                return
            time.sleep(0.05)
        raise AssertionError("the tty kept taking bytes")
    finally:
        os.close(fd)


@pytest.fixture
def faults(tmp_path):
    path = tmp_path / "faults"
    path.mkdir()
    return path


def test_sigterm_twice_during_a_base_write_that_blocks(tmp_path, faults):
    d = SimDaemon(tmp_path, faults=faults)
    try:
        drive(d)
        (faults / "block-base").touch()
        wait_file(faults / "base-blocked")  # a driving command is stuck in the port's write
        t_signal = time.monotonic()
        d.proc.send_signal(15)
        time.sleep(0.05)
        d.proc.send_signal(15)  # a second one during the same write (timeout's habit)
        time.sleep(0.2)
        (faults / "release-base").touch()  # the port takes bytes again
        rc = d.proc.wait(5)
        elapsed = time.monotonic() - t_signal
        writes = [w for w in read_base_writes(faults) if w[0] >= signal_taken(faults)]
        assert writes and writes[0][3] == STOP, writes[:3]  # the first write begun after: @S
        assert all(w[3] == STOP for w in writes), writes
        assert rc == 0, d.output()
        assert elapsed < 2.0 * SLACK
        assert "SIGTERM again: hurrying the exit" in d.output()
    finally:
        d.close()


def test_sigterm_and_stop_while_a_replan_holds_the_navigator_lock(tmp_path, faults):
    d = SimDaemon(tmp_path, faults=faults)
    try:
        drive(d)
        (faults / "block-plan").touch()
        assert d.request("POST", "/api/goal", {"doors": ["I1"]})[0] == 200
        wait_file(faults / "plan-blocked")  # the planner thread holds the navigator's lock
        t_stop = time.monotonic()
        assert d.request("POST", "/api/stop")[0] == 200
        deadline = time.monotonic() + 2.0
        while d.first_stop_wall_after(t_stop) is None and time.monotonic() < deadline:
            time.sleep(0.005)
        t_stopped = d.first_stop_wall_after(t_stop)
        assert t_stopped is not None and t_stopped - t_stop < 0.1 * SLACK, d.output()
        d.wait_next_command()
        t_signal = time.monotonic()
        d.proc.send_signal(15)
        time.sleep(0.3)
        (faults / "release-plan").touch()  # a long replan, but it ends
        rc = d.proc.wait(5)
        elapsed = time.monotonic() - t_signal
        assert_stop_first(d, faults, t_signal)
        assert {w[3] for w in read_base_writes(faults) if w[0] >= t_stop} <= {STOP}
        assert rc == 0, d.output()
        assert elapsed < 2.0 * SLACK
    finally:
        d.close()


def test_base_pty_whose_reader_stops_draining(tmp_path, faults):
    d = SimDaemon(tmp_path, faults=faults)
    try:
        drive(d)
        d.stall_base_reads()
        fill_tty(d.sim.base.slave_path)
        time.sleep(0.3)  # the daemon's writes now time out (50 ms each)
        t_signal = time.monotonic()
        d.proc.send_signal(15)
        time.sleep(0.15)
        d.resume_base_reads()
        rc = d.proc.wait(5)
        elapsed = time.monotonic() - t_signal
        writes = [w for w in read_base_writes(faults) if w[0] >= signal_taken(faults)]
        assert writes and writes[0][3] == STOP, writes[:3]
        assert all(w[3] == STOP for w in writes), writes
        assert any(w[2] == "SerialTimeoutException" for w in read_base_writes(faults))
        assert max(w[1] - w[0] for w in read_base_writes(faults)) < 0.2 * SLACK  # bounded
        assert rc == 0, d.output()
        assert elapsed < 2.0 * SLACK
        assert d.wait_received_after(t_signal)[-1:] == [Stop()]  # it got there in the end
    finally:
        d.close()


def test_web_client_that_keeps_its_connection_open(tmp_path, faults):
    d = SimDaemon(tmp_path, faults=faults)  # no fault switched on: the write log only
    try:
        drive(d)
        host, port = d.url.removeprefix("http://").split(":")
        idle = socket.create_connection((host, int(port)))
        idle.sendall(b"GET /api/status HTTP/1.1\r\nHost: x\r\n")  # and never the blank line
        d.wait_next_command()
        t_signal = time.monotonic()
        rc, elapsed = d.terminate()
        assert_stop_first(d, faults, t_signal)
        assert rc == 0, d.output()
        assert elapsed < 2.0 * SLACK
        idle.close()
    finally:
        d.close()


def test_lidar_port_flush_that_never_returns(tmp_path, faults):
    (faults / "hang-lidar-flush").touch()
    d = SimDaemon(tmp_path, faults=faults)
    try:
        drive(d)
        d.wait_next_command()
        t_signal = time.monotonic()
        rc, elapsed = d.terminate()
        assert_stop_first(d, faults, t_signal)
        assert rc == 0, d.output()
        assert elapsed < 2.0 * SLACK
        assert "STOP" in [name for _, name in list(d.sim.lidar.requests)[-3:]]
        assert d.sim.lidar.pwm == 0
    finally:
        d.close()


def test_lidar_that_cannot_be_told_to_stop_exits_nonzero_naming_it(tmp_path, faults):
    d = SimDaemon(tmp_path, faults=faults)
    try:
        drive(d)
        (faults / "block-lidar").touch()  # the next lidar write (the STOP at close) hangs
        d.wait_next_command()
        t_signal = time.monotonic()
        rc, elapsed = d.terminate()
        assert_stop_first(d, faults, t_signal)  # the motors first, still
        assert rc == 1, d.output()
        assert elapsed < 2.0 * SLACK
        out = d.output()
        assert "WARNING" in out and "lidar: could not be told to stop" in out
        assert "STOP and PWM 0" in out
    finally:
        d.close()
