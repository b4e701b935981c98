"""ros.cdr against rclpy: the same messages, both ways, and bad bytes refused."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
from geometry_msgs.msg import Twist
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


@pytest.mark.parametrize("frame", ["", "o", "odo", "odom", "odom_12", "map_frame"])
def test_every_alignment_of_the_records_matches_rclpy(frame):
    """The frame id's length moves where the record arrays start (ros.cdr writes the first
    elements one by one until they are aligned): each case against rclpy, both ways."""
    rng = np.random.default_rng(len(frame))
    for n in (1, 2, 3, 40):
        xyz, quat = rng.normal(0, 5, (n, 3)), rng.normal(0, 1, (n, 4))
        stamps = 3.0 + 0.05 * np.arange(n)
        raw = cdr.encode_path(3.0, stamps, xyz, frame_id=frame, orientations=quat)
        msg = deserialize_message(raw, Path)
        assert [p.header.frame_id for p in msg.poses] == [frame] * n
        assert [(p.pose.position.x, p.pose.orientation.w) for p in msg.poses] == list(zip(xyz[:, 0], quat[:, 3]))
        assert [(p.header.stamp.sec, p.header.stamp.nanosec) for p in msg.poses] == [
            cdr.to_sec_nanosec(t) for t in stamps]
        data = cdr.decode_path(serialize_message(msg))
        np.testing.assert_array_equal(data.positions, xyz)
        np.testing.assert_array_equal(data.orientations, quat)
        np.testing.assert_array_equal(data.stamps, [cdr.to_sec_nanosec(t)[0] + cdr.to_sec_nanosec(t)[1] * 1e-9
                                                    for t in stamps])
        ref = _reference(n=n)
        old = codec.base_reference_msg(ref)
        old.header.frame_id = frame
        assert deserialize_message(cdr.encode_base_reference(ref, frame_id=frame), MultiDOFJointTrajectory) == old
        if frame in ("", "odom"):
            decoded, expected = cdr.decode_base_reference(serialize_message(old)), layout.base_reference(old)
            for field in ("times", "pos", "yaw", "vel", "yaw_rate"):
                np.testing.assert_array_equal(getattr(decoded, field), getattr(expected, field))


def test_irregular_elements_are_read_one_by_one():
    """Poses with frame ids of different lengths and points with accelerations do not fit one
    record layout: they are read element by element, with the same result as rclpy's."""
    msg = deserialize_message(cdr.encode_path(1.0, [1.0, 1.1, 1.2, 1.3], np.arange(12.0).reshape(4, 3)), Path)
    msg.poses[2].header.frame_id = "a_much_longer_frame"
    data = cdr.decode_path(serialize_message(msg))
    np.testing.assert_array_equal(data.positions, np.arange(12.0).reshape(4, 3))
    old = codec.base_reference_msg(_reference(n=5))
    old.points[3].accelerations = [Twist()]
    decoded, expected = cdr.decode_base_reference(serialize_message(old)), layout.base_reference(old)
    for field in ("times", "pos", "yaw", "vel", "yaw_rate"):
        np.testing.assert_array_equal(getattr(decoded, field), getattr(expected, field))
    old.points[4].velocities[0].angular.x = float("nan")
    with pytest.raises(ValueError, match="point 4 velocities"):
        cdr.decode_base_reference(serialize_message(old))


def test_the_predicted_path_is_the_mpc_prediction_as_rclpy_reads_it():
    out = SimpleNamespace(t0=3.21, dt=0.03, states=np.random.default_rng(1).normal(size=(11, 12)))
    msg = deserialize_message(codec.predicted_path(out), Path)
    assert msg.header.frame_id == "odom" and codec.from_time(msg.header.stamp) == pytest.approx(3.21)
    assert len(msg.poses) == 11
    for k, pose in enumerate(msg.poses):
        assert pose.header.stamp == codec.to_time(out.t0 + k * out.dt)
        p, o = pose.pose.position, pose.pose.orientation
        assert (p.x, p.y, p.z) == tuple(out.states[k, :3])
        assert (o.x, o.y, o.z, o.w) == (0.0, 0.0, math.sin(out.states[k, 5] / 2), math.cos(out.states[k, 5] / 2))


