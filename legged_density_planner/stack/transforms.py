"""``/tf``, ``/tf_static`` and ``/robot_description`` of a run, as CDR bytes (no rclpy).

rclpy here cannot import tf2_msgs, but rosbags' Jazzy typestore has ``tf2_msgs/msg/TFMessage``:
the transforms are serialized with it, so that the bag recorder writes them beside the
topics it hears, the Foxglove server sends them, and a full ROS 2 install can publish the
same bytes on DDS (:mod:`legged_density_planner.stack.live_tf`).

:class:`TransformSource` turns the state messages into transforms as robot_state_publisher
and a state estimator's tf broadcaster do:

* ``/odom`` -> ``odom -> base`` (the estimate the controllers walk on; the links hang off it);
* ``/ground_truth/odom`` -> ``odom -> base_ground_truth`` (beside it, so the estimate's
  error is visible in a viewer);
* ``/joint_states`` -> the 12 revolute joints' ``parent link -> child link``
  (:class:`legged_density_planner.common.tf_tree.RobotTransforms`, Pinocchio);
* the fixed joints once, on ``/tf_static``, and with a lidar (``lidar``, a
  :class:`~legged_density_planner.common.lidar.LidarSpec`) its mount ``base -> lidar`` too.

Each at most ``rate`` times per sim second (the first message of each period; 0: every
message), stamped with the message's own stamp.
"""

from __future__ import annotations

import functools
import math

import numpy as np

from legged_density_planner.common import robot, tf_tree
from legged_density_planner.common.lidar import LidarSpec
from legged_density_planner.ros import cdr, topics
from legged_density_planner.ros.topics import BASE_FRAME, ODOM_FRAME
from legged_density_planner.stack import bag

TF = "tf"
TF_STATIC = "tf_static"
ROBOT_DESCRIPTION = "robot_description"
TF_TYPE = "tf2_msgs/msg/TFMessage"
STRING_TYPE = "std_msgs/msg/String"
GROUND_TRUTH_FRAME = "base_ground_truth"
DEFAULT_RATE = 100.0     # Hz of sim time per source topic (the state topics' own rate when composed)

# what a run adds to its bag beside the topics it hears: (topic, type, latched)
DERIVED_TOPICS = (bag.StackTopic(TF, TF_TYPE), bag.StackTopic(TF_STATIC, TF_TYPE, True),
                  bag.StackTopic(ROBOT_DESCRIPTION, STRING_TYPE, True))
SOURCE_TOPICS = (topics.ODOM, topics.GROUND_TRUTH_ODOM, topics.JOINT_STATES)


