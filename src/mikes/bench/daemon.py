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
- the MCL update time, resident memory and thread count at the start and the end.

Goal on this machine: p99 ≤ 50 ms and CPU ≤ 50 % of one core. Prints figures, asserts nothing.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import resource
import subprocess
import sys
import tempfile
import threading
import time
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
    sim = subprocess.Popen([*cmd, "sim", "both"], stdout=subprocess.PIPE, text=True)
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
        "rss_mb": {"start": round(rss0, 1), "end": round(rss1, 1)},
        "threads": {"start": threads0, "end": threads1},
        "goal": "latency p99 ≤ 50 ms, CPU ≤ 50 % of one core",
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
    m = figures["mcl_update_ms"]
    print(f"  MCL update: p50 {m['p50']} ms, p99 {m['p99']} ms")
    print(f"  memory {rss0:.1f} → {rss1:.1f} MB, threads {threads0} → {threads1}")
    return 0
