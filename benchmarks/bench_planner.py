"""Benchmark of the density planner against OMPL (prints a table, writes results/planner.json).

    .venv/bin/python benchmarks/bench_planner.py [--repeats N] [--out PATH]

Measured (medians over repeats, wall clock, this machine):

* gradient_100k_ms: DensityField.gradient at 100,000 points, 10 obstacles.
* replan_ms: one replanning cycle of the node (horizon 2 s, the node's default), from
  poses along the full path, in the paper's two-obstacle quadruped world: start (0, 0),
  goal (10, 0), discs r = 0.5 at (3, 0.1) and (7, -1), sensing radius 1.5, both
  inflated by the robot radius 0.35 (r = 0.85, s = 1.85).
* node_cycle_ms: the node's whole cycle (FeedbackPlanner.replan: horizon plan + full path).
* full_path_ms / full_path_length_m: the whole path to the goal in that world.
* ompl_rrtconnect_ms / ompl_rrtstar_1s_length_m: OMPL (PyPI wheel ``ompl``, optional)
  in the same world, RealVectorStateSpace(2) with bounds x in [-2, 12], y in [-4, 4],
  valid = outside every inflated disc (Python callback), path length objective.
  If ``ompl`` cannot be imported the entries are null and the reason is recorded.

* worlds: where the paper's assumptions break (a goal in a sensing region, rows of
  posts with gaps of several widths, pockets, a start in a ring, a goal enclosed by
  posts) beside the paper's world. Ours is the node's core (FeedbackPlanner with the
  repair, margin 0.1 m) from the start; RRTConnect (1 s budget, ``--world-repeats``
  runs) in the same run, valid = outside every inflated (unrepaired) disc. Per world:
  ours reached / stop reason, RRTConnect successes, median lengths, their ratio, and
  the smallest clearance of the segments to an inflated disc, ours and over all
  RRTConnect paths (clearance of the robot's body = this, the inflation is its radius).

Planner settings are the defaults of PlannerSettings unless a row says otherwise.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from legged_density_planner.planning.density import DensityField  # noqa: E402
from legged_density_planner.common.interfaces import CircularObstacle  # noqa: E402
from legged_density_planner.planning.assumptions import AssumptionError  # noqa: E402
from legged_density_planner.planning.escape import segment_clearance  # noqa: E402
from legged_density_planner.planning.planner import (  # noqa: E402
    FeedbackPlanner,
    PlannerSettings,
    plan_path,
    segments_clear_of_unsafe,
)

ROBOT_RADIUS = 0.35
START = (0.0, 0.0)
GOAL = (10.0, 0.0)
BOUNDS = ((-2.0, 12.0), (-4.0, 4.0))


def quadruped_world(sensing_radius: float = 1.5, alpha: float = 0.2) -> DensityField:
    obs = [CircularObstacle((3.0, 0.1), 0.5, sensing_radius).inflated(ROBOT_RADIUS),
           CircularObstacle((7.0, -1.0), 0.5, sensing_radius).inflated(ROBOT_RADIUS)]
    return DensityField(GOAL, obs, alpha=alpha)


def timed(fn, repeats: int) -> tuple[float, object]:
    """Median wall time in ms over ``repeats`` calls (after one warm-up) and the last result."""
    result = fn()
    samples = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        result = fn()
        samples.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(samples), result


def bench_gradient(repeats: int) -> float:
    rng = np.random.default_rng(0)
    obstacles = [CircularObstacle((float(x), float(y)), 0.5, 1.5)
                 for x, y in rng.uniform([0.0, -5.0], [10.0, 5.0], size=(10, 2))]
    field = DensityField((20.0, 0.0), obstacles, alpha=0.2)
    points = rng.uniform([0.0, -5.0], [10.0, 5.0], size=(100_000, 2))
    ms, _ = timed(lambda: field.gradient(points), repeats)
    return ms


def bench_ours(repeats: int) -> dict:
    field = quadruped_world()
    out: dict = {}
    ms, path = timed(lambda: plan_path(field, START), repeats)
    assert path.reached_goal and segments_clear_of_unsafe(field, path.points).all()
    out.update(full_path_ms=ms, full_path_length_m=path.length, full_path_points=len(path.points),
               full_path_min_clearance_m=path.min_clearance, full_path_reason=path.reason.value)
    # the node's cycle: a horizon plan from the current pose, at poses along the path
    poses = path.points[:: max(1, len(path.points) // 20)]
    cycle = []
    for pose in poses:
        m, _ = timed(lambda p=pose: plan_path(field, p, horizon=2.0), max(3, repeats // 5))
        cycle.append(m)
    out["replan_ms"] = statistics.median(cycle)
    out["replan_ms_max_over_poses"] = max(cycle)
    # the node's whole cycle (FeedbackPlanner.replan): horizon plan + full path to the goal
    core = FeedbackPlanner(robot_radius=ROBOT_RADIUS)
    core.set_obstacles([CircularObstacle((3.0, 0.1), 0.5, 1.5), CircularObstacle((7.0, -1.0), 0.5, 1.5)])
    core.set_goal(GOAL)
    node_cycle = []
    for pose in poses:
        core.set_pose(pose)
        m, result = timed(core.replan, max(3, repeats // 5))
        assert result.ok
        node_cycle.append(m)
    out["node_cycle_ms"] = statistics.median(node_cycle)
    # the paper's fixed-step explicit Euler, at the default dt and at the authors' smallest
    for dt in (0.05, 0.01):
        ms_euler, euler = timed(lambda d=dt: plan_path(field, START, method="euler", dt=d),
                                max(3, repeats // 2))
        key = f"full_path_euler_dt{dt:g}".replace(".", "")
        out.update({f"{key}_ms": ms_euler, f"{key}_length_m": euler.length,
                    f"{key}_points": len(euler.points)})
    # geometry vs the tuning parameters: sensing radius (physical, before inflation), alpha
    out["length_vs_sensing_radius_m"] = {
        f"{s:g}": plan_path(quadruped_world(sensing_radius=s), START).length
        for s in (0.7, 0.9, 1.2, 1.5)}
    out["length_vs_alpha_m"] = {f"{a:g}": plan_path(quadruped_world(alpha=a), START).length
                                for a in (0.05, 0.2, 1.0, 3.0)}
    return out


def bench_ompl(repeats: int, star_repeats: int) -> dict:
    try:
        import ompl
        from ompl import base as ob
        from ompl import geometric as og
    except Exception as exc:  # noqa: BLE001 - any import failure is reported, not raised
        return {"ompl_available": False, "ompl_error": f"{type(exc).__name__}: {exc}",
                "ompl_rrtconnect_ms": None, "ompl_rrtstar_1s_length_m": None}
    try:
        from ompl import util as ou
        ou.setLogLevel(ou.LogLevel.LOG_WARN)
    except Exception:  # noqa: BLE001 - logging level is cosmetic
        pass

    field = quadruped_world()

    def solve(planner_cls, budget_s: float):
        ss, si = _simple_setup(ob, og, field.obstacles, BOUNDS, START, GOAL)
        ss.setOptimizationObjective(ob.PathLengthOptimizationObjective(si))
        ss.setPlanner(planner_cls(si))
        t0 = time.perf_counter()
        solved = ss.solve(budget_s)
        ms = (time.perf_counter() - t0) * 1e3
        if not (solved and ss.haveExactSolutionPath()):
            return ms, None, None
        path = ss.getSolutionPath()
        states = path.getStates()
        pts = np.array([[s[0], s[1]] for s in states])
        return ms, path.length(), pts

    try:
        import importlib.metadata

        version = importlib.metadata.version("ompl")
    except Exception:  # noqa: BLE001 - the version is informative only
        version = getattr(ompl, "__version__", "unknown")
    out: dict = {"ompl_available": True, "ompl_version": version}
    conn = [solve(og.RRTConnect, 1.0) for _ in range(repeats)]
    ok = [c for c in conn if c[1] is not None]
    out["ompl_rrtconnect_ms"] = statistics.median(c[0] for c in conn)
    out["ompl_rrtconnect_length_m"] = statistics.median(c[1] for c in ok) if ok else None
    out["ompl_rrtconnect_success"] = f"{len(ok)}/{len(conn)}"
    star = [solve(og.RRTstar, 1.0) for _ in range(star_repeats)]
    ok = [c for c in star if c[1] is not None]
    out["ompl_rrtstar_1s_length_m"] = statistics.median(c[1] for c in ok) if ok else None
    out["ompl_rrtstar_success"] = f"{len(ok)}/{len(star)}"
    # exact check of OMPL's segments against the discs (its checker samples at 1.6 cm)
    out["ompl_rrtstar_segments_exactly_clear"] = all(
        bool(segments_clear_of_unsafe(field, c[2]).all()) for c in ok)
    out["ompl_rrtstar_min_clearance_m"] = (
        min(float(field.signed_clearance(c[2]).min()) for c in ok) if ok else None)
    return out


def _row(spacing, n=5, r=0.5, s=1.5, x=5.0):
    return [CircularObstacle((x, (k - (n - 1) / 2) * spacing), r, s) for k in range(n)]


def _pocket(step_deg, radius=2.5, r=0.4, s=1.2):
    angles = np.radians(np.arange(-90.0, 90.0 + 1e-9, step_deg))
    return [CircularObstacle((5.0 + radius * math.cos(a), radius * math.sin(a)), r, s) for a in angles]


def _ring(n=8, radius=1.5, center=(8.0, 0.0)):
    return [CircularObstacle((center[0] + radius * math.cos(2 * math.pi * k / n),
                              center[1] + radius * math.sin(2 * math.pi * k / n)), 0.3, 0.8) for k in range(n)]


PAPER = [CircularObstacle((3.0, 0.1), 0.5, 1.5), CircularObstacle((7.0, -1.0), 0.5, 1.5)]
WIDE = 2 * 0.85 + 0.7          # row: 0.7 m between the inflated posts (the world)
JUST_WIDER = 2 * 0.85 + 0.25   # 0.25 m: just wider than the repair needs (2 margin = 0.2 m)
JUST_NARROWER = 2 * 0.85 + 0.15
OVERLAP = 2 * 0.85 - 0.1       # the inflated posts overlap: narrower than the robot
#: name: (start, goal, physical obstacles, OMPL bounds ((x_lo, x_hi), (y_lo, y_hi)))
WORLDS = {
    "paper_two_obstacles": ((0.0, 0.0), (10.0, 0.0), PAPER, ((-2.0, 12.0), (-4.0, 4.0))),
    "start_in_a_sensing_region": ((3.0, 1.3), (10.0, 0.0), PAPER, ((-2.0, 12.0), (-4.0, 4.0))),
    "goal_behind_a_disc": ((0.0, 0.3), (6.2, 0.0), [CircularObstacle((5.0, 0.0), 0.5, 1.5)],
                           ((-2.0, 9.0), (-4.0, 4.0))),
    "row_gap_0.7": ((0.0, WIDE / 2), (10.0, WIDE / 2), _row(WIDE), ((-2.0, 12.0), (-8.0, 8.0))),
    "row_gap_just_wider": ((0.0, JUST_WIDER / 2), (10.0, JUST_WIDER / 2), _row(JUST_WIDER),
                           ((-2.0, 12.0), (-8.0, 8.0))),
    "row_gap_just_narrower": ((0.0, JUST_NARROWER / 2), (10.0, JUST_NARROWER / 2), _row(JUST_NARROWER),
                              ((-2.0, 12.0), (-8.0, 8.0))),
    "row_gap_narrower_than_robot": ((0.0, OVERLAP / 2), (10.0, OVERLAP / 2), _row(OVERLAP),
                                    ((-2.0, 12.0), (-8.0, 8.0))),
    "pocket_wide_gaps": ((0.0, 0.5), (10.0, 0.0), _pocket(45.0), ((-2.0, 12.0), (-5.0, 5.0))),
    "pocket_closed": ((0.0, 0.5), (10.0, 0.0), _pocket(15.0), ((-2.0, 12.0), (-5.0, 5.0))),
    "pocket_closed_start_inside": ((5.0, 0.0), (10.0, 0.0), _pocket(15.0), ((-2.0, 12.0), (-5.0, 5.0))),
    "goal_enclosed_by_posts": ((0.0, 0.0), (8.0, 0.0), _ring(), ((-2.0, 12.0), (-4.0, 4.0))),
}


def _ompl_modules():
    try:
        from ompl import base as ob
        from ompl import geometric as og
    except Exception as exc:  # noqa: BLE001 - any import failure is reported, not raised
        return None, None, f"{type(exc).__name__}: {exc}"
    try:
        from ompl import util as ou
        ou.setLogLevel(ou.LogLevel.LOG_ERROR)
    except Exception:  # noqa: BLE001 - logging level is cosmetic
        pass
    return ob, og, None


def _simple_setup(ob, og, discs, bounds, start, goal):
    """OMPL's SimpleSetup of the plane within ``bounds`` ((lo, hi) per axis), valid outside
    every disc of ``discs`` (inflated CircularObstacles), checked every 0.1 % of the extent,
    from ``start`` to ``goal``; returns it and its SpaceInformation."""
    rows = [(o.center[0], o.center[1], o.radius * o.radius) for o in discs]

    def valid(state) -> bool:
        x, y = state[0], state[1]
        return all((x - cx) ** 2 + (y - cy) ** 2 > r2 for cx, cy, r2 in rows)

    space = ob.RealVectorStateSpace(2)
    b = ob.RealVectorBounds(2)
    for i, (lo, hi) in enumerate(bounds):
        b.setLow(i, lo)
        b.setHigh(i, hi)
    space.setBounds(b)
    ss = og.SimpleSetup(space)
    ss.setStateValidityChecker(valid)
    si = ss.getSpaceInformation()
    si.setStateValidityCheckingResolution(0.001)
    s0, s1 = space.allocState(), space.allocState()
    s0[0], s0[1] = start
    s1[0], s1[1] = goal
    ss.setStartAndGoalStates(s0, s1)
    return ss, si


def rrtconnect(start, goal, discs, bounds, budget_s=1.0):
    """One RRTConnect solve: (found, length, points) in the world of inflated ``discs``."""
    ob, og, _ = _ompl_modules()
    ss, si = _simple_setup(ob, og, discs, bounds, start, goal)
    ss.setPlanner(og.RRTConnect(si))
    solved = ss.solve(budget_s)
    if not (solved and ss.haveExactSolutionPath()):
        return False, None, None
    path = ss.getSolutionPath()
    pts = np.array([[st[0], st[1]] for st in path.getStates()])
    return True, path.length(), pts


def polyline_clearance(discs, pts) -> float:
    """The exact smallest distance of a polyline (its segments, not only its points) to the
    inflated discs, minus their radius."""
    pts = np.asarray(pts, dtype=float)
    return float(np.min(segment_clearance(pts[:-1], pts[1:], discs)))


def bench_worlds(repeats: int) -> dict:
    """Ours and RRTConnect in WORLDS (see the module docstring)."""
    ob, _og, error = _ompl_modules()
    out = {}
    for name, (start, goal, physical, bounds) in WORLDS.items():
        inflated = [o.inflated(ROBOT_RADIUS) for o in physical]
        truth = DensityField((1e6, 1e6), inflated)        # the unsafe discs, unrepaired
        row: dict = {"start": list(start), "goal": list(goal),
                     "obstacles_physical": [list(o.as_row()) for o in physical]}
        core = FeedbackPlanner(robot_radius=ROBOT_RADIUS)
        core.set_obstacles(physical)
        try:
            core.set_goal(goal)
        except AssumptionError as exc:
            row.update(ours_reached=False, ours_stop_reason=f"refused_goal:{exc.kind}", ours_message=str(exc))
        else:
            core.set_pose(start)
            t0 = time.perf_counter()
            result = core.replan(now=0.0)
            row["ours_ms"] = (time.perf_counter() - t0) * 1e3
            plan = result.full_plan
            reached = bool(plan.reached_goal and not result.stop_reason)
            row.update(ours_reached=reached, ours_stop_reason=result.stop_reason or plan.reason.value,
                       ours_message=result.message, assumptions=list(core.notes()))
            if reached:
                assert not truth.in_unsafe(plan.points).any()
                assert segments_clear_of_unsafe(truth, plan.points).all()
                row.update(ours_length_m=plan.length,
                           ours_min_clearance_m=polyline_clearance(inflated, plan.points))
        if ob is None:
            row.update(rrtconnect_success=None, rrtconnect_error=error)
        else:
            runs = [rrtconnect(start, goal, inflated, bounds) for _ in range(repeats)]
            ok = [r for r in runs if r[0]]
            row["rrtconnect_success"] = f"{len(ok)}/{len(runs)}"
            if ok:
                row["rrtconnect_length_m"] = statistics.median(r[1] for r in ok)
                row["rrtconnect_min_clearance_m"] = min(polyline_clearance(inflated, r[2]) for r in ok)
                row["rrtconnect_segments_exactly_clear"] = all(
                    bool(segments_clear_of_unsafe(truth, r[2]).all()) for r in ok)
        if row.get("ours_length_m") and row.get("rrtconnect_length_m"):
            row["length_ratio_ours_vs_rrtconnect"] = row["ours_length_m"] / row["rrtconnect_length_m"]
        out[name] = row
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument("--rrtstar-repeats", type=int, default=5)
    parser.add_argument("--world-repeats", type=int, default=10)
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "planner.json")
    args = parser.parse_args(argv)

    results: dict = {
        "machine": {"python": platform.python_version(), "numpy": np.__version__,
                    "platform": platform.platform(), "processor": platform.processor()},
        "settings": {k: (v if not (isinstance(v, float) and math.isinf(v)) else "inf")
                     for k, v in PlannerSettings().__dict__.items()},
        "world": {"start": START, "goal": GOAL, "robot_radius": ROBOT_RADIUS,
                  "obstacles_physical": [[3.0, 0.1, 0.5, 1.5], [7.0, -1.0, 0.5, 1.5]],
                  "obstacles_inflated": [list(o.as_row()) for o in quadruped_world().obstacles]},
        "repeats": args.repeats,
    }
    results["gradient_100k_ms"] = bench_gradient(args.repeats)
    results.update(bench_ours(args.repeats))
    results.update(bench_ompl(args.repeats, args.rrtstar_repeats))
    results["worlds"] = bench_worlds(args.world_repeats)

    star = results.get("ompl_rrtstar_1s_length_m")
    conn_ms = results.get("ompl_rrtconnect_ms")
    results["length_ratio_ours_vs_rrtstar"] = (results["full_path_length_m"] / star) if star else None
    results["time_ratio_ours_vs_rrtconnect"] = (results["full_path_ms"] / conn_ms) if conn_ms else None

    def fmt(v, unit=""):
        if v is None:
            return "n/a"
        if isinstance(v, float):
            return f"{v:.3f}{unit}"
        return f"{v}{unit}"

    rows = [
        ("gradient, 100k points, 10 obstacles", fmt(results["gradient_100k_ms"], " ms")),
        ("replan cycle (horizon 2 s), median over poses", fmt(results["replan_ms"], " ms")),
        ("node cycle (horizon plan + full path), median", fmt(results["node_cycle_ms"], " ms")),
        ("full path to goal (default: adaptive step)", fmt(results["full_path_ms"], " ms")),
        ("full path, fixed-step Euler dt = 0.05 s", fmt(results["full_path_euler_dt005_ms"], " ms")),
        ("full path, fixed-step Euler dt = 0.01 s", fmt(results["full_path_euler_dt001_ms"], " ms")),
        ("OMPL RRTConnect (time to solution)", fmt(conn_ms, " ms")),
        ("ours / RRTConnect time", fmt(results["time_ratio_ours_vs_rrtconnect"])),
        ("full path length (ours)", fmt(results["full_path_length_m"], " m")),
        ("  points (adaptive / Euler 0.05 / Euler 0.01)",
         f"{results['full_path_points']} / {results['full_path_euler_dt005_points']} / "
         f"{results['full_path_euler_dt001_points']}"),
        ("OMPL RRTConnect length", fmt(results.get("ompl_rrtconnect_length_m"), " m")),
        ("OMPL RRT* length, 1 s budget", fmt(star, " m")),
        ("ours / RRT* length", fmt(results["length_ratio_ours_vs_rrtstar"])),
        ("min clearance ours / RRT*", f"{fmt(results['full_path_min_clearance_m'], ' m')} / "
                                      f"{fmt(results.get('ompl_rrtstar_min_clearance_m'), ' m')}"),
    ]
    for s, length in results["length_vs_sensing_radius_m"].items():
        rows.append((f"  ours, length with sensing radius {s} (+0.35)", fmt(length, " m")))
    for a, length in results["length_vs_alpha_m"].items():
        rows.append((f"  ours, length with alpha {a}", fmt(length, " m")))
    if not results.get("ompl_available"):
        rows.append(("OMPL", f"not available: {results['ompl_error']}"))
    rows.append(("", ""))
    rows.append(("world: ours reached (reason) | RRTConnect found | length ours / RRTC", "clearance ours / RRTC"))
    for name, w in results["worlds"].items():
        ours = "yes" if w["ours_reached"] else f"no ({w['ours_stop_reason']})"
        rows.append((f"{name}: {ours} | {w.get('rrtconnect_success')} | "
                     f"{fmt(w.get('ours_length_m'))} / {fmt(w.get('rrtconnect_length_m'))} m "
                     f"= {fmt(w.get('length_ratio_ours_vs_rrtconnect'))}",
                     f"{fmt(w.get('ours_min_clearance_m'), ' m')} / {fmt(w.get('rrtconnect_min_clearance_m'), ' m')}"))
    width = max(len(r[0]) for r in rows)
    print(f"{'benchmark'.ljust(width)}  value")
    print(f"{'-' * width}  -----")
    for name, value in rows:
        print(f"{name.ljust(width)}  {value}")

    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=2, sort_keys=True) + "\n")
    print(f"\nwrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
