"""``mikes config``: print the default config, or check a config file."""

from __future__ import annotations

import argparse


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("config", help="print the default config or check a config file")
    s = p.add_subparsers(dest="config_command", required=True, metavar="ACTION")
    s.add_parser("defaults", help="print every key at its default, commented (YAML)")
    c = s.add_parser("check", help="load a config file and report the first problem")
    c.add_argument("path", help="config file")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from mikes.config import dump_defaults, load_config

    if args.config_command == "defaults":
        print(dump_defaults(), end="")
        return 0
    load_config(args.path)
    print(f"{args.path}: ok")
    return 0
