"""Recording the stack's topics to a rosbag2 from the live ROS graph (rclpy).

The bag is written with rosbags (:mod:`legged_density_planner.stack.bag`, which also reads
it back offline); receiving uses rclpy with ``raw=True`` subscriptions, so a message goes
from the middleware to the bag as the CDR bytes it was published as (no deserialize /
serialize round trip).

* **Storage.** MCAP by default (see :mod:`legged_density_planner.stack.bag`). Note that
  rosbags' sqlite3 writer keeps the whole recording in one transaction until
  :meth:`BagRecorder.close` and must be written from the thread that created it (use it
  with a single-threaded executor).
* **Timestamps.** A message whose type starts with a stamp (a ``std_msgs/Header``, or
  the ``builtin_interfaces/Time`` of ``/clock``) is stored at that stamp, read from the
  first bytes of its CDR (no deserialization): the sim time it was published for, exact
  whatever the ``/clock`` rate and however late the recorder took it, a stamp of 0 too (sim
  time starts at 0: the first tick's state, command and MPC solution are stamped 0, and a
  recorder that took them after the next /clock had stored them late). Other messages
  (``/cmd_vel``, ``/gait_command``) are stored at the
  *receive time on the recorder's clock*, which runs on sim time (``use_sim_time`` is true
  unless the caller sets it): the last ``/clock`` the recorder has seen, 0 before the
  first one, as ``ros2 bag record --use-sim-time`` does. ``ros2 bag record`` itself uses
  receive time for every message; on a stack whose ``/clock`` is slower than its state
  topics that would store a tick's state up to one clock period late, so header stamps
  are the better time axis here (README, deviations).
* **Taking the messages.** A stamped topic's messages are not delivered one by one: its
  subscription is in no executor's wait set (:class:`Polled`), and a timer takes what each such
  subscription holds every ``poll_period`` wall seconds (``POLL_PERIOD``), writes it in stamp
  order (ties in arrival order), and on :meth:`BagRecorder.close` takes the rest. The bag is
  the same; the recorder process no longer wakes for each of the state messages a sim
  second brings (an executor pass each, most of the recorder's CPU: README "Kernels").
  An unstamped message keeps its callback, which stores it at its receive time.
* **QoS.** The recorder subscribes with the stack's profile of each topic (RELIABLE, or
  LATCHED = transient local so that gains, markers and the density grid published
  before it started are received) with a deep history (``depth``, 1000) so that a busy
  executor never drops a 500 Hz message; each bag topic records the stack's publisher
  profile as its ``offered_qos_profiles`` so that ``ros2 bag play`` re-latches the latched ones.
* **Transforms and the robot model** (``transforms=True``, the default): beside what it
  hears, the recorder writes ``/tf`` from ``/odom``, ``/ground_truth/odom`` and
  ``/joint_states`` (at most ``tf_rate`` per sim second and source, at the source's stamp),
  and ``/tf_static`` (with ``lidar``, a LidarSpec, its mount ``base -> lidar`` too) and
  ``/robot_description`` (latched) at t = 0, as robot_state_publisher
  and ``ros2 bag record`` would give them (:mod:`legged_density_planner.stack.transforms`;
  rclpy here cannot import tf2_msgs, rosbags can write it).
"""

from __future__ import annotations

import importlib
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import rclpy.clock
from rclpy.exceptions import InvalidHandle
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

from legged_density_planner.common.lidar import LidarSpec
from legged_density_planner.ros import codec as ros_codec, params
from legged_density_planner.ros.node import Polled, StackNode
from legged_density_planner.ros.qos import LATCHED, RELIABLE
from legged_density_planner.stack import bag, transforms as tf

