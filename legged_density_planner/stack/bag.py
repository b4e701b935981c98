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
* **Namespaces.** A bag stores fully qualified names (``/robot1/odom`` for a run under
  ``--namespace robot1``). The readers take the stack's relative names
  (``ros.topics``) and resolve them in the bag's namespace (:func:`bag_namespace`:
  its ``custom_data`` :data:`NAMESPACE_KEY`, else found from its topic names); an
  absolute name is read as it is.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np
from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import CompressionFormat, CompressionMode, Reader, ReaderError, StoragePlugin, Writer
from rosbags.serde import SerdeError
from rosbags.typesys import Stores, get_typestore

from legged_density_planner.common.rotations import yaw_of_quat
from legged_density_planner.ros import cdr, layout, topics

STORAGES = ("mcap", "sqlite3")
DEFAULT_STORAGE = "mcap"
NAMESPACE_KEY = "ros_namespace"     # custom_data: the namespace the run's nodes were in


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
    (topics.GROUND_TRUTH_ODOM, "nav_msgs/msg/Odometry"),
    (topics.IMU, "sensor_msgs/msg/Imu"),
    (topics.FOOT_CONTACTS, "sensor_msgs/msg/JointState"),
    (topics.BRIDGE_STATUS, "diagnostic_msgs/msg/DiagnosticArray"),
    (topics.OBSTACLE_MARKERS, "visualization_msgs/msg/MarkerArray", True),
    (topics.SCAN, "sensor_msgs/msg/LaserScan"),
    # obstacle mapper (--perception lidar)
    (topics.MAPPED_OBSTACLE_MARKERS, "visualization_msgs/msg/MarkerArray", True),
    (topics.SEEN_MAP, "nav_msgs/msg/OccupancyGrid", True),
    (topics.MAPPER_STATUS, "diagnostic_msgs/msg/DiagnosticArray"),
    # leg controller -> bridge
    (topics.JOINT_COMMAND, "sensor_msgs/msg/JointState"),
    (topics.JOINT_GAINS, "sensor_msgs/msg/JointState", True),
    # density planner
    (topics.PLAN, "nav_msgs/msg/Path"),
    (topics.PLAN_HORIZON, "nav_msgs/msg/Path"),
    (topics.DENSITY_GRID, "nav_msgs/msg/OccupancyGrid", True),
    (topics.PLANNER_MARKERS, "visualization_msgs/msg/MarkerArray", True),
    (topics.PLANNER_RINGS, "std_msgs/msg/Float64MultiArray", True),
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
    # state estimator
    (topics.ESTIMATOR_STATUS, "diagnostic_msgs/msg/DiagnosticArray"),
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


def new_writer(path, storage: str = DEFAULT_STORAGE, custom_data: dict | None = None,
               compress: bool = False) -> Writer:
    """A rosbags Writer of a new bag folder ``path`` (it must not exist yet), not opened yet;
    ``compress``: zstd inside the storage (MCAP chunks; sqlite3: per message)."""
    writer = Writer(Path(path), version=9, storage_plugin=storage_plugin(storage))
    if compress:
        mode = CompressionMode.STORAGE if storage == "mcap" else CompressionMode.MESSAGE
        writer.set_compression(mode, CompressionFormat.ZSTD)
    for key, value in (custom_data or {}).items():
        writer.set_custom_data(str(key), str(value))
    return writer


# ---- reading --------------------------------------------------------------------------
class BagError(ValueError):
    """A path that is not a readable rosbag2: missing, not a bag, truncated or corrupt."""


#: What rosbags (and the storages under it) raise for a bag it cannot read.
READ_ERRORS = (OSError, ReaderError, AnyReaderError, KeyError, ValueError, EOFError)


def _existing(path) -> Path:
    path = Path(path)
    if not path.exists():
        raise BagError(f"{path}: no such bag (file or folder)")
    return path


def _reader(path):
    path = _existing(path)
    try:
        return AnyReader([path], default_typestore=typestore())
    except READ_ERRORS as exc:
        raise BagError(f"{path}: not a readable rosbag2: {exc}") from exc


