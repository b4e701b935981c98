"""Bringup of the whole stack for one scenario (plain Python: this environment has no launch).

``run_scenario(options)`` brings up the stack, records every topic to a rosbag2, sends
the goal, runs until the goal is reached, the robot falls or ``max_sim_time`` passes,
and writes ``summary.json`` and the plots. ``run_stand(options)`` is the same runner
with the stand controller as the loop's only controller (``legged-nav stand``).

Layouts (``RunOptions``):

- default: the control loop composed in this process (bridge + WBC + NMPC fed at its
  rate, :mod:`legged_density_planner.stack.control_loop`), the planners beside it;
- ``processes``: the control loop as one process, the NMPC, the planners and the
  recorder each in their own, over DDS (as on a robot whose control computer runs the loop);
- ``separate_wbc``: every stage a node of its own wired over DDS, the WBC included
  (what ``ros2 run`` of each node gives); with ``processes``, one process per node.

``namespace`` puts every node of the run under a ROS namespace (several robots on one
domain): the Context (in this process) and every node process get
``--ros-args -r __ns:=/NS -r /clock:=/NS/clock`` (:func:`namespace_ros_args`).
"""

from __future__ import annotations

import gc
import importlib
import json
import math
import shutil
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import rclpy
import yaml
from rclpy.context import Context
from rclpy.exceptions import InvalidNamespaceException
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.validate_namespace import validate_namespace

from body_planner.body_planner_node import NODE_NAME as BODY_PLANNER_NODE, BodyPlannerNode
from body_planner.core import BodyPlannerSettings
from centroidal_nmpc.nmpc_node import CentroidalNmpcNode
from legged_density_planner.common import faults as fault_specs, robot, scenario as scenarios
from legged_density_planner.common.lidar import LidarSpec
from legged_density_planner.planning.planner_node import NODE_NAME as PLANNER_NODE, DensityPlannerNode
from legged_density_planner.ros import codec as ros_codec, layout, topics
from legged_density_planner.ros.spin import lockstep_slice, settle_heap
from legged_density_planner.ros.topics import ROOT, normalize_namespace
from legged_density_planner.stack import bag, foxglove_live, isolation, plots, processes as procs, report, video
from legged_density_planner.stack.live_tf import RobotStatePublisher
from legged_density_planner.stack.injector import FaultInjector
from legged_density_planner.stack.control_loop import ControlLoopNodes, compose
from legged_density_planner.stack.recorder import NODE_NAME as RECORDER_NODE, BagRecorder
from legged_density_planner.stack.supervisor import STATUS_TOPICS, Supervisor
from mujoco_bridge import render
from mujoco_bridge.bridge_node import MujocoBridgeNode
from mujoco_bridge.stand import StandController
from obstacle_mapper.mapper_node import NODE_NAME as MAPPER_NODE, ObstacleMapperNode
from state_estimator.estimator_node import StateEstimatorNode
from wbc_qp.wbc_node import WbcNode

MODULES = {"planner": "legged_density_planner.planning.planner_node", "body_planner": "body_planner.body_planner_node",
           "nmpc": "centroidal_nmpc.nmpc_node", "wbc": "wbc_qp.wbc_node", "bridge": "mujoco_bridge.bridge_node",
           "estimator": "state_estimator.estimator_node",
           "mapper": "obstacle_mapper.mapper_node",
           "control_loop": "legged_density_planner.stack.control_loop",
           "recorder": "legged_density_planner.stack.recorder_node"}
ROS_NAMES = {"bridge": "mujoco_bridge", "wbc": "wbc", "nmpc": "centroidal_nmpc",
             "estimator": "state_estimator"}   # params-file sections
# Realtime, on fewer cores than processes: the loop that must keep up with the physics and
# the MPC get the CPU first; the planners (10 and 20 Hz) and the bag recorder (deep queues)
# take what is left. Only ever raised (nice > 0), so no privileges are needed. In lockstep
# nothing keeps up with a wall clock and every process runs at the same priority: at nice 10
# beside a busy loop a planner or recorder process heard a process started or restarted
# beside it seconds late (a plan that never came, a restarted NMPC's solutions missing from
# the bag; README "Faults").
NICENESS = {"planner": 10, "body_planner": 10, "recorder": 10, "mapper": 5}
# RunOptions.fifo (opt-in, --fifo): the control loop at SCHED_FIFO where permitted (root,
# CAP_SYS_NICE or RLIMIT_RTPRIO); each process switches once its nodes are built.
REALTIME_PRIORITY = {"bridge": 30, "wbc": 30, "control_loop": 30, "nmpc": 20}
# The output the recorder of a multi-process run matches before the clock starts: (topic, node).
PROCESS_OUTPUTS = {"planner": (topics.PLAN, PLANNER_NODE), "body_planner": (topics.BODY_REFERENCE, BODY_PLANNER_NODE),
                   "mapper": (topics.OBSTACLES, MAPPER_NODE), "nmpc": (topics.MPC_SOLUTION, ROS_NAMES["nmpc"]),
                   "wbc": (topics.JOINT_COMMAND, ROS_NAMES["wbc"]), "estimator": (topics.ODOM, ROS_NAMES["estimator"])}
RECORDER_START_TIMEOUT = 30.0   # s of wall time
RECORDER_STOP_GRACE = 120.0     # s of wall time the recorder process has to finish its bag (index, metadata)
CPU_WARMUP_S = 0.5              # s of sim time before the CPU accounting starts
FINAL_STATUS_WAIT_S = 2.0       # wall s at most for the last status of each node in another process
# A lockstep run is bounded by its sim time; this wall-time limit only catches a hang. The
# slowest layout (--separate-wbc) took 10.8 wall s per sim s on a slow day (README, "Status"):
# the limit leaves room for a machine three times slower than that, busy with another run.
WALL_LIMIT_S_PER_SIM_S = 100.0
WALL_LIMIT_MIN_S = 1800.0
STATE_SOURCES = ("estimated", "ground_truth")


