"""Headless lockstep simulation: the world, the real codecs, no threads, faster than real time.

``LockstepSim`` is what the experiments, benchmarks and the tuner drive::

    sim = LockstepSim(bmap, config, seed=3, start_pose=Pose.from_deg(2000, 2000, 90))
    sim.send(Velocity(200, 200))                # a base-board command record
    statuses, scans = sim.advance(1.0)          # 50 BaseStatus, 10 Scan per simulated second
    sim.true_pose, sim.t_s, sim.contacts

Timing: the board's loop runs every 20 ms; at each loop boundary ``k·0.02 s`` the world emits a
status line (unless paused by ``@-``). The lidar's samples (taken at their own times, 4000 a
second) are sent in 100 ms batches at ``0.02 + m·0.1 s``. A revolution is complete when the
first samples of the next one arrive (as on the wire), so the ``Scan`` of the revolution
``[m·0.1, (m+1)·0.1)`` comes out at ``(m+1)·0.1 + 0.02 s``, 10 per second, stamped with that
time ``t_s`` (the host's receive time). Its samples were taken over ``[t_s − 0.12, t_s − 0.02]``
from the robot's pose at each sample's time (``simulator.lidar_motion_skew``), so the pose a
scan shows is the one at ``t_s − SCAN_MID_AGE_S``: pair it with odometry interpolated there,
and compare estimates with ``true_pose_at(t_s − SCAN_MID_AGE_S)``. With the skew switched off,
every sample is taken from the pose at ``t_s`` (no lag at all: kinder than the robot).
A command given to :meth:`send` takes effect at once (the next physics step).

With ``through_codecs`` every command goes ``encode_command`` → ``CommandParser`` (host and
device side of the base codec), every status line ``format_status`` → ``BaseDecoder.feed``, and
every lidar sample the RPLidar device encoder (express capsules or standard nodes, as
``config.lidar.scan_mode``) → ``RplidarDecoder.feed``: experiments exercise the real codecs.
Without it the records are passed directly (faster, same content up to wire rounding).
"""

from __future__ import annotations

import logging
import math
from typing import Any

import numpy as np

from mikes.geometry import Pose
from mikes.params import Config
from mikes.protocol import rplidar as rp
from mikes.protocol.base import BaseDecoder, CommandParser, encode_command, format_status
from mikes.records import BaseStatus, Scan, Velocity
from mikes.sim.lidar_model import LidarSamples, WireEncoder
from mikes.sim.scenario import Scenario, random_obstacles
from mikes.sim.world import BOARD_PERIOD_S, World

log = logging.getLogger(__name__)

#: The lidar's samples are sent every this many board loops (100 ms), 20 ms into each
#: revolution: enough for the decoder to see the previous revolution end (express capsules
#: are decoded one capsule late), and 5× fewer encoder/decoder calls than every loop.
LIDAR_FEED_LOOPS = 5
#: How long before its arrival a scan's middle sample was taken (its samples span the 100 ms
#: revolution that ended 20 ms before it arrived).
SCAN_MID_AGE_S = 0.07


class _DirectScans:
    """Samples → Scans without bytes: a revolution ends where the next one's S flag arrives."""

    def __init__(self) -> None:
        self._parts: list[LidarSamples] = []

    def feed(self, s: LidarSamples, t_s: float) -> list[Scan]:
        out: list[Scan] = []
        if len(s) == 0:
            return out
        starts = np.nonzero(s.new_scan)[0]
        cut = [0, *starts.tolist(), len(s)]
        for a, b in zip(cut[:-1], cut[1:], strict=True):
            if a == b:
                continue
            if s.new_scan[a] and self._parts:
                out.append(_assemble(LidarSamples.concat(self._parts), t_s))
                self._parts = []
            if s.new_scan[a] or self._parts:  # nothing before the first S flag is kept
                self._parts.append(_slice(s, a, b))
        return out


def _slice(s: LidarSamples, a: int, b: int) -> LidarSamples:
    return LidarSamples(s.t_s[a:b], s.angles_deg[a:b], s.ranges_mm[a:b], s.quality[a:b],
                        s.new_scan[a:b])


def _assemble(s: LidarSamples, t_s: float) -> Scan:
    order = np.argsort(s.angles_deg, kind="stable")
    ranges = s.ranges_mm[order].astype(np.float64)
    return Scan(t_s, s.angles_deg[order].astype(np.float64), ranges,
                s.quality[order].astype(np.uint8), ranges > 0)


