"""Load, validate and dump the program's configuration.

The parameter structures and their defaults live in :mod:`mikes.params` (one place); this module
turns a YAML file into those typed structures and back. Every problem — an unknown key, a wrong
type, a value out of range, a file that is not YAML — raises :class:`ConfigError` with one line
that names the file, the key and the problem.
"""

from __future__ import annotations

import contextvars
import dataclasses
import os
import types
import typing
from pathlib import Path
from typing import Any, get_args, get_origin, get_type_hints

import yaml

from mikes.errors import MikesError
from mikes.params import Config
from mikes.yamltext import parse_yaml

#: Where ``mikes`` looks for its config when ``--config`` is not given, first match wins.
SEARCH_PATHS: tuple[Path, ...] = (
    Path("config/mikes.yaml"),
    Path.home() / ".config/mikes/mikes.yaml",
    Path("/etc/mikes/mikes.yaml"),
)


class ConfigError(MikesError):
    """A config file that cannot be used; the message is one line naming file and key.

    ``problems`` holds every problem found (the message names the first and counts the rest).
    """

    def __init__(self, message: str, problems: list[str] | None = None) -> None:
        self.problems = problems or [message]
        more = len(self.problems) - 1
        if more:
            message += (f" (and {more} more problem{'s' if more > 1 else ''}: "
                        "mikes config check lists them)")
        super().__init__(message)


#: While a config is checked, where the problems go (None: raise the first at once).
_PROBLEMS: contextvars.ContextVar[list[str] | None] = contextvars.ContextVar(
    "config_problems", default=None)


def find_config(explicit: str | os.PathLike[str] | None = None) -> Path | None:
    """Return the config path to use: ``explicit`` if given, else the first of SEARCH_PATHS."""
    if explicit is not None:
        path = Path(explicit)
        if not path.is_file():
            raise ConfigError(f"{path}: config file not found")
        return path
    for path in SEARCH_PATHS:
        if path.is_file():
            return path
    return None


def load_config(path: str | os.PathLike[str] | None = None) -> Config:
    """Load ``path`` (or the defaults when None) into a validated :class:`Config`."""
    if path is None:
        return Config()
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read config: {exc.strerror}") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: config is not UTF-8 text") from None
    data = parse_yaml(text, path, ConfigError)
    if data is None:
        data = {}
    return config_from_dict(data, source=str(path))


def load_args_config(args: Any) -> Config:
    """The config named by a command line's ``--config`` (or found by the search order)."""
    return load_config(find_config(getattr(args, "config", None)))


def config_from_dict(data: Any, source: str = "<config>") -> Config:
    """Build a :class:`Config` from plain data (as parsed YAML), validating every key.

    Every key is checked; a ConfigError names the first problem and carries all of them.
    """
    config, problems = _checked(data, source)
    if problems:
        raise ConfigError(problems[0], problems)
    return config


def check_config(path: str | os.PathLike[str]) -> tuple[Config, list[str]]:
    """Every problem of the config file ``path``, and the config with defaults standing in for
    the bad keys (to check the rest, e.g. the map, as far as it goes)."""
    path = Path(path)
    try:
        return load_config(path), []
    except ConfigError as exc:
        problems = exc.problems
    try:
        data = parse_yaml(path.read_text(encoding="utf-8"), path, ConfigError)
    except (ConfigError, OSError, UnicodeDecodeError):
        return Config(), problems
    config, _ = _checked(data if data is not None else {}, str(path))
    return config, problems


def _checked(data: Any, source: str) -> tuple[Config, list[str]]:
    problems: list[str] = []
    token = _PROBLEMS.set(problems)
    try:
        try:
            config = _build(Config, data, source, "")
        except ConfigError as exc:  # the top level is not a mapping
            problems.extend(exc.problems)
            config = Config()
    finally:
        _PROBLEMS.reset(token)
    return config, problems


def _problem(exc: ConfigError) -> None:
    """Note a problem and go on (while checking a whole file), or raise it."""
    problems = _PROBLEMS.get()
    if problems is None:
        raise exc
    problems.extend(exc.problems)


def _type_name(tp: Any) -> str:
    origin = get_origin(tp)
    if origin is typing.Literal:
        return " or ".join(repr(a) for a in get_args(tp))
    if origin in (types.UnionType, typing.Union):
        return " or ".join(_type_name(a) for a in get_args(tp))
    if origin in (list, tuple):
        args = get_args(tp)
        inner = _type_name(args[0]) if args else "value"
        return f"list of {inner}"
    if tp is type(None):
        return "null"
    if dataclasses.is_dataclass(tp):
        return "mapping"
    return getattr(tp, "__name__", str(tp))


