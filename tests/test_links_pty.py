"""The pty plumbing under the link tests: bytes both ways, unplug/replug, full ttys, and the
emulators' clock."""

from __future__ import annotations

import os

import pytest
import serial
from links_support import raw_port, wait_until

from mikes.io.pty import PtyEndpoint


def test_pty_carries_bytes_both_ways(tmp_path):
    ep = PtyEndpoint(tmp_path / "dev")
    try:
        assert os.readlink(tmp_path / "dev") == ep.slave_path
        with raw_port(ep.path) as port:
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
        port = raw_port(ep.path)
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
        with raw_port(str(tmp_path / "dev")) as port:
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


def test_read_chunk_takes_a_whole_burst_in_one_wait_and_is_cancelled_at_once(tmp_path):
    """On a real port: everything that arrived in one read (one wake-up), b"" after the
    timeout, b"" at once on cancel_read() (bytes stay for the next read), and an unplug is a
    SerialException, as with pyserial's own read."""
    import threading
    import time

    from mikes.io.serial_port import read_chunk

    ep = PtyEndpoint(tmp_path / "dev")
    try:
        with raw_port(ep.path, timeout_s=5.0) as port:
            ep.write(b"$1 2 3\n" * 40)
            assert wait_until(lambda: port.in_waiting == 280 or None, 1.0)
            assert read_chunk(port) == b"$1 2 3\n" * 40
            t0 = time.monotonic()
            assert read_chunk(port, 0.05) == b""
            assert 0.04 < time.monotonic() - t0 < 1.0
            threading.Timer(0.05, port.cancel_read).start()
            t0 = time.monotonic()
            assert read_chunk(port) == b""  # 5 s timeout, cancelled after 0.05 s
            assert time.monotonic() - t0 < 2.0
            ep.write(b"x")
            assert read_chunk(port) == b"x"
            ep.close()
            with pytest.raises(serial.SerialException):
                read_chunk(port, 1.0)
    finally:
        ep.destroy()


def test_read_chunk_without_a_descriptor_takes_the_rest_of_a_burst_with_its_first_byte():
    from mikes.io.serial_port import read_chunk

    class FakePort:
        """Nothing waiting when asked first; then the burst's first byte, the rest buffered."""

        def __init__(self, burst: bytes) -> None:
            self.buffered = b""
            self.burst = burst
            self.reads: list[int] = []

        @property
        def in_waiting(self) -> int:
            return len(self.buffered)

        def read(self, n: int) -> bytes:
            self.reads.append(n)
            if not self.buffered and self.burst:  # the wait ends with the burst's arrival
                self.buffered, self.burst = self.burst, b""
            out, self.buffered = self.buffered[:n], self.buffered[n:]
            return out

    port = FakePort(b"$1 2 3\n")
    assert read_chunk(port) == b"$1 2 3\n"
    assert port.reads == [1, 6]
    assert read_chunk(FakePort(b"")) == b""  # timeout: nothing
