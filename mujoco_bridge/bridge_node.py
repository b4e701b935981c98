"""mujoco_bridge_node: the MuJoCo Go1 behind ROS 2 topics (stands in for Gazebo and the driver).

Publishes /clock, /joint_states, /odom, /foot_contacts, /obstacles/markers and
/bridge/status; takes /joint_command (q*, qd*, tau_ff per named joint) and
/joint_gains (Kp, Kd per named joint). In ``lockstep`` mode physics advances one
control tick when the command for the current tick has arrived (stamp >= the
tick's time); in ``realtime`` mode it steps against the wall clock from the first
command on.
"""

from __future__ import annotations

import sys

import math
import os
import time

from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg
from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Odometry
from sensor_msgs.msg import JointState
from visualization_msgs.msg import MarkerArray

from legged_density_planner.ros import params, codec as ros_codec, topics
from legged_density_planner.common import robot, scenario
from legged_density_planner.ros.spin import run_node
from legged_density_planner.ros.qos import LATCHED, RELIABLE
from mujoco_bridge.model import load_settings
from mujoco_bridge.sim import CommandError, DriverSettings, Go1Sim, command_from_named, per_joint



def _gains_ok(value) -> str | None:
    try:
        per_joint("gain", value)
    except ValueError as exc:
        return str(exc)
    return None


def _scenario_ok(value) -> str | None:
    if not value:
        return None
    try:
        scenario.load_scenario(value)
    except (scenario.ScenarioError, OSError) as exc:
        return str(exc)
    return None


SPECS = [
    params.Spec("mode", "", "lockstep: physics waits for each tick's command; realtime: wall clock",
                choices=("lockstep", "realtime"), read_only=True),
    params.Spec("scenario", "", "scenario name or YAML path (obstacles, start pose)",
                check=_scenario_ok, read_only=True),
    params.Spec("start_from_scenario", True, "start at the scenario's start pose", read_only=True),
    params.Spec("initial_pose", [0.0], "x, y, yaw of the base at start (without a scenario start)",
                check=lambda v: None if len(v) == 3 else "needs 3 values (x, y, yaw)", read_only=True),
    params.Spec("physics_rate", 0.0, "physics steps per second", 100.0, 10000.0, read_only=True),
    params.Spec("control_rate", 0.0, "control ticks per second", 10.0, 2000.0, read_only=True),
    params.Spec("clock_rate", 0.0, "/clock per sim second: every round(control_rate / clock_rate)-th tick "
                "(0: every tick)", 0.0, 2000.0, read_only=True),
    params.Spec("kp", [0.0], "PD stiffness (1, 3 or 12 values)", check=_gains_ok),
    params.Spec("kd", [0.0], "PD damping (1, 3 or 12 values)", check=_gains_ok),
    params.Spec("damping_kd", 0.0, "damping-mode gain", 0.0, 50.0),
    params.Spec("command_timeout", 0.0, "sim seconds without a command before damping mode",
                0.001, 10.0),
    params.Spec("lockstep_timeout", 0.0, "wall seconds to wait for a tick's command", 0.01, 600.0),
    params.Spec("start_after_nodes", [""], "the clock starts only once these nodes (e.g. the bag recorder) "
                "are matched on every state topic ([] or ['']: do not wait)", read_only=True),
    params.Spec("start_timeout", 0.0, "wall seconds to wait for start_after_nodes before starting anyway",
                0.1, 600.0, read_only=True),
    params.Spec("fall_height", 0.0, "base height below which the robot has fallen", 0.0, 1.0),
    params.Spec("fall_tilt_deg", 0.0, "trunk tilt past which the robot has fallen", 1.0, 180.0),
    params.Spec("status_rate", 0.0, "status messages per wall second", 0.1, 100.0),
    params.Spec("record_dir", "", "folder for a GIF and a PNG of the run ('' = none)", read_only=True),
    params.Spec("record_fps", 0.0, "frames per sim second when recording", 1.0, 60.0, read_only=True),
    params.Spec("viewer", False, "open MuJoCo's passive viewer (needs a display)", read_only=True),
]


