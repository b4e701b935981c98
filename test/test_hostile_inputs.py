"""Hostile messages on every topic a node subscribes to (issue 14).

Each rig runs one node in process on sim time, feeds it good messages until it publishes,
then, for every hostile version of each input (test/hostile.py: NaN, inf and 1e300 in
every field, wrong lengths in every dimension, unknown and duplicated names, wrong frame
ids, empty and oversized messages, stamps far in the past and future, plus the rig's
finite-but-absurd cases), checks that

- the node refuses it: its ``refusals`` count for the topic goes up, with a reason;
- the node keeps running (no exception out of the executor) and answers the next good
  message with a new output;
- nothing it publishes meanwhile is non-finite or out of range (the rig's bounds:
  the URDF limits for joint commands, the force box for the MPC, ...);

and that the node's status topic carries the count and the last reason.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, Twist, Vector3, WrenchStamped
from nav_msgs.msg import OccupancyGrid, Odometry, Path
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu, JointState, LaserScan
from std_msgs.msg import Float64MultiArray, String
from trajectory_msgs.msg import JointTrajectory, MultiDOFJointTrajectory

import hostile
from centroidal_nmpc.controller import LocomotionController
from centroidal_nmpc.reference import from_twist
from legged_density_planner.common import robot
from legged_density_planner.common.interfaces import RobotState
from legged_density_planner.ros import codec as ros_codec, topics
from legged_density_planner.ros.qos import LATCHED, RELIABLE
from legged_density_planner.ros.spin import spin_until_idle

DT = 0.002
LIMITS = robot.urdf_joint_limits()
STATE_TOPICS = (topics.ODOM, topics.JOINT_STATES, topics.FOOT_CONTACTS)


def standing_state(t: float) -> RobotState:
    height, q = robot.nominal_stand()
    return RobotState(t, np.array([0.0, 0.0, height]), np.array([0, 0, 0, 1.0]), np.zeros(3), np.zeros(3),
                      q, np.zeros(12), np.ones(4, bool))


def state_messages(state: RobotState) -> dict:
    contact_force = np.tile([0.0, 0.0, 30.0], (4, 1))       # about a quarter of the Go1's weight each
    return {topics.ODOM: ros_codec.odometry(state.t, state.base_pos, state.base_quat, state.base_lin_vel,
                                            state.base_ang_vel),
            topics.JOINT_STATES: ros_codec.joint_state(state.t, state.q, state.dq, np.zeros(12)),
            topics.FOOT_CONTACTS: ros_codec.foot_contacts(state.t, state.foot_contact, contact_force)}


class Sink(Node):
    """Every message of the rig's output topics, checked as it comes: non-finite or absurd
    numbers (``limit``) and the rig's own range checks are collected in ``problems``."""

    def __init__(self, context, outputs: dict, limit: float = 1e6):
        super().__init__("hostile_sink", context=context)
        self.case = "start"
        self.count = {t: 0 for t in outputs}
        self.problems: list[str] = []
        for topic, (msg_type, check) in outputs.items():
            self.create_subscription(msg_type, topic, self._make(topic, check, limit), RELIABLE)

    def _make(self, topic, check, limit):
        def callback(msg):
            self.count[topic] += 1
            bad = hostile.bad_numbers(msg, limit)
            if check is not None:
                bad += check(msg)
            self.problems += [f"{self.case}: {topic} {b}" for b in bad]
        return callback


