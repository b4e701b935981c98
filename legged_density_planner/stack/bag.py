"""The stack's rosbag2 files offline: read back as arrays, and written, with rosbags only.

No rclpy and no ROS install are needed (the plots of a run are drawn from its bag on any
machine): messages are decoded with rosbags' ``ROS2_JAZZY`` typestore into its
dataclasses, which :mod:`legged_density_planner.ros.layout` reads by field name, the same
decoders the nodes use on rclpy messages. The recorder that writes a bag from the live
topics is :class:`legged_density_planner.stack.recorder.BagRecorder` (rclpy).

* **Storage.** MCAP by default (``storage="mcap"``): it is rosbag2's default storage since
  Iron (so Jazzy's ``ros2 bag`` reads it without a plugin choice), rosbags writes it as an
  append-only stream of 1 MiB chunks, and the bag is one file. ``storage="sqlite3"`` is
  supported too.
* **Topics.** :data:`STACK_TOPICS` lists every topic of the stack with its message type
  and whether it is latched (transient local); the recorder subscribes to these, and a
  bag topic's ``offered_qos_profiles`` is the stack's publisher profile
  (:func:`offered_qos`), so that ``ros2 bag play`` re-latches the latched ones.
* **Time.** A bag stores each message at a time stamp in ns; the recorder uses the
  message's header stamp where it has one (see its module).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np
from rosbags.highlevel import AnyReader
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from legged_density_planner.common.rotations import yaw_of_quat
from legged_density_planner.ros import layout, topics

STORAGES = ("mcap", "sqlite3")
DEFAULT_STORAGE = "mcap"


class StackTopic(NamedTuple):
    """A topic of the stack: its name, ROS 2 message type and whether it is latched."""

    topic: str
    msgtype: str
    latched: bool = False


STACK_TOPICS = tuple(StackTopic(*row) for row in (
    # bridge
    (topics.CLOCK, "rosgraph_msgs/msg/Clock"),
    (topics.JOINT_STATES, "sensor_msgs/msg/JointState"),
    (topics.ODOM, "nav_msgs/msg/Odometry"),
    (topics.FOOT_CONTACTS, "sensor_msgs/msg/JointState"),
    (topics.BRIDGE_STATUS, "diagnostic_msgs/msg/DiagnosticArray"),
    (topics.OBSTACLE_MARKERS, "visualization_msgs/msg/MarkerArray", True),
    # leg controller -> bridge
    (topics.JOINT_COMMAND, "sensor_msgs/msg/JointState"),
    (topics.JOINT_GAINS, "sensor_msgs/msg/JointState", True),
    # density planner
    (topics.PLAN, "nav_msgs/msg/Path"),
    (topics.PLAN_HORIZON, "nav_msgs/msg/Path"),
    (topics.DENSITY_GRID, "nav_msgs/msg/OccupancyGrid", True),
    (topics.PLANNER_MARKERS, "visualization_msgs/msg/MarkerArray", True),
    (topics.PLANNER_STATUS, "diagnostic_msgs/msg/DiagnosticArray"),
    (topics.GOAL_POSE, "geometry_msgs/msg/PoseStamped"),
    (topics.OBSTACLES, "std_msgs/msg/Float64MultiArray"),
    # body planner
    (topics.BODY_REFERENCE, "trajectory_msgs/msg/MultiDOFJointTrajectory"),
    (topics.BODY_PLANNER_STATUS, "diagnostic_msgs/msg/DiagnosticArray"),
    # locomotion
    (topics.CMD_VEL, "geometry_msgs/msg/Twist"),
    (topics.GAIT_COMMAND, "std_msgs/msg/String", True),
    (topics.MPC_SOLUTION, "trajectory_msgs/msg/JointTrajectory"),
    (topics.MPC_PREDICTED_PATH, "nav_msgs/msg/Path"),
    (topics.MPC_STATUS, "diagnostic_msgs/msg/DiagnosticArray"),
    (topics.WBC_STATUS, "diagnostic_msgs/msg/DiagnosticArray"),
))


class Serialized(NamedTuple):
    """A message already serialized to CDR (what a raw subscription or rclpy gives)."""

    msgtype: str
    data: bytes


_TYPESTORE = None


def typestore():
    """rosbags' Jazzy typestore (message definitions, RIHS01 hashes, CDR), made once."""
    global _TYPESTORE
    if _TYPESTORE is None:
        _TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
    return _TYPESTORE


def storage_plugin(storage: str) -> StoragePlugin:
    if storage not in STORAGES:
        raise ValueError(f"storage must be one of {STORAGES}, got {storage!r}")
    return StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3


def offered_qos(latched: bool) -> Qos:
    """The stack's publisher profile (``ros.qos``) as rosbags describes it: keep last,
    reliable; depth 10 and volatile (RELIABLE) or depth 1 and transient local (LATCHED)."""
    zero = QosTime(0, 0)
    return Qos(history=QosHistory.KEEP_LAST, depth=1 if latched else 10, reliability=QosReliability.RELIABLE,
               durability=QosDurability.TRANSIENT_LOCAL if latched else QosDurability.VOLATILE,
               deadline=zero, lifespan=zero, liveliness=QosLiveliness.SYSTEM_DEFAULT,
               liveliness_lease_duration=zero, avoid_ros_namespace_conventions=False)


