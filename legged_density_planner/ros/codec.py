"""Conversions between the cores' plain arrays and the standard ROS 2 messages.

Shared by every node, so a layout (joint order, foot-contact array, marker
namespaces) is written once. Imports message packages only, never rclpy.Node.
"""

from __future__ import annotations

import math
import struct

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Point, Pose, Quaternion, Twist, Vector3
from nav_msgs.msg import Odometry
from sensor_msgs.msg import JointState
from std_msgs.msg import Header
from visualization_msgs.msg import Marker, MarkerArray

from legged_density_planner.common import robot
from legged_density_planner.ros import topics
from legged_density_planner.common.interfaces import MpcOutput
from legged_density_planner.common.interfaces import SwingTrajectory
from legged_density_planner.common.interfaces import RobotState
from legged_density_planner.common.rotations import quat_to_matrix
from legged_density_planner.common.interfaces import BaseReference

ODOM_FRAME = "odom"
BASE_FRAME = "base"


def to_time(seconds: float) -> Time:
    sec = math.floor(seconds)
    nanosec = int(round((seconds - sec) * 1e9))
    if nanosec >= 1_000_000_000:
        sec, nanosec = sec + 1, nanosec - 1_000_000_000
    return Time(sec=int(sec), nanosec=nanosec)


def from_time(stamp: Time) -> float:
    return stamp.sec + stamp.nanosec * 1e-9


def header(seconds: float, frame: str = ODOM_FRAME) -> Header:
    return Header(stamp=to_time(seconds), frame_id=frame)


# ---- joints -------------------------------------------------------------------------
def joint_state(seconds: float, q, dq, tau) -> JointState:
    return JointState(header=header(seconds, ""), name=list(robot.JOINT_NAMES),
                      position=[float(v) for v in q], velocity=[float(v) for v in dq],
                      effort=[float(v) for v in tau])


def joint_command(seconds: float, q_des, qd_des, tau_ff) -> JointState:
    """The bridge's command: position = q*, velocity = qd*, effort = tau_ff, per named joint."""
    return joint_state(seconds, q_des, qd_des, tau_ff)


def joint_gains(kp, kd) -> JointState:
    """The bridge's PD gains: position = Kp, velocity = Kd, per named joint."""
    return JointState(name=list(robot.JOINT_NAMES), position=[float(v) for v in kp],
                      velocity=[float(v) for v in kd])


