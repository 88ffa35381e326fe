"""Experiment 6.1.4, driving with MCL: seeded runs from random start poses, uniform prior.

Each run: the simulated robot starts at a random corridor pose, the filter starts global
(uniform over the corridor, headings from the compass), and the robot wanders (the NAVIGATION
helper's :class:`~mikes.navigation.driver.Driver` steering toward the most open direction of
each scan).
Odometry feeds ``predict`` once per scan, the scan and compass feed ``update``. Recorded per
run: travel until the filter first reports ``localized`` (and whether it was right then: within
500 mm and 10°), position and heading errors of the estimate at every localized update before
the kidnapping, and after being teleported to a new random pose (odometry not told) the travel
until it is localized within 500 mm of the truth again (recovered if within 15 m), and
the steps it claimed localized at a wrong place meanwhile.

Prints one JSON object (aggregates + per run) and writes a PNG per run for the first
``--pictures`` runs (map, final particles shaded by weight, true and estimated trajectories).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections import Counter
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mikes.experiments.shared import (
    STEP_S,
    errors,
    loaded_map,
    open_heading,
    start_pose,
    true_odometry_error,
)
from mikes.odometry import Odometry, OdometryDelta

RIGHT_MM = 500.0
RIGHT_DEG = 10.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--runs", type=int, default=50, help="number of seeded runs")
    parser.add_argument("--seed", type=int, default=1, help="seed of the first run")
    parser.add_argument("--travel-m", type=float, default=14.0,
                        help="travel before the kidnapping (at least 5 m after localizing)")
    parser.add_argument("--recover-m", type=float, default=15.0,
                        help="travel allowed after the kidnapping")
    parser.add_argument("--pictures", type=int, default=3, help="PNGs for the first N runs")
    parser.add_argument("--through-codecs", action="store_true",
                        help="send every record through the wire codecs (slower)")
    parser.add_argument("--jobs", type=int, default=1, help="parallel worker processes")


@dataclass
class RunResult:
    seed: int
    localized_travel_m: float | None = None
    localized_right: bool = False
    wrong_localizations: int = 0
    pos_errors_mm: list[float] = field(default_factory=list)
    heading_errors_deg: list[float] = field(default_factory=list)
    kidnapped: bool = False
    recovered_travel_m: float | None = None
    wrong_after_kidnap_m: float = 0.0  # travel while it claimed localized at the old place
    wrong_after_kidnap: int = 0  # steps localized at a wrong place after the kidnapping
    # where the recovery's travel goes (m from the kidnapping, None: not within the run): the
    # first update not localized at the old place, the first random particles injected (or a
    # re-spread), the first update whose strongest place was right (500 mm / 10°); the last is
    # ``recovered_travel_m`` (localized right)
    kidnap_unlocalized_m: float | None = None
    kidnap_injected_m: float | None = None
    kidnap_strongest_right_m: float | None = None
    # particles injected from the kidnapping until localized right (or the run's end)
    kidnap_injected: int = 0
    travel_m: float = 0.0
    contacts: int = 0
    calibration: dict = field(default_factory=dict)  # the learned odometry figure at the end
    true_odometry: dict = field(default_factory=dict)  # the simulated world's own
    # per filter update (skipped scans not counted): particles weighed, CPU ms, and whether
    # the update left the estimate localized
    update_particles: list[int] = field(default_factory=list)
    update_cpu_ms: list[float] = field(default_factory=list)
    update_localized: list[bool] = field(default_factory=list)
    # before the first localization, per update: travel (m), why it was not localized (see
    # :func:`_holding`) and, when the strongest place was wrong, by how much the scan favoured
    # the true place over it and over the best of it and the rivals, the places the filter
    # held in view (log-likelihood, likelihood_exponent applied; else 0, 0), and over the
    # strongest place's own best fit (``Rivals.top_fit``; 0 where the filter keeps none)
    holding: list[tuple[float, str, float, float, float]] = field(default_factory=list)


def run_one(bmap, config, seed: int, mcl_field, args, picture: Path | None) -> RunResult:
    from mikes.mcl import Mcl
    from mikes.mcl.calibration import OdometryCalibration
    from mikes.navigation.driver import Driver
    from mikes.sim.lockstep import LockstepSim

    rng = np.random.default_rng(seed)
    start = start_pose(bmap, rng)
    sim = LockstepSim(bmap, config, seed, start, through_codecs=args.through_codecs)
    mcl = Mcl(bmap, config.mcl, config.robot, np.random.default_rng(seed + 10_000), mcl_field)
    driver = Driver(config.driver, config.robot, config.safety)
    odo = Odometry(config.robot, config.odometry)
    cal = OdometryCalibration(config.odometry)
    res = RunResult(seed)
    diag_rng = np.random.default_rng(seed + 20_000)  # the diagnosis' own draws
    statuses, _ = sim.advance(0.2)
    for s in statuses:
        odo.update(s)
    compass = statuses[-1].compass_deg if statuses else None
    mcl.init_global(compass_deg=compass)
    last = odo.pose
    travel = 0.0
    kidnap_at = None
    kidnap_marked = False
    injected_at_kidnap = 0
    true_xy, est_xy = [], []
    max_travel = 1000.0 * (args.travel_m + args.recover_m + 10.0)
    while travel < max_travel and sim.t_s < 600:
        statuses, scans = sim.advance(STEP_S)
        for s in statuses:
            odo.update(s)
            compass = s.compass_deg
        for scan in scans:
            delta = OdometryDelta.between(last, odo.pose)
            last = odo.pose
            travel += delta.translation_mm
            mcl.predict(cal.predict(delta))
            n_weighed = mcl.particles.shape[0]
            cpu0 = time.process_time()
            if mcl.update(scan, compass_deg=compass):
                res.update_cpu_ms.append(1000.0 * (time.process_time() - cpu0))
                res.update_particles.append(n_weighed)
                res.update_localized.append(mcl.estimate().localized)
                if kidnap_at is None and res.localized_travel_m is None:
                    code = _holding(mcl, sim.true_pose)
                    res.holding.append((round(travel / 1000.0, 2), code,
                                        *(_truth_margins(mcl, sim.true_pose, diag_rng)
                                          if code == "wrong" else (0.0, 0.0, 0.0))))
                cal.update(mcl.estimate(), mcl.gate)
            est = mcl.estimate()
            true = sim.true_pose
            if kidnap_at is not None and not kidnap_marked:
                true_xy.append((np.nan, np.nan))  # the teleport: no line across it
                kidnap_marked = True
            true_xy.append((true.x_mm, true.y_mm))
            est_xy.append((est.pose.x_mm, est.pose.y_mm) if est.localized else (np.nan, np.nan))
            pe, he = errors(est.pose, true)
            right = pe <= RIGHT_MM and he <= RIGHT_DEG
            if kidnap_at is None:
                if est.localized:
                    if res.localized_travel_m is None:
                        res.localized_travel_m = travel / 1000.0
                        res.localized_right = right
                    if right:
                        res.pos_errors_mm.append(pe)
                        res.heading_errors_deg.append(he)
                    else:
                        res.wrong_localizations += 1
                if travel >= 1000.0 * args.travel_m and (
                        res.localized_travel_m is not None
                        and travel >= 1000.0 * (res.localized_travel_m + 5.0)
                        or travel >= 1000.0 * (args.travel_m + 10.0)):
                    sim.teleport(start_pose(bmap, rng))
                    kidnap_at = travel
                    res.kidnapped = True
                    injected_at_kidnap = _injected(mcl)
            else:
                _trace_recovery(res, mcl, est, true, (travel - kidnap_at) / 1000.0,
                                _injected(mcl) - injected_at_kidnap)
                if est.localized and not right and res.recovered_travel_m is None:
                    res.wrong_after_kidnap_m += delta.translation_mm / 1000.0
                    res.wrong_after_kidnap += 1
                if est.localized and right and res.recovered_travel_m is None:
                    res.recovered_travel_m = (travel - kidnap_at) / 1000.0
                if travel - kidnap_at > 1000.0 * args.recover_m or (
                        res.recovered_travel_m is not None
                        and travel - kidnap_at > 1000.0 * (res.recovered_travel_m + 3.0)):
                    max_travel = travel  # done (3 m after recovering, for the picture)
            sim.send(driver.step(open_heading(scan, odo.pose), odo.pose, scan, t_s=sim.t_s))
    res.travel_m = travel / 1000.0
    res.contacts = sim.contacts
    res.calibration = cal.figure().as_dict() | {"drops": dict(cal.drop_reasons)}
    res.true_odometry = {k: round(v, 6) for k, v in true_odometry_error(sim.world).items()}
    if picture is not None:
        _picture(bmap, mcl, np.array(true_xy), np.array(est_xy), picture, seed)
    return res


def _injected(mcl) -> int:
    """Random particles the filter has put in so far (injections and re-spreads)."""
    return mcl.injected_total + getattr(mcl, "respread_particles", 0)


def _trace_recovery(res: RunResult, mcl, est, true, since_m: float, injected: int) -> None:
    """Marks the travel since the kidnapping at which each stage of the recovery was first
    reached (see :class:`RunResult`), until the filter is localized right again."""
    if res.recovered_travel_m is not None:
        return
    res.kidnap_injected = injected
    if res.kidnap_unlocalized_m is None and not est.localized:
        res.kidnap_unlocalized_m = round(since_m, 2)
    if res.kidnap_injected_m is None and injected > 0:
        res.kidnap_injected_m = round(since_m, 2)
    top = mcl.strongest_pose
    if res.kidnap_strongest_right_m is None and top is not None:
        pe, he = errors(top, true)
        if pe <= RIGHT_MM and he <= RIGHT_DEG:
            res.kidnap_strongest_right_m = round(since_m, 2)


def _holding(mcl, true) -> str:
    """Why an update left the filter not localized, for the split of the late runs: the
    strongest place wrong (``wrong``: beyond 500 mm / 10° of the truth), or right but held by
    a live rival (``rival``), by the coarse model (``coarse``: the cloud not yet compact), or
    by the commitment's confirming updates (``confirm``); ``localized`` if it was."""
    if mcl.estimate().localized:
        return "localized"
    top = mcl.strongest_pose
    if top is None:
        return "wrong"
    pe, he = errors(top, true)
    if pe > RIGHT_MM or he > RIGHT_DEG:
        return "wrong"
    if mcl.rivals:
        return "rival"
    return "confirm" if mcl.fine else "coarse"


