"""The RPLidar A2's serial link: a thread that owns ``/dev/lidar`` (rplidar-protocol.md).

:class:`LidarLink` runs the SDK's bring-up, then reads scans forever:

1. open the port with DTR low (created unopened, ``dtr = False``, then opened);
2. STOP, wait 100 ms, flush;
3. GET_INFO, probing each baud of ``params.bauds`` in order;
4. GET_HEALTH; on status 2 (protection stop) RESET, wait for quiet, flush, retry once;
5. GET_ACC_BOARD_FLAG; when bit 0 (motor PWM control) is set, SET_MOTOR_PWM ``motor_pwm``;
6. wait ``spinup_s`` for the motor;
7. EXPRESS_SCAN (legacy mode), or SCAN when express is not wanted, not supported (firmware
   older than 1.17) or not answered with its descriptor;
8. decode with :class:`~mikes.protocol.rplidar.RplidarDecoder` and publish each complete
   :class:`~mikes.records.Scan` (host receive time ``time.monotonic()``) under a lock
   (``last_scan``) and to an optional callback.

On ``close()``: STOP, wait ~200 ms, PWM 0, close; each write bounded by ``write_timeout_ms`` and
no unbounded flush, and :attr:`LidarLink.stop_report` says what was sent and what had to be
skipped. No bytes for ``read_timeout_s`` while scanning,
a bring-up step unanswered, an unplug or a port error: close, back off exponentially, reopen and
repeat the bring-up. Nothing raises out of the thread; ``state`` and ``last_error`` say what is
going on, ``stale`` is true when no scan came for ``stale_after_ms``.
"""

from __future__ import annotations

import collections
import contextlib
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass

from mikes.io.serial_port import PORT_ERRORS, Backoff, ByteTee, LinkThread, open_port, read_chunk
from mikes.params import LidarLinkParams
from mikes.records import LidarHealth, LidarInfo, Scan

log = logging.getLogger(__name__)


class BringupError(Exception):
    """A bring-up step failed (no answer, bad health): reconnect with back-off."""


#: how long close() waits, after STOP and PWM 0, for the port's output to drain
DRAIN_S = 0.1
#: the wait between STOP and PWM 0 at close (the SDK's habit)
STOP_TO_PWM_S = 0.2


@dataclass(frozen=True)
class LidarStopReport:
    """What the orderly shutdown told the lidar: ``sent`` and ``skipped`` step names
    (``"STOP"``, ``"PWM 0"``, ``"drain"``), and why each skipped one was."""

    sent: tuple[str, ...] = ()
    skipped: tuple[str, ...] = ()

    @property
    def stopped(self) -> bool:
        """STOP went out (and PWM 0 where the motor has PWM control)."""
        return "STOP" in self.sent and not any(s.startswith(("STOP", "PWM")) for s in self.skipped)


