"""``mikes bench daemon``: what the daemon costs, per thread, in the simulator, page open.

The emulators run in a child process (``mikes sim both``), so this process is the daemon alone
(links, odometry, MCL, planner, navigator, renderer, web server) at the given config's settings,
and ``resource.getrusage`` measures only the daemon. The robot makes deliveries between a few
doors near its start for ``--seconds`` after a warm-up, while a client process does what the open
web page does: ``/api/status`` every 0.5 s and ``/map.png`` every second, over a kept-alive
connection like a browser's (``--no-page``: nobody looks).

Figures:

- scan-to-command latency: from the host receive time of a lidar scan (stamped by the lidar
  link) to the moment the command computed from it was written to the base board's port, p50,
  p99 and max over every driving command;
- the control loop: how late its step starts after the scan it acts on (p50, p99) and the
  period jitter (the change of that lateness from one scan to the next, p99 of its size);
- the daemon's CPU use in % of one core (user + system time / wall time), per thread, and the
  Raspberry Pi 3 estimate (its core is about 8× slower for this work); per thread also the CPU
  seconds per minute (comparable between runs on a shared machine, where a percentage at a
  loaded moment is not) and the wake-ups per second (voluntary context switches: each one costs
  the scheduler, and the interpreter lock a hand-over);
- the MCL update time (predict + update) at the particle counts the filter really ran;
- the pictures: frames drawn, files written, CPU and wall time per frame, map requests answered
  and how long they took;
- resident memory before the daemon starts, after the warm-up and at the end, and its slope per
  minute over the measured time (least squares over one sample a second);
- the load average of the machine (the figures mean little on a busy one);
- STOP latency: then ``--stops`` times a new goal and, while its route is planned (or a
  moment later), ``POST /api/stop`` over HTTP; from just before the request to the moment the
  base emulator read ``@S`` (its read time, ``time.monotonic()``, logged by ``mikes sim
  --commands-log``), p50, p99 and max; and the same over the stops that came in while the
  navigator's lock was held (a route being planned, or a step of the navigator); goal p99 ≤ 50 ms.

Prints figures, asserts nothing.
"""

from __future__ import annotations

import argparse
import contextlib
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
from typing import Any

import numpy as np

from mikes.daemon.history import SLOW_UPDATE_MS, UpdateTrace
from mikes.errors import MikesError
from mikes.params import Config

DOORS = ("I2", "I1", "I3", "I2")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--seconds", type=float, default=30.0,
                        help="measured time after the warm-up (default 30)")
    parser.add_argument("--warmup", type=float, default=5.0, help="warm-up seconds (default 5)")
    parser.add_argument("--doors", default=",".join(DOORS),
                        help="doors visited in a loop (default %(default)s)")
    parser.add_argument("--no-page", dest="page", action="store_false",
                        help="nobody looks: no status or map requests")
    parser.add_argument("--stops", type=int, default=200,
                        help="STOP presses timed after the run (default 200)")
    parser.add_argument("--json", action="store_true", help="print the figures as JSON")


def _below_the_daemon() -> None:
    """Run a stand-in for other hardware (the emulated base board and lidar, the phone's page)
    at nice 10: on the robot they are not on the daemon's CPU, so they should not take its
    core here either (they still run, and the daemon still waits for their bytes)."""
    os.nice(10)


def _thread_cpu() -> dict[str, tuple[float, int]]:
    """(CPU seconds, voluntary context switches) of every thread of this process, by thread
    name (Linux /proc). A voluntary switch is the thread going to sleep: one per wake-up."""
    names = {t.native_id: t.name for t in threading.enumerate()}
    tick = os.sysconf("SC_CLK_TCK")
    out: dict[str, tuple[float, int]] = {}
    for task in Path("/proc/self/task").iterdir():
        try:
            fields = (task / "stat").read_text().rsplit(")", 1)[1].split()
            status = (task / "status").read_text()
        except OSError:
            continue
        cpu = (int(fields[11]) + int(fields[12])) / tick  # utime + stime
        switches = next((int(line.split()[1]) for line in status.splitlines()
                         if line.startswith("voluntary_ctxt_switches:")), 0)
        name = names.get(int(task.name), "other")
        c, w = out.get(name, (0.0, 0))
        out[name] = (c + cpu, w + switches)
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