class MujocoBridgeNode(Node):
    def __init__(self, **kwargs):
        super().__init__("mujoco_bridge", **kwargs)
        self.specs = params.with_defaults(SPECS, params.config_defaults("bridge.yaml", "mujoco_bridge"))
        p = params.declare(self, self.specs)
        params.install_validator(self, self.specs, self._on_parameters)
        self.mode = p["mode"]
        world = scenario.load_scenario(p["scenario"]) if p["scenario"] else None
        obstacles = world.obstacles if world else ()
        settings = DriverSettings(
            physics_dt=1.0 / p["physics_rate"], control_dt=1.0 / p["control_rate"],
            kp=p["kp"], kd=p["kd"], damping_kd=p["damping_kd"],
            command_timeout=p["command_timeout"], fall_height=p["fall_height"],
            fall_tilt=math.radians(p["fall_tilt_deg"]))
        self.sim = Go1Sim(obstacles, settings)
        # /clock on every n-th tick (n nearest to control_rate / clock_rate): each /clock costs
        # every node a callback, and their timers need ~10 ms of resolution, not a tick's
        self.ticks_per_clock = max(1, round(p["control_rate"] / p["clock_rate"])) if p["clock_rate"] > 0 else 1
        x, y, yaw = p["initial_pose"]
        if world is not None and p["start_from_scenario"]:
            x, y, yaw = world.start.x, world.start.y, world.start.yaw
        height, _ = robot.nominal_stand()
        self.sim.reset([x, y, height], yaw)
        self.lockstep_timeout = p["lockstep_timeout"]
        self.lockstep_timeouts = 0
        self.overruns = 0              # realtime: timer calls that had to step more than one tick
        self.max_catch_up_ticks = 0
        self._ticks_this_call = 0
        self.last_reject_reason = ""
        self.got_first_command = False
        self.free_running = False
        self.start_after_nodes = {n for n in p["start_after_nodes"] if n}
        self.start_timeout = p["start_timeout"]
        self._created_wall = time.monotonic()
        self.started = not self.start_after_nodes   # the clock may leave t = 0

        self.pub_clock = self.create_publisher(ClockMsg, topics.CLOCK, RELIABLE)
        self.pub_joints = self.create_publisher(JointState, topics.JOINT_STATES, RELIABLE)
        self.pub_odom = self.create_publisher(Odometry, topics.ODOM, RELIABLE)
        self.pub_contacts = self.create_publisher(JointState, topics.FOOT_CONTACTS, RELIABLE)
        self.pub_markers = self.create_publisher(MarkerArray, topics.OBSTACLE_MARKERS, LATCHED)
        self.pub_status = self.create_publisher(DiagnosticArray, topics.BRIDGE_STATUS, RELIABLE)
        self._state_pubs = (self.pub_clock, self.pub_joints, self.pub_odom, self.pub_contacts)
        self.create_subscription(JointState, topics.JOINT_COMMAND, self._on_command, RELIABLE)
        self.create_subscription(JointState, topics.JOINT_GAINS, self._on_gains, LATCHED)

        self.wall = Clock(clock_type=ClockType.STEADY_TIME)
        self._wall0 = time.monotonic()
        self._sim0 = self.sim.time
        self._last_step_wall = time.monotonic()
        self._rtf_window = (time.monotonic(), self.sim.time)
        self.realtime_factor = 0.0
        control_dt = settings.control_dt
        if self.mode == "realtime":
            self.create_timer(max(control_dt, 0.004), self._realtime_tick, clock=self.wall)
        else:
            self.create_timer(0.05, self._lockstep_watchdog, clock=self.wall)
        self.create_timer(1.0 / p["status_rate"], self.publish_status, clock=self.wall)

        self.recorder = None
        self._recording_saved = False
        self.record_dir = p["record_dir"]
        if self.record_dir:
            from mujoco_bridge.render import Recorder

            self.recorder = Recorder(self.sim.model, fps=p["record_fps"])
        self.viewer = None
        if p["viewer"]:
            if os.environ.get("DISPLAY"):
                import mujoco.viewer

                self.viewer = mujoco.viewer.launch_passive(self.sim.model, self.sim.data)
            else:
                self.get_logger().warning("viewer requested but there is no DISPLAY; running headless")

        self.pub_markers.publish(ros_codec.cylinder_markers(
            self.sim.time, [(c.x, c.y, c.radius) for c in self.sim.obstacles],
            height=load_settings()["scene"]["obstacle_height"]))
        self._publish_state()
        self.get_logger().info(
            f"Go1 ready in {self.mode} mode: {p['physics_rate']:.0f} Hz physics, "
            f"{p['control_rate']:.0f} Hz control, /clock at {p['control_rate'] / self.ticks_per_clock:g} Hz, "
            f"{len(obstacles)} obstacles, scenario "
            f"{world.name if world else 'none'}")

    # ---- parameters at run time ------------------------------------------------------
    def _on_parameters(self, changes: dict) -> str | None:
        kp = changes.get("kp", self.sim.kp)
        kd = changes.get("kd", self.sim.kd)
        if "kp" in changes or "kd" in changes:
            self.sim.set_gains(kp, kd)
        return None

    # ---- inputs ---------------------------------------------------------------------
    def _on_command(self, msg: JointState) -> None:
        try:
            cmd = command_from_named(msg.name, msg.position, msg.velocity, msg.effort,
                                     ros_codec.from_time(msg.header.stamp))
        except (CommandError, KeyError) as exc:
            self.sim.reject_command()
            self.last_reject_reason = str(exc)
            self.get_logger().error(f"joint command rejected, last good command kept: {exc}",
                                    throttle_duration_sec=1.0)
            return
        self.sim.set_command(cmd)
        self.got_first_command = True
        if self.free_running:
            self.free_running = False
            self.get_logger().info("commands are back: lockstep resumed")
        if self.mode == "lockstep" and cmd.stamp >= self.sim.time - 1e-9:
            if self._ready_to_start():
                self._advance()

    def _on_gains(self, msg: JointState) -> None:
        try:
            perm = robot.permutation(list(msg.name), robot.JOINT_NAMES)
            self.sim.set_gains([msg.position[i] for i in perm], [msg.velocity[i] for i in perm])
        except (KeyError, ValueError, IndexError) as exc:
            self.last_reject_reason = f"gains: {exc}"
            self.sim.reject_command()
            self.get_logger().error(f"joint gains rejected, previous gains kept: {exc}")

    # ---- stepping -------------------------------------------------------------------
    def _advance(self) -> None:
        was_fallen, was_damping = self.sim.fallen, self.sim.damping_mode
        state = self.sim.step_control()
        self._last_step_wall = time.monotonic()
        if self.recorder is not None:
            self.recorder.maybe_capture(self.sim.data)
        if self.viewer is not None and self.viewer.is_running():
            self.viewer.sync()
        self._publish_state(state)
        if self.sim.damping_mode and not was_damping and self.got_first_command:
            c = self.sim.command
            self.get_logger().error(
                f"damping mode at t = {self.sim.time:.3f} s: the last command (stamp "
                f"{c.stamp if c else float('nan'):.3f} s) is older than command_timeout = "
                f"{self.sim.settings.command_timeout} s" + (
                    f"; this timer call stepped {self._ticks_this_call + 1} ticks (the bridge was late)"
                    if self._ticks_this_call else ""))
        if self.sim.fallen and not was_fallen:
            self.get_logger().error(f"fall detected at t = {self.sim.time:.3f} s")
            self.publish_status()

    def _ready_to_start(self) -> bool:
        """Whether the clock may leave t = 0: every node of ``start_after_nodes`` (the bag
        recorder of a multi-process run, say) has a subscription on each state topic that
        this node's publisher has matched. Discovery between two processes takes its time;
        without this the first second of /odom can be missing from a bag."""
        if self.started:
            return True
        waiting = set()
        for pub in self._state_pubs:
            infos = self.get_subscriptions_info_by_topic(pub.topic_name)
            waiting |= self.start_after_nodes - {i.node_name for i in infos}
            if pub.get_subscription_count() < len(infos):   # known, not matched yet
                waiting.add(pub.topic_name)
        if waiting and time.monotonic() - self._created_wall < self.start_timeout:
            return False
        if waiting:
            self.get_logger().error(f"starting without {', '.join(sorted(waiting))}: not matched within "
                                    f"start_timeout = {self.start_timeout} s")
        self.started = True
        self._publish_state()   # tick 0 once more, for the nodes matched just now
        return True

    def _waiting_for_first_command(self, now: float) -> bool:
        """Until the first command (and ``start_after_nodes``), the clock stands at t = 0 and
        that state is re-announced (for late subscribers); both modes start with the first
        command."""
        if self.got_first_command and self._ready_to_start():
            return False
        self._wall0 = now
        if now - self._last_step_wall >= 0.05:
            self._last_step_wall = now
            self._publish_state()
        return True

    def _lockstep_watchdog(self) -> None:
        """Before the first command: wait. Later: never wait silently forever."""
        now = time.monotonic()
        if self._waiting_for_first_command(now):
            return
        if self.free_running:
            self._catch_up(now)
        elif now - self._last_step_wall > self.lockstep_timeout:
            self.lockstep_timeouts += 1
            self.free_running = True
            self._wall0, self._sim0 = now, self.sim.time
            self.get_logger().error(
                f"no command for tick t = {self.sim.time:.3f} s within {self.lockstep_timeout} s wall: "
                "free-running (damping mode after command_timeout) until commands return")
            self.publish_status()

    def _realtime_tick(self) -> None:
        """Like a real driver, the clock starts with the first command: the controllers are
        up before the robot moves."""
        now = time.monotonic()
        if not self._waiting_for_first_command(now):
            self._catch_up(now)

    def _catch_up(self, now: float) -> None:
        target = self._sim0 + (now - self._wall0)
        dt = self.sim.settings.control_dt
        ticks = 0
        while self.sim.time + dt <= target + 1e-9 and ticks < 50:
            self._ticks_this_call = ticks
            self._advance()
            ticks += 1
        self._ticks_this_call = 0
        if ticks > 1:   # the timer came a tick or more late: the state went out in a burst
            self.overruns += 1
            self.max_catch_up_ticks = max(self.max_catch_up_ticks, ticks)
        if ticks == 50:  # cannot keep up: do not spiral, let the real-time factor show it
            self._wall0, self._sim0 = now, self.sim.time

    # ---- outputs --------------------------------------------------------------------
    def _publish_state(self, st=None) -> None:
        st = self.sim.state() if st is None else st
        t = st.time
        if round(t / self.sim.settings.control_dt) % self.ticks_per_clock == 0:
            self.pub_clock.publish(ClockMsg(clock=ros_codec.to_time(t)))
        self.pub_joints.publish(ros_codec.joint_state(t, st.q, st.dq, st.tau))
        self.pub_odom.publish(ros_codec.odometry(t, st.base_pos, st.base_quat,
                                                 st.base_lin_vel_body, st.base_ang_vel))
        self.pub_contacts.publish(ros_codec.foot_contacts(t, st.foot_contact, st.foot_force))

    def status_values(self) -> dict:
        now = time.monotonic()
        w0, s0 = self._rtf_window
        if now - w0 > 0.5:
            self.realtime_factor = (self.sim.time - s0) / (now - w0)
            self._rtf_window = (now, self.sim.time)
        values = dict(self.sim.counters)
        values.update(mode=self.mode, sim_time=f"{self.sim.time:.4f}", fallen=self.sim.fallen,
                      damping_mode=self.sim.damping_mode, lockstep_timeouts=self.lockstep_timeouts,
                      overruns=self.overruns, max_catch_up_ticks=self.max_catch_up_ticks,
                      waiting_for_first_command=not self.got_first_command, started=self.started,
                      realtime_factor=f"{self.realtime_factor:.3f}",
                      last_reject_reason=self.last_reject_reason)
        return values

    def publish_status(self) -> None:
        values = self.status_values()
        if self.sim.fallen:
            level, text = "ERROR", "fallen"
        elif self.sim.damping_mode and self.got_first_command:
            level, text = "WARN", "damping mode: command timeout"
        elif self.free_running:
            level, text = "WARN", "lockstep timeout: free-running"
        elif not self.got_first_command:
            level, text = "OK", "waiting for the first joint command"
        else:
            level, text = "OK", "running"
        self.pub_status.publish(ros_codec.status(self.sim.time, "mujoco_bridge", level, text, values))

    def save_recording(self, out_dir=None, stem: str = "run"):
        """Write the recorded frames (GIF) and the last one (PNG); once per run."""
        if self.recorder is None or self._recording_saved:
            return []
        self._recording_saved = True
        return self.recorder.save(out_dir or self.record_dir, stem)

    def destroy_node(self):
        if self.recorder is not None:
            self.save_recording()
            self.recorder.close()
            self.recorder = None
        if self.viewer is not None:
            self.viewer.close()
        return super().destroy_node()


def main(args=None) -> int:
    return run_node(MujocoBridgeNode, "mujoco_bridge_node", args)


if __name__ == "__main__":
    sys.exit(main())
