"""``mikes config``: print the default config, check a config file, or make a web token."""

from __future__ import annotations

import argparse


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("config", help="print the default config, check a config file, make a "
                       "web token")
    s = p.add_subparsers(dest="config_command", required=True, metavar="ACTION")
    s.add_parser("defaults", help="print every key at its default, commented (YAML)")
    c = s.add_parser("check", help="load a config file and report the first problem")
    c.add_argument("path", help="config file")
    s.add_parser("token", help="print a fresh random web.token (for installing by hand)",
                 description="Print a fresh random token for web.token (secrets.token_urlsafe, "
                 "32 characters). Put it in the config readable only by root and the mikes "
                 "group: web.token must not be the default and must have at least 16 "
                 "characters when web.host is not the loopback interface.")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from mikes.config import dump_defaults, load_config

    if args.config_command == "defaults":
        print(dump_defaults(), end="")
        return 0
    if args.config_command == "token":
        from mikes.webtoken import new_token

        print(new_token())
        return 0
    load_config(args.path)
    print(f"{args.path}: ok")
    return 0