class LidarLink(LinkThread):
    """Thread owning the lidar's port: bring-up, scans in, orderly shutdown.

    Parameters
    ----------
    params:
        Device, bauds to probe, PWM, spin-up, scan mode, stale timeout, back-off.
    on_scan:
        Called from the link thread with every complete :class:`Scan`; keep it short.
    tee:
        Gets a copy of every byte read and written (``mikes record``).

    ``close()`` is an orderly shutdown: STOP, ~200 ms, PWM 0, close the port; then the thread
    ends.
    """

    device_name = "lidar"
    close_timeout_s = 3.0

    def __init__(
        self,
        params: LidarLinkParams,
        on_scan: Callable[[Scan], None] | None = None,
        *,
        tee: ByteTee | None = None,
    ) -> None:
        super().__init__(params, tee)
        self.params: LidarLinkParams = params
        self.on_scan = on_scan
        self._state = "stopped"
        self._last_scan: Scan | None = None
        self._last_scan_t: float | None = None
        self._info: LidarInfo | None = None
        self._health: LidarHealth | None = None
        self._baud: int | None = None
        self._scan_mode: str | None = None
        self._pwm_supported: bool | None = None
        self._stop_report: LidarStopReport | None = None
        self._scans = 0
        self._decoder_totals: collections.Counter[str] = collections.Counter()
        self._decoder = None
        self._port = None

    # -- state -----------------------------------------------------------------------------------
    @property
    def state(self) -> str:
        """``stopped``, ``connecting``, ``bringup``, ``spinup``, ``scanning``, ``backoff``."""
        return self._state

    @property
    def stale(self) -> bool:
        """No complete scan for ``stale_after_ms`` (or not scanning)."""
        with self._lock:
            return self._state != "scanning" or self._is_stale(self._last_scan_t)

    @property
    def last_scan(self) -> Scan | None:
        """The newest complete scan, or None."""
        with self._lock:
            return self._last_scan

    @property
    def info(self) -> LidarInfo | None:
        """GET_INFO of the current (or last) connection."""
        return self._info

    @property
    def health(self) -> LidarHealth | None:
        """GET_HEALTH of the current (or last) connection."""
        return self._health

    @property
    def baud(self) -> int | None:
        """The baud rate that answered GET_INFO."""
        return self._baud

    @property
    def scan_mode(self) -> str | None:
        """``express`` or ``standard`` once scanning."""
        return self._scan_mode

    @property
    def stop_report(self) -> LidarStopReport | None:
        """What the last orderly shutdown sent and skipped (None: none ran, e.g. not connected)."""
        with self._lock:
            return self._stop_report

    @property
    def counters(self) -> dict[str, int]:
        """scans, bytes, (dis)connects, errors, and the decoder's counters (summed)."""
        with self._lock:
            out = self._io.as_dict()
            out["scans"] = self._scans
            totals = collections.Counter(self._decoder_totals)
            if self._decoder is not None:
                totals.update(_decoder_counters(self._decoder))
            out.update(totals)
            return out

    def wait_scan(self, timeout_s: float, after_t_s: float | None = None) -> Scan | None:
        """Block until a scan received after ``after_t_s`` (default: now) arrives, or None."""
        after = time.monotonic() if after_t_s is None else after_t_s

        def newer() -> Scan | None:
            t = self._last_scan_t
            return self._last_scan if t is not None and t > after else None

        return self._wait_for(newer, timeout_s)

    # -- connection (the loop around it is LinkThread's) ---------------------------------------
    def _set_state(self, state: str) -> None:
        with self._lock:
            self._state = state
            self._changed.notify_all()
        self._changed_hook()

    def _open(self, device: str):
        return open_port(device, self.params.bauds[0], timeout_s=0.02, dtr=False)

    def _serve(self, port, backoff: Backoff) -> str:
        session = _Session(self, port)
        try:
            session.run(backoff)
        except BringupError as exc:
            self._note_error(str(exc))
            return f"bring-up: {exc}"
        finally:
            if self._stop.is_set():
                session.shutdown()
        return "closed"

    def request_close(self) -> None:
        """Ask the thread to stop the lidar and end, without waiting; a read waiting for the
        rest of a revolution is cancelled at once."""
        self._stop.set()
        port = self._port
        if port is not None:
            with contextlib.suppress(*PORT_ERRORS, AttributeError):
                port.cancel_read()

    def close(self, timeout_s: float | None = None) -> bool:
        """Stop the thread (STOP, PWM 0, close the port) and wait for it, at most ``timeout_s``;
        True when it has ended."""
        self.request_close()
        return super().close(timeout_s)

    def _attach(self, port) -> None:
        self._port = port

    def _detach(self, port) -> None:
        self._port = None
        if self._decoder is not None:
            self._decoder_totals.update(_decoder_counters(self._decoder))
            self._decoder = None

    def _publish(self, scan: Scan) -> None:
        with self._lock:
            self._last_scan = scan
            self._last_scan_t = time.monotonic()
            self._scans += 1
            self._changed.notify_all()
        self._call(self.on_scan, scan, "on_scan callback")


def _decoder_counters(decoder) -> dict[str, int]:
    """The integer counters a decoder exposes (malformed, overruns, ...)."""
    counters = getattr(decoder, "counters", None)
    if callable(counters):
        counters = counters()
    if isinstance(counters, dict):
        return {k: int(v) for k, v in counters.items()}
    return {}


class _Stopping(Exception):  # noqa: N818 - a signal, not an error
    """close() was called during the bring-up: leave, then shut down in order."""


