"""``mikes odometry``: being written (see the open issues)."""

from __future__ import annotations

import argparse


def register(sub: argparse._SubParsersAction) -> None:
    """Not registered until the module is written."""
