"""Keyboard driving (config ``teleop`` or ``mikes --teleop``), like the old program's console.

Keys (WASD or the arrows; either case):

==========================  ===============================================================
Up arrow / ``w``            drive forward
Down arrow / ``s``          drive backward
Left arrow / ``a``          turn left in place
Right arrow / ``d``         turn right in place
space                       stop
``p``                       switch the autopilot on or off (not a direction key)
ESC / ``q``                 quit the daemon
==========================  ===============================================================

A drive key switches the autopilot off and keeps the wheels turning until another key; the
daemon's safety stop (stale data, an obstacle ahead) still applies to every keyboard command.
One line on the terminal, rewritten in place a few times a second, shows what the robot does
(:func:`status_line`): the mode, the last command to the wheels, the pose, whether it is
localized, and why a key was refused ("obstacle ahead: forward refused").

The terminal is put in cbreak mode (keys arrive one by one, unechoed; Ctrl-C still signals) and
restored on every exit path: ``finally``, an ``atexit`` hook and the daemon's signal handlers all
call :meth:`RawTerminal.restore`, which is idempotent. :func:`decode_keys` and :func:`key_action`
are pure, so the mapping is tested without a terminal.
"""

from __future__ import annotations

import atexit
import logging
import os
import select
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from mikes.params import DaemonParams

log = logging.getLogger(__name__)

ESC = 0x1B
_ARROWS = {ord("A"): "up", ord("B"): "down", ord("C"): "right", ord("D"): "left"}


@dataclass(frozen=True)
class TeleopAction:
    """What a key asks for: ``kind`` is ``drive`` (with wheel speeds), ``stop``, ``autopilot``
    (toggle) or ``quit``."""

    kind: str
    left_dps: int = 0
    right_dps: int = 0


def decode_keys(data: bytes) -> list[str]:
    """Split terminal input into key names: ``up``, ``down``, ``left``, ``right``, ``space``,
    ``esc`` or the character itself. A lone ESC (not followed by ``[`` or ``O``) is ``esc``."""
    keys: list[str] = []
    i = 0
    n = len(data)
    while i < n:
        b = data[i]
        if b == ESC:
            if i + 2 < n and data[i + 1] in (ord("["), ord("O")):
                code = data[i + 2]
                if code in _ARROWS:
                    keys.append(_ARROWS[code])
                    i += 3
                    continue
                # another CSI sequence (F-keys, Home...): skip to its final byte
                j = i + 2
                while j < n and not (0x40 <= data[j] <= 0x7E):
                    j += 1
                i = j + 1
                continue
            keys.append("esc")
            i += 1
            continue
        if b == ord(" "):
            keys.append("space")
        elif 0x20 < b < 0x7F:
            keys.append(chr(b))
        i += 1
    return keys


def key_action(key: str, params: DaemonParams) -> TeleopAction | None:
    """The action of one key (``None`` for keys that mean nothing)."""
    v = int(params.teleop_speed_dps)
    w = int(params.teleop_turn_dps)
    if key in ("up", "w", "W"):
        return TeleopAction("drive", v, v)
    if key in ("down", "s", "S"):
        return TeleopAction("drive", -v, -v)
    if key in ("right", "d", "D"):
        # heading grows clockwise: the left wheel forward turns right
        return TeleopAction("drive", w, -w)
    if key in ("left", "a", "A"):
        return TeleopAction("drive", -w, w)
    if key == "space":
        return TeleopAction("stop")
    if key in ("p", "P"):
        return TeleopAction("autopilot")
    if key in ("esc", "q", "Q"):
        return TeleopAction("quit")
    return None


HELP = ("mikes teleop: w/a/s/d or arrows drive, space stops, p switches the autopilot, "
        "q/ESC quits")
#: How often the status line is rewritten (s).
STATUS_PERIOD_S = 0.25


