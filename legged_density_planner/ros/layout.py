"""The layouts of the stack's standard messages, and their decoders, without rclpy.

The decoders read a message by its field names only, so they take rclpy's message
objects (what the nodes receive) and rosbags' dataclasses (what
:mod:`legged_density_planner.stack.bag` reads offline, with no ROS install) alike.
:mod:`legged_density_planner.ros.codec` re-exports them next to its encoders, which
build rclpy messages in these layouts.
"""

from __future__ import annotations

import math

import numpy as np

from legged_density_planner.common import robot
from legged_density_planner.common.interfaces import BaseReference, MpcOutput, SwingTrajectory
from legged_density_planner.ros import topics


def from_time(stamp) -> float:
    """builtin_interfaces/Time (sec, nanosec) -> seconds."""
    return stamp.sec + stamp.nanosec * 1e-9


# ---- base ---------------------------------------------------------------------------
def odometry_arrays(msg):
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


def foot_contact_arrays(msg) -> tuple[np.ndarray, np.ndarray]:
    """(contact flags (4,) bool, forces (4, 3)) from a /foot_contacts message (by name)."""
    try:
        perm = robot.permutation(list(msg.name), FOOT_CHANNELS)
        values = np.asarray(msg.position, float)[perm]
    except (KeyError, IndexError) as exc:
        raise ValueError(f"foot contacts need channels {FOOT_CHANNELS}: {exc}") from exc
    table = values.reshape(len(topics.FOOT_ORDER), len(topics.CONTACT_FIELDS))
    return table[:, 0] > 0.5, table[:, 1:4].copy()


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


MAX_MPC_POINTS = 1_000
MAX_MPC_FORCE = 1_000.0         # N per axis (the NMPC's fz_max is far below)
MAX_MPC_POSITION = 10_000.0     # m: CoM and swing positions from the odom origin
MAX_MPC_MOMENTUM = 1_000.0      # normalized centroidal momentum and angles
MAX_MPC_HORIZON = 10.0          # s: node spacing times nodes, next update after t0
MAX_SWING_HEIGHT = 1.0          # m


_MPC_COL = {name: i for i, name in enumerate(MPC_CHANNELS)}
# (channels, their columns, low, high) of check_mpc_table, in the order it checks them
_MPC_RANGES = tuple((names, [_MPC_COL[n] for n in names], low, high) for names, low, high in (
    ([f"{leg}_f{a}" for leg in robot.LEGS for a in "xyz"], -MAX_MPC_FORCE, MAX_MPC_FORCE),
    ([n for n in MPC_CHANNELS if n.endswith(("_contact", "_stance_now", "_swing_active"))
      or n in ("ok", "request_stand", "gait_is_stand")], 0.0, 1.0),
    (["com_x", "com_y", "com_z"], -MAX_MPC_POSITION, MAX_MPC_POSITION),
    (list(STATE_CHANNELS[3:]), -MAX_MPC_MOMENTUM, MAX_MPC_MOMENTUM),
    ([f"{leg}_swing_{f}" for leg in robot.LEGS for f in ("x0", "y0", "z0", "x1", "y1", "z1")],
     -MAX_MPC_POSITION, MAX_MPC_POSITION),
    ([f"{leg}_swing_height" for leg in robot.LEGS], 0.0, MAX_SWING_HEIGHT)))


def check_mpc_table(table, times, t0: float) -> None:
    """Absolute ranges of an MPC table (points x MPC_CHANNELS), its points' times from the
    start and its next update against its start time ``t0``: ValueError naming the channel,
    the point and the value. The decoder and the encoder both apply it (a solution out of
    these ranges is never published)."""
    if not np.all(np.isfinite(table)):
        k, j = np.argwhere(~np.isfinite(table))[0]
        raise ValueError(f"MPC solution {MPC_CHANNELS[j]} of point {k} is {table[k, j]!r}, not finite")
    col = _MPC_COL
    for names, idx, low, high in _MPC_RANGES:
        block = table[:, idx]
        bad = np.argwhere((block < low) | (block > high))
        if bad.size:
            k, j = bad[0]
            raise ValueError(f"MPC solution {names[j]} of point {k} is {block[k, j]!r}, outside [{low:g}, {high:g}]")
    times = np.asarray(times, float)
    steps = np.diff(times)
    if not (np.all(steps > 0) and times[-1] <= MAX_MPC_HORIZON):
        raise ValueError(f"MPC solution time_from_start must increase and stay within {MAX_MPC_HORIZON:g} s, "
                         f"got {times[:4].tolist()}...")
    row = table[0]
    for leg in robot.LEGS:
        lift, touch = row[col[f"{leg}_swing_t0"]], row[col[f"{leg}_swing_t1"]]
        if row[col[f"{leg}_swing_active"]] > 0.5 and not lift < touch <= lift + MAX_MPC_HORIZON:
            raise ValueError(f"MPC solution {leg} swing must have t0 < t1 <= t0 + {MAX_MPC_HORIZON:g} s, "
                             f"got {lift!r}, {touch!r}")
    next_update = float(row[col["next_update"]])
    if not t0 <= next_update <= t0 + MAX_MPC_HORIZON:
        raise ValueError(f"MPC solution next_update {next_update!r} must be within [t0, t0 + "
                         f"{MAX_MPC_HORIZON:g} s] (t0 = {t0!r})")


