"""mujoco_bridge_node: the MuJoCo Go1 behind ROS 2 (stands in for Gazebo and the driver).

Two ways to be driven:

- **external controller** (``ros2 run ... mujoco_bridge_node``): the sensors go out on
  /imu, /joint_states and /foot_contacts every control tick, the truth on
  /ground_truth/odom (and on /odom with ``state_source`` ground_truth; else a
  state_estimator_node publishes /odom), and /joint_command (q*, qd*,
  tau_ff per named joint) and /joint_gains come back. Lockstep: physics advances one tick
  when the command for the current tick has arrived. Realtime: a tick steps when its
  command has arrived; a command later than ``late_command_hold`` holds the last one, as
  a motor driver does (damping after ``command_timeout``), and simulated time slows while
  it waits.
- **control loop** (the stack's bringup, ``control_loop_node``): a controller object is
  called every tick in this process (:class:`mujoco_bridge.loop.ControlLoop`), after the
  state estimator (when one is given) made its state from the sensors; the state topics
  go out at ``publish_rate`` for the outside (RViz, bags, the planners), /odom being the
  state the controllers used.

Both publish /clock, /obstacles/markers and /bridge/status, and with ``lidar`` true the
trunk lidar's sensor_msgs/LaserScan on /scan (frame ``lidar``; mujoco_bridge.lidar) at
``lidar_rate`` of sim time, taken at the first control tick at or after each multiple of
1 / lidar_rate and stamped with its physics time.
"""

from __future__ import annotations

import math
import os
import sys
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import WrenchStamped
from nav_msgs.msg import Odometry
from rclpy.clock import Clock, ClockType
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import Imu, JointState, LaserScan
from visualization_msgs.msg import MarkerArray

from legged_density_planner.common import robot, scenario
from legged_density_planner.common.interfaces import MpcFeed, TickController, TickEstimator
from legged_density_planner.common.lidar import LidarSpec
from legged_density_planner.ros import codec as ros_codec, params, topics
from legged_density_planner.ros.cdr import stamped_seconds
from legged_density_planner.ros.inputs import InputRefusals, check_frame, check_numbers, check_stamp
from legged_density_planner.ros.node import StackNode
from legged_density_planner.ros.qos import LATCHED, RELIABLE
from legged_density_planner.ros.spin import run_node
from mujoco_bridge.lidar import SimLidar
from mujoco_bridge.loop import CommandWatchdog, ControlLoop, RealtimePacer
from mujoco_bridge.model import load_settings
from mujoco_bridge.mpc_client import TopicMpcFeed
from mujoco_bridge.sensors import SensorNoise
from mujoco_bridge.sim import CommandError, DriverSettings, Go1Sim, command_from_named, per_joint


def _gains_ok(value) -> str | None:
    try:
        per_joint("gain", value)
    except ValueError as exc:
        return str(exc)
    return None