def joint_arrays(msg: JointState) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(q, dq, effort) of a JointState reordered to the canonical joint order by name."""
    perm = robot.permutation(list(msg.name), robot.JOINT_NAMES)
    return (np.asarray(msg.position, float)[perm], np.asarray(msg.velocity, float)[perm],
            np.asarray(msg.effort, float)[perm] if len(msg.effort) else np.zeros(len(perm)))


# ---- base ---------------------------------------------------------------------------
def odometry(seconds: float, pos, quat_xyzw, lin_vel_body, ang_vel_body) -> Odometry:
    """Pose in ``odom``, twist in the ``base`` frame (REP 105 / nav_msgs convention)."""
    msg = Odometry(header=header(seconds), child_frame_id=BASE_FRAME)
    msg.pose.pose = Pose(position=Point(x=float(pos[0]), y=float(pos[1]), z=float(pos[2])),
                         orientation=Quaternion(x=float(quat_xyzw[0]), y=float(quat_xyzw[1]),
                                                z=float(quat_xyzw[2]), w=float(quat_xyzw[3])))
    msg.twist.twist = Twist(
        linear=Vector3(x=float(lin_vel_body[0]), y=float(lin_vel_body[1]), z=float(lin_vel_body[2])),
        angular=Vector3(x=float(ang_vel_body[0]), y=float(ang_vel_body[1]), z=float(ang_vel_body[2])))
    return msg


def odometry_arrays(msg: Odometry):
    """(position (3,), quaternion xyzw (4,), linear velocity in base (3,), angular in base (3,))."""
    p, o = msg.pose.pose.position, msg.pose.pose.orientation
    v, w = msg.twist.twist.linear, msg.twist.twist.angular
    return (np.array([p.x, p.y, p.z]), np.array([o.x, o.y, o.z, o.w]),
            np.array([v.x, v.y, v.z]), np.array([w.x, w.y, w.z]))


# ---- feet ---------------------------------------------------------------------------
# /foot_contacts: a sensor_msgs/JointState used as a stamped, named vector: name is
# FOOT_CHANNELS, position the values (contact 1.0 / 0.0, and the force of the floor
# on the foot in the world frame, N); velocity and effort stay empty.
FOOT_CHANNELS = tuple(f"{leg}_{field}" for leg in topics.FOOT_ORDER for field in topics.CONTACT_FIELDS)


def foot_contacts(seconds: float, contact, force) -> JointState:
    table = np.column_stack([np.asarray(contact, float), np.asarray(force, float)])
    return JointState(header=header(seconds), name=list(FOOT_CHANNELS),
                      position=[float(v) for v in table.ravel()])


def foot_contact_arrays(msg: JointState) -> tuple[np.ndarray, np.ndarray]:
    """(contact flags (4,) bool, forces (4, 3)) from a /foot_contacts message (by name)."""
    try:
        perm = robot.permutation(list(msg.name), FOOT_CHANNELS)
        values = np.asarray(msg.position, float)[perm]
    except (KeyError, IndexError) as exc:
        raise ValueError(f"foot contacts need channels {FOOT_CHANNELS}: {exc}") from exc
    table = values.reshape(len(topics.FOOT_ORDER), len(topics.CONTACT_FIELDS))
    return table[:, 0] > 0.5, table[:, 1:4].copy()


# ---- obstacles ----------------------------------------------------------------------
def cylinder_markers(seconds: float, cylinders, height: float, namespace: str = "obstacles",
                     rgba=(0.8, 0.3, 0.2, 0.9)) -> MarkerArray:
    """One CYLINDER marker per (x, y, radius), standing on the floor, plus a DELETEALL first."""
    out = MarkerArray(markers=[Marker(header=header(seconds), ns=namespace, action=Marker.DELETEALL)])
    for k, (x, y, radius) in enumerate(cylinders):
        m = Marker(header=header(seconds), ns=namespace, id=k, type=Marker.CYLINDER, action=Marker.ADD)
        m.pose.position = Point(x=float(x), y=float(y), z=height / 2)
        m.pose.orientation.w = 1.0
        m.scale = Vector3(x=2 * float(radius), y=2 * float(radius), z=float(height))
        m.color.r, m.color.g, m.color.b, m.color.a = (float(c) for c in rgba)
        out.markers.append(m)
    return out


# ---- status -------------------------------------------------------------------------
LEVELS = {"OK": DiagnosticStatus.OK, "WARN": DiagnosticStatus.WARN,
          "ERROR": DiagnosticStatus.ERROR, "STALE": DiagnosticStatus.STALE}


def status(seconds: float, name: str, level: str, message: str, values: dict) -> DiagnosticArray:
    st = DiagnosticStatus(level=LEVELS[level], name=name, message=message, hardware_id="go1",
                          values=[KeyValue(key=str(k), value=str(v)) for k, v in values.items()])
    return DiagnosticArray(header=header(seconds, ""), status=[st])


def status_values(msg: DiagnosticArray) -> dict[str, str]:
    return {kv.key: kv.value for kv in msg.status[0].values}


# ---- MPC solution (centroidal_nmpc -> wbc_qp) ---------------------------------------
# A trajectory_msgs/JointTrajectory of named scalar channels. header.stamp is the
# time of the state the MPC solved from; point k (time_from_start = k dt) holds
# node k: the forces and contacts of node k (the last point repeats node N-1),
# and the predicted centroidal state x_k. Per-solution constants (swing plans,
# status, the time of the next update) are repeated in every point.
STATE_CHANNELS = ("com_x", "com_y", "com_z", "roll", "pitch", "yaw",
                  "hlin_x", "hlin_y", "hlin_z", "hang_x", "hang_y", "hang_z")
SWING_FIELDS = ("active", "t0", "t1", "x0", "y0", "z0", "x1", "y1", "z1", "height")
MPC_CHANNELS = (
    tuple(f"{leg}_f{a}" for leg in robot.LEGS for a in "xyz")
    + tuple(f"{leg}_contact" for leg in robot.LEGS)
    + STATE_CHANNELS
    + tuple(f"{leg}_swing_{f}" for leg in robot.LEGS for f in SWING_FIELDS)
    + tuple(f"{leg}_stance_now" for leg in robot.LEGS)
    + ("ok", "request_stand", "next_update", "gait_is_stand")
)


def mpc_solution(out, next_update: float):
    """Encode a centroidal_nmpc.controller.MpcOutput."""
    from builtin_interfaces.msg import Duration
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    n = len(out.forces)
    swing = []
    for traj in out.swing:
        if traj is None:
            swing += [0.0] * len(SWING_FIELDS)
        else:
            swing += [1.0, traj.t0, traj.t1, *traj.start, *traj.end, traj.height]
    constants = swing + [float(v) for v in out.stance_now] + [
        float(out.ok), float(out.request_stand), float(next_update), float(out.gait == "stand")]
    msg = JointTrajectory(header=header(out.t0), joint_names=list(MPC_CHANNELS))
    for k in range(n + 1):
        node = min(k, n - 1)
        values = np.concatenate([out.forces[node], out.contacts[node].astype(float), out.states[k], constants])
        t = k * out.dt
        sec = int(math.floor(t))
        msg.points.append(JointTrajectoryPoint(
            positions=[float(v) for v in values],
            time_from_start=Duration(sec=sec, nanosec=int(round((t - sec) * 1e9)))))
    return msg


def mpc_output(msg):
    """Decode /mpc/solution into (MpcOutput, next_update). Raises ValueError on a bad layout."""

    if tuple(msg.joint_names) != MPC_CHANNELS:
        raise ValueError("MPC solution has an unexpected channel layout")
    table = np.array([p.positions for p in msg.points], dtype=float)
    if table.ndim != 2 or table.shape[0] < 2 or not np.all(np.isfinite(table)):
        raise ValueError("MPC solution must have >= 2 finite points")
    col = {name: i for i, name in enumerate(MPC_CHANNELS)}
    forces = table[:-1, col["FL_fx"]:col["RR_fz"] + 1]
    contacts = table[:-1, col["FL_contact"]:col["RR_contact"] + 1] > 0.5
    states = table[:, col["com_x"]:col["hang_z"] + 1]
    row = table[0]
    swing = []
    for leg in robot.LEGS:
        v = [row[col[f"{leg}_swing_{f}"]] for f in SWING_FIELDS]
        swing.append(SwingTrajectory(start=np.array(v[3:6]), end=np.array(v[6:9]), t0=v[1], t1=v[2],
                                     height=v[9]) if v[0] > 0.5 else None)
    p1 = msg.points[1].time_from_start
    dt = p1.sec + p1.nanosec * 1e-9
    out = MpcOutput(t0=from_time(msg.header.stamp), dt=dt, forces=forces, contacts=contacts, states=states,
                    swing=tuple(swing), stance_now=np.array([row[col[f"{leg}_stance_now"]] > 0.5
                                                             for leg in robot.LEGS]),
                    gait="stand" if row[col["gait_is_stand"]] > 0.5 else "walking",
                    ok=row[col["ok"]] > 0.5, status="", timings_ms={},
                    request_stand=row[col["request_stand"]] > 0.5)
    return out, float(row[col["next_update"]])


def starts_with_stamp(msg_class: type) -> bool:
    """Whether a message type's first field is a Header or a Time (its CDR starts with the stamp)."""
    first = next(iter(msg_class.get_fields_and_field_types().values()), None)
    return first in ("std_msgs/Header", "builtin_interfaces/Time")


