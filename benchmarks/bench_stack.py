"""The whole stack's speed: wall and CPU seconds per simulated second, and realtime runs.

Runs the paper's two-obstacle scenario in one session, one case after another:

- lockstep, the default bringup (the control loop composed in one process) and
  --processes (the control loop one process; NMPC, planners, recorder their own), and
  --separate-wbc (every stage a node over DDS: the message-passing loop before the
  control loop was composed) as the comparison, each for --seconds of sim time;
- realtime at 500 Hz and normal priority, --realtime-runs times to the goal with the
  default bringup and with --processes, and once with every stage its own process.

For each: wall s per sim s, real-time factor, CPU s per sim s per process (start-up
left out), the stages' own update time per sim s (``compute_s_per_sim_s``: planner,
MPC, WBC, physics, measured where they run in the bringup's process) and their ratio
``cpu_over_compute``, and peak memory.

    .venv/bin/python benchmarks/bench_stack.py [--seconds 10] [--realtime-runs 10] [--realtime-only]
        [--layouts processes] [--param nmpc.update_period=0.01 --param nmpc.nodes=34] [--name NAME]
Writes benchmarks/results/stack.json (--realtime-only: stack_realtime.json, the layouts compared;
--name NAME: NAME.json), with the --param values (as ``legged-nav run --param``) in it.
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

import numpy as np  # noqa: E402

from _common import RESULTS_DIR, machine_info, print_table, write_json  # noqa: E402
from legged_density_planner.stack.bringup import RunOptions, parse_parameter, run_scenario  # noqa: E402

LOCKSTEP = (("lockstep, default (loop composed)", dict()),
            ("lockstep, --processes", dict(processes=True)),
            ("lockstep, --separate-wbc (messages every tick)", dict(separate_wbc=True)))
REALTIME = (("realtime, default", dict()),
            ("realtime, --processes", dict(processes=True)))
LAYOUTS = {"one-process": REALTIME[0], "processes": REALTIME[1]}
SEPARATE_REALTIME = ("realtime, --separate-wbc --processes", dict(processes=True, separate_wbc=True))


def _run(tmp: str, label: str, scenario: str, extra: dict | None = None, **kwargs) -> dict:
    out = Path(tmp) / label.replace(" ", "_").replace(",", "").replace("-", "")
    summary = run_scenario(RunOptions(scenario=scenario, out=out, quiet=True, extra_parameters=extra or {},
                                      **kwargs))
    summary.pop("plots", None)
    summary.pop("bag", None)
    return summary


def _total(values: dict) -> float:
    return round(sum(v for v in values.values() if v is not None), 3)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0, help="sim seconds per lockstep case")
    parser.add_argument("--realtime-runs", type=int, default=10, help="realtime runs to the goal per layout")
    parser.add_argument("--scenario", default="paper_two_obstacles")
    parser.add_argument("--realtime-only", action="store_true",
                        help="only the realtime runs (the layouts compared), no lockstep cases; "
                             "writes stack_realtime.json")
    parser.add_argument("--layouts", nargs="+", choices=sorted(LAYOUTS), default=sorted(LAYOUTS),
                        help="the realtime layouts to run (default: both)")
    parser.add_argument("--param", action="append", default=[], metavar="NODE.NAME=VALUE",
                        help="a node's parameter for every run, as legged-nav run --param (repeatable)")
    parser.add_argument("--name", default=None, help="the results file's name (default: stack or stack_realtime)")
    args = parser.parse_args(argv)
    extra = {}
    for text in args.param:
        node, name, value = parse_parameter(text)
        extra.setdefault(node, {})[name] = value
    info = machine_info(openblas_num_threads=os.environ.get("OPENBLAS_NUM_THREADS"))
    os.environ.setdefault("ROS_DOMAIN_ID", str(20 + os.getpid() % 70))
    lockstep, realtime = {}, {}
    with tempfile.TemporaryDirectory() as tmp:
        for label, kwargs in (() if args.realtime_only else LOCKSTEP):
            lockstep[label] = _run(tmp, label, args.scenario, extra, max_sim_time=args.seconds, **kwargs)
            print(f"{label}: {lockstep[label]['wall_time_s'] / lockstep[label]['sim_time_s']:.2f} wall s per sim s",
                  flush=True)
        for label, kwargs in (LAYOUTS[name] for name in sorted(args.layouts)):
            realtime[label] = []
            for k in range(args.realtime_runs):
                s = _run(tmp, f"{label} {k}", args.scenario, extra, mode="realtime", **kwargs)
                realtime[label].append(s)
                print(f"{label} #{k + 1}: reached {s['reached_goal']}, RTF {s['realtime_factor']}, "
                      f"damping {s['command_timeouts']}", flush=True)
        if not args.realtime_only:
            label, kwargs = SEPARATE_REALTIME
            realtime[label] = [_run(tmp, label, args.scenario, extra, mode="realtime", **kwargs)]

    rows = []
    for label, s in lockstep.items():
        cpu, compute = _total(s["cpu_s_per_sim_s"]), _total(s["compute_s_per_sim_s"])
        rows.append([label, s["sim_time_s"], s["wall_time_s"] / max(s["sim_time_s"], 1e-9), cpu,
                     compute or "-", s["cpu_over_compute"] or "-", s["tracking_rms_m"]])
    print_table(["lockstep case", "sim s", "wall s / sim s", "CPU s / sim s", "compute s / sim s",
                 "cpu / compute", "tracking m"], rows, title=f"stack on {args.scenario}, {info['nproc']} cores")
    rows = []
    for label, runs in realtime.items():
        reached = sum(r["reached_goal"] for r in runs)
        rtf = [r["realtime_factor"] or 0.0 for r in runs]
        cpu = [_total(r["cpu_s_per_sim_s"]) for r in runs]
        nmpc = [r.get("nmpc") or {} for r in runs]
        rows.append([label, f"{reached}/{len(runs)}", min(rtf), float(np.median(rtf)), max(rtf),
                     sum(r["command_timeouts"] for r in runs), sum(r["dropped_ticks"] for r in runs),
                     sum(r.get("dropped_ticks_after_1s", 0) for r in runs),
                     sum(r.get("dropped_ticks_after_1s", 0) == 0 for r in runs),
                     max(cpu), max(r["timings"]["mpc_ms"]["p95"] or 0 for r in runs),
                     max(r["timings"]["mpc_ms"].get("p99") or 0 for r in runs),
                     f"{sum(n.get('budget_exhausted', 0) for n in nmpc)}/{sum(n.get('updates', 0) for n in nmpc)}"])
    print_table(["realtime case (500 Hz, normal priority)", "reached", "RTF min", "RTF median", "RTF max",
                 "damping events", "dropped ticks", "dropped after 1 s", "runs without drops after 1 s",
                 "CPU s / sim s max", "MPC p95 ms max", "MPC p99 ms max",
                 "budget cut / updates"], rows)
    rows = [[f"{label}: {proc}", c] for label, s in lockstep.items() for proc, c in s["cpu_s_per_sim_s"].items()]
    rows += [[f"{label}: {stage} (compute)", c] for label, s in lockstep.items()
             for stage, c in s["compute_s_per_sim_s"].items()]
    print_table(["CPU seconds per sim second (where the time goes)", "CPU s"], rows)
    out = {"benchmark": "stack", **info, "scenario": args.scenario, "sim_seconds": args.seconds,
           "realtime_runs": args.realtime_runs, "parameters": extra,
           "lockstep": {label: {k: s[k] for k in ("wall_time_s", "sim_time_s", "cpu_s_per_sim_s",
                                                  "compute_s_per_sim_s", "cpu_over_compute", "peak_rss_mb",
                                                  "timings", "tracking_rms_m", "fell")}
                        for label, s in lockstep.items()},
           "wall_per_sim_s": {label: s["wall_time_s"] / s["sim_time_s"] for label, s in lockstep.items()},
           "realtime": {label: [{k: r[k] for k in ("reached_goal", "final_distance_m", "realtime_factor",
                                                   "command_timeouts", "dropped_ticks", "dropped_ticks_after_1s", "max_catch_up_ticks",
                                                   "held_ticks", "sim_time_s", "wall_time_s", "cpu_s_per_sim_s",
                                                   "timings", "fell", "stop_reason", "tracking_rms_m", "nmpc")}
                                for r in runs] for label, runs in realtime.items()}}
    name = f"{args.name}.json" if args.name else "stack_realtime.json" if args.realtime_only else "stack.json"
    print(f"wrote {write_json(RESULTS_DIR / name, out)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