NODE_NAME = "bag_recorder"
WAIT_FOR_PUBLISHERS_TIMEOUT = 30.0   # s of wall time (BagRecorder's wait_for_publishers)
POLL_PERIOD = 0.02      # wall s between two takes of the stamped topics (BagRecorder's poll_period)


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
    """Every topic of the stack (``bag.STACK_TOPICS``) with its message class and QoS (``qos.py``)."""
    return [TopicSpec(t.topic, message_class(t.msgtype), LATCHED if t.latched else RELIABLE)
            for t in bag.STACK_TOPICS]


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


def importable(msgtype: str) -> bool:
    """Whether rclpy here has the message class of ``msgtype`` (``message_class`` finds it)."""
    try:
        message_class(msgtype)
    except ValueError:
        return False
    return True


def serialized(msg) -> bag.Serialized:
    """An rclpy message as ``bag.Serialized`` (its type name and CDR bytes), for ``bag.write_bag``."""
    return bag.Serialized(ros_type_name(type(msg)), serialize_message(msg))


def read_rclpy(path, topics=None) -> dict[str, list[tuple[int, object]]]:
    """``bag.read_bag`` with every message deserialized by rclpy into its rclpy message class;
    a type rclpy cannot import here (``/tf``'s tf2_msgs) by rosbags into its dataclass."""
    info = bag.bag_info(path)
    rows = bag.read_bag(path, topics, decode="raw")
    decoders = {}
    for topic in (t for t in rows if rows[t]):
        msgtype = info.topics[bag.resolve_in(info, topic)].msgtype
        try:
            cls = message_class(msgtype)
            decoders[topic] = lambda raw, cls=cls: deserialize_message(raw, cls)
        except ValueError:
            decoders[topic] = lambda raw, msgtype=msgtype: bag.deserialize(raw, msgtype)
    return {topic: [(stamp, decoders[topic](raw)) for stamp, raw in msgs] for topic, msgs in rows.items()}


def rosbags_qos(profile: QoSProfile) -> Qos:
    """The rosbags description of an rclpy QoS profile (for ``offered_qos_profiles``)."""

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
    reliability = profile.reliability
    if best_effort and profile.durability == DurabilityPolicy.VOLATILE:
        reliability = ReliabilityPolicy.BEST_EFFORT
    return QoSProfile(history=profile.history, depth=depth, reliability=reliability,
                      durability=profile.durability)