@dataclass
class RunOptions:
    scenario: str
    out: Path
    mode: str = "lockstep"              # lockstep | realtime
    processes: bool = False             # the control loop, NMPC, planners, recorder: one OS process each
    separate_wbc: bool = False          # the WBC as a node of its own over DDS (every stage separate)
    video: bool = False
    goal_tolerance: float = 0.25        # m: reached_goal
    settle_time: float = 1.0            # s of sim time within tolerance and slow before stopping
    max_sim_time: float | None = None   # default: the scenario's
    wbc_mode: str = "qp"
    goal_changes: list = field(default_factory=list)   # [(sim time, (x, y))]: new /goal_pose
    quiet: bool = False
    record: bool = True                 # the rosbag2 of every topic (and the plots made from it)
    plots: bool = True                  # the plots from the bag (with record)
    fifo: bool = False                  # realtime + processes: the control loop at SCHED_FIFO (optional)
    mpc: str | None = None              # composed loop in one process: inline | thread (default by mode)
    extra_parameters: dict = field(default_factory=dict)  # {node: {name: value}}
    visible: bool = False               # one process: keep the environment's discovery (RViz) instead of OFF
    domain_id: int | None = None        # processes: this ROS domain instead of a leased one
    state: str = "estimated"            # what the controllers use: estimated (IMU + legs) | ground_truth
    namespace: str = ROOT               # every node under this ROS namespace ("/": none)
    faults: list = field(default_factory=list)   # faults.Fault beyond the scenario's (--fault)
    foxglove: str | None = None         # HOST:PORT: serve the run live to Foxglove (stack.foxglove_live)
    perception: str | None = None       # map | lidar (obstacle mapper on the trunk lidar); None: the scenario's
    max_speed: float | None = None      # m/s, the body planner's max_speed (--max-speed); None: the scenario's

    def __post_init__(self):
        if self.mode not in ("lockstep", "realtime"):
            raise ValueError(f"mode must be 'lockstep' or 'realtime', got {self.mode!r}")
        if self.wbc_mode not in ("qp", "baseline"):
            raise ValueError(f"wbc_mode must be 'qp' or 'baseline', got {self.wbc_mode!r}")
        if self.state not in STATE_SOURCES:
            raise ValueError(f"state must be one of {list(STATE_SOURCES)}, got {self.state!r}")
        if self.mpc not in (None, "inline", "thread"):
            raise ValueError(f"mpc must be 'inline' or 'thread', got {self.mpc!r}")
        if self.perception not in (None, *scenarios.PERCEPTIONS):
            raise ValueError(f"perception must be one of {list(scenarios.PERCEPTIONS)}, got {self.perception!r}")
        if self.max_speed is not None:
            self.max_speed = robot.check_trot_speed("max_speed", self.max_speed)
        self.namespace = checked_namespace(self.namespace)
        self.out = Path(self.out)
        if self.foxglove is not None:
            self.foxglove_address = foxglove_live.parse_address(self.foxglove)     # ValueError naming it

    @property
    def layout(self) -> str:
        return ("separate" if self.separate_wbc else "composed") + ("_processes" if self.processes else "")


def checked_namespace(namespace: str) -> str:
    """``namespace`` as an absolute ROS namespace ("robot1" -> "/robot1"); a ValueError
    naming the value when ROS refuses it (rclpy's ``validate_namespace``)."""
    value = normalize_namespace(namespace)
    try:
        validate_namespace(value)
    except InvalidNamespaceException as exc:
        reason = str(exc).splitlines()[0].rstrip(":").replace("Invalid namespace: ", "")
        raise ValueError(f"namespace {namespace!r} is not a valid ROS namespace: {reason}") from None
    return value


def namespace_ros_args(namespace: str) -> list[str]:
    """The ROS arguments that put a process's (or a Context's) nodes under ``namespace``,
    their /clock included (rclpy's TimeSource subscribes to the absolute /clock)."""
    if namespace == ROOT:
        return []
    return ["-r", f"__ns:={namespace}", "-r", f"/clock:={topics.resolve(topics.CLOCK, namespace)}"]


def run_faults(options: RunOptions, world) -> tuple:
    """The faults of a run: the scenario's, then the command line's, checked against the layout."""
    faults = tuple(world.faults if world else ()) + tuple(options.faults)
    fault_specs.check_layout(faults, options.processes, options.separate_wbc, options.state)
    return faults


def perception_of(options: RunOptions, world) -> str:
    """How the run's robot learns its obstacles: the option, else the scenario's, else the map."""
    if options.perception is not None:
        return options.perception
    return world.perception if world is not None else "map"


def lidar_of(parameters: dict):
    """The run's lidar (common.lidar.LidarSpec from the bridge's lidar_* parameters), None without one."""
    bridge = parameters.get("bridge", {})
    if not bridge.get("lidar"):
        return None
    return LidarSpec.from_values(bridge)


def node_parameters(options: RunOptions, world, scenario_path: str, faults=()) -> dict:
    """The parameters each node runs with (beyond its defaults)."""
    lockstep = options.mode == "lockstep"
    lidar = perception_of(options, world) == "lidar"
    p = {
        "planner": {"scenario_file": scenario_path, "use_scenario_goal": False,
                    "robot_radius": world.robot_radius} if world else {},
        "body_planner": {},
        "nmpc": {"mode": options.mode},
        "wbc": {"mode": options.wbc_mode, "wait_for_mpc": lockstep},
        "bridge": {"scenario": scenario_path, "mode": options.mode, "state_source": options.state},
        "estimator": {"scenario": scenario_path},
        "mapper": {},
    }
    if lidar:   # the obstacles from the trunk lidar: the bridge scans, the mapper maps, the planner is not told
        p["bridge"]["lidar"] = True
        if world:
            p["planner"]["use_scenario_obstacles"] = False
    max_speed = options.max_speed if options.max_speed is not None else (world.max_speed if world else None)
    if max_speed is not None:
        p["body_planner"]["max_speed"] = max_speed
    p["bridge"].update(fault_specs.noise_parameters(faults))
    for node, extra in options.extra_parameters.items():
        p[node].update(extra)
    return p


PARAMETER_NODES = ("planner", "body_planner", "nmpc", "wbc", "bridge", "estimator", "mapper")


def node_specs() -> dict:
    """{bringup node name: its parameter specs} (what ``--param NODE.NAME=VALUE`` may set), from
    the node modules of :data:`MODULES` (imported above already)."""
    return {name: importlib.import_module(MODULES[name]).SPECS for name in PARAMETER_NODES}