class Rig:
    """One node under test, its sim clock, its good inputs and a sink on its outputs."""

    inputs: dict = {}       # topic -> message type
    outputs: dict = {}      # topic -> (message type, check(msg) -> [problems] or None)
    answer_topic = ""       # the output a good input must produce
    accepted: dict = {}     # (topic, case) -> why the node may take that message as it is
    status_topic = ""
    max_ticks = 200         # ticks of sim time the node may take to answer a good input
    dt = DT                 # s of sim time per tick

    def __init__(self, executor, node):
        self.executor = executor
        self.node = node
        ctx = executor.context
        self.t = 200.0      # s: far enough from 0 for a stamp "far in the past"
        self.io = Node("hostile_io", context=ctx)
        self.pub_clock = self.io.create_publisher(Clock, topics.CLOCK, RELIABLE)
        self.pubs = {t: self.io.create_publisher(m, t, LATCHED if t in self.latched else RELIABLE)
                     for t, m in self.inputs.items()}
        self.sink = Sink(ctx, self.outputs)
        self.status = []
        if self.status_topic:
            self.io.create_subscription(DiagnosticArray, self.status_topic, self.status.append, RELIABLE)
        for n in (node, self.io, self.sink):
            executor.add_node(n)

    latched = ()

    def spin(self):
        spin_until_idle(self.executor)

    def publish(self, topic, msg):
        self.pubs[topic].publish(msg)
        self.spin()

    def tick(self, replace: dict | None = None):
        """One control tick: t += DT, /clock and the rig's per-tick inputs (``replace``: a
        message instead of the good one on a topic)."""
        self.t = round(self.t + self.dt, 9)
        self.pub_clock.publish(Clock(clock=ros_codec.to_time(self.t)))
        self.spin()
        for topic, msg in self.per_tick(self.t).items():
            self.pubs[topic].publish((replace or {}).get(topic, msg))
        self.spin()

    def per_tick(self, t: float) -> dict:
        return {}

    def good(self, topic: str):
        """A good message on ``topic`` now."""
        return self.per_tick(self.t)[topic]

    def inject(self, topic: str, case: str, msg) -> None:
        """``msg`` stamped now (on a per-tick topic: with the next tick, instead of its good message)."""
        if topic in self.per_tick(self.t):
            self.tick(replace={topic: hostile.restamp(case, msg, round(self.t + self.dt, 9))})
        else:
            self.publish(topic, hostile.restamp(case, msg, self.t))

    def answered_since(self, count: int) -> bool:
        return self.sink.count[self.answer_topic] > count

    def refresh(self) -> None:
        """Good messages of the inputs the node needs fresh before it answers (default none)."""

    def recover(self, topic: str) -> None:
        """Good inputs until the node answers (fails after max_ticks)."""
        count = self.sink.count[self.answer_topic]
        self.refresh()
        if topic not in self.per_tick(self.t):
            self.publish(topic, self.good(topic))
        for _ in range(self.max_ticks):
            self.tick()
            if self.answered_since(count):
                return
        raise AssertionError(f"{type(self).__name__}: no {self.answer_topic} within {self.max_ticks} ticks "
                             f"after a good {topic} (case {self.sink.case})")

    def cases(self, topic: str) -> list:
        return hostile.variants(self.good(topic), self.t) + self.absurd(topic)

    def absurd(self, topic: str) -> list:
        """Finite but absurd messages on ``topic`` (case, message)."""
        return []


def exercise(rig: Rig, topic: str) -> list[tuple[str, str]]:
    """Every hostile case on ``topic``; asserts the contract and returns (case, what the node
    did: "refused: <reason>" or "taken: <why that is right>")."""
    rig.tick()
    rig.recover(topic)
    results, not_refused = [], []
    for case, msg in rig.cases(topic):
        rig.sink.case = f"{topic} {case}"
        before = rig.node.refusals.count(topic)
        rig.inject(topic, case, msg)
        if rig.node.refusals.count(topic) > before:
            full = rig.node.resolve_topic_name(topic)
            assert rig.node.refusals.last.startswith(f"{full}: "), rig.node.refusals.last
            results.append((case, "refused: " + rig.node.refusals.last[len(full) + 2:]))
        elif (topic, case) in rig.accepted:
            results.append((case, "taken: " + rig.accepted[(topic, case)]))
        else:
            not_refused.append(case)
        rig.recover(topic)
    assert not not_refused, f"{topic}: not refused: {not_refused}"
    assert not rig.sink.problems, rig.sink.problems[:10]
    return results


def check_status(rig: Rig) -> None:
    """The node's status reports the refusals: the count and the last reason."""
    rig.status.clear()
    rig.node.refusals._last_publish = -math.inf
    rig.node.refusals.refuse("test", "a refusal to see on the status topic")
    rig.spin()
    assert rig.status, f"no status on {rig.status_topic} after a refusal"
    values = ros_codec.status_values(rig.status[-1])
    assert int(values["refused_inputs"]) == rig.node.refusals.total
    assert values["last_refused"] == "/test: a refusal to see on the status topic"


# ---- whole-body controller -----------------------------------------------------------------
def within_joint_limits(msg: JointState) -> list[str]:
    try:
        q, qd, tau = ros_codec.joint_arrays(msg)
    except ValueError as exc:
        return [f"not a joint command: {exc}"]
    bad = []
    for label, values, low, high in (("q*", q, LIMITS.lower, LIMITS.upper),
                                     ("qd*", qd, -LIMITS.velocity, LIMITS.velocity),
                                     ("tau_ff", tau, -LIMITS.effort, LIMITS.effort)):
        out = np.flatnonzero((values < low - 1e-9) | (values > high + 1e-9))
        bad += [f"{label} of {robot.JOINT_NAMES[i]} = {values[i]!r} past the URDF limit" for i in out]
    return bad


def gains_in_range(msg: JointState) -> list[str]:
    kp, kd = np.asarray(msg.position), np.asarray(msg.velocity)
    return [] if np.all((kp >= 0) & (kp <= 1000)) and np.all((kd >= 0) & (kd <= 100)) else [f"gains {kp}, {kd}"]


def standing_solution(ctl: LocomotionController, t: float) -> JointTrajectory:
    """The NMPC's solution for the robot standing at the origin at ``t``."""
    ref = from_twist(t, (0.0, 0.0), 0.0, (0.0, 0.0), 0.0, ctl.base_height, 1.0, 0.03)
    return ros_codec.mpc_solution(ctl.update(standing_state(t), ref), t + 0.03)