#: longest wait of one read while scanning (close() cancels the wait at once)
SCAN_READ_TIMEOUT_S = 0.15

#: paced reading while scanning (see :class:`_Pacer`): wake this long before the bytes that
#: complete the revolution are expected, and never sleep longer than this at once
PACE_LEAD_S = 0.004
PACE_MAX_S = 0.1

#: firmware from which the A2 supports the legacy express scan (the SDK's check, 1.17)
EXPRESS_MIN_FIRMWARE = (1, 17)


class _Pacer:
    """When to read next while scanning: the byte rate of the last second, and how long the
    bytes the decoder can take before a revolution could complete take to arrive.

    A blocking read wakes the thread for every burst the port delivers (a capsule at a time on
    the emulator, a USB packet on the robot): sixteen or more wake-ups per revolution, each a
    few hundred microseconds of a loaded machine. Sleeping until the bytes that complete the
    revolution are nearly in, then reading what is there and waiting for the rest, leaves one
    or two. The sleep ends :data:`PACE_LEAD_S` before the bytes are due, so that the rate
    varying or a late wake-up rarely delays a scan. On the emulator (15 s, 150 revolutions, a
    loaded machine): 1.8 wake-ups per revolution, and more bytes in than the revolution needed
    (a scan read later than it could have been) in fewer than a tenth of them; with a lead of
    10 ms 2.5 wake-ups and the same, with none 1.2 wake-ups but 8 ms late at the 90th
    percentile.
    """

    WINDOW_S = 1.0

    def __init__(self) -> None:
        self._log: collections.deque[tuple[float, int]] = collections.deque()
        self._total = 0

    def note(self, t_s: float, n_bytes: int) -> None:
        """``n_bytes`` were read at ``t_s``."""
        self._total += n_bytes
        self._log.append((t_s, self._total))
        while len(self._log) > 2 and t_s - self._log[1][0] >= self.WINDOW_S:
            self._log.popleft()

    def rate_bps(self) -> float | None:
        """Bytes per second over the last second, None before half a second of data."""
        if len(self._log) < 2:
            return None
        (t0, b0), (t1, b1) = self._log[0], self._log[-1]
        return (b1 - b0) / (t1 - t0) if t1 - t0 >= 0.5 * self.WINDOW_S else None

    def sleep_s(self, missing_bytes: int) -> float:
        """How long to sleep before reading ``missing_bytes`` more (0: read now)."""
        rate = self.rate_bps()
        if not rate or missing_bytes <= 0:
            return 0.0
        s = missing_bytes / rate - PACE_LEAD_S
        return min(s, PACE_MAX_S) if s > 0.002 else 0.0


