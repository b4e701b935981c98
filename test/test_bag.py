"""BagRecorder (stack.recorder) in process (bridge + stand controller, lockstep, ~1 s of
sim time), read back with rosbags' AnyReader; bag.py's rclpy-free readers and offline writer."""

import shutil

import numpy as np
import pytest
from nav_msgs.msg import Odometry
from rclpy.parameter import Parameter
from rclpy.serialization import deserialize_message, serialize_message
from ros_helpers import fully_qualified_topics, Recorder, StandCommander, spin_until

from legged_density_planner.stack import bag, recorder as rec
from legged_density_planner.common import robot
from legged_density_planner.ros import codec as ros_codec
from legged_density_planner.ros.qos import RELIABLE
from mujoco_bridge.bridge_node import MujocoBridgeNode

topics = fully_qualified_topics()    # the bag's names of the stack's topics (root namespace)

STATE_TOPICS = (topics.JOINT_STATES, topics.ODOM, topics.FOOT_CONTACTS)


def _stamp_ns(msg) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def _tick_ns(bridge) -> int:
    return round(bridge.sim.settings.control_dt * 1e9)


def _ticks(bridge) -> int:
    """Control ticks stepped so far (the states of ticks 0 .. this were published)."""
    return round(bridge.sim.time / bridge.sim.settings.control_dt)


def _once(msgs: list) -> list:
    """The messages without the repeats of a stamp (tick 0 announced more than once)."""
    out, stamps = [], set()
    for m in msgs:
        if _stamp_ns(m) not in stamps:
            stamps.add(_stamp_ns(m))
            out.append(m)
    return out


def _record_stand(executor, path, storage, seconds=1.0):
    """Recorder first (it sees every message), then the stand controller, then the bridge
    (whose first state, published in its constructor, the controller then answers)."""
    recorder = rec.BagRecorder(path, storage=storage, context=executor.context,
                               custom_data={"scenario": "paper_two_obstacles"})
    executor.add_node(recorder)
    seen = Recorder(executor.context, [(topics.ODOM, Odometry, RELIABLE)], keep_all=(topics.ODOM,))
    executor.add_node(seen)
    executor.add_node(StandCommander(executor.context, parameter_overrides=[
        Parameter("use_sim_time", value=True)]))
    bridge = MujocoBridgeNode(context=executor.context,
                              parameter_overrides=[Parameter("scenario", value="paper_two_obstacles"),
                                                   Parameter("state_source", value="ground_truth")])
    executor.add_node(bridge)
    spin_until(executor, lambda: bridge.sim.time >= seconds, timeout=60)
    # spin on until the recorder has taken every tick published so far (the bridge goes on
    # advancing meanwhile), then stop. The state and /clock of t = 0 may have gone out more than
    # once: the bridge announces them again every ANNOUNCE_PERIOD until the first command comes,
    # and once more at the start for readers matched late (a loaded machine), so a reader may
    # hold tick 0 twice
    def complete():
        published = _ticks(bridge) + 1
        return (all(recorder.counts[name] >= published for name in STATE_TOPICS)
                and recorder.counts[topics.CLOCK] >= _ticks(bridge) // bridge.ticks_per_clock + 1
                and len({_stamp_ns(m) for m in seen.all[topics.ODOM]}) == published
                # the bridge stepped past tick k on the command for it: those commands are out, and
                # the recorder may take the last of them after the states (a fresh-clone suite: 499 of 500)
                and recorder.counts[topics.JOINT_COMMAND] >= _ticks(bridge))
    spin_until(executor, complete, timeout=10)
    live_hash = str(recorder.get_publishers_info_by_topic(topics.ODOM)[0].topic_type_hash)
    recorder.close()
    return recorder, seen.all[topics.ODOM], bridge, live_hash


