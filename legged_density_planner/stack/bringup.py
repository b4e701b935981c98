"""Bringup of the whole stack for one scenario, in one process or one process per node.

``run_scenario(options)`` starts the five nodes (density planner, body planner,
centroidal NMPC, whole-body controller, MuJoCo bridge), records every topic to a
rosbag2, sends the goal, runs until the goal is reached, the robot falls or
``max_sim_time`` passes, and writes ``summary.json`` and the plots in the output
folder. Plain Python, since this environment has no launch.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from legged_density_planner.common import scenario as scenarios
from legged_density_planner.stack.bag import NODE_NAME
from legged_density_planner.ros import codec as ros_codec, topics
from legged_density_planner.ros.qos import LATEST, RELIABLE
from legged_density_planner.ros import codec as ros_codec
from legged_density_planner.stack.bag import BagRecorder
from legged_density_planner.stack import plots
from body_planner.body_planner_node import BodyPlannerNode
from centroidal_nmpc.nmpc_node import CentroidalNmpcNode
from legged_density_planner.planning.planner_node import DensityPlannerNode
from mujoco_bridge.bridge_node import MujocoBridgeNode
from wbc_qp.wbc_node import WbcNode
from legged_density_planner.ros.spin import RT_PRIORITY_ENV

NODES = ("planner", "body_planner", "nmpc", "wbc", "bridge")
MODULES = {"planner": "legged_density_planner.planning.planner_node", "body_planner": "body_planner.body_planner_node",
           "nmpc": "centroidal_nmpc.nmpc_node", "wbc": "wbc_qp.wbc_node", "bridge": "mujoco_bridge.bridge_node",
           "recorder": "legged_density_planner.stack.recorder_node"}
# Scheduling of the node processes on a machine with fewer cores than nodes: the loop that
# must keep up with the physics (bridge, WBC) and the MPC get the CPU first; the planners
# (10 and 20 Hz, a plan a few ms) and the bag recorder (its queues are 1000 deep) take
# what is left. Only ever raised (nice > 0), so no privileges are needed.
NICENESS = {"planner": 10, "body_planner": 10, "recorder": 10}
# Realtime runs (RunOptions.fifo, off with --no-fifo): the control loop runs SCHED_FIFO at
# these priorities where the system permits it (root, CAP_SYS_NICE or an RLIMIT_RTPRIO that
# high), like a driver and its controllers on a robot. Each node switches once it is built
# (LEGGED_NAV_RT_PRIORITY, spin.enter_realtime); without the permission it runs at normal
# priority (summary.json "scheduling" says which).
REALTIME_PRIORITY = {"bridge": 30, "wbc": 30, "nmpc": 20}
# One BLAS thread per node process: the stack's matrices are small, and idle OpenBLAS
# threads spin on a core the other nodes need.
NODE_ENV = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
RECORDER_START_TIMEOUT = 30.0   # s of wall time
REALTIME_CONTROL_RATE = 250.0   # Hz of the bridge <-> WBC loop in realtime mode (lockstep: bridge.yaml)
PROFILER = "legged_density_planner.stack.profile"   # python -m PROFILER OUT.prof MODULE ...
CPU_WARMUP_S = 0.5      # s of sim time before the CPU accounting starts
STATUS_TOPICS = {"planner": "/planner/status", "nmpc": "/mpc/status", "wbc": "/wbc/status"}


@dataclass
class RunOptions:
    scenario: str
    out: Path
    mode: str = "lockstep"              # lockstep | realtime
    processes: bool = False             # one OS process per node, over DDS
    video: bool = False
    goal_tolerance: float = 0.25        # m: reached_goal
    settle_time: float = 1.0            # s of sim time within tolerance and slow before stopping
    max_sim_time: float | None = None   # default: the scenario's
    wbc_mode: str = "qp"
    goal_changes: list = field(default_factory=list)   # [(sim time, (x, y))]: new /goal_pose
    quiet: bool = False
    record: bool = True                 # the rosbag2 of every topic (and the plots made from it)
    fifo: bool = True                   # realtime + processes: the control loop at SCHED_FIFO
    extra_parameters: dict = field(default_factory=dict)  # {node: {name: value}}

    def __post_init__(self):
        if self.mode not in ("lockstep", "realtime"):
            raise ValueError(f"mode must be 'lockstep' or 'realtime', got {self.mode!r}")
        if self.wbc_mode not in ("qp", "baseline"):
            raise ValueError(f"wbc_mode must be 'qp' or 'baseline', got {self.wbc_mode!r}")
        self.out = Path(self.out)


def node_parameters(options: RunOptions, world, scenario_path: str) -> dict:
    """The parameters each node runs with (beyond its config defaults)."""
    lockstep = options.mode == "lockstep"
    p = {
        "planner": {"scenario_file": scenario_path, "use_scenario_goal": False,
                    "robot_radius": world.robot_radius},
        "body_planner": {},
        "nmpc": {},
        "wbc": {"mode": options.wbc_mode, "wait_for_mpc": lockstep},
        "bridge": {"scenario": scenario_path, "mode": options.mode},
    }
    if options.processes and options.record:   # the clock waits until the recorder process hears the state

        p["bridge"]["start_after_nodes"] = [NODE_NAME]
    if not lockstep:   # on 2 cores the whole stack keeps up with the wall clock at 250 Hz, not 500
        p["bridge"]["control_rate"] = REALTIME_CONTROL_RATE
    if options.video:
        p["bridge"]["record_dir"] = str(options.out)
    for node, extra in options.extra_parameters.items():
        p[node].update(extra)
    return p


class Supervisor:
    """A node of the bringup: sends goals, follows the run, measures what the summary says."""

    def __init__(self, context, world, options: RunOptions):
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PoseStamped
        from nav_msgs.msg import Odometry, Path as PathMsg
        from rclpy.node import Node
        from rclpy.parameter import Parameter
        from trajectory_msgs.msg import MultiDOFJointTrajectory


        self.node = Node("supervisor", context=context,
                         parameter_overrides=[Parameter("use_sim_time", value=True)])
        self.world, self.options = world, options
        self.goal = tuple(world.goal)
        self.pending_goals = sorted(options.goal_changes)
        self.pub_goal = self.node.create_publisher(PoseStamped, topics.GOAL_POSE, RELIABLE)
        self.latest_odom = ros_codec.LatestMessage(self.node, Odometry, topics.ODOM, RELIABLE)   # in tick()
        self.node.create_subscription(MultiDOFJointTrajectory, topics.BODY_REFERENCE, self._on_reference,
                                      LATEST)
        self.latest_plan = ros_codec.LatestMessage(self.node, PathMsg, topics.PLAN, RELIABLE)  # read in tick()
        self.status = {}
        for topic in (topics.BRIDGE_STATUS,) + tuple(STATUS_TOPICS.values()):
            self.node.create_subscription(DiagnosticArray, topic, self._status_callback(topic), RELIABLE)
        self._pose_stamped = PoseStamped
        self.t = 0.0
        self.pos = None
        self.speed = 0.0
        self.plans = 0
        self.min_clearance = math.inf
        self.tracking_sq, self.tracking_n = 0.0, 0
        self.reference = None
        self.settled_since = None
        self.fallen = False
        self.last_goal_sent = -math.inf
        self.first_tick = None

    def realtime_factor(self) -> float | None:
        """Sim seconds per wall second since the bridge's clock started (start-up left out)."""
        if self.first_tick is None:
            return None
        wall = time.monotonic() - self.first_tick[0]
        return round((self.t - self.first_tick[1]) / wall, 3) if wall > 0 else None

    def destroy(self) -> None:
        self.latest_odom.destroy()
        self.latest_plan.destroy()
        self.node.destroy_node()

    def _status_callback(self, topic):

        def callback(msg):
            self.status[topic] = (ros_codec.status_values(msg), msg.status[0].message)
        return callback

    def send_goal(self, goal) -> None:

        msg = self._pose_stamped(header=ros_codec.header(self.t))
        msg.pose.position.x, msg.pose.position.y = (float(v) for v in goal)
        msg.pose.orientation.w = 1.0
        self.pub_goal.publish(msg)

    def _on_plan(self, msg) -> None:
        if msg.poses:
            end = msg.poses[-1].pose.position
            if math.hypot(end.x - self.goal[0], end.y - self.goal[1]) < 0.5:
                self.plans += 1

    def _on_reference(self, msg) -> None:

        try:
            self.reference = ros_codec.base_reference(msg)
        except ValueError:
            pass

    def _on_odom(self, msg) -> None:

        pos, _quat, v_body, _w = ros_codec.odometry_arrays(msg)
        self.t = ros_codec.from_time(msg.header.stamp)
        if self.first_tick is None and self.t > 0.0:    # the clock has started: (wall, sim) then
            self.first_tick = (time.monotonic(), self.t)
        self.pos = pos
        self.speed = float(np.linalg.norm(v_body[:2]))
        self.fallen = self.fallen or bool(pos[2] < 0.12)
        for o in self.world.obstacles:
            clearance = math.hypot(pos[0] - o.center[0], pos[1] - o.center[1]) - o.physical_radius
            self.min_clearance = min(self.min_clearance, clearance)
        if self.reference is not None and self.plans:
            ref_pos, _, _, _ = self.reference.sample(self.t)
            self.tracking_sq += float(np.sum((pos[:2] - ref_pos[:2]) ** 2))
            self.tracking_n += 1
        within = self.distance() <= self.options.goal_tolerance and self.speed < 0.1
        self.settled_since = (self.settled_since if self.settled_since is not None else self.t) if within else None

    def distance(self) -> float:
        if self.pos is None:
            return math.inf
        return math.hypot(self.pos[0] - self.goal[0], self.pos[1] - self.goal[1])

    def tick(self) -> None:
        """Take the newest /odom; send the goal until a plan to it exists; apply scheduled
        goal changes."""
        odom = self.latest_odom.take()
        if odom is not None:
            self._on_odom(odom)
        if self.plans == 0:
            plan = self.latest_plan.take()
            if plan is not None:
                self._on_plan(plan)
        if self.pending_goals and self.t >= self.pending_goals[0][0]:
            _, goal = self.pending_goals.pop(0)
            self.goal, self.plans, self.settled_since = tuple(goal), 0, None
            self.last_goal_sent = -math.inf
        if self.plans == 0 and self.pos is not None and self.t - self.last_goal_sent >= 0.2:
            self.send_goal(self.goal)
            self.last_goal_sent = self.t

    def done(self, max_sim_time: float) -> str | None:
        if self.fallen:
            return "fell"
        if self.t >= max_sim_time:
            return "max_sim_time"
        if not self.pending_goals and self.settled_since is not None \
                and self.t - self.settled_since >= self.options.settle_time:
            return "goal_reached"
        return None

    def status_value(self, topic: str, key: str, default=None):
        values = self.status.get(topic, ({}, ""))[0]
        return values.get(key, default)


