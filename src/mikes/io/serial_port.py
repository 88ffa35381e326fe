"""Serial-port helpers shared by the two links: opening, back-off, device watching, the tee.

Nothing here knows a protocol. :func:`open_port` creates the pyserial port unopened, sets it
up (8N1, no flow control, DTR as asked) and only then opens it, so DTR never rises on the way
(rplidar-protocol.md: a raised DTR stops the lidar's motor). :class:`Backoff` is the
exponential reconnect delay; it sleeps on an event so ``close()`` interrupts it, and it retries
at once when the device node reappears (a re-plug), so recovery is not held up by a long delay.
"""

from __future__ import annotations

import logging
import os
import threading
import time
from typing import Protocol

import serial

log = logging.getLogger(__name__)

#: Exceptions a link treats as "the device went away or misbehaves": close, back off, reopen.
PORT_ERRORS: tuple[type[BaseException], ...] = (serial.SerialException, OSError, ValueError)


class ByteTee(Protocol):
    """Where a link copies its raw bytes (a :class:`mikes.recording.Recorder` is one).

    ``direction`` is ``"rx"`` (device → host), ``"tx"`` (host → device) or ``"event"`` (a link
    event as ASCII text, e.g. ``b"open /dev/base"``); ``t_s`` is ``time.monotonic()``.
    """

    def record(self, device: str, direction: str, data: bytes, t_s: float) -> None: ...


def open_port(
    device: str, baud: int, *, timeout_s: float = 0.02, dtr: bool | None = None
) -> serial.Serial:
    """Open ``device`` at ``baud`` 8N1, no flow control; DTR/RTS forced low when ``dtr`` is False.

    The port is opened exclusively (``flock``): two readers of one serial device would each get
    part of the bytes, so a second daemon (or a link left behind) is refused instead.

    Raises ``serial.SerialException`` (or ``OSError``) when the device cannot be opened.
    """
    port = serial.Serial()
    port.port = device
    port.baudrate = baud
    port.bytesize = serial.EIGHTBITS
    port.parity = serial.PARITY_NONE
    port.stopbits = serial.STOPBITS_ONE
    port.xonxoff = False
    port.rtscts = False
    port.dsrdtr = False
    port.timeout = timeout_s
    port.write_timeout = 1.0
    port.exclusive = True  # flock: a second mikes process cannot read the same device
    if dtr is not None:
        port.dtr = dtr
        port.rts = dtr
    port.open()
    return port


def device_identity(device: str) -> tuple[str, int] | None:
    """What ``device`` currently is (resolved path and device number), None when missing."""
    try:
        real = os.path.realpath(device)
        return real, os.stat(real).st_rdev
    except OSError:
        return None


class Backoff:
    """Exponential reconnect delay from ``min_s`` doubling up to ``max_s``.

    :meth:`wait` sleeps the current delay, returning early (True) when ``stop`` is set, and
    early (False) when ``device`` turns into a different node than it was at the failure (it
    appeared, or was re-created): a re-plug is retried at once.
    """

    def __init__(self, min_s: float, max_s: float) -> None:
        self.min_s = float(min_s)
        self.max_s = max(float(max_s), self.min_s)
        self.delay_s = self.min_s

    def reset(self) -> None:
        """A connection worked: the next failure waits ``min_s`` again."""
        self.delay_s = self.min_s

    def wait(self, stop: threading.Event, device: str | None = None, poll_s: float = 0.02) -> bool:
        """Sleep the current delay (then double it); True when ``stop`` was set meanwhile."""
        delay, self.delay_s = self.delay_s, min(self.delay_s * 2.0, self.max_s)
        if device is None:
            return stop.wait(delay)
        before = device_identity(device)
        deadline = time.monotonic() + delay
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                return stop.is_set()
            if stop.wait(min(poll_s, left)):
                return True
            now = device_identity(device)
            if now is not None and now != before:
                return False


class LinkCounters:
    """Counters every link keeps (read them through the link's ``counters`` property)."""

    def __init__(self) -> None:
        self.bytes_rx = 0
        self.bytes_tx = 0
        self.connects = 0
        self.disconnects = 0
        self.errors = 0

    def as_dict(self) -> dict[str, int]:
        """A copy of every counter."""
        return dict(vars(self))
