"""``mikes bench realdata LOG``: the localizer on a real laser log, against its corrected poses.

A CARMEN log (:mod:`mikes.carmen`) holds real scans of a real building and SLAM-corrected poses,
the reference. Without ``--map`` the map is the log's own (:mod:`mikes.occupancy`, 5 cm), written
as a ROS map_server YAML + PGM into ``--out``. Odometry is made from the reference increments
with seeded noise (:mod:`mikes.bench.odometry_noise`, ``--noise K`` scales its α). The localizer
is driven only through its public API, as README shows: ``Mcl(...)``, ``init_pose`` or
``init_global``, then per scan ``predict(OdometryDelta.between(prev, now))``, ``update(scan)``,
``estimate()``. A loaded map's frame is its world frame (a ROS map's ``origin`` included), so
the log's poses are given to the filter, read from it and reported as they are.

Run ``k`` (0-based) of ``--runs N`` uses seed ``S + k``: its odometry noise and the filter's
random numbers come from it alone, so a seed repeats a run exactly.

Figures per run and pooled over the runs (errors in the world frame against the reference pose
of the same scan, one value per filter update, i.e. per scan that ``update`` did not skip):

* position error median / p95 / max / RMSE and heading error median / p95 after convergence.
  Convergence: tracking start (``init_pose`` at the first reference pose) after the first
  ``--settle`` scans (default 50); global start (uniform prior) at the first update flagged
  localized within ``--off-mm`` (0.5 m) of the reference: "localized at the right place";
* the fraction of updates flagged localized (after convergence, and over the whole run);
* updates flagged localized while more than ``--off-mm`` off (the whole run);
* travel until first localized, and until localized at the right place (global start);
* update time (``predict`` + ``update`` + ``estimate``) median / p95, wall clock and CPU time
  (``process_time``: what a loaded machine does not inflate). Set ``OPENBLAS_NUM_THREADS=1``
  for one core (printed).

It writes ``NAME-START-seedS.png`` per run: the map, the reference and estimated trajectories and
the points where the estimate was more than ``--off-mm`` off. ``--peer amcl`` runs nav2's AMCL
core (:mod:`mikes.bench.amcl_peer`) on the same map, scans and noisy odometry in the same run.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from mikes.bench.trace import Trace
from mikes.errors import MikesError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("log", metavar="LOG", help="CARMEN log (FLASER/ROBOTLASER1, plain or .gz)")
    parser.add_argument("--map", metavar="YAML", help="map to localize on (a ROS map_server YAML "
                        "or the lab's SVG, in the log's world frame); default: build it from "
                        "the log's corrected poses")
    parser.add_argument("--noise", type=float, default=1.0, metavar="K",
                        help="odometry noise: α scaled by K (default 1: about 10 %%; 0: perfect)")
    parser.add_argument("--seed", type=int, default=1, metavar="S", help="seed of the first run")
    parser.add_argument("--runs", type=int, default=1, metavar="N", help="runs, seeds S…S+N−1")
    parser.add_argument("--start", choices=("track", "global"), default="track",
                        help="track: start at the first reference pose; global: uniform prior")
    parser.add_argument("--beams", type=int, default=None, metavar="N",
                        help="beams per update (default: mcl.beams of the config)")
    parser.add_argument("--peer", choices=("amcl",), default=None,
                        help="also run nav2's AMCL core (PyPI amcl, the 'bench' extra)")
    parser.add_argument("--out", default="out/bench-realdata", metavar="DIR",
                        help="directory for the PNGs and the built map")
    parser.add_argument("--json", action="store_true", help="also print one JSON object")
    parser.add_argument("--scan-duration-s", type=float, default=None, metavar="S",
                        help="sweep time of one scan (CARMEN does not record it; default "
                        "1/75 s, a SICK LMS 2xx mirror turn)")
    parser.add_argument("--max-range-m", type=float, default=None, metavar="M",
                        help="readings at or beyond are 'no return' (default: from the log)")
    parser.add_argument("--settle", type=int, default=50, metavar="SCANS",
                        help="tracking start: scans before the figures count (default 50)")
    parser.add_argument("--off-mm", type=float, default=500.0, metavar="MM",
                        help="an estimate farther than this from the reference is 'off'")


# --------------------------------------------------------------------------------------------
# One run


def localizer_params(mcl_params, max_range_m: float, beams: int | None = None):
    """The config's ``mcl`` section for a log: no compass (the logs have none), ``beams`` if
    given, and the log's scanner range. That scanner is not the robot's A2: its own maximum
    range, not the robot's 8 m, says which readings are returns (a SICK sees corridor-end walls
    20-50 m away; dropping those beams leaves the position along a corridor to the odometry)."""
    params = replace(mcl_params, compass_enabled=False, range_max_mm=1000.0 * max_range_m)
    return params if beams is None else replace(params, beams=beams)


def run_mcl(bmap, mcl_params, robot, scans, ref, odo, start: str, seed: int,
            field_: tuple, odometry_params=None, noise_alphas=None) -> Trace:
    """The mikes localizer through its public API (README), one scan at a time, with the
    daemon's odometry self-calibration between the odometry and ``predict`` (told the
    bench's per-step odometry noise, ``noise_alphas``)."""
    from mikes.geometry import Pose
    from mikes.mcl import Mcl
    from mikes.mcl.calibration import OdometryCalibration
    from mikes.odometry import OdometryDelta

    rng = np.random.default_rng([seed, 1])
    mcl = Mcl(bmap, mcl_params, robot, rng, field=field_)
    cal = OdometryCalibration(odometry_params, None if noise_alphas is None else (
        noise_alphas.rot_from_rot, noise_alphas.rot_from_trans, noise_alphas.trans_from_trans,
        noise_alphas.trans_from_rot))
    if start == "track":
        mcl.init_pose(Pose(*ref[0]))
    else:
        mcl.init_global(compass_deg=None)
    n = len(scans)
    est = np.zeros((n, 3))
    loc = np.zeros(n, dtype=bool)
    upd = np.zeros(n, dtype=bool)
    times = np.zeros(n)
    cpu = np.zeros(n)
    parts = np.zeros(n, dtype=np.int64)
    prev = Pose(*odo[0])
    for i, scan in enumerate(scans):
        now = Pose(*odo[i])
        t0, c0 = time.perf_counter(), time.process_time()
        if i:
            mcl.predict(cal.predict(OdometryDelta.between(prev, now)))
        upd[i] = mcl.update(scan)
        e = mcl.estimate()
        if upd[i]:
            cal.update(e, mcl.gate)
        times[i] = time.perf_counter() - t0
        cpu[i] = time.process_time() - c0
        prev = now
        est[i] = (e.pose.x_mm, e.pose.y_mm, e.pose.heading_rad)
        loc[i] = e.localized
        parts[i] = e.n_particles
    return Trace("mikes", est, loc, upd, times, parts, cpu_s=cpu,
                 extra={"odometry_calibration": cal.figure().as_dict()})