class TopicInfo(NamedTuple):
    """One topic of a bag: type, message count and the QoS profiles its publishers offered."""

    msgtype: str
    count: int
    offered_qos: tuple


class BagInfo(NamedTuple):
    """A bag's metadata: storage, time span (ns), topics and ``custom_data``."""

    path: Path
    storage: str
    start_ns: int
    end_ns: int
    topics: dict
    custom_data: dict


_INFO_CACHE: dict = {}
_INFO_CACHE_SIZE = 32


def _files_key(path: Path) -> tuple:
    """What identifies a bag's bytes on disk: every file's name, size and modification time."""
    files = sorted(path.iterdir()) if path.is_dir() else [path]
    key = []
    for f in files:
        try:
            st = f.stat()
        except OSError:
            continue
        key.append((f.name, st.st_size, st.st_mtime_ns))
    return (str(path.resolve()), tuple(key))


def bag_info(path) -> BagInfo:
    """Read a rosbag2's metadata (raises :class:`BagError` for anything but a readable bag).

    Opening a bag parses every topic's QoS YAML (rosbags), about 20 ms a topic; the result
    is kept per path while no file of the bag changes (name, size, modification time), so
    the report, the plots and a test reading one bag open it for its metadata once."""
    path = _existing(path)
    key = _files_key(path)
    info = _INFO_CACHE.get(key)
    if info is None:
        info = _read_info(path)
        if len(_INFO_CACHE) >= _INFO_CACHE_SIZE:
            _INFO_CACHE.pop(next(iter(_INFO_CACHE)))
        _INFO_CACHE[key] = info
    # the caller's own dicts: the cached ones stay as read
    return info._replace(path=path, topics=dict(info.topics), custom_data=dict(info.custom_data))


def _read_info(path: Path) -> BagInfo:
    try:
        with Reader(path) as reader:
            meta = reader.storage.metadata
            infos = {}
            for conn in reader.connections:
                qos = tuple(getattr(conn.ext, "offered_qos_profiles", ()) or ())
                old = infos.get(conn.topic)
                count = (old.count if old else 0) + int(conn.msgcount)
                infos[conn.topic] = TopicInfo(conn.msgtype, count, qos if old is None else old.offered_qos)
            storage = "sqlite3" if any(Path(p).suffix == ".db3" for p in getattr(reader.storage, "paths", ())) \
                else "mcap"
            return BagInfo(path, storage, int(reader.start_time if reader.message_count else 0),
                           int(reader.end_time if reader.message_count else 0), infos, dict(meta.custom or {}))
    except READ_ERRORS as exc:
        raise BagError(f"{path}: not a readable rosbag2: {exc}") from exc


def deserialize(raw: bytes, msgtype: str):
    """CDR bytes -> the Jazzy typestore's message of ``msgtype``.

    As ``Typestore.deserialize_cdr``, but bytes after the message are allowed: rclpy's
    ``serialize_message`` (and so a bag written from it) can end a message with a few
    bytes more than it holds (a JointState with empty velocity and effort: 8 more), which
    rosbags' own size check refuses. Raises ValueError for a buffer that is not plain CDR
    or not a ``msgtype`` (truncated, a sequence longer than the buffer, a bad string)."""
    if len(raw) < 4 or bytes(raw[:2]) not in (b"\x00\x00", b"\x00\x01"):
        raise ValueError(f"{msgtype}: not a plain CDR buffer (encapsulation {bytes(raw[:4])!r})")
    store = typestore()
    msgdef = store.get_msgdef(msgtype)
    decode = msgdef.deserialize_cdr_le if raw[1] else msgdef.deserialize_cdr_be
    try:
        msg, _ = decode(raw[4:], 0, msgdef.cls, store)
    except (SerdeError, struct.error, IndexError, UnicodeDecodeError) as exc:
        raise ValueError(f"{msgtype}: cannot be decoded from its {len(raw)} bytes: {exc}") from exc
    return msg