class _Session:
    """One connection: the bring-up, then reading scans until a failure or close()."""

    def __init__(self, link: LidarLink, port) -> None:
        from mikes.protocol.rplidar import RplidarDecoder

        self.link = link
        self.port = port
        self.decoder = RplidarDecoder()
        self.pwm_supported = False
        self.started = False
        with link._lock:
            link._decoder = self.decoder

    # -- small steps -----------------------------------------------------------------------------
    def write(self, data: bytes) -> None:
        self.port.write(data)
        with self.link._lock:
            self.link._io.bytes_tx += len(data)
        self.link._tee("tx", data)

    def read(self) -> bytes:
        """What has arrived, waiting up to the port's timeout for the first byte (one wait)."""
        data = read_chunk(self.port)
        if data:
            with self.link._lock:
                self.link._io.bytes_rx += len(data)
                self.link._io.reads += 1
            self.link._tee("rx", data)
        return data

    def sleep(self, seconds: float) -> None:
        """Wait, reading (and discarding) what arrives; raises _Stopping on close()."""
        deadline = time.monotonic() + seconds
        while True:
            if self.link._stop.is_set():
                raise _Stopping
            if time.monotonic() >= deadline:
                return
            self.read()

    def flush(self) -> None:
        """Drop everything received so far; the decoder waits for a descriptor again."""
        self.port.reset_input_buffer()
        self.decoder.reset()

    def await_event(self, want, timeout_s: float) -> tuple[object | None, list]:
        """Read until an event for which ``want(event)`` holds; returns it and later events."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.link._stop.is_set():
                raise _Stopping
            data = self.read()
            if not data:
                continue
            events = self.decoder.feed(data, time.monotonic())
            for i, event in enumerate(events):
                if want(event):
                    return event, events[i + 1 :]
        return None, []

    def request(self, data: bytes, record_type: type, timeout_s: float):
        """Send a request that has a single answer; return the answer record or None."""
        self.decoder.reset()
        self.write(data)
        event, _ = self.await_event(lambda e: isinstance(e, record_type), timeout_s)
        return event

    # -- the bring-up --------------------------------------------------------------------------
    def run(self, backoff: Backoff) -> None:
        try:
            self._bringup()
            self._scan_forever(backoff)
        except _Stopping:
            return

    def _bringup(self) -> None:
        from mikes.protocol import rplidar as rp
        from mikes.records import LidarFlags

        link, p = self.link, self.link.params
        link._set_state("bringup")
        self.write(rp.encode_request(rp.CMD_STOP))
        self.sleep(0.1)
        self.flush()
        info = None
        for baud in p.bauds:
            if self.port.baudrate != baud:
                self.port.baudrate = baud
                link._tee("event", f"baud {baud}".encode())
            self.flush()
            info = self.request(rp.encode_request(rp.CMD_GET_INFO), LidarInfo, 0.5)
            if info is not None:
                link._baud = baud
                break
        if info is None:
            raise BringupError(
                f"no answer to GET_INFO at {', '.join(str(b) for b in p.bauds)} baud")
        link._info = info
        log.info("lidar: model 0x%02X firmware %d.%02d hardware %d serial %s at %d baud",
                 info.model, info.firmware_major, info.firmware_minor, info.hardware,
                 info.serial_hex, link._baud)
        health = self.request(rp.encode_request(rp.CMD_GET_HEALTH), LidarHealth, 0.5)
        if health is None:
            raise BringupError("no answer to GET_HEALTH")
        if health.status == rp.HEALTH_ERROR:
            log.warning("lidar: health error (code 0x%04X): RESET and retry once",
                        health.error_code)
            self.write(rp.encode_request(rp.CMD_RESET))
            self._wait_reset()
            self.flush()
            health = self.request(rp.encode_request(rp.CMD_GET_HEALTH), LidarHealth, 0.5)
            if health is None:
                raise BringupError("no answer to GET_HEALTH after RESET")
        link._health = health
        if health.status == rp.HEALTH_ERROR:
            raise BringupError(f"health error code 0x{health.error_code:04X} after RESET")
        if health.status == rp.HEALTH_WARNING:
            log.warning("lidar: health warning (code 0x%04X); scanning anyway",
                        health.error_code)
        flags = self.request(rp.request_board_flag(), LidarFlags, 0.3)
        self.pwm_supported = flags is not None and flags.motor_pwm_supported
        link._pwm_supported = self.pwm_supported
        if self.pwm_supported:
            self.write(rp.request_set_motor_pwm(p.motor_pwm))
        link._set_state("spinup")
        self.sleep(p.spinup_s)

    def _wait_reset(self) -> None:
        """After RESET: wait for the banner (~0.7 s) and then for quiet (at most 2 s)."""
        deadline = time.monotonic() + 2.0
        last_data: float | None = None
        while time.monotonic() < deadline:
            if self.link._stop.is_set():
                raise _Stopping
            if self.read():
                last_data = time.monotonic()
            elif last_data is not None and time.monotonic() - last_data > 0.15:
                return

    def _start_scan(self):
        """EXPRESS_SCAN (or SCAN); returns the events that followed the descriptor."""
        from mikes.protocol import rplidar as rp
        from mikes.protocol.rplidar import Descriptor

        link, p = self.link, self.link.params
        info = link._info
        firmware = (info.firmware_major, info.firmware_minor) if info else (0, 0)
        express = p.scan_mode == "express" and firmware >= EXPRESS_MIN_FIRMWARE
        timeout = max(0.5, p.read_timeout_s)
        if express:
            self.decoder.reset()
            self.write(rp.request_express_scan())
            desc, rest = self.await_event(
                lambda e: isinstance(e, Descriptor) and e.data_type == rp.ANS_TYPE_EXPRESS,
                timeout)
            if desc is not None:
                link._scan_mode = "express"
                return rest
            log.warning("lidar: EXPRESS_SCAN not answered; using the standard SCAN")
            self.write(rp.encode_request(rp.CMD_STOP))
            self.sleep(0.1)
            self.flush()
        self.decoder.reset()
        self.write(rp.encode_request(rp.CMD_SCAN))
        desc, rest = self.await_event(
            lambda e: isinstance(e, Descriptor) and e.data_type == rp.ANS_TYPE_MEASUREMENT,
            timeout)
        if desc is None:
            raise BringupError("no descriptor in answer to SCAN")
        link._scan_mode = "standard"
        return rest

    def _scan_forever(self, backoff: Backoff) -> None:
        link, p = self.link, self.link.params
        pending = self._start_scan()
        self.started = True
        # a read may now wait for most of a revolution; close() cancels it (cancel_read)
        self.port.timeout = SCAN_READ_TIMEOUT_S
        link._set_state("scanning")
        log.info("lidar: scanning (%s)", link._scan_mode)
        now = time.monotonic()
        last_data = last_scan = now
        # samples arrive only once the motor is stable: allow the spin-up once more
        scan_timeout = max(2.0, 3.0 * p.read_timeout_s) + p.spinup_s
        first = True
        pacer = _Pacer()
        held = bytearray()  # read, but too few to complete a revolution: not decoded yet
        while not link._stop.is_set():
            for event in pending:
                if isinstance(event, Scan):
                    link._publish(event)
                    last_scan = time.monotonic()
                    if first:
                        backoff.reset()
                        first = False
            # the decoder runs once the bytes that can complete the revolution in progress are
            # in, not once per burst; the thread sleeps until they are due (paced) and then
            # takes them in one read, waiting for a burst only when some are still missing
            need = self.decoder.bytes_before_due()
            if need > 1:
                pause = pacer.sleep_s(need - len(held) - self.port.in_waiting)
                if pause and link._stop.wait(pause):
                    break
            data = self.read()
            now = time.monotonic()
            if data:
                last_data = now
                pacer.note(now, len(data))
                held += data
                pending = []
                if len(held) >= need:
                    pending = self.decoder.feed(held, now)
                    held.clear()
                continue
            pending = []
            if now - last_data > p.read_timeout_s:
                raise BringupError(f"no data for {p.read_timeout_s:.1f} s while scanning")
            if now - last_scan > scan_timeout:
                raise BringupError(f"bytes but no complete scan for {scan_timeout:.1f} s")

    def shutdown(self) -> None:
        """close(): STOP, ~200 ms, PWM 0, a short drain; every write bounded by
        ``write_timeout_ms`` (a port that takes no byte cannot hold the close), each step
        best-effort on a dying port; the outcome goes to ``link.stop_report``."""
        from mikes.protocol import rplidar as rp

        link = self.link
        sent: list[str] = []
        skipped: list[str] = []
        try:
            self.port.write_timeout = link.params.write_timeout_ms / 1000.0
        except PORT_ERRORS as exc:
            log.info("lidar: cannot bound the shutdown writes: %s", exc)
        steps = [("STOP", rp.encode_request(rp.CMD_STOP))]
        if self.pwm_supported:
            steps.append(("PWM 0", rp.request_set_motor_pwm(0)))
        for i, (name, data) in enumerate(steps):
            if i:
                time.sleep(STOP_TO_PWM_S)
            try:
                self.write(data)
                sent.append(name)
            except PORT_ERRORS as exc:
                skipped.append(f"{name} ({exc})")
        if sent:
            if self._drained(DRAIN_S):
                sent.append("drain")
            else:
                skipped.append(f"drain (output not gone after {DRAIN_S * 1000:.0f} ms)")
        with link._lock:
            link._stop_report = LidarStopReport(tuple(sent), tuple(skipped))
        if skipped:
            log.info("lidar: shutdown skipped %s", ", ".join(skipped))

    def _drained(self, timeout_s: float) -> bool:
        """Wait (bounded) until the port's output queue is empty; never ``tcdrain``."""
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                if not self.port.out_waiting:
                    return True
            except PORT_ERRORS:
                return False
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.005)
