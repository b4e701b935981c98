"""mujoco_bridge_node in process: one Context, SingleThreadedExecutor, lockstep sim time."""

import math
import time

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Odometry
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from visualization_msgs.msg import MarkerArray

from legged_density_planner.ros import params, codec as ros_codec, topics
from legged_density_planner.common import robot
from legged_density_planner.ros.qos import LATCHED, RELIABLE
from mujoco_bridge.bridge_node import MujocoBridgeNode
from ros_helpers import Recorder, StandCommander, spin_until


def make_bridge(executor, **overrides):
    """The bridge for an external controller; on ground truth (/odom too) unless told otherwise."""
    overrides = {"state_source": "ground_truth", **overrides}
    node = MujocoBridgeNode(context=executor.context,
                            parameter_overrides=[Parameter(k, value=v) for k, v in overrides.items()])
    executor.add_node(node)
    return node


def make_recorder(executor, keep_all=()):
    rec = Recorder(executor.context, [
        (topics.ODOM, Odometry, RELIABLE),
        (topics.BRIDGE_STATUS, DiagnosticArray, RELIABLE),
        (topics.FOOT_CONTACTS, JointState, RELIABLE),
        (topics.OBSTACLE_MARKERS, MarkerArray, LATCHED),
    ], keep_all=keep_all)
    executor.add_node(rec)
    return rec


def test_stands_for_five_seconds_through_ros(executor):
    bridge = make_bridge(executor, scenario="paper_two_obstacles")
    commander = StandCommander(executor.context, parameter_overrides=[
        Parameter("use_sim_time", value=True)])
    executor.add_node(commander)
    rec = make_recorder(executor, keep_all=(topics.ODOM,))
    spin_until(executor, lambda: bridge.sim.time >= 5.0, timeout=120)
    nominal, _ = robot.nominal_stand()
    odoms = rec.all[topics.ODOM]
    settled = [ros_codec.odometry_arrays(m)[0][2] for m in odoms
               if ros_codec.from_time(m.header.stamp) >= 0.5]
    assert len(settled) > 4.4 / bridge.sim.settings.control_dt    # every tick from 0.5 s to 5 s
    assert max(abs(z - nominal) for z in settled) < 0.02
    # the commander's clock is the bridge's sim clock
    assert abs(commander.get_clock().now().nanoseconds * 1e-9 - bridge.sim.time) < 0.05
    bridge.publish_status()
    spin_until(executor, lambda: topics.BRIDGE_STATUS in rec.last)
    spin_until(executor, lambda: ros_codec.status_values(rec.last[topics.BRIDGE_STATUS])["physics_steps"]
               != "0")
    values = ros_codec.status_values(rec.last[topics.BRIDGE_STATUS])
    assert values["falls"] == "0" and values["fallen"] == "False"
    assert values["clipped_steps"] == "0" and values["rejected_commands"] == "0"
    contact, force = ros_codec.foot_contact_arrays(rec.last[topics.FOOT_CONTACTS])
    assert contact.all() and force[:, 2].sum() == pytest.approx(bridge.sim.mass * 9.81, rel=0.02)
    markers = rec.last[topics.OBSTACLE_MARKERS].markers
    assert [m.pose.position.x for m in markers[1:]] == [3.0, 7.0]


def _run_lockstep(executor, seconds):
    bridge = make_bridge(executor)
    executor.add_node(StandCommander(executor.context))
    spin_until(executor, lambda: bridge.sim.time >= seconds, timeout=60)
    state = np.concatenate([bridge.sim.data.qpos, bridge.sim.data.qvel])
    for node in list(executor.get_nodes()):
        executor.remove_node(node)
        node.destroy_node()
    return state, bridge.sim.time


def test_lockstep_runs_are_identical(executor):
    first, t1 = _run_lockstep(executor, 1.0)
    second, t2 = _run_lockstep(executor, 1.0)
    assert t1 == t2
    np.testing.assert_allclose(first, second, atol=1e-9, rtol=0)