def _resolve(topic: str, namespace: str | None) -> str:
    return topics.resolve(topic, namespace or topics.ROOT)


def bag_namespace(info: BagInfo) -> str:
    """The namespace a bag's run was in: its custom data's :data:`NAMESPACE_KEY`, else the
    prefix under which most of :data:`STACK_TOPICS` are found ("/" for none)."""
    given = info.custom_data.get(NAMESPACE_KEY)
    if given:
        return topics.normalize_namespace(given)
    votes: dict[str, int] = {}
    for name in info.topics:
        for t in STACK_TOPICS:
            if name.endswith("/" + t.topic):
                prefix = name[:-len(t.topic) - 1] or topics.ROOT
                votes[prefix] = votes.get(prefix, 0) + 1
    return max(votes, key=lambda k: (votes[k], k == topics.ROOT)) if votes else topics.ROOT


def resolve_in(info: BagInfo, topic: str) -> str:
    """The bag's name of the stack's ``topic`` (:func:`bag_namespace`)."""
    return topics.resolve(topic, bag_namespace(info))


def bag_topics(path) -> dict[str, tuple[str, int]]:
    """topic -> (message type, message count) of a bag."""
    return {name: (info.msgtype, info.count) for name, info in bag_info(path).topics.items()}


def read_bag(path, topics=None, *, decode: str = "rosbags", raw_topics=(),
             skipped: list | None = None) -> dict[str, list[tuple[int, object]]]:
    """topic -> [(timestamp_ns, message), ...] in time order, for ``topics`` (default: all).

    ``decode``: ``"rosbags"`` (rosbags' dataclasses of the Jazzy typestore,
    :func:`deserialize`, which ``ros.layout`` decodes) or ``"raw"`` (the CDR bytes; rclpy's ``deserialize_message``
    turns them into rclpy messages); ``raw_topics`` are left as CDR bytes either way (the
    readers here decode the bytes of :data:`RAW_TOPICS` with ``ros.cdr``'s array decoders,
    several times faster than rosbags' dataclasses). Every requested topic is a key, with an empty list if the bag
    has none of it. A message that cannot be decoded raises :class:`BagError` naming its topic
    and bag time, or, with ``skipped`` (a list), is left out and named there.
    """
    if decode not in ("rosbags", "raw"):
        raise ValueError(f"decode must be 'rosbags' or 'raw', got {decode!r}")
    info = bag_info(path)
    namespace = bag_namespace(info)
    wanted = list(info.topics) if topics is None else list(topics)
    keep_raw = {_resolve(t, namespace) for t in raw_topics}
    out: dict[str, list[tuple[int, object]]] = {t: [] for t in wanted}
    for stamp, topic, raw in iter_raw(path, wanted, namespace=namespace):
        name = _resolve(topic, namespace)
        if decode == "raw" or name in keep_raw:
            out[topic].append((stamp, raw))
            continue
        try:
            out[topic].append((stamp, deserialize(raw, info.topics[name].msgtype)))
        except ValueError as exc:
            where = f"{topic} at {stamp * 1e-9:.3f} s: {exc}"
            if skipped is None:
                raise BagError(f"{path}: a message cannot be decoded: {where}") from exc
            skipped.append(where)
    return out


def iter_raw(path, topics=None, start_ns: int | None = None, namespace: str | None = None):
    """Yield (timestamp_ns, topic, CDR bytes) of ``topics`` (default: all) from ``start_ns``
    on, in time order, one at a time (a bag of any size); :class:`BagError` if it breaks off.
    A relative name is read in ``namespace`` (default: :func:`bag_namespace`) and yielded as
    it was asked for."""
    if topics is not None and namespace is None and any(not t.startswith("/") for t in topics):
        namespace = bag_namespace(bag_info(path))
    asked = None if topics is None else {_resolve(t, namespace): t for t in topics}
    stamp = None
    try:
        with _reader(path) as reader:
            conns = [c for c in reader.connections if asked is None or c.topic in asked]
            if not conns:
                return
            for conn, stamp, raw in reader.messages(connections=conns, start=start_ns):
                yield stamp, conn.topic if asked is None else asked[conn.topic], bytes(raw)
    except BagError:
        raise
    except READ_ERRORS as exc:
        where = "at its start" if stamp is None else f"after bag time {stamp * 1e-9:.3f} s"
        raise BagError(f"{path}: cannot be read {where}: {exc}") from exc


