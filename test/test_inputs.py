"""The input checks every node shares (ros.inputs): numbers, sequence lengths, stamps, frames,
and the refusal counts a node reports."""

import math

import numpy as np
import pytest
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from legged_density_planner.ros import codec, inputs


def test_every_number_of_a_message_is_checked_where_it_is():
    msg = codec.odometry(1.0, [0, 0, 0.3], [0, 0, 0, 1], [0, 0, 0], [0, 0, 0])
    inputs.check_numbers(msg)
    msg.pose.pose.position.y = math.nan
    with pytest.raises(ValueError, match=r"^pose\.pose\.position\.y must be finite .* got nan"):
        inputs.check_numbers(msg)
    msg = codec.odometry(1.0, [0, 0, 0.3], [0, 0, 0, 1], [0, 0, 0], [0, 0, 0])
    msg.twist.covariance[7] = 1e300
    with pytest.raises(ValueError, match=r"^twist\.covariance\[7\] must be finite"):
        inputs.check_numbers(msg)
    traj = JointTrajectory(points=[JointTrajectoryPoint(positions=[0.0, 1.0]) for _ in range(3)])
    traj.points[2].positions[1] = -math.inf
    with pytest.raises(ValueError, match=r"^points\[2\]\.positions\[1\] must be finite"):
        inputs.check_numbers(traj)
    inputs.check_numbers(codec.odometry(1.0, [1e6, 0, 0], [0, 0, 0, 1], [0, 0, 0], [0, 0, 0]))   # within 1e100
    with pytest.raises(ValueError, match=r"\|x\| <= 10"):
        inputs.check_numbers(codec.odometry(1.0, [11.0, 0, 0], [0, 0, 0, 1], [0, 0, 0], [0, 0, 0]), limit=10.0)


def test_sequences_are_bounded_in_length():
    traj = JointTrajectory(points=[JointTrajectoryPoint() for _ in range(4)])
    inputs.check_numbers(traj, max_sequence=4)
    with pytest.raises(ValueError, match="points has 4 elements, more than 3"):
        inputs.check_numbers(traj, max_sequence=3)
    state = codec.joint_state(0.0, np.zeros(12), np.zeros(12), np.zeros(12))
    with pytest.raises(ValueError, match="name has 12 elements, more than 11"):
        inputs.check_numbers(state, max_sequence=11)


def test_stamps_and_frames():
    inputs.check_stamp("s", 9.0, 10.0, 1.0, 0.5)
    inputs.check_stamp("s", 10.5, 10.0, 1.0, 0.5)
    with pytest.raises(ValueError, match=r"s 8.900000 s is 1.100 s old"):
        inputs.check_stamp("s", 8.9, 10.0, 1.0, 0.5)
    with pytest.raises(ValueError, match=r"is 0.600 s ahead of now"):
        inputs.check_stamp("s", 10.6, 10.0, 1.0, 0.5)
    inputs.check_frame("header.frame_id", "odom", ("odom",))
    with pytest.raises(ValueError, match=r"header.frame_id 'map' must be one of \['odom'\]"):
        inputs.check_frame("header.frame_id", "map", ("odom",))


class _Node:
    def __init__(self):
        self.logged = []

    def get_logger(self):
        return self

    def error(self, text, **_):
        self.logged.append(text)

    def resolve_topic_name(self, topic):
        return "/robot1/" + topic


def test_refusals_are_counted_per_topic_and_reported_at_a_bounded_rate():
    node, published = _Node(), []
    refusals = inputs.InputRefusals(node, lambda: published.append(1), status_interval=3600.0)
    refusals.refuse("odom", "bad")
    refusals.refuse("odom", "worse")
    refusals.refuse("imu/data", "nan")
    assert refusals.count("odom") == 2 and refusals.total == 3
    assert refusals.last == "/robot1/imu/data: nan" and len(published) == 1     # one status per interval
    assert refusals.status_values() == {"refused_inputs": 3, "last_refused": "/robot1/imu/data: nan",
                                        "refused_imu_data": 1, "refused_odom": 2}
    assert "input refused, last good state kept: /robot1/odom: bad" in node.logged[0]
