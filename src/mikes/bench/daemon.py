"""``mikes bench daemon``: scan-to-command latency and CPU use of the daemon, in the simulator.

The emulators run in a child process (``mikes sim both``), so this process is the daemon alone
(links, odometry, MCL, planner, navigator, renderer, web server) at the given config's settings,
and ``resource.getrusage`` measures only the daemon. The robot makes deliveries between a few
doors near its start for ``--seconds`` after a warm-up.

Figures:

- scan-to-command latency: from the host receive time of a lidar scan (stamped by the lidar
  link) to the moment the command computed from it was written to the base board's port, p50,
  p99 and max over every driving command;
- the daemon's CPU use in % of one core (user + system time / wall time), and per thread;
- the MCL update time, resident memory and thread count at the start and the end;
- STOP latency: then ``--stops`` times a new goal and, while its route is planned (or a
  moment later), ``POST /api/stop`` over HTTP; from just before the request to the moment the
  base emulator read ``@S`` (its read time, ``time.monotonic()``, logged by ``mikes sim
  --commands-log``), p50, p99 and max; and the same over the stops that came in while the
  navigator's lock was held (a route being planned, or a step of the navigator).

Goal on this machine: p99 ≤ 50 ms and CPU ≤ 50 % of one core; STOP p99 ≤ 50 ms. Prints
figures, asserts nothing.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import random
import resource
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
from pathlib import Path

import numpy as np

from mikes.errors import MikesError
from mikes.params import Config

DOORS = ("I2", "I1", "I3", "I2")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--seconds", type=float, default=30.0,
                        help="measured time after the warm-up (default 30)")
    parser.add_argument("--warmup", type=float, default=5.0, help="warm-up seconds (default 5)")
    parser.add_argument("--doors", default=",".join(DOORS),
                        help="doors visited in a loop (default %(default)s)")
    parser.add_argument("--stops", type=int, default=200,
                        help="STOP presses timed after the run (default 200)")
    parser.add_argument("--json", action="store_true", help="print the figures as JSON")


def _thread_cpu() -> dict[str, float]:
    """CPU seconds of every thread of this process, by thread name (Linux /proc)."""
    names = {t.native_id: t.name for t in threading.enumerate()}
    tick = os.sysconf("SC_CLK_TCK")
    out: dict[str, float] = {}
    for task in Path("/proc/self/task").iterdir():
        try:
            fields = (task / "stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        cpu = (int(fields[11]) + int(fields[12])) / tick  # utime + stime
        name = names.get(int(task.name), "other")
        out[name] = out.get(name, 0.0) + cpu
    return out


def _proc_status() -> tuple[float, int]:
    """(resident MB, threads) of this process."""
    rss_kb, threads = 0, 0
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            rss_kb = int(line.split()[1])
        elif line.startswith("Threads:"):
            threads = int(line.split()[1])
    return rss_kb / 1024.0, threads


def _cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def run(args: argparse.Namespace, config: Config) -> int:
    import logging

    from mikes.daemon import ControlThread, Daemon, MclThread, with_resolved_map
    from mikes.logs import setup_logging

    config = with_resolved_map(config, getattr(args, "config", None))
    tmp = tempfile.TemporaryDirectory(prefix="mikes-bench-")
    out_dir = Path(tmp.name)
    config = dataclasses.replace(
        config, sim=False, log_dir=str(out_dir / "logs"),
        render=dataclasses.replace(config.render, output_dir=str(out_dir / "out")))
    cmd = [sys.executable, "-m", "mikes"]
    if getattr(args, "config", None):
        cmd += ["--config", args.config]
    commands_log = out_dir / "base-commands.log"
    sim = subprocess.Popen([*cmd, "sim", "both", "--commands-log", str(commands_log)],
                           stdout=subprocess.PIPE, text=True)
    try:
        line = sim.stdout.readline().strip()
        paths = dict(part.split("=", 1) for part in line.split() if "=" in part)
        if "base" not in paths or "lidar" not in paths:
            raise MikesError(f"bench daemon: `mikes sim both` did not start (it said {line!r})")
        config = dataclasses.replace(
            config, base=dataclasses.replace(config.base, device=paths["base"]),
            lidar=dataclasses.replace(config.lidar, device=paths["lidar"]))
        setup_logging(config.log_dir)
        logging.getLogger().handlers[0].setLevel(logging.ERROR)
        daemon = Daemon(config, web_port=0)
        daemon.start()
        doors = [d.strip() for d in args.doors.split(",") if d.strip()]
        control = next(t for t in daemon.threads if isinstance(t, ControlThread))
        stop = threading.Event()
        deliveries = [0]

        def loop() -> None:
            i = 0
            daemon.backend.set_goals([doors[i % len(doors)]])
            while not stop.wait(0.2):
                drv = daemon.state.driver.get()
                if drv.mode in ("arrived", "failed"):
                    deliveries[0] += drv.mode == "arrived"
                    i += 1
                    daemon.backend.set_goals([doors[i % len(doors)]])

        feeder = threading.Thread(target=loop, name="bench-goals", daemon=True)
        feeder.start()
        time.sleep(args.warmup)
        rss0, threads0 = _proc_status()
        control.latencies_ms.clear()
        mcl = next(t for t in daemon.threads if isinstance(t, MclThread))
        mcl.update_ms_log.clear()
        cpu0, wall0, per0 = _cpu_s(), time.monotonic(), _thread_cpu()
        end = wall0 + args.seconds
        while time.monotonic() < end:
            time.sleep(0.1)
        cpu1, wall1, per1 = _cpu_s(), time.monotonic(), _thread_cpu()
        rss1, threads1 = _proc_status()
        lat = np.array(control.latencies_ms, dtype=float)
        mcl_ms = np.array(mcl.update_ms_log, dtype=float)
        stop.set()
        feeder.join(1.0)
        stops = _time_stops(daemon, config, doors, args.stops, commands_log)
        daemon.state.request_exit(0, "bench done")
        daemon.shutdown()
    finally:
        sim.terminate()
        sim.wait(5)
        tmp.cleanup()
    wall = wall1 - wall0
    figures = {
        "seconds": round(wall, 1),
        "deliveries": deliveries[0],
        "driving_commands": int(lat.size),
        "latency_ms": {
            "p50": round(float(np.percentile(lat, 50)), 2) if lat.size else None,
            "p99": round(float(np.percentile(lat, 99)), 2) if lat.size else None,
            "max": round(float(lat.max()), 2) if lat.size else None,
        },
        "cpu_percent_of_one_core": round(100.0 * (cpu1 - cpu0) / wall, 1),
        "cpu_percent_by_thread": {
            name: round(100.0 * (per1.get(name, 0.0) - per0.get(name, 0.0)) / wall, 1)
            for name in sorted(per1, key=lambda n: per0.get(n, 0.0) - per1[n])
            if per1.get(name, 0.0) - per0.get(name, 0.0) > 0.005 * wall
        },
        "mcl_update_ms": {
            "p50": round(float(np.percentile(mcl_ms, 50)), 2) if mcl_ms.size else None,
            "p99": round(float(np.percentile(mcl_ms, 99)), 2) if mcl_ms.size else None,
        },
        "stop_latency_ms": stops,
        "rss_mb": {"start": round(rss0, 1), "end": round(rss1, 1)},
        "threads": {"start": threads0, "end": threads1},
        "goal": "latency p99 ≤ 50 ms, CPU ≤ 50 % of one core, STOP p99 ≤ 50 ms",
    }
    if args.json:
        print(json.dumps(figures, indent=2, ensure_ascii=False))
        return 0
    la = figures["latency_ms"]
    print(f"mikes bench daemon: {figures['seconds']} s measured, {deliveries[0]} deliveries, "
          f"{lat.size} driving commands")
    print(f"  scan-to-command latency: p50 {la['p50']} ms, p99 {la['p99']} ms, "
          f"max {la['max']} ms   (goal p99 ≤ 50 ms)")
    print(f"  daemon CPU: {figures['cpu_percent_of_one_core']} % of one core   (goal ≤ 50 %)")
    print("  by thread: " + ", ".join(f"{k} {v} %"
                                      for k, v in figures["cpu_percent_by_thread"].items()))
    st = figures["stop_latency_ms"]
    print(f"  STOP latency (POST /api/stop → @S at the base emulator), {st['stops']} stops: "
          f"p50 {st['p50']} ms, p99 {st['p99']} ms, max {st['max']} ms   (goal p99 ≤ 50 ms)")
    r = st["during_replan"]
    print(f"    of them {r['stops']} while the navigator lock was held (planning): "
          f"p99 {r['p99']} ms, max {r['max']} ms; {st['missed']} without an @S within 1 s")
    m = figures["mcl_update_ms"]
    print(f"  MCL update: p50 {m['p50']} ms, p99 {m['p99']} ms")
    print(f"  memory {rss0:.1f} → {rss1:.1f} MB, threads {threads0} → {threads1}")
    return 0


def _percentiles(values: list[float]) -> dict[str, float | None]:
    a = np.array(values, dtype=float)
    if not a.size:
        return {"p50": None, "p99": None, "max": None}
    return {"p50": round(float(np.percentile(a, 50)), 2),
            "p99": round(float(np.percentile(a, 99)), 2), "max": round(float(a.max()), 2)}


def _time_stops(daemon, config: Config, doors: list[str], n: int, log_path: Path) -> dict:
    """``n`` times: new goals, then POST /api/stop (every other time six random doors and the
    STOP as soon as the planner holds the navigator's lock for that route, else one door and
    the STOP a random 0.05–0.4 s later); the time until the base emulator read @S."""
    url = daemon.web.url.rstrip("/") + "/api/stop"
    held: list[bool] = []
    plain_stop = daemon.backend.stop

    def stop_noting_the_lock() -> None:  # what the STOP handler found: a plan in progress?
        held.append(daemon.nav_lock.locked())
        plain_stop()

    daemon.backend.stop = stop_noting_the_lock
    rng = random.Random(7)
    names = [d.name for d in daemon.bmap.doors]
    reader = _CommandLog(log_path)
    all_ms: list[float] = []
    replan_ms: list[float] = []
    missed = 0
    for i in range(n):
        if i % 2 == 0:  # a long route, and STOP as soon as the planner holds the lock for it
            daemon.backend.set_goals(rng.sample(names, min(6, len(names))))
            until = time.monotonic() + 0.3
            while not daemon.nav_lock.locked() and time.monotonic() < until:
                time.sleep(0)
        else:
            daemon.backend.set_goals([doors[i % len(doors)]])
            time.sleep(rng.uniform(0.05, 0.4))
        reader.skip()
        t0 = time.monotonic()
        req = urllib.request.Request(url, data=b"", method="POST",
                                     headers={"X-Mikes-Token": config.web.token})
        with urllib.request.urlopen(req, timeout=5) as r:
            r.read()
        t_stop = reader.first_stop_after(t0, timeout_s=1.0)
        if t_stop is None:
            missed += 1
            continue
        ms = (t_stop - t0) * 1000.0
        all_ms.append(ms)
        if held and held[-1]:
            replan_ms.append(ms)
        time.sleep(0.05)
    daemon.backend.stop = plain_stop
    return {"stops": len(all_ms), "missed": missed, **_percentiles(all_ms),
            "during_replan": {"stops": len(replan_ms), **_percentiles(replan_ms)}}


class _CommandLog:
    """The base emulator's command log (``mikes sim --commands-log``), read as it grows."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.offset = 0
        self.pending: list[tuple[float, str]] = []

    def _read(self) -> None:
        try:
            with self.path.open("rb") as f:
                f.seek(self.offset)
                data = f.read()
        except FileNotFoundError:
            return
        end = data.rfind(b"\n") + 1
        self.offset += end
        for line in data[:end].decode().splitlines():
            t, name = line.split()
            self.pending.append((float(t), name))

    def skip(self) -> None:
        """Forget what has been logged so far."""
        self._read()
        self.pending.clear()

    def first_stop_after(self, t0: float, timeout_s: float) -> float | None:
        deadline = time.monotonic() + timeout_s
        while True:
            self._read()
            for t, name in self.pending:
                if name == "Stop" and t >= t0:
                    self.pending.clear()
                    return t
            self.pending.clear()
            if time.monotonic() > deadline:
                return None
            time.sleep(0.002)
