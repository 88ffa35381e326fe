"""The ``mikes`` command: the daemon when called alone, tools as subcommands.

Each subcommand lives in its own module under mikes.commands with ``register(sub)`` (adds its
parser and sets ``func``). The modules import nothing heavy at the top, and the parsers of
registry entries (``mikes bench NAME``, ``mikes experiment NAME``) are filled in only when used,
so ``mikes --help`` starts no numpy or scipy. A MikesError escaping a command is a bad input: one
line on stderr, exit status 2, no traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from mikes.commands import LazyParser, plain
from mikes.errors import MikesError

#: Subcommand modules, in the order ``mikes --help`` lists them (after ``autostart``).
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

DESCRIPTION = """\
Mikeš delivery robot. Alone, mikes runs the robot daemon (links, localization, planning,
driving, pictures, web page) until SIGINT or SIGTERM; with a command, a tool. A bad input
gives one line on stderr and exit status 2."""

AUTOSTART_HELP = ("run the daemon only if the config's autostart is true (the systemd unit "
                  "runs this at boot); exit 0 at once otherwise")


def add_daemon_options(parser: argparse.ArgumentParser, top: bool) -> None:
    """``--sim``, ``--teleop``, ``--goal``: at the top level and after ``autostart`` (where a
    value given before the command is kept unless repeated after it)."""
    keep = {} if top else {"default": argparse.SUPPRESS}
    parser.add_argument("--sim", action="store_true", help="run against the built-in simulator",
                        **keep)
    parser.add_argument("--teleop", action="store_true", help="drive with the keyboard", **keep)
    parser.add_argument("--goal", action="append", metavar="DOOR",
                        help="deliver to DOOR right away (repeat for stops in order)", **keep)


def build_parser() -> argparse.ArgumentParser:
    """The whole command line: daemon options at the top, tools as subcommands."""
    parser = LazyParser(prog="mikes", description=plain(DESCRIPTION), top_level=True,
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    add_daemon_options(parser, top=True)
    parser.add_argument("--version", action="version", version="mikes 0.1.0")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=LazyParser)
    auto = sub.add_parser("autostart", help=AUTOSTART_HELP, description=AUTOSTART_HELP)
    add_daemon_options(auto, top=False)
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def __getattr__(name: str):
    """``mikes.cli.load_args_config`` is :func:`mikes.config.load_args_config` (imported on
    use: the config module loads yaml, which ``mikes --help`` does not need)."""
    if name == "load_args_config":
        from mikes.config import load_args_config

        return load_args_config
    raise AttributeError(name)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the console script; returns the exit status."""
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    args.autostart = args.command == "autostart"
    try:
        if args.command in (None, "autostart"):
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