SPECS = [
    params.Spec("mode", "lockstep", "lockstep: physics waits for each tick's command; realtime: wall clock",
                choices=("lockstep", "realtime"), read_only=True),
    params.Spec("scenario", "", "scenario name or YAML path (obstacles, start pose)",
                check=scenario.scenario_problem, read_only=True),
    params.Spec("start_from_scenario", True, "start at the scenario's start pose", read_only=True),
    params.Spec("initial_pose", [0.0, 0.0, 0.0], "x, y, yaw of the base at start (without a scenario start)",
                check=lambda v: None if len(v) == 3 else "needs 3 values (x, y, yaw)", read_only=True),
    params.Spec("physics_rate", 1000.0, "physics steps per second", 100.0, 10000.0, read_only=True),
    params.Spec("control_rate", 500.0, "control ticks per second", 10.0, 2000.0, read_only=True),
    params.Spec("clock_rate", 50.0, "/clock per sim second: every round(control_rate / clock_rate)-th tick "
                "(0: every tick)", 0.0, 2000.0, read_only=True),
    params.Spec("publish_rate", 100.0, "control loop in this process: /joint_states, /odom, /foot_contacts, "
                "/joint_command per sim second for the outside, every round(control_rate / publish_rate)-th "
                "tick (an external controller gets every tick)", 1.0, 2000.0, read_only=True),
    params.Spec("state_source", "estimated", "what /odom is: estimated (a state estimator publishes it: the "
                "control loop's, or state_estimator_node) or ground_truth (this bridge publishes the "
                "simulator's truth on /odom too); the truth is always on /ground_truth/odom",
                choices=("estimated", "ground_truth"), read_only=True),
    params.Spec("imu_gyro_noise_density", 2.4e-4, "IMU gyro white noise, rad/s/sqrt(Hz)", 0.0, 1.0, read_only=True),
    params.Spec("imu_accel_noise_density", 1.7e-3, "IMU accelerometer white noise, m/s^2/sqrt(Hz)", 0.0, 10.0,
                read_only=True),
    params.Spec("imu_gyro_bias", [0.001, -0.001, 0.0005], "IMU gyro bias, rad/s (x, y, z in the IMU frame)",
                check=params.vector3_problem, read_only=True),
    params.Spec("imu_accel_bias", [0.02, -0.02, 0.01], "IMU accelerometer bias, m/s^2 (x, y, z)",
                check=params.vector3_problem, read_only=True),
    params.Spec("imu_orientation_noise", 0.001, "IMU attitude white noise per axis, rad", 0.0, 0.5, read_only=True),
    params.Spec("encoder_position_noise", 0.0, "joint encoder position white noise, rad", 0.0, 0.5, read_only=True),
    params.Spec("encoder_velocity_noise", 0.0, "joint encoder velocity white noise, rad/s", 0.0, 10.0,
                read_only=True),
    params.Spec("sensor_seed", 0, "seed of the sensor noise (a lockstep run is repeatable)", 0, 2 ** 31 - 1,
                read_only=True),
    params.Spec("lidar", False, "simulate the trunk lidar: sensor_msgs/LaserScan on /scan (frame lidar) at "
                "lidar_rate of sim time, at the first control tick at or after each multiple of 1 / lidar_rate",
                read_only=True),
    *params.lidar_specs(),
    params.Spec("lidar_seed", 0, "seed of the lidar's range noise (its own generator: the IMU's noise is the "
                "same with the lidar on or off)", 0, 2 ** 31 - 1, read_only=True),
    params.Spec("kp", [40.0, 40.0, 40.0], "PD stiffness (1, 3 or 12 values)", check=_gains_ok),
    params.Spec("kd", [1.0, 1.0, 1.0], "PD damping (1, 3 or 12 values)", check=_gains_ok),
    params.Spec("damping_kd", 2.0, "damping-mode gain", 0.0, 50.0),
    params.Spec("command_timeout", 0.1, "sim seconds without a command before damping mode", 0.001, 10.0),
    params.Spec("lockstep_timeout", 2.0, "wall seconds to wait for a tick's command (or MPC update)",
                0.01, 600.0),
    params.Spec("mpc_lost_after", 2, "lockstep, control loop in this process: lockstep_timeouts without an MPC "
                "update before the MPC is given up on (safe stand until it answers again)", 1, 1000),
    params.Spec("late_command_hold", 0.02, "realtime, external controller: wall seconds a tick waits for "
                "its command before it steps with the last one", 0.0, 1.0),
    params.Spec("max_catch_up", 5, "realtime: ticks stepped at once to catch up with the wall clock; a "
                "larger backlog is dropped (simulated time slows)", 1, 1000),
    params.Spec("start_after_nodes", [""], "the clock starts only once these nodes (e.g. the bag recorder) "
                "are matched on every state topic ([] or ['']: do not wait)", read_only=True),
    params.Spec("start_after_any", [""], "the clock starts only once each of these nodes (a multi-process "
                "run's other processes) is matched on one of the state topics or /ground_truth/odom ([] or "
                "['']: do not wait)", read_only=True),
    params.Spec("start_timeout", 30.0, "wall seconds to wait for start_after_nodes and start_after_any before "
                "starting anyway", 0.1, 600.0, read_only=True),
    params.Spec("fall_height", 0.12, "base height below which the robot has fallen", 0.0, 1.0),
    params.Spec("fall_tilt_deg", 60.0, "trunk tilt past which the robot has fallen", 1.0, 180.0),
    params.Spec("status_rate", 2.0, "status messages per wall second", 0.1, 100.0),
    params.Spec("viewer", False, "open MuJoCo's passive viewer (needs a display)", read_only=True),
]


WRENCH_MAX_AGE = 1.0    # s of sim time: an older push is refused
MIN_TICK_PERIOD_S = 0.002       # s: the shortest period of a stepping timer (rclpy timers, a 500 Hz loop)
ANNOUNCE_PERIOD = 0.05  # wall s: the state at t = 0 goes out again this often until the clock starts
GRAPH_POLL_PERIOD = 0.02  # wall s between two looks at the graph while the clock stands at t = 0


