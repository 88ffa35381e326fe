"""``mikes odometry --ticks "L,R L,R …"``: the thesis's experiment 6.1.1 printout.

Starts at x = 0, y = 0, heading 0 and prints one line per tick step,
``N. pose x y heading: X Y H`` (N from 0, x and y in mm, heading in degrees clockwise from map up,
two decimals).
"""

from __future__ import annotations

import argparse

from mikes.odometry import THESIS_TICKS


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("odometry", help="integrate tick steps and print the pose after each",
                       description=__doc__.splitlines()[0])
    p.add_argument("--ticks", default=THESIS_TICKS,
                   help=f'tick increments "L,R L,R ..." (default: the thesis\'s "{THESIS_TICKS}")')
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from mikes.config import load_args_config
    from mikes.errors import MikesError
    from mikes.odometry import odometry_printout

    config = load_args_config(args)
    try:
        lines = odometry_printout(args.ticks, config.robot)
    except ValueError as exc:
        raise MikesError(f"--ticks: {exc}") from None
    for line in lines:
        print(line)
    return 0
