"""Device emulators: the base board and the RPLidar A2 on pseudo-terminals, driven by a World.

Each emulator speaks its exact wire protocol (base-protocol.md, rplidar-protocol.md) on a pty
(:class:`~mikes.io.pty.PtyEndpoint`), so any serial client — the daemon's links, a pyserial
one-liner, minicom — can open ``emulator.path`` as if it were ``/dev/base`` or ``/dev/lidar``.
Both run one thread each and share one :class:`SimRobot`: the SIM helper's
:class:`~mikes.sim.world.World` advanced in (time-scaled) real time under a lock.

- :class:`BaseEmulator` parses host bytes with the codec's device-side
  :class:`~mikes.protocol.base.CommandParser`, applies each command to the world (firmware
  semantics live in the World), and sends a status line (:func:`~mikes.protocol.base.
  format_status`) every 20 ms of simulated time, unless paused with ``@-``.
- :class:`LidarEmulator` parses requests with the codec's device-side ``RequestParser`` and
  answers every request of the document (STOP, RESET with its banner ~0.7 s later, SCAN,
  FORCE_SCAN, EXPRESS_SCAN, GET_INFO, GET_HEALTH, GET_SAMPLERATE, GET_ACC_BOARD_FLAG,
  SET_MOTOR_PWM), then streams the world's samples at the device's byte rate: standard nodes at
  2 k samples/s (every other world sample, 10 kB/s) or legacy express capsules at 4 k samples/s
  (10.5 kB/s), both inside the 11.5 kB/s of 115200 baud. It answers only when the client has set
  the line to its baud (``baud``; a probe at another baud meets silence, as on the wire).

Unplug and re-plug: :meth:`unplug` closes the pty (a reading client sees the device vanish),
:meth:`replug` makes a new one and re-points ``link_path``; clients that must survive it open the
stable ``link_path``. The world keeps running meanwhile.

:func:`start_sim` builds the world from a :class:`~mikes.params.Config` and starts both emulators
(what ``mikes --sim`` and ``mikes sim both`` use).
"""

from __future__ import annotations

import collections
import dataclasses
import logging
import os
import tempfile
import termios
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from mikes.geometry import Pose
from mikes.io.pty import PtyEndpoint
from mikes.protocol import rplidar as rp
from mikes.protocol.base import CommandParser, format_status
from mikes.records import BaseCommand, LidarHealth, LidarInfo, LidarSampleRate, ResetCounters, Stop
from mikes.sim.lidar_model import WireEncoder
from mikes.sim.world import World

log = logging.getLogger(__name__)

STATUS_PERIOD_S = 0.02  # the firmware prints one status line per 20 ms loop
BOOT_US = 1_300_000  # micros() when a rebooted board prints its first line


class SimRobot:
    """One World advanced in real time (times ``time_scale``), shared by the emulators.

    ``now()`` is the simulated time the wall clock says it is; :meth:`advance` steps the world
    up to it. Emulator threads use the world only under :attr:`lock`.
    """

    def __init__(self, world: Any, time_scale: float = 1.0, clock=time.monotonic) -> None:
        self.world = world
        self.time_scale = float(time_scale)
        self._clock = clock
        self._wall0 = clock()
        self._t0 = float(world.t_s)
        self.lock = threading.RLock()

    def now(self) -> float:
        """Simulated seconds the wall clock has reached."""
        return self._t0 + (self._clock() - self._wall0) * self.time_scale

    def advance(self) -> float:
        """Step the world to :meth:`now` (at most 1 s at once); returns the world's time."""
        with self.lock:
            target = self.now()
            dt = target - self.world.t_s
            if dt > 1.0:  # far behind (a stalled process): do not replay the whole gap
                self._t0 -= dt - 1.0
                dt = 1.0
            if dt > 0:
                self.world.step(dt)
            return float(self.world.t_s)

    def apply(self, cmd: BaseCommand) -> None:
        """Give the world a base-board command."""
        with self.lock:
            self.world.apply(cmd)

    @property
    def true_pose(self) -> Pose:
        """Where the simulated robot really is."""
        with self.lock:
            return self.world.true_pose


