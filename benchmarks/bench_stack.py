"""The whole stack's speed: wall seconds per simulated second, real-time factor, memory.

Runs the paper's two-obstacle scenario four ways: lockstep in one process and lockstep
with one process per node (DDS), both capped at --seconds of sim time; realtime with one
process per node to the goal (the bridge, WBC and NMPC SCHED_FIFO where permitted, the
planners and the recorder niced), and the same with --no-fifo (normal priority) to show
what real-time scheduling is worth here. Reads each node's update-time statistics, peak memory and CPU
seconds per simulated second (user + system, from /proc, start-up left out).
``LEGGED_NAV_PROFILE_DIR=DIR`` writes a CPU-time cProfile of every node process
(legged_density_planner/stack/profile.py) for the node-by-node breakdown.

    .venv/bin/python benchmarks/bench_stack.py [--seconds 10]
Writes benchmarks/results/stack.json.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MUJOCO_GL", "osmesa")
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import RESULTS_DIR, machine_info, print_table, write_json  # noqa: E402
from legged_density_planner.stack.bringup import RunOptions, run_scenario  # noqa: E402

# label, mode, processes, to the goal (else --seconds), real-time scheduling
CASES = (("lockstep, one process", "lockstep", False, False, False),
         ("lockstep, processes", "lockstep", True, False, False),
         ("realtime, processes", "realtime", True, True, True),
         ("realtime, processes, normal priority", "realtime", True, True, False))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0, help="sim seconds per case")
    parser.add_argument("--scenario", default="paper_two_obstacles")
    args = parser.parse_args(argv)
    info = machine_info(openblas_num_threads=os.environ.get("OPENBLAS_NUM_THREADS"))
    os.environ.setdefault("ROS_DOMAIN_ID", str(20 + os.getpid() % 70))
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        for label, mode, processes, to_goal, fifo in CASES:
            summary = run_scenario(RunOptions(scenario=args.scenario, out=Path(tmp) / label.replace(" ", "_"),
                                              mode=mode, processes=processes, fifo=fifo,
                                              max_sim_time=None if to_goal else args.seconds, quiet=True))
            summary.pop("plots", None)
            summary.pop("bag", None)
            results[label] = summary
    rows = []
    for label, s in results.items():
        rows.append([label, s["sim_time_s"], s["wall_time_s"], s["wall_time_s"] / max(s["sim_time_s"], 1e-9),
                     s["realtime_factor"], "yes" if s["fell"] else "no", s["stop_reason"], s["final_distance_m"],
                     s["tracking_rms_m"]])
    print_table(["case", "sim s", "wall s", "wall s / sim s", "RTF", "fell", "stop", "to goal m", "tracking m"],
                rows,
                title=f"stack on {args.scenario}, {info['nproc']} cores")
    rows = []
    for label, s in results.items():
        for key, t in s["timings"].items():
            if t.get("median") is not None:
                rows.append([f"{label}: {key}", t["median"], t["p95"], t["max"]])
    print_table(["node update (ms)", "median", "p95", "max"], rows)
    rows = [[f"{label}: {node}", mb] for label, s in results.items() for node, mb in s["peak_rss_mb"].items()]
    print_table(["peak resident memory", "MB"], rows)
    rows = [[f"{label}: {node}", c] for label, s in results.items() for node, c in s["cpu_s_per_sim_s"].items()]
    rows += [[f"{label}: total", round(sum(v for v in s["cpu_s_per_sim_s"].values() if v), 3)]
             for label, s in results.items()]
    print_table(["CPU seconds per sim second (where the time goes)", "CPU s"], rows)
    rows = [[f"{label}: {node}", how] for label, s in results.items() for node, how in s["scheduling"].items()]
    print_table(["scheduling of the node processes", "policy"], rows)
    one, procs, rt, rt_normal = (results[c[0]] for c in CASES)
    out = {"benchmark": "stack", **info, "scenario": args.scenario, "sim_seconds": args.seconds,
           "wall_per_sim_s_lockstep_one_process": one["wall_time_s"] / one["sim_time_s"],
           "wall_per_sim_s_lockstep_processes": procs["wall_time_s"] / procs["sim_time_s"],
           "realtime_factor_realtime_processes": rt["realtime_factor"],
           "realtime_processes_fell": rt["fell"], "realtime_processes_sim_s": rt["sim_time_s"],
           "realtime_processes_reached_goal": rt["reached_goal"],
           "realtime_processes_scheduling": rt["scheduling"],
           "realtime_factor_realtime_processes_normal_priority": rt_normal["realtime_factor"],
           "realtime_processes_normal_priority_fell": rt_normal["fell"],
           "realtime_processes_normal_priority_sim_s": rt_normal["sim_time_s"],
           "peak_rss_mb": {label: s["peak_rss_mb"] for label, s in results.items()},
           "cpu_s_per_sim_s": {label: s["cpu_s_per_sim_s"] for label, s in results.items()},
           "timings_ms": {label: s["timings"] for label, s in results.items()},
           "runs": results}
    print(f"wrote {write_json(RESULTS_DIR / 'stack.json', out)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