def _stamp(ns: int):
    store = bag.typestore()
    sec, nanosec = divmod(int(ns), 1_000_000_000)
    return store.types["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec)


def tf_message(stamp_ns: int, transforms) -> bytes:
    """A ``tf2_msgs/msg/TFMessage`` of ``transforms`` (``tf_tree.Transform``), all stamped ``stamp_ns``."""
    store = bag.typestore()
    t = store.types
    stamp = _stamp(stamp_ns)
    rows = []
    for tr in transforms:
        x, y, z = (float(v) for v in tr.translation)
        qx, qy, qz, qw = (float(v) for v in tr.rotation)
        rows.append(t["geometry_msgs/msg/TransformStamped"](
            header=t["std_msgs/msg/Header"](stamp=stamp, frame_id=tr.parent), child_frame_id=tr.child,
            transform=t["geometry_msgs/msg/Transform"](
                translation=t["geometry_msgs/msg/Vector3"](x=x, y=y, z=z),
                rotation=t["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw))))
    return bytes(store.serialize_cdr(t[TF_TYPE](transforms=rows), TF_TYPE))


def string_message(text: str) -> bytes:
    store = bag.typestore()
    return bytes(store.serialize_cdr(store.types[STRING_TYPE](data=text), STRING_TYPE))


@functools.lru_cache(maxsize=1)
def _description() -> bytes:
    return string_message(tf_tree.urdf_text())      # the URDF through rosbags' serializer, once


def decode_tf(raw: bytes) -> list[tuple[int, tf_tree.Transform]]:
    """(stamp ns, Transform) of each transform in a TFMessage's CDR bytes."""
    msg = bag.typestore().deserialize_cdr(raw, TF_TYPE)
    out = []
    for ts in msg.transforms:
        tr, rot = ts.transform.translation, ts.transform.rotation
        out.append((ts.header.stamp.sec * 1_000_000_000 + ts.header.stamp.nanosec,
                    tf_tree.Transform(ts.header.frame_id, ts.child_frame_id, np.array([tr.x, tr.y, tr.z]),
                                      np.array([rot.x, rot.y, rot.z, rot.w]))))
    return out


def _ns(seconds: float) -> int:
    sec, nanosec = cdr.to_sec_nanosec(seconds)
    return sec * 1_000_000_000 + nanosec


class TransformSource:
    """State messages (CDR bytes) in, TFMessages (CDR bytes) out; see the module docstring.

    ``on_message(topic, raw)`` takes a message of one of :data:`SOURCE_TOPICS` (the stack's
    relative names) and returns ``(stamp ns, TFMessage bytes)`` or None (between periods, or
    a message that does not decode, counted in ``refused``). ``static_message()`` is the
    fixed joints' TFMessage (and ``base -> lidar`` with a ``lidar`` spec), ``description()``
    the URDF as a std_msgs/String."""

    def __init__(self, rate: float = DEFAULT_RATE, lidar: LidarSpec | None = None):
        if not (math.isfinite(rate) and rate >= 0.0):
            raise ValueError(f"tf rate must be a finite number >= 0 Hz, got {rate!r}")
        self.rate = float(rate)
        self.lidar = lidar
        self.links = tf_tree.RobotTransforms()
        self._joints_encoder = cdr.TfEncoder(self.links.pairs)
        self._base_encoders = {topics.ODOM: cdr.TfEncoder([(ODOM_FRAME, BASE_FRAME)]),
                               topics.GROUND_TRUTH_ODOM: cdr.TfEncoder([(ODOM_FRAME, GROUND_TRUTH_FRAME)])}
        self.refused = 0
        self._next: dict[str, float] = {}
        self._perm: tuple | None = None

    def static_message(self) -> bytes:
        static = self.links.static()
        if self.lidar is not None:
            static = (*static, tf_tree.lidar_transform(self.lidar))
        return tf_message(0, static)

    @staticmethod
    def description() -> bytes:
        return _description()

    def _due(self, topic: str, stamp: float) -> bool:
        if self.rate == 0.0:
            return True
        nxt = self._next.get(topic)
        if nxt is not None and stamp < nxt - 1e-9:
            return False
        self._next[topic] = (math.floor(stamp * self.rate + 1e-6) + 1) / self.rate
        return True

    def on_message(self, topic: str, raw) -> tuple[int, bytes] | None:
        try:
            if topic == topics.JOINT_STATES:
                js = cdr.decode_joint_state(raw)
                if not self._due(topic, js.stamp):
                    return None
                if self._perm is None or self._perm[0] != js.name:
                    self._perm = (js.name, robot.permutation(list(js.name), robot.JOINT_NAMES))
                translations, rotations = self.links.joint_arrays(js.position[self._perm[1]])
                stamp = _ns(js.stamp)
                return stamp, self._joints_encoder.encode(stamp, translations, rotations)
            if topic in self._base_encoders:
                odom = cdr.decode_odometry(raw)
                if not self._due(topic, odom.stamp):
                    return None
                quat = odom.orientation / np.linalg.norm(odom.orientation)
                if not (np.all(np.isfinite(odom.position)) and np.all(np.isfinite(quat))):
                    raise ValueError(f"{topic}: a non-finite pose")
                stamp = _ns(odom.stamp)
                return stamp, self._base_encoders[topic].encode(stamp, odom.position, quat)
        except (ValueError, KeyError, IndexError):
            self.refused += 1
            return None
        raise ValueError(f"no transforms come from {topic!r} (only {SOURCE_TOPICS})")
