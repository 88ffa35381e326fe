"""Per-run log files with the standard logging module.

One file per run in the log directory (``mikes-YYYYmmdd-HHMMSS-PID.log``; ``log_dir``, by
default the per-user state folder's ``logs/``, see :mod:`mikes.paths`), a ``last`` link
to the newest, each line with the seconds since start, the level and the module. The console
shows warnings and errors, or everything when ``print_all_logs_to_console`` is set.
"""

from __future__ import annotations

import logging
import os
import time
from pathlib import Path


def _not_file_only(record: logging.LogRecord) -> bool:
    """Keep a record off the console when it says so (``extra={"file_only": True}``): the
    console already shows that message as the command's one-line error."""
    return not getattr(record, "file_only", False)


class _SinceStart(logging.Formatter):
    def format(self, record: logging.LogRecord) -> str:
        record.since_start = record.created - _WALL_START
        return super().format(record)


_WALL_START = time.time()
FORMAT = "%(since_start)9.3f %(levelname)-7s %(name)s: %(message)s"


def setup_logging(
    log_dir: str | os.PathLike[str] | None,
    *,
    debug: bool = False,
    console_all: bool = False,
) -> Path | None:
    """Configure the root logger; return the path of this run's log file (None: no file)."""
    root = logging.getLogger()
    for handler in list(root.handlers):
        root.removeHandler(handler)
        handler.close()
    level = logging.DEBUG if debug else logging.INFO
    root.setLevel(level)
    formatter = _SinceStart(FORMAT)
    console = logging.StreamHandler()
    console.setFormatter(formatter)
    console.setLevel(level if console_all else logging.WARNING)
    console.addFilter(_not_file_only)
    root.addHandler(console)
    if log_dir is None:
        return None
    from mikes.paths import output_dir

    directory = output_dir(log_dir, "log_dir")
    stamp = time.strftime("%Y%m%d-%H%M%S", time.localtime(_WALL_START))
    path = directory / f"mikes-{stamp}-{os.getpid()}.log"
    file_handler = logging.FileHandler(path, encoding="utf-8")
    file_handler.setFormatter(formatter)
    file_handler.setLevel(level)
    root.addHandler(file_handler)
    last = directory / "last"
    try:
        tmp = directory / f".last-{os.getpid()}"
        tmp.unlink(missing_ok=True)
        tmp.symlink_to(path.name)
        tmp.replace(last)
    except OSError as exc:
        logging.getLogger(__name__).warning("cannot update %s: %s", last, exc)
    logging.getLogger(__name__).info("log file %s", path)
    return path
