"""``mikes odometry --ticks "L,R L,R …"``: the thesis's experiment 6.1.1 printout.

Starts at x = 0, y = 0, heading 0 and prints one line per tick step,
``N. pose x y heading: X Y H`` (N from 0, x and y in mm, heading in degrees clockwise from map up,
two decimals).
"""

from __future__ import annotations

import argparse

from mikes.commands import plain


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("odometry", help="integrate tick steps and print the pose after each",
                       description=plain(__doc__),
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--ticks", help='tick increments "L,R L,R ..." (default: the thesis\'s '
                   "steps, forward, three right turns in place, forward between them)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from mikes.config import load_args_config
    from mikes.errors import MikesError
    from mikes.odometry import THESIS_TICKS, odometry_printout

    config = load_args_config(args)
    try:
        lines = odometry_printout(args.ticks or THESIS_TICKS, config.robot)
    except ValueError as exc:
        raise MikesError(f"--ticks: {exc}") from None
    for line in lines:
        print(line)
    return 0