class WbcRig(Rig):
    inputs = {topics.ODOM: Odometry, topics.JOINT_STATES: JointState, topics.FOOT_CONTACTS: JointState,
              topics.MPC_SOLUTION: JointTrajectory}
    outputs = {topics.JOINT_COMMAND: (JointState, within_joint_limits),
               topics.JOINT_GAINS: (JointState, gains_in_range)}
    answer_topic = topics.JOINT_COMMAND
    status_topic = topics.WBC_STATUS
    accepted = {(topics.JOINT_STATES, "effort: empty"): "effort is optional (the WBC reads q and dq)",
                (topics.MPC_SOLUTION, "points: one short"): "a horizon one node shorter is a valid solution"}

    def __init__(self, executor):
        from rclpy.parameter import Parameter

        from wbc_qp.wbc_node import WbcNode

        node = WbcNode(context=executor.context, parameter_overrides=[Parameter("wait_for_mpc", value=False)])
        super().__init__(executor, node)
        self.ctl = LocomotionController()

    def per_tick(self, t):
        return state_messages(standing_state(t))

    def refresh(self):
        self.publish(topics.MPC_SOLUTION, self.good(topics.MPC_SOLUTION))

    def good(self, topic):
        if topic == topics.MPC_SOLUTION:
            return standing_solution(self.ctl, self.t)
        return super().good(topic)

    def absurd(self, topic):
        if topic == topics.MPC_SOLUTION:
            cases = []
            for label, channel, value in (("forces of 1e6 N", "FL_fz", 1e6),
                                          ("a CoM a kilometre away", "com_x", 1000.0),
                                          ("next update 100 s ahead", "next_update", self.t + 100.0)):
                msg = self.good(topic)
                i = list(msg.joint_names).index(channel)
                for p in msg.points:
                    p.positions[i] = value
                cases.append((label, msg))
            return cases
        if topic == topics.JOINT_STATES:
            msg = self.good(topic)
            msg.position[0] = 10.0
            return [("a hip at 10 rad", msg)]
        if topic == topics.ODOM:
            msg = self.good(topic)
            msg.twist.twist.linear.x = 500.0
            return [("the base at 500 m/s", msg)]
        return []



# ---- centroidal NMPC -------------------------------------------------------------------------
def solution_in_range(msg: JointTrajectory) -> list[str]:
    try:
        out, _ = ros_codec.mpc_output(msg)
    except ValueError as exc:
        return [f"not a valid MPC solution: {exc}"]
    fz = out.forces.reshape(-1, 4, 3)[:, :, 2]
    return [] if np.all((fz >= -1e-6) & (fz <= 160.0 + 1e-6)) else [f"fz outside [0, 160] N: {fz.min()}, {fz.max()}"]


class NmpcRig(Rig):
    inputs = {topics.ODOM: Odometry, topics.JOINT_STATES: JointState, topics.FOOT_CONTACTS: JointState,
              topics.CMD_VEL: Twist, topics.GAIT_COMMAND: String, topics.BODY_REFERENCE: MultiDOFJointTrajectory}
    outputs = {topics.MPC_SOLUTION: (JointTrajectory, solution_in_range), topics.MPC_PREDICTED_PATH: (Path, None)}
    answer_topic = topics.MPC_SOLUTION
    status_topic = topics.MPC_STATUS
    latched = (topics.GAIT_COMMAND,)
    accepted = {(topics.JOINT_STATES, "effort: empty"): "effort is optional (the NMPC reads q and dq)",
                (topics.BODY_REFERENCE, "points: one short"): "a reference one sample shorter is valid",
                (topics.CMD_VEL, "empty message"): "a zero twist is a stop"}

    def __init__(self, executor):
        from centroidal_nmpc.nmpc_node import CentroidalNmpcNode

        super().__init__(executor, CentroidalNmpcNode(context=executor.context))

    def per_tick(self, t):
        return state_messages(standing_state(t))

    def inject(self, topic, case, msg):
        """State messages on a tick an update is due at (only those are read)."""
        if topic in STATE_TOPICS:
            while not self.node.runner.due(round(self.t + DT, 9)):
                self.tick()
        super().inject(topic, case, msg)

    def good(self, topic):
        from rclpy.serialization import deserialize_message

        from legged_density_planner.ros import cdr

        if topic == topics.CMD_VEL:
            return Twist()
        if topic == topics.GAIT_COMMAND:
            return String(data="stand")
        if topic == topics.BODY_REFERENCE:
            height, _ = robot.nominal_stand()
            ref = from_twist(self.t, (0.0, 0.0), 0.0, (0.0, 0.0), 0.0, height, 1.0, 0.03)
            return deserialize_message(cdr.encode_base_reference(ref), MultiDOFJointTrajectory)
        return super().good(topic)

    def absurd(self, topic):
        if topic == topics.BODY_REFERENCE:
            far = self.good(topic)
            for p in far.points:
                p.transforms[0].translation.x = 1000.0
            fast = self.good(topic)
            fast.points[1].velocities[0].linear.x = 1e6
            return [("a reference a kilometre away", far), ("a reference at 1e6 m/s", fast)]
        if topic == topics.CMD_VEL:
            return [("1e300 m/s", Twist(linear=Vector3(x=1e300)))]
        return []