def test_a_huge_quaternion_is_refused_without_a_numpy_warning():
    msg = codec.base_reference_msg(_reference(n=30))
    msg.points[17].transforms[0].rotation.z = 1e300
    with pytest.raises(ValueError, match="point 17 rotation must be a unit yaw-only quaternion"):
        cdr.decode_base_reference(serialize_message(msg))


def test_irregular_elements_try_the_record_layout_once(monkeypatch):
    """Frame ids of two lengths in turn (or accelerations on every point) defeat the record
    layout: the decoders try it once and then read element by element, rather than trying
    again at every aligned element (quadratic in the length of a hostile message)."""
    calls = {"poses": 0, "points": 0}
    uniform_poses, uniform_points = cdr._uniform_poses, cdr._uniform_points

    def counting_poses(*args):
        calls["poses"] += 1
        return uniform_poses(*args)

    def counting_points(*args):
        calls["points"] += 1
        return uniform_points(*args)

    monkeypatch.setattr(cdr, "_uniform_poses", counting_poses)
    monkeypatch.setattr(cdr, "_uniform_points", counting_points)
    n = 2000
    w = cdr._Writer()
    w.time(1.0)
    w.string("odom")
    w.pack(cdr._U32, n)
    for i in range(n):
        w.time(1.0 + i)
        w.string("odom" if i % 2 else "odom_long_frame")
        w.pack(cdr._7D, float(i), 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, align=8)
    data = cdr.decode_path(bytes(w.buf))
    np.testing.assert_array_equal(data.positions[:, 0], np.arange(n))
    msg = codec.base_reference_msg(_reference(n=300))
    for point in msg.points:
        point.accelerations = [Twist()]
    decoded = cdr.decode_base_reference(serialize_message(msg))
    np.testing.assert_array_equal(decoded.pos, layout.base_reference(msg).pos)
    assert calls["poses"] == 1 and calls["points"] <= 1


@pytest.mark.parametrize("frame", ["", "o", "odom", "odom_frame"])
def test_odometry_and_joint_state_bytes_are_read_as_rclpy_reads_them(frame):
    """The report's readers of /odom and /foot_contacts bytes (every alignment of the strings
    before the doubles; empty velocity and effort, as /foot_contacts sends them)."""
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import JointState

    rng = np.random.default_rng(len(frame))
    pos, quat, lin, ang = rng.normal(size=3), rng.normal(size=4), rng.normal(size=3), rng.normal(size=3)
    msg = codec.odometry(12.3456789, pos, quat, lin, ang)
    msg.header.frame_id, msg.child_frame_id = frame, frame + "x"
    msg.pose.covariance = rng.normal(size=36).tolist()
    data = cdr.decode_odometry(serialize_message(msg))
    back = deserialize_message(serialize_message(msg), Odometry)
    assert data.stamp == codec.from_time(back.header.stamp)
    for got, want in zip((data.position, data.orientation, data.linear, data.angular), layout.odometry_arrays(back)):
        np.testing.assert_array_equal(got, want)
    names = [frame + str(i) for i in range(5)]
    for velocity, effort in (([], []), (rng.normal(size=5).tolist(), []), (rng.normal(size=5).tolist(),) * 2):
        js = JointState(name=names, position=rng.normal(size=5).tolist(), velocity=velocity, effort=effort)
        js.header.stamp = codec.to_time(3.5)
        js.header.frame_id = frame
        got = cdr.decode_joint_state(serialize_message(js))
        assert got.name == tuple(names) and got.stamp == 3.5
        for field in ("position", "velocity", "effort"):
            np.testing.assert_array_equal(getattr(got, field), np.asarray(getattr(js, field), float))
    with pytest.raises(ValueError, match="nav_msgs/Odometry: truncated"):
        cdr.decode_odometry(serialize_message(msg)[:200])
    with pytest.raises(ValueError, match="sensor_msgs/JointState: "):
        cdr.decode_joint_state(serialize_message(js)[:-20])