def parse_parameter(text: str) -> tuple[str, str, object]:
    """``NODE.NAME=VALUE`` (VALUE read as YAML: 0.01, true, trot) -> (node, name, value), checked
    against the node's spec; a ValueError naming the node, the parameter and the value."""
    key, sep, raw = str(text).partition("=")
    node, dot, name = key.strip().partition(".")
    if not sep or not dot or not node or not name:
        raise ValueError(f"--param needs NODE.NAME=VALUE, got {text!r}")
    specs = node_specs()
    if node not in specs:
        raise ValueError(f"--param {key}: node must be one of {sorted(specs)}, got {node!r}")
    spec = next((s for s in specs[node] if s.name == name), None)
    if spec is None:
        raise ValueError(f"--param {key}: {node} has no parameter {name!r} "
                         f"(it has: {', '.join(s.name for s in specs[node])})")
    try:
        value = yaml.safe_load(raw) if raw.strip() else ""
    except yaml.YAMLError:
        value = raw
    if isinstance(spec.default, float) and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    if isinstance(spec.default, str) and not isinstance(value, str):
        value = str(value)
    if type(value) is not type(spec.default) and not isinstance(spec.default, list):
        kind = {bool: "true or false", int: "an integer", float: "a number", str: "a string"}.get(
            type(spec.default), type(spec.default).__name__)
        raise ValueError(f"--param {key}: must be {kind} (default {spec.default!r}), got {raw.strip()!r}")
    problem = spec.problem(value)
    if problem:
        raise ValueError(f"--param {key}: {problem}")
    return node, name, value


def _lidar_mount_args(lidar) -> list[str]:
    """bag_recorder_node's --lidar-mount for a run with a lidar (base -> lidar on /tf_static)."""
    if lidar is None:
        return []
    return ["--lidar-mount=" + ",".join(f"{v:.17g}" for v in (*lidar.mount_xyz, *lidar.mount_rpy))]


def _overrides(values: dict) -> list[Parameter]:
    return [Parameter(k, value=v) for k, v in values.items()]


