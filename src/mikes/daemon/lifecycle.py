"""The daemon process's life: configuration, signals, the watchdog, the exit status.

Signals only wake the main thread. SIGINT and SIGTERM get a Python handler that does nothing
(:func:`wake_only`); what matters is :func:`signal.set_wakeup_fd`: the interpreter's C-level
handler writes the signal's number to a pipe, from whichever thread the kernel chose, and the
main thread waits on that pipe with a selector. No lock, no I/O, no log line runs in a handler.

The base link's writer asks :meth:`SignalPipe.pending` before each motion write, so no motion
command goes out between the signal and the moment the main thread (which a loaded machine may
schedule late) closes the gate. On the first signal (or a quit key, or a dead module thread) the
main thread closes the motor gate (``@S`` goes out first), starts the :class:`Watchdog` and
shuts the daemon down in order, each step bounded (:data:`mikes.daemon.core.SHUTDOWN_STEPS_S`).
The watchdog guarantees the promise: if the orderly path has not finished :data:`WATCHDOG_S`
after the request, it writes every thread's stack to the log and ends the process with
:data:`EXIT_WATCHDOG`. A second signal only hurries the exit (the steps that do not talk to a
device stop waiting). SIGUSR1 dumps every stack (faulthandler, C level). The normal path returns
the exit status; nothing calls ``os._exit`` on it.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import faulthandler
import gc
import logging
import os
import select
import selectors
import signal
import sys
import threading
import time
import traceback
from typing import Any

from mikes.config import find_config, load_args_config
from mikes.daemon.core import Daemon
from mikes.errors import MikesError
from mikes.logs import setup_logging
from mikes.mapmodel import resolve_map_path
from mikes.params import Config
from mikes.paths import output_dir

log = logging.getLogger(__name__)

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)
EXIT_PROMISE_S = 2.0  # the process is gone this long after the exit request
WATCHDOG_S = 1.75  # the watchdog ends it then: the stack dump and the exit fit in the rest
DUMP_BOUND_S = 0.15  # the stack dump may take this long before the exit goes ahead anyway
EXIT_WATCHDOG = 3  # exit status when the watchdog had to end the process
POLL_S = 0.05  # the main thread looks at exit requests (quit key, dead thread) this often


def with_resolved_outputs(config: Config) -> Config:
    """``config`` with ``log_dir`` and ``render.output_dir`` as absolute folders: as configured,
    else in the per-user state folder (:mod:`mikes.paths`), never the current folder by
    default."""
    from mikes.paths import log_dir, pictures_dir

    render = dataclasses.replace(config.render,
                                 output_dir=str(pictures_dir(config.render.output_dir).absolute()))
    return dataclasses.replace(config, log_dir=str(log_dir(config.log_dir).absolute()),
                               render=render)


def with_resolved_map(config: Config, config_arg: str | None) -> Config:
    """``config`` with ``map.path`` made absolute: as given, else next to the config file."""
    path = resolve_map_path(config.map.path, find_config(config_arg))
    return dataclasses.replace(config, map=dataclasses.replace(config.map,
                                                                path=str(path.absolute())))


def wake_only(_signum: int, _frame: Any) -> None:
    """The Python handler of SIGINT/SIGTERM: nothing. The C handler has already written the
    signal's number to the wakeup pipe (:class:`SignalPipe`); the main thread acts on it."""


class SignalPipe:
    """SIGINT/SIGTERM as bytes on a pipe (``signal.set_wakeup_fd``), waited for with a selector.

    :meth:`install` and :meth:`uninstall` run in the main thread; :meth:`wait` may run in any
    one thread at a time (the main thread, then the watchdog).
    """

    def __init__(self) -> None:
        self._r = self._w = -1
        self._old_fd = -1
        self._old_handlers: dict[int, Any] = {}
        self._selector: selectors.BaseSelector | None = None
        self._seen = False

    def install(self) -> None:
        self._r, self._w = os.pipe()
        os.set_blocking(self._r, False)
        os.set_blocking(self._w, False)
        self._selector = selectors.DefaultSelector()
        self._selector.register(self._r, selectors.EVENT_READ)
        self._old_fd = signal.set_wakeup_fd(self._w, warn_on_full_buffer=False)
        self._old_handlers = {s: signal.getsignal(s) for s in STOP_SIGNALS}
        for s in STOP_SIGNALS:
            signal.signal(s, wake_only)

    def wait(self, timeout_s: float) -> int | None:
        """The next SIGINT/SIGTERM within ``timeout_s`` (its number), else None."""
        if self._selector is None or not self._selector.select(max(0.0, timeout_s)):
            return None
        try:
            data = os.read(self._r, 64)
        except BlockingIOError:
            return None
        for b in data:
            if b in STOP_SIGNALS:
                self._seen = True
                return int(b)
        return None

    def pending(self) -> bool:
        """A stop signal has arrived (read or still in the pipe); any thread, no waiting."""
        if self._seen:
            return True
        try:
            return bool(select.select([self._r], [], [], 0)[0])
        except (OSError, ValueError):  # uninstalled
            return False

    def uninstall(self) -> None:
        """Put the previous handlers and wakeup fd back (signals pending in the pipe are
        dropped)."""
        for s, old in self._old_handlers.items():
            signal.signal(s, old)
        signal.set_wakeup_fd(self._old_fd)
        if self._selector is not None:
            self._selector.close()
            self._selector = None
        for fd in (self._r, self._w):
            with contextlib.suppress(OSError):
                os.close(fd)
        self._r = self._w = -1


