"""The base board's serial link: a thread that owns ``/dev/base`` (base-protocol.md).

:class:`BaseLink` opens the port (115200 8N1), reads whatever arrived
(:func:`~mikes.io.serial_port.read_chunk`: one wake-up per status line), decodes status lines
with the codec's :class:`~mikes.protocol.base.BaseDecoder`, stamps them with the host's receive
time (``time.monotonic()``) and publishes them: the newest one under a lock (``last_status``)
and to an optional callback.

Commands go out through one writer thread that owns the port's write side: ``send(cmd)`` encodes
the record and queues it, and never blocks on the port. ``@S`` has a slot of its own that the
writer always serves first (and a queued motion command issued before it is dropped); of the
motion commands (``@V``, ``@M``) only the newest queued one is kept. Each write is bounded by
``write_timeout_ms`` (a stuck port costs that long, the command is dropped and counted, and a
failed ``@S`` is tried again), so nobody waits for the board.

Counters the odometry can trust: :class:`CounterTracker` (pure, no I/O) makes the published tick
counters and board clock continuous. A board reset or ``@R`` (counters back to ~0), or a change
impossible for the elapsed time, becomes a :class:`CounterDiscontinuity` event with the offset
now added to the raw counts, and the odometry never sees the jump. The board's 32-bit
``micros()`` wrap (every ~71.6 min) and board resets are removed from ``board_us``, which is
therefore a monotonic microsecond clock. The raw line is kept as ``last_raw_status``.

Failures (unplug, read/write errors, no byte for ``reopen_after_silence_s`` while status lines
are on) never leave the thread: the link logs them, reports ``connected = False`` (and so
``stale``), and reconnects with exponential back-off
(:class:`~mikes.io.serial_port.Backoff`; a re-plugged device is retried at once).
"""

from __future__ import annotations

import collections
import contextlib
import logging
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import serial

from mikes.io.serial_port import PORT_ERRORS, Backoff, ByteTee, LinkThread, open_port, read_chunk
from mikes.params import BaseLinkParams
from mikes.protocol.base import BaseDecoder, encode_command
from mikes.records import (
    BaseCommand,
    BaseStatus,
    MotorPower,
    PauseStatus,
    ResetCounters,
    ResumeStatus,
    Stop,
    Velocity,
    replaced,
)

log = logging.getLogger(__name__)

_WRAP_US = 1 << 32
_QUEUE_MAX = 64  # queued commands beyond this: the oldest is dropped (and counted)
_STOP_BYTES = encode_command(Stop())
#: the reader's longest wait for a byte (close() cancels it at once; silence is timed across
#: waits): status lines come every 20 ms, so it wakes for them, not for its timeout
READ_WAIT_S = 0.2
#: the writer's longest sleep with nothing queued (send() and close() wake it at once)
WRITER_IDLE_S = 1.0


@dataclass(frozen=True)
class _Out:
    """One queued command: the record, its bytes, and the caller's tag (for ``on_written``)."""

    cmd: BaseCommand
    data: bytes
    tag: object = None


@dataclass(frozen=True)
class CounterDiscontinuity:
    """The raw tick counters (or the board clock) jumped; the link hid it with an offset.

    ``kind``: ``"reset"`` (counters restarted from ~0: ``@R`` or a board reset), ``"jump"`` (a
    change impossible at ``max_wheel_speed_dps`` for the elapsed time; assumed no motion).
    ``board_reset``: the board clock restarted too (the board rebooted). ``offset_left/right``
    are now added to the raw counters to give the published, continuous ones.
    """

    t_s: float
    kind: str
    board_reset: bool
    raw_before: tuple[int, int]
    raw_after: tuple[int, int]
    offset_left: int
    offset_right: int


