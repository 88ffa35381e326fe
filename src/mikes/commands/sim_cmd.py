"""``mikes sim base|lidar|both``: serve the device emulators on pseudo-terminals until stopped.

Prints the device path(s) on one line (flushed) as soon as they are ready, so scripts can read
it, then runs until SIGINT or SIGTERM. Any serial client can open the path: the daemon's links,
a few lines of pyserial, minicom.

- ``mikes sim base``  → ``/dev/pts/5`` (or the ``--link`` symlink)
- ``mikes sim lidar`` → ``/dev/pts/6``
- ``mikes sim both``  → ``base=/tmp/mikes/base lidar=/tmp/mikes/lidar`` (``--link`` is a
  directory that gets the two symlinks; default a temporary one)
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import signal
import sys
import threading
from collections.abc import Iterator

from mikes.commands import plain
from mikes.errors import MikesError


@contextlib.contextmanager
def stop_on_signals() -> Iterator[threading.Event]:
    """An event that SIGINT or SIGTERM sets while the block runs; the previous handlers are
    restored after it (``mikes sim`` and ``mikes record`` also run in-process in tests)."""
    stop = threading.Event()
    previous = {sig: signal.signal(sig, lambda *_: stop.set())
                for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield stop
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def _pose(text: str):
    from mikes.geometry import Pose

    try:
        x, y, h = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"pose {text!r}: expected X_MM,Y_MM,HEADING_DEG (e.g. 17500,6030,90)") from None
    return Pose.from_deg(x, y, h)


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``mikes sim``."""
    p = sub.add_parser("sim", help="serve the base-board and lidar emulators on ptys",
                       description=plain(__doc__),
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("device", choices=("base", "lidar", "both"), help="which emulator(s)")
    p.add_argument("--link", metavar="PATH",
                   help="stable symlink to the device (re-pointed after a re-plug); for 'both' "
                        "a directory that gets 'base' and 'lidar'")
    p.add_argument("--pose", type=_pose, metavar="X,Y,HEADING_DEG",
                   help="true start pose in mm and degrees (default: the config's start_pose)")
    p.add_argument("--map", metavar="PATH", help="map file (default: the config's map.path)")
    p.add_argument("--scenario", metavar="PATH", help="scenario YAML (boxes, people, glass)")
    p.add_argument("--seed", type=int, help="seed of the simulated world (default: config)")
    p.add_argument("--lidar-baud", type=int, default=115200, choices=(115200, 256000),
                   help="the emulated lidar's baud rate (A2M8 115200, A2M12 256000)")
    p.add_argument("--commands-log", metavar="PATH",
                   help="append every command the base emulator reads to PATH, one line each: "
                        "the read's time.monotonic() and the command (benchmarks time it)")
    p.set_defaults(func=run)


def sim_config(args: argparse.Namespace, config, map_path: str | None = None):
    """``config`` with its map path resolved (``--map``, else next to the config file)."""
    import dataclasses

    from mikes.config import find_config
    from mikes.mapmodel import resolve_map_path

    path = map_path or resolve_map_path(config.map.path,
                                        find_config(getattr(args, "config", None)))
    return dataclasses.replace(config, map=dataclasses.replace(config.map, path=str(path)))


def run(args: argparse.Namespace) -> int:
    """Start the emulator(s), print the path(s), serve until a signal."""
    import dataclasses
    import logging
    from pathlib import Path

    from mikes.config import load_args_config
    from mikes.sim.emulators import start_sim

    config = sim_config(args, load_args_config(args), args.map)
    if args.seed is not None:
        config = dataclasses.replace(config, seed=args.seed)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    scenario = None
    if args.scenario:
        from mikes.sim.scenario import load_scenario

        scenario = load_scenario(args.scenario)
    devices = ("base", "lidar") if args.device == "both" else (args.device,)
    kwargs: dict = {"stable_links": False}
    if args.link:
        link = Path(args.link)
        if args.device == "both":
            link.mkdir(parents=True, exist_ok=True)
            kwargs["link_dir"] = link
        else:
            if link.exists() and not link.is_symlink():
                raise MikesError(f"{link}: exists and is not a symlink; refusing to replace it")
            kwargs[f"{args.device}_link"] = link
    elif args.device == "both":
        kwargs["stable_links"] = True

    with stop_on_signals() as stop:
        session = start_sim(config, devices=devices, pose=args.pose, scenario=scenario,
                            lidar_options={"baud": args.lidar_baud}, **kwargs)
        try:
            world = session.robot.world
            pose = world.true_pose
            if hasattr(world.bmap, "contains") and not world.bmap.contains(pose.x_mm, pose.y_mm):
                print(f"mikes sim: warning: start pose {pose} is outside the corridor (the lidar "
                      "sees no walls); give --pose X,Y,HEADING_DEG", file=sys.stderr, flush=True)
            if args.device == "both":
                print(f"base={session.base_path} lidar={session.lidar_path}", flush=True)
            elif args.device == "base":
                print(session.base_path, flush=True)
            else:
                print(session.lidar_path, flush=True)
            log_file = None
            if args.commands_log and session.base is not None:
                log_file = open(args.commands_log, "a", encoding="utf-8")  # noqa: SIM115
                session.base.received = collections.deque()
            while not stop.wait(0.005 if log_file else 0.5):
                if log_file is not None:
                    _log_commands(session.base.received, log_file)
        finally:
            session.close()
            if log_file is not None:
                log_file.close()
    return 0


def _log_commands(received: collections.deque, f) -> None:
    """Append (and take) the commands the base emulator has read since the last call."""
    while received:
        t, cmd = received.popleft()
        f.write(f"{t:.6f} {type(cmd).__name__}\n")
    f.flush()