class _PtyEmulator:
    """Thread + pty plumbing shared by both emulators (unplug, re-plug, close)."""

    name = "device"

    def __init__(self, robot: SimRobot, link_path: str | os.PathLike[str] | None) -> None:
        self.robot = robot
        self.pty = PtyEndpoint(link_path)
        self._want_open = True
        self._reset_on_replug = False
        self._stop = threading.Event()
        self._wake = threading.Event()
        self._thread: threading.Thread | None = None
        self._state_lock = threading.Lock()
        self._ack = threading.Condition(self._state_lock)
        self.plugged = True
        self.bytes_out = 0
        self.bytes_in = 0

    # ------------------------------------------------------------------------------------------
    @property
    def path(self) -> str:
        """What a client opens: the stable symlink if there is one, else the pty slave."""
        return self.pty.path

    @property
    def slave_path(self) -> str | None:
        """The current ``/dev/pts/N`` (changes on every re-plug)."""
        return self.pty.slave_path

    def start(self) -> _PtyEmulator:
        """Start serving (idempotent); returns self."""
        if self._thread is None:
            self._thread = threading.Thread(target=self._loop, name=f"{self.name}-emulator",
                                            daemon=True)
            self._thread.start()
        return self

    def request_stop(self) -> None:
        """Ask the thread to stop without waiting for it (:meth:`close` waits)."""
        self._stop.set()
        self._wake.set()

    def close(self, timeout_s: float = 3.0) -> bool:
        """Stop the thread (waiting at most ``timeout_s``), close the pty and remove the
        symlink; True when the thread has ended."""
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout_s)
        self.pty.destroy()
        return self._thread is None or not self._thread.is_alive()

    def __enter__(self) -> _PtyEmulator:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def unplug(self, timeout_s: float = 2.0) -> None:
        """Pull the USB cable: the pty closes, a client reading it sees the device go away."""
        self._set_plugged(False, timeout_s)

    def replug(self, reset: bool = False, timeout_s: float = 2.0) -> None:
        """Plug back in (a new pty, ``link_path`` re-pointed); ``reset``: the device rebooted."""
        self._reset_on_replug = reset
        self._set_plugged(True, timeout_s)

    def _set_plugged(self, plugged: bool, timeout_s: float) -> None:
        with self._ack:
            self._want_open = plugged
            self._wake.set()
            if self._thread is None or not self._thread.is_alive():
                self._reconcile()
                return
            self._ack.wait_for(lambda: self.plugged == plugged, timeout_s)

    def _reconcile(self) -> None:
        """Make the pty match the wanted state (emulator thread, or caller when not running)."""
        if self._want_open and not self.pty.is_open:
            self.pty.reopen()
            self.on_plug(self._reset_on_replug)
            log.info("%s emulator: plugged in at %s", self.name, self.pty.slave_path)
        elif not self._want_open and self.pty.is_open:
            self.pty.close()
            self.on_unplug()
            log.info("%s emulator: unplugged", self.name)
        self.plugged = self.pty.is_open
        self._ack.notify_all()

    def _loop(self) -> None:
        while not self._stop.is_set():
            with self._ack:
                if self._want_open != self.pty.is_open:
                    self._reconcile()
            if not self.pty.is_open:  # unplugged: the world goes on
                self.robot.advance()
                self._wake.wait(0.02)
                self._wake.clear()
                continue
            try:
                self.serve_once()
            except Exception:  # noqa: BLE001 - an emulator bug must not kill the thread silently
                log.exception("%s emulator: error; continuing", self.name)
                time.sleep(0.05)

    def write(self, data: bytes) -> None:
        """Send device bytes to the client (dropped when the tty is full, like a UART)."""
        self.bytes_out += self.pty.write(data)

    # -- hooks ----------------------------------------------------------------------------------
    def serve_once(self) -> None:  # pragma: no cover - overridden
        raise NotImplementedError

    def on_plug(self, reset: bool) -> None:
        """The device was (re)plugged in; ``reset``: it rebooted."""

    def on_unplug(self) -> None:
        """The device was unplugged."""