def status_line(status: dict[str, Any], width: int = 200) -> str:
    """The one-line live status of the daemon's ``/api/status`` dict, at most ``width`` wide."""
    pose = status.get("pose") or {}
    parts = [status.get("mode", "?") + ("" if status.get("autopilot") else " (autopilot off)"),
             f"cmd {status.get('last_command') or '-'}"]
    if pose:
        parts.append(f"x {pose['x_mm'] / 1000:.2f} m y {pose['y_mm'] / 1000:.2f} m "
                     f"heading {pose['heading_deg']:.0f}°")
    spread = status.get("spread_mm")
    parts.append(f"localized ±{spread:.0f} mm" if status.get("localized") and spread is not None
                 else ("localized" if status.get("localized") else "not localized"))
    if status.get("reason"):
        parts.append(status["reason"])
    line = " · ".join(parts)
    return line if len(line) <= width else line[: max(0, width - 1)] + "…"


class RawTerminal:
    """Cbreak mode on a terminal fd, restored by :meth:`restore` (idempotent, thread-safe)."""

    def __init__(self, fd: int) -> None:
        self.fd = fd
        self._saved: list | None = None
        self._lock = threading.Lock()

    def enter(self) -> bool:
        """Switch to cbreak mode; False (and nothing changed) when ``fd`` is not a terminal."""
        import termios
        import tty

        if not os.isatty(self.fd):
            return False
        with self._lock:
            self._saved = termios.tcgetattr(self.fd)
            tty.setcbreak(self.fd, termios.TCSANOW)
        atexit.register(self.restore)
        return True

    def restore(self) -> None:
        """Put the saved terminal settings back (no-op when already done). Never waits for the
        terminal's output to drain (``TCSANOW``; unread keys are dropped): the shutdown that
        calls it is bounded."""
        import termios

        with self._lock:
            saved, self._saved = self._saved, None
            if saved is None:
                return
            try:
                termios.tcflush(self.fd, termios.TCIFLUSH)
                termios.tcsetattr(self.fd, termios.TCSANOW, saved)
            except termios.error as exc:  # the terminal went away
                log.debug("cannot restore terminal: %s", exc)

    def __enter__(self) -> RawTerminal:
        self.enter()
        return self

    def __exit__(self, *exc: object) -> None:
        self.restore()


class TeleopThread(threading.Thread):
    """Reads keys from ``fd`` and hands each action to ``on_action`` until :meth:`stop`."""

    def __init__(self, fd: int, params: DaemonParams,
                 on_action: Callable[[TeleopAction], None],
                 status: Callable[[], dict[str, Any]] | None = None) -> None:
        super().__init__(name="teleop", daemon=True)
        self.fd = fd
        self.params = params
        self.on_action = on_action
        self.status = status
        self._shown = ""
        self._shown_t = 0.0
        self.terminal = RawTerminal(fd)
        self._quit = threading.Event()
        self.error: BaseException | None = None

    def stop(self) -> None:
        self._quit.set()
        self.terminal.restore()

    def run(self) -> None:
        try:
            if not self.terminal.enter():
                log.warning("teleop: stdin is not a terminal; keyboard driving is off")
                return
            self._write(HELP + "\n")
            while not self._quit.is_set():
                self._show_status()
                ready, _, _ = select.select([self.fd], [], [], 0.1)
                if not ready:
                    continue
                data = os.read(self.fd, 64)
                if not data:  # end of input: stop driving, keep the daemon
                    self.on_action(TeleopAction("stop"))
                    return
                for key in decode_keys(data):
                    action = key_action(key, self.params)
                    if action is not None:
                        self.on_action(action)
        except OSError as exc:
            log.warning("teleop: keyboard input failed: %s", exc)
            self.on_action(TeleopAction("stop"))
        finally:
            if self._shown:
                self._write("\n")
            self.terminal.restore()

    def _show_status(self) -> None:
        """Rewrite the status line in place (on the keyboard's terminal) when it changed."""
        import time

        if self.status is None:
            return
        now = time.monotonic()
        if now - self._shown_t < STATUS_PERIOD_S:
            return
        self._shown_t = now
        try:
            width = os.get_terminal_size(self.fd).columns - 1
        except OSError:
            width = 0
        if width < 20:  # a terminal that does not say its size
            width = 119
        line = status_line(self.status(), width)
        if line != self._shown:
            self._shown = line
            self._write("\r\x1b[K" + line)

    def _write(self, text: str) -> None:
        try:
            os.write(self.fd, text.encode("utf-8", "replace"))
        except OSError as exc:  # a terminal that went away: keys will fail next
            log.debug("teleop: cannot write the status line: %s", exc)