def _messages(bag, topic: str) -> list:
    """The (timestamp, message) list of ``topic`` from a path or a :func:`read_bag` dict."""
    if isinstance(bag, (str, Path)):
        bag = read_bag(bag, [topic])
    return bag.get(topic, bag.get(topics.resolve(topic), []))   # read by the stack's name, or the bag's (root)


def _decoded(bag, topic: str, decode, skipped: list | None):
    """(bag time ns, ``decode(msg)``) of each message of ``topic``. A message ``decode``
    refuses (ValueError) raises ValueError naming the topic and its bag time, or, with
    ``skipped`` (a list), is left out and named there: one bad message does not cost the
    plots of a whole run."""
    for stamp, msg in _messages(bag, topic):
        try:
            value = decode(msg)
        except ValueError as exc:
            where = f"{topic} at {stamp * 1e-9:.3f} s: {exc}"
            if skipped is None:
                raise ValueError(where) from exc
            skipped.append(where)
            continue
        yield stamp, value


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


def _base_pose(msg) -> tuple:
    if _is_raw(msg):
        odom = cdr.decode_odometry(msg)
        return odom.stamp, odom.position, odom.orientation
    pos, quat, _, _ = layout.odometry_arrays(msg)
    return layout.from_time(msg.header.stamp), pos, quat


def base_trajectory(bag, topic: str | None = None, skipped: list | None = None) -> BaseTrajectory:
    """The walked base pose (header stamps) from ``topic``; by default the true one,
    /ground_truth/odom, or /odom in a bag without it (``skipped``: see :func:`_decoded`)."""
    if topic is None:
        topic = topics.GROUND_TRUTH_ODOM if _messages(bag, topics.GROUND_TRUTH_ODOM) else topics.ODOM
    rows = [(stamp, *pos, yaw_of_quat(quat)) for _, (stamp, pos, quat) in _decoded(bag, topic, _base_pose, skipped)]
    a = np.array(rows, float).reshape(-1, 5)
    return BaseTrajectory(a[:, 0], a[:, 1], a[:, 2], a[:, 3], np.unwrap(a[:, 4]))


def _feet(msg) -> tuple:
    if _is_raw(msg):
        msg = cdr.decode_joint_state(msg)
        return (msg.stamp, *layout.foot_contact_arrays(msg))
    return (layout.from_time(msg.header.stamp), *layout.foot_contact_arrays(msg))


def foot_forces(bag, topic: str = topics.FOOT_CONTACTS, skipped: list | None = None) -> FootForces:
    """The measured forces of the floor on the feet (and contact flags) from /foot_contacts
    (``skipped``: see :func:`_decoded`)."""
    t, forces, contacts = [], [], []
    for _, (stamp, contact, force) in _decoded(bag, topic, _feet, skipped):
        t.append(stamp)
        forces.append(force)
        contacts.append(contact)
    n = len(topics.FOOT_ORDER)
    return FootForces(np.array(t, float), np.array(forces, float).reshape(-1, n, 3),
                      np.array(contacts, bool).reshape(-1, n))


def mpc_forces(bag, topic: str = topics.MPC_SOLUTION, skipped: list | None = None) -> FootForces:
    """The MPC's commanded forces of its first node, at each solution's time (its header
    stamp, the state it solved from), from /mpc/solution via ``layout.mpc_output``;
    ``contact`` is the first node's planned contact. A message that cannot be decoded
    raises ValueError naming its bag time (with ``skipped``: see :func:`_decoded`)."""
    t, forces, contacts = [], [], []
    for _, (out, _) in _decoded(bag, topic, layout.mpc_output, skipped):
        t.append(out.t0)
        forces.append(out.forces[0].reshape(4, 3))
        contacts.append(out.contacts[0])
    return FootForces(np.array(t, float), np.array(forces, float).reshape(-1, 4, 3),
                      np.array(contacts, bool).reshape(-1, 4))