def cdr_stamp_ns(raw: bytes) -> int | None:
    """The leading builtin_interfaces/Time (sec, nanosec) of a CDR-serialized message, in ns.

    Bytes 0-3 are the encapsulation header (byte 1: 1 little endian, 0 big endian), then
    int32 sec and uint32 nanosec. None if ``raw`` is too short or not plain CDR.
    """
    if len(raw) < 12 or raw[0] != 0 or raw[1] not in (0, 1):
        return None
    sec, nanosec = struct.unpack_from("<iI" if raw[1] == 1 else ">iI", raw, 4)
    return sec * 1_000_000_000 + nanosec


class StateAssembler:
    """Joins /odom, /joint_states and /foot_contacts of the same stamp into a RobotState.

    The bridge publishes the three per tick with one stamp; a node calls ``add_*``
    from its callbacks and gets the RobotState back once all three of a stamp are in.
    A message that cannot be decoded raises ValueError naming what is wrong.
    """

    def __init__(self):
        self._parts: dict[str, tuple[float, object]] = {}
        self.last = None

    def _add(self, kind: str, stamp: float, value):
        self._parts[kind] = (stamp, value)
        if len(self._parts) < 3 or len({s for s, _ in self._parts.values()}) != 1:
            return None

        (pos, quat, v_body, w_body) = self._parts["odom"][1]
        q, dq = self._parts["joints"][1]
        contact = self._parts["contacts"][1]
        state = RobotState(t=stamp, base_pos=pos, base_quat=quat,
                           base_lin_vel=quat_to_matrix(quat) @ v_body, base_ang_vel=w_body,
                           q=q, dq=dq, foot_contact=contact)
        self._parts.clear()
        self.last = state
        return state

    def add_odom(self, msg: Odometry):
        return self._add("odom", from_time(msg.header.stamp), odometry_arrays(msg))

    def add_joints(self, msg: JointState):
        try:
            q, dq, _ = joint_arrays(msg)
        except (KeyError, IndexError) as exc:
            raise ValueError(f"joint state: {exc}") from exc
        return self._add("joints", from_time(msg.header.stamp), (q, dq))

    def add_contacts(self, msg: JointState):
        contact, _ = foot_contact_arrays(msg)
        return self._add("contacts", from_time(msg.header.stamp), contact)