def _truth_margins(mcl, true, rng: np.random.Generator) -> tuple[float, float, float]:
    """How much the last update's scan favoured the true place over the strongest one, over
    the best-fitting of the strongest one and the rivals (the places in view: at or below 0
    one of them explains the scan as well as the true place does), and over the strongest
    place's own best fit (its pose refined update by update, as a rival's is: the strongest
    one's cluster mean can sit off it, and the first margin then favours the true place,
    searched from its exact pose, by that much more; 0 where the filter keeps no such fit)."""
    top = mcl.strongest_pose
    if top is None or mcl.last_beams is None or not len(mcl.last_beams):
        return 0.0, 0.0, 0.0
    fit = mcl.rivals.top_fit
    at_true, at_top, *at_rivals = mcl.rivals.fits(
        mcl.sensor, [true, top, *mcl.rivals.poses, *([fit] if fit is not None else [])],
        mcl.last_beams, rng)
    at_fit = at_rivals.pop() if fit is not None else None
    return (at_true - at_top, at_true - max([at_top, *at_rivals]),
            at_true - max(at_top, at_fit) if at_fit is not None else 0.0)


def _late_split(results: list[RunResult], drop_llr: float, within_m: float = 10.0,
                held_m: float = 3.0) -> dict:
    """The runs not localized at the right place within ``within_m``, split by what held the
    filter at that mark: the strongest place right for the last ``held_m`` or more of driving
    (the filter was cautious: how it held, by the code of :func:`_holding` at the mark), or
    not (the places were not told apart). Of the latter, those whose scans favoured the true
    place over the wrong strongest ones by more than ``drop_llr`` in all were observably
    different places. Of those, the ones whose scans also favoured the true place by more than
    ``drop_llr`` over the best of the places in view (the strongest and the rivals, update by
    update) had lost it: the search, not the building, kept them apart. In the others a place
    in view explained the scans as well as the true one (a look-alike, or the true place
    itself among the rivals): the scans did not single it out."""
    cautious: Counter = Counter()
    unsure = observable = lost = 0
    late = []
    for r in results:
        if (r.localized_travel_m is not None and r.localized_travel_m <= within_m
                and r.localized_right):
            continue
        upto = [(h[0], h[1]) for h in r.holding if h[0] <= within_m]
        # the scans' evidence for the true place over the wrong strongest ones: beyond
        # rival_drop_llr (100 : 1) the places were observably different; and over the best
        # place in view
        wrong = [h for h in r.holding if h[0] <= within_m and h[1] == "wrong"]
        margin = sum(h[2] for h in wrong)
        best = sum(h[3] for h in wrong)
        fit = sum(h[4] for h in wrong if len(h) > 4)
        right_since = None
        for m, c in reversed(upto):
            if c == "wrong":
                break
            right_since = m
        held = right_since is not None and upto[-1][0] - right_since >= held_m
        if held:
            cautious[upto[-1][1]] += 1
        else:
            unsure += 1
            observable += margin > drop_llr
            lost += margin > drop_llr and best > drop_llr
        late.append({"seed": r.seed, "localized_m": r.localized_travel_m,
                     "right_since_m": right_since,
                     "at_mark": upto[-1][1] if upto else None,
                     "wrong_share": round(sum(c == "wrong" for _, c in upto) / len(upto), 2)
                     if upto else None,
                     "truth_margin_llr": round(margin, 1),
                     "truth_margin_in_view_llr": round(best, 1),
                     "truth_margin_fit_llr": round(fit, 1)})
    return {"late_runs": len(late), "late_strongest_right_runs": dict(cautious),
            "late_strongest_right_total": sum(cautious.values()),
            "late_strongest_wrong_or_changing": unsure,
            "late_wrong_but_observable": observable,
            "late_wrong_truth_lost_from_view": lost, "late": late}