def new_writer(path, storage: str = DEFAULT_STORAGE, custom_data: dict | None = None) -> Writer:
    """A rosbags Writer of a new bag folder ``path`` (it must not exist yet), not opened yet."""
    writer = Writer(Path(path), version=9, storage_plugin=storage_plugin(storage))
    for key, value in (custom_data or {}).items():
        writer.set_custom_data(str(key), str(value))
    return writer


# ---- reading --------------------------------------------------------------------------
def _reader(path):
    return AnyReader([Path(path)], default_typestore=typestore())


def deserialize(raw: bytes, msgtype: str):
    """CDR bytes -> the Jazzy typestore's message of ``msgtype``.

    As ``Typestore.deserialize_cdr``, but bytes after the message are allowed: rclpy's
    ``serialize_message`` (and so a bag written from it) can end a message with a few
    bytes more than it holds (a JointState with empty velocity and effort: 8 more), which
    rosbags' own size check refuses. Raises ValueError for a buffer that is not plain CDR."""
    if len(raw) < 4 or bytes(raw[:2]) not in (b"\x00\x00", b"\x00\x01"):
        raise ValueError(f"{msgtype}: not a plain CDR buffer (encapsulation {bytes(raw[:4])!r})")
    store = typestore()
    msgdef = store.get_msgdef(msgtype)
    decode = msgdef.deserialize_cdr_le if raw[1] else msgdef.deserialize_cdr_be
    msg, _ = decode(raw[4:], 0, msgdef.cls, store)
    return msg


def bag_topics(path) -> dict[str, tuple[str, int]]:
    """topic -> (message type, message count) of a bag."""
    with _reader(path) as reader:
        return {name: (info.msgtype, info.msgcount) for name, info in reader.topics.items()}


def read_bag(path, topics=None, *, decode: str = "rosbags") -> dict[str, list[tuple[int, object]]]:
    """topic -> [(timestamp_ns, message), ...] in time order, for ``topics`` (default: all).

    ``decode``: ``"rosbags"`` (rosbags' dataclasses of the Jazzy typestore,
    :func:`deserialize`, which ``ros.layout`` decodes) or ``"raw"`` (the CDR bytes; rclpy's ``deserialize_message``
    turns them into rclpy messages). Every requested topic is a key, with an empty list
    if the bag has none of it.
    """
    if decode not in ("rosbags", "raw"):
        raise ValueError(f"decode must be 'rosbags' or 'raw', got {decode!r}")
    wanted = None if topics is None else set(topics)
    out: dict[str, list[tuple[int, object]]] = {t: [] for t in (wanted or ())}
    with _reader(path) as reader:
        conns = [c for c in reader.connections if wanted is None or c.topic in wanted]
        for c in conns:
            out.setdefault(c.topic, [])
        if not conns:
            return out
        for conn, stamp, raw in reader.messages(connections=conns):
            msg = deserialize(raw, conn.msgtype) if decode == "rosbags" else bytes(raw)
            out[conn.topic].append((stamp, msg))
    return out


def _messages(bag, topic: str) -> list:
    """The (timestamp, message) list of ``topic`` from a path or a :func:`read_bag` dict."""
    if isinstance(bag, (str, Path)):
        bag = read_bag(bag, [topic])
    return bag.get(topic, [])


class BaseTrajectory(NamedTuple):
    t: np.ndarray       # (K,) header stamps, s
    x: np.ndarray
    y: np.ndarray
    z: np.ndarray
    yaw: np.ndarray     # unwrapped, rad


class FootForces(NamedTuple):
    t: np.ndarray       # (K,) s
    force: np.ndarray   # (K, 4, 3) world frame, N, legs in topics.FOOT_ORDER
    contact: np.ndarray  # (K, 4) bool


def base_trajectory(bag, topic: str = topics.ODOM) -> BaseTrajectory:
    """The walked base pose from /odom (header stamps)."""
    rows = []
    for _, msg in _messages(bag, topic):
        pos, quat, _, _ = layout.odometry_arrays(msg)
        rows.append((layout.from_time(msg.header.stamp), *pos, yaw_of_quat(quat)))
    a = np.array(rows, float).reshape(-1, 5)
    return BaseTrajectory(a[:, 0], a[:, 1], a[:, 2], a[:, 3], np.unwrap(a[:, 4]))


def foot_forces(bag, topic: str = topics.FOOT_CONTACTS) -> FootForces:
    """The measured forces of the floor on the feet (and contact flags) from /foot_contacts."""
    t, forces, contacts = [], [], []
    for _, msg in _messages(bag, topic):
        contact, force = layout.foot_contact_arrays(msg)
        t.append(layout.from_time(msg.header.stamp))
        forces.append(force)
        contacts.append(contact)
    n = len(topics.FOOT_ORDER)
    return FootForces(np.array(t, float), np.array(forces, float).reshape(-1, n, 3),
                      np.array(contacts, bool).reshape(-1, n))


