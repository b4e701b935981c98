"""legged-nav: the stack's command line.

  legged-nav run SCENARIO --out DIR [--mode lockstep|realtime] [--processes] [--separate-wbc] [--video]
      the whole stack walks the Go1 to the scenario's goal; DIR gets summary.json,
      a rosbag2 of every topic (DIR/bag) and the plots
  legged-nav stand --out DIR [--seconds S] [--scenario NAME] [--video]
      the Go1 standing in MuJoCo (bridge + stand controller, lockstep, one process)
  legged-nav figure single-integrator --out DIR
      the paper's single-integrator study (Section V) as PNG
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from legged_density_planner.stack.bringup import RunOptions, run_scenario, run_stand
from legged_density_planner.common.scenario import ScenarioError
from legged_density_planner.planning import figures


def _stand(args) -> int:
    options = RunOptions(scenario=args.scenario or "", out=Path(args.out), video=args.video, quiet=False)
    try:
        summary = run_stand(options, args.seconds)
    except (ScenarioError, ValueError) as exc:
        print(f"legged-nav stand: {exc}", file=sys.stderr)
        return 2
    print("\n  result                 value")
    for key in ("sim_time_s", "wall_time_s", "realtime_factor", "max_height_error_m", "fell"):
        print(f"  {key:<22} {summary[key]}")
    files = [Path(f).name for f in summary["outputs"]]
    print(f"\n  outputs in {options.out.resolve()}: summary.json" + "".join(f", {f}" for f in files))
    return 1 if summary["fell"] else 0


def _run(args) -> int:
    goal_changes = []
    for text in args.new_goal or []:
        try:
            t, x, y = (float(v) for v in text.split(","))
        except ValueError:
            print(f"--new-goal needs T,X,Y (sim time and goal), got {text!r}", file=sys.stderr)
            return 2
        goal_changes.append((t, (x, y)))
    try:
        options = RunOptions(scenario=args.scenario, out=Path(args.out), mode=args.mode, processes=args.processes,
                             separate_wbc=args.separate_wbc, video=args.video, max_sim_time=args.max_sim_time,
                             wbc_mode=args.wbc, goal_changes=goal_changes, record=not args.no_bag, fifo=args.fifo,
                             mpc=args.mpc)
        summary = run_scenario(options)
    except (ScenarioError, ValueError) as exc:
        print(f"legged-nav run: {exc}", file=sys.stderr)
        return 2
    outputs = ["summary.json"] + (["bag/"] if summary["bag"] else []) + [Path(p).name for p in summary["plots"]]
    outputs += ["run.gif", "run.png"] if args.video else []
    print(f"\n  outputs in {options.out.resolve()}: " + ", ".join(outputs))
    return 0 if summary["reached_goal"] else 1


def _figure(args) -> int:
    if args.which != "single-integrator":
        print(f"unknown figure {args.which!r}", file=sys.stderr)
        return 2
    for path in figures.single_integrator_figure(Path(args.out)):
        print(path)
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="legged-nav", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="the whole stack on a scenario, with bag, plots and summary")
    run.add_argument("scenario", help="shipped scenario name (config/scenarios) or YAML path")
    run.add_argument("--out", required=True, help="output folder")
    run.add_argument("--mode", choices=["lockstep", "realtime"], default="lockstep")
    run.add_argument("--processes", action="store_true",
                     help="the control loop (bridge + WBC) as one process, the NMPC, planners and recorder each in "
                          "their own, over DDS")
    run.add_argument("--separate-wbc", action="store_true",
                     help="every stage a node of its own over DDS, the WBC included (with --processes: one "
                          "process per node)")
    run.add_argument("--mpc", choices=["inline", "thread"], default=None,
                     help="the NMPC of a control loop in this process: in the loop's thread (lockstep default) "
                          "or a worker thread (realtime default)")
    run.add_argument("--video", action="store_true", help="write run.gif and run.png of the walk")
    run.add_argument("--fifo", action="store_true",
                     help="realtime with --processes: the control loop and the NMPC at SCHED_FIFO where permitted "
                          "(default: normal priority)")
    run.add_argument("--max-sim-time", type=float, default=None, help="override the scenario's limit")
    run.add_argument("--wbc", choices=["qp", "baseline"], default="qp", help="leg controller")
    run.add_argument("--no-bag", action="store_true", help="record no rosbag2 (and draw no plots)")
    run.add_argument("--new-goal", action="append", metavar="T,X,Y",
                     help="send a new /goal_pose (x, y) at sim time t (repeatable)")
    run.set_defaults(func=_run)
    stand = sub.add_parser("stand", help="the Go1 standing in MuJoCo, with its outputs")
    stand.add_argument("--out", required=True, help="output folder")
    stand.add_argument("--seconds", type=float, default=5.0, help="sim seconds to run")
    stand.add_argument("--scenario", default="", help="scenario name or path (obstacles)")
    stand.add_argument("--video", action="store_true", help="write stand.gif and stand.png")
    stand.set_defaults(func=_stand)
    fig = sub.add_parser("figure", help="draw one of the paper's figures")
    fig.add_argument("which", choices=["single-integrator"])
    fig.add_argument("--out", required=True, help="output folder")
    fig.set_defaults(func=_figure)
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