def _picture(bmap, mcl, true_xy: np.ndarray, est_xy: np.ndarray, path: Path, seed: int) -> None:
    from mikes.render import MapView

    view = MapView.for_map(bmap, 20.0)
    view.draw_title(f"6.1.4 driving with MCL — run seed {seed}",
                    "particles shaded by weight · true path · estimate while localized")
    view.draw_map(bmap, labels=False)
    view.draw_points(mcl.particles[:, :2], mcl.weights, label="particles")
    for i, part in enumerate(_pieces(true_xy)):
        view.draw_path(part, (0.1, 0.6, 0.1), label="true path" if i == 0 else None)
    for i, part in enumerate(_pieces(est_xy)):
        view.draw_path(part, (0.8, 0.1, 0.1), width=1.5,
                       label="estimate (while localized)" if i == 0 else None)
    view.draw_pose(mcl.estimate().pose, label="estimate")
    view.finish()
    view.save_png(path)


def _pieces(xy: np.ndarray) -> list[np.ndarray]:
    """The runs of finite points of a polyline with NaN gaps (each drawn on its own)."""
    if len(xy) == 0:
        return []
    ok = np.isfinite(xy).all(axis=1)
    edges = np.flatnonzero(np.diff(np.r_[0, ok.astype(np.int8), 0]))
    return [xy[a:b] for a, b in zip(edges[::2], edges[1::2], strict=True) if b - a >= 2]


