"""A run live in Foxglove: the Foxglove SDK's WebSocket server fed from the stack's topics.

``legged-nav run ... --foxglove [HOST:PORT]`` adds a :class:`FoxgloveView` node to the run's
process. It serves, as foxglove_bridge does for a ROS graph:

* every topic of the stack (``bag.STACK_TOPICS``: the plan and the horizon, the MPC's
  predicted path, the density field as ``nav_msgs/OccupancyGrid``, the obstacles with their
  sensing rings as ``visualization_msgs/MarkerArray``, the state, the statuses) as the CDR
  bytes they were published as, with their ``ros2msg`` schema from rosbags' Jazzy typestore,
  which the Foxglove app decodes itself;
* ``/tf``, ``/tf_static`` and ``/robot_description`` made from the state
  (:mod:`legged_density_planner.stack.transforms`, the same bytes the bag holds); the URDF's
  ``package://example-robot-data/...`` meshes are served as assets from the installed
  example-robot-data, so the app draws the Go1's links without a ROS install;
* ``/foxglove/grf``: the measured ground reaction forces as arrows at the feet
  (``foxglove.SceneUpdate``), and ``/foxglove/summary`` (JSON): the supervisor's numbers.

Names are resolved in the node's namespace (``--namespace``): ``/robot1/odom``. The
messages' log times are their header stamps (sim time) and the server broadcasts the sim
time, so the app's clock is the run's.

**Cost.** Nothing is subscribed on the ROS side while no client subscribes to a channel: a
steady 5 Hz timer makes the rclpy subscription of a channel when the SDK reports a sink on
it and removes it when the last goes. Latched data (``/tf_static``, ``/robot_description``,
the latched topics' newest message) is sent again to each new subscriber.
"""

from __future__ import annotations

import math
import queue
from pathlib import Path

import numpy as np
import rclpy.clock

from legged_density_planner.common import robot, tf_tree
from legged_density_planner.common.lidar import LidarSpec
from legged_density_planner.ros import cdr, codec as ros_codec, layout, params, topics
from legged_density_planner.ros.node import StackNode
from legged_density_planner.ros.qos import LATCHED, RELIABLE
from legged_density_planner.ros.spin import spin_until_idle
from legged_density_planner.stack import bag, transforms as tf
from legged_density_planner.stack.foxglove_layout import GRF_TOPIC, SUMMARY_TOPIC
from legged_density_planner.stack.recorder import message_class

DEFAULT_ADDRESS = "127.0.0.1:8765"
NODE_NAME = "foxglove_view"
RECONCILE_PERIOD_S = 0.2        # wall s: the subscriptions follow the clients' at this period
SUMMARY_PERIOD_S = 0.5          # sim s between /foxglove/summary messages
GRF_SCALE_M_PER_N = 0.002       # arrow length per newton (body weight ~ 0.25 m per foot of four)
GRF_PERIOD_S = 0.04             # sim s between GRF arrow updates (25 Hz; each lives 0.2 s)
PACKAGE_PREFIX = "package://"


class FoxgloveError(RuntimeError):
    """The Foxglove server cannot start (the address, and why)."""


def parse_address(text: str | None) -> tuple[str, int]:
    """``"HOST:PORT"`` (or ``"PORT"``, or None for the default) -> (host, port); ValueError naming the value."""
    value = DEFAULT_ADDRESS if text in (None, "") else str(text)
    host, sep, port = value.rpartition(":")
    if not sep:
        host, port = DEFAULT_ADDRESS.split(":")[0], value
    try:
        number = int(port)
    except ValueError:
        raise ValueError(f"--foxglove address {value!r}: the port must be an integer (HOST:PORT)") from None
    if not 0 <= number <= 65535 or not host:
        raise ValueError(f"--foxglove address {value!r}: needs a host and a port in 0..65535")
    return host, number


def ros2msg_schema(msgtype: str) -> bytes:
    """The ``ros2msg`` schema text of a type (its definition and its dependencies'), as MCAP
    and foxglove_bridge carry it."""
    text, _ = bag.typestore().generate_msgdef(msgtype, ros_version=2)
    return text.encode()


