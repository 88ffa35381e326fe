"""The motor gate: the one way to the base board's motors.

Every motor command of the daemon goes through :class:`Motors`; shutdown sends ``@S`` and closes
the gate, so from then on nothing moves the motors.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import fields
from typing import Any

from mikes.records import BaseCommand, MotorPower, Stop, Velocity

log = logging.getLogger(__name__)


class Motors:
    """The one way to the base board's motors; :meth:`shutdown` sends ``@S`` and closes it."""

    def __init__(self, link: Any) -> None:
        self.link = link
        self._lock = threading.Lock()
        self._closed = False
        self.last: BaseCommand | None = None
        self.last_t_s = 0.0
        self.sent = 0

    @property
    def closed(self) -> bool:
        return self._closed

    def send(self, cmd: BaseCommand) -> bool:
        """Send one command unless the gate is closed; True when it was written."""
        with self._lock:
            if self._closed:
                return False
            return self._send_locked(cmd)

    def stop(self) -> bool:
        """``@S`` now (the gate stays open)."""
        return self.send(Stop())

    def shutdown(self) -> None:
        """``@S`` and close the gate: nothing moves the motors afterwards (idempotent)."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._send_locked(Stop())

    def _send_locked(self, cmd: BaseCommand) -> bool:
        try:
            ok = bool(self.link.send(cmd))
        except ValueError:  # out of range: the codec refused it before writing
            log.exception("motors: refused command %r", cmd)
            return False
        self.last = cmd
        self.last_t_s = time.monotonic()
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

