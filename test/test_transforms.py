"""The transform tree (common.tf_tree, stack.transforms) against MuJoCo's kinematics of the
same Go1, the URDF it is published from, and its rate and bad-input paths."""

import numpy as np
import pinocchio as pin
import pytest
from rclpy.serialization import serialize_message

from legged_density_planner.common import robot, tf_tree
from legged_density_planner.ros import codec, topics
from legged_density_planner.stack import transforms as tf

FEET_TOLERANCE_M = 1e-3


def tree_of(messages) -> dict:
    """{child frame: Transform} of the TFMessages' CDR bytes (the newest per child)."""
    tree = {}
    for raw in messages:
        for _stamp, t in tf.decode_tf(raw):
            tree[t.child] = t
    return tree


def random_state(rng):
    limits = robot.urdf_joint_limits()
    joints = rng.uniform(limits.lower, limits.upper)
    quat = rng.normal(size=4)
    quat /= np.linalg.norm(quat)
    return rng.uniform(-3, 3, 3), quat, joints


def mujoco_feet(base_pos, quat_xyzw, joints) -> np.ndarray:
    import mujoco

    from mujoco_bridge import model as mjmodel

    model = mjmodel.build_spec().compile()
    data = mujoco.MjData(model)
    ix = mjmodel.indices(model)
    r = ix.root_qpos
    data.qpos[r:r + 3] = base_pos
    data.qpos[r + 3:r + 7] = [quat_xyzw[3], *quat_xyzw[:3]]
    data.qpos[ix.qpos] = joints
    mujoco.mj_kinematics(model, data)
    return data.site_xpos[ix.foot_site].copy()


def test_feet_through_the_published_transforms_are_where_mujoco_puts_them():
    """/odom and /joint_states (CDR) -> TFMessages; the chain odom -> base -> ... -> <leg>_foot
    of those transforms and the static ones against MuJoCo's forward kinematics, at random states."""
    rng = np.random.default_rng(7)
    source = tf.TransformSource(rate=0.0)
    static = source.static_message()
    for k in range(5):
        pos, quat, joints = random_state(rng)
        t = 0.5 * k
        order = rng.permutation(len(robot.JOINT_NAMES))       # by name, in any order
        js = codec.joint_state(t, joints, np.zeros(12), np.zeros(12))
        js.name = [robot.JOINT_NAMES[i] for i in order]
        js.position = [float(joints[i]) for i in order]
        js.velocity = [0.0] * 12
        js.effort = [0.0] * 12
        odom = codec.odometry(t, pos, quat, np.zeros(3), np.zeros(3))
        out = [source.on_message(topics.ODOM, serialize_message(odom)),
               source.on_message(topics.JOINT_STATES, serialize_message(js))]
        stamp_ns = round(t * 1e9)
        assert [s for s, _ in out] == [stamp_ns, stamp_ns]
        tree = tree_of([static] + [raw for _, raw in out])
        feet = np.array([tf_tree.lookup(tree, foot, codec.ODOM_FRAME).translation for foot in robot.FOOT_FRAMES])
        np.testing.assert_allclose(feet, mujoco_feet(pos, quat, joints), atol=FEET_TOLERANCE_M)
        # and to round-off: the two libraries compute the same tree
        np.testing.assert_allclose(feet, mujoco_feet(pos, quat, joints), atol=1e-9)
        base = tf_tree.lookup(tree, codec.BASE_FRAME, codec.ODOM_FRAME)
        np.testing.assert_allclose(base.translation, pos, atol=1e-12)
    assert source.refused == 0


def test_every_link_hangs_off_odom_and_the_fixed_joints_are_static():
    source = tf.TransformSource()
    static = tf.decode_tf(source.static_message())
    moving = source.links.joint_transforms(robot.nominal_stand()[1])
    joints = tf_tree.urdf_joints()
    assert len(static) == sum(j.kind == "fixed" for j in joints) and len(moving) == 12
    assert all(stamp == 0 for stamp, _ in static)
    tree = {t.child: t for _, t in static} | {t.child: t for t in moving}
    tree[codec.BASE_FRAME] = tf_tree.Transform(codec.ODOM_FRAME, codec.BASE_FRAME, np.zeros(3), np.array([0, 0, 0, 1.0]))
    for link in source.links.links:
        tf_tree.lookup(tree, link, codec.ODOM_FRAME)            # raises if the chain breaks
    # each transform's rotation is a unit quaternion with w >= 0
    for t in tree.values():
        assert np.linalg.norm(t.rotation) == pytest.approx(1.0) and t.rotation[3] >= 0


def test_robot_description_parses_as_urdf_and_names_the_joint_states_joints():
    store_msg = tf.bag.typestore().deserialize_cdr(tf.TransformSource.description(), tf.STRING_TYPE)
    model = pin.buildModelFromXML(store_msg.data)
    assert set(robot.JOINT_NAMES) <= set(model.names)
    moving = [j.name for j in tf_tree.urdf_joints(store_msg.data) if j.kind != "fixed"]
    assert sorted(moving) == sorted(robot.JOINT_NAMES)
    assert "package://example-robot-data/robots/go1_description/meshes/trunk.dae" in store_msg.data


