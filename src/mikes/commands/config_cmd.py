"""mikes config: print the default config, check a config file, or make a web token.

mikes config check FILE reads the whole file and lists every problem (one line each: the
file, the key and what is wrong), then loads the map that map.path names (found as the daemon
finds it). It prints FILE: ok and exits 0 only when all of it is usable; otherwise exit 2.
mikes config token prints a fresh random web.token.
"""

from __future__ import annotations

import argparse
import sys

from mikes.commands import plain


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("config", help="print the default config, check a config file, make a "
                       "web token", description=plain(__doc__),
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    s = p.add_subparsers(dest="config_command", required=True, metavar="ACTION")
    s.add_parser("defaults", help="print every key at its default, commented (YAML)")
    c = s.add_parser("check", help="list every problem of a config file and load its map")
    c.add_argument("path", help="config file")
    s.add_parser("token", help="print a fresh random web.token (for installing by hand)",
                 description="Print a fresh random token for web.token (secrets.token_urlsafe, "
                 "32 characters). Put it in the config readable only by root and the mikes "
                 "group: web.token must not be the default and must have at least 16 "
                 "characters when web.host is not the loopback interface.")
    p.set_defaults(func=run)


def check(path: str) -> tuple[list[str], str | None]:
    """Every problem of the config file ``path`` and of the map it names; and a summary of the
    map when it loaded."""
    from mikes.config import check_config
    from mikes.errors import MikesError
    from mikes.mapmodel import load_map, resolve_map_path

    config, problems = check_config(path)
    try:
        map_path = resolve_map_path(config.map.path, path)
        bmap = load_map(map_path, config.map, config.robot)
    except MikesError as exc:
        return [*problems, f"{path}: map.path: {exc}"], None
    return problems, (f"map {map_path}: {len(bmap.doors)} doors, {bmap.grid.cols}×"
                      f"{bmap.grid.rows} cells")


def run(args: argparse.Namespace) -> int:
    from mikes.config import dump_defaults

    if args.config_command == "defaults":
        print(dump_defaults(), end="")
        return 0
    if args.config_command == "token":
        from mikes.webtoken import new_token

        print(new_token())
        return 0
    problems, summary = check(args.path)
    if problems:
        for line in problems:
            print(f"mikes: {line}", file=sys.stderr)
        return 2
    print(f"{args.path}: ok ({summary})")
    return 0