def serve_asset(uri: str) -> bytes | None:
    """The bytes of a ``package://example-robot-data/...`` file of the installed
    example-robot-data (the URDF's meshes), None for anything else or outside it."""
    if not uri.startswith(PACKAGE_PREFIX):
        return None
    package, _, rest = uri[len(PACKAGE_PREFIX):].partition("/")
    root = robot.go1_description_dir().parents[1]        # .../share/example-robot-data (robots/go1_description)
    path = (root / rest).resolve()
    if package != root.name or not path.is_relative_to(root.resolve()) or not path.is_file():
        return None
    return path.read_bytes()


def _arrow_rotation(direction: np.ndarray) -> tuple[float, float, float, float]:
    """The quaternion (x, y, z, w) that turns +x onto ``direction`` (a unit vector)."""
    x = np.array([1.0, 0.0, 0.0])
    axis = np.cross(x, direction)
    s, c = np.linalg.norm(axis), float(x @ direction)
    if s < 1e-9:
        return (0.0, 0.0, 0.0, 1.0) if c > 0 else (0.0, 0.0, 1.0, 0.0)
    half = math.atan2(s, c) / 2
    axis = axis / s * math.sin(half)
    return float(axis[0]), float(axis[1]), float(axis[2]), math.cos(half)


class _Listener:
    """The SDK's server listener: records new subscriptions (called on the SDK's threads)."""

    def __init__(self):
        self.subscribed: queue.SimpleQueue = queue.SimpleQueue()

    def on_subscribe(self, client, channel) -> None:
        self.subscribed.put(channel.topic)

    def on_unsubscribe(self, client, channel) -> None:    # has_sinks() tells the reconciling timer
        pass

    def on_client_advertise(self, client, channel) -> None:
        pass

    def on_client_unadvertise(self, client, client_channel_id) -> None:
        pass

    def on_message_data(self, client, client_channel_id, data) -> None:
        pass


