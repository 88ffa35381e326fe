"""``mikes bench plan``: A* planning times on the pavilion grid, against a plain heapq A*.

Queries (all on the map's own 25 cm grid, same cost model — octile steps and the wall term):

- corner to corner: the free cells nearest the four corners of the building, both diagonals;
- door to door: the door pairs farthest apart (whole-building deliveries);
- random: random free points to random free points (goals that are not landmarks).

For each query the planner (:class:`mikes.navigation.planner.Planner`) and the plain baseline
(:func:`mikes.navigation.baseline.baseline_astar`: textbook heapq A*, octile heuristic, neighbours
and costs computed per expansion) are timed in the same run, interleaved, on one core — as CPU
time of this process (``time.process_time``, so other load on the machine does not inflate it) and
as wall time (``time.perf_counter``). The planner's per-goal heuristic cache is emptied before
every timed query, so each query pays for its own heuristic. "search" is the A* alone (what the
baseline does); "plan" adds snapping, the cell path and the line-of-sight driving path. Costs must
be equal (|Δ| < 1e-6). The per-grid precomputation (neighbour table, landmark distances) is timed
once and printed. Then the same at a finer grid (5 cm by default) to show how the cost grows.
Prints figures, asserts nothing.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import sys
import time

import numpy as np

from mikes.mapmodel import load_map
from mikes.navigation.baseline import baseline_astar
from mikes.navigation.planner import Planner, planner_for_map
from mikes.params import Config


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--map", help="map file (default: the config's map.path)")
    parser.add_argument("--repeat", type=int, default=15, help="timed repetitions per query")
    parser.add_argument("--pairs", type=int, default=6, help="door pairs and random pairs")
    parser.add_argument("--fine-cell-mm", type=float, default=50.0,
                        help="cell size of the finer grid (0 = skip it)")
    parser.add_argument("--fine-repeat", type=int, default=3, help="repetitions on the fine grid")
    parser.add_argument("--seed", type=int, default=1, help="seed of the random pairs")
    parser.add_argument("--json", action="store_true", help="also print one JSON object")


def _corner_cells(planner: Planner) -> list[tuple[int, int]]:
    free = np.flatnonzero(planner.free.ravel())
    fy, fx = np.divmod(free, planner.cols)
    sw, ne = free[np.argmin(fx + fy)], free[np.argmax(fx + fy)]
    nw, se = free[np.argmin(fx - fy)], free[np.argmax(fx - fy)]
    return [(int(sw), int(ne)), (int(nw), int(se))]


def _door_pairs(bmap, planner: Planner, k: int) -> list[tuple[int, int]]:
    cells = []
    for d in bmap.doors:
        c = planner.snap(float(d.goal_mm[0]), float(d.goal_mm[1]))
        cells.append(c)
    cells = np.array(cells)
    # farthest by path cost: the landmark rows hold exact distances from each door's cell
    dist = planner.landmarks.distances(cells, cells)
    iu = np.triu_indices(len(cells), 1)
    order = np.argsort(dist[iu])[::-1][:k]
    return [(int(cells[iu[0][i]]), int(cells[iu[1][i]])) for i in order]


def _random_pairs(planner: Planner, k: int, rng: np.random.Generator) -> list[tuple[int, int]]:
    free = np.flatnonzero(planner.free.ravel())
    comp = planner.component.ravel()
    big = np.bincount(comp[free]).argmax()
    free = free[comp[free] == big]
    landmarks = set(planner.landmark_cells.tolist())
    out = []
    while len(out) < k:
        a, b = (int(x) for x in rng.choice(free, 2))
        if b not in landmarks and a != b:
            out.append((a, b))
    return out


def _time_queries(planner: Planner, pairs, repeat: int) -> dict:
    cols = planner.cols
    w = planner.params.wall_cost_weight
    search_t, plan_t, base_t, ratios, dcost = [], [], [], [], []
    search_w, base_w = [], []
    expanded, base_expanded, lengths = [], [], []
    for s, g in pairs:
        st, pt, bt, sw, bw = [], [], [], [], []
        s_xy, g_xy = planner.centre_of(s), planner.centre_of(g)
        for _ in range(repeat):
            planner.landmarks.clear_cache()
            t0, w0 = time.process_time(), time.perf_counter()
            cells, cost, exp = planner.search(s, g)
            st.append(time.process_time() - t0)
            sw.append(time.perf_counter() - w0)
            planner.landmarks.clear_cache()
            t0 = time.process_time()
            planner.plan(s_xy, g_xy)
            pt.append(time.process_time() - t0)
            if len(bt) < max(1, repeat // 3):
                t0, w0 = time.process_time(), time.perf_counter()
                _, bcost, bexp = baseline_astar(planner.blocked, planner.penalty, w,
                                                (s % cols, s // cols), (g % cols, g // cols))
                bt.append(time.process_time() - t0)
                bw.append(time.perf_counter() - w0)
        search_t.append(statistics.median(st))
        search_w.append(statistics.median(sw))
        base_w.append(statistics.median(bw))
        plan_t.append(statistics.median(pt))
        base_t.append(statistics.median(bt))
        ratios.append(base_t[-1] / search_t[-1])
        dcost.append(abs(cost - bcost))
        expanded.append(exp)
        base_expanded.append(bexp)
        lengths.append(len(cells))
    return {
        "queries": len(pairs),
        "search_ms_median": 1e3 * statistics.median(search_t),
        "search_ms_max": 1e3 * max(search_t),
        "plan_ms_median": 1e3 * statistics.median(plan_t),
        "search_wall_ms_median": 1e3 * statistics.median(search_w),
        "baseline_wall_ms_median": 1e3 * statistics.median(base_w),
        "baseline_ms_median": 1e3 * statistics.median(base_t),
        "speedup_median": statistics.median(ratios),
        "speedup_min": min(ratios),
        "max_cost_difference": max(dcost),
        "equal_cost": max(dcost) < 1e-6,
        "path_cells_median": statistics.median(lengths),
        "expanded_median": statistics.median(expanded),
        "baseline_expanded_median": statistics.median(base_expanded),
    }


def _line(name: str, r: dict) -> str:
    return (f"{name:<18} {r['queries']:>2} queries  search {r['search_ms_median']:7.3f} ms "
            f"(max {r['search_ms_max']:.3f})  plan {r['plan_ms_median']:7.3f} ms  "
            f"baseline {r['baseline_ms_median']:8.2f} ms  speed-up {r['speedup_median']:6.1f}× "
            f"(min {r['speedup_min']:.1f}×)  equal cost {'yes' if r['equal_cost'] else 'NO'} "
            f"(|Δ| {r['max_cost_difference']:.1e})  cells {r['path_cells_median']:.0f}  "
            f"expanded {r['expanded_median']:.0f} vs {r['baseline_expanded_median']:.0f}  "
            f"[wall: search {r['search_wall_ms_median']:.3f} ms, baseline "
            f"{r['baseline_wall_ms_median']:.2f} ms]")


def _bench_grid(bmap, config: Config, args, repeat: int, label: str, out: dict,
                random_only: bool = False) -> None:
    t0 = time.process_time()
    planner = planner_for_map(bmap, config.planner)
    build = time.process_time() - t0
    g = bmap.grid
    print(f"{label}: grid {g.cols}×{g.rows} cells of {g.cell_mm:g} mm, "
          f"{g.free_cells} free; per-grid precompute {build * 1e3:.0f} ms "
          f"({len(planner.landmark_cells)} landmarks: {len(bmap.doors)} door goals + "
          f"{len(planner.landmark_cells) - len(bmap.doors)} sampled; "
          f"{planner.landmarks.dist.nbytes / 1e6:.1f} MB)", flush=True)
    res = {"cell_mm": g.cell_mm, "cols": g.cols, "rows": g.rows, "free_cells": g.free_cells,
           "precompute_ms": build * 1e3, "landmarks": int(len(planner.landmark_cells))}
    rng = np.random.default_rng(args.seed)
    sets = [("corner to corner", _corner_cells(planner))]
    if not random_only:
        sets.append(("door to door", _door_pairs(bmap, planner, args.pairs)))
    sets.append(("random points", _random_pairs(planner, args.pairs, rng)))
    for name, pairs in sets:
        r = _time_queries(planner, pairs, repeat)
        res[name.replace(" ", "_")] = r
        print("  " + _line(name, r), flush=True)
    out[label] = res


def run(args: argparse.Namespace, config: Config) -> int:
    path = args.map or config.map.path
    bmap = load_map(path, config.map, config.robot)
    out: dict = {"map": str(path), "python": sys.version.split()[0]}
    print(f"mikes bench plan — {path}, wall cost weight {config.planner.wall_cost_weight:g}, "
          f"{args.repeat} repetitions per query, one core; times are CPU time of this process "
          f"(medians), wall-clock in brackets", flush=True)
    _bench_grid(bmap, config, args, args.repeat, "pavilion grid", out)
    if args.fine_cell_mm > 0:
        scale = config.map.grid_cell_mm / args.fine_cell_mm
        mp = dataclasses.replace(config.map, grid_cell_mm=args.fine_cell_mm,
                                 inflation_cells=int(round(config.map.inflation_cells * scale)))
        fine = load_map(path, mp, config.robot)
        _bench_grid(fine, config, args, args.fine_repeat, f"{args.fine_cell_mm:g} mm grid",
                    out, random_only=False)
    if args.json:
        print(json.dumps(out))
    return 0
