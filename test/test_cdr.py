"""ros.cdr against rclpy: the same messages, both ways, and bad bytes refused."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
from geometry_msgs.msg import Twist
from nav_msgs.msg import Path
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.typesys import Stores, get_typestore
from trajectory_msgs.msg import MultiDOFJointTrajectory

from legged_density_planner.common.interfaces import BaseReference
from legged_density_planner.ros import cdr, codec, layout

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)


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


def _unit(v):
    return v / np.linalg.norm(v)


def _same(raw: bytes, msg) -> bool:
    """``raw`` is the CDR of ``msg``: rclpy reads it as ``msg``, and rosbags, which checks the
    length exactly, writes what it reads back to the same bytes. (rclpy's own serialization
    is no byte-for-byte truth: it leaves whatever was in memory in the padding bytes, and
    after a JointState with empty sequences 8 bytes more than go on the wire.)"""
    typename = f"{type(msg).__module__.split('.')[0]}/msg/{type(msg).__name__}"
    again = TYPESTORE.serialize_cdr(TYPESTORE.deserialize_cdr(raw, typename), typename)
    return deserialize_message(raw, type(msg)) == msg and bytes(again) == raw


@pytest.mark.parametrize("frame", ["", "o", "od", "odo", "odom"])
def test_state_topic_bytes_are_what_rclpy_makes_of_the_messages(frame):
    """The bridge's /odom, /ground_truth/odom, /imu, /joint_states, /joint_command and
    /foot_contacts as bytes: rclpy's serialization of the message the codec builds,
    at every alignment of the strings before the doubles (frame ids of 0-4 characters), with
    and without covariances, with empty sequences."""
    from sensor_msgs.msg import Imu, JointState

    from legged_density_planner.common.interfaces import Estimate, ImuReading, RobotState

    rng = np.random.default_rng(len(frame) + 10)
    for stamp in (0.0, 12.3456789, 1234.999999999):
        pos, quat, lin, ang = rng.normal(size=3), _unit(rng.normal(size=4)), rng.normal(size=3), rng.normal(size=3)
        covs = rng.normal(size=(2, 6, 6))
        for pose_cov, twist_cov in ((None, None), (covs[0], covs[1])):
            msg = codec.odometry(stamp, pos, quat, lin, ang, pose_cov, twist_cov)
            assert _same(codec.odometry_bytes(stamp, pos, quat, lin, ang, pose_cov, twist_cov), msg)
            msg.header.frame_id, msg.child_frame_id = frame, frame[::-1] + "c"
            raw = cdr.encode_odometry(stamp, frame, frame[::-1] + "c", pos, quat, lin, ang, pose_cov, twist_cov)
            assert _same(raw, msg)
        a = rng.normal(size=(3, 3))
        st = RobotState(stamp, pos, quat, rng.normal(size=3), ang, rng.normal(size=12), rng.normal(size=12),
                        np.ones(4, bool))
        est = Estimate(state=st, position_cov=a @ a.T, velocity_cov=a.T @ a, stance=np.ones(4, bool))
        assert _same(codec.estimate_odometry_bytes(est, 1e-4, 2e-5), codec.estimate_odometry(est, 1e-4, 2e-5))
        reading = ImuReading(t=stamp, quat=quat, gyro=rng.normal(size=3), accel=rng.normal(size=3))
        variances = tuple(rng.random(3))
        assert _same(codec.imu_bytes(reading, variances), codec.imu(reading, variances))
        covariances = rng.normal(size=(3, 9))
        raw = cdr.encode_imu(stamp, frame, quat, covariances[0], reading.gyro, covariances[1], reading.accel,
                             covariances[2])
        imu = deserialize_message(raw, Imu)
        assert imu.header.frame_id == frame and codec.from_time(imu.header.stamp) == cdr.stamped_seconds(stamp)
        np.testing.assert_array_equal(imu.linear_acceleration_covariance, covariances[2])
        assert _same(raw, imu)
        q, dq, tau = rng.normal(size=(3, 12))
        assert _same(codec.joint_state_bytes(stamp, q, dq, tau), codec.joint_state(stamp, q, dq, tau))
        assert _same(codec.joint_state_bytes(stamp, q, dq, tau), codec.joint_command(stamp, q, dq, tau))
        contact, force = rng.random(4) < 0.5, rng.normal(size=4)
        assert _same(codec.foot_contacts_bytes(stamp, contact, force), codec.foot_contacts(stamp, contact, force))
        names = [frame + str(i) for i in range(int(rng.integers(0, 4)))]
        encoder = cdr.JointStateEncoder(names, frame)
        for position, velocity, effort in (((), (), ()), (rng.normal(size=len(names)), (), ()),
                                           (rng.normal(size=len(names)),) * 3):
            js = JointState(name=names, position=list(position), velocity=list(velocity), effort=list(effort))
            js.header.stamp, js.header.frame_id = codec.to_time(stamp), frame
            assert _same(encoder.encode(stamp, position, velocity, effort), js)


def _mpc_output(n, rng, t0=5.25):
    from legged_density_planner.common.interfaces import MpcOutput, SwingTrajectory

    swing = SwingTrajectory(start=rng.normal(0, 1, 3), end=rng.normal(0, 1, 3), t0=t0, t1=t0 + 0.24, height=0.08)
    return MpcOutput(t0=t0, dt=0.03, forces=rng.normal(0, 30, (n, 12)), contacts=rng.random((n, 4)) < 0.5,
                     states=np.column_stack([rng.normal(0, 1, (n + 1, 3)), rng.normal(0, 0.1, (n + 1, 9))]),
                     swing=(swing, None, None, swing), stance_now=np.array([False, True, True, False]),
                     gait="walking", ok=True, status="", timings_ms={}, request_stand=False)


@pytest.mark.parametrize("frame", ["odom", "o", "od", "odo"])
def test_mpc_solution_bytes_are_what_rclpy_builds_and_reads(frame):
    """/mpc/solution as CDR bytes (every alignment of the point records: the frame id's length
    moves them) against the JointTrajectory rclpy builds and reads, both ways, and decoded to the
    same MpcOutput as from the message."""
    from trajectory_msgs.msg import JointTrajectory

    rng = np.random.default_rng(len(frame))
    for n in (2, 17, 34):
        out = _mpc_output(n, rng)
        msg = codec.mpc_solution(out, out.t0 + 0.01)
        msg.header.frame_id = frame
        table, times = codec.mpc_table(out, out.t0 + 0.01)
        assert deserialize_message(cdr.encode_mpc_solution(out.t0, table, times, frame_id=frame),
                                   JointTrajectory) == msg
        t0, got_frame, got_table, got_times = cdr.decode_mpc_solution(serialize_message(msg))
        assert (t0, got_frame) == (codec.from_time(msg.header.stamp), frame)
        np.testing.assert_array_equal(got_table, table)
        np.testing.assert_array_equal(got_times, [p.time_from_start.sec + p.time_from_start.nanosec * 1e-9
                                                  for p in msg.points])
    msg.header.frame_id = "odom"
    from_msg, next_msg = codec.checked_mpc_solution(msg, out.t0, 1.0)
    from_raw, next_raw = codec.checked_mpc_solution(serialize_message(msg), out.t0, 1.0)
    assert next_raw == next_msg and from_raw.t0 == from_msg.t0 and from_raw.dt == from_msg.dt
    for field in ("forces", "contacts", "states", "stance_now"):
        np.testing.assert_array_equal(getattr(from_raw, field), getattr(from_msg, field))
    assert [s is None for s in from_raw.swing] == [s is None for s in from_msg.swing]
    np.testing.assert_array_equal(from_raw.swing[0].end, from_msg.swing[0].end)
    assert (from_raw.gait, from_raw.ok, from_raw.request_stand) == (from_msg.gait, from_msg.ok, from_msg.request_stand)
    raw = codec.mpc_solution_bytes(out, out.t0 + 0.01)
    assert deserialize_message(raw, JointTrajectory) == codec.mpc_solution(out, out.t0 + 0.01)


def test_bad_mpc_solution_bytes_are_refused_naming_the_field():
    """What rclpy's message got from ros.inputs.check_numbers and ros.layout.mpc_output, from
    the bytes: every double finite within 1e100 (velocities, accelerations and effort too, read
    one by one), the joint names, the point count and length, truncation."""
    rng = np.random.default_rng(9)
    out = _mpc_output(17, rng)
    good = codec.mpc_solution(out, out.t0 + 0.01)

    def refused(change, words):
        msg = codec.mpc_solution(out, out.t0 + 0.01)
        change(msg)
        with pytest.raises(ValueError, match=words):
            codec.checked_mpc_solution(serialize_message(msg), out.t0, 1.0)
        with pytest.raises(ValueError):                       # the message path refuses it too
            codec.checked_mpc_solution(msg, out.t0, 1.0)

    refused(lambda m: m.points[3].positions.__setitem__(5, float("nan")), r"points\[3\]\.positions\[5\] must be finite")
    refused(lambda m: m.points[2].positions.__setitem__(0, 1e200), r"points\[2\]\.positions\[0\] must be finite")
    refused(lambda m: setattr(m.points[4], "velocities", [0.0, float("inf")]), r"points\[4\]\.velocities\[1\]")
    refused(lambda m: setattr(m.points[1], "effort", [1e300]), r"points\[1\]\.effort\[0\]")
    refused(lambda m: setattr(m, "joint_names", ["x"] + list(m.joint_names[1:])), "joint_names must be the 76")
    refused(lambda m: setattr(m, "points", m.points[:1]), "must have 2 to")
    refused(lambda m: setattr(m.points[6], "positions", list(m.points[6].positions)[:-1]),
            "76 positions each, got 75 at point 6")
    refused(lambda m: m.points[0].positions.__setitem__(0, 2000.0), "FL_fx of point 0")      # the layout's range
    refused(lambda m: setattr(m.header, "frame_id", "map"), "frame_id")
    # velocities that are finite are read past, one point at a time, with the same table
    msg = codec.mpc_solution(out, out.t0 + 0.01)
    msg.points[5].velocities = [1.0, 2.0, 3.0]
    np.testing.assert_array_equal(cdr.decode_mpc_solution(serialize_message(msg))[2],
                                  cdr.decode_mpc_solution(serialize_message(good))[2])
    raw = codec.mpc_solution_bytes(out, out.t0 + 0.01)
    for cut in (len(raw) - 30, 300, 30, 23, 21):          # in the points, the names, the frame id
        with pytest.raises(ValueError, match="MPC solution: (truncated|bad string)"):
            cdr.decode_mpc_solution(raw[:cut])
    with pytest.raises(ValueError, match="not little-endian plain CDR"):
        cdr.decode_mpc_solution(b"\x01\x00" + raw[2:])