def _peak_rss_mb() -> float:
    """The most this process has been resident so far (VmHWM), MB; 0 where not known."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024.0
    return 0.0


def _cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def _rss_mb() -> float:
    return _proc_status()[0]


def _pct(values, q: float) -> float | None:
    a = np.asarray(values, dtype=float)
    return round(float(np.percentile(a, q)), 2) if a.size else None


def page_client(url: str) -> None:
    """What the open web page asks for, until stdin closes: the status every 0.5 s, the map
    every second, over one kept-alive HTTP/1.1 connection as a browser's page does (opened
    again after a failure); then one JSON line with the map request times (ms) and the
    failures. Runs in a process of its own (``mikes bench daemon`` starts it), so that the
    HTTP client's memory and CPU are not counted as the daemon's."""
    import http.client
    import urllib.parse

    stats = {"map_ms": [], "map_bytes": 0, "status_requests": 0, "failures": 0}
    done = threading.Event()
    threading.Thread(target=lambda: (sys.stdin.read(), done.set()), daemon=True).start()
    where = urllib.parse.urlsplit(url)
    conn: list[http.client.HTTPConnection | None] = [None]

    def close() -> None:
        if conn[0] is not None:
            conn[0].close()
            conn[0] = None

    def get(path: str) -> bytes | None:
        for attempt in range(2):  # a kept-alive connection the server closed: once more
            try:
                if conn[0] is None:
                    conn[0] = http.client.HTTPConnection(where.hostname, where.port, timeout=5)
                conn[0].request("GET", where.path + path)
                response = conn[0].getresponse()
                body = response.read()
                if response.will_close:
                    close()
                if response.status != 200:
                    stats["failures"] += 1
                    return None
                return body
            except (OSError, http.client.HTTPException):
                close()
                if attempt:
                    stats["failures"] += 1
        return None

    tick, next_t = 0, time.monotonic()
    while not done.is_set():
        if get("api/status") is not None:
            stats["status_requests"] += 1
        if tick % 2 == 0:
            t0 = time.perf_counter()
            png = get(f"map.png?t={tick}")
            if png is not None:
                stats["map_ms"].append(round((time.perf_counter() - t0) * 1000.0, 2))
                stats["map_bytes"] += len(png)
        tick += 1
        next_t += 0.5
        done.wait(max(0.0, next_t - time.monotonic()))
    print(json.dumps(stats), flush=True)


def run(args: argparse.Namespace, config: Config) -> int:
    import logging

    from mikes.daemon import Daemon, MclThread, with_resolved_map
    from mikes.logs import setup_logging

    load0 = os.getloadavg()
    rss_start = _rss_mb()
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
                           stdout=subprocess.PIPE, text=True, preexec_fn=_below_the_daemon)
    page = None
    daemon = None

    def cleanup() -> None:
        """The daemon, the page's client and the emulators, each bounded, after the figures
        are printed: a slow exit (x12m at load 17: the page client's 10 s ran out) loses none."""
        if daemon is not None:
            daemon.state.request_exit(0, "bench done")
            daemon.shutdown()
        for proc in (p for p in (page, sim) if p is not None):
            for end in (proc.terminate, proc.kill):
                if proc.poll() is not None:
                    break
                end()
                with contextlib.suppress(subprocess.TimeoutExpired):
                    proc.wait(5)
        tmp.cleanup()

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
        with contextlib.redirect_stdout(sys.stderr):  # its "web page at" lines: not the figures
            daemon.start()
        started_t = time.monotonic()
        doors = [d.strip() for d in args.doors.split(",") if d.strip()]
        control, render = daemon.control_thread, daemon.render
        mcl = next(t for t in daemon.threads if isinstance(t, MclThread))
        mcl.trace_threads = True  # who ran while an update waited (see _mcl_waits)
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
        if args.page and daemon.web is not None:
            page = subprocess.Popen(
                [sys.executable, "-c", "import sys; from mikes.bench.daemon import page_client; "
                 "page_client(sys.argv[1])", daemon.web.url],
                stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
                preexec_fn=_below_the_daemon)
        time.sleep(args.warmup)
        # The warm-up also waits for the first sure position (at most WARMUP_LOCALIZE_MAX_S
        # more): finding the place from a uniform start runs up to particles_min_unlocalized
        # particles, a start-up cost reported on its own line, not the steady state measured.
        localize_end = time.monotonic() + WARMUP_LOCALIZE_MAX_S
        while (not daemon.state.localization.get().localized
               and time.monotonic() < localize_end):
            time.sleep(0.05)
        # ... and for the start's look-alike table (a start-up cost: its line below)
        if daemon.lookalike_thread is not None:
            daemon.lookalike_thread.join(max(0.0, localize_end - time.monotonic()))
        warm_t = time.monotonic()
        startup = _startup_figures(mcl, warm_t - started_t)
        startup["lookalike_table"] = (
            dict(zip(("wall_s", "cpu_s", "bytes"), daemon.lookalike_built, strict=True))
            if daemon.lookalike_built is not None else None)
        rss_warm, threads0 = _proc_status()
        control.latencies_ms.clear()
        control.scan_steps.clear()
        mcl.update_ms_log.clear()
        mcl.update_cpu_ms_log.clear()
        mcl.resample_cpu_ms_log.clear()
        mcl.update_particles_log.clear()
        mcl.update_trace.clear()
        frames0 = len(render.frame_log) if render is not None else 0
        files0 = render.files_written if render is not None else 0
        gave0 = (render.gave_way, render.gave_way_s) if render is not None else (0, 0.0)
        cpu0, wall0, per0 = _cpu_s(), time.monotonic(), _thread_cpu()
        end = wall0 + args.seconds
        rss_t, rss_mb = [0.0], [rss_warm]
        while time.monotonic() < end:
            time.sleep(min(1.0, max(0.0, end - time.monotonic())))
            rss_t.append(time.monotonic() - wall0)
            rss_mb.append(_rss_mb())
        cpu1, wall1, per1 = _cpu_s(), time.monotonic(), _thread_cpu()
        rss_end, threads1 = _proc_status()
        rss_peak = _peak_rss_mb()
        lat = np.array(control.latencies_ms, dtype=float)
        steps = np.array(control.scan_steps, dtype=float).reshape(-1, 2)
        mcl_ms = np.array(mcl.update_ms_log, dtype=float)
        mcl_n = np.array(mcl.update_particles_log, dtype=float)
        mcl_cpu = np.array(mcl.update_cpu_ms_log, dtype=float)
        trace = mcl.update_trace
        mcl_trace = trace.numbers.array().reshape(-1, 4)  # wall, CPU, runqueue ms, slices
        worst, slow = trace.worst, _mcl_waits(trace)
        mcl_resample = np.array(mcl.resample_cpu_ms_log, dtype=float)
        k = min(len(mcl_cpu), len(mcl_resample))
        mcl_whole = mcl_cpu[:k] + mcl_resample[:k]  # (one resampling after each update)
        frames = list(render.frame_log)[frames0:] if render is not None else []
        files = render.files_written - files0 if render is not None else 0
        gave = ((render.gave_way - gave0[0], render.gave_way_s - gave0[1])
                if render is not None else (0, 0.0))
        map_ms: list[float] = []
        page_answered = page is None
        stop.set()
        if page is not None:
            with contextlib.suppress(subprocess.TimeoutExpired, ValueError, IndexError):
                out, _ = page.communicate("", timeout=10)  # closing stdin ends it
                stats = json.loads(out.strip().splitlines()[-1])
                # the requests of the measured time (one map request a second from the start)
                skip = int((warm_t - started_t) // 1.0)
                map_ms = stats["map_ms"][skip:]
                page_answered = True
        feeder.join(1.0)
        load1 = os.getloadavg()
        stops = _time_stops(daemon, config, doors, args.stops, commands_log)
    except BaseException:
        cleanup()
        raise
    try:  # (the figures are printed before the shutdown: see cleanup)
        wall = wall1 - wall0
        cpu_s = {name: per1[name][0] - per0.get(name, (0.0, 0))[0] for name in per1}
        wakeups = {name: per1[name][1] - per0.get(name, (0.0, 0))[1] for name in per1}
        by_thread = {name: 100.0 * v / wall for name, v in cpu_s.items()}
        # the bench's own threads (goal feeder, this loop) are not the daemon
        own = sum(v for k, v in by_thread.items() if k.startswith("bench-") or k == "MainThread")
        cpu_pct = 100.0 * (cpu1 - cpu0) / wall - own
        late_ms = (steps[:, 0] - steps[:, 1]) * 1000.0 if len(steps) else np.zeros(0)
        jitter_ms = np.abs(np.diff(late_ms))
        slope = float(np.polyfit(rss_t, rss_mb, 1)[0]) * 60.0 if len(rss_t) >= 3 else None
        localized_n = float(np.median(mcl_n)) if mcl_n.size else None
        at_n = mcl_ms[mcl_n == localized_n] if mcl_n.size else mcl_ms
        cpu_at_n = mcl_cpu[mcl_n == localized_n] if mcl_n.size else mcl_cpu
        # asleep during the update: neither running nor ready to run, i.e. waiting for the
        # interpreter lock (the update blocks on nothing else)
        lock_wait = np.maximum(0.0, mcl_trace[:, 0] - mcl_trace[:, 1] - mcl_trace[:, 2])
        fr = np.array(frames, dtype=float).reshape(-1, 3)
        figures = {
            "seconds": round(wall, 1),
            "load_average": {"start": [round(v, 2) for v in load0],
                             "end": [round(v, 2) for v in load1]},
            "page_open": bool(page is not None),
            "deliveries": deliveries[0],
            "driving_commands": int(lat.size),
            "latency_ms": {"p50": _pct(lat, 50), "p99": _pct(lat, 99),
                           "max": round(float(lat.max()), 2) if lat.size else None},
            "control_ms": {"late_p50": _pct(late_ms, 50), "late_p99": _pct(late_ms, 99),
                           "jitter_p99": _pct(jitter_ms, 99), "steps": int(len(steps))},
            "cpu_percent_of_one_core": round(cpu_pct, 1),
            "pi3_estimate_percent_of_one_core": round(8.0 * cpu_pct),
            "cpu_percent_by_thread": {
                name: round(v, 1) for name, v in sorted(by_thread.items(), key=lambda kv: -kv[1])
                if v > 0.05 and not name.startswith("bench-") and name != "MainThread"},
            "cpu_s_per_min_by_thread": {
                name: round(60.0 * v / wall, 3) for name, v in sorted(cpu_s.items(),
                                                                      key=lambda kv: -kv[1])
                if v > 0.0005 * wall and not name.startswith("bench-")
                and name != "MainThread"},
            "wakeups_per_s_by_thread": {
                name: round(wakeups[name] / wall, 1)
                for name in sorted(cpu_s, key=lambda k: -cpu_s[k])
                if cpu_s[name] > 0.0005 * wall and not name.startswith("bench-")
                and name != "MainThread"},
            "mcl_update_ms": {
                "updates": int(mcl_ms.size), "p50": _pct(mcl_ms, 50), "p99": _pct(mcl_ms, 99),
                "particles_min": int(mcl_n.min()) if mcl_n.size else None,
                "particles_max": int(mcl_n.max()) if mcl_n.size else None,
                "particles_median": int(localized_n) if localized_n is not None else None,
                "at_median_count_p50": _pct(at_n, 50), "at_median_count_p99": _pct(at_n, 99),
                "cpu_p50": _pct(mcl_cpu, 50), "cpu_p99": _pct(mcl_cpu, 99),
                "cpu_at_median_count_p99": _pct(cpu_at_n, 99),
                "cpu_by_count": _by_count(mcl_n, mcl_cpu),
                "resample_cpu_p50": _pct(mcl_resample, 50),
                "resample_cpu_p99": _pct(mcl_resample, 99),
                "with_resample_cpu_p50": _pct(mcl_whole, 50),
                "with_resample_cpu_p99": _pct(mcl_whole, 99),
                "waiting_share": round(1.0 - float(mcl_cpu.sum() / mcl_ms.sum()), 3)
                if mcl_ms.size else None,
                "runqueue_share": round(float(mcl_trace[:, 2].sum() / mcl_ms.sum()), 3)
                if len(mcl_trace) and mcl_ms.size else None,
                "lock_wait_ms_p50": _pct(lock_wait, 50), "lock_wait_ms_p99": _pct(lock_wait, 99),
                "lock_wait_share": round(float(lock_wait.sum() / mcl_ms.sum()), 3)
                if lock_wait.size and mcl_ms.size else None,
                "scheduled_p50": _pct(mcl_trace[:, 3], 50),
                "scheduled_p99": _pct(mcl_trace[:, 3], 99),
                "worst": [{"wall_ms": round(t[0], 2), "cpu_ms": round(t[1], 2),
                           "runqueue_ms": round(t[2], 2), "scheduled": t[4],
                           "others_cpu_ms": {k: round(v, 2) for k, v in sorted(
                               t[3].items(), key=lambda kv: -kv[1])[:4]}}
                          for t in worst],
                "slow": slow},
            "render": {
                "frames": int(len(fr)), "files_written": int(files),
                "cpu_ms_per_frame_p50": _pct(fr[:, 0], 50), "cpu_ms_per_frame_max":
                    round(float(fr[:, 0].max()), 1) if len(fr) else None,
                "wall_ms_per_frame_p50": _pct(fr[:, 1], 50),
                "gave_way": gave[0], "gave_way_ms_total": round(1000.0 * gave[1], 1),
                "map_requests": len(map_ms), "map_request_ms_p50": _pct(map_ms, 50),
                "map_request_ms_p99": _pct(map_ms, 99)},
            "rss_mb": {"start": round(rss_start, 1), "after_warmup": round(rss_warm, 1),
                       "end": round(rss_end, 1), "peak": round(rss_peak, 1),
                       "slope_mb_per_min": round(slope, 2) if slope is not None else None},
            "threads": {"start": threads0, "end": threads1},
            "startup": startup,
            "stop_latency_ms": stops,
            "goal": "CPU ≤ 8 % of one core, scan-to-command p99 ≤ 20 ms, MCL update p99 ≤ 5 ms, "
                    "control jitter p99 ≤ 10 ms, RSS ≤ 150 MB after warm-up, ≤ 0.5 MB/min",
        }
        if args.json:
            print(json.dumps(figures, indent=2, ensure_ascii=False))
            return 0
        la, c, m, r, mem = (figures[k] for k in ("latency_ms", "control_ms", "mcl_update_ms",
                                                  "render", "rss_mb"))
        load = figures["load_average"]
        print(f"mikes bench daemon: {figures['seconds']} s measured, {deliveries[0]} deliveries, "
              f"{lat.size} driving commands, page {'open' if page else 'closed'}")
        print(f"  load average {load['start'][0]} at the start, {load['end'][0]} at the end "
              f"({os.cpu_count()} cores; figures from a busy machine are high)")
        su = figures["startup"]
        print(f"  warm-up: {su['warmup_s']} s (--warmup {args.warmup:g} s, then until localized: "
              f"{'yes' if su['localized'] else 'NOT localized'}); before it "
              f"{su['mcl_updates']} MCL "
              f"updates at up to {su['particles_max']} particles, p50 {su['mcl_p50_ms']} ms, p99 "
              f"{su['mcl_p99_ms']} ms (finding the place; not in the figures below)")
        la_table = su["lookalike_table"]
        if la_table is not None:
            print(f"    the look-alike table, built at start beside it: {la_table['wall_s']:.2f} s "
                  f"wall, {la_table['cpu_s']:.2f} s CPU, {la_table['bytes'] / 1e6:.2f} MB kept")
        print(f"  scan-to-command latency: p50 {la['p50']} ms, p99 {la['p99']} ms, "
              f"max {la['max']} ms   (goal p99 ≤ 20 ms)")
        print(f"  control step after its scan: p50 {c['late_p50']} ms, p99 {c['late_p99']} ms; "
              f"period jitter p99 {c['jitter_p99']} ms over {c['steps']} scans   (goal ≤ 10 ms)")
        print(f"  daemon CPU: {figures['cpu_percent_of_one_core']} % of one core   (goal ≤ 8 %)")
        print("  by thread: " + ", ".join(f"{k} {v} %"
                                          for k, v in figures["cpu_percent_by_thread"].items()))
        print("  CPU s per minute: " + ", ".join(
            f"{k} {v:.2f}" for k, v in figures["cpu_s_per_min_by_thread"].items()))
        print("  wake-ups per s: " + ", ".join(
            f"{k} {v:.0f}" for k, v in figures["wakeups_per_s_by_thread"].items()))
        print(f"  Pi 3 estimate (×8 per core): {figures['pi3_estimate_percent_of_one_core']} % "
              "of one core")
        print(f"  MCL update: {m['updates']} updates, p50 {m['p50']} ms, p99 {m['p99']} ms; "
              f"particles {m['particles_min']}..{m['particles_max']}, at the usual "
              f"{m['particles_median']}: p50 {m['at_median_count_p50']} ms, "
              f"p99 {m['at_median_count_p99']} ms   (goal p99 ≤ 5 ms)")
        print(f"    its own CPU (thread time): p50 {m['cpu_p50']} ms, p99 {m['cpu_p99']} ms "
              "(at the "
              f"usual count p99 {m['cpu_at_median_count_p99']} ms); "
              "of its wall time: waiting (wall − CPU) "
              f"{100.0 * (m['waiting_share'] or 0.0):.0f} %, "
              f"{100.0 * (m['runqueue_share'] or 0.0):.0f} % ready but not running (other "
              f"processes had the cores), {100.0 * (m['lock_wait_share'] or 0.0):.0f} % asleep "
              f"(the interpreter lock: p50 {m['lock_wait_ms_p50']} ms, p99 {m['lock_wait_ms_p99']} "
              f"ms per update); given a core p50 {m['scheduled_p50']}, p99 {m['scheduled_p99']} "
              "times per update")
        print(f"    then, after the estimate is published, the resampling for the next update "
              "and the next motion noise: "
              f"own CPU p50 {m['resample_cpu_p50']}, p99 {m['resample_cpu_p99']} ms; the update "
              f"and its resampling together: p50 {m['with_resample_cpu_p50']}, p99 "
              f"{m['with_resample_cpu_p99']} ms")
        if m["cpu_by_count"]:
            print("    its own CPU by particle count: " + "; ".join(
                f"at {n} ({f['updates']} updates) p50 {f['p50']}, p99 {f['p99']} ms"
                for n, f in m["cpu_by_count"].items()))
        sl = m["slow"]
        if sl["updates"]:
            print(f"    {sl['updates']} updates over {SLOW_UPDATE_MS:g} ms, on average: "
                  f"{sl['wall_ms_mean']} ms wall = {sl['cpu_ms_mean']} CPU + "
                  f"{sl['runqueue_ms_mean']} ready but not running (other processes) + "
                  f"{sl['lock_wait_ms_mean']} asleep (the interpreter lock); meanwhile, CPU ms of: "
                  + ", ".join(f"{k} {v}" for k, v in sl["others_cpu_ms_mean"].items()))
        print(f"  pictures: {r['frames']} frames, {r['files_written']} files written, "
              f"{r['cpu_ms_per_frame_p50']} ms CPU per frame (max {r['cpu_ms_per_frame_max']}), "
              f"{r['wall_ms_per_frame_p50']} ms wall (gave way to the localizer {r['gave_way']} "
              f"times, {r['gave_way_ms_total']} ms in all); {r['map_requests']} map requests, "
              f"p50 {r['map_request_ms_p50']} ms, p99 {r['map_request_ms_p99']} ms"
              + ("" if page_answered else " (the page's client did not report them in 10 s)"))
        print(f"  memory: {mem['start']} MB at the start, {mem['after_warmup']} MB after the "
              f"warm-up, {mem['end']} MB at the end, {mem['peak']} MB at the most (the start's "
              f"tables and search included); slope {mem['slope_mb_per_min']} MB/min   "
              "(goal ≤ 150 MB, ≤ 0.5 MB/min over --seconds 600)")
        print(f"  threads {threads0} → {threads1}")
        st = figures["stop_latency_ms"]
        print(f"  STOP latency (POST /api/stop → @S at the base emulator), {st['stops']} stops: "
              f"p50 {st['p50']} ms, p99 {st['p99']} ms, max {st['max']} ms   (goal p99 ≤ 50 ms)")
        r = st["during_replan"]
        print(f"    of them {r['stops']} while the navigator lock was held (planning): "
              f"p99 {r['p99']} ms, max {r['max']} ms; {st['missed']} without an @S within 1 s")
        return 0
    finally:
        cleanup()


#: the warm-up waits at most this long past ``--warmup`` for the daemon to be localized
WARMUP_LOCALIZE_MAX_S = 60.0


def _startup_figures(mcl: Any, warmup_s: float) -> dict:
    """The MCL updates of the warm-up (finding the place), before the bench clears them."""
    ms = np.array(mcl.update_ms_log, dtype=float)
    n = np.array(mcl.update_particles_log, dtype=float)
    return {"warmup_s": round(warmup_s, 1), "localized": bool(mcl.d.state.localization.get()
                                                              .localized),
            "mcl_updates": int(ms.size), "mcl_p50_ms": _pct(ms, 50), "mcl_p99_ms": _pct(ms, 99),
            "particles_max": int(n.max()) if n.size else None}


def _by_count(counts: np.ndarray, values: np.ndarray, most: int = 3) -> dict:
    """p50/p99 of ``values`` at each of the ``most`` particle counts the filter ran most often
    (the usual count and the coarse counts while it is unsure)."""
    out = {}
    kinds, freq = np.unique(counts, return_counts=True)
    for n in kinds[np.argsort(-freq, kind="stable")][:most]:
        at = values[counts == n]
        out[str(int(n))] = {"updates": int(at.size), "p50": _pct(at, 50), "p99": _pct(at, 99)}
    return out


def _mcl_waits(trace: UpdateTrace) -> dict:
    """Over the updates slower than the trace's ``slow_ms``: how many; their mean wall ms, own
    CPU ms, ms runnable but not running (other processes had the cores), and the rest
    (sleeping: the interpreter lock); the mean CPU ms the other threads used meanwhile, by
    thread (the lock's other holders; on 2 cores part of it ran beside the update)."""
    n = trace.slow
    if not n:
        return {"updates": 0}
    wall, cpu, queued = (round(v / n, 2) for v in trace.slow_sums)
    mean = {name: round(v / n, 2) for name, v in sorted(trace.slow_others.items())}
    return {"updates": n, "wall_ms_mean": wall, "cpu_ms_mean": cpu, "runqueue_ms_mean": queued,
            "lock_wait_ms_mean": round(wall - cpu - queued, 2),
            "others_cpu_ms_mean": {k: v for k, v in sorted(mean.items(), key=lambda kv: -kv[1])
                                   if v >= 0.01}}


def _percentiles(values: list[float]) -> dict[str, float | None]:
    return {"p50": _pct(values, 50), "p99": _pct(values, 99), "max": _pct(values, 100)}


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