def test_an_nmpc_update_out_of_the_published_ranges_is_withheld(executor):
    """A rollout that diverged (a predicted roll of -2049.6 rad at node 10, as from a fallen
    robot's state in a CI run) is not passed on: the encoder names the channel, the point and
    the value; the node publishes nothing for that update, the composed loop keeps the last
    good output, the status says WARN with the reason and counts it; the next good update is
    published again."""
    from dataclasses import replace

    from centroidal_nmpc.nmpc_node import CentroidalNmpcNode
    from ros_helpers import Recorder, spin_until

    nmpc = CentroidalNmpcNode(composed=True, context=executor.context)
    heard = Recorder(executor.context, [(topics.MPC_SOLUTION, JointTrajectory, RELIABLE),
                                        (topics.MPC_STATUS, DiagnosticArray, RELIABLE)],
                     keep_all=(topics.MPC_SOLUTION,))
    for node in (nmpc, heard):
        executor.add_node(node)
    good = nmpc.loop_solve(standing_state(0.0))
    spin_until(executor, lambda: heard.all[topics.MPC_SOLUTION], timeout=10)
    solve = nmpc.runner.update

    def diverged(state):
        update = solve(state)
        states = update.output.states.copy()
        states[10, 3] = -2049.6
        return replace(update, output=replace(update.output, states=states))

    with pytest.raises(ValueError, match=r"roll of point 10 is .*-2049\.6.*outside \[-1000, 1000\]"):
        ros_codec.mpc_solution(diverged(standing_state(0.03)).output, 0.06)
    nmpc.runner.update = diverged
    assert nmpc.loop_solve(standing_state(0.06)) is good           # the composed loop keeps the last good one
    spin_until(executor, lambda: topics.MPC_STATUS in heard.last
               and heard.last[topics.MPC_STATUS].status[0].message.startswith("last update withheld"), timeout=10)
    status = heard.last[topics.MPC_STATUS].status[0]
    assert status.level == b"\x01" and "roll of point 10" in status.message, status
    assert ros_codec.status_values(heard.last[topics.MPC_STATUS])["withheld_updates"] == "1"
    spin_until_idle(executor)
    assert len(heard.all[topics.MPC_SOLUTION]) == 1                 # nothing went out for it
    nmpc.runner.update = solve
    assert nmpc.loop_solve(standing_state(0.09)) is not good
    spin_until(executor, lambda: len(heard.all[topics.MPC_SOLUTION]) == 2, timeout=10)
    for node in (heard, nmpc):
        executor.remove_node(node)
        node.destroy_node()


# ---- MuJoCo bridge (serving an external controller) --------------------------------------------
class BridgeRig(Rig):
    """The bridge in lockstep with an external controller: a good command for the current
    tick advances the simulation one tick (and publishes the state)."""

    inputs = {topics.JOINT_COMMAND: JointState, topics.JOINT_GAINS: JointState, topics.BASE_WRENCH: WrenchStamped}
    outputs = {topics.JOINT_STATES: (JointState, None), topics.ODOM: (Odometry, None), topics.IMU: (Imu, None),
               topics.FOOT_CONTACTS: (JointState, None), topics.GROUND_TRUTH_ODOM: (Odometry, None)}
    answer_topic = topics.JOINT_STATES
    status_topic = topics.BRIDGE_STATUS
    latched = (topics.JOINT_GAINS,)
    accepted = {(topics.BASE_WRENCH, "stamp far in the past"): "here the past stamp is 0 (sim time 1.5 s), "
                                                                "which means unset: see 'stamped 1.2 s ago'",
                (topics.BASE_WRENCH, "empty message"): "a zero wrench ends a push",
                (topics.JOINT_GAINS, "stamp far in the past"): "gains hold until changed (latched): no stamp is read",
                (topics.JOINT_GAINS, "stamp far in the future"): "gains hold until changed (latched): no stamp is read",
                (topics.JOINT_GAINS, "effort: one short"): "the gains message reads position (Kp) and velocity (Kd)",
                (topics.JOINT_GAINS, "effort: one long"): "the gains message reads position (Kp) and velocity (Kd)",
                (topics.JOINT_GAINS, "effort: empty"): "the gains message reads position (Kp) and velocity (Kd)"}

    def __init__(self, executor):
        from rclpy.parameter import Parameter

        from mujoco_bridge.bridge_node import MujocoBridgeNode

        node = MujocoBridgeNode(context=executor.context, parameter_overrides=[
            Parameter("state_source", value="ground_truth")])
        super().__init__(executor, node)
        _, self.q_stand = robot.nominal_stand()
        while node.sim.time < 1.5:      # away from t = 0, so that a stamp can be stale
            self.tick()

    def tick(self, replace=None):
        """A good command for the current tick (the bridge steps on it)."""
        self.t = self.node.sim.time
        self.publish(topics.JOINT_COMMAND, self.good(topics.JOINT_COMMAND))

    def inject(self, topic, case, msg):
        self.t = self.node.sim.time
        self.publish(topic, hostile.restamp(case, msg, self.t))

    def good(self, topic):
        if topic == topics.JOINT_GAINS:
            return ros_codec.joint_gains(np.full(12, 40.0), np.full(12, 1.0))
        if topic == topics.BASE_WRENCH:
            return WrenchStamped(header=ros_codec.header(self.node.sim.time, "world"))      # no push
        return ros_codec.joint_command(self.node.sim.time, self.q_stand, np.zeros(12),
                                       robot.static_stand_torques())

    def absurd(self, topic):
        if topic == topics.JOINT_COMMAND:
            cases = []
            for label, field, value in (("q* of 50 rad", "position", 50.0), ("qd* of 1e4 rad/s", "velocity", 1e4),
                                        ("tau_ff of 1e4 N m", "effort", 1e4)):
                msg = self.good(topic)
                getattr(msg, field)[0] = value
                cases.append((label, msg))
            stale = self.good(topic)
            stale.header.stamp = ros_codec.to_time(max(self.node.sim.time - 0.5, 0.0))
            cases.append(("stamped 0.5 s ago (past command_timeout)", stale))
            return cases
        if topic == topics.JOINT_GAINS:
            return [("kp of 1e6", ros_codec.joint_gains(np.full(12, 1e6), np.full(12, 1.0)))]
        if topic == topics.BASE_WRENCH:
            push = self.good(topic)
            push.wrench.force.y = 1e6
            return [("a push of 1e6 N", push), ("stamped 1.2 s ago", self.good(topic))]
        return []



