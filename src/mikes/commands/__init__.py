"""Subcommands of ``mikes``: one module each, with ``register(subparsers)``.

The modules import only the standard library at the top (``mikes --help`` must not pay for
numpy and scipy); what a command needs it imports when it runs.
"""

from __future__ import annotations

import argparse
import importlib
import re
from collections.abc import Callable

#: A value that starts with a minus but is numbers joined by commas (``-11000,21000``,
#: ``-3.5,2,90``): a point or pose in a map whose world frame has negative coordinates (a ROS
#: map's), not an option. argparse's own pattern takes only a single negative number.
NEGATIVE_VALUES = re.compile(r"^-\d*\.?\d+(?:[eE][-+]?\d+)?(?:,\s*-?\d*\.?\d+(?:[eE][-+]?\d+)?)*$")

CONFIG_HELP = ("config file (default: the first of ./config/mikes.yaml, "
               "~/.config/mikes/mikes.yaml, /etc/mikes/mikes.yaml; else the built-in defaults)")


class LazyParser(argparse.ArgumentParser):
    """An argument parser whose arguments may be added on first use (``populate``).

    Every parser of the command line is one: each takes ``--config`` (so it may come before or
    after the command; a value after the command wins), and a registry entry's arguments come
    from its module, imported only when that entry is parsed or its help is shown.
    """

    def __init__(self, *args, populate: Callable[[argparse.ArgumentParser], None] | None = None,
                 top_level: bool = False, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = NEGATIVE_VALUES  # --from -11000,21000 is a value
        self._populate = populate
        self.add_argument("--config", metavar="PATH", help=CONFIG_HELP,
                          **({} if top_level else {"default": argparse.SUPPRESS}))

    def _ensure(self) -> None:
        populate, self._populate = self._populate, None
        if populate is not None:
            populate(self)

    def parse_known_args(self, args=None, namespace=None):
        self._ensure()
        return super().parse_known_args(args, namespace)

    def format_help(self) -> str:
        self._ensure()
        return super().format_help()

    def format_usage(self) -> str:
        self._ensure()
        return super().format_usage()


_ROLE = re.compile(r":[a-z]+:`(~?)([^`]+)`")
_LITERAL = re.compile(r"``([^`]+)``")


def plain(text: str) -> str:
    """Help text without reStructuredText markup: ``:mod:`a.b``` → ``a.b``, ````x```` → ``x``
    (a ``~`` role keeps only the last name), ``::`` at a line end → ``:``."""
    text = _ROLE.sub(lambda m: m.group(2).rsplit(".", 1)[-1] if m.group(1) else m.group(2),
                     text)
    text = _LITERAL.sub(r"\1", text)
    return re.sub(r"::$", ":", text, flags=re.MULTILINE)


def register_registry(
    sub: argparse._SubParsersAction,
    command: str,
    help_text: str,
    registry: dict[str, tuple[str, str]],
    kind: str,
    out_default: str | None = None,
) -> None:
    """Add ``mikes COMMAND NAME`` with one sub-parser per registry entry.

    Each entry names a module with ``add_arguments(parser)`` and ``run(args, config)``; the
    module is imported when its entry is used. A module not yet written makes its entry fail
    with a clear message rather than hide the others.
    """
    p = sub.add_parser(command, help=help_text, description=help_text)
    s = p.add_subparsers(dest="entry", required=True, metavar="NAME")
    for name, (module_name, description) in registry.items():
        s.add_parser(name, help=description, description=description,
                     populate=_populate(name, module_name, kind, out_default))


def _populate(name: str, module_name: str, kind: str, out_default: str | None):
    def populate(e: argparse.ArgumentParser) -> None:
        if out_default is not None:
            e.add_argument("--out", default=out_default, help="directory for the PNGs")
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as exc:
            if exc.name != module_name:
                raise
            e.set_defaults(func=_missing(f"{kind} {name} is not built yet ({module_name})"))
            return
        module.add_arguments(e)
        e.set_defaults(func=_runner(module))

    return populate


def _runner(module):
    def run(args: argparse.Namespace) -> int:
        from mikes.config import load_args_config

        config = _with_found_map(load_args_config(args), args)
        if getattr(args, "out", None) is not None:
            from mikes.paths import check_output_dir

            # checked, not made: a command that fails on its input leaves nothing behind
            check_output_dir(args.out, "--out")
        return int(module.run(args, config) or 0)

    return run


def _with_found_map(config, args: argparse.Namespace):
    """``config`` with ``map.path`` found as the daemon finds it (as given, next to the config
    file, else among the bundled files), so that every experiment and benchmark runs from any
    folder; left as it is when not found (the command's own load then names the file)."""
    import dataclasses

    from mikes.config import find_config
    from mikes.mapmodel import MapError, resolve_map_path

    try:
        path = resolve_map_path(config.map.path, find_config(getattr(args, "config", None)))
    except MapError:
        return config
    return dataclasses.replace(config, map=dataclasses.replace(config.map,
                                                                path=str(path.absolute())))


def _missing(message: str):
    def run(args: argparse.Namespace) -> int:
        from mikes.errors import MikesError

        raise MikesError(message)

    return run