def _is_raw(msg) -> bool:
    return isinstance(msg, (bytes, bytearray, memoryview))


def path_data(msg) -> cdr.PathData:
    """A nav_msgs/Path as arrays, from its CDR bytes (``cdr.decode_path``) or a rosbags message."""
    if _is_raw(msg):
        return cdr.decode_path(msg)
    n = len(msg.poses)
    return cdr.PathData(layout.from_time(msg.header.stamp), msg.header.frame_id,
                        np.array([layout.from_time(p.header.stamp) for p in msg.poses], float),
                        np.array([(p.pose.position.x, p.pose.position.y, p.pose.position.z) for p in msg.poses],
                                 float).reshape(n, 3),
                        np.array([(p.pose.orientation.x, p.pose.orientation.y, p.pose.orientation.z,
                                   p.pose.orientation.w) for p in msg.poses], float).reshape(n, 4))


def base_reference_of(msg):
    """A /body_reference as a BaseReference, from its CDR bytes (``cdr.decode_base_reference``)
    or a rosbags message (``layout.base_reference``); ValueError for a bad one."""
    return cdr.decode_base_reference(msg) if _is_raw(msg) else layout.base_reference(msg)


def planned_paths(bag, topic: str = topics.PLAN, *, with_times: bool = False,
                  skipped: list | None = None) -> list[tuple]:
    """[(t, points (M, 2)), ...] of /plan (t: header stamp, s); ``with_times`` adds the poses'
    stamps (M,) as a third element (for the planner: t + flow time; ``skipped``: see
    :func:`_decoded`)."""
    out = []
    for _, plan in _decoded(bag, topic, path_data, skipped):
        pts = plan.positions[:, :2]
        out.append((plan.stamp, pts, plan.stamps) if with_times else (plan.stamp, pts))
    return out


def body_reference(bag, topic: str = topics.BODY_REFERENCE, skipped: list | None = None) -> BaseTrajectory:
    """The body reference where it starts, per /body_reference message: the pose of its
    first point at its stamp (``layout.base_reference``), yaw unwrapped across messages
    (a bad message raises ValueError naming its bag time; with ``skipped``: see :func:`_decoded`)."""
    rows = []
    for _, ref in _decoded(bag, topic, base_reference_of, skipped):
        rows.append((ref.times[0], *ref.pos[0], ref.yaw[0]))
    a = np.array(rows, float).reshape(-1, 5)
    return BaseTrajectory(a[:, 0], a[:, 1], a[:, 2], a[:, 3], np.unwrap(a[:, 4]))


def obstacle_updates(bag, topic: str = topics.OBSTACLES) -> list[tuple[float, np.ndarray]]:
    """[(t, rows (k, 4) of cx, cy, r, s), ...] of the run-time /obstacles (the obstacle mapper's
    with --perception lidar); t: the bag time, s. A message whose length is not a multiple of 4
    is skipped (the planner refuses it too)."""
    out = []
    for stamp, msg in _messages(bag, topic):
        data = np.asarray(msg.data, float)
        if data.size % 4 == 0:
            out.append((stamp * 1e-9, data.reshape(-1, 4)))
    return out


@dataclass
class RunData:
    """What the plots need from a run, as arrays."""

    base: BaseTrajectory
    measured_forces: FootForces
    mpc_forces: FootForces
    plans: list                     # [(t, points (M, 2), pose stamps (M,)), ...]
    reference: BaseTrajectory
    obstacles: list = ()            # obstacle_updates: [(t, rows (k, 4)), ...] (the mapper's, with the lidar)
    skipped: tuple = ()             # "topic at t s: why" of each message that could not be decoded


RUN_TOPICS = (topics.ODOM, topics.GROUND_TRUTH_ODOM, topics.FOOT_CONTACTS, topics.MPC_SOLUTION, topics.PLAN,
              topics.BODY_REFERENCE, topics.OBSTACLES)