def _build(cls: type, data: Any, source: str, prefix: str) -> Any:
    where = prefix.rstrip(".") or "top level"
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: {where}: expected a mapping, got {type(data).__name__}")
    hints = get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    for key in data:
        if key not in fields:
            close = [name for name in fields if _similar(str(key), name)]
            hint = f" (did you mean '{close[0]}'?)" if close else ""
            _problem(ConfigError(f"{source}: {prefix}{key}: unknown key{hint}"))
    values = {}
    for name, f in fields.items():
        if name in data:
            try:
                values[name] = _convert(hints[name], data[name], f, source, f"{prefix}{name}")
            except ConfigError as exc:
                _problem(exc)  # checking on: the default stands in, the next key is checked
    try:
        return cls(**values)
    except ValueError as exc:  # a section's own cross-field check (__post_init__)
        _problem(ConfigError(f"{source}: {where}: {exc}"))
        return cls()


def _similar(a: str, b: str) -> bool:
    """True when ``a`` looks like a misspelling of ``b`` (edit distance ≤ 2)."""
    if abs(len(a) - len(b)) > 2:
        return False
    prev = list(range(len(b) + 1))
    for i, ca in enumerate(a, 1):
        cur = [i]
        for j, cb in enumerate(b, 1):
            cur.append(min(prev[j] + 1, cur[j - 1] + 1, prev[j - 1] + (ca != cb)))
        prev = cur
    return prev[-1] <= 2


def _convert(tp: Any, value: Any, f: dataclasses.Field | None, source: str, key: str) -> Any:
    def bad(expected: str) -> ConfigError:
        shown = repr(value) if not isinstance(value, dict | list) else type(value).__name__
        if f is not None and f.metadata.get("secret"):
            shown = f"{type(value).__name__} (not shown: a secret)"
        return ConfigError(f"{source}: {key}: expected {expected}, got {shown}")

    origin = get_origin(tp)
    if dataclasses.is_dataclass(tp):
        return _build(tp, value, source, key + ".")
    if origin in (types.UnionType, typing.Union):
        args = get_args(tp)
        if value is None and type(None) in args:
            return None
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _convert(arg, value, f, source, key)
            except ConfigError:
                continue
        raise bad(_type_name(tp))
    if origin is typing.Literal:
        if value not in get_args(tp):
            raise bad(_type_name(tp))
        return value
    if origin in (list, tuple):
        if not isinstance(value, list):
            raise bad(_type_name(tp))
        args = get_args(tp)
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(value) != len(args):
                raise bad(f"a list of {len(args)} values")
            items = [
                _convert(a, v, f, source, f"{key}[{i}]")
                for i, (a, v) in enumerate(zip(args, value, strict=True))
            ]
        else:
            inner = args[0] if args else Any
            items = [_convert(inner, v, f, source, f"{key}[{i}]") for i, v in enumerate(value)]
        return tuple(items) if origin is tuple else items
    if tp is bool:
        if not isinstance(value, bool):
            raise bad("true or false")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise bad("an integer")
        _check_range(value, f, source, key)
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise bad("a number")
        _check_range(float(value), f, source, key)
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise bad("a string")
        if f is not None and f.metadata.get("nonempty") and not value:
            raise ConfigError(f"{source}: {key}: must not be empty")
        return value
    if tp is Any:
        return value
    raise bad(_type_name(tp))


def _check_range(value: float, f: dataclasses.Field | None, source: str, key: str) -> None:
    if f is None:
        return
    lo, hi = f.metadata.get("min"), f.metadata.get("max")
    if lo is not None and value < lo:
        raise ConfigError(f"{source}: {key}: {value} is below the minimum {lo}")
    if hi is not None and value > hi:
        raise ConfigError(f"{source}: {key}: {value} is above the maximum {hi}")


def dump_defaults() -> str:
    """The commented YAML of every parameter at its default: what config/mikes.yaml ships."""
    lines = [
        "# mikes configuration. Every key is optional; a missing key takes the default shown here.",
        "# Generated by `mikes config defaults` from src/mikes/params.py (the one place of",
        "# defaults); a test keeps the two equal. Units are in the names and the comments.",
        "",
    ]
    _dump(Config(), lines, 0)
    return "\n".join(lines) + "\n"


def _dump(obj: Any, lines: list[str], indent: int) -> None:
    pad = "  " * indent
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        doc = f.metadata.get("doc", "")
        unit = f.metadata.get("unit")
        comment = doc + (f" [{unit}]" if unit else "")
        if dataclasses.is_dataclass(value):
            if indent == 0:
                lines.append("")
            lines.append(f"{pad}# {comment}" if comment else f"{pad}#")
            lines.append(f"{pad}{f.name}:")
            _dump(value, lines, indent + 1)
            continue
        rendered = yaml.safe_dump(
            _plain(value), default_flow_style=True, allow_unicode=True, width=1000
        ).strip()
        if rendered.endswith("\n..."):
            rendered = rendered[: -len("\n...")]
        rendered = rendered.removesuffix("...").strip()
        lines.append(f"{pad}# {comment}")
        lines.append(f"{pad}{f.name}: {rendered}")


def _plain(value: Any) -> Any:
    if isinstance(value, tuple | list):
        return [_plain(v) for v in value]
    if dataclasses.is_dataclass(value):
        return {f.name: _plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
    return value
