#!/usr/bin/env python3
"""Navigating on what the lidar found (issue 24): the mapper's errors and cost, and closed-loop runs
on the lidar beside the same worlds on the known map.

Measured, and written to benchmarks/results/perception.json:

1. **Mapping error by range** (no simulation: scans made by ray-circle intersection with the
   UTM-30LX's noise, test/scan_truth.py): cylinders of 0.1, 0.3, 0.5 and 0.7 m whose surface is
   1, 2, 3, 5, 7 and 8 m (map_range) from the sensor, ``--placements`` random bearings each, 5 scans from
   one pose: centre and radius error (median, max), how much the published disc is larger than
   the true one, and the share of published discs that hold the true cylinder;
2. **the mapper's time per scan** (``ObstacleMapper.update``: one scan of the paper's world and of
   20 cylinders, the robot walking through it): median and p99;
3. **closed loop** (``legged-nav run``, lockstep, estimated state; unless ``--no-runs``): the
   worlds hidden_post, post_row and paper_two_obstacles, each with ``--perception map`` and
   ``lidar``: reached, obstacle contacts, min clearance, time to the goal, walked length (the
   true base), the distance at which each obstacle was first mapped and the sight-limited plans.

    .venv/bin/python benchmarks/bench_perception.py [--placements 20] [--no-runs]
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
sys.dont_write_bytecode = True
ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "test"))

import numpy as np  # noqa: E402

from _common import RESULTS_DIR, machine_info, print_table, write_json  # noqa: E402

RANGES = (1.0, 2.0, 3.0, 5.0, 7.0, 8.0)   # map_range is 8 m
RADII = (0.1, 0.3, 0.5, 0.7)
WORLDS = ("hidden_post", "post_row", "paper_two_obstacles")


def mapping_errors(placements: int) -> list[dict]:
    from legged_density_planner.common.lidar import LidarSpec
    from obstacle_mapper.mapper import ObstacleMapper
    from scan_truth import pose_at, scan_at

    spec = LidarSpec()
    base = np.array([0.0, 0.0, 0.3])
    rng = np.random.default_rng(24)
    rows = []
    for distance in RANGES:
        for radius in RADII:
            centre_err, radius_err, excess, held, missed = [], [], [], 0, 0
            for _ in range(placements):
                yaw = rng.uniform(-math.pi, math.pi)
                bearing = yaw + rng.uniform(-1.0, 1.0)
                sensor = base[:2] + spec.mount_xyz[0] * np.array([math.cos(yaw), math.sin(yaw)])
                c = sensor + (distance + radius) * np.array([math.cos(bearing), math.sin(bearing)])
                m = ObstacleMapper()
                for k in range(5):
                    m.update(scan_at(spec, base, yaw, [(c[0], c[1], radius)], rng, stamp=0.025 * k),
                             pose_at(base, yaw, 0.025 * k))
                obs = m.obstacles()
                if len(obs) != 1:
                    missed += 1
                    continue
                o = obs[0]
                d = math.hypot(o.cx - c[0], o.cy - c[1])
                centre_err.append(d)
                radius_err.append(o.radius_fit - radius)
                excess.append(o.radius - radius)
                held += d + radius <= o.radius
            n = len(centre_err)
            rows.append({"range_m": distance, "radius_m": radius, "placements": placements, "missed": missed,
                         "centre_error_mm_median": 1e3 * float(np.median(centre_err)) if n else None,
                         "centre_error_mm_max": 1e3 * float(np.max(centre_err)) if n else None,
                         "radius_error_mm_median": 1e3 * float(np.median(radius_err)) if n else None,
                         "radius_error_mm_max_abs": 1e3 * float(np.max(np.abs(radius_err))) if n else None,
                         "published_excess_cm_median": 1e2 * float(np.median(excess)) if n else None,
                         "held_share": held / n if n else None})
    return rows


def scan_times(scans: int) -> list[dict]:
    from legged_density_planner.common.lidar import LidarSpec
    from obstacle_mapper.mapper import ObstacleMapper
    from scan_truth import pose_at, scan_at

    spec = LidarSpec()
    rng = np.random.default_rng(5)
    worlds = {"paper_two_obstacles": [(3.0, 0.1, 0.5), (7.0, -1.0, 0.5)],
              "20 cylinders": [(rng.uniform(2, 12), rng.uniform(-4, 4), rng.uniform(0.1, 0.5)) for _ in range(20)]}
    out = []
    for name, world in worlds.items():
        m = ObstacleMapper()
        frames = []
        for k in range(scans):
            x = 0.5 * 0.025 * k % 10.0                      # walking at 0.5 m/s along x
            base = np.array([x, -1.8 if name == "20 cylinders" else 0.0, 0.3])
            frames.append((scan_at(spec, base, 0.0, world, rng, stamp=0.025 * k), pose_at(base, 0.0, 0.025 * k)))
        ms = []
        for scan, pose in frames:
            t0 = time.perf_counter()
            m.update(scan, pose)
            ms.append((time.perf_counter() - t0) * 1e3)
        out.append({"world": name, "scans": scans, "mapped": len(m.obstacles()),
                    "ms_median": float(np.median(ms)), "ms_p99": float(np.percentile(ms, 99)),
                    "ms_max": float(np.max(ms))})
    return out


def walked_length(bag_dir) -> float:
    from legged_density_planner.stack import bag

    base = bag.base_trajectory(bag.read_bag(bag_dir, [bag.topics.GROUND_TRUTH_ODOM, bag.topics.ODOM],
                                            raw_topics=[bag.topics.GROUND_TRUTH_ODOM, bag.topics.ODOM]))
    return float(np.sum(np.hypot(np.diff(base.x), np.diff(base.y))))


def closed_loop() -> list[dict]:
    from legged_density_planner.stack.bringup import RunOptions, run_scenario

    rows = []
    for world in WORLDS:
        for perception in ("map", "lidar"):
            out = Path(tempfile.mkdtemp(prefix=f"perception_{world}_{perception}_"))
            s = run_scenario(RunOptions(scenario=world, out=out, quiet=True, plots=False, perception=perception))
            p = s.get("perception") or {}
            rows.append({"world": world, "perception": perception, "reached": s["reached_goal"],
                         "contacts": s["obstacle_contacts"], "fell": s["fell"],
                         "min_clearance_m": s["min_clearance_m"], "time_to_goal_s": s["sim_time_s"],
                         "walked_m": walked_length(out / "bag"), "wall_s": s["wall_time_s"],
                         "first_mapped_m": [o.get("first_range_m") for o in p.get("obstacles", [])] or None,
                         "holds_all": p.get("holds_all"), "phantoms": p.get("phantom_count"),
                         "sight_limited_paths": p.get("sight_limited_paths"),
                         "scan_ms_median": p.get("scan_ms_median"), "scan_ms_p99": p.get("scan_ms_p99")})
            print(f"  {world} {perception}: reached {s['reached_goal']}, {s['sim_time_s']} s", flush=True)
    return rows


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--placements", type=int, default=20)
    parser.add_argument("--scans", type=int, default=2000)
    parser.add_argument("--no-runs", action="store_true", help="only the mapper (no closed-loop runs)")
    args = parser.parse_args()
    result = {"machine": machine_info()}
    errors = mapping_errors(args.placements)
    result["mapping_error"] = errors
    print_table(["range m", "radius m", "centre mm med", "centre mm max", "radius mm med", "|radius| mm max",
                 "excess cm", "held", "missed"],
                [[r["range_m"], r["radius_m"], r["centre_error_mm_median"], r["centre_error_mm_max"],
                  r["radius_error_mm_median"], r["radius_error_mm_max_abs"], r["published_excess_cm_median"],
                  r["held_share"], r["missed"]] for r in errors],
                title=f"Mapping error by range (5 scans from one pose, {args.placements} bearings each)")
    times = scan_times(args.scans)
    result["scan_time"] = times
    print_table(["world", "scans", "mapped", "ms median", "ms p99", "ms max"],
                [[t["world"], t["scans"], t["mapped"], t["ms_median"], t["ms_p99"], t["ms_max"]] for t in times],
                title="The mapper's time per scan")
    if not args.no_runs:
        runs = closed_loop()
        result["closed_loop"] = runs
        print_table(["world", "perception", "reached", "contacts", "min clearance m", "time s", "walked m",
                     "first mapped m", "sight-limited plans"],
                    [[r["world"], r["perception"], str(r["reached"]), r["contacts"], r["min_clearance_m"],
                      r["time_to_goal_s"], r["walked_m"],
                      ", ".join(f"{v:.2f}" for v in r["first_mapped_m"]) if r["first_mapped_m"] else "-",
                      r["sight_limited_paths"]] for r in runs],
                    title="Closed loop: the known map against the lidar")
    path = write_json(RESULTS_DIR / "perception.json", result)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