@pytest.mark.parametrize("storage", bag.STORAGES)
def test_records_the_bridge_and_stand_controller(executor, tmp_path, storage):
    from rosbags.highlevel import AnyReader

    path = tmp_path / "bag"
    recorder, published_odom, bridge, live_hash = _record_stand(executor, path, storage)
    recorder.close()                                       # a second close is a no-op
    assert (path / "metadata.yaml").is_file()
    assert (path / f"bag.{'mcap' if storage == 'mcap' else 'db3'}").is_file()

    with AnyReader([path], default_typestore=bag.typestore()) as reader:
        counts = {name: info.msgcount for name, info in reader.topics.items()}
        msgtypes = {c.topic: c.msgtype for c in reader.connections}
        qos = {c.topic: c.ext.offered_qos_profiles[0] for c in reader.connections}
        digests = {c.topic: c.digest for c in reader.connections}
        stamps: dict[str, list[int]] = {}
        raw_odom = []
        for conn, stamp, raw in reader.messages():
            stamps.setdefault(conn.topic, []).append(stamp)
            if conn.topic == topics.ODOM:
                raw_odom.append(reader.deserialize(raw, conn.msgtype))

    # every topic of the stack is in the bag, with its type; the live ones have messages;
    # and the transforms and the robot model written from the state (test_transforms.py)
    derived = {"/tf", "/tf_static", "/robot_description"}
    assert set(counts) == {"/" + s.topic for s in rec.default_topics()} | derived
    assert msgtypes[topics.ODOM] == "nav_msgs/msg/Odometry"
    assert msgtypes[topics.CLOCK] == "rosgraph_msgs/msg/Clock"
    assert msgtypes[topics.BODY_REFERENCE] == "trajectory_msgs/msg/MultiDOFJointTrajectory"
    assert digests[topics.ODOM] == live_hash
    assert counts == recorder.counts
    ticks, tick_ns, every = _ticks(bridge), _tick_ns(bridge), bridge.ticks_per_clock
    assert tick_ns == 2_000_000 and every == 10           # config/bridge.yaml: 500 Hz, /clock at 50 Hz
    for name in STATE_TOPICS:     # every tick once, and tick 0 as often as it was announced
        assert sorted(set(stamps[name])) == [k * tick_ns for k in range(ticks + 1)] and ticks >= 499, name
        assert counts[name] == ticks + stamps[name].count(0), name
    assert counts[topics.CLOCK] == ticks // every + stamps[topics.CLOCK].count(0)
    assert counts[topics.JOINT_COMMAND] in (ticks, ticks + 1)
    assert counts[topics.JOINT_GAINS] == 1 and counts[topics.OBSTACLE_MARKERS] == 1   # latched
    assert counts[topics.PLAN] == 0 and counts[topics.MPC_SOLUTION] == 0
    assert counts["/tf_static"] == counts["/robot_description"] == 1
    sources = sum(counts[t] > 0 for t in (topics.ODOM, topics.GROUND_TRUTH_ODOM, topics.JOINT_STATES))
    assert counts["/tf"] == sources * (ticks // 5 + 1)         # 100 Hz of each source of the 500 Hz state
    assert qos["/tf_static"].durability.name == "TRANSIENT_LOCAL" and msgtypes["/tf"] == "tf2_msgs/msg/TFMessage"
    assert qos[topics.JOINT_GAINS].durability.name == "TRANSIENT_LOCAL"
    assert qos[topics.ODOM].durability.name == "VOLATILE" and qos[topics.ODOM].reliability.name == "RELIABLE"

    # timestamps: per topic non-decreasing; a stamped message is stored at its stamp (the
    # state and the command of tick k at t_k exactly, /clock at its time), whatever the
    # /clock rate; the markers, stamped 0, at the recorder's clock then (0)
    for name, values in stamps.items():
        assert np.all(np.diff(values) >= 0), name
    assert sorted(set(stamps[topics.CLOCK])) == [k * every * tick_ns for k in range(ticks // every + 1)]

    msgs = rec.read_rclpy(path)
    for name in STATE_TOPICS + (topics.JOINT_COMMAND,):
        assert [t for t, _ in msgs[name]] == [_stamp_ns(m) for _, m in msgs[name]], name
    assert [t for t, _ in msgs[topics.OBSTACLE_MARKERS]] == [0]

    # the /odom messages in the bag are the ones published (rclpy and rosbags decoding)
    odom = [m for _, m in msgs[topics.ODOM]]
    assert _once(odom) == _once(published_odom)
    last = raw_odom[-1]
    assert last.pose.pose.position.z == published_odom[-1].pose.pose.position.z
    assert last.header.stamp.nanosec == published_odom[-1].header.stamp.nanosec

    # the array helpers, on rclpy messages and on rosbags' (read_bag's default) alike
    offline = bag.read_bag(path, bag.RUN_TOPICS)
    assert np.array_equal(np.array(bag.base_trajectory(offline)), np.array(bag.base_trajectory(msgs)))
    for a, b in zip(bag.foot_forces(offline), bag.foot_forces(msgs)):
        assert np.array_equal(a, b)
    base = bag.base_trajectory(msgs)
    assert np.unique(base.t).shape == (ticks + 1,) and base.t[-1] == pytest.approx(bridge.sim.time)
    nominal, _ = robot.nominal_stand()
    assert np.all(np.abs(base.z[base.t >= 0.5] - nominal) < 0.02)
    assert np.all(np.abs(base.yaw) < 0.05)
    feet = bag.foot_forces(msgs)
    assert feet.force.shape == (len(msgs[topics.FOOT_CONTACTS]), 4, 3) and feet.contact[-1].all()
    assert feet.force[-1, :, 2].sum() == pytest.approx(bridge.sim.mass * 9.81, rel=0.02)
    assert len(bag.mpc_forces(msgs).t) == 0 and bag.planned_paths(msgs) == []
    assert bag.body_reference(msgs).t.shape == (0,)


def test_close_is_idempotent_and_late_messages_are_dropped(executor, tmp_path):
    from rosgraph_msgs.msg import Clock

    specs = [rec.TopicSpec(topics.CLOCK, Clock, RELIABLE)]
    recorder = rec.BagRecorder(tmp_path / "bag", specs, context=executor.context)
    executor.add_node(recorder)
    pub = recorder.create_publisher(Clock, topics.CLOCK, RELIABLE)
    pub.publish(Clock(clock=ros_codec.to_time(0.5)))
    spin_until(executor, lambda: recorder.counts[topics.CLOCK] == 1)
    recorder.close()
    recorder.close()
    pub.publish(Clock(clock=ros_codec.to_time(0.6)))
    spin_until(executor, lambda: recorder.dropped_after_close == 1)
    executor.remove_node(recorder)
    recorder.destroy_node()                                 # closes again: no error
    assert recorder.closed
    assert bag.bag_topics(tmp_path / "bag") == {topics.CLOCK: ("rosgraph_msgs/msg/Clock", 1),
                                                "/tf": ("tf2_msgs/msg/TFMessage", 0),
                                                "/tf_static": ("tf2_msgs/msg/TFMessage", 1),
                                                "/robot_description": ("std_msgs/msg/String", 1)}
    # a /clock is stored at the time it carries
    assert bag.read_bag(tmp_path / "bag")[topics.CLOCK][0][0] == 500_000_000


def test_bag_time_is_the_stamp_or_the_receive_time(executor, tmp_path):
    """Stamped messages at their stamp (even one far from the clock, and a stamp of 0: the
    first tick's); an unstamped one at the recorder's sim time when it arrived."""
    from geometry_msgs.msg import Twist
    from rosgraph_msgs.msg import Clock

    specs = [rec.TopicSpec(topics.CLOCK, Clock, RELIABLE), rec.TopicSpec(topics.ODOM, Odometry, RELIABLE),
             rec.TopicSpec(topics.CMD_VEL, Twist, RELIABLE)]
    recorder = rec.BagRecorder(tmp_path / "bag", specs, context=executor.context)
    executor.add_node(recorder)
    pubs = {s.topic: recorder.create_publisher(s.msg_class, s.topic, RELIABLE) for s in specs}
    pubs[topics.CLOCK].publish(Clock(clock=ros_codec.to_time(0.7)))
    spin_until(executor, lambda: recorder.get_clock().now().nanoseconds == 700_000_000)
    pubs[topics.ODOM].publish(ros_codec.odometry(3.25, [0, 0, 0], [0, 0, 0, 1], [0, 0, 0], [0, 0, 0]))
    pubs[topics.ODOM].publish(Odometry())                                   # stamp 0
    pubs[topics.CMD_VEL].publish(Twist())
    spin_until(executor, lambda: recorder.counts[topics.ODOM] == 2 and recorder.counts[topics.CMD_VEL] == 1)
    recorder.close()
    msgs = bag.read_bag(tmp_path / "bag")
    assert [t for t, _ in msgs[topics.ODOM]] == [0, 3_250_000_000]            # read in time order
    assert [t for t, _ in msgs[topics.CMD_VEL]] == [700_000_000]


def test_stamped_topics_are_taken_by_the_poll_and_the_rest_at_close(executor, tmp_path):
    """A stamped topic's subscription is in no wait set of the executor (an arriving message
    wakes nobody): the poll takes it, in stamp order, and close() takes what is left; an
    unstamped topic keeps its callback. A bad poll period is refused by name."""
    import time

    from geometry_msgs.msg import Twist
    from rosgraph_msgs.msg import Clock

    with pytest.raises(ValueError, match=r"poll_period must be within \(0, 1\] wall s, got 0.0"):
        rec.BagRecorder(tmp_path / "bad", [], context=executor.context, poll_period=0.0)
    specs = [rec.TopicSpec(topics.ODOM, Odometry, RELIABLE), rec.TopicSpec(topics.CLOCK, Clock, RELIABLE),
             rec.TopicSpec(topics.CMD_VEL, Twist, RELIABLE)]
    recorder = rec.BagRecorder(tmp_path / "bag", specs, context=executor.context, poll_period=1.0)
    executor.add_node(recorder)
    left_out = {sub.topic_name for sub in recorder.subscriptions if not executor.can_execute(sub)}
    assert left_out == {topics.ODOM, topics.CLOCK}      # (the node's own /clock, for its sim time, is waited on)
    pubs = {s.topic: recorder.create_publisher(s.msg_class, s.topic, RELIABLE) for s in specs}
    deadline = time.monotonic() + 10
    while any(pub.get_subscription_count() < 1 for pub in pubs.values()):   # matched: no spinning needed
        assert time.monotonic() < deadline, "the recorder's subscriptions did not match"
        time.sleep(0.01)
    for stamp in (3.0, 1.0, 2.0):
        pubs[topics.ODOM].publish(ros_codec.odometry(stamp, [stamp, 0, 0], [0, 0, 0, 1], [0, 0, 0], [0, 0, 0]))
    pubs[topics.CLOCK].publish(Clock(clock=ros_codec.to_time(1.5)))
    time.sleep(0.3)          # delivered to the reader's history; the executor never spun, so no poll ran
    assert recorder.counts[topics.ODOM] == recorder.counts[topics.CLOCK] == 0
    recorder.close()
    assert recorder.counts[topics.ODOM] == 3 and recorder.counts[topics.CLOCK] == 1
    msgs = bag.read_bag(tmp_path / "bag")
    assert [t for t, _ in msgs[topics.ODOM]] == [1_000_000_000, 2_000_000_000, 3_000_000_000]
    assert [m.pose.pose.position.x for _, m in msgs[topics.ODOM]] == [1.0, 2.0, 3.0]
    assert [t for t, _ in msgs[topics.CLOCK]] == [1_500_000_000]


def test_cdr_stamp_reader():
    msg = ros_codec.odometry(12.5, [0, 0, 0], [0, 0, 0, 1], [0, 0, 0], [0, 0, 0])
    raw = serialize_message(msg)
    assert ros_codec.cdr_stamp_ns(raw) == 12_500_000_000
    big_endian = bytes([0, 0, 0, 0]) + (12).to_bytes(4, "big") + (500_000_000).to_bytes(4, "big")
    assert ros_codec.cdr_stamp_ns(big_endian) == 12_500_000_000
    assert ros_codec.cdr_stamp_ns(raw[:8]) is None                       # too short
    assert ros_codec.cdr_stamp_ns(b"\x00\x02\x00\x00" + raw[4:]) is None  # not plain CDR
    from geometry_msgs.msg import Twist
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState

    assert [ros_codec.starts_with_stamp(c) for c in (Odometry, JointState, Clock, Twist)] == [
        True, True, True, False]


def test_refuses_an_existing_folder_and_duplicate_topics(executor, tmp_path):
    from rosbags.rosbag2 import WriterError
    from rosgraph_msgs.msg import Clock

    (tmp_path / "bag").mkdir()
    with pytest.raises(WriterError):
        rec.BagRecorder(tmp_path / "bag", context=executor.context)
    spec = rec.TopicSpec(topics.CLOCK, Clock, RELIABLE)
    with pytest.raises(ValueError, match="twice"):
        rec.BagRecorder(tmp_path / "other", [spec, spec], context=executor.context)
    with pytest.raises(ValueError, match="storage"):
        rec.BagRecorder(tmp_path / "third", [spec], storage="rosbag1", context=executor.context)


def test_default_topics_types_and_typestore():
    specs = rec.default_topics()
    names = [s.topic for s in specs]
    assert len(names) == len(set(names)) == 31 and names == [t.topic for t in bag.STACK_TOPICS]
    store = bag.typestore()
    for spec in specs:
        assert rec.message_class(spec.msgtype) is spec.msg_class
        assert spec.msgtype in store.fielddefs, spec.msgtype
        # the offline writer's QoS is the live publisher profile
        latched = spec.qos.durability.name == "TRANSIENT_LOCAL"
        assert bag.offered_qos(latched) == rec.rosbags_qos(spec.qos), spec.topic
    latched = {"/" + s.topic for s in specs if s.qos.durability.name == "TRANSIENT_LOCAL"}
    assert latched == {topics.JOINT_GAINS, topics.OBSTACLE_MARKERS, topics.DENSITY_GRID,
                       topics.PLANNER_MARKERS, topics.PLANNER_RINGS, topics.GAIT_COMMAND, topics.MAPPED_OBSTACLE_MARKERS, topics.SEEN_MAP}
    with pytest.raises(ValueError):
        rec.message_class("nav_msgs/msg/NoSuchThing")


def test_the_recorder_lives_in_stack_recorder():
    """bag.py is the rclpy-free half: the node and its name moved to stack.recorder."""
    with pytest.raises(ImportError):
        from legged_density_planner.stack.bag import BagRecorder  # noqa: F401
    with pytest.raises(ImportError):
        from legged_density_planner.stack.bag import NODE_NAME  # noqa: F401
    assert rec.NODE_NAME == "bag_recorder"
    with pytest.raises(ValueError, match="decode"):
        bag.read_bag("/nonexistent", decode="rclpy")


@pytest.mark.parametrize("storage", bag.STORAGES)
def test_write_bag_offline_round_trip(tmp_path, storage):
    from rosgraph_msgs.msg import Clock
    from std_msgs.msg import String

    TICK_NS = 2_000_000
    msgs = [(topics.CLOCK, k * TICK_NS, Clock(clock=ros_codec.to_time(k * 0.002))) for k in range(5)]
    msgs += [(topics.ODOM, 2 * TICK_NS, ros_codec.odometry(0.004, [1, 2, 0.3], [0, 0, 0.6, 0.8],
                                                           [0.5, 0, 0], [0, 0, 0.1])),
             (topics.GAIT_COMMAND, 3 * TICK_NS, String(data="trot"))]
    counts = bag.write_bag(tmp_path / "bag", [(t, s, rec.serialized(m)) for t, s, m in msgs], storage=storage)
    assert counts == {topics.CLOCK: 5, topics.ODOM: 1, topics.GAIT_COMMAND: 1}
    read = rec.read_rclpy(tmp_path / "bag", [topics.ODOM, topics.GAIT_COMMAND, "/absent"])
    assert set(read) == {topics.ODOM, topics.GAIT_COMMAND, "/absent"} and read["/absent"] == []
    assert read[topics.GAIT_COMMAND] == [(3 * TICK_NS, String(data="trot"))]
    gait = bag.read_bag(tmp_path / "bag", [topics.GAIT_COMMAND])[topics.GAIT_COMMAND]
    assert gait[0][0] == 3 * TICK_NS and gait[0][1].data == "trot"           # rosbags' dataclass
    with bag._reader(tmp_path / "bag") as reader:
        qos = {c.topic: c.ext.offered_qos_profiles[0] for c in reader.connections}
    assert qos[topics.GAIT_COMMAND].durability.name == "TRANSIENT_LOCAL"
    assert qos[topics.ODOM] == bag.offered_qos(False)
    base = bag.base_trajectory(tmp_path / "bag")             # a path works too
    assert (base.x[0], base.y[0], base.z[0]) == (1.0, 2.0, 0.3)
    assert base.yaw[0] == pytest.approx(2 * np.arctan2(0.6, 0.8))
    raw = bag.read_bag(tmp_path / "bag", [topics.CLOCK], decode="raw")[topics.CLOCK]
    assert raw[1] == (TICK_NS, serialize_message(msgs[1][2]))
    rb = bag.read_bag(tmp_path / "bag", [topics.CLOCK], decode="rosbags")[topics.CLOCK]
    assert rb[4][1].clock.nanosec == 8_000_000


def test_recorder_node_arguments():
    from legged_density_planner.stack import recorder_node

    o = recorder_node.parse_args(["bag_recorder_node", "/tmp/x", "--ros-args", "-p", "use_sim_time:=true"])
    assert (o.out_dir, o.storage, o.best_effort) == ("/tmp/x", bag.DEFAULT_STORAGE, False)
    o = recorder_node.parse_args(["bag_recorder_node", "/tmp/y", "--storage", "sqlite3", "--best-effort"])
    assert (o.out_dir, o.storage, o.best_effort) == ("/tmp/y", "sqlite3", True)
    with pytest.raises(SystemExit):
        recorder_node.parse_args(["bag_recorder_node", "/tmp/z", "--storage", "rosbag1"])
    o = recorder_node.parse_args(["bag_recorder_node", "/tmp/w", "--wait-for", "odom=state_estimator"])
    assert o.wait_for == {"odom": "state_estimator"}
    with pytest.raises(SystemExit):
        recorder_node.parse_args(["bag_recorder_node", "/tmp/v", "--wait-for", "odom"])


def test_the_recorder_takes_the_other_topics_once_it_hears_the_node_it_waits_for(executor, tmp_path):
    """wait_for_publishers: /odom first; /joint_states (a topic the bridge's start waits on)
    only once a node named state_estimator publishes /odom and that publisher is matched."""
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    specs = [rec.TopicSpec(topics.JOINT_STATES, JointState, RELIABLE), rec.TopicSpec(topics.ODOM, Odometry, RELIABLE)]
    with pytest.raises(ValueError, match=r"wait_for_publishers names topics that are not recorded: \['imu'\]"):
        rec.BagRecorder(tmp_path / "bad", specs, context=executor.context, wait_for_publishers={"imu": "x"})
    recorder = rec.BagRecorder(tmp_path / "bag", specs, context=executor.context,
                               wait_for_publishers={topics.ODOM: "state_estimator"})
    bridge = Node("mujoco_bridge", context=executor.context)
    for node in (recorder, bridge):
        executor.add_node(node)
    joints = bridge.create_publisher(JointState, topics.JOINT_STATES, RELIABLE)
    bridge.create_publisher(Odometry, topics.ODOM, RELIABLE)      # the bridge's /odom: not the one waited for
    spin_until(executor, lambda: recorder.count_publishers(topics.ODOM) == 1, timeout=10)
    for _ in range(20):
        executor.spin_once(timeout_sec=0.02)
    assert recorder.waiting_for() == [topics.ODOM] and joints.get_subscription_count() == 0
    estimator = Node("state_estimator", context=executor.context)
    executor.add_node(estimator)
    odom = estimator.create_publisher(Odometry, topics.ODOM, RELIABLE)
    spin_until(executor, lambda: joints.get_subscription_count() == 1, timeout=10)
    assert recorder.waiting_for() == []
    odom.publish(ros_codec.odometry(0.0, [0, 0, 0.3], [0, 0, 0, 1], [0, 0, 0], [0, 0, 0]))
    joints.publish(ros_codec.joint_state(0.0, *robot.nominal_stand()[1:], np.zeros(12), np.zeros(12)))
    spin_until(executor, lambda: recorder.counts[topics.ODOM] == 1 and recorder.counts[topics.JOINT_STATES] == 1)


def test_the_recorder_takes_the_other_topics_after_its_wait_timeout(executor, tmp_path):
    from sensor_msgs.msg import JointState

    specs = [rec.TopicSpec(topics.JOINT_STATES, JointState, RELIABLE), rec.TopicSpec(topics.ODOM, Odometry, RELIABLE)]
    recorder = rec.BagRecorder(tmp_path / "bag", specs, context=executor.context,
                               wait_for_publishers={topics.ODOM: "state_estimator"}, wait_timeout=0.3)
    executor.add_node(recorder)
    joints = recorder.create_publisher(JointState, topics.JOINT_STATES, RELIABLE)
    spin_until(executor, lambda: joints.get_subscription_count() == 1, timeout=10)
    assert recorder.waiting_for() == [topics.ODOM]       # never heard: subscribed anyway (and logged)


def test_best_effort_recorder_keeps_latched_topics_reliable():
    specs = {"/" + s.topic: s.qos for s in rec.default_topics()}
    odom, gains = rec._deep(specs[topics.ODOM], 1000, True), rec._deep(specs[topics.JOINT_GAINS], 1000, True)
    assert odom.reliability.name == "BEST_EFFORT" and odom.depth == 1000
    assert gains.reliability.name == "RELIABLE" and gains.durability.name == "TRANSIENT_LOCAL"
    assert rec._deep(specs[topics.ODOM], 1000).reliability.name == "RELIABLE"      # lockstep


def test_write_bag_takes_rosbags_messages_without_rclpy(tmp_path):
    """A bag written from rosbags' own dataclasses (no rclpy involved) reads back the same."""
    rclpy_odom = ros_codec.odometry(1.5, [1.0, 2.0, 0.3], [0, 0, 0.6, 0.8], [0.5, 0, 0], [0, 0, 0.1])
    via_rclpy = bag.read_bag(_one_message_bag(tmp_path / "a", rec.serialized(rclpy_odom)), [topics.ODOM])
    native = via_rclpy[topics.ODOM][0][1]
    assert native.__msgtype__ == "nav_msgs/msg/Odometry"        # rosbags' dataclass of the bag's definition
    bag.write_bag(tmp_path / "b", [(topics.ODOM, 1_500_000_000, native)])
    again = bag.read_bag(tmp_path / "b", [topics.ODOM], decode="raw")[topics.ODOM]
    # the same message (rclpy leaves CDR padding bytes uninitialised: compare fields, not bytes)
    assert [t for t, _ in again] == [1_500_000_000]
    assert deserialize_message(again[0][1], Odometry) == rclpy_odom


def _one_message_bag(path, msg):
    bag.write_bag(path, [(topics.ODOM, 1_500_000_000, msg)])
    return path


@pytest.mark.parametrize("storage", bag.STORAGES)
def test_bag_info_is_read_once_per_bag_and_again_when_its_files_change(tmp_path, monkeypatch, storage):
    """The metadata is kept while the bag's files are unchanged; a bag rewritten at the same path
    is read again (its topics and counts are the new ones), and a caller's dicts are its own."""
    odom = ros_codec.odometry(1.5, [1.0, 2.0, 0.3], [0, 0, 0.6, 0.8], [0.5, 0, 0], [0, 0, 0.1])
    path = tmp_path / "b"
    bag.write_bag(path, [(topics.ODOM, 1_000_000_000, rec.serialized(odom))], storage=storage)
    reads = []
    real = bag._read_info
    monkeypatch.setattr(bag, "_read_info", lambda p: reads.append(p) or real(p))
    first = bag.bag_info(path)
    first.topics.clear()                                   # the caller's copy
    assert bag.bag_info(path).topics["/odom"].count == 1 and len(reads) == 1
    shutil.rmtree(path)
    bag.write_bag(path, [(topics.ODOM, 1_000_000_000 + k, rec.serialized(odom)) for k in range(3)]
                  + [(topics.GROUND_TRUTH_ODOM, 2_000_000_000, rec.serialized(odom))], storage=storage)
    again = bag.bag_info(path)
    assert len(reads) == 2 and again.topics["/odom"].count == 3 and "/ground_truth/odom" in again.topics