def test_silent_controller_leads_to_damping_mode(executor):
    """The controller goes silent at 0.5 s: the bridge waits lockstep_timeout (wall), says so,
    free-runs, and its motors damp once the last command is command_timeout old. A loaded
    machine may stall the controller long enough for an earlier timeout: that is allowed,
    a free run that leaves the robot stepping on without damping is not."""
    bridge = make_bridge(executor, lockstep_timeout=0.2, command_timeout=0.05)
    executor.add_node(StandCommander(executor.context, silent_after=0.5))
    rec = make_recorder(executor)
    spin_until(executor, lambda: bridge.sim.time >= 0.5)
    spin_until(executor, lambda: bridge.sim.damping_mode, timeout=10)
    assert bridge.counters["lockstep_timeouts"] >= 1
    assert bridge.sim.counters["command_timeouts"] == 1
    assert 0.5 + 0.05 - 0.004 <= bridge.sim.time < 0.5 + 0.05 + 0.01   # damping came with the timeout
    bridge.publish_status()
    spin_until(executor, lambda: topics.BRIDGE_STATUS in rec.last
               and rec.last[topics.BRIDGE_STATUS].status[0].message.startswith("damping"))
    assert rec.last[topics.BRIDGE_STATUS].status[0].level == ros_codec.LEVELS["WARN"]
    # free-running follows the wall clock (at 1/25 of it, a 3 s free run took 75 s of wall time)
    wall0, sim0 = time.monotonic(), bridge.sim.time
    spin_until(executor, lambda: time.monotonic() - wall0 >= 1.0, timeout=10)
    assert bridge.sim.time - sim0 > 0.15, (bridge.sim.time - sim0, bridge.pacer.dropped_ticks)
    spin_until(executor, lambda: bridge.sim.lowered, timeout=30)    # and the damping mode lays it down
    assert not bridge.sim.fallen


def test_nan_command_is_rejected_counted_and_last_good_kept(executor):
    def corrupt(t):
        if 0.3 <= t < 0.32:
            bad = ros_codec.joint_command(t, [math.nan] * 12, [0.0] * 12, [0.0] * 12)
            return bad
        return None

    bridge = make_bridge(executor)
    executor.add_node(StandCommander(executor.context, corrupt=corrupt))
    spin_until(executor, lambda: bridge.sim.time >= 1.0)
    assert bridge.sim.counters["rejected_commands"] == round(0.02 / bridge.sim.settings.control_dt)  # 20 ms
    assert "not finite" in bridge.last_reject_reason and "FL_hip_joint" in bridge.last_reject_reason
    nominal, _ = robot.nominal_stand()
    assert abs(bridge.sim.state().base_pos[2] - nominal) < 0.02
    assert not bridge.sim.damping_mode


def test_drop_with_zero_gains_is_detected_as_a_fall(executor):
    bridge = make_bridge(executor, kp=[0.0], kd=[0.0], damping_kd=0.0)
    executor.add_node(StandCommander(executor.context, kp=0.0, kd=0.0, feedforward=False))
    rec = make_recorder(executor)
    spin_until(executor, lambda: bridge.sim.fallen, timeout=60)
    assert bridge.sim.counters["falls"] == 1
    spin_until(executor, lambda: topics.BRIDGE_STATUS in rec.last
               and rec.last[topics.BRIDGE_STATUS].status[0].message == "fallen", timeout=10)
    assert rec.last[topics.BRIDGE_STATUS].status[0].level == ros_codec.LEVELS["ERROR"]


def test_bad_parameters_are_refused_naming_parameter_and_value(executor):
    with pytest.raises(Exception, match="control_rate"):
        make_bridge(executor, control_rate=5.0)
    with pytest.raises(params.ParameterError, match="mode"):
        make_bridge(executor, mode="fast")
    with pytest.raises(params.ParameterError, match="no_such_world"):
        make_bridge(executor, scenario="no_such_world")
    bridge = make_bridge(executor)
    result = bridge.set_parameters([Parameter("kp", value=[1.0, 2.0])])[0]
    assert not result.successful and "kp" in result.reason and "[1.0, 2.0]" in result.reason
    np.testing.assert_allclose(bridge.sim.kp, 40.0)
    result = bridge.set_parameters([Parameter("damping_kd", value=-1.0)])[0]
    assert not result.successful and "damping_kd" in result.reason
    assert bridge.set_parameters([Parameter("kp", value=[50.0, 60.0, 70.0])])[0].successful
    np.testing.assert_allclose(bridge.sim.kp[:3], [50.0, 60.0, 70.0])


