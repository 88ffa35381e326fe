"""Helpers for the link tests (pty emulators on one simulated world), and the pty plumbing."""

from __future__ import annotations

import contextlib
import dataclasses
import os
import time
from collections.abc import Callable, Iterator

import pytest
import serial

from mikes.geometry import Pose
from mikes.io.pty import PtyEndpoint
from mikes.params import Config

#: the config's start pose: the north corridor, facing east with 20 m free ahead
START = Pose.from_deg(23500.0, 41780.0, 90.0)


def fast_config(**lidar: object) -> Config:
    """Defaults with a short lidar spin-up (the emulator's is set to match)."""
    c = Config()
    opts = {"spinup_s": 0.3, **lidar}
    return dataclasses.replace(c, lidar=dataclasses.replace(c.lidar, **opts))


@contextlib.contextmanager
def sim(devices: tuple[str, ...] = ("base", "lidar"), config: Config | None = None,
        pose: Pose = START, **lidar_options: object) -> Iterator:
    """A running SimSession (emulators on ptys with stable symlinks)."""
    from mikes.sim.emulators import start_sim

    config = config or fast_config()
    opts = {"spinup_s": 0.3, **lidar_options}
    session = start_sim(config, devices=devices, pose=pose, lidar_options=opts)
    try:
        yield session
    finally:
        session.close()


def wait_until(pred: Callable[[], bool], timeout_s: float, poll_s: float = 0.002) -> float | None:
    """Seconds until ``pred()`` held, or None after ``timeout_s``."""
    t0 = time.monotonic()
    while True:
        if pred():
            return time.monotonic() - t0
        if time.monotonic() - t0 > timeout_s:
            return None
        time.sleep(poll_s)


def _open(path: str) -> serial.Serial:
    port = serial.Serial()
    port.port = path
    port.baudrate = 115200
    port.timeout = 0.5
    port.open()
    return port


def test_pty_carries_bytes_both_ways(tmp_path):
    ep = PtyEndpoint(tmp_path / "dev")
    try:
        assert os.readlink(tmp_path / "dev") == ep.slave_path
        with _open(ep.path) as port:
            port.write(b"@S")
            assert wait_until(lambda: ep.wait_readable(0.01), 1.0) is not None
            assert ep.read() == b"@S"
            ep.write(b"$1 2 3\n")
            assert port.read(7) == b"$1 2 3\n"
    finally:
        ep.destroy()
    assert not (tmp_path / "dev").exists()


def test_unplugged_pty_makes_the_reader_fail_and_replug_repoints_the_link(tmp_path):
    ep = PtyEndpoint(tmp_path / "dev")
    try:
        port = _open(ep.path)
        ep.close()
        raised = False
        try:
            port.read(1)
        except serial.SerialException:
            raised = True
        port.close()
        assert raised
        assert not os.path.lexists(tmp_path / "dev")  # removed, as udev does on an unplug
        ep.reopen()
        with _open(str(tmp_path / "dev")) as port:
            ep.write(b"x")
            assert port.read(1) == b"x"
    finally:
        ep.destroy()


def test_writes_to_a_full_tty_are_dropped_not_blocking(tmp_path):
    ep = PtyEndpoint()
    try:
        total = sum(ep.write(b"z" * 4096) for _ in range(200))  # nobody reads
        assert total < 200 * 4096
        assert ep.dropped_bytes == 200 * 4096 - total
    finally:
        ep.destroy()


def test_sim_robot_follows_the_clock_and_skips_a_long_stall():
    from mikes.sim.emulators import SimRobot

    class FakeWorld:
        t_s = 0.0

        def step(self, dt: float) -> None:
            self.t_s += dt

    now = [100.0]
    robot = SimRobot(FakeWorld(), time_scale=2.0, clock=lambda: now[0])
    now[0] += 0.25
    assert robot.advance() == 0.5
    now[0] += 30.0  # nobody advanced the world for 30 s: it jumps 1 s, then follows the clock
    assert robot.advance() == 1.5
    now[0] += 0.1
    assert robot.advance() == pytest.approx(1.7)
    assert robot.now() == pytest.approx(1.7)
