"""Subcommands of ``mikes``: one module each, with ``register(subparsers)``."""

from __future__ import annotations

import argparse
import importlib


def register_registry(
    sub: argparse._SubParsersAction,
    command: str,
    help_text: str,
    registry: dict[str, tuple[str, str]],
    kind: str,
    out_default: str | None = None,
) -> None:
    """Add ``mikes COMMAND NAME`` with one sub-parser per registry entry.

    Each entry names a module with ``add_arguments(parser)`` and ``run(args, config)``; a module
    not yet written makes its entry fail with a clear message rather than hide the others.
    """
    p = sub.add_parser(command, help=help_text)
    s = p.add_subparsers(dest="entry", required=True, metavar="NAME")
    for name, (module_name, description) in registry.items():
        e = s.add_parser(name, help=description, description=description)
        if out_default is not None:
            e.add_argument("--out", default=out_default, help="directory for the PNGs")
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as exc:
            if exc.name != module_name:
                raise
            e.set_defaults(func=_missing(f"{kind} {name} is not built yet ({module_name})"))
            continue
        module.add_arguments(e)
        e.set_defaults(func=_runner(module))


def _runner(module):
    def run(args: argparse.Namespace) -> int:
        from mikes.config import load_args_config

        return int(module.run(args, load_args_config(args)) or 0)

    return run


def _missing(message: str):
    def run(args: argparse.Namespace) -> int:
        from mikes.errors import MikesError

        raise MikesError(message)

    return run