class FoxgloveView(StackNode):
    """The run's topics on a Foxglove WebSocket server at ``host:port`` (module docstring).

    ``summary``: a callable returning the numbers for ``/foxglove/summary`` (a dict of
    JSON values), or None. ``lidar``: the run's lidar spec (common.lidar), whose mount
    ``base -> lidar`` goes on /tf_static (None: no lidar). Raises :class:`FoxgloveError` when
    the server cannot start (the address in use), before the node exists."""

    def __init__(self, host: str = "127.0.0.1", port: int = 8765, *, summary=None, tf_rate: float = tf.DEFAULT_RATE,
                 lidar: LidarSpec | None = None, **kwargs):
        import foxglove

        self._fg = foxglove
        self._fctx = foxglove.Context()
        self._listener = _Listener()
        try:
            self.server = foxglove.start_server(name="legged_density_planner", host=host, port=port,
                                                context=self._fctx, server_listener=self._listener,
                                                capabilities=[foxglove.Capability.Time],
                                                supported_encodings=["cdr", "json"], asset_handler=serve_asset)
        except Exception as exc:     # the SDK raises its own RuntimeError subclasses (the bind's OS error)
            raise FoxgloveError(f"cannot serve Foxglove on {host}:{port}: {exc}") from exc
        kwargs.setdefault("node_name", NODE_NAME)
        try:
            super().__init__(**params.sim_time_by_default(kwargs))
        except BaseException:
            self.server.stop()
            raise
        self.host, self.port = host, self.server.port
        self.summary = summary
        self.source = tf.TransformSource(tf_rate, lidar=lidar)
        self.forwarded = 0
        self._latched: dict[str, bytes] = {}           # channel topic -> newest latched message
        self.forwarding: dict[str, object] = {}      # stack topic -> its rclpy subscription (while wanted)
        self._channels: dict[str, object] = {}
        self._needs: dict[str, tuple[str, ...]] = {}    # channel -> the stack topics it is made from
        self._last_odom = None
        self._last_joints: np.ndarray | None = None
        self._next_summary = 0.0
        self._next_grf = 0.0
        self._executor = None
        for t in bag.STACK_TOPICS + tf.DERIVED_TOPICS:
            name = self.resolve_topic_name(t.topic)
            self._channels[name] = foxglove.Channel(
                name, schema=foxglove.Schema(name=t.msgtype, encoding="ros2msg", data=ros2msg_schema(t.msgtype)),
                message_encoding="cdr", context=self._fctx)
            self._needs[name] = (t.topic,) if t not in tf.DERIVED_TOPICS else ()
        self._needs[self.resolve_topic_name(tf.TF)] = tf.SOURCE_TOPICS
        self._latched[self.resolve_topic_name(tf.TF_STATIC)] = self.source.static_message()
        self._latched[self.resolve_topic_name(tf.ROBOT_DESCRIPTION)] = self.source.description()
        grf = self.resolve_topic_name(GRF_TOPIC)
        self._channels[grf] = foxglove.channels.SceneUpdateChannel(grf, context=self._fctx)
        self._needs[grf] = (topics.FOOT_CONTACTS, topics.ODOM, topics.JOINT_STATES)
        summary_topic = self.resolve_topic_name(SUMMARY_TOPIC)
        self._channels[summary_topic] = foxglove.Channel(summary_topic, context=self._fctx)
        self._needs[summary_topic] = (topics.CLOCK,)
        self._stack = {t.topic: t for t in bag.STACK_TOPICS}
        self._timer = self.create_timer(RECONCILE_PERIOD_S, self._reconcile,
                                        clock=rclpy.clock.Clock(clock_type=rclpy.clock.ClockType.STEADY_TIME))
        self.get_logger().info(f"Foxglove: ws://{host}:{self.port} ({len(self._channels)} channels)")

    # ---- which ROS topics are subscribed ------------------------------------------------
    def _wanted(self) -> set[str]:
        wanted = set()
        for name, channel in self._channels.items():
            if channel.has_sinks():
                wanted.update(self._needs[name])
        return wanted

    def _reconcile(self) -> None:
        resend = set()
        while True:
            try:
                resend.add(self._listener.subscribed.get_nowait())
            except queue.Empty:
                break
        wanted = self._wanted()
        for topic in set(self.forwarding) - wanted:
            self.destroy_subscription(self.forwarding.pop(topic))
        for topic in wanted - set(self.forwarding):
            spec = self._stack[topic]
            self.forwarding[topic] = self.create_subscription(
                message_class(spec.msgtype), topic, self._callback(topic), LATCHED if spec.latched else RELIABLE,
                raw=True)
        for name in resend & set(self._latched):
            self._channels[name].log(self._latched[name], log_time=self._now_ns())
        if self.forwarding:
            self.server.broadcast_time(self._now_ns())

    def _now_ns(self) -> int:
        return self.get_clock().now().nanoseconds

    # ---- forwarding ---------------------------------------------------------------------
    def _callback(self, topic: str):
        name = self.resolve_topic_name(topic)
        channel = self._channels[name]
        latched = self._stack[topic].latched
        derived_tf = topic in tf.SOURCE_TOPICS
        tf_channel = self._channels[self.resolve_topic_name(tf.TF)]
        grf_channel = self._channels[self.resolve_topic_name(GRF_TOPIC)]
        summary_channel = self._channels[self.resolve_topic_name(SUMMARY_TOPIC)]

        def callback(raw: bytes) -> None:
            stamp = ros_codec.cdr_stamp_ns(raw)
            stamp = self._now_ns() if stamp is None else stamp
            raw = bytes(raw)
            if channel.has_sinks():
                channel.log(raw, log_time=stamp)
                self.forwarded += 1
            if latched:
                self._latched[name] = raw
            if derived_tf:
                if grf_channel.has_sinks():      # the arrows need the newest base pose and joints
                    self._keep_state(topic, raw)
                if tf_channel.has_sinks():
                    out = self.source.on_message(topic, raw)
                    if out is not None:
                        tf_channel.log(out[1], log_time=out[0])
            if topic == topics.FOOT_CONTACTS and grf_channel.has_sinks():
                self._log_grf(raw, grf_channel)
            if topic == topics.CLOCK and summary_channel.has_sinks():
                self._log_summary(stamp, summary_channel)

        return callback

    def _keep_state(self, topic: str, raw: bytes) -> None:
        try:
            if topic == topics.ODOM:
                self._last_odom = cdr.decode_odometry(raw)
            elif topic == topics.JOINT_STATES:
                js = cdr.decode_joint_state(raw)
                self._last_joints = js.position[robot.permutation(list(js.name), robot.JOINT_NAMES)]
        except (ValueError, KeyError, IndexError):
            pass                      # the arrows wait for a state that decodes

    def _log_grf(self, raw: bytes, channel) -> None:
        fg = self._fg.messages
        if self._last_odom is None or self._last_joints is None:
            return
        try:
            fc = cdr.decode_joint_state(raw)
            if fc.stamp < self._next_grf:
                return
            values = fc.position[robot.permutation(list(fc.name), layout.FOOT_CHANNELS)].reshape(4, 4)
        except (ValueError, KeyError, IndexError):
            return
        self._next_grf = fc.stamp + GRF_PERIOD_S - 1e-9
        odom = self._last_odom
        base = tf_tree.as_se3(tf_tree.Transform("odom", "base", odom.position, odom.orientation))
        feet = self.source.links.feet_in_base(self._last_joints) @ base.rotation.T + base.translation
        arrows = []
        for p, (contact, *force) in zip(feet, values):
            f = np.asarray(force, float)
            norm = float(np.linalg.norm(f))
            if contact < 0.5 or norm < 1.0 or not math.isfinite(norm):
                continue
            qx, qy, qz, qw = _arrow_rotation(f / norm)
            arrows.append(fg.ArrowPrimitive(
                pose=fg.Pose(position=fg.Vector3(x=float(p[0]), y=float(p[1]), z=float(p[2])),
                             orientation=fg.Quaternion(x=qx, y=qy, z=qz, w=qw)),
                shaft_length=norm * GRF_SCALE_M_PER_N, shaft_diameter=0.01, head_length=0.03, head_diameter=0.025,
                color=fg.Color(r=0.9, g=0.3, b=0.1, a=1.0)))
        stamp = round(fc.stamp * 1e9)
        sec, nsec = divmod(stamp, 1_000_000_000)
        channel.log(fg.SceneUpdate(entities=[fg.SceneEntity(
            timestamp=fg.Timestamp(sec=sec, nsec=nsec), frame_id=ros_codec.ODOM_FRAME, id="grf",
            lifetime=fg.Duration(sec=0, nsec=200_000_000), arrows=arrows)]), log_time=stamp)

    def _log_summary(self, stamp: int, channel) -> None:
        t = stamp * 1e-9
        if self.summary is None or t < self._next_summary:
            return
        self._next_summary = t + SUMMARY_PERIOD_S
        values = {k: (v if not isinstance(v, float) or math.isfinite(v) else None) for k, v in self.summary().items()}
        channel.log(values, log_time=stamp)

    def spin_pending(self) -> int:
        """Run this node's ready callbacks in an executor of its own, from the caller's thread,
        without waiting (the bringup calls it after each slice of the run). Its subscriptions
        stay out of the waits of the run's executor, which the lockstep loop enters many times a
        tick; a thread of its own would contend for the GIL (README "Watching a run" has both
        measured)."""
        if self._executor is None:
            from rclpy.executors import SingleThreadedExecutor

            self._executor = SingleThreadedExecutor(context=self.context)
            self._executor.add_node(self)
        return spin_until_idle(self._executor)

    def destroy_node(self):
        if self._executor is not None:
            self._executor.remove_node(self)
            self._executor.shutdown()
            self._executor = None
        try:
            self.server.stop()
        finally:
            return super().destroy_node()