class BaseEmulator(_PtyEmulator):
    """The Arduino base board on a pty: commands in, a status line every 20 ms out.

    Parameters
    ----------
    robot:
        The shared simulated robot.
    link_path:
        Optional stable symlink to the pty (re-pointed on :meth:`replug`).
    firmware:
        Status-line variant to print (``current``, ``2017``, ``2016``).
    """

    name = "base"

    def __init__(self, robot: SimRobot, link_path: str | os.PathLike[str] | None = None, *,
                 firmware: str = "current") -> None:
        super().__init__(robot, link_path)
        self.firmware = firmware
        self._parser = CommandParser()
        self._parser_cls = CommandParser
        self._next_status_t = robot.now()
        self._clock_offset_us = 0  # subtracted from the world's board clock after a reboot
        self.commands: collections.deque[tuple[float, BaseCommand]] = collections.deque(
            maxlen=1000)
        #: when set, gets (``time.monotonic()`` of the read, command) for every command: when
        #: it reached the "board" (a consumer pops them; ``mikes sim --commands-log``)
        self.received: collections.deque[tuple[float, BaseCommand]] | None = None
        self.status_lines = 0

    @property
    def parser(self):
        """The device-side command parser (its counters: commands, malformed, ...)."""
        return self._parser

    def on_plug(self, reset: bool) -> None:
        self._parser = self._parser_cls()
        if reset:  # a reboot: motors stop, counters and micros() restart, status lines on
            with self.robot.lock:
                world = self.robot.world
                world.apply(Stop())
                world.apply(ResetCounters())
                world.status_enabled = True
                now_us = world.status().board_us
                self._clock_offset_us = (now_us - BOOT_US) % (1 << 32)
            log.info("base emulator: board rebooted")

    def serve_once(self) -> None:
        t = self.robot.advance()
        wait_s = max(0.0, (self._next_status_t - t) / self.robot.time_scale)
        if self.pty.wait_readable(min(wait_s, 0.02)):
            data = self.pty.read()
            if data:
                t_read = time.monotonic()
                self.bytes_in += len(data)
                for cmd in self._parser.feed(data):
                    self.commands.append((t, cmd))
                    if self.received is not None:
                        self.received.append((t_read, cmd))
                    try:
                        self.robot.apply(cmd)
                    except (TypeError, ValueError) as exc:
                        log.warning("base emulator: command %r refused: %s", cmd, exc)
        t = self.robot.advance()
        if t + 1e-6 >= self._next_status_t:
            self._next_status_t += STATUS_PERIOD_S
            if self._next_status_t < t - 0.2:  # far behind: skip, as the board would not queue
                self._next_status_t = t + STATUS_PERIOD_S
            with self.robot.lock:
                world = self.robot.world
                if not world.status_enabled:
                    return
                status = world.status(t)
            if status.board_us is not None and self._clock_offset_us:
                status = dataclasses.replace(
                    status, board_us=(status.board_us - self._clock_offset_us) % (1 << 32))

            self.write(format_status(status, self.firmware))
            self.status_lines += 1


