"""The daemon process's life: configuration, signals, the wait, the exit status.

SIGINT/SIGTERM stop the motors at once and then shut the daemon down in order; SIGUSR1 dumps
every thread's stack (faulthandler).
"""

from __future__ import annotations

import argparse
import dataclasses
import faulthandler
import logging
import os
import signal
import sys
from typing import Any

from mikes.config import find_config, load_args_config
from mikes.daemon.core import Daemon
from mikes.logs import setup_logging
from mikes.mapmodel import resolve_map_path
from mikes.params import Config

log = logging.getLogger(__name__)


def with_resolved_map(config: Config, config_arg: str | None) -> Config:
    """``config`` with ``map.path`` made absolute: as given, else next to the config file."""
    path = resolve_map_path(config.map.path, find_config(config_arg))
    return dataclasses.replace(config, map=dataclasses.replace(config.map,
                                                                path=str(path.absolute())))


def _signal_handler(daemon: Daemon):
    def on_signal(signum: int, _frame: Any) -> None:
        """SIGINT/SIGTERM: motors stop at once (in the handler), then an orderly exit."""
        if daemon.motors is not None:
            daemon.motors.shutdown()
        if daemon.teleop_thread is not None:
            daemon.teleop_thread.terminal.restore()
        daemon.state.request_exit(0, f"signal {signal.Signals(signum).name}")

    return on_signal


def run_daemon(args: argparse.Namespace) -> int:
    """``mikes`` / ``mikes autostart``: run until SIGINT/SIGTERM; the exit status."""
    config = load_args_config(args)
    setup_logging(config.log_dir, debug=config.print_debug_logs,
                  console_all=config.print_all_logs_to_console)
    if getattr(args, "autostart", False) and not config.autostart:
        log.info("autostart: disabled in the config (autostart: false); not starting")
        return 0
    config = with_resolved_map(config, getattr(args, "config", None))
    sim = bool(getattr(args, "sim", False) or config.sim)
    teleop = bool(getattr(args, "teleop", False) or config.teleop)
    daemon = Daemon(config, sim=sim, teleop=teleop)
    goals = getattr(args, "goal", None)
    if goals:
        daemon.backend.set_goals(goals)  # an unknown door stops here, before anything starts
    faulthandler.enable()  # a crash in a C extension still leaves its stacks in the journal
    faulthandler.register(signal.SIGUSR1, all_threads=True)  # `kill -USR1`: every stack
    previous = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    handler = _signal_handler(daemon)
    for s in previous:
        signal.signal(s, handler)
    try:
        daemon.start()
        daemon.wait()
    finally:
        daemon.shutdown()
        for s, old in previous.items():
            signal.signal(s, old)
    code = daemon.state.exit_code
    log.info("exit status %d", code)
    lingering = daemon.lingering_threads()
    if lingering:
        # A thread still inside a C extension (cairo, numpy, a serial read) while the
        # interpreter tears itself down can crash the exit; the motors are stopped and the
        # lidar is off by now, so leave without the teardown.
        log.info("leaving %d threads behind: %s", len(lingering), ", ".join(lingering))
        logging.shutdown()
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    return code