class Runner:
    """The nodes of one run (in this process or as processes), the recorder, and the loop
    that drives them; the same for a walk and for the stand."""

    def __init__(self, options: RunOptions, parameters: dict, nodes: tuple, stand: bool = False,
                 bag_metadata: dict | None = None):
        self.options, self.parameters, self.wanted, self.stand = options, parameters, nodes, stand
        self.bag_metadata = dict(bag_metadata or {})   # the bag's custom_data (report.bag_custom_data)
        self.supervisor_node = None     # a node of this process that sees the graph (the supervisor's)
        self.supervisor_reader = ""     # the name of the supervisor's node that reads the truth
        self.context = Context()
        ns_args = namespace_ros_args(options.namespace)
        rclpy.init(context=self.context, args=["--ros-args", *ns_args] if ns_args else None)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.nodes: dict = {}
        self.loop: ControlLoopNodes | None = None
        self.processes: dict = {}
        self.recorder = None
        self.composed = not options.separate_wbc
        self.process_env: dict = {}     # added to each node process's environment (topic faults)
        self._process_specs: dict = {}  # name -> start_process arguments (for a restart)
        self.side_spinners: list = []   # called after each slice: nodes spun outside the run's executor

    @property
    def lockstep_driven(self) -> bool:
        """This process steps the control loop itself (lockstep, loop in this process)."""
        return self.loop is not None and self.options.mode == "lockstep"

    def add(self, node) -> None:
        self.executor.add_node(node)

    def start(self, bag_dir: Path) -> None:
        o = self.options
        if o.record and not o.processes:   # first, to hear tick 0
            self.recorder = BagRecorder(bag_dir, context=self.context, best_effort=o.mode == "realtime",
                                        custom_data=self.bag_metadata, lidar=lidar_of(self.parameters))
            self.add(self.recorder)
        if o.processes:
            self._start_processes(bag_dir)
        else:
            self._make_nodes()
            for node in self.nodes.values():
                self.add(node)
            if self.loop is not None:
                self.loop.start()
        settle_heap()       # frozen until shutdown(): a sweep's worker runs one run after another

    def _make_nodes(self) -> None:
        p, ctx = self.parameters, self.context
        if self.stand:
            bridge = MujocoBridgeNode(controller=StandController(), context=ctx,
                                      parameter_overrides=_overrides(p["bridge"]))
            self.loop = ControlLoopNodes(bridge, None, None, None)
            self.nodes["bridge"] = bridge
            return
        if "planner" in self.wanted:
            self.nodes["planner"] = DensityPlannerNode(context=ctx, parameter_overrides=_overrides(p["planner"]))
            self.nodes["body_planner"] = BodyPlannerNode(context=ctx, parameter_overrides=_overrides(p["body_planner"]))
        if "mapper" in self.wanted:
            self.nodes["mapper"] = ObstacleMapperNode(context=ctx, parameter_overrides=_overrides(p["mapper"]))
        if self.composed:
            self.loop = compose(p, self.options.mpc, context=ctx)
            self.nodes.update(nmpc=self.loop.nmpc, wbc=self.loop.wbc, bridge=self.loop.bridge)
            if self.loop.estimator is not None:
                self.nodes["estimator"] = self.loop.estimator
        else:
            self.nodes["nmpc"] = CentroidalNmpcNode(context=ctx, parameter_overrides=_overrides(p["nmpc"]))
            self.nodes["wbc"] = WbcNode(context=ctx, parameter_overrides=_overrides(p["wbc"]))
            if self.options.state == "estimated":
                self.nodes["estimator"] = StateEstimatorNode(context=ctx, parameter_overrides=_overrides(p["estimator"]))
            self.nodes["bridge"] = MujocoBridgeNode(context=ctx, parameter_overrides=_overrides(p["bridge"]))

    def _recorder_waits(self) -> list[tuple[str, str]]:
        """(topic, node) of each node process's main output, for the recorder to match first
        (without it, a discovery race could leave a loaded machine's bag without the first
        /mpc/solution messages: README, the bag_recorder row)."""
        return [PROCESS_OUTPUTS[n] for n in self._node_processes() if n != "bridge"]

    def _node_processes(self) -> list[str]:
        """The stages started as processes of their own (the control loop aside)."""
        names = [n for n in ("planner", "body_planner", "mapper") if n in self.wanted] + ["nmpc"]
        names += ["wbc", "bridge"] if not self.composed else []
        names += ["estimator"] if not self.composed and self.options.state == "estimated" else []
        return names

    def _clock_waits(self) -> list[str]:
        """The nodes of a multi-process run's other processes: every stage process's (each on
        /clock) and this process's supervisor's reader of the truth. The bridge's
        ``start_after_any``, so that the clock leaves t = 0 only once the control loop's
        participant knows and has matched a subscription of each. Before, only the recorder
        was waited for, and a planner process the control loop had not yet discovered heard no
        /clock and no /odom for the 2 s of sim to its kill (its clock at 0, the supervisor's
        goals "ahead of now": a run without a plan, in a loaded suite); the supervisor, not yet
        hearing the truth, sent its first goal late."""
        names = [PROCESS_OUTPUTS[n][1] for n in self._node_processes() if n != "bridge"]
        return names + ([self.supervisor_reader] if self.supervisor_reader else [])

    def _nice(self, name: str) -> int:
        """The niceness of a node process: :data:`NICENESS` in realtime, 0 in lockstep."""
        return NICENESS.get(name, 0) if self.options.mode == "realtime" else 0

    def _start_processes(self, bag_dir: Path) -> None:
        o, out = self.options, self.options.out
        if o.record:   # the clock waits until the recorder process hears the state
            self.parameters["bridge"]["start_after_nodes"] = [RECORDER_NODE]
        self.parameters["bridge"]["start_after_any"] = self._clock_waits()
        realtime = o.fifo and o.mode == "realtime"
        ns_args = namespace_ros_args(o.namespace)
        if o.record:
            waits = self._recorder_waits()
            self.processes["recorder"] = procs.start_process(     # never under the topic faults
                "recorder", MODULES["recorder"],
                [str(bag_dir)] + (["--best-effort"] if o.mode == "realtime" else [])
                + [f"--custom-data={k}={v}" for k, v in self.bag_metadata.items()]
                # the recorder (and so the bridge's clock, which waits for the recorder) waits until
                # it has matched each stage process's output: a bag has the run from t = 0
                + [f"--wait-for={topic}={node}" for topic, node in waits]
                + _lidar_mount_args(lidar_of(self.parameters))
                + (["--ros-args", *ns_args] if ns_args else []),
                out, nice=self._nice("recorder"))
            self.wait_until(lambda: self.count_subscribers(waits[0][0]) >= 1, RECORDER_START_TIMEOUT,
                            "the bag recorder process did not subscribe")
        for name in self._node_processes():
            args = ["--ros-args", *ns_args] + [f for key, value in self.parameters[name].items()
                                               for f in ("-p", f"{key}:={procs.ros_arg(value)}")]
            self._start(name, MODULES[name], args, nice=self._nice(name),
                        rt_priority=REALTIME_PRIORITY.get(name) if realtime else None)
        if self.composed:
            params_file = out / "logs" / "control_loop.yaml"
            section = (lambda name: name) if o.namespace == ROOT else (lambda name: f"{o.namespace}/{name}")
            params_file.write_text(yaml.safe_dump({section(ROS_NAMES[n]): {"ros__parameters": self.parameters[n]}
                                                   for n in ("bridge", "wbc", "estimator")}))
            self._start("control_loop", MODULES["control_loop"], ["--mpc", "topic", "--ros-args", *ns_args,
                                                                  "--params-file", str(params_file)],
                        rt_priority=REALTIME_PRIORITY["control_loop"] if realtime else None)

    def _start(self, name: str, module: str, args: list, **kw) -> None:
        self._process_specs[name] = (module, args, kw)
        self.processes[name] = procs.start_process(name, module, args, self.options.out, env=self.process_env, **kw)

    def restart_process(self, name: str) -> None:
        """Start a node process again as it was first started (after a kill)."""
        module, args, kw = self._process_specs[name]
        self.processes[name] = procs.start_process(name, module, args, self.options.out, env=self.process_env,
                                                   append_log=True, **kw)

    def count_subscribers(self, topic: str) -> int:
        return self.supervisor_node.count_subscribers(topic)

    def wait_until(self, predicate, timeout: float, what: str) -> None:
        deadline = time.monotonic() + timeout
        while not predicate():
            if time.monotonic() > deadline:
                raise RuntimeError(f"{what} within {timeout:.0f} s")
            self.executor.spin_once(timeout_sec=0.05)

    def spin(self) -> None:
        """One slice of the run: the loop up to its next /clock tick and everything that
        triggers (lockstep, loop in this process), or the executor for a short while."""
        if self.lockstep_driven:
            lockstep_slice(self.executor, self.loop.step)
        else:
            self.executor.spin_once(timeout_sec=0.02)
        for spin in self.side_spinners:
            spin()

    def dead_processes(self, killed=()) -> list[str]:
        """The node processes that exited, but for those in ``killed`` (a kill fault)."""
        return [n for n, p in self.processes.items() if p.poll() is not None and n not in killed]

    def stop(self) -> None:
        if self.loop is not None:
            self.loop.close()
        for name in list(self.nodes)[::-1]:
            self.executor.remove_node(self.nodes[name])
            self.nodes[name].destroy_node()
        killed = procs.stop_processes(self.processes, {"recorder": RECORDER_STOP_GRACE})
        if killed:
            print(f"legged-nav: killed {', '.join(killed)} (not exited within its grace after SIGINT)"
                  + ("; the bag may be cut off" if "recorder" in killed else ""), file=sys.stderr)
        if self.recorder is not None:
            self.recorder.close()
            self.executor.remove_node(self.recorder)
            self.recorder.destroy_node()

    def shutdown(self) -> None:
        self.executor.shutdown()
        rclpy.shutdown(context=self.context)
        gc.unfreeze()       # this run's objects collectable again (settle_heap in start())


def _prepare_out(options: RunOptions) -> Path:
    options.out.mkdir(parents=True, exist_ok=True)
    bag_dir = options.out / "bag"
    if bag_dir.exists():
        shutil.rmtree(bag_dir)
    return bag_dir


