"""The run's robot model and transforms on DDS, for RViz: robot_state_publisher's job.

:class:`RobotStatePublisher` publishes ``/robot_description`` (std_msgs/String, latched)
and, where tf2_msgs is importable (a full ROS 2 install), ``/tf`` from ``/odom``,
``/ground_truth/odom`` and ``/joint_states`` and ``/tf_static`` (latched): the bytes of
:mod:`legged_density_planner.stack.transforms`, the same the bag holds. With the PyPI ROS 2
(no tf2_msgs) it says so once and subscribes to nothing; the bag and ``--foxglove`` still
have the transforms.
"""

from __future__ import annotations

from std_msgs.msg import String

from legged_density_planner.common.lidar import LidarSpec
from legged_density_planner.ros.node import StackNode
from legged_density_planner.ros.qos import LATCHED, RELIABLE
from legged_density_planner.stack import transforms as tf
from legged_density_planner.stack.recorder import importable, message_class

NODE_NAME = "robot_state_publisher"
NO_TF2_MESSAGE = ("tf2_msgs is not importable here (the PyPI ROS 2 has no tf2_msgs): /tf and /tf_static are "
                  "in the bag and on --foxglove, not on DDS; /robot_description is")


class RobotStatePublisher(StackNode):
    """See the module docstring. ``published`` counts the /tf messages sent."""

    def __init__(self, *, tf_rate: float = tf.DEFAULT_RATE, lidar: LidarSpec | None = None, **kwargs):
        """``lidar``: the run's lidar spec, whose mount ``base -> lidar`` goes on /tf_static (None: no lidar)."""
        kwargs.setdefault("node_name", NODE_NAME)
        super().__init__(**kwargs)
        self.published = 0
        self.description_pub = self.create_publisher(String, tf.ROBOT_DESCRIPTION, LATCHED)
        self.description_pub.publish(tf.TransformSource.description())
        self.tf_on_dds = importable(tf.TF_TYPE)
        if not self.tf_on_dds:       # nothing more to build: every run makes this node
            self.get_logger().warning(NO_TF2_MESSAGE)
            return
        self.source = tf.TransformSource(tf_rate, lidar=lidar)
        TFMessage = message_class(tf.TF_TYPE)
        self.tf_pub = self.create_publisher(TFMessage, tf.TF, RELIABLE)
        self.static_pub = self.create_publisher(TFMessage, tf.TF_STATIC, LATCHED)
        self.static_pub.publish(self.source.static_message())
        for t in tf.SOURCE_TOPICS:
            spec = next(s for s in tf.bag.STACK_TOPICS if s.topic == t)
            self.create_subscription(message_class(spec.msgtype), t, self._callback(t), RELIABLE, raw=True)

    def _callback(self, topic: str):
        def callback(raw: bytes) -> None:
            out = self.source.on_message(topic, raw)
            if out is not None:
                self.tf_pub.publish(out[1])
                self.published += 1

        return callback
