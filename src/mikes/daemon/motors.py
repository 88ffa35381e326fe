"""The motor gate: the one way to the base board's motors.

Every motor command of the daemon goes through :class:`Motors`. The gate never waits for the
port: the base link's writer thread does the writing (``@S`` first, each write bounded), and the
gate's own lock only guards two counters for a few instructions, never any I/O, so ``@S`` goes
out before any other lock is taken.

A motion command carries the gate's *epoch* read before its inputs were read; every stop moves
the epoch on, so a command computed from data older than a stop is refused. :meth:`Motors.hold`
(the STOP button, the teleop stop) sends ``@S`` and refuses every motion command until the
stop's own bookkeeping (clearing the goals) is done; :meth:`Motors.shutdown` sends ``@S`` and
closes the gate for good.
"""

from __future__ import annotations

import contextlib
import logging
import threading
from collections.abc import Iterator
from dataclasses import fields
from typing import Protocol

from mikes.records import BaseCommand, MotorPower, Stop, Velocity

log = logging.getLogger(__name__)


class CommandLink(Protocol):
    """What the gate needs of the base link: a send that queues and never blocks on the port."""

    def send(self, cmd: BaseCommand, tag: object = None) -> bool: ...


class Motors:
    """The one way to the base board's motors (see the module docstring)."""

    def __init__(self, link: CommandLink) -> None:
        self.link = link
        self._lock = threading.Lock()  # the epoch and the hold count; never held during I/O
        self._closed = False
        self._held = 0
        self._epoch = 0
        self.last: BaseCommand | None = None
        self.sent = 0  # commands accepted by the link
        self.refused = 0  # motion commands refused (gate closed or held, or a stale epoch)

    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def epoch(self) -> int:
        """Read this before reading the inputs a motion command is computed from."""
        return self._epoch

    def send(self, cmd: BaseCommand, epoch: int | None = None, tag: object = None) -> bool:
        """Queue one command unless the gate is closed or held, or ``epoch`` is not the current
        one (a stop came in since); True when the link took it."""
        if isinstance(cmd, Stop):
            return self.stop()
        with self._lock:
            if self._closed or self._held or (epoch is not None and epoch != self._epoch):
                self.refused += 1
                return False
            return self._queue(cmd, tag)

    def stop(self) -> bool:
        """``@S`` now (the gate stays open); moves the epoch on."""
        with self._lock:
            self._epoch += 1
            return self._queue(Stop(), None)

    @contextlib.contextmanager
    def hold(self) -> Iterator[None]:
        """``@S`` now, and no motion command until the block ends (its epoch moves on too)."""
        with self._lock:
            self._held += 1
            self._epoch += 1
            self._queue(Stop(), None)
        try:
            yield
        finally:
            with self._lock:
                self._held -= 1
                self._epoch += 1

    @property
    def stops_written(self) -> int:
        """How many ``@S`` the link has written (0 for a link that does not count them)."""
        return int(getattr(self.link, "stops_written", 0))

    def wait_stop_written(self, mark: int, timeout_s: float) -> bool:
        """Wait, holding no lock, until an ``@S`` after ``mark`` (:attr:`stops_written` read
        before the stop) is on the wire, at most ``timeout_s``; True when it is."""
        wait = getattr(self.link, "wait_stops_written", None)
        return True if wait is None else bool(wait(mark + 1, timeout_s))

    def shutdown(self) -> None:
        """``@S`` and close the gate: nothing moves the motors afterwards (idempotent)."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._epoch += 1
            self._queue(Stop(), None)

    def _queue(self, cmd: BaseCommand, tag: object) -> bool:
        """(Holding the gate's lock.) Hand ``cmd`` to the link, which only queues it."""
        try:
            ok = bool(self.link.send(cmd, tag))
        except ValueError:  # out of range: the codec refused it before queueing
            log.exception("motors: refused command %r", cmd)
            return False
        self.last = cmd
        if ok:
            self.sent += 1
        return ok


def moves(cmd: BaseCommand) -> bool:
    """True for a command that turns a wheel (a zero @V/@M is a stop)."""
    if isinstance(cmd, Velocity):
        return cmd.left_dps != 0 or cmd.right_dps != 0
    if isinstance(cmd, MotorPower):
        return cmd.left != 0 or cmd.right != 0
    return not isinstance(cmd, Stop)


def command_text(cmd: BaseCommand) -> str:
    """A short human-readable form of a command for the status (``@V 120 120`` style)."""
    name = type(cmd).__name__
    values = " ".join(str(getattr(cmd, f.name)) for f in fields(cmd))
    return f"{name} {values}".strip()