class CounterTracker:
    """Make tick counters and the board clock continuous across resets, jumps and wraps (pure).

    Parameters
    ----------
    ticks_per_s_max:
        The fastest a wheel can turn, in ticks per second; a larger change (with slack for
        receive jitter) is a jump.
    reset_window_s:
        How long after the host sent ``@R`` counters near zero are taken for that reset.
    """

    def __init__(self, ticks_per_s_max: float, reset_window_s: float = 1.0) -> None:
        self.ticks_per_s_max = float(ticks_per_s_max)
        self.reset_window_s = float(reset_window_s)
        self.offset = [0, 0]
        self._prev: BaseStatus | None = None  # previous raw status
        self._prev_board_out: int | None = None
        self._board_base = 0  # added to the raw (wrapped) board clock
        self._reset_sent_t: float | None = None

    def note_reset_sent(self, t_s: float) -> None:
        """The host just sent ``@R``: expect the counters to restart from zero."""
        self._reset_sent_t = t_s

    def _allowed(self, dt_s: float) -> float:
        return self.ticks_per_s_max * max(dt_s, 0.0) * 1.5 + 8.0

    def update(
        self, raw: BaseStatus, new_connection: bool = False
    ) -> tuple[BaseStatus, CounterDiscontinuity | None]:
        """The continuous version of ``raw``, and the discontinuity it revealed (or None).

        ``new_connection``: ``raw`` is the first line after the port was (re)opened. Opening the
        port reboots an Arduino (DTR auto-reset), so counters that are now nearer zero than to
        their old values, or both smaller in magnitude, are taken for a reboot even when the
        board clock cannot tell (it reads plausibly when the board had run only briefly).
        """
        prev = self._prev
        event = None
        board_reset = False
        board_out = None
        if prev is None:
            if raw.board_us is not None:
                board_out = raw.board_us
        else:
            dt = raw.t_s - prev.t_s
            if raw.board_us is not None and prev.board_us is not None:
                delta_us = (raw.board_us - prev.board_us) % _WRAP_US
                # lines buffered during a stall arrive together: be lenient within a connection;
                # the first line after a (re)open is fresh (the input was flushed)
                slack = 0.15 + 0.05 * abs(dt) if new_connection else 0.5 + 0.1 * abs(dt)
                if abs(delta_us * 1e-6 - dt) <= slack:
                    board_out = self._prev_board_out + delta_us
                else:
                    board_reset = True
                    board_out = self._prev_board_out + max(int(dt * 1e6), 1)
                    self._board_base = board_out - raw.board_us
            elif raw.board_us is not None:
                board_out = raw.board_us + self._board_base
            d_left = raw.ticks_left - prev.ticks_left
            d_right = raw.ticks_right - prev.ticks_right
            allowed = self._allowed(dt)
            if new_connection and not board_reset and (prev.ticks_left or prev.ticks_right) and (
                (abs(raw.ticks_left) <= abs(d_left) and abs(raw.ticks_right) <= abs(d_right))
                or (abs(raw.ticks_left) < abs(prev.ticks_left)
                    and abs(raw.ticks_right) < abs(prev.ticks_right))
            ):
                board_reset = True  # counters restarted with the board
                if board_out is not None:
                    board_out = self._prev_board_out + max(int(dt * 1e6), 1)
                    self._board_base = board_out - raw.board_us
            reset_sent = (
                self._reset_sent_t is not None
                and 0.0 <= raw.t_s - self._reset_sent_t <= self.reset_window_s + max(dt, 0.0)
            )
            near_zero = max(abs(raw.ticks_left), abs(raw.ticks_right)) <= self._allowed(
                min(max(dt, 0.0), self.reset_window_s)
            )
            moved = d_left != 0 or d_right != 0
            kind = None
            if (board_reset or reset_sent) and near_zero and moved:
                kind = "reset"
                self._reset_sent_t = None
            elif abs(d_left) > allowed or abs(d_right) > allowed:
                kind = "reset" if near_zero else "jump"
            if kind is not None or board_reset:
                cont_prev = (prev.ticks_left + self.offset[0], prev.ticks_right + self.offset[1])
                if kind == "reset" or (kind is None and board_reset):
                    # counts since the restart are real motion
                    self.offset = [cont_prev[0], cont_prev[1]]
                    kind = "reset"
                else:
                    self.offset = [cont_prev[0] - raw.ticks_left, cont_prev[1] - raw.ticks_right]
                event = CounterDiscontinuity(
                    t_s=raw.t_s,
                    kind=kind,
                    board_reset=board_reset,
                    raw_before=(prev.ticks_left, prev.ticks_right),
                    raw_after=(raw.ticks_left, raw.ticks_right),
                    offset_left=self.offset[0],
                    offset_right=self.offset[1],
                )
        self._prev = raw
        self._prev_board_out = board_out
        if board_out == raw.board_us and self.offset[0] == 0 and self.offset[1] == 0:
            return raw, event  # nothing to add (the usual case until a reset)
        out = replaced(
            raw,
            ticks_left=raw.ticks_left + self.offset[0],
            ticks_right=raw.ticks_right + self.offset[1],
            board_us=board_out,
        )
        return out, event


