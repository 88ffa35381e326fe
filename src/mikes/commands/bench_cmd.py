"""``mikes bench NAME``: benchmarks that print figures (see :mod:`mikes.bench`)."""

from __future__ import annotations

import argparse

from mikes.bench import BENCHMARKS
from mikes.commands import register_registry


def register(sub: argparse._SubParsersAction) -> None:
    register_registry(sub, "bench", "run a benchmark that prints figures", BENCHMARKS, "benchmark")
