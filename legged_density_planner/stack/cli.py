"""legged-nav: the stack's command line.

  legged-nav run SCENARIO --out DIR [--mode lockstep|realtime] [--processes|--one-process] [--separate-wbc] [--video]
                 [--namespace NS] [--domain-id N] [--fault TYPE:key=value,... ...]
      the whole stack walks the Go1 to the scenario's goal; DIR gets summary.json,
      a rosbag2 of every topic (DIR/bag) and the plots; --fault adds to the scenario's faults
  legged-nav stand --out DIR [--seconds S] [--scenario NAME] [--video] [--namespace NS]
      the Go1 standing in MuJoCo (bridge + stand controller, lockstep, one process)
  legged-nav replay BAG [--rate R] [--loop] [--topics T ...] [--exclude T ...] [--start-offset S]
                       [--paused] [--remap FROM:=TO ...] [--clock HZ]
      play a rosbag2 back into the ROS graph (ros2 bag play's job), paced by its stamps
  legged-nav report BAG --out DIR [--scenario NAME] [--video]
      summary.json (the metrics a bag determines) and the three plots, from the bag alone;
      --video: run.mp4, run.gif and run.png of the bag (as legged-nav run --video draws them)
  legged-nav figure single-integrator --out DIR
      the paper's single-integrator study (Section V) as PNG
  legged-nav sweep --worlds N --seed S --out DIR [--jobs J | --scheduler tcp://HOST:8786] [--timeout S]
                   [--discs LO HI] [--goal-distance LO HI] [--radius LO HI] [--ring LO HI] ...
      the whole stack on N random worlds (a process each); DIR gets results.csv, results.json,
      report.md, worlds.png and worlds/world_NNN/; an interrupted sweep resumes from results.csv
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from legged_density_planner.common import faults as fault_specs
from legged_density_planner.common.scenario import ScenarioError
from legged_density_planner.planning import figures
from legged_density_planner.stack import bag, foxglove_live, playback, report, sweep as sweeps, video
from legged_density_planner.stack.bringup import RunOptions, parse_parameter, run_scenario, run_stand
from legged_density_planner.stack.player import run_player
from legged_density_planner.stack.worlds import GeneratorError, GeneratorParams


def _stand(args) -> int:
    try:
        options = RunOptions(scenario=args.scenario or "", out=Path(args.out), video=args.video, quiet=False,
                             visible=args.visible, namespace=args.namespace)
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


def run_processes(args) -> bool:
    """Whether ``legged-nav run`` starts node processes: as asked (--processes, --one-process),
    else in realtime, where the control loop and the NMPC each hold a GIL of their own
    (benchmarks/results/stack_realtime.json: realtime factor 0.58 median against 0.33 with the
    NMPC in a worker thread of one process; README "Realtime"), unless an option of one process
    was given (--mpc, --visible); lockstep runs stay in one process (repeatable, cheapest)."""
    if args.processes is not None:
        return args.processes
    return args.mode == "realtime" and args.mpc is None and not args.visible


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
        faults = [fault_specs.parse_cli_fault(text) for text in args.fault or []]
        extra = {}
        for text in args.param or []:
            node, name, value = parse_parameter(text)
            extra.setdefault(node, {})[name] = value
        options = RunOptions(scenario=args.scenario, out=Path(args.out), mode=args.mode, processes=run_processes(args),
                             separate_wbc=args.separate_wbc, video=args.video, max_sim_time=args.max_sim_time,
                             wbc_mode=args.wbc, goal_changes=goal_changes, record=not args.no_bag,
                             plots=not args.no_plots, fifo=args.fifo, mpc=args.mpc, visible=args.visible, domain_id=args.domain_id, state=args.state,
                             namespace=args.namespace, faults=faults, foxglove=args.foxglove,
                             perception=args.perception, max_speed=args.max_speed, extra_parameters=extra)
        summary = run_scenario(options)
    except (ScenarioError, ValueError) as exc:
        print(f"legged-nav run: {exc}", file=sys.stderr)
        return 2
    outputs = ["summary.json"] + (["bag/"] if summary["bag"] else []) + [Path(p).name for p in summary["plots"]]
    outputs += [Path(p).name for p in (summary.get("video") or {}).get("files", [])]
    print(f"\n  outputs in {options.out.resolve()}: " + ", ".join(outputs))
    return 0 if summary["reached_goal"] else 1


def _replay(args) -> int:
    try:
        options = playback.PlaybackOptions(
            rate=args.rate, loop=args.loop, topics=tuple(args.topics or ()), exclude=tuple(args.exclude or ()),
            start_offset=args.start_offset, paused=args.paused,
            remap=tuple(playback.parse_remap(r) for r in args.remap or ()), clock_rate=args.clock,
            progress_period=0.0 if args.quiet else 1.0)
    except ValueError as exc:
        print(f"legged-nav replay: {exc}", file=sys.stderr)
        return 2
    try:
        return run_player(args.bag, options)
    except KeyboardInterrupt:      # a second Ctrl-C, after rclpy's handler is gone: still a clean exit
        return 0


def _report(args) -> int:
    try:
        summary = report.write_report(args.bag, args.out, scenario=args.scenario,
                                      goal_tolerance=args.goal_tolerance, plots=not args.no_plots)
    except (bag.BagError, report.ReportError, ScenarioError) as exc:
        print(f"legged-nav report: {exc}", file=sys.stderr)
        return 2
    print(f"  {summary['scenario']} (world from {summary['world_from']})")
    for key in ("reached_goal", "final_distance_m", "min_clearance_m", "obstacle_contacts", "fell", "sim_time_s",
                "tracking_rms_m"):
        print(f"  {key:<22} {summary[key]}")
    if summary["skipped_messages"]:
        print(f"  {report.skipped_line(summary['skipped_messages'])}")
    files = [Path(p).name for p in summary["plots"]]
    if args.video:
        try:
            made = video.write_video(args.bag, args.out, scenario=args.scenario, goal_tolerance=args.goal_tolerance,
                                     log=lambda text: print(f"  {text}"))
        except (bag.BagError, video.VideoError, ScenarioError) as exc:
            print(f"legged-nav report: {exc}", file=sys.stderr)
            return 2
        files += [Path(p).name for p in made.files]
    out = Path(args.out).resolve()
    print(f"\n  outputs in {out}: " + ", ".join(["summary.json"] + files))
    return 0


def _figure(args) -> int:
    if args.which != "single-integrator":
        print(f"unknown figure {args.which!r}", file=sys.stderr)
        return 2
    for path in figures.single_integrator_figure(Path(args.out)):
        print(path)
    return 0


GENERATOR_OPTIONS = ("discs", "radius", "ring", "goal_distance", "goal_direction_deg", "yaw_offset_deg", "lateral",
                     "sim_time_base", "sim_time_per_metre", "max_tries")


def _sweep(args) -> int:
    given = {k: getattr(args, k) for k in GENERATOR_OPTIONS if getattr(args, k) is not None}
    try:
        options = sweeps.SweepOptions(worlds=args.worlds, seed=args.seed, out=Path(args.out), jobs=args.jobs,
                                      scheduler=args.scheduler, timeout=args.timeout, state=args.state,
                                      perception=args.perception, max_speed=args.max_speed,
                                      generator=GeneratorParams(**{k: tuple(v) if isinstance(v, list) else v
                                                                   for k, v in given.items()}),
                                      keep_bags=not args.no_bags, plots=not args.no_plots,
                                      retry_failed=args.retry_failed, quiet=args.quiet)
        result = sweeps.sweep(options)
    except (sweeps.SweepError, GeneratorError) as exc:
        print(f"legged-nav sweep: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("legged-nav sweep: interrupted; the same command resumes from results.csv", file=sys.stderr)
        return 130
    a = result["aggregate"]
    print(f"\n  {a['succeeded']}/{a['worlds']} worlds reached the goal; completed {a['completed']}, failed "
          f"{a['failed']}, timed out {a['timeout']}; falls {a['falls']}, worlds with contacts "
          f"{a['worlds_with_contacts']}")
    print(f"  outputs in {options.out.resolve()}: results.csv, results.json, report.md, worlds.png, worlds/")
    if result["interrupted"]:
        return 130
    return 0 if a["succeeded"] == a["worlds"] else 1


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="legged-nav", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="the whole stack on a scenario, with bag, plots and summary")
    run.add_argument("scenario", help="shipped scenario name (config/scenarios) or YAML path")
    run.add_argument("--out", required=True, help="output folder")
    run.add_argument("--mode", choices=["lockstep", "realtime"], default="lockstep")
    run.add_argument("--processes", dest="processes", action="store_true", default=None,
                     help="the control loop (bridge + WBC) as one process, the NMPC, planners and recorder each in "
                          "their own, over DDS (the default with --mode realtime)")
    run.add_argument("--one-process", dest="processes", action="store_false",
                     help="every node in this process (the default in lockstep; with --mode realtime the NMPC in a "
                          "worker thread beside the loop's)")
    run.add_argument("--separate-wbc", action="store_true",
                     help="every stage a node of its own over DDS, the WBC included (with --processes: one "
                          "process per node)")
    run.add_argument("--mpc", choices=["inline", "thread"], default=None,
                     help="the NMPC of a control loop in this process: in the loop's thread (lockstep default) "
                          "or a worker thread (realtime default)")
    run.add_argument("--state", choices=["estimated", "ground_truth"], default="estimated",
                     help="what the controllers and planners use: the state estimator's /odom from the IMU, "
                          "encoders and foot forces (default), or the simulator's ground truth")
    run.add_argument("--perception", choices=["map", "lidar"], default=None,
                     help="how the robot learns the obstacles: map (given, the paper's setting; the default unless "
                          "the scenario says perception: lidar) or lidar (found by the trunk lidar and the obstacle "
                          "mapper while it walks)")
    run.add_argument("--video", action="store_true",
                     help="after the run, render run.mp4, run.gif (a preview) and run.png of the walk from its bag")
    run.add_argument("--fifo", action="store_true",
                     help="realtime with --processes: the control loop and the NMPC at SCHED_FIFO where permitted "
                          "(default: normal priority)")
    run.add_argument("--max-sim-time", type=float, default=None, help="override the scenario's limit")
    run.add_argument("--max-speed", type=float, default=None, metavar="V",
                     help="the walk's speed limit along the path, m/s (the body planner's max_speed; at most "
                          "the trot's 1.0); overrides the scenario's max_speed")
    run.add_argument("--param", action="append", metavar="NODE.NAME=VALUE",
                     help="a node's parameter for this run, e.g. nmpc.update_period=0.01 (repeatable; NODE: "
                          "planner, body_planner, nmpc, wbc, bridge, estimator, mapper; checked against its range)")
    run.add_argument("--wbc", choices=["qp", "baseline"], default="qp", help="leg controller")
    run.add_argument("--no-bag", action="store_true", help="record no rosbag2 (and draw no plots)")
    run.add_argument("--no-plots", action="store_true", help="record the rosbag2 but draw no plots from it")
    run.add_argument("--foxglove", nargs="?", const=foxglove_live.DEFAULT_ADDRESS, default=None,
                     metavar="HOST:PORT",
                     help="serve the run live to Foxglove (WebSocket, the Foxglove SDK) at HOST:PORT "
                          f"(default {foxglove_live.DEFAULT_ADDRESS}); open it in the app with "
                          "config/foxglove_layout.json")
    run.add_argument("--visible", action="store_true",
                     help="one process: keep the environment's ROS discovery (for RViz) instead of none beyond "
                          "the process")
    run.add_argument("--domain-id", type=int, default=None, metavar="N",
                     help="--processes: this ROS domain id instead of one leased for the run alone")
    run.add_argument("--namespace", default="/", metavar="NS",
                     help="every node of the run under this ROS namespace (its topics /NS/odom, ..., its clock "
                          "/NS/clock), as for several robots on one domain (default: none)")
    run.add_argument("--new-goal", action="append", metavar="T,X,Y",
                     help="send a new /goal_pose (x, y) at sim time t (repeatable)")
    run.add_argument("--fault", action="append", metavar="TYPE:K=V,...",
                     help="inject a fault (repeatable; README 'Faults'), e.g. shove:t=4,duration=0.1,force=0/60/0, "
                          "kill:node=nmpc,t=5, restart:node=nmpc,t=7, freeze:node=planner,t=3,duration=0.2, "
                          "drop:topic=/odom,fraction=0.05, delay:topic=/odom,ms=50, noise:sensor=imu,"
                          "gyro_noise_density=0.01")
    run.set_defaults(func=_run)
    stand = sub.add_parser("stand", help="the Go1 standing in MuJoCo, with its outputs")
    stand.add_argument("--out", required=True, help="output folder")
    stand.add_argument("--seconds", type=float, default=5.0, help="sim seconds to run")
    stand.add_argument("--scenario", default="", help="scenario name or path (obstacles)")
    stand.add_argument("--video", action="store_true", help="write stand.mp4, stand.gif and stand.png")
    stand.add_argument("--visible", action="store_true", help="keep the environment's ROS discovery (for RViz)")
    stand.add_argument("--namespace", default="/", metavar="NS", help="the nodes under this ROS namespace")
    stand.set_defaults(func=_stand)
    replay = sub.add_parser("replay", help="play a rosbag2 back into the ROS graph, paced by its time stamps")
    replay.add_argument("bag", help="the bag folder (metadata.yaml and its .mcap or .db3)")
    replay.add_argument("--rate", type=float, default=1.0, help="bag seconds per wall second (default 1)")
    replay.add_argument("--loop", action="store_true", help="start again at the end")
    replay.add_argument("--topics", nargs="+", metavar="T", help="play only these topics")
    replay.add_argument("--exclude", nargs="+", metavar="T", help="do not play these topics")
    replay.add_argument("--start-offset", type=float, default=0.0, metavar="S", help="skip S s of the bag's start")
    replay.add_argument("--paused", action="store_true",
                        help="start paused (services ~/resume, ~/play_next of the bag_player node)")
    replay.add_argument("--remap", action="append", metavar="FROM:=TO", help="play topic FROM on TO (repeatable)")
    replay.add_argument("--clock", type=float, default=None, metavar="HZ",
                        help="generate /clock at HZ instead of the bag's /clock (default: the bag's, else 100 Hz)")
    replay.add_argument("--quiet", action="store_true", help="no progress lines")
    replay.set_defaults(func=_replay)
    rep = sub.add_parser("report", help="summary.json and the plots of a run from its bag alone")
    rep.add_argument("bag", help="the bag folder")
    rep.add_argument("--out", required=True, help="output folder")
    rep.add_argument("--scenario", default=None,
                     help="the world (name or YAML); default: the bag's custom data, else its /planner/markers")
    rep.add_argument("--goal-tolerance", type=float, default=report.DEFAULT_GOAL_TOLERANCE,
                     help="reached_goal: final distance at most this (m)")
    rep.add_argument("--no-plots", action="store_true", help="the metrics (summary.json) only")
    rep.add_argument("--video", action="store_true", help="also run.mp4, run.gif and run.png rendered from the bag")
    rep.set_defaults(func=_report)
    fig = sub.add_parser("figure", help="draw one of the paper's figures")
    fig.add_argument("which", choices=["single-integrator"])
    fig.add_argument("--out", required=True, help="output folder")
    fig.set_defaults(func=_figure)
    sw = sub.add_parser("sweep", help="the whole stack on N random worlds, with results, report and grid",
                        description="Random worlds (the generator of legged_density_planner.stack.worlds; its "
                                    "defaults in brackets), each run by the whole stack in a process of its own.")
    sw.add_argument("--worlds", type=int, required=True, metavar="N", help="number of worlds")
    sw.add_argument("--seed", type=int, required=True, metavar="S", help="world i of seed S is always the same")
    sw.add_argument("--out", required=True, help="output folder (a sweep resumes into its own folder)")
    sw.add_argument("--jobs", type=int, default=1, metavar="J", help="worlds run at once on this machine (1)")
    sw.add_argument("--scheduler", default=None, metavar="ADDRESS",
                    help="run the worlds on a Dask cluster, e.g. tcp://HOST:8786 (the optional extra 'sweep')")
    sw.add_argument("--timeout", type=float, default=None, metavar="S",
                    help=f"wall-clock seconds per world before it is killed and a timeout row "
                         f"({sweeps.TIMEOUT_BASE_S:g} + {sweeps.TIMEOUT_PER_SIM_S:g} x its max_sim_time)")
    sw.add_argument("--state", choices=sweeps.STATES, default="estimated",
                    help="what the controllers use (as legged-nav run --state)")
    sw.add_argument("--perception", choices=["map", "lidar"], default="map",
                    help="how the robots learn the obstacles (as legged-nav run --perception): each world's "
                         "scenario says so")
    sw.add_argument("--max-speed", type=float, default=None, metavar="V",
                    help="every world walked at this speed limit, m/s (as legged-nav run --max-speed)")
    sw.add_argument("--no-bags", action="store_true", help="delete each world's bag once its paths and plots are made")
    sw.add_argument("--no-plots", action="store_true", help="draw no plots of each world (the grid is drawn)")
    sw.add_argument("--retry-failed", action="store_true", help="on resume, run failed and timed-out worlds again")
    sw.add_argument("--quiet", action="store_true", help="no progress line")
    d = GeneratorParams()
    for name, kind, help_ in (
            ("discs", int, "number of discs, uniform integer"), ("radius", float, "physical disc radius, m"),
            ("ring", float, "sensing radius minus radius, m"), ("goal_distance", float, "m from the start"),
            ("goal_direction_deg", float, "direction of the goal, deg"),
            ("yaw_offset_deg", float, "start yaw minus the goal direction, deg")):
        sw.add_argument(f"--{name.replace('_', '-')}", type=kind, nargs=2, metavar=("LO", "HI"), default=None,
                        help=f"{help_} [{' '.join(f'{v:g}' for v in getattr(d, name))}]")
    for name, kind, metavar, help_ in (
            ("lateral", float, "M", "largest offset of disc centres across the start-goal line, m"),
            ("sim_time_base", float, "S", "max_sim_time = base + per-metre x goal distance: base, s"),
            ("sim_time_per_metre", float, "S", "max_sim_time per m of goal distance, s"),
            ("max_tries", int, "N", "rejected draws of one world before the parameters are refused")):
        sw.add_argument(f"--{name.replace('_', '-')}", type=kind, default=None, metavar=metavar,
                        help=f"{help_} [{getattr(d, name):g}]")
    sw.set_defaults(func=_sweep)
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
