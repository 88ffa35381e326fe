"""``mikes experiment NAME``: the thesis's experiments (see :mod:`mikes.experiments`)."""

from __future__ import annotations

import argparse

from mikes.commands import register_registry
from mikes.experiments import EXPERIMENTS


def register(sub: argparse._SubParsersAction) -> None:
    register_registry(sub, "experiment", "run one of the thesis's experiments (6.1.1 … 6.2.3)",
                      EXPERIMENTS, "experiment", out_default="out/experiments")
