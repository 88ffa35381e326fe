"""Serial-port helpers shared by the two links: opening, reading, back-off, device watching, the
tee, and :class:`LinkThread`, the thread lifecycle both links are built on.

Nothing here knows a protocol. :func:`open_port` creates the pyserial port unopened, sets it
up (8N1, no flow control, DTR as asked) and only then opens it, so DTR never rises on the way
(rplidar-protocol.md: a raised DTR stops the lidar's motor). :class:`Backoff` is the
exponential reconnect delay; it sleeps on an event so ``close()`` interrupts it, and it retries
at once when the device node reappears (a re-plug), so recovery is not held up by a long delay.
"""

from __future__ import annotations

import contextlib
import logging
import os
import select
import threading
import time
from collections.abc import Callable
from typing import Protocol, Self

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
    device: str, baud: int, *, timeout_s: float = 0.02, dtr: bool | None = None,
    write_timeout_s: float = 1.0,
) -> serial.Serial:
    """Open ``device`` at ``baud`` 8N1, no flow control; DTR/RTS forced low when ``dtr`` is False.

    A write blocks at most ``write_timeout_s`` (then ``serial.SerialTimeoutException``).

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
    port.write_timeout = write_timeout_s
    port.exclusive = True  # flock: a second mikes process cannot read the same device
    if dtr is not None:
        port.dtr = dtr
        port.rts = dtr
    port.open()
    return port


def device_problem(device: str) -> str | None:
    """Why ``device`` cannot be opened at all (None: it is there and this user may open it).

    Checked without opening it (an open would toggle the lines a lidar's motor hangs on).
    """
    if not os.path.exists(device):
        return "no such device" + (" (a dangling link)" if os.path.islink(device) else "")
    if not os.access(device, os.R_OK | os.W_OK):
        return "permission denied (is this user in the group dialout?)"
    return None


def read_chunk(port: serial.Serial, timeout_s: float | None = None) -> bytes:
    """Whatever has arrived on ``port``, waiting up to ``timeout_s`` (default: the port's
    timeout) for the first byte; ``b""`` on a timeout or when ``cancel_read()`` ended the wait.

    One wait and one read, whatever the burst's size: pyserial's ``read(n)`` wakes the thread
    for every burst until it has n bytes, and ``read(in_waiting or 1)`` (its ReaderThread habit)
    returns a burst's first byte on its own when it had to wait for it, so either costs two or
    more wake-ups, each a few hundred microseconds of a loaded machine, where one will do. A
    reader that wants more bytes at once sleeps first (the lidar link paces itself) and then
    takes them all here. A port without a file descriptor (not POSIX) falls back to pyserial's
    calls.
    """
    try:
        fd = port.fileno()
    except (AttributeError, OSError, ValueError, serial.SerialException):
        fd = None
    if not isinstance(fd, int):  # the port's own timeout applies
        data = port.read(max(port.in_waiting, 1))
        more = port.in_waiting
        return data + port.read(more) if more else data
    timeout = port.timeout if timeout_s is None else timeout_s
    abort = getattr(port, "pipe_abort_read_r", None)
    fds = [fd] if abort is None else [fd, abort]
    ready, _, _ = select.select(fds, [], [], timeout)
    if abort is not None and abort in ready:
        os.read(abort, 1000)  # cancel_read(): the wait ends, the bytes (if any) stay
        return b""
    if not ready:
        return b""
    try:
        data = os.read(fd, _READ_MAX)
    except BlockingIOError:
        return b""
    if not data:  # readable but nothing to read: the device is gone (pyserial's reading)
        raise serial.SerialException("device reports readiness to read but returned no data "
                                     "(device disconnected or multiple access on port?)")
    return data


#: the most one read takes (a tty's input buffer is 4 kB; a revolution of the lidar ~1-2 kB)
_READ_MAX = 65536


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
        self.reads = 0  # reads that returned bytes (each one a wake-up of the link's thread)
        self.connects = 0
        self.disconnects = 0
        self.errors = 0

    def as_dict(self) -> dict[str, int]:
        """A copy of every counter."""
        return dict(vars(self))


class LinkThread:
    """The thread lifecycle both links share: start/close, connect, back off, reconnect.

    A subclass names its device (``device_name``, also the log prefix and the tee's device) and
    fills in the connection: :meth:`_open` (open the port), :meth:`_attach` / :meth:`_detach`
    (its own state when a connection begins and ends; called holding :meth:`_locked`) and
    :meth:`_serve` (talk to the device until close() or a failure; returns why it ended).
    Everything else lives here: the thread, the open/serve/close/back-off loop (a failure never
    leaves the thread), ``connected``, ``last_error``, the byte counters, and the tee.

    ``params`` needs ``device``, ``stale_after_ms``, ``reconnect_min_s`` and ``reconnect_max_s``.
    """

    device_name = "link"
    #: how long ``close()`` waits for the thread by default
    close_timeout_s = 2.0

    def __init__(self, params, tee: ByteTee | None = None) -> None:
        self.params = params
        self.tee = tee
        self._lock = threading.Lock()
        self._changed = threading.Condition(self._lock)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._connected = False
        self._last_error: str | None = None
        self._io = LinkCounters()
        #: called (from the link thread, no lock held) when the port opens or closes, or the
        #: link's state changes: a watcher waits for it instead of polling ``connected``
        self.on_change: Callable[[], None] | None = None

    # -- lifecycle -----------------------------------------------------------------------------
    def start(self) -> Self:
        """Start the link thread (idempotent); returns self."""
        if self._thread is None:
            self._stop.clear()
            self._thread = threading.Thread(
                target=self._run, name=f"{self.device_name}-link", daemon=True
            )
            self._thread.start()
        return self

    def request_close(self) -> None:
        """Ask the thread to end the connection in order, without waiting (see :meth:`close`)."""
        self._stop.set()

    def close(self, timeout_s: float | None = None) -> bool:
        """Stop the thread (it ends the connection in order) and wait for it, at most
        ``timeout_s`` (default ``close_timeout_s``); True when it has ended."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(self.close_timeout_s if timeout_s is None else timeout_s)
            return not self._thread.is_alive()
        return True

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- state -----------------------------------------------------------------------------------
    @property
    def connected(self) -> bool:
        """True while the port is open."""
        return self._connected

    @property
    def last_error(self) -> str | None:
        """Text of the latest failure (None if none yet)."""
        return self._last_error

    def _is_stale(self, t_s: float | None) -> bool:
        """``t_s`` (a ``time.monotonic()`` stamp) is None or more than ``stale_after_ms`` ago."""
        return t_s is None or time.monotonic() - t_s > self.params.stale_after_ms / 1000.0

    def _wait_for(self, ready, timeout_s: float):
        """Block until ``ready()`` (called holding the lock) returns non-None; None on timeout."""
        deadline = time.monotonic() + timeout_s
        with self._changed:
            while (value := ready()) is None:
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                self._changed.wait(left)
            return value

    # -- subclass hooks ------------------------------------------------------------------------
    def _open(self, device: str) -> serial.Serial:
        """Open and prepare the port (raise one of ``PORT_ERRORS`` when it cannot be)."""
        raise NotImplementedError

    def _locked(self):
        """The lock(s) held around :meth:`_attach` / :meth:`_detach`."""
        return self._lock

    def _attach(self, port: serial.Serial) -> None:
        """A connection begins on ``port`` (holding :meth:`_locked`)."""

    def _serve(self, port: serial.Serial, backoff: Backoff) -> str:
        """Talk to the device until close() or a failure; returns why it ended."""
        raise NotImplementedError

    def _detach(self, port: serial.Serial) -> None:
        """The connection ended (holding :meth:`_locked`); the port is closed next."""

    def _set_state(self, state: str) -> None:
        """``connecting``, ``backoff`` or ``stopped`` (a subclass may publish it)."""

    # -- thread ----------------------------------------------------------------------------------
    def _tee(self, direction: str, data: bytes, t_s: float | None = None) -> None:
        if self.tee is not None:
            try:
                self.tee.record(
                    self.device_name, direction, data, time.monotonic() if t_s is None else t_s
                )
            except Exception:  # noqa: BLE001 - a recorder problem must not stop the link
                log.exception("%s: recorder failed; recording stopped", self.device_name)
                self.tee = None

    def _note_error(self, text: str, repeat: bool = True) -> None:
        """Count and remember a failure; log it (unless ``repeat`` is False and it is the last)."""
        with self._lock:
            self._io.errors += 1
        if repeat or self._last_error != text:
            log.warning("%s: %s", self.device_name, text)
        self._last_error = text

    def _changed_hook(self) -> None:
        if self.on_change is not None:
            try:
                self.on_change()
            except Exception:  # noqa: BLE001 - a watcher's bug must not kill the link
                log.exception("%s: on_change failed", self.device_name)

    def _call(self, fn, arg, what: str = "callback") -> None:
        """Call a consumer's callback; its bug is logged, never kills the link."""
        if fn is None:
            return
        try:
            fn(arg)
        except Exception:  # noqa: BLE001 - a consumer's bug must not kill the link
            log.exception("%s: %s failed", self.device_name, what)

    def _run(self) -> None:
        backoff = Backoff(self.params.reconnect_min_s, self.params.reconnect_max_s)
        device = self.params.device
        name = self.device_name
        while not self._stop.is_set():
            self._set_state("connecting")
            try:
                port = self._open(device)
            except PORT_ERRORS as exc:
                self._note_error(f"open {device}: {exc}", repeat=False)
                self._set_state("backoff")
                if backoff.wait(self._stop, device):
                    break
                continue
            with self._locked():
                self._connected = True
                self._io.connects += 1
                self._attach(port)
            self._changed_hook()
            self._tee("event", f"open {device} {port.baudrate}".encode())
            reason = "closed"
            try:
                reason = self._serve(port, backoff)
            except PORT_ERRORS as exc:
                reason = f"error: {exc}"
                self._note_error(f"{device}: {exc}")
            except Exception as exc:  # noqa: BLE001 - never raise out of the thread
                reason = f"bug: {exc!r}"
                log.exception("%s: unexpected error in the link thread", name)
            with self._locked():
                self._connected = False
                self._io.disconnects += 1
                self._detach(port)
                self._changed.notify_all()
            self._changed_hook()
            with contextlib.suppress(*PORT_ERRORS):
                port.close()
            self._tee("event", f"close {reason}".encode())
            if self._stop.is_set():
                break
            log.warning("%s: disconnected (%s); reconnecting", name, reason)
            self._set_state("backoff")
            if backoff.wait(self._stop, device):
                break
        self._set_state("stopped")