def test_a_stale_command_is_refused_counted_and_does_not_feed_the_watchdog(executor):
    """Commands stamped older than command_timeout keep coming; the bridge refuses each,
    counts it, and falls into damping mode command_timeout after the last good command."""
    rig = BridgeRig(executor)
    rig.recover(topics.JOINT_COMMAND)
    sim = rig.node.sim
    t_good = sim.time
    stale_stamp = max(t_good - 0.5, 0.0)
    timeout = sim.settings.command_timeout
    refused_before = rig.node.counters["stale_commands"]
    while sim.time < t_good + timeout + 0.05:
        msg = rig.good(topics.JOINT_COMMAND)
        msg.header.stamp = ros_codec.to_time(stale_stamp)
        rig.publish(topics.JOINT_COMMAND, msg)
        sim.step_control()      # the lockstep watchdog's free run, as the bridge does without commands
    assert rig.node.counters["stale_commands"] - refused_before >= 1
    assert sim.damping_mode, "a stale command fed the watchdog"


# ---- state estimator (on its own) ---------------------------------------------------------------
class EstimatorRig(Rig):
    inputs = {topics.IMU: Imu, topics.JOINT_STATES: JointState, topics.FOOT_CONTACTS: JointState,
              topics.MPC_SOLUTION: JointTrajectory}
    outputs = {topics.ODOM: (Odometry, None)}
    answer_topic = topics.ODOM
    status_topic = topics.ESTIMATOR_STATUS
    accepted = {(topics.JOINT_STATES, "effort: empty"): "effort is optional (the estimator reads q and dq)",
                (topics.MPC_SOLUTION, "points: one short"): "a horizon one node shorter is a valid solution"}

    def __init__(self, executor):
        from state_estimator.estimator_node import StateEstimatorNode

        super().__init__(executor, StateEstimatorNode(context=executor.context))
        self.ctl = LocomotionController()

    def per_tick(self, t):
        from legged_density_planner.common.interfaces import ImuReading

        msgs = state_messages(standing_state(t))
        reading = ImuReading(t=t, quat=np.array([0.0, 0.0, 0.0, 1.0]), gyro=np.zeros(3), accel=np.array([0, 0, 9.81]))
        return {topics.IMU: ros_codec.imu(reading), topics.JOINT_STATES: msgs[topics.JOINT_STATES],
                topics.FOOT_CONTACTS: msgs[topics.FOOT_CONTACTS]}

    def good(self, topic):
        if topic == topics.MPC_SOLUTION:
            return standing_solution(self.ctl, self.t)
        return super().good(topic)

    def absurd(self, topic):
        if topic == topics.IMU:
            spin = self.good(topic)
            spin.angular_velocity.z = 1000.0
            return [("a gyro at 1000 rad/s", spin)]
        if topic == topics.MPC_SOLUTION:
            return WbcRig.absurd(self, topic)[:1]
        return []



# ---- density planner --------------------------------------------------------------------------
def plan_near_robot(msg: Path) -> list[str]:
    if not msg.poses:
        return ["an empty plan"]
    p = msg.poses[0].pose.position
    return [] if math.hypot(p.x, p.y) <= 1.0 else [f"a plan starting at ({p.x}, {p.y}), away from the robot"]