def _pct(values: list[float], q: float) -> float | None:
    return round(float(np.percentile(values, q)), 2) if values else None


def _update_cost(results: list[RunResult]) -> dict:
    out = {}
    for name, want in (("localized", True), ("unlocalized", False)):
        cpu = [c for r in results for c, lo in zip(r.update_cpu_ms, r.update_localized,
                                                     strict=True) if lo is want]
        n = [c for r in results for c, lo in zip(r.update_particles, r.update_localized,
                                                   strict=True) if lo is want]
        out[f"updates_{name}"] = len(cpu)
        out[f"update_particles_{name}_median"] = _pct(n, 50)
        out[f"update_particles_{name}_p99"] = _pct(n, 99)
        out[f"update_cpu_ms_{name}_median"] = _pct(cpu, 50)
        out[f"update_cpu_ms_{name}_p99"] = _pct(cpu, 99)
    return out


def _worker(job) -> RunResult:
    config, seed, args, picture = job
    bmap, mcl_field = loaded_map(config, config.map.path)
    return run_one(bmap, config, seed, mcl_field, args, picture)


def _progress(results: list[RunResult], r: RunResult, i: int, args, t0: float) -> None:
    results.append(r)
    done = sum(1 for x in results if x.localized_right and x.localized_travel_m is not None
               and x.localized_travel_m <= 10.0)
    print(f"\r6.1.4: run {i + 1}/{args.runs} seed {r.seed}: localized "
          f"{r.localized_travel_m} m right={r.localized_right} recovered "
          f"{r.recovered_travel_m} m wrong after kidnap {r.wrong_after_kidnap} · ok so far "
          f"{done}/{i + 1} · {time.monotonic() - t0:.0f} s", file=sys.stderr, flush=True)