class Watchdog(threading.Thread):
    """Ends the process at ``deadline_s`` (monotonic) unless :attr:`done` is set first; a
    signal meanwhile (read from ``signals``) sets :attr:`hurry`."""

    def __init__(self, deadline_s: float, signals: SignalPipe | None = None) -> None:
        super().__init__(name="watchdog", daemon=True)
        self.deadline_s = deadline_s
        self.signals = signals
        self.done = threading.Event()
        self.hurry = threading.Event()

    def run(self) -> None:
        while not self.done.is_set():
            left = self.deadline_s - time.monotonic()
            if left <= 0:
                self._expire()
                return
            step = min(left, POLL_S)
            if self.signals is not None:
                signum = self.signals.wait(step)
                if signum is not None and not self.hurry.is_set():
                    self.hurry.set()
                    log.warning("%s again: hurrying the exit", signal.Signals(signum).name)
            else:
                self.done.wait(step)

    def _expire(self) -> None:
        """Every stack to the log (bounded: a stuck log handler cannot hold the exit), exit."""
        dump = threading.Thread(target=_log_stacks, name="watchdog-dump", daemon=True)
        dump.start()
        dump.join(DUMP_BOUND_S)
        with contextlib.suppress(Exception):
            sys.stderr.flush()
        os._exit(EXIT_WATCHDOG)  # the abnormal path: the orderly one hung


def _log_stacks() -> None:
    names = {t.ident: t.name for t in threading.enumerate()}
    parts = []
    for ident, frame in sys._current_frames().items():
        stack = "".join(traceback.format_stack(frame))
        parts.append(f"Thread {names.get(ident, ident)}:\n{stack}")
    log.critical("watchdog: the shutdown did not finish within %.2f s; exit status %d; "
                 "stacks:\n%s", WATCHDOG_S, EXIT_WATCHDOG, "\n".join(parts))
    for handler in logging.getLogger().handlers:
        with contextlib.suppress(Exception):
            handler.flush()


def wait_for_exit(daemon: Daemon, signals: SignalPipe) -> None:
    """Block until a signal, a quit key or a dead module thread asks to exit."""
    while True:
        signum = signals.wait(POLL_S)
        if signum is not None:
            if daemon.motors is not None:
                daemon.motors.shutdown()  # @S before anything else, even the log line
            daemon.state.request_exit(0, f"signal {signal.Signals(signum).name}")
            return
        if daemon.state.exit_requested.is_set():
            return
        daemon.check_threads()


def run_daemon(args: argparse.Namespace) -> int:
    """``mikes`` / ``mikes autostart``: run until SIGINT/SIGTERM; the exit status."""
    signals = SignalPipe()
    signals.install()  # first: a signal during the start is an orderly stop too
    try:
        return _configured(args, signals)
    finally:
        signals.uninstall()


def _configured(args: argparse.Namespace, signals: SignalPipe) -> int:
    config = with_resolved_outputs(load_args_config(args))
    setup_logging(config.log_dir, debug=config.print_debug_logs,
                  console_all=config.print_all_logs_to_console)
    if getattr(args, "autostart", False) and not config.autostart:
        log.info("autostart: disabled in the config (autostart: false); not starting")
        return 0
    try:
        return _run(args, config, signals)
    except MikesError as exc:  # the log holds why the start failed; the console gets one line
        log.error("cannot run: %s", exc, extra={"file_only": True})
        raise


def _run(args: argparse.Namespace, config: Config, signals: SignalPipe) -> int:
    config = with_resolved_map(config, getattr(args, "config", None))
    if config.show_gui:
        output_dir(config.render.output_dir, "render.output_dir")
    sim = bool(getattr(args, "sim", False) or config.sim)
    teleop = bool(getattr(args, "teleop", False) or config.teleop)
    daemon = Daemon(config, sim=sim, teleop=teleop)
    goals = getattr(args, "goal", None)
    if goals:
        daemon.backend.set_goals(goals)  # an unknown door stops here, before anything starts
    faulthandler.enable()  # a crash in a C extension still leaves its stacks in the journal
    faulthandler.register(signal.SIGUSR1, all_threads=True)  # `kill -USR1`: every stack
    daemon.motion_veto = signals.pending  # the writer drops motion once a signal is in
    watchdog = None
    try:
        daemon.start()
        wait_for_exit(daemon, signals)
        if daemon.motors is not None:
            daemon.motors.shutdown()
        watchdog = Watchdog(time.monotonic() + WATCHDOG_S, signals)
        watchdog.start()
        log.info("stopping: %s", daemon.state.exit_reason)
        daemon.shutdown(watchdog.hurry)
    finally:
        if watchdog is None:  # start() failed: the bounded shutdown still runs, watched
            watchdog = Watchdog(time.monotonic() + WATCHDOG_S)
            watchdog.start()
            daemon.shutdown(watchdog.hurry)
        watchdog.done.set()
        watchdog.join(POLL_S * 2)
    code = daemon.state.exit_code
    lingering = daemon.lingering_threads()
    if lingering:  # daemon threads in a bounded wait or a blocking read: they end with us
        log.info("leaving %d threads behind: %s", len(lingering), ", ".join(lingering))
    log.info("exit status %d", code)
    # The heap (map, planner tables, particles) is freed at exit anyway: spare the interpreter's
    # final collections the walk over it, which can take seconds on a loaded 2-core machine.
    gc.freeze()
    return code