class PlannerRig(Rig):
    """The density planner on the paper's two-obstacle world, the robot standing at the start."""

    inputs = {topics.GOAL_POSE: PoseStamped, topics.OBSTACLES: Float64MultiArray, topics.ODOM: Odometry}
    outputs = {topics.PLAN: (Path, plan_near_robot), topics.PLAN_HORIZON: (Path, plan_near_robot)}
    answer_topic = topics.PLAN
    status_topic = topics.PLANNER_STATUS
    dt = 0.02
    max_ticks = 20
    replan_ticks = 6         # a little more than one replan period (0.1 s) of ticks
    accepted = {(topics.OBSTACLES, "data: one short"): None, (topics.OBSTACLES, "data: one long"): None}

    def __init__(self, executor):
        from rclpy.parameter import Parameter

        from legged_density_planner.planning.planner_node import DensityPlannerNode

        node = DensityPlannerNode(context=executor.context, parameter_overrides=[
            Parameter("scenario_file", value="paper_two_obstacles"), Parameter("use_scenario_goal", value=False)])
        super().__init__(executor, node)
        self.tick()
        self.publish(topics.GOAL_POSE, self.good(topics.GOAL_POSE))

    def good(self, topic):
        if topic == topics.GOAL_POSE:
            msg = PoseStamped(header=ros_codec.header(self.t))
            msg.pose.position.x, msg.pose.orientation.w = 10.0, 1.0
            return msg
        if topic == topics.OBSTACLES:
            return Float64MultiArray(data=[3.0, 0.1, 0.5, 1.5, 7.0, -1.0, 0.5, 1.5])
        return ros_codec.odometry(self.t, [0.0, 0.0, 0.27], [0, 0, 0, 1.0], np.zeros(3), np.zeros(3))

    def refresh(self):
        self.publish(topics.ODOM, self.good(topics.ODOM))

    def inject(self, topic, case, msg):
        super().inject(topic, case, msg)
        for _ in range(self.replan_ticks):     # /odom is read at the next replan
            self.tick()

    def absurd(self, topic):
        if topic == topics.GOAL_POSE:
            far = self.good(topic)
            far.pose.position.x = 1e6
            return [("a goal 1000 km away", far)]
        if topic == topics.OBSTACLES:
            return [("a disc of sensing radius 1e6 m", Float64MultiArray(data=[3.0, 0.1, 0.5, 1e6])),
                    ("a disc 1e90 m away", Float64MultiArray(data=[1e90, 0.0, 0.5, 1.5]))]
        if topic == topics.ODOM:
            far = self.good(topic)
            far.pose.pose.position.x = 1e5
            return [("the robot 100 km away", far)]
        return []


PlannerRig.accepted = {
    (topics.GOAL_POSE, "empty message"): "a goal at the odom origin with an unset stamp and frame, as a bare "
                                         "`ros2 topic pub` sends it",
    (topics.OBSTACLES, "empty message"): "no obstacles is a world (the scenario's discs stay: /obstacles adds to them)",
    (topics.OBSTACLES, "data: empty"): "no obstacles is a world (the scenario's discs stay: /obstacles adds to them)",
    (topics.OBSTACLES, "data: one short"): None, (topics.OBSTACLES, "data: one long"): None}



# ---- body planner ---------------------------------------------------------------------------------
def reference_near_robot(msg: MultiDOFJointTrajectory) -> list[str]:
    try:
        ref = ros_codec.base_reference(msg)
    except ValueError as exc:
        return [f"not a valid body reference: {exc}"]
    far = float(np.max(np.linalg.norm(ref.pos[:, :2], axis=1)))
    return [] if far <= 2.0 else [f"a reference {far:.3g} m from the robot within its horizon"]