def _timings_from_status(values: dict) -> dict:
    def num(v):
        return float(v) if v not in (None, "") else None
    return {k: num(values.get(f"update_ms_{k}")) for k in ("median", "p95", "max")}


def run_scenario(options: RunOptions) -> dict:
    """Run one scenario end to end; returns the summary (also written to summary.json)."""
    world = scenarios.load_scenario(options.scenario)
    scenario_path = str(scenarios.resolve(options.scenario).resolve())
    max_sim_time = options.max_sim_time or world.max_sim_time
    out = options.out
    out.mkdir(parents=True, exist_ok=True)
    bag_dir = out / "bag"
    if bag_dir.exists():
        import shutil

        shutil.rmtree(bag_dir)
    if options.processes:
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        os.environ.setdefault("ROS_DOMAIN_ID", str(1 + os.getpid() % 100))
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor


    parameters = node_parameters(options, world, scenario_path)
    context = Context()
    rclpy.init(context=context)
    executor = SingleThreadedExecutor(context=context)
    # the recorder first, to hear tick 0: in this process, or (--processes) a node process of its own
    best_effort = options.mode == "realtime"    # a recorder must never hold up the control loop
    recorder = BagRecorder(bag_dir, context=context, best_effort=best_effort) \
        if options.record and not options.processes else None
    supervisor = Supervisor(context, world, options)
    if recorder is not None:
        executor.add_node(recorder)
    executor.add_node(supervisor.node)
    nodes, processes, scheduling = {}, {}, {}
    wall0 = time.monotonic()
    log = (lambda *a: None) if options.quiet else (lambda *a: print(*a, flush=True))
    try:
        if options.processes:
            if options.record:
                processes["recorder"] = _start_process(
                    "recorder", [str(bag_dir)] + (["--best-effort"] if best_effort else []), out)
                _wait_until(executor, lambda: supervisor.node.count_subscribers(topics.JOINT_COMMAND) >= 1,
                            RECORDER_START_TIMEOUT, "the bag recorder process did not subscribe")
            processes.update(_start_processes(parameters, out, realtime=options.fifo and options.mode == "realtime"))
        else:
            nodes = _make_nodes(parameters, context)
            for name in NODES:
                executor.add_node(nodes[name])
        log(f"running {world.name} ({options.mode}, {'processes' if options.processes else 'one process'}); "
            f"goal {world.goal}, max {max_sim_time:.0f} s of sim time")
        next_print, reason = 0.0, None
        cpu_start, t_start = None, 0.0
        wall_limit = max(600.0, 30.0 * max_sim_time)
        while reason is None:
            executor.spin_once(timeout_sec=0.05)
            supervisor.tick()
            reason = supervisor.done(max_sim_time)
            if cpu_start is None and supervisor.t >= CPU_WARMUP_S:   # start-up (imports, models) left out
                cpu_start, t_start = _cpu_seconds(processes), supervisor.t
                scheduling = _scheduling(processes)     # the nodes are up: their policy is set
                unmet = [n for n in REALTIME_PRIORITY if options.fifo and options.mode == "realtime" and n in scheduling
                         and not (scheduling[n] or "").startswith("fifo")]
                if unmet:
                    log(f"note: SCHED_FIFO not permitted for {', '.join(unmet)} (needs root, CAP_SYS_NICE or "
                        "RLIMIT_RTPRIO): the control loop shares the cores with everything else")
            if time.monotonic() - wall0 > wall_limit:
                reason = "wall_timeout"
            if options.processes:
                dead = [n for n, p in processes.items() if p.poll() is not None]
                if dead:
                    reason = f"process exited: {', '.join(dead)}"
            if supervisor.t >= next_print:
                next_print = supervisor.t + 1.0
                log(f"  t = {supervisor.t:6.2f} s   distance to goal {supervisor.distance():6.2f} m   "
                    f"speed {supervisor.speed:4.2f} m/s")
        wall = time.monotonic() - wall0
        realtime_factor = supervisor.realtime_factor()
        peak_rss = _peak_rss_mb(processes)
        cpu_end, t_end = _cpu_seconds(processes), supervisor.t
        # a last status from every node (published at a few Hz of wall / sim time)
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        summary = _summary(supervisor, nodes, world, reason, wall, realtime_factor)
        summary["peak_rss_mb"] = peak_rss
        summary["cpu_s_per_sim_s"] = _cpu_rates(cpu_start, cpu_end, t_end - t_start)
        summary["scheduling"] = scheduling
    finally:
        for name in reversed(NODES):
            if name in nodes:
                executor.remove_node(nodes[name])
                nodes[name].destroy_node()
        _stop_processes(processes)
        if recorder is not None:
            recorder.close()
            executor.remove_node(recorder)
            recorder.destroy_node()
        executor.remove_node(supervisor.node)
        supervisor.destroy()
        executor.shutdown()
        rclpy.shutdown(context=context)
    summary["bag"] = str(bag_dir) if options.record else None
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")

    summary["plots"] = [str(p) for p in plots.plot_run(bag_dir, world, out)] if options.record else []
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    log(_table(summary))
    return summary