class LidarEmulator(_PtyEmulator):
    """The RPLidar A2 on a pty: requests in, answers and scan data out at the real byte rate.

    Parameters
    ----------
    robot:
        The shared simulated robot (its world's lidar model gives the samples).
    link_path:
        Optional stable symlink to the pty (re-pointed on :meth:`replug`).
    baud:
        The unit's baud rate (115200 for an A2M8, 256000 for an A2M12); requests sent while
        the client's line is at another speed are ignored, as garbage on the wire would be.
    info:
        GET_INFO answer (default: an A2M8, firmware 1.24, hardware 5 — or 6 at 256000 baud).
    health:
        GET_HEALTH answer at power-up; ``health_after_reset`` is the answer after a RESET
        (default: good), so a protection stop can be cleared the SDK's way.
    pwm_supported:
        Answer GET_ACC_BOARD_FLAG with bit 0 (an A2 does); without it the motor always spins.
    express_supported:
        Answer EXPRESS_SCAN (when False it is ignored, as by old firmware).
    spinup_s:
        After the motor starts, how long samples are held back (a scan's descriptor comes at
        once, its samples only once the motor is stable).
    """

    name = "lidar"

    def __init__(
        self,
        robot: SimRobot,
        link_path: str | os.PathLike[str] | None = None,
        *,
        baud: int = 115200,
        info: Any = None,
        health: Any = None,
        health_after_reset: Any = None,
        pwm_supported: bool = True,
        express_supported: bool = True,
        spinup_s: float = 1.0,
        reset_delay_s: float = 0.7,
    ) -> None:
        super().__init__(robot, link_path)
        self.rp = rp
        self.baud = int(baud)
        self.info = info or LidarInfo(
            model=0x28, firmware_major=1, firmware_minor=24,
            hardware=6 if self.baud >= 256000 else 5,
            serial_hex="A2B8C7D6E5F40312A5B6C7D8E9F0A1B2",
        )
        self.initial_health = health or LidarHealth(0, 0)
        self.health_after_reset = health_after_reset or LidarHealth(0, 0)
        self.pwm_supported = pwm_supported
        self.express_supported = express_supported
        self.spinup_s = float(spinup_s)
        self.reset_delay_s = float(reset_delay_s)
        #: (simulated time, request name) of every request understood, oldest first
        self.requests: collections.deque[tuple[float, str]] = collections.deque(maxlen=1000)
        self.ignored_requests = 0
        self._power_up()

    def _power_up(self) -> None:
        """State after power-up (construction, re-plug): idle, motor off, first health."""
        self._parser = self.rp.RequestParser()
        self._wire = WireEncoder()
        self.health = self.initial_health
        self.mode = "idle"  # idle, standard, express, booting
        self.force = False
        self.pwm = 0
        self._motor_since: float | None = None if self.pwm_supported else -1e9
        self._boot_until = 0.0
        self._sampled_to = self.robot.now()

    @property
    def samples_sent(self) -> int:
        """Samples sent since power-up."""
        return self._wire.samples

    def on_plug(self, reset: bool) -> None:
        self._power_up()  # a USB lidar is powered by its cable: re-plugging power-cycles it

    def request_names(self) -> list[str]:
        """Names of the requests received so far, in order (``GET_INFO``, ``SCAN``, ...)."""
        return [name for _, name in self.requests]

    @property
    def motor_stable(self) -> bool:
        """The motor runs at speed (samples flow in a scan)."""
        return self._motor_since is not None and self.robot.now() >= (
            self._motor_since + self.spinup_s)

    # ------------------------------------------------------------------------------------------
    def _baud_ok(self) -> bool:
        speed = self.pty.line_speed()
        if speed is None:
            return True
        want = getattr(termios, f"B{self.baud}", None)
        if want is not None:
            return speed == want
        return speed not in _STANDARD_SPEEDS  # a custom rate (BOTHER), as pyserial sets 256000

    def serve_once(self) -> None:
        t = self.robot.advance()
        wait = 0.005 if self.mode in ("standard", "express") else 0.02
        if self.mode == "booting":
            wait = min(wait, max(0.0, (self._boot_until - t) / self.robot.time_scale))
        if self.pty.wait_readable(wait):
            data = self.pty.read()
            if data:
                self.bytes_in += len(data)
                if self._baud_ok():
                    for req in self._parser.feed(data):
                        self._handle(req, self.robot.now())
                else:
                    self.ignored_requests += 1
        t = self.robot.advance()
        if self.mode == "booting" and t >= self._boot_until:
            self.mode = "idle"
            self.write(self.rp.RESET_BANNER)
        elif self.mode in ("standard", "express"):
            self._stream(t)

    _NAMES = {
        0x25: "STOP", 0x40: "RESET", 0x20: "SCAN", 0x21: "FORCE_SCAN", 0x82: "EXPRESS_SCAN",
        0x50: "GET_INFO", 0x52: "GET_HEALTH", 0x59: "GET_SAMPLERATE",
        0xFF: "GET_ACC_BOARD_FLAG", 0xF0: "SET_MOTOR_PWM",
    }

    def _handle(self, req: Any, t: float) -> None:
        rp = self.rp
        name = self._NAMES.get(req.cmd, f"0x{req.cmd:02X}")
        self.requests.append((t, name))
        if self.mode == "booting":
            self.ignored_requests += 1
            return
        cmd = req.cmd
        scanning = self.mode in ("standard", "express")
        if cmd == rp.CMD_STOP:
            self.mode = "idle"
        elif cmd == rp.CMD_RESET:
            self.mode = "booting"
            self._boot_until = t + self.reset_delay_s
            self.health = self.health_after_reset
            self.pwm = 0
            self._motor_since = None if self.pwm_supported else -1e9
        elif cmd == rp.CMD_SET_MOTOR_PWM and len(req.payload) >= 2:
            pwm = min(int.from_bytes(req.payload[:2], "little"), rp.MOTOR_PWM_MAX)
            if self.pwm_supported:
                if pwm > 0 and (self.pwm == 0 or self._motor_since is None):
                    self._motor_since = t
                elif pwm == 0:
                    self._motor_since = None
            self.pwm = pwm
        elif scanning:
            self.ignored_requests += 1  # in a scan the device only listens for STOP/RESET/PWM
        elif cmd in (rp.CMD_SCAN, rp.CMD_FORCE_SCAN):
            self.write(rp.DESCRIPTOR_SCAN)
            self._begin_scan("standard", t, force=cmd == rp.CMD_FORCE_SCAN)
        elif cmd == rp.CMD_EXPRESS_SCAN:
            if not self.express_supported:
                self.ignored_requests += 1
                return
            self.write(rp.DESCRIPTOR_EXPRESS)
            self._begin_scan("express", t, force=False)
        elif cmd == rp.CMD_GET_INFO:
            self.write(rp.encode_info(self.info))
        elif cmd == rp.CMD_GET_HEALTH:
            self.write(rp.encode_health(self.health))
        elif cmd == rp.CMD_GET_SAMPLERATE:
            self.write(rp.encode_samplerate(LidarSampleRate(500, 250)))
        elif cmd == rp.CMD_GET_ACC_BOARD_FLAG:
            self.write(rp.encode_flags(1 if self.pwm_supported else 0))
        else:
            self.ignored_requests += 1

    def _begin_scan(self, mode: str, t: float, force: bool) -> None:
        self.mode = mode
        self.force = force
        self._sampled_to = t
        self._wire.begin(mode)  # waits for a revolution start before the first sample

    def _stream(self, t: float) -> None:
        """Send the samples the world measured since the last call (at the device's rate)."""
        t0 = self._sampled_to
        if t - t0 > 0.3:  # far behind (stalled): skip ahead rather than burst
            t0 = t - 0.02
        self._sampled_to = t
        if not (self.force or self.motor_stable):
            return
        with self.robot.lock:
            s = self.robot.world.scan_samples(t0, t)
        if len(s) == 0:
            return
        data = self._wire.encode(s)
        if data is None:
            return
        self.write(data)