class BaseLink(LinkThread):
    """Thread owning the base board's port: status lines in, commands out.

    Parameters
    ----------
    params:
        Device, baud, firmware variant, stale timeout, back-off.
    on_status:
        Called from the link thread with every (continuous) :class:`BaseStatus`; keep it short.
    on_discontinuity:
        Called with every :class:`CounterDiscontinuity`.
    tee:
        Gets a copy of every byte read and written (``mikes record``).
    on_written:
        Called from the writer thread after each command was written, with the command, the
        tag given to :meth:`send` and the time the write returned (``time.monotonic()``).
    motion_veto:
        Asked by the writer right before it writes a motion command (``@V``, ``@M``); True
        drops it. The daemon passes "a stop signal has arrived", so nothing moves the motors
        between the signal and the main thread closing the gate.

    ``close()`` writes what is queued (``@S`` first), stops the threads and closes the port (the
    board keeps its last command); every step is bounded.
    """

    device_name = "base"
    close_timeout_s = 2.0

    def __init__(
        self,
        params: BaseLinkParams,
        on_status: Callable[[BaseStatus], None] | None = None,
        *,
        on_discontinuity: Callable[[CounterDiscontinuity], None] | None = None,
        tee: ByteTee | None = None,
        on_written: Callable[[BaseCommand, object, float], None] | None = None,
        motion_veto: Callable[[], bool] | None = None,
    ) -> None:
        super().__init__(params, tee)
        self.params: BaseLinkParams = params
        self.on_status = on_status
        self.on_discontinuity = on_discontinuity
        self.on_written = on_written
        self.motion_veto = motion_veto
        self._write_lock = threading.Lock()  # held by the writer during a write (bounded)
        self._out = threading.Condition(threading.Lock())  # the queue; never held during I/O
        self._queue: collections.deque[_Out] = collections.deque()
        self._stop_pending = False
        self._stop_tag: object = None
        self._writer: threading.Thread | None = None
        self._writer_quit = False
        self._stops_written = 0
        self._port = None
        self._last_status: BaseStatus | None = None
        self._last_raw: BaseStatus | None = None
        self._last_rx_t: float | None = None
        self._status_count = 0
        self._malformed_total = 0
        self._decoder = None
        self._commands_sent = 0
        self._commands_dropped = 0
        self._tracker = CounterTracker(params.max_ticks_per_s)
        self._discontinuities: collections.deque[CounterDiscontinuity] = collections.deque(
            maxlen=100
        )
        self._paused = False  # we sent @- (silence is expected)

    # -- state -----------------------------------------------------------------------------------
    @property
    def stale(self) -> bool:
        """No status line for ``stale_after_ms`` (or not connected)."""
        with self._lock:
            return not self._connected or self._is_stale(self._last_rx_t)

    @property
    def last_status(self) -> BaseStatus | None:
        """The newest status (continuous counters), or None before the first one."""
        with self._lock:
            return self._last_status

    @property
    def last_raw_status(self) -> BaseStatus | None:
        """The newest status exactly as the board sent it."""
        with self._lock:
            return self._last_raw

    @property
    def discontinuities(self) -> list[CounterDiscontinuity]:
        """The most recent counter discontinuities (oldest first)."""
        with self._lock:
            return list(self._discontinuities)

    @property
    def counters(self) -> dict[str, int]:
        """statuses, malformed, discontinuities, commands_sent/_dropped, bytes, (dis)connects."""
        with self._lock:
            out = self._io.as_dict()
            malformed = self._malformed_total + (
                self._decoder.malformed if self._decoder is not None else 0
            )
            out.update(
                statuses=self._status_count,
                malformed=malformed,
                discontinuities=len(self._discontinuities),
                commands_sent=self._commands_sent,
                commands_dropped=self._commands_dropped,
            )
            return out

    def wait_status(self, timeout_s: float, after_t_s: float | None = None) -> BaseStatus | None:
        """Block until a status received after ``after_t_s`` (default: now) arrives, or None."""
        after = time.monotonic() if after_t_s is None else after_t_s

        def newer() -> BaseStatus | None:
            status = self._last_status
            return status if status is not None and status.t_s > after else None

        return self._wait_for(newer, timeout_s)

    # -- commands --------------------------------------------------------------------------------
    def send(self, cmd: BaseCommand, tag: object = None) -> bool:
        """Queue one command for the writer thread (never blocks on the port); False when not
        connected (the command is dropped).

        ``@S`` takes the priority slot and drops the motion commands queued before it; a motion
        command (``@V``, ``@M``) replaces a queued one. Raises ``ValueError`` (from the codec)
        for a command out of range, before anything is queued.
        """
        data = encode_command(cmd)
        with self._out:
            if not self._connected:
                dropped = True
            else:
                dropped = False
                if isinstance(cmd, Stop):
                    self._stop_pending, self._stop_tag = True, tag
                    self._drop_queued_motion()
                else:
                    if isinstance(cmd, Velocity | MotorPower):
                        self._drop_queued_motion()
                    if len(self._queue) >= _QUEUE_MAX:
                        self._queue.popleft()
                        self._count_dropped()
                    self._queue.append(_Out(cmd, data, tag))
                self._out.notify()
        if dropped:
            self._count_dropped()
        return not dropped

    def _drop_queued_motion(self) -> None:
        """(Holding the queue.) Forget queued motion commands: a newer command replaces them."""
        kept = [o for o in self._queue if not isinstance(o.cmd, Velocity | MotorPower)]
        if len(kept) != len(self._queue):
            for _ in range(len(self._queue) - len(kept)):
                self._count_dropped()
            self._queue = collections.deque(kept)

    def _count_dropped(self) -> None:
        with self._lock:
            self._commands_dropped += 1

    @property
    def stops_written(self) -> int:
        """How many ``@S`` the writer has written so far."""
        with self._out:
            return self._stops_written

    def wait_stops_written(self, count: int, timeout_s: float) -> bool:
        """Wait (at most ``timeout_s``, holding nothing) until ``count`` ``@S`` are written."""
        deadline = time.monotonic() + timeout_s
        with self._out:
            while self._stops_written < count:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._out.wait(left)
            return True

    @property
    def queued(self) -> int:
        """Commands waiting for the writer (``@S`` included)."""
        with self._out:
            return len(self._queue) + self._stop_pending

    def _next_out(self, timeout_s: float) -> _Out | None:
        """The next command to write (``@S`` first), waiting up to ``timeout_s``."""
        with self._out:
            if not self._stop_pending and not self._queue:
                self._out.wait(timeout_s)
            if self._stop_pending:
                self._stop_pending = False
                return _Out(Stop(), _STOP_BYTES, self._stop_tag)
            if self._queue:
                return self._queue.popleft()
            return None

    def _write_loop(self) -> None:
        """The writer thread: one command at a time, ``@S`` first; a failed ``@S`` is retried
        while connected. Closing: what is queued is written, then the thread ends."""
        while True:
            with self._out:
                quitting = self._writer_quit
            item = self._next_out(0.0 if quitting else WRITER_IDLE_S)
            if item is None:
                if quitting:
                    return
                continue
            if self._write(item) or not isinstance(item.cmd, Stop):
                continue
            with self._out:  # @S did not go out
                if self._writer_quit:
                    return  # closing: it had its one try
                if self._connected:
                    self._stop_pending = True  # first in line again
                    self._out.wait(0.02)  # a failing port is not hammered

    def _write(self, item: _Out) -> bool:
        """Write one command (bounded by ``write_timeout_ms``); True when it was written."""
        cmd, data = item.cmd, item.data
        veto = self.motion_veto
        if veto is not None and isinstance(cmd, Velocity | MotorPower) and veto():
            self._count_dropped()
            return False
        with self._write_lock:
            port = self._port
            if port is None or not self._connected:
                self._count_dropped()
                return False
            try:
                port.write(data)
            except serial.SerialTimeoutException:
                self._note_error(f"write timed out after {self.params.write_timeout_ms:g} ms "
                                 f"({data!r} dropped)", repeat=False)
                self._count_dropped()
                return False
            except PORT_ERRORS as exc:
                self._last_error = f"write: {exc}"
                log.warning("base: write failed: %s", exc)
                self._count_dropped()
                return False
            now = time.monotonic()
        if isinstance(cmd, Stop):
            with self._out:
                self._stops_written += 1
                self._out.notify_all()
        elif isinstance(cmd, ResetCounters):
            with self._lock:
                self._tracker.note_reset_sent(now)
        elif isinstance(cmd, PauseStatus | ResumeStatus):
            self._paused = isinstance(cmd, PauseStatus)
        with self._lock:
            self._commands_sent += 1
            self._io.bytes_tx += len(data)
        self._tee("tx", data, now)
        if self.on_written is not None:
            try:
                self.on_written(cmd, item.tag, now)
            except Exception:  # noqa: BLE001 - a consumer's bug must not kill the writer
                log.exception("base: on_written failed")
        return True

    # -- lifecycle (the reader is LinkThread's; the writer is ours) ----------------------------
    def start(self):
        """Start the reader and the writer thread (idempotent); returns self."""
        if self._writer is None:
            with self._out:
                self._writer_quit = False
            self._writer = threading.Thread(target=self._write_loop, name="base-writer",
                                            daemon=True)
            self._writer.start()
        return super().start()

    def close(self, timeout_s: float | None = None) -> bool:
        """Write what is queued (``@S`` first), then stop both threads; bounded by
        ``timeout_s`` (default ``close_timeout_s``) in all. True when both have ended."""
        deadline = time.monotonic() + (self.close_timeout_s if timeout_s is None else timeout_s)
        with self._out:
            self._writer_quit = True
            self._out.notify_all()
        writer_done = True
        if self._writer is not None:
            self._writer.join(max(0.0, deadline - time.monotonic()))
            writer_done = not self._writer.is_alive()
        # only now the reader: ending the connection takes the write lock and forgets the port,
        # and a writer still finishing a write must find it for the @S behind it
        self.request_close()  # its wait for a byte ends now, not after READ_WAIT_S
        return super().close(max(0.0, deadline - time.monotonic())) and writer_done

    def request_close(self) -> None:
        """Ask the reader to end the connection, without waiting: its wait for a byte is
        cancelled at once (``close()`` writes what is queued first)."""
        self._stop.set()
        port = self._port
        if port is not None:
            with contextlib.suppress(*PORT_ERRORS, AttributeError, TypeError):
                port.cancel_read()

    # -- connection (the loop around it is LinkThread's) ---------------------------------------
    def _open(self, device: str):
        port = open_port(device, self.params.baud, timeout_s=0.02,
                         write_timeout_s=self.params.write_timeout_ms / 1000.0)
        port.reset_input_buffer()
        return port

    @contextlib.contextmanager
    def _locked(self):
        # the write lock too: send() never writes to a port being attached or detached
        with self._write_lock, self._lock:
            yield

    def _attach(self, port) -> None:
        self._port = port
        self._decoder = BaseDecoder(self.params.firmware)

    def _detach(self, port) -> None:
        self._port = None
        self._malformed_total += self._decoder.malformed
        self._decoder = None

    def _serve(self, port, backoff: Backoff) -> str:
        device = self.params.device
        log.info("base: connected to %s (%s, fd %s)", device, os.path.realpath(device), port.fd)
        return self._read_loop(port, self._decoder, backoff)

    def _read_loop(self, port, decoder, backoff: Backoff) -> str:
        fresh = True  # the next status is the first of this connection
        silence_s = self.params.reopen_after_silence_s
        last_rx = time.monotonic()
        while not self._stop.is_set():
            data = read_chunk(port, READ_WAIT_S)
            now = time.monotonic()
            if not data:
                if self._paused:
                    last_rx = now
                elif silence_s > 0 and now - last_rx > silence_s:
                    raise serial.SerialException(f"no byte for {silence_s:.1f} s")
                continue
            last_rx = now
            self._tee("rx", data, now)
            statuses = decoder.feed(data, now)
            published = []
            events = []
            with self._lock:
                self._io.bytes_rx += len(data)
                self._io.reads += 1
                for raw in statuses:
                    status, event = self._tracker.update(raw, new_connection=fresh)
                    fresh = False
                    self._last_raw = raw
                    self._last_status = status
                    self._last_rx_t = now
                    self._status_count += 1
                    published.append(status)
                    if event is not None:
                        self._discontinuities.append(event)
                        events.append(event)
                if statuses:
                    self._changed.notify_all()
            if published:
                backoff.reset()
            for event in events:
                log.warning("base: counter discontinuity %s", event)
                self._call(self.on_discontinuity, event)
            for status in published:
                self._call(self.on_status, status)
        return "closed"