def test_transforms_come_at_most_at_the_rate_asked_on_the_sources_stamps():
    source = tf.TransformSource(rate=100.0)
    emitted = []
    for k in range(50):                       # 500 Hz for 0.1 s
        t = k * 0.002
        msg = codec.odometry(t, [0, 0, 0.3], [0, 0, 0, 1], np.zeros(3), np.zeros(3))
        out = source.on_message(topics.ODOM, serialize_message(msg))
        if out is not None:
            emitted.append(out[0])
    assert emitted == [round(k * 0.01 * 1e9) for k in range(10)]
    gt = codec.odometry(0.0, [0, 0, 0.3], [0, 0, 0, 1], np.zeros(3), np.zeros(3))
    stamp, raw = source.on_message(topics.GROUND_TRUTH_ODOM, serialize_message(gt))   # its own period
    assert [t.child for _, t in tf.decode_tf(raw)] == [tf.GROUND_TRUTH_FRAME]
    with pytest.raises(ValueError, match="tf rate"):
        tf.TransformSource(rate=float("nan"))


def test_bad_state_messages_are_refused_and_counted_not_published():
    source = tf.TransformSource(rate=0.0)
    assert source.on_message(topics.ODOM, b"\x00\x01\x00\x00garbage") is None
    nan_odom = codec.odometry(0.0, [float("nan"), 0, 0.3], [0, 0, 0, 1], np.zeros(3), np.zeros(3))
    assert source.on_message(topics.ODOM, serialize_message(nan_odom)) is None
    short = codec.joint_state(0.0, np.zeros(12), np.zeros(12), np.zeros(12))
    short.name, short.position = list(short.name)[:11], list(short.position)[:11]
    short.velocity, short.effort = [], []
    assert source.on_message(topics.JOINT_STATES, serialize_message(short)) is None
    nan_js = codec.joint_state(0.0, np.full(12, np.nan), np.zeros(12), np.zeros(12))
    assert source.on_message(topics.JOINT_STATES, serialize_message(nan_js)) is None
    assert source.refused == 4
    with pytest.raises(ValueError, match="no transforms come from"):
        source.on_message(topics.IMU, b"")


def test_the_fast_paths_give_what_pinocchio_and_rosbags_give():
    """joint_arrays (zero placement times the axis rotation) against a Pinocchio pass, and the
    TFMessage template encoder against rosbags' serializer, byte for byte."""
    rng = np.random.default_rng(3)
    links = tf_tree.RobotTransforms()
    encoder = tf.cdr.TfEncoder(links.pairs)
    for _ in range(5):
        _, _, joints = random_state(rng)
        fast, slow = links.joint_transforms(joints), links.joint_transforms_pinocchio(joints)
        for a, b in zip(fast, slow):
            assert (a.parent, a.child) == (b.parent, b.child)
            np.testing.assert_allclose(a.translation, b.translation, atol=1e-12)
            np.testing.assert_allclose(a.rotation, b.rotation, atol=1e-12)
        stamp = int(rng.integers(0, 10**12))
        t, r = links.joint_arrays(joints)
        assert encoder.encode(stamp, t, r) == tf.tf_message(stamp, fast)
    one = tf.cdr.TfEncoder([("odom", "base_ground_truth")])
    pose = tf_tree.Transform("odom", "base_ground_truth", np.array([1.0, -2.0, 0.3]), np.array([0, 0, 0.6, 0.8]))
    assert one.encode(5, pose.translation, pose.rotation) == tf.tf_message(5, [pose])


def test_the_feet_in_the_base_frame_are_the_chain_of_the_published_joints():
    rng = np.random.default_rng(11)
    links = tf_tree.RobotTransforms()
    static = {t.child: t for t in links.static()}
    for _ in range(3):
        _, _, joints = random_state(rng)
        tree = static | {t.child: t for t in links.joint_transforms(joints)}
        chain = np.array([tf_tree.lookup(tree, f, codec.BASE_FRAME).translation for f in robot.FOOT_FRAMES])
        np.testing.assert_allclose(links.feet_in_base(joints), chain, atol=1e-12)


def test_robot_state_publisher_latches_the_model_and_without_tf2_subscribes_to_nothing(executor):
    """Here rclpy has no tf2_msgs: the node publishes /robot_description (latched, so a viewer that
    comes later gets it) and builds no transform source and no subscription."""
    import rclpy
    from ros_helpers import spin_until
    from std_msgs.msg import String

    from legged_density_planner.ros.qos import LATCHED
    from legged_density_planner.stack.live_tf import RobotStatePublisher

    node = RobotStatePublisher(context=executor.context)
    executor.add_node(node)
    assert not node.tf_on_dds and not hasattr(node, "source")
    assert node.get_subscriptions_info_by_topic("/odom") == []
    got = []
    listener = rclpy.create_node("viewer", context=executor.context)
    listener.create_subscription(String, "robot_description", lambda m: got.append(m.data), LATCHED)
    executor.add_node(listener)
    spin_until(executor, lambda: got, timeout=10)
    assert got[0] == tf_tree.urdf_text()