class BodyPlannerRig(PlannerRig):
    """The body planner with the robot standing at the origin and a straight plan to (10, 0)."""

    inputs = {topics.PLAN: Path, topics.PLANNER_STATUS: DiagnosticArray, topics.ODOM: Odometry,
              topics.SEEN_MAP: OccupancyGrid, topics.PLANNER_RINGS: Float64MultiArray}
    latched = (topics.SEEN_MAP, topics.PLANNER_RINGS)
    outputs = {topics.BODY_REFERENCE: (MultiDOFJointTrajectory, reference_near_robot),
               topics.GAIT_COMMAND: (String, None)}
    answer_topic = topics.BODY_REFERENCE
    status_topic = topics.BODY_PLANNER_STATUS
    dt = 0.01
    max_ticks = 30
    replan_ticks = 6         # a little more than one publish period (0.05 s)
    accepted = {(topics.PLAN, "poses: one short"): "a plan one pose shorter is a plan",
                (topics.PLAN, "poses: one long"): "a plan with its last pose twice is a plan",
                (topics.PLANNER_STATUS, "header.frame_id = 'elsewhere'"): "a status has no frame",
                (topics.PLANNER_STATUS, "status[0].values: one short"): "the stop_reason may be left out (none)",
                (topics.PLANNER_STATUS, "status[0].values: one long"): "a value twice: the last one counts",
                (topics.PLANNER_STATUS, "status[0].values: empty"): "no values: no stop_reason",
                (topics.PLANNER_STATUS, "status[0].values: 100000 elements"): None,
                (topics.SEEN_MAP, "stamp far in the past"): "what was seen stays seen (the world is static): an "
                                                            "old map is still true",
                (topics.PLANNER_RINGS, "empty message"): "no rings: a world without obstacles",
                (topics.PLANNER_RINGS, "data: empty"): "no rings: a world without obstacles",
                (topics.PLANNER_RINGS, "a disc of 1 km round the robot"): "a robot in a (merged) disc leaves it "
                "along the planner's escape polyline: no disc caps the speed inside itself",
                (topics.PLANNER_RINGS, "a ring 1 nm wide on the way"): "a valid ring (the planner refuses s <= r); "
                "it holds none of the path's points, 2 cm apart"}

    def __init__(self, executor):
        from body_planner.body_planner_node import BodyPlannerNode

        Rig.__init__(self, executor, BodyPlannerNode(context=executor.context))
        self.tick()

    def refresh(self):
        super().refresh()
        self.publish(topics.PLAN, self.good(topics.PLAN))

    def good(self, topic):
        from rclpy.serialization import deserialize_message

        from legged_density_planner.ros import cdr

        if topic == topics.PLAN:
            x = np.linspace(0.0, 10.0, 101)
            raw = cdr.encode_path(self.t, self.t + x / 0.5, np.column_stack([x, np.zeros_like(x), np.zeros_like(x)]))
            return deserialize_message(raw, Path)
        if topic == topics.PLANNER_STATUS:
            return ros_codec.status(self.t, "density_planner_node", "OK", "planning", {"stop_reason": ""})
        if topic == topics.SEEN_MAP:       # all of a 30 m square round the robot seen: no sight limit
            from legged_density_planner.common.seen_map import FREE, SeenMap

            seen = SeenMap.empty(0.0, 0.0, 30.0, 0.1)
            seen.cells[:] = FREE
            return ros_codec.seen_map(self.t, seen)
        if topic == topics.PLANNER_RINGS:   # a post beside the way, its ring (0.4 m) slows the walk
            return Float64MultiArray(data=[3.0, 1.1, 0.85, 1.25])
        return super().good(topic)

    def absurd(self, topic):
        if topic == topics.PLAN:
            far = self.good(topic)
            for p in far.poses:
                p.pose.position.x += 1000.0
            return [("a plan starting a kilometre away", far)]
        if topic == topics.PLANNER_STATUS:
            return [("a status of another node", ros_codec.status(self.t, "impostor", "OK", "", {"stop_reason": "x"}))]
        if topic == topics.SEEN_MAP:
            odd = self.good(topic)
            odd.data[0] = 50            # not -1, 0 or 100
            return [("a cell of 50", odd)]
        if topic == topics.PLANNER_RINGS:
            return [("a disc of 1 km round the robot", Float64MultiArray(data=[0.0, 0.0, 1000.0, 1001.0])),
                    ("a ring 1 nm wide on the way", Float64MultiArray(data=[5.0, 0.0, 0.5, 0.5 + 1e-9])),
                    ("a disc 1e90 m away", Float64MultiArray(data=[1e90, 0.0, 0.5, 1.5]))]
        return super().absurd(topic)


BodyPlannerRig.accepted.pop((topics.PLANNER_STATUS, "status[0].values: 100000 elements"))



# ---- obstacle mapper ------------------------------------------------------------------------------
def rows_in_range(msg) -> list[str]:
    data = np.asarray(msg.data, float)
    if data.size % 4:
        return [f"{data.size} values: not rows of 4"]
    rows = data.reshape(-1, 4)
    bad = ~np.all(np.isfinite(rows), axis=1) | (rows[:, 2] <= 0) | (rows[:, 2] > 2.0) | (rows[:, 3] <= rows[:, 2])
    return [f"row {i} {rows[i].tolist()}" for i in np.flatnonzero(bad)]


class MapperRig(Rig):
    """The obstacle mapper with the robot at the origin and a 0.5 m cylinder 3 m ahead: a scan and
    an /odom every tick (the scan first: it waits for the /odom of its stamp)."""

    inputs = {topics.SCAN: LaserScan, topics.ODOM: Odometry}
    outputs = {topics.OBSTACLES: (Float64MultiArray, rows_in_range), topics.SEEN_MAP: (OccupancyGrid, None)}
    status_topic = topics.MAPPER_STATUS
    dt = 0.025
    max_ticks = 20
    accepted = {(topics.SCAN, "ranges[540] = inf"): "+inf is a beam without a return (REP 117)",
                (topics.SCAN, "ranges[540] = 1e300"): "1e300 is +inf as the message's float32: no return"}

    def __init__(self, executor):
        import sys

        sys.path.insert(0, str(__import__("pathlib").Path(__file__).parent))
        from scan_truth import true_ranges

        from legged_density_planner.common.lidar import LidarSpec
        from obstacle_mapper.mapper_node import ObstacleMapperNode

        self.spec = LidarSpec()
        self.ranges = true_ranges(self.spec, [0.0, 0.0, 0.3], (0.0, 0.0, 0.0), [(3.0, 0.0, 0.5)])
        super().__init__(executor, ObstacleMapperNode(context=executor.context))

    def per_tick(self, t):
        cov = np.zeros((6, 6))
        cov[0, 0] = cov[1, 1] = 1e-4
        return {topics.SCAN: ros_codec.laser_scan(t, self.spec, self.ranges),
                topics.ODOM: ros_codec.odometry(t, [0.0, 0.0, 0.3], [0, 0, 0, 1.0], np.zeros(3), np.zeros(3),
                                                pose_cov=cov)}

    def answered_since(self, count: int) -> bool:
        return self.node.core.counters["scans"] > count

    def recover(self, topic):
        count = self.node.core.counters["scans"]
        for _ in range(self.max_ticks):
            self.tick()
            if self.answered_since(count):
                return
        raise AssertionError(f"no scan mapped within {self.max_ticks} ticks (case {self.sink.case})")

    def absurd(self, topic):
        if topic == topics.SCAN:
            far = self.good(topic)
            far.range_max = 1e4
            return [("a lidar of 10 km", far)]
        cov = self.good(topic)
        cov.pose.covariance[0] = -1.0
        return [("a negative position variance", cov)]