def run_scenario(options: RunOptions) -> dict:
    """Run one scenario end to end; returns the summary (also written to summary.json)."""
    world = scenarios.load_scenario(options.scenario)
    scenario_path = str(scenarios.resolve(options.scenario).resolve())
    max_sim_time = options.max_sim_time or world.max_sim_time
    faults = run_faults(options, world)
    bag_dir = _prepare_out(options)
    parameters = node_parameters(options, world, scenario_path, faults)
    log = (lambda *a: None) if options.quiet else (lambda *a: print(*a, flush=True))
    alpha = parameters["planner"].get("alpha", plots.default_alpha())
    metadata = report.bag_custom_data(world, alpha)
    if faults:
        metadata["faults"] = json.dumps([f.describe() for f in faults], separators=(",", ":"))
    topic_faults = fault_specs.topic_faults(faults)
    with isolation.run_scope(options.processes, options.visible, options.domain_id) as scope:
        log(f"ROS: {scope.text}" + (f", namespace {options.namespace}" if options.namespace != ROOT else ""))
        if faults:
            log("faults: " + "; ".join(json.dumps(f.describe()) for f in faults))
        stages = ("planner", "body_planner", "nmpc", "wbc", "bridge")
        perception = perception_of(options, world)
        runner = Runner(options, parameters, stages + (("mapper",) if perception == "lidar" else ()),
                        bag_metadata=metadata)
        if topic_faults:
            runner.process_env[ros_codec.TOPIC_FAULTS_ENV] = json.dumps(topic_faults)
        ros_codec.install_topic_faults(topic_faults)     # this process's readers (before its nodes)
        supervisor = Supervisor(runner.context, world, options)
        runner.supervisor_node, runner.supervisor_reader = supervisor.node, supervisor.latest_truth.node_name
        runner.add(supervisor.node)
        injector = FaultInjector(supervisor.node, faults, runner)
        viewers, foxglove_entry = _start_viewers(runner, supervisor, options, log)
        try:
            wall0 = time.monotonic()
            runner.start(bag_dir)
            log(f"running {world.name} ({options.mode}, {options.layout}"
                + (", obstacles from the lidar" if perception == "lidar" else "")
                + f"); goal {world.goal}, max {max_sim_time:.0f} s of sim time")
            reason, accounting = _follow(runner, supervisor, max_sim_time, log, injector)
            wall = time.monotonic() - wall0
            summary = _summary(runner, supervisor, world, reason, wall, accounting)
            summary["max_speed_m_s"] = parameters["body_planner"].get("max_speed", BodyPlannerSettings.max_speed)
            summary["ros"] = {"discovery": scope.discovery, "domain_id": scope.domain, "namespace": options.namespace}
            summary["faults"] = injector.applied
            summary["topic_faults"] = _topic_fault_counts(runner, topic_faults)
            if viewers.get("foxglove") is not None:
                foxglove_entry["forwarded"] = viewers["foxglove"].forwarded
            summary["foxglove"] = foxglove_entry
        finally:
            for node in viewers.values():
                if node in runner.executor.get_nodes():
                    runner.executor.remove_node(node)
                node.destroy_node()
            injector.finish(supervisor.t)
            ros_codec.install_topic_faults(None)
            runner.stop()
            runner.executor.remove_node(supervisor.node)
            supervisor.destroy()
            runner.shutdown()
    return _write_outputs(options, summary, bag_dir, world, alpha, log)


def _start_viewers(runner: Runner, supervisor: Supervisor, options: RunOptions, log) -> tuple[dict, dict | None]:
    """The nodes that let a person watch the run: robot_state_publisher's part on DDS (says once
    where tf2_msgs is missing), and with ``options.foxglove`` the Foxglove server; one that
    cannot start (its port in use) is logged and left out, the run goes on without it.
    Returns ({name: node}, the summary's "foxglove" entry or None)."""
    lidar = lidar_of(runner.parameters)
    viewers = {"robot_state": RobotStatePublisher(context=runner.context, lidar=lidar)}
    runner.add(viewers["robot_state"])
    entry = None
    if options.foxglove is not None:
        host, port = options.foxglove_address
        try:
            view = foxglove_live.FoxgloveView(host, port, summary=supervisor.live_numbers, context=runner.context,
                                              lidar=lidar)
        except foxglove_live.FoxgloveError as exc:
            print(f"legged-nav: {exc}; the run goes on without Foxglove", file=sys.stderr)
            entry = {"address": f"{host}:{port}", "error": str(exc)}
        else:
            viewers["foxglove"] = view
            runner.side_spinners.append(view.spin_pending)
            log(f"Foxglove: ws://{host}:{view.port} (open it in the Foxglove app, layout config/foxglove_layout.json)")
            entry = {"address": f"{host}:{view.port}"}
    return viewers, entry


