"""``mikes bench lidar``: RPLidar decode throughput in samples/s, standard and express streams.

Builds realistic byte streams with the device-side encoders of :mod:`mikes.protocol.rplidar`
(revolutions of ~400 samples with angle jitter, 3 % dropouts, the S flag a few degrees before 0°),
then times :class:`~mikes.protocol.rplidar.RplidarDecoder` over them in chunks the size a serial
read returns (``time.perf_counter``, median of a few repetitions, one core, no threads).
The goal (issue 3) is ≥ 1 M samples/s on one core.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import numpy as np

from mikes.params import Config
from mikes.protocol.rplidar import (
    DESCRIPTOR_EXPRESS,
    DESCRIPTOR_SCAN,
    ExpressEncoder,
    RplidarDecoder,
    encode_standard_nodes,
)
from mikes.records import Scan


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--revolutions", type=int, default=300, help="revolutions per stream")
    parser.add_argument("--samples", type=int, default=400, help="samples per revolution")
    parser.add_argument("--chunk", type=int, default=4096,
                        help="bytes per feed() call (a serial read)")
    parser.add_argument("--repeat", type=int, default=5, help="timed repetitions (median)")
    parser.add_argument("--seed", type=int, default=1, help="seed of the synthetic streams")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead")


def build_streams(
    revolutions: int, samples: int, rng: np.random.Generator
) -> tuple[bytes, bytes, int]:
    """Standard and express byte streams (descriptor included) of the same revolutions."""
    step = 360.0 / samples
    standard = [DESCRIPTOR_SCAN]
    express = [DESCRIPTOR_EXPRESS]
    enc = ExpressEncoder()
    for _ in range(revolutions):
        start = 360.0 - rng.uniform(1.0, 4.0)  # S fires a few degrees before 0°
        angles = (start + np.arange(samples) * step + rng.normal(0.0, 0.05, samples)) % 360.0
        ranges = rng.uniform(150.0, 8000.0, samples)
        ranges[rng.random(samples) < 0.03] = 0.0
        quality = np.where(ranges > 0, rng.integers(10, 48, samples), 0)
        standard.append(encode_standard_nodes(angles, ranges, quality, True))
        express.append(enc.encode(angles, ranges))
    return b"".join(standard), b"".join(express), revolutions * samples


def time_decode(data: bytes, chunk: int, repeat: int) -> tuple[float, float, int, int]:
    """Median wall seconds (perf_counter) and CPU seconds (process_time) to decode ``data``
    fed in chunks, with the samples and scans of one run. The CPU time is the figure to trust
    on a loaded machine: the wall time includes waiting for a core."""
    walls = []
    cpus = []
    samples = scans = 0
    for _ in range(max(1, repeat)):
        dec = RplidarDecoder()
        c0 = time.process_time()
        t0 = time.perf_counter()
        n_scans = 0
        for i in range(0, len(data), chunk):
            for ev in dec.feed(data[i : i + chunk], 0.0):
                if isinstance(ev, Scan):
                    n_scans += 1
        walls.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
        samples, scans = dec.samples, n_scans
    return statistics.median(walls), statistics.median(cpus), samples, scans


def run(args: argparse.Namespace, config: Config) -> int:
    rng = np.random.default_rng(args.seed)
    standard, express, _ = build_streams(args.revolutions, args.samples, rng)
    results = {}
    for name, data in (("standard", standard), ("express", express)):
        wall, cpu, samples, scans = time_decode(data, args.chunk, args.repeat)
        results[name] = {
            "bytes": len(data),
            "samples": samples,
            "scans": scans,
            "wall_s": wall,
            "cpu_s": cpu,
            "samples_per_s": samples / wall if wall > 0 else float("inf"),
            "samples_per_cpu_s": samples / cpu if cpu > 0 else float("inf"),
        }
    if args.json:
        print(json.dumps({"chunk_bytes": args.chunk, "repeat": args.repeat, **results}))
        return 0
    print(f"RPLidar decode, {args.revolutions} revolutions × {args.samples} samples, "
          f"{args.chunk}-byte feeds, median of {args.repeat}, one core")
    for name, r in results.items():
        print(f"  {name:8s}: {r['samples_per_s'] / 1e6:6.2f} M samples/s wall "
              f"({r['samples_per_cpu_s'] / 1e6:.2f} M/s of CPU time)  "
              f"{r['samples']} samples, {r['scans']} scans, {r['bytes']} bytes "
              f"in {r['wall_s'] * 1e3:.1f} ms")
    return 0
