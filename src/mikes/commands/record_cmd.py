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


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``mikes record`` and ``mikes replay``."""
    p = sub.add_parser("record", help="record the raw bytes of both serial links to a file",
                       description=__doc__.split("\n\n")[1])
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
) -> dict[str, Any]:
    """Record both links into ``output`` for ``seconds`` (or until ``stop`` is set).

    ``actions`` are ``(t_s, fn)`` run at ``t_s`` seconds after the links start (drive the
    robot, unplug an emulator); with ``wait_for_data_s`` the clock starts only once the links
    deliver (the lidar's bring-up done), at most that long. Returns counts for a printout.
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
            while not stop.is_set():
                elapsed = time.monotonic() - ctx.t0_s
                while pending and pending[0][0] <= elapsed:
                    pending.pop(0)[1](ctx)
                if seconds is not None and elapsed >= seconds:
                    break
                stop.wait(0.005)
            for link in links:
                link.close()
            links = []
            return {"records": rec.records, "bytes": rec.bytes,
                    "base": base.counters if base else None,
                    "lidar": lidar.counters if lidar else None}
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

    config = load_args_config(args)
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
    return 0
