"""Parsing a YAML file's text with a one-line error naming the file and the line.

The map loader (ROS map_server YAML) and the scenario loader share it; each reads the file
itself (their messages about an unreadable file differ) and passes its own
:class:`~mikes.errors.MikesError` subclass.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import yaml


def parse_yaml(text: str, source: object, error: Callable[[str], Exception]) -> Any:
    """``yaml.safe_load(text)``; a syntax error raises ``error("<source>: not valid YAML at
    line N: problem")`` (without its traceback: the line says it all)."""
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        problem = getattr(exc, "problem", None)
        detail = f": {problem}" if problem else ""
        raise error(f"{source}: not valid YAML{where}{detail}") from None
