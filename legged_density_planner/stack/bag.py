"""Recording the stack's topics to a rosbag2, and reading them back as arrays.

Writing and reading use rosbags (``rosbags.rosbag2.Writer``, ``rosbags.highlevel.AnyReader``,
the ``ROS2_JAZZY`` typestore for the message definitions and type hashes); receiving uses
rclpy with ``raw=True`` subscriptions, so a message goes from the middleware to the bag as
the CDR bytes it was published as (no deserialize / serialize round trip).

* **Storage.** MCAP by default (``storage="mcap"``): it is rosbag2's default storage since
  Iron (so Jazzy's ``ros2 bag`` reads it without a plugin choice), rosbags writes it as an
  append-only stream of 1 MiB chunks, and the bag is one file. ``storage="sqlite3"`` is
  supported too; note that rosbags' sqlite3 writer keeps the whole recording in one
  transaction until :meth:`BagRecorder.close` and must be written from the thread that
  created it (use it with a single-threaded executor).
* **Timestamps.** A message whose type starts with a stamp (a ``std_msgs/Header``, or
  the ``builtin_interfaces/Time`` of ``/clock``) is stored at that stamp, read from the
  first bytes of its CDR (no deserialization): the sim time it was published for, exact
  whatever the ``/clock`` rate and however late the recorder took it. Other messages
  (``/cmd_vel``, ``/gait_command``), and stamped ones with a zero stamp, are stored at the
  *receive time on the recorder's clock*, which runs on sim time (``use_sim_time`` is true
  unless the caller sets it): the last ``/clock`` the recorder has seen, 0 before the
  first one, as ``ros2 bag record --use-sim-time`` does. ``ros2 bag record`` itself uses
  receive time for every message; on a stack whose ``/clock`` is slower than its state
  topics that would store a tick's state up to one clock period late, so header stamps
  are the better time axis here (README, deviations).
* **QoS.** The recorder subscribes with the stack's profile of each topic (RELIABLE, or
  LATCHED = transient local so that gains, markers and the density grid published
  before it started are received) with a deep history (``depth``, 1000) so that a busy
  executor never drops a 500 Hz message; each bag topic records the stack's publisher
  profile as its ``offered_qos_profiles`` so that ``ros2 bag play`` re-latches the latched ones.
"""

from __future__ import annotations

import importlib
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np
from rclpy.node import Node
from rclpy.qos import QoSProfile

from legged_density_planner.ros import codec as ros_codec, topics
from legged_density_planner.ros.qos import LATCHED, RELIABLE
from legged_density_planner.common.rotations import yaw_of_quat
from legged_density_planner.ros import params

STORAGES = ("mcap", "sqlite3")
DEFAULT_STORAGE = "mcap"
NODE_NAME = "bag_recorder"


@dataclass(frozen=True)
class TopicSpec:
    """One recorded topic: name, rclpy message class, and the QoS the stack publishes it with."""

    topic: str
    msg_class: type
    qos: QoSProfile

    @property
    def msgtype(self) -> str:
        return ros_type_name(self.msg_class)


def default_topics() -> list[TopicSpec]:
    """Every topic of the stack (``topics.py``) with its message class and QoS (``qos.py``)."""
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseStamped, Twist
    from nav_msgs.msg import OccupancyGrid, Odometry
    from nav_msgs.msg import Path as PathMsg
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray, String
    from trajectory_msgs.msg import JointTrajectory, MultiDOFJointTrajectory
    from visualization_msgs.msg import MarkerArray

    table = [
        # bridge
        (topics.CLOCK, Clock, RELIABLE),
        (topics.JOINT_STATES, JointState, RELIABLE),
        (topics.ODOM, Odometry, RELIABLE),
        (topics.FOOT_CONTACTS, JointState, RELIABLE),
        (topics.BRIDGE_STATUS, DiagnosticArray, RELIABLE),
        (topics.OBSTACLE_MARKERS, MarkerArray, LATCHED),
        # leg controller -> bridge
        (topics.JOINT_COMMAND, JointState, RELIABLE),
        (topics.JOINT_GAINS, JointState, LATCHED),
        # density planner
        (topics.PLAN, PathMsg, RELIABLE),
        (topics.PLAN_HORIZON, PathMsg, RELIABLE),
        (topics.DENSITY_GRID, OccupancyGrid, LATCHED),
        (topics.PLANNER_MARKERS, MarkerArray, LATCHED),
        (topics.PLANNER_STATUS, DiagnosticArray, RELIABLE),
        (topics.GOAL_POSE, PoseStamped, RELIABLE),
        (topics.OBSTACLES, Float64MultiArray, RELIABLE),
        # body planner
        (topics.BODY_REFERENCE, MultiDOFJointTrajectory, RELIABLE),
        (topics.BODY_PLANNER_STATUS, DiagnosticArray, RELIABLE),
        # locomotion
        (topics.CMD_VEL, Twist, RELIABLE),
        (topics.GAIT_COMMAND, String, LATCHED),
        (topics.MPC_SOLUTION, JointTrajectory, RELIABLE),
        (topics.MPC_PREDICTED_PATH, PathMsg, RELIABLE),
        (topics.MPC_STATUS, DiagnosticArray, RELIABLE),
        (topics.WBC_STATUS, DiagnosticArray, RELIABLE),
    ]
    return [TopicSpec(*row) for row in table]


