"""Conversions between the cores' plain arrays and the standard ROS 2 messages.

Shared by every node, so a layout (joint order, foot-contact array, marker
namespaces) is written once. Imports message packages only, never rclpy.Node. The
layouts that are read back offline (odometry, foot contacts, MPC solution, body
reference) and their decoders live in :mod:`legged_density_planner.ros.layout`, which
needs no ROS install, and are re-exported here.
"""

from __future__ import annotations

import array
import math
import struct

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Point, Pose, Quaternion, Twist, Vector3
from nav_msgs.msg import OccupancyGrid, Odometry
from sensor_msgs.msg import Imu, JointState, LaserScan
from std_msgs.msg import Header
from visualization_msgs.msg import Marker, MarkerArray

from legged_density_planner.common import faults as fault_specs, robot
from legged_density_planner.common.interfaces import ImuReading, RobotState, SensorReadings
from legged_density_planner.common.lidar import LIDAR_FRAME
from legged_density_planner.common.rotations import quat_to_matrix
from legged_density_planner.common.seen_map import SeenMap
from legged_density_planner.common.validation import finite_number
from legged_density_planner.ros import cdr, layout, topics
from legged_density_planner.ros.inputs import check_frame, check_numbers, check_solution_near, check_stamp
# the layouts and their decoders (rclpy-free, shared with the offline bag reader)
from legged_density_planner.ros.layout import (BASE_JOINT, FOOT_CHANNELS, MPC_CHANNELS,  # noqa: F401
                                               STATE_CHANNELS, SWING_FIELDS, base_reference,
                                               foot_contact_arrays, from_time, mpc_output,
                                               odometry_arrays, status_values)
from legged_density_planner.ros.topics import BASE_FRAME, ODOM_FRAME  # noqa: F401 - the frames, rclpy-free


def to_time(seconds: float) -> Time:
    sec, nanosec = cdr.to_sec_nanosec(seconds)
    return Time(sec=sec, nanosec=nanosec)


def header(seconds: float, frame: str = ODOM_FRAME) -> Header:
    return Header(stamp=to_time(seconds), frame_id=frame)


def _doubles(values) -> array.array:
    """A sequence<double> field's value: an array('d'), which rclpy's setters take without a
    per-element check (a list of floats is checked element by element)."""
    out = array.array("d")
    out.frombytes(np.ascontiguousarray(values, dtype=float).ravel().tobytes())
    return out


def _covariance(values) -> np.ndarray:
    """A fixed-size double[] field's value: a float64 numpy array, which rclpy takes as it is."""
    return np.array(values, dtype=float).ravel()


# ---- joints -------------------------------------------------------------------------
def joint_state(seconds: float, q, dq, tau) -> JointState:
    return JointState(header=header(seconds, ""), name=list(robot.JOINT_NAMES),
                      position=_doubles(q), velocity=_doubles(dq), effort=_doubles(tau))


def joint_command(seconds: float, q_des, qd_des, tau_ff) -> JointState:
    """The bridge's command: position = q*, velocity = qd*, effort = tau_ff, per named joint."""
    return joint_state(seconds, q_des, qd_des, tau_ff)


# The state topics as CDR bytes (ros.cdr), for the publishers of every tick: what rclpy reads
# as the messages above (test_cdr), without a Python object per field.
_JOINTS = cdr.JointStateEncoder(robot.JOINT_NAMES)


def joint_state_bytes(seconds: float, q, dq, tau) -> bytes:
    """:func:`joint_state` (and :func:`joint_command`) as CDR bytes."""
    return _JOINTS.encode(seconds, q, dq, tau)


def joint_gains(kp, kd) -> JointState:
    """The bridge's PD gains: position = Kp, velocity = Kd, per named joint."""
    return JointState(name=list(robot.JOINT_NAMES), position=_doubles(kp), velocity=_doubles(kd))


def named_values(msg, expected, fields=("position", "velocity", "effort"), optional=("effort",)) -> list:
    """The arrays ``fields`` of a JointState-like ``msg`` reordered from ``msg.name`` to ``expected``;
    ValueError for unknown, duplicated or missing names, or an array whose length is not the
    number of names (an ``optional`` one may be empty, read as zeros)."""
    names = list(msg.name)
    if len(set(names)) != len(names):
        raise ValueError(f"name has duplicated entries: {sorted({n for n in names if names.count(n) > 1})}")
    unknown = [n for n in names if n not in expected]
    missing = [n for n in expected if n not in names]
    if unknown or missing:
        raise ValueError(f"name must be exactly {list(expected)}: unknown {unknown}, missing {missing}")
    perm = robot.permutation(names, expected)
    out = []
    for field in fields:
        values = np.asarray(getattr(msg, field), float)
        if field in optional and values.size == 0:
            out.append(np.zeros(len(names)))
            continue
        if values.shape != (len(names),):
            raise ValueError(f"{field} has {values.size} values for {len(names)} names")
        out.append(values[perm])
    return out