def run(args: argparse.Namespace, config) -> int:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    results: list[RunResult] = []
    t0 = time.monotonic()
    plain = argparse.Namespace(travel_m=args.travel_m, recover_m=args.recover_m,
                               through_codecs=args.through_codecs)  # picklable for workers
    jobs = [(config, args.seed + i, plain,
             out / f"6.1.4_run{args.seed + i}.png" if i < args.pictures else None)
            for i in range(args.runs)]
    if args.jobs > 1:
        with ProcessPoolExecutor(max_workers=args.jobs) as pool:
            for i, r in enumerate(pool.map(_worker, jobs, chunksize=1)):
                _progress(results, r, i, args, t0)
    else:
        for i, job in enumerate(jobs):
            _progress(results, _worker(job), i, args, t0)
    pos = [e for r in results for e in r.pos_errors_mm]
    head = [e for r in results for e in r.heading_errors_deg]
    n = len(results)
    loc10 = [r for r in results if r.localized_travel_m is not None
             and r.localized_travel_m <= 10.0 and r.localized_right]
    kid = [r for r in results if r.kidnapped]
    rec = [r for r in kid if r.recovered_travel_m is not None
           and r.recovered_travel_m <= args.recover_m]
    travels = [r.localized_travel_m for r in results if r.localized_travel_m is not None]
    metrics = {
        "experiment": "6.1.4",
        "runs": n,
        "seed": args.seed,
        "localized_right_within_10m_fraction": round(len(loc10) / n, 3) if n else None,
        "localized_ever_fraction": round(len(travels) / n, 3) if n else None,
        "first_localization_wrong_runs": sum(1 for r in results
                                             if r.localized_travel_m is not None
                                             and not r.localized_right),
        "travel_until_localized_m_median": _pct(travels, 50),
        "travel_until_localized_m_p95": _pct(travels, 95),
        "position_error_mm_median": _pct(pos, 50),
        "position_error_mm_p95": _pct(pos, 95),
        "heading_error_deg_median": _pct(head, 50),
        "heading_error_deg_p95": _pct(head, 95),
        "localized_updates_wrong": sum(r.wrong_localizations for r in results),
        "localized_updates_right": len(pos),
        # the same after the kidnapping, until localized at the right place again
        "localized_updates_wrong_after_kidnap": sum(r.wrong_after_kidnap for r in results),
        "kidnapped_runs": len(kid),
        "kidnap_recovered_within_m_fraction": round(len(rec) / len(kid), 3) if kid else None,
        "kidnap_recovery_travel_m_median": _pct([r.recovered_travel_m for r in rec], 50),
        "kidnap_recovery_travel_m_p95": _pct([r.recovered_travel_m for r in rec], 95),
        "after_kidnap_localized_wrong_travel_m_median": _pct(
            [r.wrong_after_kidnap_m for r in kid], 50),
        "after_kidnap_localized_wrong_travel_m_p95": _pct(
            [r.wrong_after_kidnap_m for r in kid], 95),
        # where the recovery's travel went (see RunResult), over the kidnapped runs
        **{f"kidnap_{stage}_m_median": _pct([v for r in kid if (v := getattr(
            r, f"kidnap_{stage}_m")) is not None], 50)
           for stage in ("unlocalized", "injected", "strongest_right")},
        "contacts_total": sum(r.contacts for r in results),
        # the odometry's travel scale: the learned one's error vs the uncalibrated one's
        "scale_error_calibrated_median": round(float(np.median(
            [abs(r.calibration["scale"] - r.true_odometry["scale"]) for r in results])), 5)
        if results else None,
        "scale_error_uncalibrated_median": round(float(np.median(
            [abs(1.0 - r.true_odometry["scale"]) for r in results])), 5) if results else None,
        "calibration_stretches_used_median": _pct(
            [r.calibration["stretches_used"] for r in results], 50),
        "calibration_stretches_rejected_total": sum(
            r.calibration["stretches_rejected"] for r in results),
        # what the filter costs: particles weighed and CPU (process_time) per update
        **_update_cost(results),
        # why the late runs were late: the filter cautious (its strongest place right for
        # metres) or the places not told apart
        **_late_split(results, config.mcl.rival_drop_llr),
        "seconds": round(time.monotonic() - t0, 1),
        "per_run": [{"seed": r.seed, "localized_m": r.localized_travel_m,
                     "right": r.localized_right, "recovered_m": r.recovered_travel_m,
                     "wrong_updates": r.wrong_localizations,
                     "wrong_after_kidnap": r.wrong_after_kidnap,
                     "wrong_after_kidnap_m": round(r.wrong_after_kidnap_m, 2),
                     "kidnap_unlocalized_m": r.kidnap_unlocalized_m,
                     "kidnap_injected_m": r.kidnap_injected_m,
                     "kidnap_strongest_right_m": r.kidnap_strongest_right_m,
                     "kidnap_injected": r.kidnap_injected,
                     "travel_m": round(r.travel_m, 1), "calibration": r.calibration,
                     "true_odometry": r.true_odometry} for r in results],
    }
    print(json.dumps(metrics))
    return 0