def ros_type_name(msg_class: type) -> str:
    """``nav_msgs.msg.Odometry`` -> ``"nav_msgs/msg/Odometry"`` (the name rosbags and rosbag2 use)."""
    parts = msg_class.__module__.split(".")
    if len(parts) < 2 or parts[1] not in ("msg", "srv", "action"):
        raise ValueError(f"{msg_class!r} is not a ROS 2 interface class")
    return f"{parts[0]}/{parts[1]}/{msg_class.__name__}"


def message_class(msgtype: str) -> type:
    """``"nav_msgs/msg/Odometry"`` -> the rclpy message class ``nav_msgs.msg.Odometry``."""
    try:
        pkg, kind, name = msgtype.split("/")
        return getattr(importlib.import_module(f"{pkg}.{kind}"), name)
    except (ValueError, ImportError, AttributeError) as exc:
        raise ValueError(f"no Python message class for {msgtype!r}: {exc}") from exc


_TYPESTORE = None


def typestore():
    """rosbags' Jazzy typestore (message definitions, RIHS01 hashes, CDR), made once."""
    global _TYPESTORE
    if _TYPESTORE is None:
        from rosbags.typesys import Stores, get_typestore

        _TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
    return _TYPESTORE


def _storage_plugin(storage: str):
    from rosbags.rosbag2 import StoragePlugin

    if storage not in STORAGES:
        raise ValueError(f"storage must be one of {STORAGES}, got {storage!r}")
    return StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3


def _rosbags_qos(profile: QoSProfile):
    """The rosbags description of an rclpy QoS profile (for ``offered_qos_profiles``)."""
    from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

    def duration(d) -> QosTime:
        sec, nsec = divmod(int(d.nanoseconds), 1_000_000_000)
        return QosTime(sec, nsec)

    return Qos(history=QosHistory[profile.history.name], depth=int(profile.depth),
               reliability=QosReliability[profile.reliability.name],
               durability=QosDurability[profile.durability.name],
               deadline=duration(profile.deadline), lifespan=duration(profile.lifespan),
               liveliness=QosLiveliness[profile.liveliness.name],
               liveliness_lease_duration=duration(profile.liveliness_lease_duration),
               avoid_ros_namespace_conventions=bool(profile.avoid_ros_namespace_conventions))


def _deep(profile: QoSProfile, depth: int, best_effort: bool = False) -> QoSProfile:
    """The recorder's profile for a topic: deep, and best effort for the volatile topics
    when asked (latched topics stay reliable and transient local)."""
    from rclpy.qos import DurabilityPolicy, ReliabilityPolicy

    reliability = profile.reliability
    if best_effort and profile.durability == DurabilityPolicy.VOLATILE:
        reliability = ReliabilityPolicy.BEST_EFFORT
    return QoSProfile(history=profile.history, depth=depth, reliability=reliability,
                      durability=profile.durability)