# --------------------------------------------------------------------------------------------
# Figures


def _q(v: np.ndarray, q: float) -> float | None:
    return round(float(np.quantile(v, q)), 1) if len(v) else None


def figures(trace: Trace, ref: np.ndarray, travel_mm: np.ndarray, start: str, settle: int,
            off_mm: float) -> dict[str, Any]:
    """The bench's figures of one run (see the module docstring)."""
    from mikes.geometry import wrap_angle

    err = np.hypot(trace.est[:, 0] - ref[:, 0], trace.est[:, 1] - ref[:, 1])
    herr = np.degrees(np.abs(wrap_angle(trace.est[:, 2] - ref[:, 2])))
    u = trace.updated
    idx = np.flatnonzero(u)
    right = u & trace.localized & (err <= off_mm)
    first_loc = np.flatnonzero(u & trace.localized)
    first_right = np.flatnonzero(right)
    if start == "track":
        conv = min(settle, len(err))
    else:
        conv = int(first_right[0]) if len(first_right) else len(err)
    after = idx[idx >= conv]
    e, h = err[after], herr[after]
    out = {
        "updates": int(len(idx)),
        "scans": int(len(err)),
        "converged_at_scan": int(conv) if conv < len(err) else None,
        "error_mm": {"median": _q(e, 0.5), "p95": _q(e, 0.95),
                     "max": round(float(e.max()), 1) if len(e) else None,
                     "rmse": round(float(np.sqrt(np.mean(e**2))), 1) if len(e) else None},
        "heading_error_deg": {"median": _q(h, 0.5), "p95": _q(h, 0.95)},
        "localized_fraction": round(float(trace.localized[after].mean()), 3) if len(e) else None,
        "localized_fraction_all": round(float(trace.localized[idx].mean()), 3) if len(idx) else 0,
        "localized_while_off": int(np.count_nonzero(u & trace.localized & (err > off_mm))),
        "has_localized_flag": bool(trace.extra.get("has_localized_flag", True)),
        "off_updates_after_convergence": int(np.count_nonzero(e > off_mm)),
        "travel_to_first_localized_m": (round(float(travel_mm[first_loc[0]]) / 1000, 2)
                                        if len(first_loc) else None),
        "travel_to_right_place_m": (round(float(travel_mm[first_right[0]]) / 1000, 2)
                                    if len(first_right) else None),
        "particles_median": (int(np.median(trace.particles[idx]))
                             if len(idx) and trace.extra.get("particle_count_known", True)
                             else None),
    }
    out["update_ms"] = _quantiles_ms(trace.time_s[idx])
    out["update_cpu_ms"] = _quantiles_ms(None if trace.cpu_s is None else trace.cpu_s[idx])
    out["_err"] = err
    out["_after"] = after
    out["_herr"] = h
    return out