# ---- stand controller and the control loop's feed from an NMPC process -------------------------------
class StandRig(Rig):
    """stand_node answering the bridge's /joint_states (it has no status topic: its refusals are
    counted and logged)."""

    inputs = {topics.JOINT_STATES: JointState}
    outputs = {topics.JOINT_COMMAND: (JointState, within_joint_limits), topics.JOINT_GAINS: (JointState, gains_in_range)}
    answer_topic = topics.JOINT_COMMAND
    accepted = {(topics.JOINT_STATES, "effort: empty"): "effort is optional"}

    def __init__(self, executor):
        from mujoco_bridge.stand_node import StandNode

        super().__init__(executor, StandNode(context=executor.context))

    def per_tick(self, t):
        return {topics.JOINT_STATES: state_messages(standing_state(t))[topics.JOINT_STATES]}


class FeedRig(Rig):
    """The control loop's TopicMpcFeed (the loop of ``--processes``, its NMPC in another process):
    a solution is taken when ``latest()`` becomes it."""

    inputs = {topics.MPC_SOLUTION: JointTrajectory}
    outputs = {}
    accepted = WbcRig.accepted

    def __init__(self, executor):
        from legged_density_planner.ros.inputs import InputRefusals
        from mujoco_bridge.mpc_client import TopicMpcFeed

        node = Node("control_loop_under_test", context=executor.context)
        node.refusals = InputRefusals(node)
        super().__init__(executor, node)
        self.feed = TopicMpcFeed(node, lambda: None, retry_after=DT, refusals=node.refusals,
                                 robot_state=lambda: standing_state(self.t), now=lambda: self.t)
        self.ctl = LocomotionController()

    def good(self, topic):
        return standing_solution(self.ctl, self.t)

    def recover(self, topic):
        before = self.feed.latest()
        self.tick()
        self.publish(topic, self.good(topic))
        assert self.feed.latest() is not before, f"a good solution not taken after case {self.sink.case}"
        assert self.feed.ready(self.t)

    absurd = WbcRig.absurd


@pytest.mark.parametrize("rig_type", [StandRig, FeedRig])
def test_stand_node_and_the_control_loops_mpc_feed_refuse_hostile_inputs(executor, rig_type):
    (topic,) = rig_type.inputs
    exercise(rig_type(executor), topic)


RIGS = (WbcRig, NmpcRig, BridgeRig, EstimatorRig, PlannerRig, BodyPlannerRig, MapperRig, StandRig, FeedRig)
WITH_STATUS = RIGS[:7]      # stand_node has no status topic; the feed reports on the bridge's


@pytest.mark.parametrize("rig_type, topic", [(r, t) for r in WITH_STATUS for t in r.inputs],
                         ids=[f"{r.__name__}-{t}" for r in WITH_STATUS for t in r.inputs])
def test_every_node_refuses_hostile_inputs(executor, rig_type, topic):
    rig = rig_type(executor)
    exercise(rig, topic)
    check_status(rig)


def table() -> str:
    """The README's table: per node and input topic, the cases tried, refused and taken (why)."""
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor

    rows = ["| node | topic | cases | refused | taken as valid (why) |", "|---|---|---|---|---|"]
    for rig_type in RIGS:
        for topic in rig_type.inputs:
            ctx = Context()
            rclpy.init(context=ctx)
            executor = SingleThreadedExecutor(context=ctx)
            rig = rig_type(executor)
            results = exercise(rig, topic)
            taken = sorted({r[len("taken: "):] + f" ({c})" for c, r in results if r.startswith("taken")})
            refused = sum(r.startswith("refused") for _, r in results)
            rows.append(f"| {rig.node.get_name()} | `{rig.node.resolve_topic_name(topic)}` | {len(results)} | {refused} | {'; '.join(taken)} |")
            executor.shutdown()
            rclpy.shutdown(context=ctx)
    return "\n".join(rows)


if __name__ == "__main__":      # python test/test_hostile_inputs.py: the table for the README
    print(table())
