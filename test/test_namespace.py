"""Several robots on one domain: the stack under a ROS namespace (legged-nav run --namespace).

Names resolve under the namespace, a namespaced node pair talks (its /clock included) and
does not hear another namespace, a bad namespace is refused naming it, a bag recorded
under a namespace keeps its fully qualified names and is read and reported by the
stack's names; and, slow, two multi-process runs on one domain at once each reach their goal."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import rclpy
from nav_msgs.msg import Odometry
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock

from legged_density_planner.ros import codec as ros_codec, topics
from legged_density_planner.ros.qos import RELIABLE
from legged_density_planner.stack import bag, cli, isolation, playback, recorder as rec, report, transforms as tf
from legged_density_planner.stack.bringup import RunOptions, checked_namespace, namespace_ros_args
from ros_helpers import spin_until
from stack_helpers import WALK_TEMPLATE

DATA = Path(__file__).resolve().parent / "data"
REFERENCE = DATA / "reference_run"
LEGGED_NAV = Path(sys.executable).parent / "legged-nav"


def test_names_resolve_in_a_namespace():
    assert topics.resolve(topics.ODOM) == "/odom"
    assert topics.resolve(topics.GROUND_TRUTH_ODOM, "/robot1") == "/robot1/ground_truth/odom"
    assert topics.resolve("/parameter_events", "/robot1") == "/parameter_events"     # absolute stays
    assert checked_namespace("robot1") == checked_namespace("/robot1") == "/robot1"
    assert checked_namespace("") == checked_namespace("/") == "/"
    assert namespace_ros_args("/") == []
    assert namespace_ros_args("/a/b") == ["-r", "__ns:=/a/b", "-r", "/clock:=/a/b/clock"]


@pytest.mark.parametrize("bad", ["robot 1", "/1robot", "robot1/", "a//b", "r-1"])
def test_a_bad_namespace_is_refused_naming_it(bad, tmp_path, capsys):
    with pytest.raises(ValueError, match=f"namespace {bad!r} is not a valid ROS namespace"):
        RunOptions(scenario="open_field", out=tmp_path, namespace=bad)
    assert cli.main(["run", "open_field", "--out", str(tmp_path), "--namespace", bad]) == 2
    assert f"namespace {bad!r}" in capsys.readouterr().err


@pytest.fixture
def namespaced_context():
    """A Context whose nodes are under /robot1, their /clock too (as the bringup makes it)."""
    context = Context()
    rclpy.init(context=context, args=["--ros-args", *namespace_ros_args("/robot1")])
    executor = SingleThreadedExecutor(context=context)
    yield context, executor
    executor.shutdown()
    rclpy.shutdown(context=context)


def test_a_namespaced_node_pair_talks_on_its_own_clock_and_not_to_another_namespace(namespaced_context):
    context, executor = namespaced_context
    bridge = Node("mujoco_bridge", context=context)
    # another robot's bridge (its own arguments: the Context's __ns remap would win over namespace=)
    other = Node("mujoco_bridge", namespace="/robot2", context=context, use_global_arguments=False)
    planner = Node("density_planner", context=context, parameter_overrides=[Parameter("use_sim_time", value=True)])
    for node in (bridge, other, planner):
        executor.add_node(node)
    got = []
    planner.create_subscription(Odometry, topics.ODOM, lambda m: got.append(m.header.stamp.sec), RELIABLE)
    status = planner.create_publisher(Clock, "~/status", RELIABLE)
    clock = bridge.create_publisher(Clock, topics.CLOCK, RELIABLE)
    odom = bridge.create_publisher(Odometry, topics.ODOM, RELIABLE)
    clock2 = other.create_publisher(Clock, topics.CLOCK, RELIABLE)
    odom2 = other.create_publisher(Odometry, topics.ODOM, RELIABLE)
    assert (bridge.get_namespace(), clock.topic_name, odom.topic_name) == ("/robot1", "/robot1/clock", "/robot1/odom")
    assert (clock2.topic_name, odom2.topic_name) == ("/robot2/clock", "/robot2/odom")
    assert status.topic_name == "/robot1/density_planner/status"             # private names still work
    spin_until(executor, lambda: odom.get_subscription_count() == 1)
    assert odom2.get_subscription_count() == 0
    for k in range(5):
        clock.publish(Clock(clock=ros_codec.to_time(1.0 + k)))
        clock2.publish(Clock(clock=ros_codec.to_time(100.0 + k)))
        odom.publish(ros_codec.odometry(1.0 + k, [0, 0, 0.3], [0, 0, 0, 1], [0, 0, 0], [0, 0, 0]))
        odom2.publish(ros_codec.odometry(100.0 + k, [0, 0, 0.3], [0, 0, 0, 1], [0, 0, 0], [0, 0, 0]))
        executor.spin_once(timeout_sec=0.05)
    spin_until(executor, lambda: len(got) == 5 and planner.get_clock().now().nanoseconds == 5_000_000_000)
    assert got == [1, 2, 3, 4, 5]      # its own robot's messages only, and its own robot's /clock


def _namespaced_copy(src, dst, namespace, custom_data: bool = True):
    """The bag ``src`` (recorded in the root namespace) as if recorded under ``namespace``."""
    info = bag.bag_info(src)
    rows = ((name[1:] if custom_data else topics.resolve(name[1:], namespace), stamp,
             bag.Serialized(info.topics[name].msgtype, raw))
            for stamp, name, raw in bag.iter_raw(src))
    latched = {t for t, ti in info.topics.items() if playback.is_latched(ti.offered_qos)}
    return bag.write_bag(dst, rows, namespace=namespace if custom_data else "/",
                         latched={t[1:] if custom_data else topics.resolve(t[1:], namespace) for t in latched})


@pytest.mark.parametrize("custom_data", [True, False], ids=["custom_data", "detected"])
def test_a_bag_recorded_under_a_namespace_is_read_and_reported_by_the_stack_names(tmp_path, custom_data):
    namespaced = tmp_path / "bag"
    counts = _namespaced_copy(REFERENCE, namespaced, "/robot1", custom_data)
    info = bag.bag_info(namespaced)
    assert "/robot1/odom" in counts and "/odom" not in info.topics
    assert (bag.NAMESPACE_KEY in info.custom_data) == custom_data
    assert bag.bag_namespace(info) == "/robot1"
    assert bag.bag_namespace(bag.bag_info(REFERENCE)) == "/"
    ours = bag.read_bag(namespaced, [topics.ODOM, topics.CLOCK], decode="raw")
    theirs = bag.read_bag(REFERENCE, [topics.ODOM, topics.CLOCK], decode="raw")
    assert ours == theirs and len(ours[topics.ODOM]) > 100
    assert playback.select(info, playback.PlaybackOptions()).clock_topic == "/robot1/clock"
    assert playback.select(info, playback.PlaybackOptions(clock_rate=50.0)).clock_topic == "/robot1/clock"

    out = tmp_path / "report"
    assert cli.main(["report", str(namespaced), "--out", str(out), "--scenario",
                     str(DATA / "reference_scenario.yaml"), "--no-plots"]) == 0      # the metrics compared
    assert not list(out.glob("*.png"))
    got = json.loads((out / "summary.json").read_text())
    want = report.write_report(REFERENCE, tmp_path / "reference", scenario=str(DATA / "reference_scenario.yaml"),
                               plots=False)
    assert got["namespace"] == "/robot1" and want["namespace"] == "/"
    for key in ("reached_goal", "final_distance_m", "min_clearance_m", "fell", "sim_time_s", "tracking_rms_m",
                "timings", "estimation", "obstacle_contacts"):
        assert got[key] == want[key], key
    assert got["message_counts"]["/robot1/odom"] == want["message_counts"]["/odom"]
    # without --scenario (and without the custom data's scenario) the world comes from its markers
    world, _, source = report.bag_world(namespaced)
    assert source == "/robot1/planner/markers and /robot1/goal_pose" and len(world.obstacles) == 1


def test_a_namespaced_bag_feeds_a_node_as_the_same_bag_in_the_root_namespace(tmp_path):
    """regression.feed_node reads the stack's names in the bag's namespace; the node under
    test (root namespace) gets them on its usual names and reproduces the recorded output."""
    from body_planner.body_planner_node import BodyPlannerNode
    from legged_density_planner.stack import regression

    namespaced = tmp_path / "bag"
    _namespaced_copy(REFERENCE, namespaced, "/robot1")
    until = 2.0
    out = regression.feed_node(namespaced, lambda ctx: BodyPlannerNode(context=ctx), inputs=[topics.PLAN],
                               before_clock=[topics.ODOM], outputs=[topics.BODY_REFERENCE], until=until)
    recorded = [raw for _, raw in bag.read_bag(namespaced, [topics.BODY_REFERENCE], decode="raw")[topics.BODY_REFERENCE]
                if regression.header_stamp(raw) <= until + 1e-9]
    worst = regression.compare(topics.BODY_REFERENCE, "trajectory_msgs/msg/MultiDOFJointTrajectory", recorded,
                               [raw for _, raw in out[topics.BODY_REFERENCE]])
    # the recorded run's tolerance for another CPU (test_regression.BODY_TOLERANCE)
    assert worst.compared == len(recorded) > 10 and worst.value <= 1e-9, worst


def test_the_recorder_under_a_namespace_records_fully_qualified_names(namespaced_context, tmp_path):
    context, executor = namespaced_context
    specs = [rec.TopicSpec(topics.CLOCK, Clock, RELIABLE), rec.TopicSpec(topics.ODOM, Odometry, RELIABLE)]
    recorder = rec.BagRecorder(tmp_path / "bag", specs, context=context)
    bridge = Node("mujoco_bridge", context=context)
    executor.add_node(recorder)
    executor.add_node(bridge)
    clock = bridge.create_publisher(Clock, topics.CLOCK, RELIABLE)
    odom = bridge.create_publisher(Odometry, topics.ODOM, RELIABLE)
    # /robot1/clock: the recorder's subscription and its TimeSource's (/clock, remapped)
    spin_until(executor, lambda: odom.get_subscription_count() == 1 and clock.get_subscription_count() == 2)
    clock.publish(Clock(clock=ros_codec.to_time(0.5)))
    odom.publish(ros_codec.odometry(0.5, [1, 2, 0.3], [0, 0, 0, 1], [0, 0, 0], [0, 0, 0]))
    spin_until(executor, lambda: recorder.counts["/robot1/clock"] == recorder.counts["/robot1/odom"] == 1)
    executor.remove_node(recorder)
    recorder.destroy_node()
    bridge.destroy_node()
    info = bag.bag_info(tmp_path / "bag")
    # and the transforms and the model made from the state, under the namespace too (frames unprefixed)
    derived = {"/robot1/tf", "/robot1/tf_static", "/robot1/robot_description"}
    assert set(info.topics) == {"/robot1/clock", "/robot1/odom"} | derived == set(recorder.counts)
    (stamp, raw), = bag.read_bag(tmp_path / "bag", ["/robot1/tf"], decode="raw")["/robot1/tf"]
    (_, base), = tf.decode_tf(raw)
    assert stamp == 500_000_000 and (base.parent, base.child) == ("odom", "base") and base.translation[1] == 2.0
    assert info.custom_data[bag.NAMESPACE_KEY] == "/robot1"
    base = bag.base_trajectory(tmp_path / "bag")
    assert (base.t[0], base.x[0], base.y[0]) == (0.5, 1.0, 2.0)




# Sim: two 1 m walks to their goals (WALK_TEMPLATE), at once, on one domain, one of them multi-process.
@pytest.mark.slow
def test_two_namespaced_runs_on_one_domain_each_reach_their_own_goal(tmp_path):
    """Two runs on the same ROS domain (discovery LOCALHOST: each hears the other's graph),
    robot1 in one process and robot2 with --processes (its six processes, and its control
    loop's params file by fully qualified node names), started together with goals at right
    angles. A run whose planner took the other's /goal_pose, or whose loop took the other's
    /clock or commands, would walk off or fall. robot2's bag is recorded (by the recorder
    process, under its namespace) and reported. (Both runs were --processes until
    2026-12-21: twelve processes on two cores, the suite's slowest test.)"""
    lease = isolation.DomainLease()            # a domain nothing else on this machine uses
    env = {k: v for k, v in os.environ.items() if k not in (isolation.DISCOVERY, isolation.DOMAIN)}
    procs = []
    try:
        # robot1's one process on the shared domain: --visible, with the domain in its environment
        shared = dict(env, **{isolation.DISCOVERY: "LOCALHOST", isolation.DOMAIN: str(lease.domain)})
        for name, gx, gy, args, run_env in (("robot1", 1.0, 0.0, ["--no-bag", "--visible"], shared),
                                            ("robot2", 0.0, 1.0, ["--no-plots", "--processes", "--domain-id",
                                                                  str(lease.domain)], env)):
            world = tmp_path / f"{name}.yaml"
            world.write_text(WALK_TEMPLATE.format(name=name, gx=gx, gy=gy))
            procs.append(subprocess.Popen(
                [str(LEGGED_NAV), "run", str(world), "--out", str(tmp_path / name), "--namespace", name] + args,
                env=run_env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True))
        outputs = [p.communicate(timeout=1200)[0] for p in procs]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
        lease.release()
    for name, goal, proc, out in zip(("robot1", "robot2"), ([1.0, 0.0], [0.0, 1.0]), procs, outputs):
        assert proc.returncode == 0, out[-3000:]
        assert f"namespace /{name}" in out
        summary = json.loads((tmp_path / name / "summary.json").read_text())
        assert summary["goal"] == goal and summary["reached_goal"] and not summary["fell"], summary
        assert summary["ros"] == {"discovery": "LOCALHOST", "domain_id": lease.domain, "namespace": f"/{name}"}
    # robot2's control loop's params file (sections by fully qualified node name) reached its bridge
    assert "scenario robot2" in (tmp_path / "robot2" / "logs" / "control_loop.log").read_text()
    assert not list((tmp_path / "robot2").glob("*.png"))             # --no-plots: the bag, no plots
    assert "outputs in" in outputs[1] and ": summary.json, bag/\n" in outputs[1]
    info = bag.bag_info(tmp_path / "robot2" / "bag")
    assert info.custom_data[bag.NAMESPACE_KEY] == "/robot2"
    assert all(t.startswith("/robot2/") for t in info.topics), sorted(info.topics)
    assert info.topics["/robot2/odom"].count > 100 and info.topics["/robot2/clock"].count > 100
    reported = report.write_report(tmp_path / "robot2" / "bag", tmp_path / "robot2_report")
    assert reported["reached_goal"] and reported["goal"] == [0.0, 1.0] and reported["namespace"] == "/robot2"
    assert len(reported["plots"]) == 3       # a namespaced bag is plotted (its topics under /robot2)
