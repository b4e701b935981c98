#!/usr/bin/env python3
"""The same random worlds on the known map and on the lidar (issue 24): ``legged-nav sweep`` twice,
``--perception map`` and ``--perception lidar``, same seed, and a table of the two.

Per perception: worlds that reached the goal, falls, worlds with obstacle contacts, min clearance
(min, median), time to the goal (median, max), walked length (the true base, paths.json); per
world, the lidar run against the map run: extra walked length and extra time (median, max).
Written to benchmarks/results/perception_sweep.json; the sweeps' own folders are kept
(``--out``).

    .venv/bin/python benchmarks/bench_perception_sweep.py [--worlds 20] [--seed 1] [--jobs 2] [--out DIR]
    .venv/bin/python benchmarks/bench_perception_sweep.py --from MAP_DIR LIDAR_DIR   # tables of done sweeps
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import subprocess
import sys
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
sys.dont_write_bytecode = True
ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402

from _common import RESULTS_DIR, machine_info, print_table, write_json  # noqa: E402


def _rows(sweep_dir: Path) -> dict[int, dict]:
    with open(sweep_dir / "results.csv", newline="", encoding="utf-8") as f:
        return {int(r["world"]): r for r in csv.DictReader(f)}


def _walked(sweep_dir: Path, world: int) -> float | None:
    path = sweep_dir / "worlds" / f"world_{world:03d}" / "paths.json"
    if not path.exists():
        return None
    pts = np.asarray(json.loads(path.read_text())["walked"], float).reshape(-1, 2)
    return float(np.sum(np.hypot(*np.diff(pts, axis=0).T))) if len(pts) > 1 else 0.0


def _num(row: dict, key: str):
    try:
        return float(row[key])
    except (KeyError, TypeError, ValueError):
        return None


def summarise(map_dir: Path, lidar_dir: Path) -> dict:
    out = {"map_dir": str(map_dir), "lidar_dir": str(lidar_dir), "by_perception": {}, "paired": {}}
    rows = {"map": _rows(map_dir), "lidar": _rows(lidar_dir)}
    for name, table in rows.items():
        folder = map_dir if name == "map" else lidar_dir
        ok = [r for r in table.values() if r["status"] == "ok"]
        clear = [v for v in (_num(r, "min_clearance_m") for r in ok) if v is not None]
        reached = [r for r in ok if r.get("reached_goal") == "True"]
        times = [_num(r, "sim_time_s") for r in reached]
        walked = [w for w in (_walked(folder, int(r["world"])) for r in reached) if w is not None]
        out["by_perception"][name] = {
            "worlds": len(table), "completed": len(ok), "reached": len(reached),
            "falls": sum(r.get("fell") == "True" for r in ok),
            "worlds_with_contacts": sum((_num(r, "obstacle_contacts") or 0) > 0 for r in ok),
            "min_clearance_m_min": min(clear) if clear else None,
            "min_clearance_m_median": float(np.median(clear)) if clear else None,
            "time_to_goal_s_median": float(np.median(times)) if times else None,
            "time_to_goal_s_max": float(np.max(times)) if times else None,
            "walked_m_median": float(np.median(walked)) if walked else None,
            "holds_all": sum(r.get("perception_holds_all") == "True" for r in ok) if name == "lidar" else None,
            "phantoms": sum(int(_num(r, "perception_phantom_count") or 0) for r in ok) if name == "lidar" else None,
            "first_mapped_m_min_median": (float(np.median([v for v in (_num(r, "perception_first_range_m_min")
                                                                        for r in ok) if v is not None]))
                                          if name == "lidar" and ok else None),
        }
    both = sorted(set(rows["map"]) & set(rows["lidar"]))
    extra_len, extra_time, clear_diff = [], [], []
    for w in both:
        a, b = rows["map"][w], rows["lidar"][w]
        if a.get("reached_goal") == "True" and b.get("reached_goal") == "True":
            la, lb = _walked(map_dir, w), _walked(lidar_dir, w)
            if la is not None and lb is not None:
                extra_len.append(lb - la)
            extra_time.append(_num(b, "sim_time_s") - _num(a, "sim_time_s"))
            clear_diff.append(_num(b, "min_clearance_m") - _num(a, "min_clearance_m"))
    out["paired"] = {"worlds": len(extra_time),
                     "extra_walked_m_median": float(np.median(extra_len)) if extra_len else None,
                     "extra_walked_m_max": float(np.max(extra_len)) if extra_len else None,
                     "extra_time_s_median": float(np.median(extra_time)) if extra_time else None,
                     "extra_time_s_max": float(np.max(extra_time)) if extra_time else None,
                     "clearance_change_m_median": float(np.median(clear_diff)) if clear_diff else None,
                     "clearance_change_m_min": float(np.min(clear_diff)) if clear_diff else None}
    return out


def _sweep(perception: str, args, out: Path) -> None:
    cmd = [str(ROOT / ".venv" / "bin" / "legged-nav"), "sweep", "--worlds", str(args.worlds), "--seed", str(args.seed),
           "--out", str(out), "--jobs", str(args.jobs), "--perception", perception, "--no-bags"]
    print("$", " ".join(cmd), flush=True)
    subprocess.run(cmd, check=True)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--worlds", type=int, default=20)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--out", default="out/perception_sweep")
    parser.add_argument("--from", dest="done", nargs=2, metavar=("MAP_DIR", "LIDAR_DIR"), default=None)
    args = parser.parse_args()
    if args.done:
        map_dir, lidar_dir = (Path(p) for p in args.done)
    else:
        map_dir, lidar_dir = Path(args.out) / "map", Path(args.out) / "lidar"
        _sweep("map", args, map_dir)
        _sweep("lidar", args, lidar_dir)
    result = {"machine": machine_info(), "worlds": args.worlds, "seed": args.seed, **summarise(map_dir, lidar_dir)}
    bp = result["by_perception"]
    keys = [("reached", "reached"), ("falls", "falls"), ("worlds_with_contacts", "worlds with contacts"),
            ("min_clearance_m_min", "min clearance, min (m)"), ("min_clearance_m_median", "min clearance, median (m)"),
            ("time_to_goal_s_median", "time to goal, median (s)"), ("time_to_goal_s_max", "time to goal, max (s)"),
            ("walked_m_median", "walked, median (m)")]
    print_table(["", "known map", "lidar"], [[label, bp["map"][k], bp["lidar"][k]] for k, label in keys],
                title=f"{result['worlds']} worlds of seed {result['seed']}")
    p = result["paired"]
    print_table(["lidar against the map, per world", "median", "max / min"],
                [["extra walked (m)", p["extra_walked_m_median"], p["extra_walked_m_max"]],
                 ["extra time (s)", p["extra_time_s_median"], p["extra_time_s_max"]],
                 ["clearance change (m)", p["clearance_change_m_median"], p["clearance_change_m_min"]]])
    path = write_json(RESULTS_DIR / "perception_sweep.json", result)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
