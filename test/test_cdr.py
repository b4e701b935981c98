"""ros.cdr against rclpy: the same messages, both ways, and bad bytes refused."""

from __future__ import annotations

import numpy as np
import pytest
from nav_msgs.msg import Path
from rclpy.serialization import deserialize_message, serialize_message
from trajectory_msgs.msg import MultiDOFJointTrajectory

from legged_density_planner.common.interfaces import BaseReference
from legged_density_planner.ros import cdr, codec, layout


def _reference(n=67, t0=12.3456789):
    rng = np.random.default_rng(3)
    times = t0 + 0.03 * np.arange(n)
    yaw = np.cumsum(rng.normal(0, 0.3, n))             # unwrapped, crossing +-pi
    return BaseReference(times=times, pos=rng.normal(0, 2, (n, 3)), yaw=yaw, vel=rng.normal(0, 1, (n, 3)),
                         yaw_rate=rng.normal(0, 1, n))


def test_base_reference_bytes_are_what_rclpy_builds_and_reads():
    ref = _reference()
    raw = cdr.encode_base_reference(ref)
    msg = deserialize_message(raw, MultiDOFJointTrajectory)
    old = codec.base_reference_msg(ref)
    assert msg == old                                   # field by field
    for decoded in (cdr.decode_base_reference(raw), cdr.decode_base_reference(serialize_message(old))):
        expected = layout.base_reference(old)
        for field in ("times", "pos", "yaw", "vel", "yaw_rate"):
            np.testing.assert_array_equal(getattr(decoded, field), getattr(expected, field))


def test_path_bytes_are_what_rclpy_builds_and_reads():
    rng = np.random.default_rng(4)
    xy = rng.normal(0, 5, (301, 2))
    stamps = 7.25 + 0.05 * np.arange(301)
    raw = cdr.encode_path(7.25, stamps, xy)
    msg = deserialize_message(raw, Path)
    assert msg.header.frame_id == "odom" and len(msg.poses) == 301
    assert codec.from_time(msg.header.stamp) == pytest.approx(7.25)
    for i in (0, 1, 150, 300):
        pose = msg.poses[i]
        assert (pose.pose.position.x, pose.pose.position.y, pose.pose.position.z) == (xy[i, 0], xy[i, 1], 0.0)
        assert pose.pose.orientation.w == 1.0 and pose.header.frame_id == "odom"
        assert (pose.header.stamp.sec, pose.header.stamp.nanosec) == cdr.to_sec_nanosec(stamps[i])
    data = cdr.decode_path(serialize_message(msg))
    np.testing.assert_array_equal(data.positions[:, :2], xy)
    assert data.frame_id == "odom" and len(data.stamps) == 301
    assert cdr.decode_path(cdr.encode_path(0.0, [], np.zeros((0, 2)))).positions.shape == (0, 3)


def test_bad_bytes_are_refused_naming_the_message():
    raw = cdr.encode_base_reference(_reference())
    with pytest.raises(ValueError, match="body reference: truncated"):
        cdr.decode_base_reference(raw[:200])
    with pytest.raises(ValueError, match="not little-endian"):
        cdr.decode_path(b"\x00\x00\x00\x00" + raw[4:])
    bad = _reference()
    object.__setattr__(bad, "yaw", np.full(len(bad.times), np.nan))
    with pytest.raises(ValueError, match="rotation must be a unit yaw-only quaternion, got .*nan"):
        cdr.decode_base_reference(cdr.encode_base_reference(bad))
    msg = codec.base_reference_msg(_reference(n=3))
    msg.joint_names = ["torso"]
    with pytest.raises(ValueError, match="joint_names"):
        cdr.decode_base_reference(serialize_message(msg))