@pytest.mark.serial      # realtime: the machine to itself, after the parallel phase
def test_realtime_mode_never_runs_ahead_of_the_wall_clock(executor):
    """Realtime with an external controller: physics steps only on commands it has (or holds
    within late_command_hold), never ahead of the wall clock; how close it keeps up depends
    on the machine, so only progress is asserted."""
    bridge = make_bridge(executor, mode="realtime")
    executor.add_node(StandCommander(executor.context))
    t0 = time.monotonic()
    spin_until(executor, lambda: bridge.got_first_command, timeout=30)
    started = time.monotonic()
    spin_until(executor, lambda: time.monotonic() - t0 > 1.5, timeout=10)
    assert 0.0 < bridge.sim.time <= time.monotonic() - started + bridge.sim.settings.control_dt
    assert bridge.sim.counters["command_timeouts"] == 0 or bridge.counters["held_ticks"] > 0
    assert not bridge.sim.fallen


def test_latest_message_decodes_only_the_newest(executor):
    """ros_codec.LatestMessage (planner, body planner, supervisor): the newest /odom, taken
    without any executor spinning its subscription, and nothing twice."""
    from rclpy.node import Node

    node = Node("latest_probe", context=executor.context)
    latest = ros_codec.LatestMessage(node, Odometry, topics.ODOM, RELIABLE)
    assert latest.take() is None
    pub = node.create_publisher(Odometry, topics.ODOM, RELIABLE)
    deadline = time.monotonic() + 10
    while pub.get_subscription_count() == 0:
        assert time.monotonic() < deadline
        time.sleep(0.01)
    for t in (0.1, 0.2, 0.3):
        pub.publish(ros_codec.odometry(t, [t, 0, 0.3], [0, 0, 0, 1], [0, 0, 0], [0, 0, 0]))
    seen = []
    while not seen or seen[-1] < 0.3:
        assert time.monotonic() < deadline
        msg = latest.take()
        if msg is not None:
            seen.append(msg.pose.pose.position.x)
    assert seen == sorted(set(seen)) and len(seen) <= 3      # in order, each at most once
    assert latest.take() is None
    assert "_latest_probe_odom" in node.get_node_names()     # the hidden helper node
    latest.destroy()
    node.destroy_node()


def test_clock_waits_for_the_named_nodes_then_starts(executor):
    """start_after_nodes: the clock stays at t = 0 (commands coming in) until the named node
    is matched on every state topic, so that a late recorder still gets tick 0 on."""
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import Imu

    bridge = make_bridge(executor, start_after_nodes=["test_recorder"], start_timeout=60.0)
    executor.add_node(StandCommander(executor.context))
    t0 = time.monotonic()
    spin_until(executor, lambda: time.monotonic() - t0 > 0.5)
    assert bridge.sim.time == 0.0 and bridge.got_first_command and not bridge.started
    rec = Recorder(executor.context, [(topics.ODOM, Odometry, RELIABLE), (topics.JOINT_STATES, JointState, RELIABLE),
                                      (topics.FOOT_CONTACTS, JointState, RELIABLE), (topics.CLOCK, Clock, RELIABLE),
                                      (topics.IMU, Imu, RELIABLE)],
                   keep_all=(topics.ODOM,))
    executor.add_node(rec)
    spin_until(executor, lambda: bridge.sim.time >= 0.2, timeout=30)
    stamps = [ros_codec.from_time(m.header.stamp) for m in rec.all[topics.ODOM]]
    assert stamps[0] == 0.0
    ticks = [round(s / bridge.sim.settings.control_dt) for s in stamps if s > 0]
    assert ticks == list(range(1, len(ticks) + 1))      # every tick from the first on


@pytest.mark.parametrize("topic", [topics.CLOCK, topics.GROUND_TRUTH_ODOM])
def test_clock_waits_for_the_named_nodes_on_any_state_topic(executor, topic):
    """start_after_any: the clock stays at t = 0 until the named node is matched on one state
    topic (/clock: a stage process that polls its state through a helper node; the truth: the
    supervisor's reader), then starts; the node hears that topic from t = 0 on."""
    from rosgraph_msgs.msg import Clock

    bridge = make_bridge(executor, start_after_any=["test_reader"], start_timeout=60.0)
    executor.add_node(StandCommander(executor.context))
    t0 = time.monotonic()
    spin_until(executor, lambda: time.monotonic() - t0 > 0.5)
    assert bridge.sim.time == 0.0 and bridge.got_first_command and not bridge.started
    msg_type = Clock if topic == topics.CLOCK else Odometry
    reader = Recorder(executor.context, [(topic, msg_type, RELIABLE)], keep_all=(topic,), node_name="test_reader")
    executor.add_node(reader)
    spin_until(executor, lambda: bridge.sim.time >= 0.2, timeout=30)
    assert bridge.started
    heard = [ros_codec.from_time(m.clock if topic == topics.CLOCK else m.header.stamp) for m in reader.all[topic]]
    assert heard[0] == 0.0 and heard[-1] > 0.1