def pooled(runs: list[dict[str, Any]], traces: list[Trace], max_travel_m: float) -> dict:
    """Figures over all runs: errors and times pooled, counts summed."""
    e = np.concatenate([r["_err"][r["_after"]] for r in runs]) if runs else np.zeros(0)
    right = [r["travel_to_right_place_m"] for r in runs]
    return {
        "runs": len(runs),
        "error_mm": {"median": _q(e, 0.5), "p95": _q(e, 0.95),
                     "max": round(float(e.max()), 1) if len(e) else None,
                     "rmse": round(float(np.sqrt(np.mean(e**2))), 1) if len(e) else None},
        "heading_error_deg": {
            "median": _q(np.concatenate([r["_herr"] for r in runs]), 0.5),
            "p95": _q(np.concatenate([r["_herr"] for r in runs]), 0.95)},
        "has_localized_flag": all(r["has_localized_flag"] for r in runs),
        "localized_fraction": _mean([r["localized_fraction"] for r in runs]),
        "localized_while_off": int(sum(r["localized_while_off"] for r in runs)),
        "right_place_within_m": max_travel_m,
        "runs_at_right_place_in_time": int(sum(1 for v in right
                                               if v is not None and v <= max_travel_m)),
        "update_ms": _quantiles_ms(np.concatenate([t.time_s[t.updated] for t in traces])),
        "update_cpu_ms": _quantiles_ms(
            None if any(t.cpu_s is None for t in traces)
            else np.concatenate([t.cpu_s[t.updated] for t in traces])),
    }


def _quantiles_ms(t_s: np.ndarray | None) -> dict[str, float | None]:
    """Median and p95 of per-update times (s) in ms; None without them."""
    ok = t_s is not None and len(t_s) > 0
    return {k: (round(float(np.quantile(t_s, q)) * 1e3, 2) if ok else None)
            for k, q in (("median", 0.5), ("p95", 0.95))}


def _mean(vals: list) -> float | None:
    v = [x for x in vals if x is not None]
    return round(float(np.mean(v)), 3) if v else None


# --------------------------------------------------------------------------------------------
# Inputs


def load_inputs(args: argparse.Namespace, config) -> tuple[Any, Any, Path]:
    """The log, the map (given or built from the log), and the map's YAML/SVG path."""
    from mikes.carmen import SICK_SWEEP_S, read_log
    from mikes.mapmodel import load_map
    from mikes.occupancy import build_occupancy, write_ros_map

    duration = SICK_SWEEP_S if args.scan_duration_s is None else args.scan_duration_s
    log = read_log(args.log, duration_s=duration, max_range_m=args.max_range_m)
    if args.map:
        map_path = Path(args.map)
    else:
        stem = Path(args.log).name.split(".")[0]
        omap = build_occupancy([s.pose for s in log.scans], [s.scan for s in log.scans])
        map_path = write_ros_map(omap, Path(args.out) / f"{stem}-map.yaml")
    bmap = load_map(map_path, config.map, config.robot)
    return log, bmap, map_path


def reference_in_map(log, bmap, map_path: Path) -> np.ndarray:
    """The log's poses, ``(N, 3)``, checked to lie in the map's area; a pose off it is an error."""
    world = np.asarray(log.poses, dtype=np.float64)
    off = ~np.asarray(bmap.in_bounds(world[:, 0], world[:, 1]), dtype=bool).reshape(-1)
    if off.any():
        i = int(np.flatnonzero(off)[0])
        x0, y0, x1, y1 = (v / 1000.0 for v in bmap.bounds_mm)
        raise MikesError(
            f"{log.path}: line {log.scans[i].line}: pose ({world[i, 0] / 1000:.2f}, "
            f"{world[i, 1] / 1000:.2f}) m lies outside the map {map_path} (x "
            f"{x0:.2f}…{x1:.2f}, y {y0:.2f}…{y1:.2f} m); {int(off.sum())} of {len(off)} "
            "poses are off")
    return world.copy()