def _make_nodes(parameters: dict, context) -> dict:
    from rclpy.parameter import Parameter


    classes = {"planner": DensityPlannerNode, "body_planner": BodyPlannerNode, "nmpc": CentroidalNmpcNode,
               "wbc": WbcNode, "bridge": MujocoBridgeNode}
    return {name: classes[name](context=context, parameter_overrides=[
        Parameter(k, value=v) for k, v in parameters[name].items()]) for name in NODES}


def _ros_arg(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return value if value else "''"
    return json.dumps(value)


def _start_processes(parameters: dict, out: Path, realtime: bool = False) -> dict:
    return {name: _start_process(name, ["--ros-args"] + [f for key, value in parameters[name].items()
                                                        for f in ("-p", f"{key}:={_ros_arg(value)}")], out,
                                 REALTIME_PRIORITY.get(name) if realtime else None)
            for name in NODES}


def _start_process(name: str, args: list, out: Path, rt_priority: int | None = None):
    """One node process (``python -m`` its module), its output in ``out/logs/NAME.log``;
    niced by NICENESS; with ``rt_priority`` it runs SCHED_FIFO at that priority, where
    permitted, from the moment its node is built."""
    logs = out / "logs"
    logs.mkdir(exist_ok=True)
    cmd = [sys.executable, "-m", MODULES[name]] + args
    profile_dir = os.environ.get("LEGGED_NAV_PROFILE_DIR")
    if profile_dir:   # LEGGED_NAV_PROFILE_DIR: a CPU-time cProfile of each node process
        cmd[1:3] = ["-m", PROFILER, str(Path(profile_dir) / f"{name}.prof"), MODULES[name]]
    log_file = open(logs / f"{name}.log", "w", encoding="utf-8")
    nice = NICENESS.get(name, 0)


    env = dict(NODE_ENV, **os.environ)
    env.pop(RT_PRIORITY_ENV, None)
    if rt_priority:   # the node switches itself once it is up (spin.enter_realtime)
        env[RT_PRIORITY_ENV] = str(rt_priority)
    return subprocess.Popen(cmd, stdout=log_file, stderr=subprocess.STDOUT, env=env,
                            preexec_fn=(lambda: os.nice(nice)) if nice else None)


def _scheduling(processes: dict) -> dict:
    """How each node process is scheduled: "fifo N" (real-time) or "nice N"."""
    out = {}
    for name, p in processes.items():
        try:
            if os.sched_getscheduler(p.pid) == os.SCHED_FIFO:
                out[name] = f"fifo {os.sched_getparam(p.pid).sched_priority}"
            else:
                out[name] = f"nice {os.getpriority(os.PRIO_PROCESS, p.pid)}"
        except OSError:
            out[name] = None
    return out


def _wait_until(executor, predicate, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise RuntimeError(f"{what} within {timeout:.0f} s")
        executor.spin_once(timeout_sec=0.05)


def _peak_rss_mb(processes: dict) -> dict:
    """Peak resident memory (VmHWM) of each node process, or of this one process, in MB."""
    if not processes:
        import resource

        return {"all_nodes_one_process": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)}
    out = {}
    for name, p in processes.items():
        try:
            for line in Path(f"/proc/{p.pid}/status").read_text().splitlines():
                if line.startswith("VmHWM:"):
                    out[name] = round(int(line.split()[1]) / 1024, 1)
        except OSError:
            out[name] = None
    return out


def _cpu_seconds(processes: dict) -> dict:
    """CPU time (user + system, s) of each node process and of this one."""
    import resource

    ru = resource.getrusage(resource.RUSAGE_SELF)
    label = "supervisor" if processes else "all_nodes_one_process"
    out = {label: ru.ru_utime + ru.ru_stime}
    tick = os.sysconf("SC_CLK_TCK")
    for name, p in processes.items():
        try:
            fields = Path(f"/proc/{p.pid}/stat").read_text().rsplit(")", 1)[1].split()
            out[name] = (int(fields[11]) + int(fields[12])) / tick   # utime, stime
        except (OSError, IndexError, ValueError):
            out[name] = None
    return out


def _cpu_rates(start, end, sim_seconds: float) -> dict:
    """CPU seconds per simulated second of each process between two _cpu_seconds samples."""
    if start is None or sim_seconds <= 0:
        return {}
    return {k: round((end[k] - start[k]) / sim_seconds, 3) if end.get(k) is not None and start.get(k) is not None
            else None for k in end}


def _stop_processes(processes: dict) -> None:
    import signal

    for p in processes.values():
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
    for p in processes.values():
        try:
            p.wait(timeout=10)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def _summary(sup: Supervisor, nodes: dict, world, reason: str, wall: float, realtime_factor) -> dict:

    bridge_status = sup.status.get(topics.BRIDGE_STATUS, ({}, ""))[0]
    if nodes:
        counters = dict(nodes["bridge"].sim.counters, max_catch_up_ticks=nodes["bridge"].max_catch_up_ticks)
        fell = bool(nodes["bridge"].sim.fallen or sup.fallen)
        timings = {f"{k}_ms": nodes[n].timer_stats.summary()
                   for k, n in (("planner", "planner"), ("mpc", "nmpc"), ("wbc", "wbc"))}
    else:
        counters = {k: int(bridge_status.get(k, 0)) for k in ("obstacle_contact_steps", "falls", "clipped_steps",
                                                              "command_timeouts", "max_catch_up_ticks")}
        fell = bool(sup.fallen or bridge_status.get("fallen") == "True" or counters["falls"] > 0)
        timings = {f"{k}_ms": _timings_from_status(sup.status.get(STATUS_TOPICS[n], ({}, ""))[0])
                   for k, n in (("planner", "planner"), ("mpc", "nmpc"), ("wbc", "wbc"))}
    final = sup.distance()
    return {
        "scenario": world.name,
        "stop_reason": reason,
        "reached_goal": bool(final <= sup.options.goal_tolerance and not fell),
        "final_distance_m": round(final, 4),
        "goal": list(sup.goal),
        "min_clearance_m": round(sup.min_clearance, 4) if math.isfinite(sup.min_clearance) else None,
        "obstacle_contacts": int(counters.get("obstacle_contact_steps", 0)),
        "clipped_steps": int(counters.get("clipped_steps", 0)),
        "command_timeouts": int(counters.get("command_timeouts", 0)),   # bridge in damping mode
        "max_catch_up_ticks": int(counters.get("max_catch_up_ticks", 0)),   # realtime: the bridge's worst lateness
        "fell": fell,
        "sim_time_s": round(sup.t, 3),
        "wall_time_s": round(wall, 2),
        "realtime_factor": realtime_factor,    # from the first tick on (start-up left out)
        "tracking_rms_m": round(math.sqrt(sup.tracking_sq / sup.tracking_n), 4) if sup.tracking_n else None,
        "timings": timings,
        "mode": sup.options.mode,
        "processes": sup.options.processes,
        "wbc_mode": sup.options.wbc_mode,
    }


def _table(summary: dict) -> str:
    rows = [("reached goal", summary["reached_goal"]), ("final distance (m)", summary["final_distance_m"]),
            ("min clearance (m)", summary["min_clearance_m"]), ("obstacle contacts", summary["obstacle_contacts"]),
            ("fell", summary["fell"]), ("sim time (s)", summary["sim_time_s"]),
            ("wall time (s)", summary["wall_time_s"]), ("real-time factor", summary["realtime_factor"]),
            ("tracking RMS (m)", summary["tracking_rms_m"])]
    for key, t in summary["timings"].items():
        if t.get("median") is not None:
            rows.append((f"{key} median / p95 / max", f"{t['median']:.2f} / {t['p95']:.2f} / {t['max']:.2f}"))
    width = max(len(r[0]) for r in rows)
    return "\n".join(["", f"  {'summary':<{width}}  {summary['scenario']} ({summary['stop_reason']})"]
                     + [f"  {k:<{width}}  {v}" for k, v in rows])