def mpc_forces(bag, topic: str = topics.MPC_SOLUTION) -> FootForces:
    """The MPC's commanded forces of its first node, at each solution's time (its header
    stamp, the state it solved from), from /mpc/solution via ``layout.mpc_output``;
    ``contact`` is the first node's planned contact. A message that cannot be decoded
    raises ValueError naming its bag time."""
    t, forces, contacts = [], [], []
    for stamp, msg in _messages(bag, topic):
        try:
            out, _ = layout.mpc_output(msg)
        except ValueError as exc:
            raise ValueError(f"{topic} at {stamp * 1e-9:.3f} s: {exc}") from exc
        t.append(out.t0)
        forces.append(out.forces[0].reshape(4, 3))
        contacts.append(out.contacts[0])
    return FootForces(np.array(t, float), np.array(forces, float).reshape(-1, 4, 3),
                      np.array(contacts, bool).reshape(-1, 4))


def planned_paths(bag, topic: str = topics.PLAN, *, with_times: bool = False) -> list[tuple]:
    """[(t, points (M, 2)), ...] of /plan (t: header stamp, s); ``with_times`` adds the poses'
    stamps (M,) as a third element (for the planner: t + flow time)."""
    out = []
    for _, msg in _messages(bag, topic):
        pts = np.array([(p.pose.position.x, p.pose.position.y) for p in msg.poses], float).reshape(-1, 2)
        t = layout.from_time(msg.header.stamp)
        if with_times:
            out.append((t, pts, np.array([layout.from_time(p.header.stamp) for p in msg.poses], float)))
        else:
            out.append((t, pts))
    return out


def body_reference(bag, topic: str = topics.BODY_REFERENCE) -> BaseTrajectory:
    """The body reference where it starts, per /body_reference message: the pose of its
    first point at its stamp (``layout.base_reference``), yaw unwrapped across messages."""
    rows = []
    for stamp, msg in _messages(bag, topic):
        try:
            ref = layout.base_reference(msg)
        except ValueError as exc:
            raise ValueError(f"{topic} at {stamp * 1e-9:.3f} s: {exc}") from exc
        rows.append((ref.times[0], *ref.pos[0], ref.yaw[0]))
    a = np.array(rows, float).reshape(-1, 5)
    return BaseTrajectory(a[:, 0], a[:, 1], a[:, 2], a[:, 3], np.unwrap(a[:, 4]))


@dataclass
class RunData:
    """What the plots need from a run, as arrays."""

    base: BaseTrajectory
    measured_forces: FootForces
    mpc_forces: FootForces
    plans: list                     # [(t, points (M, 2), pose stamps (M,)), ...]
    reference: BaseTrajectory


RUN_TOPICS = (topics.ODOM, topics.FOOT_CONTACTS, topics.MPC_SOLUTION, topics.PLAN, topics.BODY_REFERENCE)


def load_run(path) -> RunData:
    """Read the plotted topics of a bag in one pass."""
    bag = read_bag(path, RUN_TOPICS)
    return RunData(base=base_trajectory(bag), measured_forces=foot_forces(bag), mpc_forces=mpc_forces(bag),
                   plans=planned_paths(bag, with_times=True), reference=body_reference(bag))


# ---- writing offline ------------------------------------------------------------------
def write_bag(path, messages, *, storage: str = DEFAULT_STORAGE, latched=None) -> dict[str, int]:
    """Write ``messages``, an iterable of (topic, timestamp_ns, message), to a new bag (no
    ROS graph involved: for synthetic runs, tests and converters). A message is a
    :class:`Serialized` (CDR bytes and type; ``recorder.serialized`` makes one of an
    rclpy message) or a message of :func:`typestore` (serialized here). A topic's
    ``offered_qos_profiles`` is :func:`offered_qos`, latched for the topics in ``latched``
    (default: the latched ones of :data:`STACK_TOPICS`). Returns the number of messages
    written per topic."""
    latched = {t.topic for t in STACK_TOPICS if t.latched} if latched is None else set(latched)
    store = typestore()
    conns: dict[tuple[str, str], object] = {}
    counts: dict[str, int] = {}
    with new_writer(path, storage) as writer:
        for topic, stamp, msg in messages:
            if isinstance(msg, Serialized):
                msgtype, data = msg
            else:
                msgtype = msg.__msgtype__
                data = store.serialize_cdr(msg, msgtype)
            key = (topic, msgtype)
            if key not in conns:
                conns[key] = writer.add_connection(topic, msgtype, typestore=store,
                                                   offered_qos_profiles=[offered_qos(topic in latched)])
            writer.write(conns[key], int(stamp), data)
            counts[topic] = counts.get(topic, 0) + 1
    return counts