# read as CDR bytes (``read_bag``'s raw_topics) and decoded by ``ros.cdr``'s array readers
RAW_TOPICS = (topics.ODOM, topics.GROUND_TRUTH_ODOM, topics.FOOT_CONTACTS, topics.PLAN, topics.BODY_REFERENCE)


def load_run(path, messages: dict | None = None, skipped: list | None = None) -> RunData:
    """Read the plotted topics of a bag in one pass (or take them from ``messages``, a
    :func:`read_bag` dict holding :data:`RUN_TOPICS`); a message that cannot be decoded is
    left out and named in the RunData's ``skipped`` (after those of ``skipped``, the ones
    the caller's read left out)."""
    skipped = list(skipped or ())   # a message that cannot be decoded is left out of the plots and named here
    bag = read_bag(path, RUN_TOPICS, raw_topics=RAW_TOPICS, skipped=skipped) if messages is None else messages
    return RunData(base=base_trajectory(bag, skipped=skipped), measured_forces=foot_forces(bag, skipped=skipped),
                   mpc_forces=mpc_forces(bag, skipped=skipped),
                   plans=planned_paths(bag, with_times=True, skipped=skipped),
                   reference=body_reference(bag, skipped=skipped), obstacles=obstacle_updates(bag),
                   skipped=tuple(skipped))


# ---- writing offline ------------------------------------------------------------------
def write_bag(path, messages, *, storage: str = DEFAULT_STORAGE, latched=None,
              namespace: str = topics.ROOT) -> dict[str, int]:
    """Write ``messages``, an iterable of (topic, timestamp_ns, message), to a new bag (no
    ROS graph involved: for synthetic runs, tests and converters). A message is a
    :class:`Serialized` (CDR bytes and type; ``recorder.serialized`` makes one of an
    rclpy message) or a message of :func:`typestore` (serialized here). A topic's
    ``offered_qos_profiles`` is :func:`offered_qos`, latched for the topics in ``latched``
    (default: the latched ones of :data:`STACK_TOPICS`). Relative names are stored
    resolved in ``namespace`` (and it goes in the custom data unless it is the root).
    Returns the number of messages written per fully qualified topic."""
    latched = {t.topic for t in STACK_TOPICS if t.latched} if latched is None else set(latched)
    latched = {topics.resolve(t, namespace) for t in latched}
    store = typestore()
    conns: dict[tuple[str, str], object] = {}
    counts: dict[str, int] = {}
    custom = {NAMESPACE_KEY: namespace} if namespace != topics.ROOT else None
    with new_writer(path, storage, custom) as writer:
        for topic, stamp, msg in messages:
            topic = topics.resolve(topic, namespace)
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


def copy_bag(src, dst, topics=None, *, storage: str = DEFAULT_STORAGE, compress: bool = True,
             custom_data: dict | None = None) -> dict[str, int]:
    """Copy the ``topics`` (default: all) of the bag ``src`` to a new bag ``dst``, byte for
    byte, with their types, offered QoS and the metadata's custom data (or ``custom_data``
    instead), zstd-compressed with ``compress``: a run cut down to what a test needs.
    Returns the messages per topic."""
    info = bag_info(src)
    namespace = bag_namespace(info)
    wanted = list(info.topics) if topics is None else [_resolve(t, namespace) for t in topics]
    missing = [t for t in wanted if t not in info.topics]
    if missing:
        raise BagError(f"{src}: has no {missing}")
    store = typestore()
    counts = {t: 0 for t in wanted}
    custom = info.custom_data if custom_data is None else custom_data
    with new_writer(dst, storage, custom, compress=compress) as writer:
        conns = {t: writer.add_connection(t, info.topics[t].msgtype, typestore=store,
                                          offered_qos_profiles=list(info.topics[t].offered_qos))
                 for t in wanted}
        for stamp, topic, raw in iter_raw(src, wanted):
            writer.write(conns[topic], stamp, raw)
            counts[topic] += 1
    return counts