def run_stand(options: RunOptions, seconds: float) -> dict:
    """The Go1 standing for ``seconds`` of sim time (bridge + the stand controller in its loop)."""
    world = scenarios.load_scenario(options.scenario) if options.scenario else None
    scenario_path = str(scenarios.resolve(options.scenario).resolve()) if options.scenario else ""
    options.record, options.processes = False, False
    bag_dir = _prepare_out(options)
    parameters = node_parameters(options, world, scenario_path)
    log = (lambda *a: None) if options.quiet else (lambda *a: print(*a, flush=True))
    with isolation.run_scope(False, options.visible) as scope:
        log(f"ROS: {scope.text}" + (f", namespace {options.namespace}" if options.namespace != ROOT else ""))
        summary = _stand(options, parameters, world, seconds, bag_dir, log)
    (options.out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def _stand(options: RunOptions, parameters: dict, world, seconds: float, bag_dir: Path, log) -> dict:
    runner = Runner(options, parameters, ("bridge",), stand=True)
    try:
        wall0 = time.monotonic()
        runner.start(bag_dir)
        sim = runner.nodes["bridge"].sim
        nominal, _ = robot.nominal_stand()
        heights, next_print = [], 0.0
        frames, next_frame = [], 0.0      # --video: qpos at the video's frame times, drawn after the stand
        while sim.time < seconds and not sim.fallen:
            runner.spin()
            heights.append((sim.time, float(sim.data.qpos[2])))
            if options.video and sim.time + 1e-9 >= next_frame:
                frames.append((sim.time, sim.data.qpos.copy()))
                next_frame += 1.0 / render.FPS
            if sim.time >= next_print:
                next_print = sim.time + 1.0
                log(f"  t = {sim.time:5.2f} s   base height {heights[-1][1]:.4f} m")
        wall = time.monotonic() - wall0
        settled = [z for t, z in heights if t >= 0.5] or [heights[-1][1]]
        summary = {
            "scenario": world.name if world else "empty floor", "sim_time_s": round(sim.time, 4),
            "wall_time_s": round(wall, 3), "realtime_factor": round(sim.time / wall, 3) if wall > 0 else None,
            "nominal_height_m": round(nominal, 4), "height_min_m": round(min(settled), 4),
            "height_max_m": round(max(settled), 4),
            "max_height_error_m": round(max(abs(z - nominal) for z in settled), 4),
            "fell": bool(sim.fallen), "counters": dict(sim.counters),
        }
        summary["outputs"] = []
        if options.video and frames:
            track = render.track_from_qpos(sim.model, [t for t, _ in frames], [q for _, q in frames])
            result = render.render_run(track, options.out, video.scenery_of(world), stem="stand", log=log)
            summary["outputs"] = [str(f) for f in result.files]
    finally:
        runner.stop()
        runner.shutdown()
    return summary


def _topic_fault_counts(runner: Runner, topic_faults: dict) -> dict:
    """The drop/delay faults and, for the readers in this process, the messages dropped and passed."""
    out = {}
    for topic, spec in topic_faults.items():
        readers = [node.odom.fault for name, node in runner.nodes.items()
                   if name in ("planner", "body_planner") and topic.lstrip("/") == topics.ODOM.lstrip("/")
                   and node.odom.fault is not None]      # faults name topics as in the root namespace
        out[topic] = dict(spec, readers_in_this_process=len(readers), dropped=sum(r.dropped for r in readers),
                          passed=sum(r.passed for r in readers))
    return out


def _follow(runner: Runner, supervisor: Supervisor, max_sim_time: float, log,
            injector: FaultInjector | None = None) -> tuple[str, dict]:
    """Drive the run until it ends; returns the reason and the CPU / compute accounting."""
    wall0, next_print, reason = time.monotonic(), 0.0, None
    acc = {"cpu_start": None, "t_start": 0.0, "compute_start": None, "scheduling": {}}
    wall_limit = max(WALL_LIMIT_MIN_S, WALL_LIMIT_S_PER_SIM_S * max_sim_time)
    while reason is None:
        runner.spin()
        supervisor.tick()
        if injector is not None:
            injector.tick(supervisor.t)
        reason = supervisor.done(max_sim_time)
        if acc["cpu_start"] is None and supervisor.t >= CPU_WARMUP_S:   # start-up (imports, models) left out
            acc.update(cpu_start=procs.cpu_seconds(runner.processes), t_start=supervisor.t,
                       compute_start=_compute_seconds(runner), scheduling=procs.scheduling(runner.processes))
        if time.monotonic() - wall0 > wall_limit:
            reason = "wall_timeout"
        if injector is not None and injector.killed & {"control_loop", "bridge"}:
            reason = "fault: the simulator's process was killed"     # its clock stops: nothing more to follow
        dead = runner.dead_processes(injector.killed if injector is not None else ())
        if dead:
            reason = f"process exited: {', '.join(dead)}"
        if supervisor.t >= next_print:
            next_print = supervisor.t + 1.0
            log(f"  t = {supervisor.t:6.2f} s   distance to goal {supervisor.distance():6.2f} m   "
                f"speed {supervisor.speed:4.2f} m/s")
    acc.update(realtime_factor=supervisor.realtime_factor(), peak_rss=procs.peak_rss_mb(runner.processes),
               cpu_end=procs.cpu_seconds(runner.processes), t_end=supervisor.t, compute_end=_compute_seconds(runner))
    # a last status (a few Hz) from each node in another process, whose counters and timings the
    # summary reads from it (a node in this process is read directly; a killed one never answers)
    end = time.monotonic()
    awaited = _remote_status_topics(runner, injector.killed if injector is not None else ())
    deadline = end + FINAL_STATUS_WAIT_S
    while time.monotonic() < deadline and any(supervisor.status_wall.get(t, -math.inf) < end for t in awaited):
        runner.executor.spin_once(timeout_sec=0.05)
    return reason, acc


def _remote_status_topics(runner: Runner, killed=()) -> list[str]:
    """The status topics of the stages (and the bridge) that run in another process."""
    timers = _stage_timers(runner)
    awaited = [] if runner.nodes.get("bridge") is not None or {"bridge", "control_loop"} & set(killed) \
        else [topics.BRIDGE_STATUS]
    return awaited + [STATUS_TOPICS[n] for k, n in (("planner", "planner"), ("mpc", "nmpc"), ("wbc", "wbc"),
                                                    ("estimator", "estimator"))
                      if k not in timers and n not in killed]


def _stage_timers(runner: Runner) -> dict:
    """The update timers of the stages in this process (empty with node processes)."""
    n = runner.nodes
    timers = {}
    if "planner" in n:
        timers["planner"] = n["planner"].timer_stats
    if "body_planner" in n:
        timers["body_planner"] = n["body_planner"].timer_stats
    if n.get("nmpc") is not None:
        timers["mpc"] = n["nmpc"].timer_stats
    if n.get("wbc") is not None:
        timers["wbc"] = n["wbc"].timer_stats
    if n.get("estimator") is not None:
        timers["estimator"] = n["estimator"].estimator.timer
    if runner.loop is not None:
        timers["physics"] = runner.loop.bridge.loop.physics_timer
    return timers


def _compute_seconds(runner: Runner) -> dict:
    return {k: t.total_s for k, t in _stage_timers(runner).items()}


def _summary(runner: Runner, sup: Supervisor, world, reason: str, wall: float, acc: dict) -> dict:
    bridge_status = sup.status.get(topics.BRIDGE_STATUS, ({}, ""))[0]
    bridge = runner.nodes.get("bridge")
    if bridge is not None:
        counters = dict(bridge.sim.counters, **bridge.counters, **bridge.pacer.counters())
        fell = bool(bridge.sim.fallen or sup.fallen)
    else:
        counters = {k: int(bridge_status.get(k, 0)) for k in report.BRIDGE_COUNTERS + ("damped_down",)}
        fell = bool(sup.fallen or bridge_status.get("fallen") == "True" or counters["falls"] > 0)
    timers = _stage_timers(runner)
    timings = {f"{k}_ms": (timers[k].summary() if k in timers else
                           layout.timings_from_status(sup.status.get(STATUS_TOPICS[n], ({}, ""))[0]))
               for k, n in (("planner", "planner"), ("mpc", "nmpc"), ("wbc", "wbc"), ("estimator", "estimator"))}
    final = sup.distance()
    sim_seconds = acc["t_end"] - acc["t_start"]
    cpu = procs.cpu_rates(acc["cpu_start"], acc["cpu_end"], sim_seconds)
    compute = {k: round((acc["compute_end"][k] - acc["compute_start"][k]) / sim_seconds, 3)
               for k in acc["compute_end"]} if acc["compute_start"] and sim_seconds > 0 else {}
    total_cpu = sum(v for v in cpu.values() if v is not None)
    total_compute = sum(compute.values())
    return {
        "scenario": world.name,
        "stop_reason": reason,
        "reached_goal": bool(final <= sup.options.goal_tolerance and not fell),
        "final_distance_m": round(final, 4),
        "goal": list(sup.goal),
        # how the goal went out: sent again every 0.2 s of sim until a plan to it exists
        "goals_sent": sup.goals_sent,
        "first_goal_sent_s": round(sup.first_goal_sent, 3) if sup.first_goal_sent is not None else None,
        "min_clearance_m": round(sup.min_clearance, 4) if math.isfinite(sup.min_clearance) else None,
        "min_base_height_m": round(sup.min_height, 4) if math.isfinite(sup.min_height) else None,
        "obstacle_contacts": int(counters.get("obstacle_contact_steps", 0)),
        "clipped_steps": int(counters.get("clipped_steps", 0)),
        "command_timeouts": int(counters.get("command_timeouts", 0)),   # driver in damping mode
        "damped_down": bool(counters.get("damped_down", 0)),   # the damping mode laid the robot down (not a fall)
        "max_catch_up_ticks": int(counters.get("max_catch_up_ticks", 0)),   # realtime: the loop's worst lateness
        "dropped_ticks": int(counters.get("dropped_ticks", 0)),   # realtime: simulated time given up to keep up
        "dropped_ticks_after_1s": int(counters.get("dropped_ticks_after_1s", 0)),   # of those, after the start-up
        "held_ticks": int(counters.get("held_ticks", 0)),   # realtime, external WBC: late commands held
        "fell": fell,
        "sim_time_s": round(sup.t, 3),
        "wall_time_s": round(wall, 2),
        "realtime_factor": acc["realtime_factor"],    # from the first tick on (start-up left out)
        "tracking_rms_m": round(math.sqrt(sup.tracking_sq / sup.tracking_n), 4) if sup.tracking_n else None,
        "max_base_speed_m_s": round(speed, 4) if (speed := sup.max_base_speed()) is not None else None,
        "timings": timings,
        "mode": sup.options.mode,
        "layout": sup.options.layout,
        "processes": sup.options.processes,
        "wbc_mode": sup.options.wbc_mode,
        "state": sup.options.state,
        "estimation": _estimation(runner, sup),   # /odom against /ground_truth/odom (None on ground truth)
        "peak_rss_mb": acc["peak_rss"],
        "cpu_s_per_sim_s": cpu,
        "compute_s_per_sim_s": compute,   # the stages' own update time (stages in this process)
        "cpu_over_compute": round(total_cpu / total_compute, 3) if total_compute > 0 else None,
        "scheduling": acc["scheduling"],
        "perception": _perception(runner, sup, world),
        "nmpc": _nmpc_summary(runner, sup),
        "room_to_turn": _room_to_turn(runner),
    }


def _room_to_turn(runner: Runner) -> dict | None:
    """The body planner's rings (from the density planner) at the end: how many, those too tight
    for max_speed head-on (index, centre, the speed they leave room for) and how many paths they
    slowed; None when the body planner runs in another process."""
    node = runner.nodes.get("body_planner")
    if node is None:
        return None
    core = node.core
    rings = core.rings if core.rings is not None else np.zeros((0, 4))
    return {"rings": len(rings), "ring_limited_paths": core.counters["ring_limited"],
            "tight_rings": [{"ring": k, "center": [round(float(rings[k, 0]), 3), round(float(rings[k, 1]), 3)],
                             "head_on_speed_m_s": round(v, 3)} for k, v in core.tight_ring_speeds()]}


def _nmpc_summary(runner: Runner, sup: Supervisor) -> dict | None:
    """The NMPC's rate, horizon and time budget and the updates the budget cut, from the node in
    this process or the last /mpc/status of one in another (None before any status)."""
    node = runner.nodes.get("nmpc")
    values = node.runner.status_values() if node is not None else \
        sup.status.get(STATUS_TOPICS["nmpc"], ({}, ""))[0]
    if "dt" not in values:
        return None
    dt, nodes = float(values["dt"]), int(values["nodes"])
    period = float(values.get("update_period", dt))
    return {"rate_hz": round(1.0 / period, 3), "horizon_s": round(nodes * dt, 6), "nodes": nodes,
            "time_budget_s": float(values["time_budget_ms"]) * 1e-3, "updates": int(values["updates"]),
            "budget_exhausted": int(values["budget_exhausted"])}


def match_mapped(mapped, truth) -> dict:
    """The mapped obstacles (common.interfaces.CircularObstacle-like rows cx, cy, r_fit, r, first_range,
    first_seen) against the true ones: per true obstacle the nearest mapped centre within its
    radius + 0.5 m, its errors and whether the published disc holds it; the mapped ones matched to
    no true obstacle (phantoms)."""
    rows, used = [], set()
    for k, o in enumerate(truth):
        cands = [(math.hypot(m["cx"] - o.center[0], m["cy"] - o.center[1]), i) for i, m in enumerate(mapped)]
        d, i = min(cands, default=(math.inf, None))
        if i is None or d > o.physical_radius + 0.5:
            rows.append({"obstacle": k, "mapped": False})
            continue
        used.add(i)
        m = mapped[i]
        rows.append({"obstacle": k, "mapped": True, "center_error_m": round(d, 4),
                     "radius_error_m": round(m["radius_fit"] - o.physical_radius, 4),
                     "published_radius_m": round(m["radius"], 4),
                     "holds_it": bool(d + o.physical_radius <= m["radius"] + 1e-9),
                     "first_range_m": round(m["first_range"], 3), "first_seen_s": round(m["first_seen"], 3)})
    return {"obstacles": rows, "phantoms": [mapped[i] for i in range(len(mapped)) if i not in used]}


def _perception(runner: Runner, sup: Supervisor, world) -> dict | None:
    """With --perception lidar and the mapper in this process: what it mapped against the truth
    and its time per scan (median, p99); None otherwise."""
    node = runner.nodes.get("mapper")
    if node is None:
        return None if "mapper" not in runner.wanted else {"mode": "lidar"}
    mapped = [{"cx": o.cx, "cy": o.cy, "radius_fit": o.radius_fit, "radius": o.radius, "first_range": o.first_range,
               "first_seen": o.first_seen} for o in node.core.obstacles()]
    samples = list(node.timer_stats.samples_ms)
    out = {"mode": "lidar", "scans": node.core.counters["scans"], "mapped": len(mapped),
           "scan_ms_median": round(float(np.median(samples)), 3) if samples else None,
           "scan_ms_p99": round(float(np.percentile(samples, 99)), 3) if samples else None,
           "refused_scans": sum(node.scan_refusals.values()), "refused_segments": dict(node.core.refused),
           "merged": node.core.counters["merged"], "removed": node.core.counters["removed"],
           "sight_limited_paths": runner.nodes["body_planner"].core.counters["sight_limited"]
           if "body_planner" in runner.nodes else None}
    out.update(match_mapped(mapped, world.obstacles))
    found = [r for r in out["obstacles"] if r["mapped"]]
    out.update(unmapped=len(out["obstacles"]) - len(found), phantom_count=len(out["phantoms"]),
               holds_all=all(r["holds_it"] for r in found),
               center_error_m_max=max((r["center_error_m"] for r in found), default=None),
               radius_error_m_max=max((abs(r["radius_error_m"]) for r in found), default=None),
               first_range_m_min=min((r["first_range_m"] for r in found), default=None))
    return out


def _estimation(runner: Runner, sup: Supervisor) -> dict | None:
    """The supervisor's estimate-against-truth errors and the estimator's fault count."""
    errors = sup.estimation()
    if errors is None:
        return None
    node = runner.nodes.get("estimator")
    if node is not None:
        faults = node.estimator.counters["faults"]
    else:
        faults = layout.status_number(sup.status_value(topics.ESTIMATOR_STATUS, "faults"))
    return dict(errors, faults=int(faults) if faults is not None else None)


def _write_outputs(options: RunOptions, summary: dict, bag_dir: Path, world, alpha: float, log) -> dict:
    """summary.json, then the plots from the bag (the live summary has the metrics a report of
    the bag would compute, and those a bag cannot know) and, with ``video``, run.mp4, run.gif and
    run.png rendered from the bag (stack.video), then summary.json with their names."""
    out = options.out
    summary["bag"] = str(bag_dir) if options.record else None
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    summary["plots"], summary["skipped_messages"] = [], None    # None: the bag not read (no plots)
    if options.record and options.plots:
        summary["plots"], summary["skipped_messages"] = report.plot_bag(bag_dir, world, out, alpha)
        if summary["skipped_messages"]:
            log(f"  {report.skipped_line(summary['skipped_messages'])}")
    summary["video"] = _video(options, bag_dir, world, log) if options.video else None
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    log(_table(summary))
    return summary


def _video(options: RunOptions, bag_dir: Path, world, log) -> dict:
    """The video of the run, rendered from its bag after the run (nothing drawn while it runs)."""
    if not options.record:
        log("video: none, since it is drawn from the run's bag and --no-bag recorded none")
        return {"files": [], "note": "no bag (--no-bag)"}
    try:
        result = video.write_video(bag_dir, options.out, world=world, goal_tolerance=options.goal_tolerance, log=log)
    except (video.VideoError, bag.BagError) as exc:
        log(f"video: none: {exc}")
        return {"files": [], "note": str(exc)}
    return {"files": [str(f) for f in result.files], "frames": result.frames, "fps": result.fps,
            "render_wall_s": round(result.wall_s, 2), "robot": result.robot, "note": result.note}


def _table(summary: dict) -> str:
    rows = [("reached goal", summary["reached_goal"]), ("final distance (m)", summary["final_distance_m"]),
            ("min clearance (m)", summary["min_clearance_m"]), ("obstacle contacts", summary["obstacle_contacts"]),
            ("fell", summary["fell"]), ("sim time (s)", summary["sim_time_s"]),
            ("wall time (s)", summary["wall_time_s"]), ("real-time factor", summary["realtime_factor"]),
            ("tracking RMS (m)", summary["tracking_rms_m"]), ("CPU s per sim s / compute", summary["cpu_over_compute"])]
    est = summary.get("estimation")
    if est:
        rows += [("estimate: position error RMS / final (m)",
                  f"{est['position_error_m']['rms']:.4f} / {est['position_error_m']['final']:.4f}"),
                 ("estimate: velocity / height error RMS", f"{est['velocity_error_m_s']['rms']:.4f} m/s / "
                                                           f"{est['height_error_m']['rms']:.4f} m"),
                 ("estimate: tilt error RMS (deg)", f"{est['tilt_error_deg']['rms']:.3f}")]
    per = summary.get("perception")
    if per and per.get("scans"):
        rows.append(("lidar: obstacles mapped / true / phantoms",
                     f"{per['mapped']} / {len(per['obstacles'])} / {per['phantom_count']}"
                     f" (every true one held: {per['holds_all']})"))
        rows.append(("lidar: first mapped at (m, nearest)", per["first_range_m_min"]))
        rows.append(("lidar: mapper ms per scan median / p99", f"{per['scan_ms_median']:.2f} / {per['scan_ms_p99']:.2f}"))
    turn = summary.get("room_to_turn")
    if turn and turn["tight_rings"]:
        rows.append(("rings too tight for max_speed (slowed paths)",
                     ", ".join(f"{r['ring']}: {r['head_on_speed_m_s']:.2f} m/s" for r in turn["tight_rings"][:5])
                     + (f" and {len(turn['tight_rings']) - 5} more" if len(turn["tight_rings"]) > 5 else "")
                     + f" ({turn['ring_limited_paths']})"))
    for key, t in summary["timings"].items():
        if t.get("median") is not None:
            rows.append((f"{key} median / p95 / max", f"{t['median']:.2f} / {t['p95']:.2f} / {t['max']:.2f}"))
    width = max(len(r[0]) for r in rows)
    return "\n".join(["", f"  {'summary':<{width}}  {summary['scenario']} ({summary['stop_reason']})"]
                     + [f"  {k:<{width}}  {v}" for k, v in rows])