_STANDARD_SPEEDS = frozenset(
    getattr(termios, f"B{b}") for b in (
        50, 75, 110, 134, 150, 200, 300, 600, 1200, 1800, 2400, 4800, 9600, 19200, 38400, 57600,
        115200, 230400, 460800, 500000, 576000, 921600, 1000000, 1152000, 1500000, 2000000,
        2500000, 3000000, 3500000, 4000000)
    if hasattr(termios, f"B{b}")
)


# --------------------------------------------------------------------------------------------
# Both emulators around one world


class SimSession:
    """A running simulator: one world, a base-board and a lidar emulator (a context manager).

    ``base_path`` / ``lidar_path`` are what the links open (stable symlinks when given).
    """

    def __init__(self, robot: SimRobot, base: BaseEmulator | None,
                 lidar: LidarEmulator | None, tmpdir: tempfile.TemporaryDirectory | None = None
                 ) -> None:
        self.robot = robot
        self.base = base
        self.lidar = lidar
        self._tmpdir = tmpdir

    @property
    def base_path(self) -> str | None:
        """Device path of the base-board emulator."""
        return self.base.path if self.base is not None else None

    @property
    def lidar_path(self) -> str | None:
        """Device path of the lidar emulator."""
        return self.lidar.path if self.lidar is not None else None

    def link_params(self, config: Any) -> tuple[Any, Any]:
        """``config.base`` and ``config.lidar`` pointed at the emulators (for the links)."""
        base = config.base
        lidar = config.lidar
        if self.base is not None:
            base = dataclasses.replace(base, device=self.base_path)
        if self.lidar is not None:
            lidar = dataclasses.replace(lidar, device=self.lidar_path,
                                        bauds=[self.lidar.baud, *[b for b in lidar.bauds
                                                                  if b != self.lidar.baud]])
        return base, lidar

    def close(self, timeout_s: float | None = None) -> bool:
        """Stop both emulators and remove their device links; with ``timeout_s``, waiting at
        most that long for both threads in all. True when both have ended."""
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        ended = True
        for emu in (self.base, self.lidar):
            if emu is not None:
                emu.request_stop()  # both stop at once; then each is waited for
        for emu in (self.base, self.lidar):
            if emu is not None:
                left = 3.0 if deadline is None else max(0.0, deadline - time.monotonic())
                ended = emu.close(left) and ended
        if self._tmpdir is not None:
            self._tmpdir.cleanup()
            self._tmpdir = None
        return ended

    def __enter__(self) -> SimSession:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def make_world(config: Any, *, pose: Pose | None = None, bmap: Any = None,
               scenario: Any = None, seed: int | None = None) -> Any:
    """The World of ``config``: its map (or ``bmap``), start pose, scenario and seed."""
    if bmap is None:
        from mikes.mapmodel import load_map

        bmap = load_map(config.map.path, config.map, config.robot)
    if pose is None:
        sp = config.start_pose
        pose = Pose.from_deg(sp.x_mm, sp.y_mm, sp.heading_deg)
    rng = np.random.default_rng(config.seed if seed is None else seed)
    return World(bmap, config.simulator, config.robot, rng, pose, scenario)