def joint_arrays(msg: JointState) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(q, dq, effort) of a JointState reordered to the canonical joint order by name
    (ValueError naming what is wrong: see :func:`named_values`)."""
    q, dq, tau = named_values(msg, robot.JOINT_NAMES)
    return q, dq, tau


# ---- base ---------------------------------------------------------------------------
def odometry(seconds: float, pos, quat_xyzw, lin_vel_body, ang_vel_body, pose_cov=None,
             twist_cov=None) -> Odometry:
    """Pose in ``odom``, twist in the ``base`` frame (REP 105 / nav_msgs convention); the
    covariances (6, 6) row-major as nav_msgs has them (x, y, z, rotation about x, y, z)."""
    msg = Odometry(header=header(seconds), child_frame_id=BASE_FRAME)
    if pose_cov is not None:
        msg.pose.covariance = _covariance(pose_cov)
    if twist_cov is not None:
        msg.twist.covariance = _covariance(twist_cov)
    msg.pose.pose = Pose(position=Point(x=float(pos[0]), y=float(pos[1]), z=float(pos[2])),
                         orientation=Quaternion(x=float(quat_xyzw[0]), y=float(quat_xyzw[1]),
                                                z=float(quat_xyzw[2]), w=float(quat_xyzw[3])))
    msg.twist.twist = Twist(
        linear=Vector3(x=float(lin_vel_body[0]), y=float(lin_vel_body[1]), z=float(lin_vel_body[2])),
        angular=Vector3(x=float(ang_vel_body[0]), y=float(ang_vel_body[1]), z=float(ang_vel_body[2])))
    return msg


def odometry_bytes(seconds: float, pos, quat_xyzw, lin_vel_body, ang_vel_body, pose_cov=None,
                   twist_cov=None) -> bytes:
    """:func:`odometry` as CDR bytes."""
    return cdr.encode_odometry(seconds, ODOM_FRAME, BASE_FRAME, pos, quat_xyzw, lin_vel_body, ang_vel_body,
                               pose_cov, twist_cov)


def _estimate_odometry_fields(est, orientation_var: float, rate_var: float) -> tuple:
    st = est.state
    R = quat_to_matrix(st.base_quat)
    pose_cov, twist_cov = np.zeros((6, 6)), np.zeros((6, 6))
    pose_cov[:3, :3] = est.position_cov
    pose_cov[3:, 3:] = np.eye(3) * orientation_var
    twist_cov[:3, :3] = R.T @ est.velocity_cov @ R
    twist_cov[3:, 3:] = np.eye(3) * rate_var
    return st.t, st.base_pos, st.base_quat, R.T @ st.base_lin_vel, st.base_ang_vel, pose_cov, twist_cov


def estimate_odometry(est, orientation_var: float, rate_var: float) -> Odometry:
    """/odom of a state estimate (common.interfaces.Estimate): the filter's covariances in the
    message's frames (the twist's in the base frame: R^T P_v R), the orientation's and the
    angular velocity's (the IMU's) as given."""
    return odometry(*_estimate_odometry_fields(est, orientation_var, rate_var))


def estimate_odometry_bytes(est, orientation_var: float, rate_var: float) -> bytes:
    """:func:`estimate_odometry` as CDR bytes."""
    return odometry_bytes(*_estimate_odometry_fields(est, orientation_var, rate_var))


# ---- IMU ----------------------------------------------------------------------------
IMU_FRAME = "imu"


def imu(reading: ImuReading, variances=(0.0, 0.0, 0.0)) -> Imu:
    """sensor_msgs/Imu of an ImuReading: orientation (IMU frame -> odom), angular velocity and
    linear acceleration (specific force) in the IMU frame; diagonal covariances from the
    (orientation, angular velocity, acceleration) variances of the sensor model."""
    q, w, a = reading.quat, reading.gyro, reading.accel
    msg = Imu(header=header(reading.t, IMU_FRAME))
    msg.orientation = Quaternion(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3]))
    msg.angular_velocity = Vector3(x=float(w[0]), y=float(w[1]), z=float(w[2]))
    msg.linear_acceleration = Vector3(x=float(a[0]), y=float(a[1]), z=float(a[2]))
    cov_q, cov_w, cov_a = _imu_covariances(variances)
    msg.orientation_covariance = _covariance(cov_q)
    msg.angular_velocity_covariance = _covariance(cov_w)
    msg.linear_acceleration_covariance = _covariance(cov_a)
    return msg


def _imu_covariances(variances) -> tuple:
    """The diagonal 3x3 covariances of the (orientation, angular velocity, acceleration) variances."""
    return tuple(np.eye(3) * float(v) for v in variances)


def imu_bytes(reading: ImuReading, variances=(0.0, 0.0, 0.0)) -> bytes:
    """:func:`imu` as CDR bytes."""
    cov_q, cov_w, cov_a = _imu_covariances(variances)
    return cdr.encode_imu(reading.t, IMU_FRAME, reading.quat, cov_q, reading.gyro, cov_w, reading.accel, cov_a)


def imu_reading(msg: Imu) -> ImuReading:
    """The ImuReading of a sensor_msgs/Imu (values as they are: the estimator checks them)."""
    o, w, a = msg.orientation, msg.angular_velocity, msg.linear_acceleration
    return ImuReading(t=from_time(msg.header.stamp), quat=np.array([o.x, o.y, o.z, o.w]),
                      gyro=np.array([w.x, w.y, w.z]), accel=np.array([a.x, a.y, a.z]))


# ---- lidar ---------------------------------------------------------------------------
def laser_scan(seconds: float, spec, ranges) -> LaserScan:
    """sensor_msgs/LaserScan of a scan of the lidar ``spec`` (common.lidar.LidarSpec) taken at
    ``seconds``: frame ``lidar``, one instantaneous scan (time_increment 0, scan_time 1 / rate),
    ranges as float32 (+inf: no return, -inf: too close, REP 117), no intensities."""
    out = array.array("f")
    out.frombytes(np.ascontiguousarray(ranges, dtype=np.float32).ravel().tobytes())
    return LaserScan(header=header(seconds, LIDAR_FRAME), angle_min=float(spec.angle_min),
                     angle_max=float(spec.angle_max), angle_increment=float(spec.angle_increment),
                     time_increment=0.0, scan_time=1.0 / float(spec.rate), range_min=float(spec.range_min),
                     range_max=float(spec.range_max), ranges=out)


# ---- feet ---------------------------------------------------------------------------
def _foot_table(contact, force) -> np.ndarray:
    """Per leg (FOOT_ORDER) the contact flag and the force: the position values of FOOT_CHANNELS."""
    return np.column_stack([np.asarray(contact, float), np.asarray(force, float)])


def foot_contacts(seconds: float, contact, force) -> JointState:
    return JointState(header=header(seconds), name=list(FOOT_CHANNELS), position=_doubles(_foot_table(contact, force)))


_FEET = cdr.JointStateEncoder(FOOT_CHANNELS, ODOM_FRAME)


def foot_contacts_bytes(seconds: float, contact, force) -> bytes:
    """:func:`foot_contacts` as CDR bytes."""
    return _FEET.encode(seconds, _foot_table(contact, force))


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


# ---- density planner ----------------------------------------------------------------
def density_grid(seconds: float, origin, resolution: float, data) -> OccupancyGrid:
    """/density_grid: a heat map (``planning.density.heat_map``: ``data`` (height, width) in
    0..100, row-major from the lower-left corner ``origin`` (x, y), square cells of
    ``resolution`` m) as a nav_msgs/OccupancyGrid in ``odom``, loaded at ``seconds``."""
    data = np.asarray(data)
    msg = OccupancyGrid(header=header(seconds))
    msg.info.map_load_time = msg.header.stamp
    msg.info.resolution = float(resolution)
    msg.info.height, msg.info.width = data.shape
    msg.info.origin.position.x, msg.info.origin.position.y = origin
    msg.info.origin.orientation.w = 1.0
    msg.data = data.ravel().tolist()
    return msg


def seen_map(seconds: float, seen) -> OccupancyGrid:
    """/map/seen: a ``common.seen_map.SeenMap`` as a nav_msgs/OccupancyGrid in ``odom`` (its cells
    -1 unseen, 0 seen free, 100 a return or a mapped obstacle), stamped ``seconds``."""
    msg = OccupancyGrid(header=header(seconds))
    msg.info.map_load_time = msg.header.stamp
    msg.info.resolution = float(seen.resolution)
    msg.info.height, msg.info.width = seen.cells.shape
    msg.info.origin.position.x, msg.info.origin.position.y = float(seen.origin_x), float(seen.origin_y)
    msg.info.origin.orientation.w = 1.0
    msg.data = array.array("b", seen.cells.tobytes())
    return msg


MAX_SEEN_CELLS = 4_000_000   # cells of a /map/seen a reader takes (2000 x 2000)


def decode_seen_map(msg: OccupancyGrid):
    """A ``common.seen_map.SeenMap`` from /map/seen; ValueError naming the field otherwise (frame,
    sizes, a rotated origin, values other than -1, 0, 100)."""
    if msg.header.frame_id not in ("", ODOM_FRAME):
        raise ValueError(f"header.frame_id {msg.header.frame_id!r} is not {ODOM_FRAME!r} (no TF lookup here)")
    info = msg.info
    w, h = int(info.width), int(info.height)
    if w * h == 0 or w * h > MAX_SEEN_CELLS:
        raise ValueError(f"info.width x info.height must be 1..{MAX_SEEN_CELLS} cells, got {w} x {h}")
    if len(msg.data) != w * h:
        raise ValueError(f"data must have info.width x info.height = {w * h} cells, got {len(msg.data)}")
    q = info.origin.orientation
    if not (abs(q.x) + abs(q.y) + abs(q.z) <= 1e-9 and abs(abs(q.w) - 1.0) <= 1e-9):     # nan fails too
        raise ValueError(f"info.origin.orientation must be the identity, got ({q.x}, {q.y}, {q.z}, {q.w})")
    finite_number("info.origin.position.z", info.origin.position.z)
    data = msg.data
    cells = (np.frombuffer(data, dtype=np.int8) if isinstance(data, array.array)
             else np.asarray(data, dtype=np.int8)).reshape(h, w).copy()
    return SeenMap(float(info.origin.position.x), float(info.origin.position.y), float(info.resolution), cells)


def planner_markers(seconds: float, obstacles, planning_obstacles, goal, height: float) -> MarkerArray:
    """/planner/markers: one DELETEALL, then a cylinder per disc: namespace ``physical`` (the
    ``obstacles``' physical radius, ``height`` tall), ``inflated`` (the ``planning_obstacles``'
    radius, the unsafe sets the density uses) and ``sensing`` (their sensing radius), and a
    green sphere ``goal`` at (x, y, 0.1)."""
    physical = cylinder_markers(
        seconds, [(o.center[0], o.center[1], o.physical_radius) for o in obstacles],
        height, namespace="physical")
    inflated = cylinder_markers(
        seconds, [(o.center[0], o.center[1], o.radius) for o in planning_obstacles],
        0.02, namespace="inflated", rgba=(0.9, 0.2, 0.1, 0.35))
    sensing = cylinder_markers(
        seconds, [(o.center[0], o.center[1], o.sensing_radius) for o in planning_obstacles],
        0.01, namespace="sensing", rgba=(1.0, 0.8, 0.1, 0.15))
    markers = MarkerArray(markers=physical.markers[:1])  # one DELETEALL, then every disc
    for array in (physical, inflated, sensing):
        markers.markers.extend(m for m in array.markers if m.action != Marker.DELETEALL)
    sphere = Marker(header=header(seconds), ns="goal", id=0, type=Marker.SPHERE, action=Marker.ADD)
    sphere.pose.position = Point(x=goal[0], y=goal[1], z=0.1)
    sphere.pose.orientation.w = 1.0
    sphere.scale = Vector3(x=0.2, y=0.2, z=0.2)
    sphere.color.g, sphere.color.a = 1.0, 1.0
    markers.markers.append(sphere)
    return markers


# ---- status -------------------------------------------------------------------------
LEVELS = {"OK": DiagnosticStatus.OK, "WARN": DiagnosticStatus.WARN,
          "ERROR": DiagnosticStatus.ERROR, "STALE": DiagnosticStatus.STALE}


def status(seconds: float, name: str, level: str, message: str, values: dict) -> DiagnosticArray:
    st = DiagnosticStatus(level=LEVELS[level], name=name, message=message, hardware_id="go1",
                          values=[KeyValue(key=str(k), value=str(v)) for k, v in values.items()])
    return DiagnosticArray(header=header(seconds, ""), status=[st])


# ---- MPC solution (centroidal_nmpc -> wbc_qp) ---------------------------------------
# layout: ros.layout.MPC_CHANNELS (decoded by mpc_output)
def checked_mpc_solution(msg, now: float, max_age: float, near=None):
    """(MpcOutput, time of its next update) of an /mpc/solution, as every reader takes one:
    finite numbers, the odom frame, the layout and ranges (ros.layout), a stamp at most
    ``max_age`` old and STATE_MAX_AHEAD ahead of ``now``, and the first predicted CoM within
    ros.inputs.MAX_MPC_OFFSET of ``near`` (a RobotState; None: not compared). ValueError
    naming the field and value otherwise. ``msg``: a JointTrajectory, or its CDR bytes (a raw
    subscription's), read by ``ros.cdr.decode_mpc_solution`` with the same checks and no
    message object."""
    if isinstance(msg, (bytes, bytearray, memoryview)):
        t0, frame, table, times = cdr.decode_mpc_solution(msg)
        check_frame("header.frame_id", frame, (ODOM_FRAME,))
        out, next_update = layout.mpc_output_from_table(table, times, t0)
    else:
        check_numbers(msg)
        check_frame("header.frame_id", msg.header.frame_id, (ODOM_FRAME,))
        out, next_update = mpc_output(msg)
    check_stamp("header.stamp", out.t0, now, max_age, STATE_MAX_AHEAD)
    check_solution_near(out, near)
    return out, next_update


def mpc_table(out, next_update: float) -> tuple[np.ndarray, list]:
    """(table (N + 1) x MPC_CHANNELS, the points' times from t0) of a
    centroidal_nmpc.controller.MpcOutput, checked with ``layout.check_mpc_table``: ValueError
    (naming the channel, the point and the value) when it is outside the ranges a reader
    accepts, and such a solution is never published."""
    n = len(out.forces)
    swing = []
    for traj in out.swing:
        if traj is None:
            swing += [0.0] * len(SWING_FIELDS)
        else:
            swing += [1.0, traj.t0, traj.t1, *traj.start, *traj.end, traj.height]
    constants = np.array(swing + [float(v) for v in out.stance_now] + [
        float(out.ok), float(out.request_stand), float(next_update), float(out.gait == "stand")])
    nodes = np.minimum(np.arange(n + 1), n - 1)
    table = np.hstack([np.asarray(out.forces, float)[nodes], np.asarray(out.contacts, float)[nodes],
                       np.asarray(out.states, float), np.broadcast_to(constants, (n + 1, len(constants)))])
    times = [k * out.dt for k in range(n + 1)]
    layout.check_mpc_table(table, times, out.t0)
    return table, times


def mpc_solution(out, next_update: float):
    """Encode a centroidal_nmpc.controller.MpcOutput as a JointTrajectory (:func:`mpc_table`;
    the NMPC node publishes :func:`mpc_solution_bytes`, the same message as CDR bytes)."""
    from builtin_interfaces.msg import Duration
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    table, times = mpc_table(out, next_update)
    msg = JointTrajectory(header=header(out.t0), joint_names=list(MPC_CHANNELS))
    for k, t in enumerate(times):
        sec = int(math.floor(t))
        msg.points.append(JointTrajectoryPoint(
            positions=table[k].tolist(),
            time_from_start=Duration(sec=sec, nanosec=int(round((t - sec) * 1e9)))))
    return msg


def mpc_solution_bytes(out, next_update: float) -> bytes:
    """:func:`mpc_solution` as CDR bytes (``ros.cdr.encode_mpc_solution``), without message objects."""
    table, times = mpc_table(out, next_update)
    return cdr.encode_mpc_solution(out.t0, table, times, frame_id=ODOM_FRAME)


def predicted_path(out) -> bytes:
    """/mpc/predicted_path: the MpcOutput's predicted CoM x_k (stamped t0 + k dt, yaw only) as
    nav_msgs/Path CDR bytes (ros.cdr)."""
    n = len(out.states)
    half = [0.5 * yaw for yaw in out.states[:, 5].tolist()]
    quat = np.zeros((n, 4))
    quat[:, 2], quat[:, 3] = [math.sin(h) for h in half], [math.cos(h) for h in half]
    return cdr.encode_path(out.t0, out.t0 + np.arange(n) * out.dt, out.states[:, 0:3], frame_id=ODOM_FRAME,
                           orientations=quat)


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


class StampJoiner:
    """Joins one message of each of ``KINDS`` with the same stamp (the bridge publishes them per
    tick with one stamp): ``add_*`` from the callbacks returns :meth:`join`'s value once all of
    a stamp are in, else None. A message that cannot be decoded raises ValueError naming what
    is wrong."""

    KINDS: tuple = ()

    def __init__(self):
        self._parts: dict[str, tuple[float, object]] = {}
        self.last = None

    def join(self, stamp: float, parts: dict):
        raise NotImplementedError

    def pending(self) -> dict[str, float]:
        """{kind: stamp} of the parts held for a join (empty right after one)."""
        return {kind: stamp for kind, (stamp, _) in self._parts.items()}

    def _add(self, kind: str, stamp: float, value):
        self._parts[kind] = (stamp, value)
        if len(self._parts) < len(self.KINDS) or len({s for s, _ in self._parts.values()}) != 1:
            return None
        out = self.join(stamp, {k: v for k, (_, v) in self._parts.items()})
        self._parts.clear()
        self.last = out
        return out

    def add_joints(self, msg: JointState):
        q, dq, _ = joint_arrays(msg)
        check_joint_ranges(q, dq)
        return self._add("joints", from_time(msg.header.stamp), (q, dq))

    def add_contacts(self, msg: JointState):
        (values,) = named_values(msg, FOOT_CHANNELS, fields=("position",), optional=())
        table = values.reshape(len(topics.FOOT_ORDER), len(topics.CONTACT_FIELDS))
        if not np.all(np.isin(table[:, 0], (0.0, 1.0))):
            raise ValueError(f"foot contact flags must be 0 or 1, got {table[:, 0].tolist()}")
        force = table[:, 1:4]
        if np.max(np.abs(force)) > MAX_FOOT_FORCE:
            raise ValueError(f"foot forces must be within {MAX_FOOT_FORCE:g} N, got {force.tolist()}")
        return self._add("contacts", from_time(msg.header.stamp), (table[:, 0] > 0.5, force.copy()))


# Range checks of a state at the boundary (beyond these a state is absurd, not merely bad).
MAX_FOOT_FORCE = 5_000.0       # N per axis: about 40 x the Go1's weight
MAX_BASE_POSITION = 10_000.0   # m from the odom origin
MAX_BASE_SPEED = 20.0          # m/s
MAX_BASE_RATE = 50.0           # rad/s
JOINT_LIMIT_MARGIN = 0.2       # rad beyond the URDF position limits
JOINT_SPEED_FACTOR = 3.0       # x the URDF velocity limit
QUAT_NORM_TOLERANCE = 1e-3
MAX_GYRO = 50.0                # rad/s (a BMI088 saturates at 34.9)
MAX_ACCEL = 300.0              # m/s^2 (a BMI088 saturates at 24 g)


def check_joint_ranges(q, dq) -> None:
    """q within the URDF limits +- JOINT_LIMIT_MARGIN, |dq| within JOINT_SPEED_FACTOR x the
    velocity limits; ValueError naming the joint and the value."""
    lim = robot.urdf_joint_limits()
    for label, values, low, high in (("position", q, lim.lower - JOINT_LIMIT_MARGIN, lim.upper + JOINT_LIMIT_MARGIN),
                                     ("velocity", dq, -JOINT_SPEED_FACTOR * lim.velocity,
                                      JOINT_SPEED_FACTOR * lim.velocity)):
        bad = np.flatnonzero((values < low) | (values > high))
        if bad.size:
            i = int(bad[0])
            raise ValueError(f"{label} of {robot.JOINT_NAMES[i]} is {values[i]!r}, outside "
                             f"[{low[i]:.3f}, {high[i]:.3f}]")


def checked_odometry_arrays(msg):
    """:func:`odometry_arrays` with the base's ranges checked (a unit quaternion, the position
    within MAX_BASE_POSITION, speed and rate within their bounds); the quaternion normalized."""
    pos, quat, v, w = odometry_arrays(msg)
    norm = float(np.linalg.norm(quat))
    if not abs(norm - 1.0) <= QUAT_NORM_TOLERANCE:
        raise ValueError(f"pose.orientation must be a unit quaternion, got {quat.tolist()} (norm {norm!r})")
    for label, value, bound in (("pose.position", pos, MAX_BASE_POSITION), ("twist.linear", v, MAX_BASE_SPEED),
                                ("twist.angular", w, MAX_BASE_RATE)):
        if not np.max(np.abs(value)) <= bound:
            raise ValueError(f"{label} must be within {bound:g}, got {value.tolist()}")
    return pos, quat / norm, v, w


class StateAssembler(StampJoiner):
    """Joins /odom, /joint_states and /foot_contacts of the same stamp into a RobotState."""

    KINDS = ("odom", "joints", "contacts")

    def join(self, stamp: float, parts: dict) -> RobotState:
        pos, quat, v_body, w_body = parts["odom"]
        q, dq = parts["joints"]
        return RobotState(t=stamp, base_pos=pos, base_quat=quat, base_lin_vel=quat_to_matrix(quat) @ v_body,
                          base_ang_vel=w_body, q=q, dq=dq, foot_contact=parts["contacts"][0])

    def add_odom(self, msg: Odometry):
        return self._add("odom", from_time(msg.header.stamp), checked_odometry_arrays(msg))


class SensorAssembler(StampJoiner):
    """Joins /imu, /joint_states and /foot_contacts of the same stamp into SensorReadings (the
    bridge publishes the three per tick with one stamp). ValueError names what is wrong."""

    KINDS = ("imu", "joints", "contacts")

    def join(self, stamp: float, parts: dict) -> SensorReadings:
        q, dq = parts["joints"]
        return SensorReadings(t=stamp, imu=parts["imu"], q=q, dq=dq, foot_force=parts["contacts"][1])

    def add_imu(self, msg: Imu):
        reading = imu_reading(msg)
        norm = float(np.linalg.norm(reading.quat))
        if not abs(norm - 1.0) <= QUAT_NORM_TOLERANCE:
            raise ValueError(f"orientation must be a unit quaternion, got {reading.quat.tolist()} (norm {norm!r})")
        for label, value, bound in (("angular_velocity", reading.gyro, MAX_GYRO), ("linear_acceleration", reading.accel,
                                                                                    MAX_ACCEL)):
            if not np.max(np.abs(value)) <= bound:
                raise ValueError(f"{label} must be within {bound:g} (the sensor's range), got {value.tolist()}")
        return self._add("imu", reading.t, reading)


# ---- base reference (body_planner -> centroidal_nmpc) ----------------------------------
# layout: ros.layout.BASE_JOINT (decoded by base_reference)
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


# the frames a state message may be in: header.frame_id (and Odometry's child_frame_id)
STATE_FRAMES = {topics.ODOM: ((ODOM_FRAME,), (BASE_FRAME,)), topics.JOINT_STATES: (("", BASE_FRAME),),
                topics.FOOT_CONTACTS: ((ODOM_FRAME,),), topics.IMU: ((IMU_FRAME,),)}
STATE_MAX_AGE = 1.0     # s of sim time: an older state message is refused
STATE_MAX_AHEAD = 0.5   # s of sim time: so is one stamped further ahead of the node's clock


def checked_odometry(msg, now: float, max_age: float = None, max_ahead: float = None):
    """The arrays of an /odom message a node reads by itself (not joined by stamp), after the
    same checks as a joined one: numbers, frames, stamp (STATE_MAX_AGE / STATE_MAX_AHEAD by
    default) and ranges. ValueError names what is wrong."""
    check_state_header(msg, topics.ODOM, now, max_age, max_ahead)
    return checked_odometry_arrays(msg)


def check_state_header(msg, topic: str, now: float, max_age: float = None, max_ahead: float = None) -> None:
    """A state message's numbers all finite, its frames those of STATE_FRAMES[topic] (and the
    child frame, for /odom) and its stamp within STATE_MAX_AGE before / STATE_MAX_AHEAD after
    ``now`` (or the given window); ValueError naming the field and value otherwise."""
    check_numbers(msg)
    frames = STATE_FRAMES[topic]
    check_frame("header.frame_id", msg.header.frame_id, frames[0])
    if len(frames) > 1:
        check_frame("child_frame_id", msg.child_frame_id, frames[1])
    check_stamp("header.stamp", from_time(msg.header.stamp), now, STATE_MAX_AGE if max_age is None else max_age,
                STATE_MAX_AHEAD if max_ahead is None else max_ahead)


def subscribe_joined(node, parts, on_joined, refusals, qos, wanted=None) -> None:
    """Subscribe ``node`` to the ``parts`` [(message type, topic, add)] a StampJoiner joins by
    stamp, and call ``on_joined(value)`` whenever ``add`` completes a stamp. A message that is
    not finite, too long, in another frame (STATE_FRAMES), stamped more than STATE_MAX_AGE
    before or STATE_MAX_AHEAD after the node's clock, or that ``add`` refuses (ValueError) is
    refused: ``refusals`` (a ros.inputs.InputRefusals) counts it with its reason, and its tick
    is not used.

    ``wanted(t) -> bool``: for a node that needs only some ticks (the NMPC: one in 15). The
    subscriptions are then raw, each message's stamp is read from its CDR bytes and only
    the wanted ticks are deserialized: a skipped 500 Hz message costs the executor, not the
    message's conversion to Python objects.
    """
    from rclpy.serialization import deserialize_message

    def now() -> float:
        return node.get_clock().now().nanoseconds * 1e-9

    def guard(add, msg_type, topic):
        def callback(msg):
            if wanted is not None:
                stamp = cdr_stamp_ns(msg)
                if stamp is not None:
                    try:       # the stamp first: a message outside the window is refused, not skipped
                        check_stamp("header.stamp", stamp * 1e-9, now(), STATE_MAX_AGE, STATE_MAX_AHEAD)
                    except ValueError as exc:
                        refusals.refuse(topic, str(exc))
                        return
                    if not wanted(stamp * 1e-9):
                        return
                try:
                    msg = deserialize_message(msg, msg_type)
                except Exception as exc:   # noqa: BLE001 - malformed bytes are an input error
                    refusals.refuse(topic, f"cannot be deserialized: {exc}")
                    return
            try:
                check_state_header(msg, topic, now())
                joined = add(msg)
            except ValueError as exc:
                refusals.refuse(topic, str(exc))
                return
            if joined is not None:
                on_joined(joined)
        return callback

    for msg_type, topic, add in parts:
        node.create_subscription(msg_type, topic, faulty(topic, guard(add, msg_type, topic)), qos,
                                 raw=wanted is not None)


def subscribe_robot_state(node, on_state, refusals, qos, wanted=None) -> StateAssembler:
    """:func:`subscribe_joined` for /odom, /joint_states and /foot_contacts: ``on_state(RobotState)``
    once per tick when all three of a stamp are in."""
    assembler = StateAssembler()
    subscribe_joined(node, ((Odometry, topics.ODOM, assembler.add_odom),
                            (JointState, topics.JOINT_STATES, assembler.add_joints),
                            (JointState, topics.FOOT_CONTACTS, assembler.add_contacts)),
                     on_state, refusals, qos, wanted)
    return assembler


# ---- drop and delay faults on the topics between nodes (fault injection) ----------------------
TOPIC_FAULTS_ENV = "LEGGED_NAV_TOPIC_FAULTS"   # JSON {topic: {fraction, ms, seed}}: node processes of a run
_topic_faults: dict | None = None              # this process's (install_topic_faults), else the environment's
_readers = 0                                   # readers given a fault so far in this process


def install_topic_faults(spec: dict | None) -> None:
    """The drop and delay faults of this process's readers ({topic: {fraction, ms, seed}},
    faults.topic_faults); None: those of the environment (``LEGGED_NAV_TOPIC_FAULTS``)."""
    global _topic_faults, _readers
    _topic_faults = None if spec is None else dict(spec)
    _readers = 0


def topic_fault(topic: str) -> fault_specs.TopicFault | None:
    """A new reader's drop/delay filter of ``topic``, or None when it has no fault."""
    spec = _topic_faults
    if spec is None:
        import json
        import os

        text = os.environ.get(TOPIC_FAULTS_ENV, "")
        spec = json.loads(text) if text else {}
    root = {"/" + k.lstrip("/"): v for k, v in spec.items()}   # the stack's topics as in the root namespace
    entry = root.get("/" + topic.lstrip("/"))
    if not entry:
        return None
    global _readers
    _readers += 1       # each reader its own drops (seeded by the order the readers are made in)
    return fault_specs.TopicFault(entry.get("fraction", 0.0), entry.get("ms", 0.0),
                                  entry.get("seed", 0) * 1000 + _readers)