class BagRecorder(Node):
    """Writes every message of ``topic_specs`` (default: :func:`default_topics`) to the rosbag2
    folder ``path`` (created; it must not exist yet), at the times the module docstring says.

    Create it *before* the nodes it records so it sees their first messages (latched
    topics are re-delivered anyway). ``best_effort=True`` (realtime runs): the recorder
    takes the volatile topics best effort, so a recorder that falls behind cannot make a
    reliable publisher wait for its acknowledgements (Fast DDS's max_blocking_time is
    100 ms). In realtime runs with a reliable, niced recorder process the whole control
    loop stalled for 110-120 ms about once a second; with a best-effort one it did not.
    It may then miss messages, which ``counts`` shows against the publishers' counters.
    ``counts`` holds the messages written per topic;
    :meth:`close` (also called by ``destroy_node``) finalises the bag.
    """

    def __init__(self, path, topic_specs=None, *, storage: str = DEFAULT_STORAGE, depth: int = 1000,
                 custom_data: dict | None = None, best_effort: bool = False, **kwargs):
        from rosbags.rosbag2 import Writer


        specs = list(default_topics() if topic_specs is None else topic_specs)
        names = [s.topic for s in specs]
        if len(set(names)) != len(names):
            raise ValueError(f"topics listed twice: {sorted({n for n in names if names.count(n) > 1})}")
        # checked before the node exists: storage name, and that the folder is new
        writer = Writer(Path(path), version=9, storage_plugin=_storage_plugin(storage))
        for key, value in (custom_data or {}).items():
            writer.set_custom_data(str(key), str(value))
        kwargs.setdefault("node_name", NODE_NAME)
        super().__init__(**params.sim_time_by_default(kwargs))
        self.path = Path(path)
        self.storage = storage
        self.specs = specs
        self.counts = {s.topic: 0 for s in specs}
        self.dropped_after_close = 0
        self._lock = threading.Lock()
        self._closed = False
        self._writer = writer
        store = typestore()
        try:
            writer.open()
            for spec in specs:
                conn = self._writer.add_connection(spec.topic, spec.msgtype, typestore=store,
                                                   offered_qos_profiles=[_rosbags_qos(spec.qos)])
                callback = self._make_callback(spec.topic, conn, ros_codec.starts_with_stamp(spec.msg_class))
                self.create_subscription(spec.msg_class, spec.topic, callback, _deep(spec.qos, depth, best_effort),
                                         raw=True)
        except BaseException:
            self._closed = True
            self._writer.abort()
            super().destroy_node()
            raise
        self.get_logger().info(f"recording {len(specs)} topics to {self.path} ({storage})")

    def _make_callback(self, topic: str, connection, stamped: bool):
        clock = self.get_clock()

        def callback(raw: bytes) -> None:
            stamp = ros_codec.cdr_stamp_ns(raw) if stamped else None
            if not stamp:
                stamp = clock.now().nanoseconds
            with self._lock:
                if self._closed:
                    self.dropped_after_close += 1
                    return
                self._writer.write(connection, stamp, raw)
                self.counts[topic] += 1

        return callback

    @property
    def closed(self) -> bool:
        return self._closed

    def close(self) -> None:
        """Finish the bag (index, metadata.yaml). Safe to call more than once."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._writer.close()

    def destroy_node(self):
        self.close()
        return super().destroy_node()


# ---- reading --------------------------------------------------------------------------
def _reader(path):
    from rosbags.highlevel import AnyReader

    return AnyReader([Path(path)], default_typestore=typestore())


def bag_topics(path) -> dict[str, tuple[str, int]]:
    """topic -> (message type, message count) of a bag."""
    with _reader(path) as reader:
        return {name: (info.msgtype, info.msgcount) for name, info in reader.topics.items()}


def read_bag(path, topics=None, *, decode: str = "rclpy") -> dict[str, list[tuple[int, object]]]:
    """topic -> [(timestamp_ns, message), ...] in time order, for ``topics`` (default: all).

    ``decode``: ``"rclpy"`` (rclpy message objects, what ``ros_codec`` decodes), ``"rosbags"``
    (rosbags' dataclasses, no ROS install needed) or ``"raw"`` (the CDR bytes). Every
    requested topic is a key, with an empty list if the bag has none of it.
    """
    if decode not in ("rclpy", "rosbags", "raw"):
        raise ValueError(f"decode must be 'rclpy', 'rosbags' or 'raw', got {decode!r}")
    wanted = None if topics is None else set(topics)
    out: dict[str, list[tuple[int, object]]] = {t: [] for t in (wanted or ())}
    with _reader(path) as reader:
        conns = [c for c in reader.connections if wanted is None or c.topic in wanted]
        for c in conns:
            out.setdefault(c.topic, [])
        if not conns:
            return out
        if decode == "rclpy":
            from rclpy.serialization import deserialize_message

            classes = {c.msgtype: message_class(c.msgtype) for c in conns}
        for conn, stamp, raw in reader.messages(connections=conns):
            if decode == "rclpy":
                msg = deserialize_message(raw, classes[conn.msgtype])
            elif decode == "rosbags":
                msg = reader.deserialize(raw, conn.msgtype)
            else:
                msg = bytes(raw)
            out[conn.topic].append((stamp, msg))
    return out


def _messages(bag, topic: str) -> list:
    """The (timestamp, rclpy message) list of ``topic`` from a path or a :func:`read_bag` dict."""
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
        pos, quat, _, _ = ros_codec.odometry_arrays(msg)
        rows.append((ros_codec.from_time(msg.header.stamp), *pos, yaw_of_quat(quat)))
    a = np.array(rows, float).reshape(-1, 5)
    return BaseTrajectory(a[:, 0], a[:, 1], a[:, 2], a[:, 3], np.unwrap(a[:, 4]))


def foot_forces(bag, topic: str = topics.FOOT_CONTACTS) -> FootForces:
    """The measured forces of the floor on the feet (and contact flags) from /foot_contacts."""
    t, forces, contacts = [], [], []
    for _, msg in _messages(bag, topic):
        contact, force = ros_codec.foot_contact_arrays(msg)
        t.append(ros_codec.from_time(msg.header.stamp))
        forces.append(force)
        contacts.append(contact)
    n = len(topics.FOOT_ORDER)
    return FootForces(np.array(t, float), np.array(forces, float).reshape(-1, n, 3),
                      np.array(contacts, bool).reshape(-1, n))


def mpc_forces(bag, topic: str = topics.MPC_SOLUTION) -> FootForces:
    """The MPC's commanded forces of its first node, at each solution's time (its header
    stamp, the state it solved from), from /mpc/solution via ``ros_codec.mpc_output``;
    ``contact`` is the first node's planned contact. A message that cannot be decoded
    raises ValueError naming its bag time."""
    t, forces, contacts = [], [], []
    for stamp, msg in _messages(bag, topic):
        try:
            out, _ = ros_codec.mpc_output(msg)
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
        t = ros_codec.from_time(msg.header.stamp)
        if with_times:
            out.append((t, pts, np.array([ros_codec.from_time(p.header.stamp) for p in msg.poses], float)))
        else:
            out.append((t, pts))
    return out


def body_reference(bag, topic: str = topics.BODY_REFERENCE) -> BaseTrajectory:
    """The body reference where it starts, per /body_reference message: the pose of its
    first point at its stamp (``ros_codec.base_reference``), yaw unwrapped across messages."""
    rows = []
    for stamp, msg in _messages(bag, topic):
        try:
            ref = ros_codec.base_reference(msg)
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
def write_bag(path, messages, *, storage: str = DEFAULT_STORAGE, topic_specs=None) -> dict[str, int]:
    """Write ``messages``, an iterable of (topic, timestamp_ns, rclpy message), to a new bag
    (no ROS graph involved: for synthetic runs, tests and converters). A topic's QoS is
    taken from ``topic_specs`` (default: :func:`default_topics`), RELIABLE if it is not
    listed. Returns the number of messages written per topic."""
    from rclpy.serialization import serialize_message
    from rosbags.rosbag2 import Writer

    qos = {s.topic: s.qos for s in (default_topics() if topic_specs is None else topic_specs)}
    store = typestore()
    conns: dict[tuple[str, str], object] = {}
    counts: dict[str, int] = {}
    with Writer(Path(path), version=9, storage_plugin=_storage_plugin(storage)) as writer:
        for topic, stamp, msg in messages:
            key = (topic, ros_type_name(type(msg)))
            if key not in conns:
                conns[key] = writer.add_connection(
                    topic, key[1], typestore=store,
                    offered_qos_profiles=[_rosbags_qos(qos.get(topic, RELIABLE))])
            writer.write(conns[key], int(stamp), serialize_message(msg))
            counts[topic] = counts.get(topic, 0) + 1
    return counts