def start_sim(
    config: Any,
    *,
    devices: tuple[str, ...] = ("base", "lidar"),
    link_dir: str | os.PathLike[str] | None = None,
    base_link: str | os.PathLike[str] | None = None,
    lidar_link: str | os.PathLike[str] | None = None,
    pose: Pose | None = None,
    bmap: Any = None,
    scenario: Any = None,
    world: Any = None,
    lidar_options: dict[str, Any] | None = None,
    stable_links: bool = True,
) -> SimSession:
    """Build the world of ``config`` and start the emulators named in ``devices``.

    The devices get stable symlinks: ``base_link`` / ``lidar_link`` if given, else ``base`` and
    ``lidar`` in ``link_dir`` (default: a fresh temporary directory, removed on close); with
    ``stable_links=False`` and no explicit link, the bare ``/dev/pts/N`` is served. Point the
    links at them with :meth:`SimSession.link_params`.
    """
    tmp = None
    if stable_links and link_dir is None and (("base" in devices and base_link is None)
                             or ("lidar" in devices and lidar_link is None)):
        tmp = tempfile.TemporaryDirectory(prefix="mikes-sim-")
        link_dir = tmp.name
    if base_link is None and link_dir is not None:
        base_link = Path(link_dir) / "base"
    if lidar_link is None and link_dir is not None:
        lidar_link = Path(link_dir) / "lidar"
    if world is None:
        world = make_world(config, pose=pose, bmap=bmap, scenario=scenario)
    robot = SimRobot(world, config.simulator.time_scale)
    base = lidar = None
    try:
        if "base" in devices:
            base = BaseEmulator(robot, base_link, firmware=config.base.firmware).start()
        if "lidar" in devices:
            lidar = LidarEmulator(robot, lidar_link, **(lidar_options or {})).start()
    except BaseException:
        for emu in (base, lidar):
            if emu is not None:
                emu.close()
        if tmp is not None:
            tmp.cleanup()
        raise
    return SimSession(robot, base, lidar, tmp)
