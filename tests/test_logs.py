"""Logs: one file per run, a `last` link to it, seconds since start, level and module."""

import logging
import re

from mikes.logs import setup_logging


def test_log_file_and_last_link(tmp_path):
    path = setup_logging(tmp_path / "logs")
    logging.getLogger("mikes.test").info("hello %d", 42)
    logging.getLogger("mikes.test").debug("not at info level")
    for handler in logging.getLogger().handlers:
        handler.flush()
    assert path is not None and path.parent == tmp_path / "logs"
    last = tmp_path / "logs" / "last"
    assert last.is_symlink() and last.resolve() == path.resolve()
    lines = path.read_text(encoding="utf-8").splitlines()
    ours = [line for line in lines if "mikes.test" in line]
    assert len(ours) == 1
    assert re.fullmatch(r"\s*\d+\.\d{3} INFO\s+mikes\.test: hello 42", ours[0])


def test_debug_switch(tmp_path):
    path = setup_logging(tmp_path, debug=True)
    logging.getLogger("mikes.test").debug("deep detail")
    for handler in logging.getLogger().handlers:
        handler.flush()
    assert "DEBUG   mikes.test: deep detail" in path.read_text(encoding="utf-8")


def test_console_mirrors_everything_when_asked(tmp_path, capsys):
    setup_logging(tmp_path, console_all=True)
    logging.getLogger("mikes.test").info("to the console")
    assert "to the console" in capsys.readouterr().err
    setup_logging(tmp_path, console_all=False)
    logging.getLogger("mikes.test").info("file only")
    assert "file only" not in capsys.readouterr().err
