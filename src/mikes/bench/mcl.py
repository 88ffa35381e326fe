"""``mikes bench mcl``: likelihood-field update time and particle·beam evaluations per second.

Times the sensor update (``LikelihoodFieldModel.log_likelihood``: endpoint transform, cell
index, table lookup, sum) on the bundled map at several particle counts × ``--beams`` beams, and
the same computation as a naive per-particle, per-beam Python loop on fewer particles (scaled to
evaluations per second) in the same run, and prints the ratio. Also times a whole ``Mcl.update``
(sensor + compass + corridor check + resampling policy) at 20 000 particles, and the CPU time of
every update while the simulated robot drives with the filter (``--track-s``), at the particle
counts it really ran. Figures only.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time

import numpy as np


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--particles", default="1000,5000,20000,50000",
                        help="comma-separated particle counts")
    parser.add_argument("--beams", type=int, default=60, help="beams per update")
    parser.add_argument("--repeats", type=int, default=20, help="timed repeats per count")
    parser.add_argument("--naive-particles", type=int, default=300,
                        help="particles for the naive Python loop")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--track-s", type=float, default=60.0, metavar="S",
                        help="simulated seconds of driving with the filter (global start, as "
                        "experiment 6.1.4), timing every update by CPU time (0: skip)")


def _best(fn, repeats: int) -> float:
    """Fastest of ``repeats`` timed calls (the least disturbed by other processes; the median
    is printed too by the callers that care)."""
    return min(_times(fn, repeats))


def _times(fn, repeats: int) -> list[float]:
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return times


def naive_log_likelihood(model, particles: np.ndarray, beams) -> np.ndarray:
    """The same sums as ``model.log_likelihood`` (fine level), one particle and beam at a time."""
    offsets = model.beam_offsets(beams, coarse=False)
    inv = 1.0 / model.cell_mm
    ox, oy = model.origin_mm
    out = np.zeros(len(particles))
    fwd = beams.forward_mm.tolist()
    right = beams.right_mm.tolist()
    offs = offsets.tolist()
    table = model.table
    for i, (x, y, h) in enumerate(particles.tolist()):
        s, c = math.sin(h), math.cos(h)
        total = 0.0
        for f, r, o in zip(fwd, right, offs, strict=True):
            ix = int((x - ox) * inv + 1.0 + f * inv * s + r * inv * c)
            iy = int((y - oy) * inv + 1.0 + f * inv * c - r * inv * s)
            ix = min(max(ix, 0), model.cols + 1)
            iy = min(max(iy, 0), model.rows + 1)
            total += float(table[o + iy * model.stride + ix])
        out[i] = total
    return out


def run(args: argparse.Namespace, config) -> int:
    from mikes.geometry import Pose
    from mikes.mapmodel import load_map
    from mikes.mcl import Mcl
    from mikes.sim.lockstep import LockstepSim

    bmap = load_map(config.map.path, config.map, config.robot)
    rng = np.random.default_rng(args.seed)
    from dataclasses import replace

    params = replace(config.mcl, beams=args.beams)
    mcl = Mcl(bmap, params, config.robot, rng)
    mcl_plain = Mcl(bmap, replace(params, no_return_beams=0), config.robot, rng,
                    field=None)
    start = bmap.sample_free(1, rng)[0]
    sim = LockstepSim(bmap, config, args.seed, Pose(start[0], start[1], 0.5),
                      through_codecs=False)
    _, scans = sim.advance(0.3)
    scan = scans[-1]
    beams_all = mcl.beams(scan)
    beams = mcl_plain.beams(scan)  # the beams alone (no no-return probes)
    b = len(beams)
    model = mcl_plain.sensor
    results = []
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"bench mcl (load average {load:.1f} on {os.cpu_count()} CPUs; times are the fastest "
          f"of {args.repeats}): {b} beams, likelihood field {model.rows}×{model.cols} cells of "
          f"{model.cell_mm:g} mm, threads OPENBLAS={os.environ.get('OPENBLAS_NUM_THREADS')}")
    for n in [int(v) for v in args.particles.split(",")]:
        parts = np.column_stack([bmap.sample_free(n, rng), rng.uniform(-math.pi, math.pi, n)])
        times = _times(lambda parts=parts: model.log_likelihood(parts, beams, coarse=False),
                       args.repeats)
        t, t_med = min(times), float(np.median(times))
        evals = n * b / t
        t_all = _best(lambda parts=parts: mcl.sensor.log_likelihood(parts, beams_all,
                                                                     coarse=False),
                      args.repeats)
        k = len(beams_all.probe_forward_mm)
        results.append({"particles": n, "beams": b, "update_ms": round(t * 1e3, 3),
                        "evaluations_per_s_M": round(evals / 1e6, 1),
                        "update_ms_median": round(t_med * 1e3, 3),
                        "with_no_return_probes_ms": round(t_all * 1e3, 3), "probes": k})
        print(f"  {n:6d} particles × {b} beams: {t * 1e3:8.2f} ms per update (median "
              f"{t_med * 1e3:.2f}), {evals / 1e6:7.1f} M evaluations/s; with the {k} "
              f"no-return probe lookups: {t_all * 1e3:.2f} ms")
    nn = args.naive_particles
    parts = np.column_stack([bmap.sample_free(nn, rng), rng.uniform(-math.pi, math.pi, nn)])
    t0 = time.perf_counter()
    naive = naive_log_likelihood(model, parts, beams)
    t_naive = time.perf_counter() - t0
    vec = model.log_likelihood(parts, beams, coarse=False)
    naive_rate = nn * b / t_naive
    agree = float(np.max(np.abs(naive - vec)))
    big = max(results, key=lambda r: r["particles"] if r["particles"] <= 20000 else -1)
    ratio = big["evaluations_per_s_M"] * 1e6 / naive_rate
    print(f"  naive Python loop ({nn} particles × {b} beams): {naive_rate / 1e6:.3f} M "
          f"evaluations/s (= {t_naive * 1e3 * 20000 / nn:.0f} ms per 20000-particle update); "
          f"vectorised at {big['particles']} is {ratio:.0f}× faster; max difference "
          f"{agree:.2e}")
    # a whole update at 20 000 particles
    ups = []
    for _ in range(5):
        mcl.init_global(n=min(20000, params.particles_max))
        t0 = time.perf_counter()
        mcl.update(scan, compass_deg=0.0, force=True)
        ups.append(time.perf_counter() - t0)
    t_up = float(min(ups))
    print(f"  whole Mcl.update (20000 particles, incl. corridor check, compass, resampling, "
          f"KLD resampling, estimate, probes): {t_up * 1e3:.1f} ms")
    track = tracking_update_cpu_ms(bmap, config, args.seed, args.track_s)
    print(json.dumps({"bench": "mcl", "beams": b, "results": results,
                      "naive_evaluations_per_s_M": round(naive_rate / 1e6, 4),
                      "speedup_vs_naive": round(ratio, 1),
                      "whole_update_ms_20000": round(t_up * 1e3, 2), "tracking": track}))
    return 0


def tracking_update_cpu_ms(bmap, config, seed: int, seconds: float) -> dict:
    """CPU time (process time: a loaded machine barely moves it) of ``predict`` + ``update`` +
    ``estimate`` per scan while the simulated robot drives with the filter from a global start
    (as experiment 6.1.4, without the kidnapping); printed at the counts the filter ran."""
    from mikes.experiments.shared import STEP_S, open_heading, start_pose
    from mikes.mcl import Mcl
    from mikes.navigation.driver import Driver
    from mikes.odometry import Odometry, OdometryDelta
    from mikes.sim.lockstep import LockstepSim

    if seconds <= 0:
        return {}
    rng = np.random.default_rng(seed)
    sim = LockstepSim(bmap, config, seed, start_pose(bmap, rng), through_codecs=False)
    mcl = Mcl(bmap, config.mcl, config.robot, np.random.default_rng(seed + 10_000))
    driver = Driver(config.driver, config.robot, config.safety)
    odo = Odometry(config.robot, config.odometry)
    statuses, _ = sim.advance(0.2)
    for s in statuses:
        odo.update(s)
    compass = statuses[-1].compass_deg if statuses else None
    mcl.init_global(compass_deg=compass)
    last = odo.pose
    by_count: dict[int, list[float]] = {}
    while sim.t_s < seconds:
        statuses, scans = sim.advance(STEP_S)
        for s in statuses:
            odo.update(s)
            compass = s.compass_deg
        for scan in scans:
            delta = OdometryDelta.between(last, odo.pose)
            last = odo.pose
            n = int(mcl.particles.shape[0])
            t0 = time.process_time()
            mcl.predict(delta)
            updated = mcl.update(scan, compass_deg=compass)
            mcl.estimate()
            if updated:
                by_count.setdefault(n, []).append((time.process_time() - t0) * 1e3)
            sim.send(driver.step(open_heading(scan, odo.pose), odo.pose, scan, t_s=sim.t_s))
    out = {}
    for n, ms in sorted(by_count.items(), key=lambda kv: -len(kv[1])):
        a = np.array(ms)
        out[str(n)] = {"updates": int(a.size), "p50_ms": round(float(np.median(a)), 3),
                       "p99_ms": round(float(np.percentile(a, 99)), 3)}
    total = sum(v["updates"] for v in out.values())
    print(f"  tracking ({seconds:g} s simulated, global start, seed {seed}): {total} updates, "
          "CPU per predict + update + estimate:")
    for n, f in list(out.items())[:3]:
        print(f"    at {n} particles ({f['updates']} updates): p50 {f['p50_ms']:.2f} ms, p99 "
              f"{f['p99_ms']:.2f} ms")
    return out