def _message_stamp(msg) -> float | None:
    if isinstance(msg, (bytes, bytearray)):
        ns = cdr_stamp_ns(msg)
        return None if ns is None else ns * 1e-9
    header = getattr(msg, "header", None)
    return None if header is None else from_time(header.stamp)


def faulty(topic: str, callback):
    """``callback`` behind the topic's drop/delay fault (unchanged when it has none)."""
    fault = topic_fault(topic)
    if fault is None:
        return callback

    def filtered(msg):
        for m in fault.admit(_message_stamp(msg), msg):
            callback(m)
    filtered.fault = fault
    return filtered


class LatestMessage:
    """The newest message of a topic that a node reads at its own rate, decoded on demand.

    The subscription (depth 1, best effort: a lost sample is replaced by the next one)
    belongs to a hidden helper node (``_<node>_<topic>``) that no executor spins, so an
    arriving message wakes nobody: DDS keeps the newest sample and :meth:`take` takes and
    deserializes it. (A reliable depth-1 reader here went with more stalls of the bridge
    in realtime runs.) A 10 Hz planner reading 100-500 Hz /odom
    costs nothing per /odom message; a raw callback per message, as before, cost every
    reader an executor wake-up. ``take()`` returns the message, or None when nothing new
    has arrived since the last take.
    """

    def __init__(self, node, msg_type, topic: str, qos, faults: bool = True):
        """``faults``: subject to the topic's drop/delay fault (a run's judge is not)."""
        from rclpy.node import Node
        from rclpy.parameter import Parameter
        from rclpy.qos import QoSProfile, ReliabilityPolicy

        name = f"_{node.get_name()}_{topic.strip('/').replace('/', '_')}"
        self._node = Node(name, namespace=node.get_namespace(), context=node.context, enable_rosout=False,
                          start_parameter_services=False,
                          parameter_overrides=[Parameter("start_type_description_service", value=False)])
        self._type = msg_type
        self.fault = topic_fault(topic) if faults else None
        self._sub = self._node.create_subscription(
            msg_type, topic, lambda _msg: None,
            QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT, durability=qos.durability), raw=True)

    @property
    def node_name(self) -> str:
        """The name of the hidden node that holds the subscription."""
        return self._node.get_name()

    def take_raw(self) -> bytes | None:
        """The newest message's CDR bytes (None: nothing new)."""
        newest = None
        with self._sub.handle:
            while (taken := self._sub.handle.take_message(self._type, True)) is not None:
                newest = taken[0]
        if newest is not None and self.fault is not None:
            passed = self.fault.admit(_message_stamp(newest), newest)
            newest = passed[-1] if passed else None
        return newest

    def take(self):
        from rclpy.serialization import deserialize_message

        raw = self.take_raw()
        return None if raw is None else deserialize_message(raw, self._type)

    def destroy(self) -> None:
        self._node.destroy_node()