class BagRecorder(StackNode):
    """Writes every message of ``topic_specs`` (default: :func:`default_topics`) to the rosbag2
    folder ``path`` (created; it must not exist yet), at the times the module docstring says.

    Create it *before* the nodes it records so it sees their first messages (latched
    topics are re-delivered anyway). ``best_effort=True`` (realtime runs): the recorder
    takes the volatile topics best effort, so a recorder that falls behind cannot make a
    reliable publisher wait for its acknowledgements (up to Fast DDS's max_blocking_time);
    a reliable, niced recorder process stalled the whole realtime control loop about once
    a second, a best-effort one did not.
    It may then miss messages, which ``counts`` shows against the publishers' counters.
    ``wait_for_publishers`` {topic: node name}: the recorder subscribes to those topics
    first and to the others only once each has a publisher of that node and every
    publisher the graph knows on it is matched (or after ``wait_timeout`` wall seconds,
    logged). A bridge that waits for the recorder's subscriptions before its clock leaves
    t = 0 (``start_after_nodes``) then also waits until the recorder hears the topics other
    processes publish (a multi-process run names each stage's output: /mpc/solution from
    the NMPC, /odom from state_estimator_node, ...).
    ``counts`` holds the messages written per topic;
    :meth:`close` (also called by ``destroy_node``) finalises the bag. Relative names are
    recorded as the node resolves them (in its namespace, which goes in the custom data).
    """

    def __init__(self, path, topic_specs=None, *, storage: str = bag.DEFAULT_STORAGE, depth: int = 1000,
                 custom_data: dict | None = None, best_effort: bool = False, wait_for_publishers: dict | None = None,
                 wait_timeout: float = WAIT_FOR_PUBLISHERS_TIMEOUT, transforms: bool = True,
                 tf_rate: float = tf.DEFAULT_RATE, lidar: LidarSpec | None = None,
                 poll_period: float = POLL_PERIOD, **kwargs):
        if not 0.0 < poll_period <= 1.0:
            raise ValueError(f"poll_period must be within (0, 1] wall s, got {poll_period!r}")
        specs = list(default_topics() if topic_specs is None else topic_specs)
        names = [s.topic for s in specs]
        if len(set(names)) != len(names):
            raise ValueError(f"topics listed twice: {sorted({n for n in names if names.count(n) > 1})}")
        # checked before the node exists: storage name, and that the folder is new
        writer = bag.new_writer(path, storage, custom_data)
        self.tf_source = tf.TransformSource(tf_rate, lidar=lidar) if transforms else None
        kwargs.setdefault("node_name", NODE_NAME)
        # a tool's node: no parameter or type-description services (see the supervisor)
        kwargs.setdefault("start_parameter_services", False)
        super().__init__(**params.sim_time_by_default(kwargs))
        self.path = Path(path)
        self.storage = storage
        self.specs = specs
        self.counts = {self.resolve_topic_name(s.topic): 0 for s in specs}   # by the bag's names
        self.dropped_after_close = 0
        self._lock = threading.RLock()
        self._closed = False
        self._writer = writer
        self._polled: list = []     # (subscription, write) of the stamped topics, taken by _poll
        self._polled_group = Polled()
        store = bag.typestore()
        try:
            if self.get_namespace() != "/":     # the readers resolve the stack's names in it
                writer.set_custom_data(bag.NAMESPACE_KEY, self.get_namespace())
            writer.open()
            wait = dict(wait_for_publishers or {})
            unknown = set(wait) - set(names)
            if unknown:
                raise ValueError(f"wait_for_publishers names topics that are not recorded: {sorted(unknown)}")
            self._deferred, self._waited = [], {}
            self._tf_connection = self._add_derived(store) if self.tf_source is not None else None
            for spec in specs:
                name = self.resolve_topic_name(spec.topic)
                conn = self._writer.add_connection(name, spec.msgtype, typestore=store,
                                                   offered_qos_profiles=[rosbags_qos(spec.qos)])
                derive = self._tf_connection is not None and spec.topic in tf.SOURCE_TOPICS
                stamped = ros_codec.starts_with_stamp(spec.msg_class)
                write = self._make_writer(name, conn, spec.topic if derive else None)
                args = (spec.msg_class, spec.topic, write if stamped else self._received(write),
                        _deep(spec.qos, depth, best_effort), stamped)
                if not wait or spec.topic in wait:
                    sub = self._subscribe(*args)
                    if spec.topic in wait:
                        self._waited[spec.topic] = (sub, wait[spec.topic])
                else:
                    self._deferred.append(args)
            self._poll_timer = self.create_timer(poll_period, self._poll,
                                                 clock=rclpy.clock.Clock(clock_type=rclpy.clock.ClockType.STEADY_TIME))
            if self._deferred:
                self._wait_deadline = time.monotonic() + wait_timeout
                self._wait_timer = self.create_timer(0.05, self._subscribe_the_rest,
                                                     clock=rclpy.clock.Clock(clock_type=rclpy.clock.ClockType.STEADY_TIME))
        except BaseException:
            self._closed = True
            self._writer.abort()
            super().destroy_node()
            raise
        self.get_logger().info(f"recording {len(specs)} topics to {self.path} ({storage})")

    def _add_derived(self, store):
        """The connections of /tf, /tf_static and /robot_description; the latched two written
        at t = 0. Returns /tf's connection."""
        connections = {}
        for topic in tf.DERIVED_TOPICS:
            name = self.resolve_topic_name(topic.topic)
            if name in self.counts:
                raise ValueError(f"{name} is recorded from the graph and written from the state: listed twice")
            connections[topic.topic] = self._writer.add_connection(
                name, topic.msgtype, typestore=store, offered_qos_profiles=[bag.offered_qos(topic.latched)])
            self.counts[name] = 0
        for topic, raw in ((tf.TF_STATIC, self.tf_source.static_message()),
                           (tf.ROBOT_DESCRIPTION, self.tf_source.description())):
            self._writer.write(connections[topic], 0, raw)
            self.counts[self.resolve_topic_name(topic)] += 1
        self._tf_name = self.resolve_topic_name(tf.TF)
        return connections[tf.TF]

    def waiting_for(self) -> list[str]:
        """The topics of ``wait_for_publishers`` not heard yet (empty once all are matched)."""
        waiting = []
        for topic, (sub, node_name) in self._waited.items():
            infos = self.get_publishers_info_by_topic(sub.topic_name)
            if node_name not in {i.node_name for i in infos} or sub.get_publisher_count() < len(infos):
                waiting.append(topic)
        return waiting

    def _subscribe_the_rest(self) -> None:
        waiting = self.waiting_for()
        if waiting and time.monotonic() < self._wait_deadline:
            return
        if waiting:
            self.get_logger().error(f"subscribing to the rest without {', '.join(waiting)}: no match within "
                                    "the wait timeout")
        self._wait_timer.cancel()
        self.destroy_timer(self._wait_timer)
        for args in self._deferred:
            self._subscribe(*args)
        self._deferred = []
        self.get_logger().info("every topic subscribed" + (f" (after {', '.join(self._waited)})" if self._waited else ""))

    def _subscribe(self, msg_class, topic: str, callback, qos, stamped: bool):
        """A raw subscription: a stamped topic's is polled (``_poll`` calls ``callback(raw, stamp)``),
        an unstamped one's callback runs on each message."""
        if not stamped:
            return self.create_subscription(msg_class, topic, callback, qos, raw=True)
        sub = self.create_subscription(msg_class, topic, lambda _raw: None, qos, raw=True,
                                       callback_group=self._polled_group)
        self._polled.append((sub, callback))
        return sub

    def _poll(self) -> None:
        """Write what the polled subscriptions hold, in stamp order (ties in arrival order)."""
        batch = []
        for sub, write in self._polled:
            try:
                with sub.handle:
                    while (taken := sub.handle.take_message(sub.msg_type, True)) is not None:
                        raw, info = taken
                        batch.append((ros_codec.cdr_stamp_ns(raw), info["received_timestamp"], write, raw))
            except InvalidHandle:       # destroyed with the node
                continue
        now = None
        # (a stable sort on the key alone: equal keys keep the order they were taken in)
        for stamp, _received, write, raw in sorted(batch, key=lambda m: (m[0] is None, m[0] or 0, m[1])):
            if stamp is None:       # too short to hold a stamp: the receive time, on sim time
                now = self.get_clock().now().nanoseconds if now is None else now
            write(raw, now if stamp is None else stamp)

    def _received(self, write):
        """The callback of an unstamped topic: its message at the receive time, on sim time."""
        clock = self.get_clock()
        return lambda raw: write(raw, clock.now().nanoseconds)

    def _make_writer(self, topic: str, connection, tf_source_topic: str | None = None):
        def write(raw: bytes, stamp: int) -> None:
            with self._lock:
                if self._closed:
                    self.dropped_after_close += 1
                    return
                self._writer.write(connection, stamp, raw)
                self.counts[topic] += 1
                derived = self.tf_source.on_message(tf_source_topic, raw) if tf_source_topic is not None else None
                if derived is not None:
                    self._writer.write(self._tf_connection, *derived)
                    self.counts[self._tf_name] += 1

        return write

    @property
    def closed(self) -> bool:
        return self._closed

    def close(self) -> None:
        """Finish the bag (index, metadata.yaml). Safe to call more than once."""
        with self._lock:
            if self._closed:
                return
            self._poll()        # what the polled subscriptions still hold (the lock is reentrant)
            self._closed = True
            self._writer.close()

    def destroy_node(self):
        self.close()
        return super().destroy_node()
