"""The ``mikes`` command: the daemon when called alone, tools as subcommands.

Each subcommand lives in its own module under :mod:`mikes.commands` with ``register(sub)``
(adds its parser and sets ``func``). A :class:`~mikes.errors.MikesError` escaping a command is a
bad input: one line on stderr, exit status 2, no traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from mikes.config import load_args_config
from mikes.errors import MikesError

__all__ = ["COMMAND_MODULES", "build_parser", "load_args_config", "main"]

#: Subcommand modules, in the order ``mikes --help`` lists them.
COMMAND_MODULES = (
    "mikes.commands.map_cmd",
    "mikes.commands.plan_cmd",
    "mikes.commands.odometry_cmd",
    "mikes.commands.experiment_cmd",
    "mikes.commands.bench_cmd",
    "mikes.commands.sim_cmd",
    "mikes.commands.record_cmd",
    "mikes.commands.config_cmd",
)


def build_parser() -> argparse.ArgumentParser:
    """The whole command line: daemon options at the top, tools as subcommands."""
    parser = argparse.ArgumentParser(
        prog="mikes",
        description="Mikeš delivery robot. Alone: run the robot daemon. With a subcommand: a tool.",
    )
    parser.add_argument("--config", metavar="PATH", help="config file (default: search order "
                        "./config/mikes.yaml, ~/.config/mikes/mikes.yaml, /etc/mikes/mikes.yaml)")
    parser.add_argument("--sim", action="store_true", help="run against the built-in simulator")
    parser.add_argument("--teleop", action="store_true", help="drive with the keyboard")
    parser.add_argument("--goal", action="append", metavar="DOOR",
                        help="daemon: deliver to DOOR right away (repeat for stops in order)")
    parser.add_argument("--version", action="version", version="mikes 0.1.0")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        module = importlib.import_module(name)
        module.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the console script; returns the exit status."""
    argv = list(sys.argv[1:] if argv is None else argv)
    autostart = bool(argv) and argv[0] == "autostart"
    if autostart:
        argv = argv[1:]
    parser = build_parser()
    args = parser.parse_args(argv)
    args.autostart = autostart
    try:
        if args.command is None:
            from mikes.daemon.lifecycle import run_daemon  # the daemon's imports: only when run

            return run_daemon(args)
        return int(args.func(args) or 0)
    except MikesError as exc:
        print(f"mikes: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:
        return 0