class LockstepSim:
    """One simulated robot run headless in lockstep (see the module docstring).

    ``bmap`` a :class:`mikes.mapmodel.BuildingMap`; ``config`` the whole :class:`Config` (its
    ``simulator``, ``robot``, ``base.firmware`` and ``lidar.scan_mode`` are used); ``seed`` seeds
    every random draw of the world; ``start_pose`` the true start pose.
    """

    def __init__(self, bmap: Any, config: Config, seed: int, start_pose: Pose,
                 scenario: Scenario | None = None, through_codecs: bool = True) -> None:
        self.config = config
        self.world = World(bmap, config.simulator, config.robot, np.random.default_rng(seed),
                           start_pose, scenario)
        self.through_codecs = through_codecs
        self._k = 0  # board loops done; the next status is at (k + 1) · 20 ms
        self._lidar_t = -1.0  # lidar samples up to this time have been sent (from g = 0)
        self.status_count = 0
        self.scan_count = 0
        self.firmware = config.base.firmware
        if through_codecs:
            self.base_decoder = BaseDecoder(self.firmware)
            self.command_parser = CommandParser()
            self._lidar = _make_lidar_pipe(config.lidar.scan_mode)
        else:
            self._lidar = _DirectScans()

    # ------------------------------------------------------------------ state

    @property
    def t_s(self) -> float:
        """Simulated time, s."""
        return self.world.t_s

    @property
    def true_pose(self) -> Pose:
        """Where the robot really is."""
        return self.world.true_pose

    @property
    def contacts(self) -> int:
        """Contacts with walls, boxes or people so far (each touch counted once)."""
        return self.world.contacts

    @property
    def contact_events(self) -> list[tuple[float, str]]:
        """Every contact so far: (t_s, "wall" | "box" | "person")."""
        return self.world.contact_events

    def true_pose_at(self, t_s: float) -> Pose:
        """The true pose at a time within the last 0.5 s (e.g. a scan's mid time,
        ``scan.t_s - SCAN_MID_AGE_S``)."""
        return self.world.true_pose_at(t_s)

    def teleport(self, pose: Pose) -> None:
        """Kidnap the robot: put it at ``pose`` (odometry is not told)."""
        self.world.teleport(pose)

    # ------------------------------------------------------------------ running

    def send(self, cmd: Any) -> None:
        """Give the base board a command record (through the wire codec when enabled)."""
        if self.through_codecs:
            for c in self.command_parser.feed(encode_command(cmd)):
                self.world.apply(c)
        else:
            self.world.apply(cmd)

    def advance(self, dt_s: float) -> tuple[list[BaseStatus], list[Scan]]:
        """Run ``dt_s`` simulated seconds; return the status lines and scans that arrived."""
        statuses: list[BaseStatus] = []
        scans: list[Scan] = []
        end = self.world.t_s + dt_s
        while True:
            boundary = (self._k + 1) * BOARD_PERIOD_S
            if boundary > end + 1e-9:
                break
            self.world.step(boundary - self.world.t_s)
            self.world.t_s = boundary  # no float drift over long runs
            self._k += 1
            if self.world.status_enabled:
                statuses.extend(self._status(boundary))
            if self._k % LIDAR_FEED_LOOPS == 1:
                scans.extend(self._scans(boundary))
        if end - self.world.t_s > 1e-9:
            self.world.step(end - self.world.t_s)
        self.status_count += len(statuses)
        self.scan_count += len(scans)
        return statuses, scans

    def _status(self, t_s: float) -> list[BaseStatus]:
        st = self.world.status(t_s)
        if not self.through_codecs:
            return [st]
        from dataclasses import replace


        if self.firmware != "current":
            st = replace(st, board_us=None)
        return self.base_decoder.feed(format_status(st, self.firmware), t_s)

    def _scans(self, t_s: float) -> list[Scan]:
        samples = self.world.scan_samples(self._lidar_t, t_s)
        self._lidar_t = t_s
        return self._lidar.feed(samples, t_s)