class MujocoBridgeNode(StackNode):
    """The driver node. ``controller`` (and ``mpc``, or ``remote_mpc`` for an NMPC node in
    another process) make it the control loop; without, it serves an external controller."""

    def __init__(self, controller: TickController | None = None, mpc: MpcFeed | None = None,
                 remote_mpc: bool = False, estimator: TickEstimator | None = None, **kwargs):
        super().__init__("mujoco_bridge", **kwargs)
        self.specs = SPECS
        p = params.declare(self, self.specs)
        params.install_validator(self, self.specs, self._on_parameters)
        self.mode = p["mode"]
        self.state_source = p["state_source"]
        self.world = scenario.load_scenario(p["scenario"]) if p["scenario"] else None
        self.sim = self._make_sim(p)
        self.lidar_spec, self.lidar = self._make_lidar(p)
        control_dt = self.sim.settings.control_dt
        self._tick_period = max(control_dt, MIN_TICK_PERIOD_S)     # s of wall: the stepping timers'
        self.ticks_per_clock = max(1, round(p["control_rate"] / p["clock_rate"])) if p["clock_rate"] > 0 else 1
        self.lockstep_timeout = p["lockstep_timeout"]
        self.late_command_hold = p["late_command_hold"]
        self.counters = {"lockstep_timeouts": 0, "held_ticks": 0, "mpc_wait_timeouts": 0, "stale_commands": 0,
                         "wrenches": 0, "mpc_lost": 0}
        self.refusals = InputRefusals(self, self.publish_status)
        self.mpc_lost_after = p["mpc_lost_after"]
        self._mpc_waits = 0
        self.last_reject_reason = ""
        self.got_first_command = False
        self._reported_lowered = False
        self._free_run_timer = None     # lockstep: steps at the wall clock's pace while free-running
        self.start_after_nodes = {n for n in p["start_after_nodes"] if n}
        self.start_after_any = {n for n in p["start_after_any"] if n}
        self.start_timeout = p["start_timeout"]
        self._created_wall = time.monotonic()
        self._graph_polled = -math.inf  # wall s of the last look at the graph before the start
        self.started = False        # the clock may leave t = 0 (see _ready_to_start)
        self.pacer = RealtimePacer(control_dt, max_catch_up=p["max_catch_up"])
        self.watchdog = CommandWatchdog(self.lockstep_timeout, time.monotonic())
        self._rtf_window = (time.monotonic(), self.sim.time)
        self.realtime_factor = 0.0
        self._lock = threading.RLock()      # the loop thread (realtime) against executor callbacks
        self._thread = None
        self._running = False

        self._make_interfaces(p, controller, mpc, remote_mpc, estimator)
        self.create_timer(1.0 / p["status_rate"], self.publish_status, clock=self.wall)
        self._setup_viewer(p)

        self.pub_markers.publish(ros_codec.cylinder_markers(
            self.sim.time, [(c.x, c.y, c.radius) for c in self.sim.obstacles],
            height=load_settings()["scene"]["obstacle_height"]))
        self._publish_state()
        self._lidar_tick()          # the scan of t = 0
        self._first_matched = [pub.get_subscription_count() for pub in self._state_pubs]
        self.get_logger().info(
            f"Go1 ready in {self.mode} mode, {'control loop in process' if self.loop else 'external controller'}: "
            f"{p['physics_rate']:.0f} Hz physics, {p['control_rate']:.0f} Hz control, "
            f"/clock at {p['control_rate'] / self.ticks_per_clock:g} Hz, "
            f"{len(self.sim.obstacles)} obstacles, scenario {self.world.name if self.world else 'none'}"
            + (f", lidar {self.lidar_spec.beams} beams at {self.lidar_spec.rate:g} Hz on {self.pub_scan.topic_name}"
               if self.lidar is not None else ""))

    def _make_interfaces(self, p, controller, mpc, remote_mpc, estimator) -> None:
        """Publishers, and the control loop in process (with ``controller``) or the
        subscriptions and timers of an external controller."""
        control_dt = self.sim.settings.control_dt
        self.pub_clock = self.create_publisher(ClockMsg, topics.CLOCK, RELIABLE)
        self.pub_joints = self.create_publisher(JointState, topics.JOINT_STATES, RELIABLE)
        self.pub_odom = self.create_publisher(Odometry, topics.ODOM, RELIABLE)
        self.pub_truth = self.create_publisher(Odometry, topics.GROUND_TRUTH_ODOM, RELIABLE)
        self.pub_imu = self.create_publisher(Imu, topics.IMU, RELIABLE)
        self.pub_contacts = self.create_publisher(JointState, topics.FOOT_CONTACTS, RELIABLE)
        self.pub_markers = self.create_publisher(MarkerArray, topics.OBSTACLE_MARKERS, LATCHED)
        self.pub_status = self.create_publisher(DiagnosticArray, topics.BRIDGE_STATUS, RELIABLE)
        self.create_subscription(WrenchStamped, topics.BASE_WRENCH, self._on_wrench, RELIABLE)
        self.pub_scan = self.create_publisher(LaserScan, topics.SCAN, RELIABLE) if self.lidar is not None else None
        self._next_scan = 0.0       # s of sim time: the next scan is due at the first tick at or after it
        self.scans_published = 0
        self._state_pubs = (self.pub_clock, self.pub_joints, self.pub_odom, self.pub_contacts, self.pub_imu)
        self._imu_variances = self.sim.sensors.noise.imu_variances(control_dt)

        self.loop = None
        if controller is not None:
            if remote_mpc:
                mpc = TopicMpcFeed(self, self._publish_loop_state, retry_after=control_dt, refusals=self.refusals,
                                   robot_state=lambda: self.loop.state if self.loop is not None else None,
                                   now=lambda: stamped_seconds(self.sim.time))
            self.loop = ControlLoop(self.sim, controller, mpc,
                                    estimator if self.state_source == "estimated" else None)
            self.publish_every = max(1, round(p["control_rate"] / p["publish_rate"]))
            self.pub_command = self.create_publisher(JointState, topics.JOINT_COMMAND, RELIABLE)
            self.pub_gains = self.create_publisher(JointState, topics.JOINT_GAINS, LATCHED)
            self._published_gains = None
            self._published_tick = -1
        else:
            self.publish_every = 1
            self.create_subscription(JointState, topics.JOINT_COMMAND, self._on_command, RELIABLE)
            self.create_subscription(JointState, topics.JOINT_GAINS, self._on_gains, LATCHED)
            self._last_step_wall = time.monotonic()
        self._waiting_since = None

        self.wall = Clock(clock_type=ClockType.STEADY_TIME)
        if self.loop is None:
            if self.mode == "realtime":
                self.create_timer(self._tick_period, self._realtime_tick, clock=self.wall)
            else:
                self.create_timer(0.05, self._lockstep_watchdog, clock=self.wall)

    def _make_sim(self, p) -> Go1Sim:
        settings = DriverSettings(
            physics_dt=1.0 / p["physics_rate"], control_dt=1.0 / p["control_rate"],
            kp=p["kp"], kd=p["kd"], damping_kd=p["damping_kd"],
            command_timeout=p["command_timeout"], fall_height=p["fall_height"],
            fall_tilt=math.radians(p["fall_tilt_deg"]))
        noise = SensorNoise(gyro_noise_density=p["imu_gyro_noise_density"],
                            accel_noise_density=p["imu_accel_noise_density"], gyro_bias=p["imu_gyro_bias"],
                            accel_bias=p["imu_accel_bias"], orientation_noise=p["imu_orientation_noise"],
                            joint_position_noise=p["encoder_position_noise"],
                            joint_velocity_noise=p["encoder_velocity_noise"], seed=p["sensor_seed"])
        sim = Go1Sim(self.world.obstacles if self.world else (), settings, sensor_noise=noise)
        x, y, yaw = p["initial_pose"]
        if self.world is not None and p["start_from_scenario"]:
            x, y, yaw = self.world.start.x, self.world.start.y, self.world.start.yaw
        height, _ = robot.nominal_stand()
        sim.reset([x, y, height], yaw)
        return sim

    def _make_lidar(self, p) -> tuple[LidarSpec | None, SimLidar | None]:
        """(spec, simulated lidar) with ``lidar`` true, else (None, None). The lidar parameters
        are checked together either way (lidar_range_max > lidar_range_min)."""
        try:
            spec = LidarSpec.from_values(p)
        except ValueError as exc:
            raise params.ParameterError(f"parameter {exc}") from exc
        if not p["lidar"]:
            return None, None
        return spec, SimLidar(self.sim.model, spec, p["lidar_seed"])

    def _setup_viewer(self, p) -> None:
        """MuJoCo's passive viewer where asked and a display exists (videos of a run are drawn
        after it, from its bag: legged_density_planner.stack.video)."""
        self.viewer = None
        if p["viewer"]:
            if os.environ.get("DISPLAY"):
                import mujoco.viewer

                self.viewer = mujoco.viewer.launch_passive(self.sim.model, self.sim.data)
            else:
                self.get_logger().warning("viewer requested but there is no DISPLAY; running headless")

    # ---- parameters at run time ------------------------------------------------------
    def _on_parameters(self, changes: dict) -> str | None:
        if "kp" in changes or "kd" in changes:
            with self._lock:
                self.sim.set_gains(changes.get("kp", self.sim.kp), changes.get("kd", self.sim.kd))
        return None

    # ---- a push on the trunk (fault injection, like Gazebo's wrench plugin) -------------------
    def _on_wrench(self, msg: WrenchStamped) -> None:
        """A world-frame push on the trunk, held until the next one: refused (counted, the
        current push kept) unless finite, at most 1e4 N / N m, in the world or odom frame
        and stamped (0: unset) within WRENCH_MAX_AGE of the sim time."""
        f, m = msg.wrench.force, msg.wrench.torque
        try:
            check_numbers(msg)
            check_frame("header.frame_id", msg.header.frame_id, ("", "world", ros_codec.ODOM_FRAME))
            stamp = ros_codec.from_time(msg.header.stamp)
            if stamp != 0.0:
                check_stamp("header.stamp", stamp, stamped_seconds(self.sim.time), WRENCH_MAX_AGE,
                            ros_codec.STATE_MAX_AHEAD)
            with self._lock:
                self.sim.apply_base_wrench((f.x, f.y, f.z), (m.x, m.y, m.z))
        except ValueError as exc:
            self.last_reject_reason = f"base wrench: {exc}"
            self.refusals.refuse(topics.BASE_WRENCH, str(exc))
            return
        self.counters["wrenches"] += 1
        self.get_logger().info(f"base wrench at t = {self.sim.time:.3f} s: force ({f.x:g}, {f.y:g}, {f.z:g}) N")

    # ---- an external controller's inputs --------------------------------------------------
    def _refuse_command(self, topic: str, reason: str) -> None:
        self.sim.reject_command()
        self.last_reject_reason = reason
        self.refusals.refuse(topic, reason)

    def _on_command(self, msg: JointState) -> None:
        """An external controller's command: refused (counted, last good command kept, the
        watchdog not fed) when its names, lengths, numbers or limits are wrong, its frame is
        not the joints', or its stamp is older than command_timeout or ahead of this tick."""
        try:     # command_from_named checks the names, lengths, numbers and limits
            check_frame("header.frame_id", msg.header.frame_id, ("", ros_codec.BASE_FRAME))
            stamp = ros_codec.from_time(msg.header.stamp)
            now = stamped_seconds(self.sim.time)
            if stamp < now - self.sim.settings.command_timeout:
                self.counters["stale_commands"] += 1
                raise CommandError(f"stale command: stamp {stamp:.6f} s is older than command_timeout = "
                                   f"{self.sim.settings.command_timeout:g} s (sim time {now:.6f} s)")
            check_stamp("header.stamp", stamp, now, self.sim.settings.command_timeout, 1e-6)
            cmd = command_from_named(msg.name, msg.position, msg.velocity, msg.effort, stamp)
        except (ValueError, KeyError) as exc:
            self._refuse_command(topics.JOINT_COMMAND, str(exc))
            return
        self.sim.set_command(cmd)
        self.got_first_command = True
        if self.free_running:
            self._stop_free_run()
            self.get_logger().info("commands are back: lockstep resumed")
        if self.mode == "lockstep" and cmd.stamp >= self.sim.time - 1e-9 and self._ready_to_start():
            self._advance()
        elif self.mode == "realtime" and self._command_for_current_tick():
            self._realtime_tick()

    def _on_gains(self, msg: JointState) -> None:
        try:
            check_numbers(msg, max_sequence=robot.NUM_JOINTS)
            check_frame("header.frame_id", msg.header.frame_id, ("", ros_codec.BASE_FRAME))
            kp, kd = ros_codec.named_values(msg, robot.JOINT_NAMES, fields=("position", "velocity"), optional=())
            self.sim.set_gains(kp, kd)
        except (KeyError, ValueError) as exc:
            self._refuse_command(topics.JOINT_GAINS, f"gains: {exc}")

    def _command_for_current_tick(self) -> bool:
        c = self.sim.command
        return c is not None and c.stamp >= self.sim.time - 1e-9

    # ---- stepping with an external controller ---------------------------------------------
    def _advance(self) -> None:
        was_fallen, was_damping = self.sim.fallen, self.sim.damping_mode
        state = self.sim.step_control()
        self._last_step_wall = time.monotonic()
        self.watchdog.progress(self._last_step_wall)
        self._after_step(state)
        self._publish_state(state)
        self._lidar_tick()
        self._report_transitions(was_fallen, was_damping)

    def _after_step(self, state) -> None:
        if self.viewer is not None and self.viewer.is_running():
            self.viewer.sync()

    def _report_transitions(self, was_fallen: bool, was_damping: bool) -> None:
        if self.sim.damping_mode and not was_damping and self.got_first_command:
            c = self.sim.command
            self.get_logger().error(
                f"damping mode at t = {self.sim.time:.3f} s: the last command (stamp "
                f"{c.stamp if c else float('nan'):.3f} s) is older than command_timeout = "
                f"{self.sim.settings.command_timeout} s")
            self.publish_status()       # at once: a supervisor tells the damping's lowering from a fall by it
        if self.sim.lowered and not self._reported_lowered:
            self._reported_lowered = True
            self.get_logger().error(f"laid down by the damping mode at t = {self.sim.time:.3f} s (upright: not a fall)")
            self.publish_status()
        if self.sim.fallen and not was_fallen:
            self.get_logger().error(f"fall detected at t = {self.sim.time:.3f} s")
            self.publish_status()

    def _ready_to_start(self) -> bool:
        """Whether the clock may leave t = 0: every subscription the graph knows on the state
        topics is matched, every node of ``start_after_nodes`` (the bag recorder of a
        multi-process run, say) has one on each, and every node of ``start_after_any`` (the
        other processes: their nodes on /clock, the supervisor's reader of the truth) one on any
        of them or on /ground_truth/odom. Then tick 0 goes out once more, so that a recorder
        started first has the run from t = 0."""
        if self.started:
            return True
        # the realtime loop asks at every tick until the start, a graph query per state topic each
        # time, CPU taken from the processes still starting beside it (README "Where this differs");
        # so at most one look per GRAPH_POLL_PERIOD
        now = time.monotonic()
        if now - self._graph_polled < GRAPH_POLL_PERIOD:
            return False
        self._graph_polled = now
        waiting, heard = set(), set()
        for pub in self._state_pubs + ((self.pub_truth,) if self.start_after_any else ()):
            infos = self.get_subscriptions_info_by_topic(pub.topic_name)
            subscribed = {i.node_name for i in infos}
            heard |= subscribed
            if pub is not self.pub_truth:
                waiting |= self.start_after_nodes - subscribed
            if pub.get_subscription_count() < len(infos):   # known, not matched yet
                waiting.add(pub.topic_name)
        waiting |= self.start_after_any - heard
        if waiting and now - self._created_wall < self.start_timeout:
            return False
        if waiting:
            self.get_logger().error(f"starting without {', '.join(sorted(waiting))}: not matched within "
                                    f"start_timeout = {self.start_timeout} s")
        self.started = True
        # tick 0 once more for the nodes waited for (a writer that has matched a reader in another
        # process may not yet be matched by it) and for subscribers matched since it went out
        if self.start_after_nodes or self.start_after_any or any(pub.get_subscription_count() > n
                                         for pub, n in zip(self._state_pubs, self._first_matched)):
            self._publish_state()
        return True

    def _waiting_to_start(self, now: float) -> bool:
        """Until the first command (and ``start_after_nodes``) the clock stands at t = 0 and
        that state is re-announced for late subscribers. When the clock starts here, the wait
        for a tick's command counts from now (the watchdog had counted from the node's creation:
        a start later than lockstep_timeout free-ran at once), and a command for tick 0 that came
        while it stood is stepped."""
        if self.got_first_command:
            was_started = self.started
            if self._ready_to_start():
                if not was_started:
                    self.watchdog.progress(now)
                    if self.mode == "lockstep" and self.loop is None and self._command_for_current_tick():
                        self._advance()
                return False
        self.pacer.start(now, self.sim.time)
        if now - self._last_step_wall >= ANNOUNCE_PERIOD:
            self._last_step_wall = now
            self._publish_state()
        return True

    def _lockstep_watchdog(self) -> None:
        """Before the first command: wait. Later: never wait silently forever."""
        now = time.monotonic()
        if self._waiting_to_start(now):
            return
        if not self.free_running and self.watchdog.expired(now):
            self.counters["lockstep_timeouts"] += 1
            self.pacer.start(now, self.sim.time)
            # a timer at the control rate: at this watchdog's 0.05 s period each call found more
            # ticks due than max_catch_up and stepped one (at 500 Hz, sim time at 1/25 of the wall's)
            self._free_run_timer = self.create_timer(self._tick_period, self._free_run_tick, clock=self.wall)
            self.get_logger().error(
                f"no command for tick t = {self.sim.time:.3f} s within {self.lockstep_timeout} s wall: "
                "free-running (damping mode after command_timeout) until commands return")
            self.publish_status()

    def _free_run_tick(self) -> None:
        if self.free_running:
            self._realtime_steps(time.monotonic(), hold=True)

    @property
    def free_running(self) -> bool:
        """Lockstep without commands for lockstep_timeout: stepping at the wall clock's pace."""
        return self._free_run_timer is not None

    def _stop_free_run(self) -> None:
        if self._free_run_timer is not None:
            self.destroy_timer(self._free_run_timer)
            self._free_run_timer = None

    def _realtime_tick(self) -> None:
        """The clock starts with the first command: the controllers are up before the robot moves."""
        now = time.monotonic()
        if not self._waiting_to_start(now):
            self._realtime_steps(now, hold=False)

    def _realtime_steps(self, now: float, hold: bool) -> None:
        """The ticks the wall clock asks for. A tick whose command has not come waits (simulated
        time slows) for up to ``late_command_hold``, then steps with the last command (held)."""
        dt = self.sim.settings.control_dt
        for _ in range(self.pacer.ticks_due(now, self.sim.time)):
            if not (hold or self._command_for_current_tick()):
                if self._waiting_since is None:
                    self._waiting_since = now
                if now - self._waiting_since < self.late_command_hold:
                    self.pacer.start(now - dt, self.sim.time)   # still due, and the clock waits with it
                    return
                self.counters["held_ticks"] += 1
            self._waiting_since = None
            self._advance()

    # ---- the control loop in this process ---------------------------------------------------
    def step_lockstep(self, max_ticks: int | None = None) -> int:
        """Lockstep, control loop in this process: step up to the next /clock tick (published
        last), or ``max_ticks``, and return the ticks stepped; 0 when it waits (to start, or
        for a remote MPC)."""
        if not self.started:    # the first time ready, tick 0 is left to the subscribers first
            self._ready_to_start()
            return 0
        stepped = 0
        with self._lock:
            while True:
                if not self._loop_tick(wait_for_mpc=True):
                    self._check_mpc_wait()
                    break
                stepped += 1
                if self.at_clock_tick() or stepped == max_ticks:
                    break
        if stepped:
            self.watchdog.progress(time.monotonic())
            self._mpc_waits = 0
        return stepped

    def _check_mpc_wait(self) -> None:
        now = time.monotonic()
        if self.watchdog.expired(now):
            self.counters["mpc_wait_timeouts"] += 1
            self.watchdog.progress(now)
            self._mpc_waits += 1       # lockstep timeouts while waiting for this tick's update
            answered = self.loop.mpc is not None and self.loop.mpc.latest() is not None   # one that never did is not lost
            if answered and self._mpc_waits >= self.mpc_lost_after:
                self.loop.mpc_lost_at(f"no MPC update within {self.mpc_lost_after} x {self.lockstep_timeout} s wall")
                self.counters["mpc_lost"] += 1
                self.get_logger().error(f"MPC lost at t = {self.sim.time:.3f} s: safe stand, lockstep goes on "
                                        "without it until it answers again")
                self.publish_status()
                return
            self.get_logger().error(f"no MPC update for t = {self.sim.time:.3f} s within {self.lockstep_timeout} s "
                                    "wall: the state goes out again")
            self._publish_state(self.loop.state, clock=False)

    def _loop_tick(self, wait_for_mpc: bool) -> bool:
        was_fallen, was_damping, was_lost = self.sim.fallen, self.sim.damping_mode, self.loop.mpc_lost
        if not self.loop.tick(wait_for_mpc):
            return False
        if was_lost and not self.loop.mpc_lost:
            self.get_logger().info(f"the MPC answers again at t = {self.sim.time:.3f} s: walking on, lockstep "
                                   "waits for it again")
        self.got_first_command = True
        self._after_step(self.loop.state)
        self._publish_loop_tick()
        self._lidar_tick()
        self._report_transitions(was_fallen, was_damping)
        return True

    def at_clock_tick(self) -> bool:
        """Whether the current tick is one that /clock goes out at."""
        return self._tick_index() % self.ticks_per_clock == 0

    def _tick_index(self) -> int:
        return round(self.sim.time / self.sim.settings.control_dt)

    def _publish_loop_tick(self) -> None:
        k = self._tick_index()
        if k % self.ticks_per_clock == 0:
            self.pub_clock.publish(ClockMsg(clock=ros_codec.to_time(self.sim.time)))
        if k % self.publish_every == 0:
            self._publish_loop_state()

    def _publish_loop_state(self) -> None:
        """The loop's current state (and last command) for the outside, once per tick."""
        k = self._tick_index()
        if k == self._published_tick:
            return
        self._published_tick = k
        self._publish_state(self.loop.state, clock=False)
        cmd = self.loop.command
        if cmd is not None:
            # stamped with the state it answers (as an external controller stamps it)
            self.pub_command.publish(ros_codec.joint_state_bytes(self.loop.command_time, cmd.q, cmd.qd, cmd.tau))
            gains = (tuple(cmd.kp), tuple(cmd.kd))
            if gains != self._published_gains:
                self._published_gains = gains
                self.pub_gains.publish(ros_codec.joint_gains(cmd.kp, cmd.kd))

    def start_realtime(self) -> None:
        """Realtime, control loop in this process: step in a thread of its own against the wall
        clock (the executor's thread serves the topics meanwhile)."""
        if self.loop is None or self.mode != "realtime" or self._thread is not None:
            return
        self._running = True
        sys.setswitchinterval(0.0005)   # the loop thread gets the interpreter back within half a ms
        self._thread = threading.Thread(target=self._realtime_loop, name="control_loop", daemon=True)
        self._thread.start()

    def _realtime_loop(self) -> None:
        dt = self.sim.settings.control_dt
        started = False
        announced = -math.inf
        while self._running:
            now = time.monotonic()
            with self._lock:
                if not started:
                    # the clock starts with the first MPC output (and the recorder, if named)
                    started = self._ready_to_start() and self._loop_tick(wait_for_mpc=False)
                    if not started and now - announced >= ANNOUNCE_PERIOD:
                        # tick 0 again for an NMPC in another process that matched after it went out
                        # (or whose answer came before this node matched it): it answers a tick it
                        # has solved once more; without this the clock stood at t = 0 for ever
                        announced = now
                        self._publish_state(self.loop.state, clock=False)
                    self.pacer.start(now, self.sim.time)
                else:
                    for _ in range(self.pacer.ticks_due(now, self.sim.time)):
                        if not self._loop_tick(wait_for_mpc=False):
                            break
            wake = self.pacer.next_due(self.sim.time) if started else now + dt
            time.sleep(max(0.0, wake - time.monotonic()))

    def stop_realtime(self) -> None:
        self._running = False
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None

    # ---- outputs --------------------------------------------------------------------
    def _publish_state(self, st=None, clock: bool = True) -> None:
        st = self.sim.state() if st is None else st
        t = st.time
        if clock and round(t / self.sim.settings.control_dt) % self.ticks_per_clock == 0:
            self.pub_clock.publish(ClockMsg(clock=ros_codec.to_time(t)))
        sensed = st.sensors
        # CDR bytes (ros.codec *_bytes): the messages of every publish tick and NMPC update,
        # without a Python object per field
        self.pub_joints.publish(ros_codec.joint_state_bytes(t, sensed.q, sensed.dq, st.tau))
        truth = ros_codec.odometry_bytes(t, st.base_pos, st.base_quat, st.base_lin_vel_body, st.base_ang_vel)
        odom = self._odom(st, truth)
        if odom is not None:
            self.pub_odom.publish(odom)
        self.pub_truth.publish(truth)
        self.pub_contacts.publish(ros_codec.foot_contacts_bytes(t, st.foot_contact, st.foot_force))
        self.pub_imu.publish(ros_codec.imu_bytes(sensed.imu, self._imu_variances))

    def _lidar_tick(self) -> None:
        """With the lidar on: a scan at the first control tick at or after each multiple of
        1 / lidar_rate of physics time (40 Hz at 500 Hz control: 12 or 13 ticks apart, the
        stamps 0, 0.026, 0.05, 0.076, 0.1, ... s), stamped with the physics time it was taken at."""
        if self.lidar is None:
            return
        t = self.sim.time
        if t < self._next_scan - 1e-9:
            return
        ranges = self.lidar.scan(self.sim.data)
        rate = self.lidar_spec.rate
        self._next_scan = (math.floor(t * rate + 1e-9) + 1) / rate
        self.pub_scan.publish(ros_codec.laser_scan(t, self.lidar_spec, ranges))
        self.scans_published += 1

    def _odom(self, st, truth):
        """/odom: the state the control loop's controllers use (its estimate, or the truth without
        an estimator); for an external controller, the truth only with state_source ground_truth."""
        if self.loop is None:
            return truth if self.state_source == "ground_truth" else None
        if self.loop.estimator is None:
            return truth
        est = self.loop.estimate
        if est is None or abs(est.state.t - stamped_seconds(st.time)) > 1e-9:
            return None
        return ros_codec.estimate_odometry_bytes(est, *self._imu_variances[:2])

    def status_values(self) -> dict:
        now = time.monotonic()
        w0, s0 = self._rtf_window
        if now - w0 > 0.5:
            self.realtime_factor = (self.sim.time - s0) / (now - w0)
            self._rtf_window = (now, self.sim.time)
        values = dict(self.sim.counters, **self.counters, **self.refusals.status_values())
        values.update(mode=self.mode, sim_time=f"{self.sim.time:.4f}", fallen=self.sim.fallen,
                      damping_mode=self.sim.damping_mode, **self.pacer.counters(),
                      control_loop="in_process" if self.loop else "external",
                      waiting_for_first_command=not self.got_first_command, started=self.started,
                      realtime_factor=f"{self.realtime_factor:.3f}",
                      estimator_fault=self.loop.fault if self.loop is not None else "",
                      mpc_lost=self.loop.mpc_lost if self.loop is not None else "",
                      last_reject_reason=self.last_reject_reason)
        if self.lidar is not None:
            values.update(lidar_scans=self.scans_published, lidar_last_scan_time=f"{self.lidar.last_time:.4f}",
                          **self.lidar.timer.status_values(prefix="lidar_scan_ms_"))
        return values

    def publish_status(self) -> None:
        values = self.status_values()
        if self.sim.fallen:
            level, text = "ERROR", "fallen"
        elif self.sim.lowered:
            level, text = "ERROR", "lying: laid down by the damping mode (no commands)"
        elif self.loop is not None and self.loop.fault:
            level, text = "ERROR", f"safe stand: state estimate lost ({self.loop.fault})"
        elif self.loop is not None and self.loop.mpc_lost:
            level, text = "ERROR", f"safe stand: MPC lost ({self.loop.mpc_lost})"
        elif self.sim.damping_mode and self.got_first_command:
            level, text = "WARN", "damping mode: command timeout"
        elif self.free_running:
            level, text = "WARN", "lockstep timeout: free-running"
        elif not self.got_first_command:
            level, text = "OK", "waiting for the first joint command"
        else:
            level, text = "OK", "running"
        self.pub_status.publish(ros_codec.status(self.sim.time, "mujoco_bridge", level, text, values))

    def destroy_node(self):
        self.stop_realtime()
        if self.viewer is not None:
            self.viewer.close()
        return super().destroy_node()


def main(args=None) -> int:
    return run_node(MujocoBridgeNode, "mujoco_bridge_node", args)


if __name__ == "__main__":
    sys.exit(main())
