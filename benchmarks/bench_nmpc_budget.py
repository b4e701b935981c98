"""NMPC update time with and without its wall-time budget (issue 27 #3), core only (no ROS).

The case that had no bound: a robot that does not move (a stalled simulation: the same
standing state every update, stamped on the wall clock as in a realtime run that keeps real
time, so the budget is wall time) under the largest legal /cmd_vel (1.0, 0.5 m/s, 1.5 rad/s),
trotting, so that the reference runs away from the robot. For each budget (0: none, the
default; 30 ms, the update period; 10 ms) and each SQP
iteration count (1, the default; 3), the same updates are timed: median, p95, p99 and max
wall ms, how many the budget cut (``budget_exhausted``) and how many failed.

    .venv/bin/python benchmarks/bench_nmpc_budget.py [--updates 300]
Writes benchmarks/results/nmpc_budget.json.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402

from _common import RESULTS_DIR, machine_info, print_table, write_json  # noqa: E402
from centroidal_nmpc.controller import LocomotionSettings  # noqa: E402
from centroidal_nmpc.model import from_pinocchio  # noqa: E402
from centroidal_nmpc.mpc import MpcSettings  # noqa: E402
from centroidal_nmpc.runner import NmpcRunner, RunnerSettings  # noqa: E402
from legged_density_planner.common import robot  # noqa: E402
from legged_density_planner.common.interfaces import RobotState  # noqa: E402

DT = 0.03


def stalled(model, budget_ms: float, sqp_iterations: int, updates: int) -> dict:
    settings = LocomotionSettings(gait="trot", mpc=MpcSettings(dt=DT, sqp_iterations=sqp_iterations,
                                                               time_budget_ms=budget_ms,
                                                               max_consecutive_failures=10 ** 6))
    runner = NmpcRunner(settings, RunnerSettings(), model=model)
    runner.request_gait("trot")
    height, q = robot.nominal_stand()
    times = []
    start = time.perf_counter()
    for k in range(updates):
        t = time.perf_counter() - start       # stamps on the wall clock: a realtime run at real time
        runner.set_cmd_vel(1.0, 0.5, 1.5, t)
        state = RobotState(t, np.array([0.0, 0.0, height]), np.array([0, 0, 0, 1.0]), np.zeros(3), np.zeros(3),
                           q, np.zeros(12), np.ones(4, bool))
        t0 = time.perf_counter()
        runner.update(state)
        times.append((time.perf_counter() - t0) * 1e3)
    a = np.asarray(times[1:])        # the first update builds the solver's caches
    return {"budget_ms": budget_ms, "sqp_iterations": sqp_iterations, "updates": len(a),
            "median_ms": float(np.median(a)), "p95_ms": float(np.percentile(a, 95)),
            "p99_ms": float(np.percentile(a, 99)), "max_ms": float(a.max()),
            "over_budget": int(np.sum(a > budget_ms)) if budget_ms > 0 else None,
            "budget_exhausted": runner.ctl.mpc.ws.budget_exhausted, "failures": runner.counters["failures"]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--updates", type=int, default=300)
    args = ap.parse_args(argv)
    model = from_pinocchio()
    rows = [stalled(model, budget, sqp, args.updates) for sqp in (1, 3) for budget in (0.0, 30.0, 10.0)]
    print_table(["SQP it.", "budget ms", "median", "p95", "p99", "max", "over budget", "budget_exhausted",
                 "failures"],
                [[r["sqp_iterations"], r["budget_ms"] or "none", f"{r['median_ms']:.2f}", f"{r['p95_ms']:.2f}",
                  f"{r['p99_ms']:.2f}", f"{r['max_ms']:.2f}", r["over_budget"] if r["over_budget"] is not None else "-",
                  r["budget_exhausted"], r["failures"]] for r in rows],
                title=f"NMPC update (ms), stalled robot under the largest /cmd_vel, {args.updates} updates")
    path = write_json(RESULTS_DIR / "nmpc_budget.json", {"machine": machine_info(), "rows": rows})
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