class _WireScans:
    """Samples → device bytes (express capsules or standard nodes) → RplidarDecoder → Scans.

    Like the device: the stream opens with the scan's response descriptor and its first
    revolution starts at an S flag; in standard mode only every other sample is sent (a
    standard scan carries 2 k samples/s at 115200 baud, as the emulator does).
    """

    def __init__(self, scan_mode: str) -> None:
        self.rp = rp
        self.mode = scan_mode
        self.decoder = rp.RplidarDecoder()
        self._wire = WireEncoder(scan_mode)
        self._opened = False

    def feed(self, s: LidarSamples, t_s: float) -> list[Scan]:
        rp = self.rp
        head = b""
        if not self._opened:
            head = rp.DESCRIPTOR_EXPRESS if self.mode == "express" else rp.DESCRIPTOR_SCAN
            self._opened = True
        return self._decode(head + (self._wire.encode(s) or b""), t_s)

    def _decode(self, data: bytes, t_s: float) -> list[Scan]:
        if not data:
            return []
        return [e for e in self.decoder.feed(data, t_s) if isinstance(e, Scan)]


def _make_lidar_pipe(scan_mode: str) -> Any:
    """The lidar's wire path (device encoder → host decoder) or, while the rplidar codec does
    not exist yet, the direct path (logged)."""
    try:
        import mikes.protocol.rplidar  # noqa: F401
    except ImportError:  # pragma: no cover - only while the rplidar codec is being written
        log.warning("mikes.protocol.rplidar not available: scans bypass the lidar codec")
        return _DirectScans()
    return _WireScans(scan_mode)


def run_seconds(sim: LockstepSim, seconds: float, step_s: float = 0.1) -> tuple[int, int]:
    """Advance ``sim`` by ``seconds`` in steps; return (statuses, scans) received (bench aid)."""
    n_st = n_sc = 0
    for _ in range(math.ceil(seconds / step_s)):
        st, sc = sim.advance(step_s)
        n_st += len(st)
        n_sc += len(sc)
    return n_st, n_sc


def measure_speed(bmap: Any, config: Config, seconds: float = 20.0, seed: int = 1
                  ) -> dict[str, float]:
    """Simulated seconds per CPU second (and per wall second) of a robot driving a slow
    spiral in the open: through the codecs, direct, and through the codecs among 6 boxes and
    2 walking people."""
    import time


    free = bmap.sample_free(200, np.random.default_rng(seed))
    x, y = (float(v) for v in free[int(np.argmax(bmap.distance.lookup(free[:, 0],
                                                                        free[:, 1])))])
    crowd = random_obstacles(bmap, np.random.default_rng(seed), 6, 2, keep_clear_xy=[(x, y)])
    out: dict[str, float] = {}
    for key, through, scenario in (("codecs", True, None), ("direct", False, None),
                                   ("codecs_obstacles", True, crowd)):
        sim = LockstepSim(bmap, config, seed, Pose(x, y, 0.0), scenario=scenario,
                          through_codecs=through)
        sim.send(Velocity(200, -100))  # a slow spiral: moving, turning, clear of the walls
        sim.advance(0.5)  # warm up
        t0, w0 = time.process_time(), time.perf_counter()
        n_st, n_sc = run_seconds(sim, seconds)
        cpu, wall = time.process_time() - t0, time.perf_counter() - w0
        out[f"{key}_x_real_time"] = seconds / cpu  # per CPU second (other load excluded)
        out[f"{key}_x_real_time_wall"] = seconds / wall
        out[f"{key}_status_per_s"] = n_st / seconds
        out[f"{key}_scans_per_s"] = n_sc / seconds
    return out


def add_arguments(parser: Any) -> None:
    """``mikes bench sim`` options (this module is a benchmark entry: add_arguments + run)."""
    parser.add_argument("--seconds", type=float, default=20.0, help="simulated seconds per run")
    parser.add_argument("--seed", type=int, default=1, help="seed of the world")


def run(args: Any, config: Config) -> int:
    """Print the lockstep speed figures as JSON (the bundled map of ``config``)."""
    import json

    from mikes.mapmodel import load_map

    bmap = load_map(config.map.path, config.map, config.robot)
    figures = measure_speed(bmap, config, args.seconds, args.seed)
    print(json.dumps({"benchmark": "sim", "simulated_s": args.seconds,
                      **{k: round(v, 1) for k, v in figures.items()}}))
    return 0


if __name__ == "__main__":  # pragma: no cover - `python -m mikes.sim.lockstep`
    import argparse

    ap = argparse.ArgumentParser(description="lockstep simulator speed")
    add_arguments(ap)
    raise SystemExit(run(ap.parse_args(), Config()))
