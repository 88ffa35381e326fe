"""The top-level command line: help, autostart, options before or after a command, output
paths and daemon options that fail before anything starts."""

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_unknown_goal_door_exits_2_before_starting(tmp_path):
    cfg = tmp_path / "cfg.yaml"
    cfg.write_text(f"log_dir: {tmp_path / 'logs'}\nmap:\n  path: {ROOT / 'maps/pavilion_i.svg'}\n"
                   f"render:\n  output_dir: {tmp_path / 'out'}\n", encoding="utf-8")
    proc = subprocess.run(
        [sys.executable, "-m", "mikes", "--config", str(cfg), "--sim", "--goal", "I99"],
        capture_output=True, text=True, timeout=60, check=False,
    )
    assert proc.returncode == 2
    assert "unknown door 'I99'" in proc.stderr and "Traceback" not in proc.stderr
    assert not (tmp_path / "out" / "map.png").exists()  # nothing was started


def _mikes(*args, cwd=None, timeout=60):
    return subprocess.run([sys.executable, "-m", "mikes", *args], capture_output=True, text=True,
                          timeout=timeout, check=False, cwd=cwd)


def _one_line_exit_2(proc, *needles):
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    for needle in needles:
        assert needle in lines[0]


def test_top_level_help_imports_nothing_heavy():
    # --help builds every parser; the numeric stack stays unimported (mikes --help is quick)
    code = ("import sys, contextlib, io\n"
            "from mikes.cli import build_parser\n"
            "p = build_parser()\n"
            "with contextlib.redirect_stdout(io.StringIO()): p.print_help()\n"
            "heavy = [m for m in ('numpy', 'scipy', 'shapely', 'cairo', 'serial', 'yaml')"
            " if m in sys.modules]\n"
            "print(heavy)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=60, check=True).stdout.strip()
    assert out == "[]"


HELPS = [(), ("autostart",), ("map",), ("map", "info"), ("map", "render"), ("plan",),
         ("odometry",), ("experiment",), ("experiment", "6.1.3"), ("bench",), ("bench", "mcl"),
         ("sim",), ("record",), ("replay",), ("config",), ("config", "check")]


@pytest.mark.parametrize("words", HELPS, ids=lambda w: " ".join(w) or "top")
def test_help_is_plain_text(words, capsys):
    from mikes.cli import main

    with pytest.raises(SystemExit) as info:
        main([*words, "--help"])
    assert info.value.code == 0
    text = capsys.readouterr().out
    assert text.startswith("usage: mikes")
    for markup in ("``", ":mod:", ":class:", ":func:", ":meth:"):
        assert markup not in text, f"{markup} in the help of {' '.join(words)}"


def test_autostart_is_listed_with_its_own_help(capsys):
    from mikes.cli import main

    with pytest.raises(SystemExit):
        main(["--help"])
    top = capsys.readouterr().out
    assert "autostart" in top and "systemd" in top
    with pytest.raises(SystemExit):
        main(["autostart", "--help"])
    own = capsys.readouterr().out
    assert own.startswith("usage: mikes autostart") and "--config" in own


@pytest.mark.parametrize("order", ["before", "after"])
def test_autostart_takes_options_before_or_after(tmp_path, order):
    cfg = tmp_path / "cfg.yaml"
    cfg.write_text(f"autostart: false\nlog_dir: {tmp_path / 'logs'}\n", encoding="utf-8")
    args = (["--config", str(cfg), "autostart"] if order == "before"
            else ["autostart", "--config", str(cfg)])
    proc = _mikes(*args, "--sim", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    log = (tmp_path / "logs" / "last").read_text(encoding="utf-8")
    assert "autostart: disabled in the config" in log
    assert not (tmp_path / "out").exists()


def test_config_option_after_a_command_wins(tmp_path):
    cfg = tmp_path / "cfg.yaml"
    cfg.write_text("autostrat: true\n", encoding="utf-8")
    _one_line_exit_2(_mikes("odometry", "--config", str(cfg), cwd=tmp_path), "autostrat")


@pytest.mark.parametrize("case", ["folder", "under a file", "trailing slash"])
def test_output_path_errors_one_line(tmp_path, case):
    (tmp_path / "afile").write_text("x", encoding="utf-8")
    (tmp_path / "adir").mkdir()
    target = {"folder": "adir", "under a file": "afile/map.png",
              "trailing slash": "new/"}[case]
    proc = _mikes("map", "render", str(ROOT / "maps/pavilion_i.svg"), "-o", target,
                  cwd=tmp_path)
    _one_line_exit_2(proc, "-o", target)


def test_plan_output_that_cannot_be_written(tmp_path):
    proc = _mikes("plan", str(ROOT / "maps/pavilion_i.svg"), "--from", "I1", "--to", "I4", "-o",
                  "/proc/mikes-x.png", cwd=tmp_path)
    _one_line_exit_2(proc, "/proc/mikes-x.png", "cannot write")


def test_experiment_out_under_a_file(tmp_path):
    (tmp_path / "afile").write_text("x", encoding="utf-8")
    proc = _mikes("experiment", "6.2.1", "--out", "afile/sub", cwd=tmp_path)
    _one_line_exit_2(proc, "--out afile/sub", "is a file")


def test_record_output_is_a_folder(tmp_path):
    _one_line_exit_2(_mikes("record", "-o", str(tmp_path), "--seconds", "1", "--sim"), "-o")


def test_bundled_map_is_found_from_another_folder(tmp_path):
    env_home = tmp_path / "home"
    env_home.mkdir()
    import os

    env = dict(os.environ, HOME=str(env_home))
    proc = subprocess.run([sys.executable, "-m", "mikes", "map", "info", "--json"],
                          capture_output=True, text=True, timeout=60, check=False, cwd=tmp_path,
                          env=env)
    assert proc.returncode == 0, proc.stderr
    assert "mikes/data/maps/pavilion_i.svg" in proc.stdout
    assert list(tmp_path.iterdir()) == [env_home]


def test_sim_runs_from_another_folder(tmp_path):
    import os
    import signal

    env = dict(os.environ, HOME=str(tmp_path))
    proc = subprocess.Popen([sys.executable, "-m", "mikes", "sim", "base"], cwd=tmp_path, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline().strip()  # the device, as soon as it is served
    finally:
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=20)
    assert line.startswith("/dev/pts/"), (line, err)
    assert proc.returncode == 0, err