# ---- base reference (body_planner -> centroidal_nmpc) ----------------------------------
# A trajectory_msgs/MultiDOFJointTrajectory with one "joint", "base": header.stamp is the
# reference's start time t0 (sim time), frame odom; point k at t0 + time_from_start holds
# the base pose (transforms[0]: translation x, y, z and a yaw-only rotation) and its
# velocity (velocities[0]: linear world-frame velocity, angular.z the yaw rate).
BASE_JOINT = "base"


def base_reference_msg(reference):
    """Encode a centroidal_nmpc.reference.BaseReference (unwrapped yaw is wrapped in the quaternion)."""
    from builtin_interfaces.msg import Duration
    from geometry_msgs.msg import Transform
    from trajectory_msgs.msg import MultiDOFJointTrajectory, MultiDOFJointTrajectoryPoint

    t0 = float(reference.times[0])
    msg = MultiDOFJointTrajectory(header=header(t0), joint_names=[BASE_JOINT])
    for t, p, yaw, v, w in zip(reference.times, reference.pos, reference.yaw, reference.vel,
                               reference.yaw_rate):
        tr = Transform()
        tr.translation.x, tr.translation.y, tr.translation.z = (float(c) for c in p)
        tr.rotation.z, tr.rotation.w = math.sin(yaw / 2), math.cos(yaw / 2)
        tw = Twist()
        tw.linear.x, tw.linear.y, tw.linear.z = (float(c) for c in v)
        tw.angular.z = float(w)
        dt = float(t) - t0
        sec = int(math.floor(dt))
        msg.points.append(MultiDOFJointTrajectoryPoint(
            transforms=[tr], velocities=[tw],
            time_from_start=Duration(sec=sec, nanosec=min(int(round((dt - sec) * 1e9)), 999_999_999))))
    return msg


def base_reference(msg):
    """Decode /body_reference into a BaseReference (yaw unwrapped along the points).

    Raises ValueError naming what is wrong (layout, empty, not finite, times not increasing)."""

    if list(msg.joint_names) != [BASE_JOINT]:
        raise ValueError(f"body reference must have joint_names ['{BASE_JOINT}'], got {list(msg.joint_names)}")
    if not msg.points:
        raise ValueError("body reference has no points")
    t0 = from_time(msg.header.stamp)
    rows = []
    for k, pt in enumerate(msg.points):
        if len(pt.transforms) != 1 or len(pt.velocities) != 1:
            raise ValueError(f"body reference point {k} needs one transform and one velocity")
        tr, tw = pt.transforms[0], pt.velocities[0]
        yaw = 2.0 * math.atan2(tr.rotation.z, tr.rotation.w)
        rows.append([t0 + pt.time_from_start.sec + pt.time_from_start.nanosec * 1e-9,
                     tr.translation.x, tr.translation.y, tr.translation.z, yaw,
                     tw.linear.x, tw.linear.y, tw.linear.z, tw.angular.z])
    a = np.array(rows, float)
    if not np.all(np.isfinite(a)):
        raise ValueError("body reference is not finite")
    return BaseReference(times=a[:, 0], pos=a[:, 1:4], yaw=np.unwrap(a[:, 4]), vel=a[:, 5:8], yaw_rate=a[:, 8])