def test_the_graph_is_looked_at_at_most_50_times_a_second_before_the_start(executor, monkeypatch):
    """Before the clock starts, the realtime loop asks whether it may start at every tick
    (500 Hz); each answer queried the graph for every state topic (about a ms of CPU each),
    taken from the processes still starting beside it. At most one look per GRAPH_POLL_PERIOD."""
    from mujoco_bridge.bridge_node import GRAPH_POLL_PERIOD

    bridge = make_bridge(executor, start_after_nodes=["nobody_at_all"], start_timeout=60.0)
    looks = []
    query = bridge.get_subscriptions_info_by_topic
    monkeypatch.setattr(bridge, "get_subscriptions_info_by_topic", lambda topic: looks.append(topic) or query(topic))
    t0 = time.monotonic()
    while time.monotonic() - t0 < 0.2:
        assert not bridge._ready_to_start()
    state_topics = len(bridge._state_pubs)
    assert state_topics <= len(looks) <= state_topics * (0.2 / GRAPH_POLL_PERIOD + 2)
    assert set(looks) == {pub.topic_name for pub in bridge._state_pubs}


def test_clock_starts_anyway_after_start_timeout(executor):
    bridge = make_bridge(executor, start_after_nodes=["nobody_at_all"], start_timeout=0.3)
    executor.add_node(StandCommander(executor.context))
    t0 = time.monotonic()
    spin_until(executor, lambda: bridge.sim.time >= 0.1, timeout=30)
    assert time.monotonic() - t0 >= 0.3 and bridge.started


def test_a_clock_that_starts_later_than_lockstep_timeout_does_not_free_run(executor):
    """The clock waits 1 s for a node (start_timeout) with commands coming in; lockstep_timeout
    is 0.3 s. Once it starts, the loop steps in lockstep: no free run, no damping (a watchdog
    counted from the node's creation free-ran at once and damped the robot down)."""
    bridge = make_bridge(executor, start_after_nodes=["nobody_at_all"], start_timeout=1.0, lockstep_timeout=0.3,
                         command_timeout=0.05)
    executor.add_node(StandCommander(executor.context))
    spin_until(executor, lambda: bridge.sim.time >= 0.3, timeout=30)
    assert bridge.started and bridge.counters["lockstep_timeouts"] == 0, bridge.counters
    assert not bridge.sim.damping_mode and bridge.sim.counters["command_timeouts"] == 0


def test_on_the_estimate_the_bridge_publishes_sensors_and_truth_but_no_odom(executor):
    """state_source estimated (the default) for an external controller: /imu, /joint_states,
    /foot_contacts and /ground_truth/odom every tick; /odom is the estimator's to publish."""
    from sensor_msgs.msg import Imu

    bridge = make_bridge(executor, state_source="estimated")
    executor.add_node(StandCommander(executor.context))
    rec = Recorder(executor.context, [(topics.ODOM, Odometry, RELIABLE), (topics.GROUND_TRUTH_ODOM, Odometry, RELIABLE),
                                      (topics.IMU, Imu, RELIABLE)], keep_all=(topics.GROUND_TRUTH_ODOM, topics.IMU))
    executor.add_node(rec)
    spin_until(executor, lambda: bridge.sim.time >= 0.2, timeout=60)
    assert topics.ODOM not in rec.last
    truth, imu = rec.all[topics.GROUND_TRUTH_ODOM][-1], rec.all[topics.IMU][-1]
    assert truth.header.stamp == imu.header.stamp and imu.header.frame_id == "imu"
    q = imu.orientation
    pos, quat, _, _ = ros_codec.odometry_arrays(truth)
    assert abs(abs(q.x * quat[0] + q.y * quat[1] + q.z * quat[2] + q.w * quat[3]) - 1.0) < 1e-3
    assert imu.linear_acceleration.z > 5.0 and imu.angular_velocity_covariance[0] > 0.0