# --------------------------------------------------------------------------------------------
# Picture


def draw_run(bmap, ref: np.ndarray, traces: list[Trace], runs: list[dict], off_mm: float,
             path: Path, title: str) -> Path:
    """Map, reference and estimated trajectories, and where each estimate was off."""
    from mikes.render.mapview import MapView

    span_m = max(bmap.width_mm, bmap.height_mm) / 1000.0
    view = MapView.for_map(bmap, float(np.clip(1400.0 / span_m, 4.0, 40.0)))
    view.draw_map(bmap, labels=False, goals=False)
    view.draw_path(ref[:, :2], (0.0, 0.65, 0.2), width=2.0, label="reference (corrected poses)")
    colours = [(0.0, 0.45, 0.85), (0.9, 0.5, 0.0)]
    off_colours = [(0.85, 0.0, 0.0), (0.6, 0.0, 0.6)]
    for trace, fig, colour, off_colour in zip(traces, runs, colours, off_colours, strict=False):
        sel = np.flatnonzero(trace.updated)
        est, rxy = trace.est[sel, :2], ref[sel, :2]
        # a jump (the estimate moved a metre more than the robot did) breaks the line
        jump = (np.hypot(*np.diff(est, axis=0).T)
                > np.hypot(*np.diff(rxy, axis=0).T) + 1000.0)
        cuts = np.flatnonzero(jump) + 1
        for k, part in enumerate(np.split(est, cuts)):
            view.draw_path(part, colour, width=1.2,
                           label=f"{trace.name} estimate (broken at jumps)" if k == 0 else None)
        bad = trace.updated & (fig["_err"] > off_mm)
        if bad.any():
            view.draw_points(trace.est[bad, :2], colour=off_colour, size_px=4,
                             label=f"{trace.name} > {off_mm / 1000:g} m off")
    view.draw_title(title, "the map file's world frame, y up")
    view.finish()
    return view.save_png(path)


# --------------------------------------------------------------------------------------------
# The command


def _line(name: str, f: dict) -> str:
    e, h, t, c = f["error_mm"], f["heading_error_deg"], f["update_ms"], f["update_cpu_ms"]

    def v(x, fmt="{:.0f}"):
        return "–" if x is None else fmt.format(x)

    flag = f.get("has_localized_flag", True)
    loc = (f"localized {v(f['localized_fraction'], '{:.0%}')}, localized while off "
           f"{f['localized_while_off']}" if flag else "no localized flag")
    s = (f"{name:6s} error median {v(e['median'])} / p95 {v(e['p95'])} / max {v(e['max'])} mm, "
         f"RMSE {v(e['rmse'])} mm; heading median {v(h['median'], '{:.1f}')} / p95 "
         f"{v(h['p95'], '{:.1f}')}°; {loc}; update median "
         f"{v(t['median'], '{:.1f}')} / p95 {v(t['p95'], '{:.1f}')} ms (CPU "
         f"{v(c['median'], '{:.1f}')} / {v(c['p95'], '{:.1f}')} ms)")
    return s


