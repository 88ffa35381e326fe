"""``mikes record`` and ``mikes replay``: raw bytes of both links to a file, and back.

``mikes record -o FILE [--seconds N] [--sim]`` opens both links (the real devices, or with
``--sim`` the emulators), tees every byte they read and write into FILE (format: the docstring
of :mod:`mikes.recording`) and stops after N seconds or at Ctrl-C. The robot is not driven (the
lidar spins: the link's bring-up runs). ``mikes replay FILE`` feeds the bytes back through the
codecs and prints what they hold.
"""

from __future__ import annotations

import argparse
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mikes.commands import plain


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``mikes record`` and ``mikes replay``."""
    p = sub.add_parser("record", help="record the raw bytes of both serial links to a file",
                       description=plain(__doc__.split("\n\n")[1]))
    p.add_argument("-o", "--output", required=True, metavar="FILE", help="recording to write")
    p.add_argument("--seconds", type=float, default=None, metavar="N",
                   help="stop after N seconds (default: at Ctrl-C)")
    p.add_argument("--sim", dest="record_sim", action="store_true",
                   help="record the built-in emulators instead of /dev/base, /dev/lidar")
    p.add_argument("--only", choices=("base", "lidar"), help="record one device only")
    p.set_defaults(func=run_record)
    r = sub.add_parser("replay", help="feed a recording through the codecs and summarise it")
    r.add_argument("file", metavar="FILE", help="a recording made by mikes record")
    r.add_argument("--firmware", choices=("current", "2017", "2016"),
                   help="base status-line variant (default: the recording's)")
    r.add_argument("--localize", action="store_true",
                   help="also run odometry and MCL over it as the daemon would: trajectory "
                   "PNG, per-update JSON lines and a summary in --out")
    r.add_argument("--out", default="out/replay", metavar="DIR",
                   help="directory for the --localize outputs (default out/replay)")
    r.set_defaults(func=run_replay)


@dataclass
class CaptureContext:
    """What a capture action can reach: the links, the simulator (or None), the start time."""

    base_link: Any
    lidar_link: Any
    sim: Any
    t0_s: float


Action = tuple[float, Callable[[CaptureContext], None]]


def capture(
    config: Any,
    output: str | Path,
    seconds: float | None,
    *,
    sim: bool = False,
    devices: Sequence[str] = ("base", "lidar"),
    actions: Sequence[Action] = (),
    stop: threading.Event | None = None,
    sim_options: dict[str, Any] | None = None,
    wait_for_data_s: float = 0.0,
    truth_every_s: float | None = None,
) -> dict[str, Any]:
    """Record both links into ``output`` for ``seconds`` (or until ``stop`` is set).

    ``actions`` are ``(t_s, fn)`` run at ``t_s`` seconds after the links start (drive the
    robot, unplug an emulator); with ``wait_for_data_s`` the clock starts only once the links
    deliver (the lidar's bring-up done), at most that long. Returns counts for a printout;
    with ``sim`` and ``truth_every_s`` also ``truth``: the simulated robot's true pose every
    that many seconds, ``[t_s, x_mm, y_mm, heading_rad]`` on the recording's clock.
    """
    from mikes.io.base_link import BaseLink
    from mikes.io.lidar_link import LidarLink
    from mikes.recording import Recorder
    from mikes.sim.emulators import start_sim

    stop = stop or threading.Event()
    session = None
    base_params, lidar_params = config.base, config.lidar
    if sim:
        session = start_sim(config, devices=tuple(devices), **(sim_options or {}))
        base_params, lidar_params = session.link_params(config)
    meta = {
        "source": "sim" if sim else "devices",
        "devices": {
            "base": {"device": base_params.device, "firmware": base_params.firmware,
                     "baud": base_params.baud},
            "lidar": {"device": lidar_params.device, "bauds": list(lidar_params.bauds),
                      "scan_mode": lidar_params.scan_mode},
        },
    }
    links: list[Any] = []
    try:
        with Recorder(output, meta=meta) as rec:
            base = BaseLink(base_params, tee=rec) if "base" in devices else None
            lidar = LidarLink(lidar_params, tee=rec) if "lidar" in devices else None
            links = [x for x in (base, lidar) if x is not None]
            for link in links:
                link.start()
            deadline = time.monotonic() + wait_for_data_s
            while time.monotonic() < deadline and not stop.is_set():
                if all(not link.stale for link in links):
                    break
                time.sleep(0.01)
            ctx = CaptureContext(base, lidar, session, time.monotonic())
            pending = sorted(actions, key=lambda a: a[0])
            truth: list[list[float]] = []
            next_truth = 0.0
            while not stop.is_set():
                elapsed = time.monotonic() - ctx.t0_s
                while pending and pending[0][0] <= elapsed:
                    pending.pop(0)[1](ctx)
                if session is not None and truth_every_s and elapsed >= next_truth:
                    session.robot.advance()
                    p = session.robot.true_pose
                    truth.append([time.monotonic() - rec.t0_s, p.x_mm, p.y_mm, p.heading_rad])
                    next_truth = elapsed + truth_every_s
                if seconds is not None and elapsed >= seconds:
                    break
                stop.wait(0.005)
            for link in links:
                link.close()
            links = []
            return {"records": rec.records, "bytes": rec.bytes,
                    "base": base.counters if base else None,
                    "lidar": lidar.counters if lidar else None, "truth": truth}
    finally:
        for link in links:
            link.close()
        if session is not None:
            session.close()


def run_record(args: argparse.Namespace) -> int:
    """``mikes record``."""
    import logging

    from mikes.commands.sim_cmd import stop_on_signals
    from mikes.config import load_args_config
    from mikes.paths import output_file

    config = load_args_config(args)
    output_file(args.output, "-o")
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    sim = bool(args.record_sim or getattr(args, "sim", False) or config.sim)
    if sim:
        from mikes.commands.sim_cmd import sim_config

        config = sim_config(args, config)
    devices = (args.only,) if args.only else ("base", "lidar")
    with stop_on_signals() as stop:
        out = capture(config, args.output, args.seconds, sim=sim, devices=devices, stop=stop,
                      wait_for_data_s=10.0)
    print(f"recorded {out['records']} chunks, {out['bytes']} bytes to {args.output}", flush=True)
    return 0


def run_replay(args: argparse.Namespace) -> int:
    """``mikes replay``."""
    from mikes.recording import read_recording, replay

    rec = read_recording(args.file)
    summary = replay(rec, firmware=args.firmware)
    src = rec.header.get("source", "?")
    print(f"{args.file}: format {rec.header.get('version')}, recorded "
          f"{rec.header.get('created_utc', '?')} from {src}, {len(rec.records)} chunks")
    for line in summary.lines():
        print(line)
    if args.localize:
        _localize(args, rec, summary)
    return 0


def _localize(args: argparse.Namespace, rec: Any, summary: Any) -> None:
    """``mikes replay --localize``: odometry + MCL offline (:mod:`mikes.offline`)."""
    import json

    from mikes.config import find_config, load_config
    from mikes.errors import MikesError
    from mikes.mapmodel import load_map, resolve_map_path
    from mikes.offline import localize, summarise, write_outputs

    if not summary.statuses or not summary.scans:
        raise MikesError(f"{args.file}: --localize needs base status lines and lidar scans "
                         f"(it has {len(summary.statuses)} and {len(summary.scans)})")
    cfg_path = find_config(getattr(args, "config", None))
    config = load_config(cfg_path)
    bmap = load_map(resolve_map_path(config.map.path, cfg_path), config.map, config.robot)
    updates = localize(summary.statuses, summary.scans, bmap, config, summary.events,
                       summary.commands)
    result = {"recording": str(args.file), "map": bmap.source, **summarise(updates)}
    paths = write_outputs(updates, result, bmap, Path(args.out), Path(args.file).stem)
    f = result
    print(f"localize: {f['scans']} scans, {f['updates']} filter updates, localized on "
          f"{f['localized_fraction']:.0%}; final pose {f['final_pose']}; update median "
          f"{f['update_ms']['median']} ms")
    print(f"localize: wrote {paths['png']}, {paths['updates']}, {paths['summary']}")
    print(json.dumps(result))
