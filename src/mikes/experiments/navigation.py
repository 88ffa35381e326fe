"""Experiment 6.2.3, planning and driving: seeded deliveries in the lockstep simulator.

Each run (seed ``s``): a random corridor start pose (≥ 0.5 m from walls, random heading), a
random door as the goal, and — in the "with obstacles" condition — random unmapped boxes and
walking people from the SIM helper's :func:`~mikes.sim.scenario.random_obstacles` (kept clear of
the start and of door goals). As in the thesis, the robot is told its start pose. Then
:class:`~mikes.navigation.navigator.Navigator` plans (A*), follows, drives and replans around
temporary obstacles, on the pose the robot believes:

- ``odometry``: the start pose integrated with wheel odometry only;
- ``mcl``: the same, but whenever the localizer (started around the known start pose) reports
  ``localized`` after an update — or one dominant hypothesis placed across the corridor and in
  heading while unsure along it (:func:`~mikes.navigation.navigator.drivable`) — the pose is set
  from its estimate — an estimate more than
  ``--jump-mm`` from the believed pose only after ``--jump-confirm`` consistent updates
  (:class:`~mikes.mcl.gate.JumpGate`, the localizer's own; ``--jump-mm 0`` takes every
  localized estimate).

The navigator confirms the arrival from the scan (:mod:`mikes.navigation.arrival`) and, with
MCL, from the estimate's spread along the corridor, or by the track (the calibrated odometry
carried from the last pin, its scale bound two σ of the calibration's); the
localizer is updated while the robot stands at the goal confirming. Per run the track's bound
and its true error at the stop are recorded (``track_bound_exceeded`` counts the runs where the
bound was not true). A door whose own scan cannot fix the place gets a look planned into the
first plan when a place on the way predicts a fix (``planned_looks``; the first plan then goes
by it, ``direct_mm`` is the way without it); a door still unconfirmed there gets one look after
the fact (``looks``, their legs in ``look_planned_mm``, not in ``planned_mm``). Outcomes:
``arrived`` (confirmed), ``unconfirmed`` (stood at the goal without a confirming scan: not a
success, whatever the true error), ``failed`` (with the navigator's reason), ``timeout``.

Recorded per run: success (the navigator reports a confirmed arrival and the true pose is within
30 cm of the goal point), wall contacts (and contacts with boxes / people), simulated time,
driven length (true path) over the planned driving-path length, replans. A PNG for every
failed run (map, obstacles, planned path, true and believed trajectories). JSON metrics on
stdout, progress on stderr. ``--jobs`` runs seeds in parallel processes (each run is seeded;
results are the same).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import statistics
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from mikes.experiments.shared import loaded_map
from mikes.geometry import Pose
from mikes.mcl.gate import JumpGate

STEP_S = 0.1
SUCCESS_MM = 300.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--runs", type=int, default=50, help="deliveries per condition")
    parser.add_argument("--seed", type=int, default=1, help="seed of the first run")
    parser.add_argument("--localization", choices=["odometry", "mcl", "both"], default="both",
                        help="pose source(s) to run")
    parser.add_argument("--obstacles", choices=["none", "with", "both"], default="both",
                        help="without and/or with unmapped obstacles")
    parser.add_argument("--boxes", type=int, default=4, help="unmapped boxes per run")
    parser.add_argument("--people", type=int, default=2, help="walking people per run")
    parser.add_argument("--max-time-s", type=float, default=400.0,
                        help="simulated time limit of a run")
    parser.add_argument("--min-distance-mm", type=float, default=5000.0,
                        help="the goal door is at least this far (straight line) from the start")
    parser.add_argument("--jobs", type=int, default=1, help="parallel worker processes")
    parser.add_argument("--jump-mm", type=float, default=1000.0,
                        help="an MCL pose this far from the believed one is taken only after "
                        "--jump-confirm consistent updates (0: always taken)")
    parser.add_argument("--jump-confirm", type=int, default=10,
                        help="consistent localized updates needed to accept a jump")
    parser.add_argument("--map", help="map file (default: the config's map.path)")
    parser.add_argument("--through-codecs", action="store_true",
                        help="send every record through the wire codecs (slower)")
    parser.add_argument("--pictures", choices=["failed", "all", "none"], default="failed",
                        help="which runs get a PNG")


@dataclass
class Delivery:
    seed: int
    localization: str
    obstacles: bool
    door: str
    start_mm: tuple[float, float, float]
    success: bool = False
    state: str = ""
    reason: str = ""
    goal_error_mm: float = math.nan
    track_bound_mm: float = math.nan  # the arrival track's error bound at the last check
    track_error_mm: float = math.nan  # … and its true error (carried place − true, along)
    track_driven_mm: float = math.nan  # odometry travel from the track's pin
    time_s: float = 0.0
    driven_mm: float = 0.0
    planned_mm: float = 0.0
    ratio: float = math.nan
    #: the planned looks (navigator: a door neither the scan nor the track confirmed): how
    #: many, their planned driving length there and back, and driven / (planned + that)
    looks: int = 0
    look_planned_mm: float = 0.0
    #: looks planned into the first plan (on the way to a door its own scan cannot confirm;
    #: their legs are in ``planned_mm``)
    planned_looks: int = 0
    #: the first plan's length without the planned look (the shortest way to the door)
    direct_mm: float = 0.0
    ratio_with_look: float = math.nan
    wall_contacts: int = 0
    other_contacts: int = 0
    replans: int = 0
    localized_fraction: float = 0.0
    belief_error_mm_final: float = math.nan
    #: the stop's error along the robot's heading there (the along-corridor component), true
    #: minus goal (positive: stopped beyond the door point), and the belief's (belief − true)
    goal_error_along_mm: float = math.nan
    belief_error_along_mm: float = math.nan
    #: the learned odometry figure at the end (mcl/calibration.py) and the world's own
    calibration: dict = field(default_factory=dict)
    true_odometry: dict = field(default_factory=dict)
    png: str | None = None
    extra: dict = field(default_factory=dict)


def _setup(bmap, seed: int, with_obstacles: bool, args):
    """Start pose, goal door and scenario of run ``seed`` (the same for every pose source)."""
    from mikes.sim.scenario import Scenario, random_obstacles

    rng = np.random.default_rng(seed)
    while True:
        xy = bmap.sample_free(1, rng)[0]
        if bmap.distance.lookup(xy[0], xy[1]) >= 500.0:
            break
    start = Pose(float(xy[0]), float(xy[1]), float(rng.uniform(-math.pi, math.pi)))
    doors = [d for d in bmap.doors
             if math.hypot(d.goal_mm[0] - xy[0], d.goal_mm[1] - xy[1]) >= args.min_distance_mm]
    door = doors[int(rng.integers(len(doors)))] if doors else bmap.doors[0]
    scen_rng = np.random.default_rng(seed + 50_000)
    if with_obstacles:
        scenario = random_obstacles(bmap, scen_rng, args.boxes, args.people,
                                    keep_clear_xy=[(start.x_mm, start.y_mm)])
    else:
        scenario = Scenario(compass_disturbances=None)
    return start, door, scenario


def run_one(bmap, config, seed: int, localization: str, with_obstacles: bool, args,
            mcl_field, out_dir: Path) -> Delivery:
    from mikes.experiments.shared import true_odometry_error
    from mikes.mcl.calibration import OdometryCalibration
    from mikes.navigation.follower import FollowState
    from mikes.navigation.navigator import Navigator, across_fix, drivable
    from mikes.navigation.planner import PlanError
    from mikes.odometry import Odometry, OdometryDelta
    from mikes.sim.lockstep import LockstepSim

    start, door, scenario = _setup(bmap, seed, with_obstacles, args)
    res = Delivery(seed, localization, with_obstacles, door.name,
                   (round(start.x_mm), round(start.y_mm), round(start.heading_deg, 1)))
    sim = LockstepSim(bmap, config, seed, start, scenario=scenario,
                      through_codecs=args.through_codecs)
    odo = Odometry(config.robot, config.odometry)
    cal = OdometryCalibration(config.odometry)
    mcl = None
    if localization == "mcl":
        from mikes.mcl import Mcl

        mcl = Mcl(bmap, config.mcl, config.robot, np.random.default_rng(seed + 10_000),
                  mcl_field)
        mcl.init_pose(start)
    from mikes.navigation.arrival import ArrivalChecker, along_direction_rad

    nav = Navigator(bmap, config.planner, config.follower, config.driver, config.obstacles,
                    config.robot, config.safety,
                    arrival=ArrivalChecker(bmap, config.follower, config.mcl, config.robot,
                                           mcl_field))
    belief = start
    statuses, _ = sim.advance(0.04)
    for s in statuses:
        odo.update(s)
    compass = statuses[-1].compass_deg if statuses else None
    try:
        route = nav.set_goals([door.name], belief, sim.t_s)
    except PlanError as exc:
        res.state, res.reason = "failed", f"plan: {exc}"
        return res
    planned = route.legs[0].waypoints_mm.copy()
    res.planned_mm = route.legs[0].driving_length_mm
    res.direct_mm = nav.direct_length_mm
    true_xy, belief_xy = [(start.x_mm, start.y_mm)], [(start.x_mm, start.y_mm)]
    last_true = start
    scan = None
    mcl_delta = OdometryDelta()
    updates = localized = 0
    gate = JumpGate(args.jump_mm, args.jump_confirm)
    status = None
    est = None
    while sim.t_s < args.max_time_s:
        statuses, scans = sim.advance(STEP_S)
        for s in statuses:
            d = odo.update(s)
            belief = cal.correct(d).apply(belief)
            mcl_delta = mcl_delta.then(d) if mcl is not None else mcl_delta
            compass = s.compass_deg
        for sc in scans:
            scan = sc
            if mcl is not None:
                mcl.predict(cal.predict(mcl_delta))
                mcl_delta = OdometryDelta()
                confirming = nav.wants_scans
                if mcl.update(sc, compass_deg=compass, force=confirming):
                    updates += 1
                    est = mcl.estimate()
                    cal.update(est, mcl.gate)
                    localized += est.localized
                    fixed = across_fix(est, belief, config.mcl)
                    if fixed is not None:  # unsure along, sure across: keep off the walls
                        belief = fixed
                        res.extra["across_fixes"] = res.extra.get("across_fixes", 0) + 1
                    elif drivable(est, config.mcl):
                        if gate.accept(est.pose, belief):
                            belief = est.pose
                        else:
                            res.extra["jumps_rejected"] = res.extra.get("jumps_rejected", 0) + 1
                            # the believed pose is not the estimate's: nothing vouches for it
                            est = dataclasses.replace(est, localized=False)
        true = sim.true_pose
        res.driven_mm += math.hypot(true.x_mm - last_true.x_mm, true.y_mm - last_true.y_mm)
        last_true = true
        true_xy.append((true.x_mm, true.y_mm))
        belief_xy.append((belief.x_mm, belief.y_mm))
        cmd, status = nav.step(belief, scan, sim.t_s, new_scan=bool(scans), estimate=est,
                               odometry=odo.pose, calibration=cal)  # as the daemon does
        sim.send(cmd)
        if status.state in (FollowState.ARRIVED, FollowState.FAILED, FollowState.UNCONFIRMED):
            break
    # let the wheels come to rest before judging where the robot stopped
    sim.send(nav.driver.stop())
    sim.advance(0.6)
    true = sim.true_pose
    res.driven_mm += math.hypot(true.x_mm - last_true.x_mm, true.y_mm - last_true.y_mm)
    true_xy.append((true.x_mm, true.y_mm))
    res.state = status.state.value if status is not None else "failed"
    if res.state not in ("arrived", "failed", "unconfirmed"):
        res.state, res.reason = "timeout", f"not there after {args.max_time_s:g} s"
    else:
        res.reason = status.reason
    res.goal_error_mm = math.hypot(true.x_mm - door.goal_mm[0], true.y_mm - door.goal_mm[1])
    along = along_direction_rad(door)
    track = nav.arrival_track
    if track is not None and track.pinned:
        # the track's place at the last check (the robot stood since) against the truth: the
        # figure that says whether its bound is true
        ux, uy = math.cos(along), math.sin(along)
        res.track_bound_mm = round(track.bound_mm)
        res.track_driven_mm = round(track.driven_mm)
        res.track_error_mm = round(belief.x_mm * ux + belief.y_mm * uy + track.offset_mm
                                   - (true.x_mm * ux + true.y_mm * uy))
    res.success = res.state == "arrived" and res.goal_error_mm <= SUCCESS_MM
    res.time_s = sim.t_s
    res.ratio = res.driven_mm / res.planned_mm if res.planned_mm > 0 else math.nan
    res.looks, res.look_planned_mm = nav.looks, round(nav.look_planned_mm)
    res.planned_looks = nav.planned_looks
    res.ratio_with_look = (res.driven_mm / (res.planned_mm + nav.look_planned_mm)
                           if res.planned_mm > 0 else math.nan)
    if nav.track.refused:  # localized estimates the track's carried place disagreed with
        res.extra["pins_refused"] = nav.track.refused
    if nav.look_note:
        res.extra["look"] = nav.look_note
    if nav.planned_look_note:
        res.extra["planned_look"] = nav.planned_look_note
    kinds = [k for _, k in sim.world.contact_events]
    res.wall_contacts = sum(1 for k in kinds if k == "wall")
    res.other_contacts = len(kinds) - res.wall_contacts
    res.replans = nav.replans
    res.extra["replan_reasons"] = dict(nav.replan_reasons)
    res.localized_fraction = localized / updates if updates else 0.0
    res.belief_error_mm_final = math.hypot(belief.x_mm - true.x_mm, belief.y_mm - true.y_mm)
    fx, fy = math.sin(true.heading_rad), math.cos(true.heading_rad)
    res.goal_error_along_mm = ((true.x_mm - door.goal_mm[0]) * fx
                               + (true.y_mm - door.goal_mm[1]) * fy)
    res.belief_error_along_mm = (belief.x_mm - true.x_mm) * fx + (belief.y_mm - true.y_mm) * fy
    res.calibration = cal.figure().as_dict() | {"drops": dict(cal.drop_reasons)}
    res.true_odometry = {k: round(v, 6) for k, v in true_odometry_error(sim.world).items()}
    if args.pictures == "all" or (args.pictures == "failed" and not res.success):
        name = (f"6.2.3_{localization}_{'obst' if with_obstacles else 'clear'}_seed{seed}"
                f"{'' if res.success else '_failed'}.png")
        res.png = str(out_dir / name)
        _picture(bmap, scenario, res, planned, nav, np.array(true_xy), np.array(belief_xy),
                 door, out_dir / name, sim.t_s, sim.world.people_xy())
    return res


def _picture(bmap, scenario, res: Delivery, planned, nav, true_xy, belief_xy, door, path: Path,
             t_s: float, people_xy) -> None:
    from mikes.render import COLOURS, MapView

    view = MapView.for_map(bmap, 20.0)
    view.draw_title(
        f"6.2.3 delivery seed {res.seed} → {door.name} ({res.localization}, "
        f"{'with' if res.obstacles else 'no'} obstacles): {res.state}",
        f"{res.reason or ''} · goal error {res.goal_error_mm:.0f} mm · {res.time_s:.0f} s · "
        f"driven/planned {res.ratio:.2f} · wall contacts {res.wall_contacts}")
    view.draw_map(bmap, labels=True)
    for box in scenario.boxes:
        v = np.vstack([box.vertices_mm, box.vertices_mm[:1]])
        view.draw_path(v, (0.45, 0.25, 0.05), width=2.0, label="box")
    for person, xy in zip(scenario.people, people_xy, strict=True):
        view.draw_path(person.waypoints_mm, (0.6, 0.3, 0.8), width=1.0, label="person's walk")
        view.draw_points([xy], colour=(0.6, 0.3, 0.8), size_px=9)
    blocked = nav.obstacles.raw(t_s)
    if blocked.any():
        iy, ix = np.nonzero(blocked)
        cx, cy = bmap.grid.to_world(ix, iy)
        view.draw_points(np.column_stack([cx, cy]), colour=(0.9, 0.5, 0.0), size_px=5,
                         label="temporary obstacle cells")
    view.draw_path(planned, COLOURS.get("path"), width=2.0, label="planned")
    if nav.current_path is not None:
        view.draw_path(nav.current_path, (0.2, 0.5, 1.0), width=1.5, label="last plan")
    view.draw_path(true_xy, (0.0, 0.0, 0.0), width=1.5, label="true path")
    view.draw_path(belief_xy, (0.85, 0.1, 0.1), width=1.0, label="believed path")
    view.draw_points([door.goal_mm], colour=(0.1, 0.6, 0.1), size_px=9, label="goal")
    view.finish()
    view.save_png(path)


def _worker(job):
    config, map_path, seed, loc, obst, args, out_dir = job
    bmap, field_ = loaded_map(config, map_path)
    return run_one(bmap, config, seed, loc, obst, args, field_, out_dir)


def _median5(values: list[float]) -> float | None:
    return round(float(statistics.median(values)), 5) if values else None


def _along_summary(stood: list[Delivery]) -> dict:
    """|goal error| and |belief error| along the heading at the stop: median, p90, max (mm)."""
    out: dict = {}
    for key, attr in (("goal_error_along_mm", "goal_error_along_mm"),
                      ("belief_error_along_mm", "belief_error_along_mm")):
        v = [abs(getattr(r, attr)) for r in stood if math.isfinite(getattr(r, attr))]
        out[key] = ({"median": round(statistics.median(v)), "p90": round(float(
            np.percentile(v, 90))), "max": round(max(v)), "n": len(v)} if v else None)
    return out


def _summary(rs: list[Delivery]) -> dict:
    n = len(rs)
    ok = [r for r in rs if r.success]
    ratios = [r.ratio for r in ok if math.isfinite(r.ratio)]
    return {
        "runs": n,
        "success": len(ok),
        "success_rate": round(len(ok) / n, 3) if n else None,
        "arrived": sum(1 for r in rs if r.state == "arrived"),
        "arrived_beyond_300_mm": sum(1 for r in rs if r.state == "arrived"
                                     and not r.goal_error_mm <= SUCCESS_MM),
        "unconfirmed": sum(1 for r in rs if r.state == "unconfirmed"),
        "unconfirmed_within_300_mm": sum(1 for r in rs if r.state == "unconfirmed"
                                         and r.goal_error_mm <= SUCCESS_MM),
        "failed_or_timeout": sum(1 for r in rs if r.state in ("failed", "timeout")),
        "wall_contacts": sum(r.wall_contacts for r in rs),
        "runs_with_wall_contact": sum(1 for r in rs if r.wall_contacts),
        "box_or_person_contacts": sum(r.other_contacts for r in rs),
        "time_s_median": round(statistics.median([r.time_s for r in ok]), 1) if ok else None,
        "driven_over_planned_median": round(statistics.median(ratios), 3) if ratios else None,
        "driven_over_planned_p90": round(float(np.percentile(ratios, 90)), 3) if ratios else None,
        "driven_over_planned_max": round(max(ratios), 3) if ratios else None,
        "driven_over_planned_above_1_15": sum(1 for v in ratios if v > 1.15),
        # the planned look's legs counted as planned (the other reading of "planned")
        "driven_over_planned_with_look_max": round(max(
            r.ratio_with_look for r in ok if math.isfinite(r.ratio_with_look)), 3)
        if ratios else None,
        "looks": sum(1 for r in rs if r.looks),
        "looks_confirmed": sum(1 for r in ok if r.looks),
        "planned_looks": sum(1 for r in rs if r.planned_looks),
        "planned_looks_confirmed": sum(1 for r in ok if r.planned_looks),
        # against the shortest way (the planned look's stand on the way not counted as planned)
        "driven_over_direct_max": round(max(r.driven_mm / r.direct_mm for r in ok
                                            if r.direct_mm > 0), 3) if ok else None,
        "goal_error_mm_median": round(statistics.median([r.goal_error_mm for r in ok]), 0)
        if ok else None,
        "replans_median": statistics.median([r.replans for r in rs]) if rs else None,
        # at the stop of every run that stood at the goal (arrived or unconfirmed): |error
        # along the robot's heading|, the along-corridor component
        **_along_summary([r for r in rs if r.state in ("arrived", "unconfirmed")]),
        "scale_error_calibrated_median": _median5(
            [abs(r.calibration["scale"] - r.true_odometry["scale"]) for r in rs
             if r.calibration and r.true_odometry]),
        "scale_error_uncalibrated_median": _median5(
            [abs(1.0 - r.true_odometry["scale"]) for r in rs if r.true_odometry]),
        "localized_fraction_median": round(statistics.median(
            [r.localized_fraction for r in rs]), 3) if rs else None,
        "track_bound_exceeded": sum(1 for r in rs if abs(r.track_error_mm) > r.track_bound_mm),
        "confirmed_by_track": sum(1 for r in rs if r.state == "arrived"
                                  and r.reason.startswith("confirmed by the track")),
        # the scan confirmed, but a pinned track put the robot elsewhere: not taken
        "scan_and_track_disagreed": sum(1 for r in rs if "the scan and the track disagree"
                                        in r.reason),
        "runs_with_pins_refused": sum(1 for r in rs if r.extra.get("pins_refused")),
        "failed": [{"seed": r.seed, "door": r.door, "state": r.state, "reason": r.reason,
                    "goal_error_mm": round(r.goal_error_mm), "png": r.png}
                   for r in rs if not r.success],
    }


def run(args: argparse.Namespace, config) -> int:
    map_path = args.map or config.map.path
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    locs = ["odometry", "mcl"] if args.localization == "both" else [args.localization]
    obsts = [False, True] if args.obstacles == "both" else [args.obstacles == "with"]
    keep = ("boxes", "people", "max_time_s", "min_distance_mm", "through_codecs", "pictures",
            "jump_mm", "jump_confirm")
    plain = argparse.Namespace(**{k: getattr(args, k) for k in keep})  # picklable for workers
    jobs = [(config, map_path, args.seed + i, loc, obst, plain, out)
            for loc in locs for obst in obsts for i in range(args.runs)]
    t0 = time.monotonic()
    results: list[Delivery] = []

    def progress(r: Delivery) -> None:
        results.append(r)
        print(f"6.2.3 [{len(results)}/{len(jobs)}] {r.localization:<8} "
              f"{'obstacles' if r.obstacles else 'clear':<9} seed {r.seed:>3} → {r.door:<6} "
              f"{'ok  ' if r.success else 'FAIL'} {r.state:<8} err {r.goal_error_mm:5.0f} mm "
              f"{r.time_s:5.1f} s ratio {r.ratio:4.2f}/{r.ratio_with_look:4.2f} "
              f"looks {r.planned_looks}+{r.looks} walls {r.wall_contacts} "
              f"other {r.other_contacts} replans {r.replans} {r.extra.get('replan_reasons')} "
              f"track {r.track_error_mm:+.0f}/{r.track_bound_mm:.0f} mm "
              f"over {r.track_driven_mm / 1000:.1f} m pins refused "
              f"{r.extra.get('pins_refused', 0)} {r.reason} "
              f"({time.monotonic() - t0:.0f} s)", file=sys.stderr, flush=True)

    if args.jobs > 1:
        with ProcessPoolExecutor(max_workers=args.jobs) as pool:
            for r in pool.map(_worker, jobs, chunksize=1):
                progress(r)
    else:
        for job in jobs:
            progress(_worker(job))
    metrics: dict = {"experiment": "6.2.3", "map": str(map_path), "seed": args.seed,
                     "runs_per_condition": args.runs, "boxes": args.boxes,
                     "people": args.people, "success_within_mm": SUCCESS_MM,
                     "seconds": round(time.monotonic() - t0, 1), "conditions": {}}
    for loc in locs:
        for obst in obsts:
            rs = sorted((r for r in results if r.localization == loc and r.obstacles == obst),
                        key=lambda r: r.seed)
            metrics["conditions"][f"{loc}/{'obstacles' if obst else 'no_obstacles'}"] = \
                _summary(rs)
    metrics["per_run"] = [{k: v for k, v in asdict(r).items() if k != "extra"}
                          for r in sorted(results, key=lambda r: (r.localization, r.obstacles,
                                                                  r.seed))]
    print(json.dumps(metrics, default=float))
    return 0