def run(args: argparse.Namespace, config) -> int:
    from mikes.bench.odometry_noise import NoiseAlphas, noisy_odometry
    from mikes.mcl.sensor import refined_distance_field

    if args.runs < 1:
        raise MikesError(f"--runs must be at least 1, got {args.runs}")
    if not args.noise >= 0:
        raise MikesError(f"--noise must be ≥ 0, got {args.noise}")
    peer = None
    if args.peer == "amcl":
        from mikes.bench.amcl_peer import AmclPeer

        AmclPeer.check_available()
        peer = AmclPeer
    log, bmap, map_path = load_inputs(args, config)
    ref = reference_in_map(log, bmap, map_path)
    params = localizer_params(config.mcl, log.max_range_m, args.beams)
    # The log's poses are the laser's: no mounting offset, no hidden sector.
    robot = replace(config.robot, lidar_offset_mm=0.0, lidar_rear_sector_deg=[0.0, 0.0])
    scans = [s.scan for s in log.scans]
    step = np.hypot(*np.diff(ref[:, :2], axis=0).T)
    travel = np.concatenate([[0.0], np.cumsum(step)])
    turns = np.degrees(np.abs(np.diff(np.unwrap(ref[:, 2]))))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    stem = Path(args.log).name.split(".")[0]
    threads = os.environ.get("OPENBLAS_NUM_THREADS")
    print(f"bench realdata {log.path}: {len(scans)} scans of {len(scans[0])} beams, "
          f"{travel[-1] / 1000:.0f} m of travel, steps up to {step.max() / 1000:.2f} m and "
          f"{turns.max():.0f}°, {log.repaired_stamps} time stamps repaired; map {map_path} "
          f"({bmap.width_mm / 1000:.1f} × {bmap.height_mm / 1000:.1f} m, origin "
          f"{bmap.origin_mm[0] / 1000:.2f}, {bmap.origin_mm[1] / 1000:.2f} m); start "
          f"{args.start}, noise ×{args.noise:g}, {params.beams} beams; "
          f"OPENBLAS_NUM_THREADS={threads}, load average {os.getloadavg()[0]:.1f} on "
          f"{os.cpu_count()} CPUs")
    field_ = refined_distance_field(bmap)
    alphas = NoiseAlphas().scaled(args.noise)
    results: dict[str, list] = {"mikes": [], "amcl": []}
    traces: dict[str, list] = {"mikes": [], "amcl": []}
    peer_model = None
    if peer is not None and args.start != "track":
        print("  (--peer amcl skipped: the amcl package has no global initialisation; it runs "
              "with --start track)")
    elif peer is not None:
        peer_model = peer(bmap, log.max_range_m, params.init_spread_mm, params.init_spread_deg)
    for k in range(args.runs):
        seed = args.seed + k
        odo = noisy_odometry(ref, alphas, np.random.default_rng([seed, 0]))
        run_traces = [run_mcl(bmap, params, robot, scans, ref, odo, args.start, seed, field_,
                              config.odometry, alphas)]
        if peer_model is not None:
            run_traces.append(peer_model.run(scans, ref, odo, args.start, seed))
        figs = []
        for tr in run_traces:
            f = figures(tr, ref, travel, args.start, args.settle, args.off_mm)
            results[tr.name].append(f)
            traces[tr.name].append(tr)
            figs.append(f)
            print(f"  seed {seed} {_line(tr.name, f)}"
                  + _travel_note(f, args.start), flush=True)
            fig = tr.extra.get("odometry_calibration")
            if fig is not None:
                f["odometry_calibration"] = fig
                print(f"    odometry calibration: scale {fig['scale']:.4f} ± "
                      f"{fig['scale_sigma']:.4f}, drift {fig['drift_deg_per_m']:.2f} °/m, turn "
                      f"scale {fig['turn_scale']:.4f}; stretches used {fig['stretches_used']}, "
                      f"rejected {fig['stretches_rejected']}, dropped "
                      f"{fig['stretches_dropped']}", flush=True)
        png = draw_run(bmap, ref, run_traces, figs, args.off_mm,
                       out / f"{stem}-{args.start}-seed{seed}.png",
                       f"{stem}: {args.start} start, seed {seed}, noise ×{args.noise:g}")
        print(f"  wrote {png}")
    summary: dict[str, Any] = {"bench": "realdata", "log": log.path, "map": str(map_path),
                               "start": args.start, "noise": args.noise, "seed": args.seed,
                               "runs": args.runs, "beams": params.beams}
    for name in ("mikes", "amcl"):
        if not results[name]:
            continue
        pool = pooled(results[name], traces[name], 10.0)
        summary[name] = pool
        summary[name]["per_run"] = [{k: v for k, v in f.items() if not k.startswith("_")}
                                    for f in results[name]]
        right = (f"; localized at the right place within 10 m in "
                 f"{pool['runs_at_right_place_in_time']} of {pool['runs']} runs"
                 if args.start == "global" else "")
        print(f"  all {args.runs} runs: {_line(name, pool)}{right}")
    if "amcl" in summary:
        m, a = summary["mikes"], summary["amcl"]
        if m["error_mm"]["rmse"] is not None and a["error_mm"]["rmse"]:
            cpu = ""
            if m["update_cpu_ms"]["median"] and a["update_cpu_ms"]["median"]:
                cpu = (f", CPU {m['update_cpu_ms']['median'] / a['update_cpu_ms']['median']:.2f}")
            print(f"  RMSE mikes / amcl = {m['error_mm']['rmse'] / a['error_mm']['rmse']:.3g}; "
                  f"update time (median) mikes / amcl = "
                  f"{m['update_ms']['median'] / a['update_ms']['median']:.2f} (wall clock){cpu}")
    if args.json:
        print(json.dumps(summary))
    return 0


def _travel_note(f: dict, start: str) -> str:
    if start != "global":
        return ""
    a, b = f["travel_to_first_localized_m"], f["travel_to_right_place_m"]
    fmt = lambda v: "never" if v is None else f"{v:.1f} m"  # noqa: E731
    return f"; first localized after {fmt(a)}, at the right place after {fmt(b)}"

