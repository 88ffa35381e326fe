"""``mikes sim`` serves the emulators to any serial client (the README's pyserial snippet),
``mikes record`` / ``mikes replay`` round-trip through a file."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import serial

ROOT = Path(__file__).resolve().parents[1]
MIKES = [sys.executable, "-m", "mikes"]


def start(*args: str) -> tuple[subprocess.Popen, str]:
    proc = subprocess.Popen([*MIKES, *args], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    line = proc.stdout.readline().strip()
    assert line, proc.stderr.read()
    return proc, line


def stop(proc: subprocess.Popen, sig: int = signal.SIGINT) -> int:
    proc.send_signal(sig)
    try:
        return proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()


def test_readme_snippet_base_board():
    proc, path = start("sim", "base")
    try:
        assert path.startswith("/dev/pts/")
        # --- the README snippet ---
        base = serial.Serial(path, 115200, timeout=1)
        base.reset_input_buffer()
        base.readline()                       # skip a partial line
        line = base.readline()                # b'$20040 0 0\t0 0\t...\t0 0 -1 \n'
        base.write(b"@V 100 100")             # both wheels at 100 deg/s
        time.sleep(1.5)
        base.reset_input_buffer()
        base.readline()
        moving = base.readline().split()      # ticks are fields 2 and 3 (after the timestamp)
        base.write(b"@S")
        base.close()
        # ---
        assert line.startswith(b"$") and line.endswith(b" \n") and len(line.split()) == 16
        assert int(moving[1]) > 10 and int(moving[2]) > 10
    finally:
        assert stop(proc) == 0


def test_readme_snippet_lidar(tmp_path):
    link = tmp_path / "lidar"
    proc, path = start("sim", "lidar", "--link", str(link))
    try:
        assert path == str(link) and os.path.islink(link)
        # --- the README snippet ---
        lidar = serial.Serial()               # created unopened: DTR low before opening
        lidar.port, lidar.baudrate, lidar.timeout, lidar.dtr = path, 115200, 1, False
        lidar.open()
        lidar.write(bytes([0xA5, 0x52]))      # GET_HEALTH
        answer = lidar.read(10)               # a5 5a 03 00 00 00 06 | 00 00 00: good
        lidar.close()
        # ---
        assert answer.hex(" ") == "a5 5a 03 00 00 00 06 00 00 00"
    finally:
        assert stop(proc, signal.SIGTERM) == 0
    assert not os.path.lexists(link)


def test_sim_both_prints_both_paths_on_one_line(tmp_path):
    proc, line = start("sim", "both", "--link", str(tmp_path), "--pose", "23500,41780,90")
    try:
        fields = dict(f.split("=") for f in line.split())
        assert fields == {"base": str(tmp_path / "base"), "lidar": str(tmp_path / "lidar")}
        with serial.Serial(fields["base"], 115200, timeout=1) as port:
            assert port.read_until(b"\n")
    finally:
        assert stop(proc) == 0


def test_bad_pose_is_one_line(capsys):
    import pytest

    from mikes.cli import main

    with pytest.raises(SystemExit) as exc:
        main(["sim", "base", "--pose", "1,2"])
    assert exc.value.code == 2 and "X_MM,Y_MM,HEADING_DEG" in capsys.readouterr().err


def test_record_and_replay_commands(tmp_path, capsys):
    from mikes.cli import main

    out = tmp_path / "r.rec"
    assert main(["record", "-o", str(out), "--seconds", "0.5", "--sim"]) == 0
    assert "recorded" in capsys.readouterr().out and out.stat().st_size > 1000
    assert main(["replay", str(out)]) == 0
    text = capsys.readouterr().out
    assert "status lines, 0 malformed" in text
    assert "lidar requests: STOP GET_INFO GET_HEALTH" in text
    assert main(["replay", str(tmp_path / "nope.rec")]) == 2
    assert "nope.rec: cannot read recording" in capsys.readouterr().err
