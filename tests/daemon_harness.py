"""Test harness: the real daemon (``python -m mikes``) against device emulators over ptys.

The emulators run in the test process (``mikes.sim.emulators.start_sim``), so a test sees every
command the base board receives (stamped with the wall clock when the emulator reads it) and
can kill the lidar; the daemon is a subprocess configured with the emulators' device paths, exactly
as it would open ``/dev/base`` and ``/dev/lidar``.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path
from typing import Any

import yaml

from mikes.config import config_from_dict
from mikes.records import Stop

REPO = Path(__file__).resolve().parents[1]
TOKEN = "test-token"
#: Wall-clock bounds of the real-time tests are multiplied by this: the daemon keeps its promise
#: (the figures are printed by ``mikes bench daemon`` and the stop loop), but a loaded 2-core
#: CI machine may be slow to schedule the test's own threads and the process reaping.
SLACK = float(os.environ.get("MIKES_TEST_SLACK", "1.5"))


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def http_call(url: str, path: str, body: Any = None, token: str | None = None,
              method: str | None = None, raw: bytes | None = None) -> tuple[int, str, bytes]:
    """One HTTP request: (status, Content-Type, body bytes); 4xx/5xx are answers, not errors."""
    data = raw if raw is not None else (json.dumps(body).encode() if body is not None else None)
    req = urllib.request.Request(url + path, data=data, method=method)
    if token is not None:
        req.add_header("X-Mikes-Token", token)
    if data is not None:
        req.add_header("Content-Type", "application/json")
    try:
        with urllib.request.urlopen(req, timeout=5) as r:
            return r.status, r.headers.get("Content-Type"), r.read()
    except urllib.error.HTTPError as e:
        return e.code, e.headers.get("Content-Type"), e.read()


def base_config(tmp_path: Path, time_scale: float, show_gui: bool) -> dict[str, Any]:
    """Config shared by the emulators (in this process) and the daemon (subprocess)."""
    return {
        "seed": 3,
        "show_gui": show_gui,
        "log_dir": str(tmp_path / "logs"),
        "map": {"path": str(REPO / "maps" / "pavilion_i.svg")},
        # the lab's west corridor, 2.5 m south of I2 and 2.6 m north of I3, facing north
        "start_pose": {"x_mm": 860.0, "y_mm": 35450.0, "heading_deg": 0.0},
        "simulator": {"time_scale": time_scale},
        "lidar": {"spinup_s": 0.2},
        "render": {"output_dir": str(tmp_path / "out"), "period_s": 0.5},
        "web": {"port": free_port(), "token": TOKEN},
    }


class SimDaemon:
    """A daemon subprocess driving an in-process simulated robot."""

    def __init__(self, tmp_path: Path, *, time_scale: float = 2.0, show_gui: bool = False,
                 env: dict[str, str] | None = None, extra: dict[str, Any] | None = None,
                 args: tuple[str, ...] = (), stdin: Any = subprocess.DEVNULL,
                 own_sim: bool = True, faults: Path | None = None) -> None:
        from mikes.sim.emulators import start_sim

        self.tmp_path = tmp_path
        cfg = base_config(tmp_path, time_scale, show_gui)
        for key, value in (extra or {}).items():
            if isinstance(value, dict):
                cfg.setdefault(key, {}).update(value)
            else:
                cfg[key] = value
        self.config = config_from_dict(cfg)
        self.time_scale = time_scale
        self.sim = None
        self.received: list[tuple[float, Any]] = []  # (wall receive time, command)
        if own_sim:
            self.sim = start_sim(self.config)
            self._record_reads()
            base, lidar = self.sim.link_params(self.config)
            cfg["base"] = {"device": base.device}
            cfg.setdefault("lidar", {}).update({"device": lidar.device, "bauds": lidar.bauds})
        path = tmp_path / "mikes.yaml"
        path.write_text(yaml.safe_dump(cfg), encoding="utf-8")
        self.url = f"http://127.0.0.1:{cfg['web']['port']}"
        self.out_path = tmp_path / "daemon.out"
        full_env = dict(os.environ)
        full_env.update(env or {})
        self._out = open(self.out_path, "wb")  # noqa: SIM115 - closed in close()
        # with ``faults``: the daemon under tests/fault_daemon.py, its faults switched by files
        launcher = (["-m", "mikes"] if faults is None
                    else [str(REPO / "tests" / "fault_daemon.py"), str(faults), "--"])
        self.faults = faults
        self.proc = subprocess.Popen(
            [sys.executable, *launcher, "--config", str(path), *args],
            cwd=tmp_path, env=full_env, stdin=stdin, stdout=self._out, stderr=subprocess.STDOUT,
        )

    def _record_reads(self) -> None:
        """Stamp every command the base emulator reads with the wall clock at the read."""
        import threading

        from mikes.protocol.base import CommandParser

        pty = self.sim.base.pty
        parser = CommandParser()
        original = pty.read
        lock = threading.Lock()
        self._stalled = threading.Event()

        def read(max_bytes: int = 4096) -> bytes:
            if self._stalled.is_set():  # the board stopped draining its input
                time.sleep(0.005)
                return b""
            data = original(max_bytes)
            if data:
                t = time.monotonic()
                with lock:
                    self.received.extend((t, cmd) for cmd in parser.feed(data))
            return data

        pty.read = read

    def stall_base_reads(self) -> None:
        """The base emulator stops reading what the daemon writes (its tty fills up)."""
        self._stalled.set()

    def resume_base_reads(self) -> None:
        self._stalled.clear()

    def received_after(self, t_wall: float) -> list:
        """Commands the base emulator read after the wall-clock time ``t_wall``."""
        return [cmd for t, cmd in list(self.received) if t >= t_wall]

    def wait_received_after(self, t_wall: float, settle_s: float = 0.3) -> list:
        """Commands read after ``t_wall`` once the emulator has read everything."""
        seen, quiet_since = -1, time.monotonic()
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline:
            n = len(self.received_after(t_wall))
            if n != seen:
                seen, quiet_since = n, time.monotonic()
            elif n and time.monotonic() - quiet_since >= settle_s:
                break
            time.sleep(0.02)
        return self.received_after(t_wall)

    def received_with_times_after(self, t_wall: float) -> list[tuple[float, Any]]:
        return [(t, cmd) for t, cmd in list(self.received) if t >= t_wall]

    def first_stop_wall_after(self, t_wall: float) -> float | None:
        for t, cmd in list(self.received):
            if t >= t_wall and isinstance(cmd, Stop):
                return t
        return None

    def wait_next_command(self, timeout_s: float = 2.0) -> None:
        """Return right after the emulator read a new command (a quiet moment follows)."""
        n = len(self.received)
        deadline = time.monotonic() + timeout_s
        while len(self.received) == n and time.monotonic() < deadline:
            time.sleep(0.001)

    # -- web ----------------------------------------------------------------------------------
    def request(self, method: str, path: str, body: Any = None, token: str | None = TOKEN
                ) -> tuple[int, Any]:
        code, _, raw = http_call(self.url, path, body, token=token, method=method)
        return code, json.loads(raw or b"null")

    def status(self) -> dict[str, Any] | None:
        try:
            code, body = self.request("GET", "/api/status", token=None)
        except OSError:
            return None
        return body if code == 200 else None

    def wait_status(self, pred, timeout_s: float, what: str) -> dict[str, Any]:
        """Poll /api/status until ``pred(status)``; fail with the last status and the output."""
        deadline = time.monotonic() + timeout_s
        last = None
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise AssertionError(f"daemon exited ({self.proc.returncode}) waiting for {what}"
                                     f"\n{self.output()}")
            last = self.status()
            if last is not None and pred(last):
                return last
            time.sleep(0.1)
        raise AssertionError(f"timeout waiting for {what}; last status {last}\n{self.output()}")

    def wait_ready(self, timeout_s: float = 30.0) -> dict[str, Any]:
        return self.wait_status(lambda s: s["links"]["lidar"] == "ok"
                                and s["links"]["base"] == "ok", timeout_s, "links up")

    # -- the simulated robot -----------------------------------------------------------------
    def true_distance_to(self, door: str) -> float:
        from mikes.mapmodel import load_map

        bmap = load_map(self.config.map.path, self.config.map, self.config.robot)
        gx, gy = bmap.door(door).goal_mm
        p = self.sim.robot.true_pose
        return float(((p.x_mm - gx) ** 2 + (p.y_mm - gy) ** 2) ** 0.5)

    # -- ending -------------------------------------------------------------------------------
    def terminate(self, timeout_s: float = 5.0, again_after_s: float | None = None
                  ) -> tuple[int, float]:
        """SIGTERM (and another one ``again_after_s`` later); (exit status, seconds until
        exit)."""
        t0 = time.monotonic()
        self.proc.send_signal(signal.SIGTERM)
        if again_after_s is not None:
            time.sleep(again_after_s)
            if self.proc.poll() is None:
                self.proc.send_signal(signal.SIGTERM)
        rc = self.proc.wait(timeout_s)
        return rc, time.monotonic() - t0

    def output(self) -> str:
        self._out.flush()
        try:
            return self.out_path.read_text(errors="replace")[-4000:]
        except OSError:
            return ""

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(5)
        self._out.close()
        if self.sim is not None:
            self.sim.close()