def mpc_output(msg):
    """Decode /mpc/solution into (MpcOutput, next_update). Raises ValueError on a bad layout."""

    if tuple(msg.joint_names) != MPC_CHANNELS:
        raise ValueError(f"MPC solution joint_names must be the {len(MPC_CHANNELS)} channels of "
                         f"ros.layout.MPC_CHANNELS, got {len(msg.joint_names)} names starting "
                         f"{list(msg.joint_names)[:3]}")
    if not 2 <= len(msg.points) <= MAX_MPC_POINTS:
        raise ValueError(f"MPC solution must have 2 to {MAX_MPC_POINTS} points, got {len(msg.points)}")
    lengths = {len(p.positions) for p in msg.points}
    if lengths != {len(MPC_CHANNELS)}:
        raise ValueError(f"MPC solution points must have {len(MPC_CHANNELS)} positions each, got {sorted(lengths)}")
    table = np.array([p.positions for p in msg.points], dtype=float)
    times = np.array([p.time_from_start.sec + p.time_from_start.nanosec * 1e-9 for p in msg.points])
    return mpc_output_from_table(table, times, from_time(msg.header.stamp))


def mpc_output_from_table(table: np.ndarray, times: np.ndarray, t0: float):
    """(MpcOutput, next_update) of an /mpc/solution's table (points x MPC_CHANNELS), its points'
    times from the start (s) and its stamp ``t0``: what :func:`mpc_output` decodes from a
    message and ``ros.cdr.decode_mpc_solution`` from its bytes. ValueError from
    :func:`check_mpc_table`."""
    check_mpc_table(table, times, t0)
    col = _MPC_COL
    forces = table[:-1, col["FL_fx"]:col["RR_fz"] + 1]
    contacts = table[:-1, col["FL_contact"]:col["RR_contact"] + 1] > 0.5
    states = table[:, col["com_x"]:col["hang_z"] + 1]
    row = table[0]
    swing = []
    for leg in robot.LEGS:
        v = [row[col[f"{leg}_swing_{f}"]] for f in SWING_FIELDS]
        swing.append(SwingTrajectory(start=np.array(v[3:6]), end=np.array(v[6:9]), t0=v[1], t1=v[2],
                                     height=v[9]) if v[0] > 0.5 else None)
    dt = float(times[1])
    out = MpcOutput(t0=t0, dt=dt, forces=forces, contacts=contacts, states=states,
                    swing=tuple(swing), stance_now=np.array([row[col[f"{leg}_stance_now"]] > 0.5
                                                             for leg in robot.LEGS]),
                    gait="stand" if row[col["gait_is_stand"]] > 0.5 else "walking",
                    ok=row[col["ok"]] > 0.5, status="", timings_ms={},
                    request_stand=row[col["request_stand"]] > 0.5)
    return out, float(row[col["next_update"]])


# ---- base reference (body_planner -> centroidal_nmpc) ----------------------------------
# A trajectory_msgs/MultiDOFJointTrajectory with one "joint", "base": header.stamp is the
# reference's start time t0 (sim time), frame odom; point k at t0 + time_from_start holds
# the base pose (transforms[0]: translation x, y, z and a yaw-only rotation) and its
# velocity (velocities[0]: linear world-frame velocity, angular.z the yaw rate).
BASE_JOINT = "base"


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
    reference = reference_from_rows(rows)
    check_reference_ranges(reference)
    return reference


def reference_from_rows(rows) -> BaseReference:
    """A BaseReference from rows (t, x, y, z, yaw, vx, vy, vz, yaw rate), yaw unwrapped along
    the rows; ValueError if anything is not finite (and BaseReference's own checks)."""
    a = np.asarray(rows, float)
    if not np.all(np.isfinite(a)):
        raise ValueError("body reference is not finite")
    return BaseReference(times=a[:, 0], pos=a[:, 1:4], yaw=np.unwrap(a[:, 4]), vel=a[:, 5:8], yaw_rate=a[:, 8])


MAX_REFERENCE_SPEED = 20.0     # m/s
MAX_REFERENCE_RATE = 50.0      # rad/s
MAX_REFERENCE_SPAN = 3600.0    # s from the first to the last sample


def check_reference_ranges(reference: BaseReference) -> None:
    """A base reference within absolute ranges: positions within MAX_MPC_POSITION of the odom
    origin, speeds, yaw rates and the time span within their bounds (ValueError otherwise)."""
    for label, values, bound in (("pos", reference.pos, MAX_MPC_POSITION), ("vel", reference.vel, MAX_REFERENCE_SPEED),
                                 ("yaw_rate", reference.yaw_rate, MAX_REFERENCE_RATE),
                                 ("yaw", reference.yaw, MAX_MPC_MOMENTUM)):
        worst = float(np.max(np.abs(values)))
        if not worst <= bound:
            raise ValueError(f"body reference {label} must be within {bound:g}, got {worst!r}")
    span = float(reference.times[-1] - reference.times[0])
    if span > MAX_REFERENCE_SPAN:
        raise ValueError(f"body reference spans {span:g} s, more than {MAX_REFERENCE_SPAN:g} s")


# ---- status -------------------------------------------------------------------------
def status_values(msg) -> dict[str, str]:
    """The key/value pairs of a DiagnosticArray's first status (rclpy or rosbags message)."""
    return {kv.key: kv.value for kv in msg.status[0].values}


def status_number(value) -> float | None:
    """A status value as a finite float; None where missing, unreadable or not finite."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def timings_from_status(values: dict) -> dict:
    """A stage's update times {median, p95, p99, max} (ms) from its status values (``update_ms_*``;
    p99 None in a bag recorded before it was reported)."""
    return {q: status_number(values.get(f"update_ms_{q}")) for q in ("median", "p95", "p99", "max")}
