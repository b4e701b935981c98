"""Conversions between the cores' plain arrays and the standard ROS 2 messages.

Shared by every node, so a layout (joint order, foot-contact array, marker
namespaces) is written once. Imports message packages only, never rclpy.Node.
"""

from __future__ import annotations

import math

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Point, Pose, Quaternion, Twist, Vector3
from nav_msgs.msg import Odometry
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, Header, MultiArrayDimension
from visualization_msgs.msg import Marker, MarkerArray

from legged_density_planner import robot, topics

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
def foot_contacts(contact, force) -> Float64MultiArray:
    """4 x 4 array: rows FL FR RL RR, columns (contact, fx, fy, fz) in the world frame."""
    table = np.column_stack([np.asarray(contact, float), np.asarray(force, float)])
    msg = Float64MultiArray()
    n_feet, n_fields = len(topics.FOOT_ORDER), len(topics.CONTACT_FIELDS)
    msg.layout.dim = [
        MultiArrayDimension(label="foot:" + ",".join(topics.FOOT_ORDER), size=n_feet,
                            stride=n_feet * n_fields),
        MultiArrayDimension(label="field:" + ",".join(topics.CONTACT_FIELDS), size=n_fields,
                            stride=n_fields),
    ]
    msg.data = [float(v) for v in table.ravel()]
    return msg


def foot_contact_arrays(msg: Float64MultiArray) -> tuple[np.ndarray, np.ndarray]:
    """(contact flags (4,) bool, forces (4, 3)) from a /foot_contacts message."""
    table = np.asarray(msg.data, float).reshape(len(topics.FOOT_ORDER), len(topics.CONTACT_FIELDS))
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