def subscribe_robot_state(node, on_state, counters: dict, qos, wanted=None) -> StateAssembler:
    """Subscribe ``node`` to /odom, /joint_states and /foot_contacts; call ``on_state(RobotState)``
    once per tick when all three of a stamp are in. A message that cannot be decoded is
    refused with a log line and counted in ``counters["rejected_inputs"]``.

    ``wanted(t) -> bool``: for a node that needs only some ticks (the NMPC: one in 15). The
    subscriptions are then raw, each message's stamp is read from its CDR bytes and only
    the wanted ticks are deserialized: a skipped 500 Hz message costs the executor, not the
    message's conversion to Python objects.
    """
    from rclpy.serialization import deserialize_message

    assembler = StateAssembler()

    def guard(add, msg_type):
        def callback(msg):
            if wanted is not None:
                stamp = cdr_stamp_ns(msg)
                if stamp is not None and not wanted(stamp * 1e-9):
                    return
                msg = deserialize_message(msg, msg_type)
            try:
                state = add(msg)
            except ValueError as exc:
                counters["rejected_inputs"] = counters.get("rejected_inputs", 0) + 1
                node.get_logger().error(f"state message rejected: {exc}", throttle_duration_sec=1.0)
                return
            if state is not None:
                on_state(state)
        return callback

    raw = wanted is not None
    for msg_type, topic, add in ((Odometry, topics.ODOM, assembler.add_odom),
                                 (JointState, topics.JOINT_STATES, assembler.add_joints),
                                 (JointState, topics.FOOT_CONTACTS, assembler.add_contacts)):
        node.create_subscription(msg_type, topic, guard(add, msg_type), qos, raw=raw)
    return assembler


class LatestMessage:
    """The newest message of a topic that a node reads at its own rate, decoded on demand.

    The subscription (depth 1, best effort: a lost sample is replaced by the next one)
    belongs to a hidden helper node (``_<node>_<topic>``) that no executor spins, so an
    arriving message wakes nobody: DDS keeps the newest sample and :meth:`take` takes and
    deserializes it. (A reliable depth-1 reader here went with more 100 ms stalls of the
    bridge in realtime runs.) A 10 Hz planner reading 250-500 Hz /odom
    costs nothing per /odom message; a raw callback per message, as before, cost every
    reader an executor wake-up. ``take()`` returns the message, or None when nothing new
    has arrived since the last take.
    """

    def __init__(self, node, msg_type, topic: str, qos):
        from rclpy.node import Node
        from rclpy.parameter import Parameter
        from rclpy.qos import QoSProfile, ReliabilityPolicy

        name = f"_{node.get_name()}_{topic.strip('/').replace('/', '_')}"
        self._node = Node(name, namespace=node.get_namespace(), context=node.context, enable_rosout=False,
                          start_parameter_services=False,
                          parameter_overrides=[Parameter("start_type_description_service", value=False)])
        self._type = msg_type
        self._sub = self._node.create_subscription(
            msg_type, topic, lambda _msg: None,
            QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT, durability=qos.durability), raw=True)

    def take_raw(self) -> bytes | None:
        """The newest message's CDR bytes (None: nothing new)."""
        newest = None
        with self._sub.handle:
            while (taken := self._sub.handle.take_message(self._type, True)) is not None:
                newest = taken[0]
        return newest

    def take(self):
        from rclpy.serialization import deserialize_message

        raw = self.take_raw()
        return None if raw is None else deserialize_message(raw, self._type)

    def destroy(self) -> None:
        self._node.destroy_node()
