"""legged-nav replay (stack.player, stack.playback): the committed reference run and small
synthetic bags played into in-process subscribers, the controls through the player's
services, bad bags, Ctrl-C, and a replay heard by a node in another process."""

import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import Parameter as ParameterMsg, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from std_srvs.srv import Trigger
from visualization_msgs.msg import MarkerArray

from legged_density_planner.ros import codec as ros_codec
from legged_density_planner.stack import bag, playback, recorder
from legged_density_planner.stack.player import BagPlayer
from ros_helpers import fully_qualified_topics

topics = fully_qualified_topics()    # the bag's names of the stack's topics (root namespace)

REFERENCE = Path(__file__).resolve().parent / "data" / "reference_run"
DEEP = QoSProfile(depth=100000, reliability=ReliabilityPolicy.RELIABLE)
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
LEGGED_NAV = Path(sys.executable).parent / "legged-nav"


class Listener(Node):
    """Keeps every message of some topics, raw, with the node's (sim) time at receipt."""

    def __init__(self, context, subscriptions, name="listener", **kwargs):
        super().__init__(name, context=context, **kwargs)
        self.got = {t: [] for t, _, _ in subscriptions}
        for topic, cls, qos in subscriptions:
            self.create_subscription(cls, topic, self._make(topic), qos, raw=True)

    def _make(self, topic):
        def callback(raw):
            self.got[topic].append(bytes(raw))
        return callback


def _odom_bag(path, n=50, dt=0.01, storage="mcap", extra=()):
    rows = [(topics.ODOM, round(k * dt * 1e9),
             recorder.serialized(ros_codec.odometry(k * dt, [k * 0.01, 0, 0.3], [0, 0, 0, 1], [0, 0, 0], [0, 0, 0])))
            for k in range(n)]
    bag.write_bag(path, rows + list(extra), storage=storage)
    return path


def _spin_until(executor, predicate, timeout=30.0):
    deadline = time.monotonic() + timeout
    while not predicate() and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.01)


def _quiet(**kw):
    return playback.PlaybackOptions(progress_period=0.0, **kw)


def _play(executor, player, matched=()):
    """Play once every topic of ``matched`` has a subscriber (discovery is asynchronous, and a
    player, like ros2 bag play, starts at once)."""
    executor.add_node(player)
    deadline = time.monotonic() + 10.0
    while not all(player.publishers_by_topic[t].get_subscription_count() for t in matched):
        assert time.monotonic() < deadline, f"no subscriber matched on {matched}"
        executor.spin_once(timeout_sec=0.02)
    player.play(executor)


# ---- the pure part ------------------------------------------------------------------------
def test_time_map_pauses_resumes_and_changes_rate():
    tm = playback.TimeMap(bag_ns=1_000_000_000, wall=10.0, rate=2.0)
    assert tm.due(3_000_000_000) == pytest.approx(11.0)            # 2 s of bag at rate 2
    assert tm.bag_now(10.5) == 2_000_000_000
    tm.pause(10.5)
    assert tm.bag_now(99.0) == 2_000_000_000 and tm.due(3_000_000_000) == float("inf")
    tm.resume(20.0)
    assert tm.due(3_000_000_000) == pytest.approx(20.5)
    tm.set_rate(0.5, 20.0)
    assert tm.due(3_000_000_000) == pytest.approx(22.0)
    with pytest.raises(ValueError, match="rate"):
        tm.set_rate(0.0, 21.0)


def test_selection_of_topics_remaps_and_the_clock():
    info = bag.bag_info(REFERENCE)
    opts = _quiet(topics=(topics.ODOM, topics.CLOCK, "/nope"), remap=(playback.parse_remap("odom:=/robot/odom"),))
    sel = playback.select(info, opts)
    assert [(p.topic, p.name) for p in sel.played] == [(topics.CLOCK, topics.CLOCK), (topics.ODOM, "/robot/odom")]
    assert sel.clock == "bag" and ("/nope", "not in the bag") in sel.skipped
    sel = playback.select(info, _quiet(exclude=(topics.CLOCK,)))
    assert sel.clock == "none" and (topics.CLOCK, "excluded") in sel.skipped
    sel = playback.select(info, _quiet(clock_rate=25.0))
    assert sel.clock == "generated" and sel.clock_rate == 25.0
    assert all(p.topic != topics.CLOCK for p in sel.played)
    sel = playback.select(info, _quiet(), known_type=lambda t: t != "nav_msgs/msg/Odometry")
    assert (topics.ODOM, "unknown message type nav_msgs/msg/Odometry") in sel.skipped
    with pytest.raises(ValueError, match="FROM:=TO"):
        playback.parse_remap("/a=/b")
    with pytest.raises(ValueError, match="rate"):
        _quiet(rate=-1.0)
    with pytest.raises(ValueError, match="rate"):
        _quiet(rate=5000.0)             # beyond the player's rate parameter range
    with pytest.raises(ValueError, match="start_offset"):
        _quiet(start_offset=float("nan"))
    assert playback.is_latched(info.topics[topics.PLANNER_MARKERS].offered_qos)
    assert not playback.is_latched(info.topics[topics.ODOM].offered_qos)


def test_progress_line():
    line = playback.progress_line(1_500_000_000, 1_000_000_000, 3_000_000_000, 2.0, True)
    assert line == "bag time    0.500 s / 2.000 s ( 25.0 %)  rate 2.00  paused"


# ---- in process ---------------------------------------------------------------------------
def test_the_reference_run_replays_byte_for_byte_with_its_clock_and_latched_topics(executor):
    recorded = bag.read_bag(REFERENCE, [topics.ODOM, topics.CLOCK], decode="raw")
    listener = Listener(executor.context, [(topics.ODOM, Odometry, DEEP), (topics.CLOCK, Clock, DEEP)],
                        parameter_overrides=[], name="early")
    executor.add_node(listener)
    player = BagPlayer(REFERENCE, _quiet(rate=4.0, topics=(topics.ODOM, topics.CLOCK, topics.PLANNER_MARKERS)),
                       context=executor.context, log=lambda s: None)
    _play(executor, player, matched=(topics.ODOM, topics.CLOCK))
    _spin_until(executor, lambda: len(listener.got[topics.ODOM]) >= len(recorded[topics.ODOM])
                and len(listener.got[topics.CLOCK]) >= len(recorded[topics.CLOCK]))
    assert listener.got[topics.ODOM] == [raw for _, raw in recorded[topics.ODOM]]
    assert listener.got[topics.CLOCK] == [raw for _, raw in recorded[topics.CLOCK]]
    assert player.published[topics.ODOM] == len(recorded[topics.ODOM]) and player.clock_ticks == 0
    late = Listener(executor.context, [(topics.PLANNER_MARKERS, MarkerArray, LATCHED)], name="late_rviz")
    executor.add_node(late)
    deadline = time.monotonic() + 10.0
    while not late.got[topics.PLANNER_MARKERS] and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)
    markers = bag.read_bag(REFERENCE, [topics.PLANNER_MARKERS], decode="raw")[topics.PLANNER_MARKERS]
    assert late.got[topics.PLANNER_MARKERS] == [markers[-1][1]]       # re-latched: a late RViz gets them


def test_start_offset_remap_generated_clock_and_loop(executor, tmp_path):
    path = _odom_bag(tmp_path / "bag", n=50, storage="sqlite3")
    listener = Listener(executor.context, [("/robot/odom", Odometry, DEEP), (topics.CLOCK, Clock, DEEP)])
    executor.add_node(listener)
    opts = _quiet(rate=20.0, start_offset=0.2, loop=True, remap=(("/odom", "/robot/odom"),), clock_rate=50.0)
    player = BagPlayer(path, opts, context=executor.context, log=lambda s: None)
    executor.add_node(player)
    while not (player.publishers_by_topic[topics.ODOM].get_subscription_count()
               and player.clock_pub.get_subscription_count()):
        executor.spin_once(timeout_sec=0.02)
    done = threading.Event()

    def stop_after_two_loops():
        while player.loops < 2 and not done.is_set():
            time.sleep(0.01)
        player.stop()

    watcher = threading.Thread(target=stop_after_two_loops)
    watcher.start()
    try:
        player.play(executor)
    finally:
        done.set()
        watcher.join()
    _spin_until(executor, lambda: len(listener.got["/robot/odom"]) >= 60)
    odom = [ros_codec.from_time(bag.deserialize(r, "nav_msgs/msg/Odometry").header.stamp)
            for r in listener.got["/robot/odom"]]
    assert odom[:30] == pytest.approx([0.2 + 0.01 * k for k in range(30)])       # the offset skips 0 .. 0.19
    assert odom[30:60] == pytest.approx(odom[:30])                                # and the loop starts again there
    clock = [ros_codec.from_time(bag.deserialize(r, "rosgraph_msgs/msg/Clock").clock) for r in listener.got[topics.CLOCK]]
    assert clock[:15] == pytest.approx([0.2 + 0.02 * k for k in range(15)])      # generated at 50 Hz from the offset


def test_pause_play_next_resume_and_rate_through_services(executor, tmp_path):
    path = _odom_bag(tmp_path / "bag", n=20)
    listener = Listener(executor.context, [(topics.ODOM, Odometry, DEEP)])
    player = BagPlayer(path, _quiet(paused=True, clock_rate=None), context=executor.context, log=lambda s: None)
    ctx = executor.context
    play_executor = SingleThreadedExecutor(context=ctx)
    play_executor.add_node(player)
    thread = threading.Thread(target=player.play, args=(play_executor,))
    client_node = Node("operator", context=ctx)
    executor.add_node(listener)
    executor.add_node(client_node)

    def call(srv_type, name, request):
        client = client_node.create_client(srv_type, name)
        assert client.wait_for_service(timeout_sec=10.0), name
        future = client.call_async(request)
        deadline = time.monotonic() + 10.0
        while not future.done() and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.02)
        return future.result()

    def spin_for(seconds):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.02)

    thread.start()
    try:
        spin_for(0.3)
        assert listener.got[topics.ODOM] == []                                  # started paused
        assert call(Trigger, "/bag_player/play_next", Trigger.Request()).success
        spin_for(0.3)
        assert len(listener.got[topics.ODOM]) == 1                              # exactly one message
        assert call(Trigger, "/bag_player/play_next", Trigger.Request()).success
        spin_for(0.3)
        assert len(listener.got[topics.ODOM]) == 2
        value = ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=-2.0)
        result = call(SetParameters, "/bag_player/set_parameters",
                      SetParameters.Request(parameters=[ParameterMsg(name="rate", value=value)]))
        assert not result.results[0].successful                                 # out of range: refused
        value.double_value = 40.0
        result = call(SetParameters, "/bag_player/set_parameters",
                      SetParameters.Request(parameters=[ParameterMsg(name="rate", value=value)]))
        assert result.results[0].successful and player.time.rate == 40.0
        response = call(Trigger, "/bag_player/resume", Trigger.Request())
        assert response.success and response.message == "playing"
        deadline = time.monotonic() + 20.0
        while thread.is_alive() and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.02)
        spin_for(0.1)
        assert len(listener.got[topics.ODOM]) == 20
        assert not player.paused and player.play_next() is False                # playing: pause first
    finally:
        player.stop()
        thread.join(timeout=10.0)
        play_executor.remove_node(player)
        play_executor.shutdown()
        player.destroy_node()


def test_a_topic_of_a_type_rclpy_cannot_import_is_skipped_with_a_warning(executor, tmp_path):
    store = bag.typestore()
    tf = store.types["tf2_msgs/msg/TFMessage"](transforms=[])      # in the Jazzy store, not installed here
    path = _odom_bag(tmp_path / "bag", n=5, extra=[("/tf", 0, tf)])
    logs = []
    player = BagPlayer(path, _quiet(rate=50.0), context=executor.context, log=logs.append)
    assert ("/tf", "unknown message type tf2_msgs/msg/TFMessage") in player.selection.skipped
    assert "/tf" not in player.publishers_by_topic
    _play(executor, player)
    assert player.published == {topics.ODOM: 5} and player.clock_ticks >= 5      # no /clock in the bag: generated


# ---- bad bags and the command line ---------------------------------------------------------
def test_bad_bags_are_a_clear_error(tmp_path):
    with pytest.raises(bag.BagError, match="no such bag"):
        playback.check_bag(tmp_path / "missing")
    (tmp_path / "folder").mkdir()
    (tmp_path / "folder" / "notes.txt").write_text("hello")
    with pytest.raises(bag.BagError, match="not a readable rosbag2"):
        playback.check_bag(tmp_path / "folder")
    (tmp_path / "file.mcap").write_bytes(b"not an mcap file")
    with pytest.raises(bag.BagError):
        playback.check_bag(tmp_path / "file.mcap")


def _truncated(tmp_path) -> Path:
    cut = tmp_path / "truncated"
    shutil.copytree(REFERENCE, cut)
    mcap = next(cut.glob("*.mcap"))
    data = mcap.read_bytes()
    mcap.write_bytes(data[: len(data) // 2])
    return cut


def _env(domain: int | None = None):
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    if domain is None:
        env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "OFF"
    else:
        env.update(ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", ROS_DOMAIN_ID=str(domain))
    return env


def test_replay_command_exits_2_on_bad_bags_and_0_on_ctrl_c(tmp_path):
    for path in (tmp_path / "missing", tmp_path, _truncated(tmp_path)):
        done = subprocess.run([str(LEGGED_NAV), "replay", str(path), "--rate", "50"], env=_env(),
                              capture_output=True, text=True, timeout=120)
        assert done.returncode == 2, (path, done.stdout, done.stderr)
        assert "legged-nav replay:" in done.stderr and "Traceback" not in done.stderr, done.stderr
    proc = subprocess.Popen([str(LEGGED_NAV), "replay", str(REFERENCE), "--rate", "0.2"], env=_env(),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = ""
        deadline = time.monotonic() + 60.0
        while "bag time" not in line and time.monotonic() < deadline:
            line = proc.stderr.readline()
        assert "bag time" in line, line                                         # the progress line
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=30)
    finally:
        proc.kill()
    assert proc.returncode == 0, err
    assert "interrupted at bag time" in err and "Traceback" not in err


def test_a_replay_in_another_process_drives_a_sim_time_node(tmp_path, monkeypatch):
    """The player in its own process (separate DDS participant) and a use_sim_time node here,
    on a domain of their own, discovery limited to this machine."""
    import rclpy
    from rclpy.context import Context
    from rclpy.parameter import Parameter

    domain = 170 + os.getpid() % 50
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    monkeypatch.setenv("ROS_DOMAIN_ID", str(domain))
    context = Context()
    rclpy.init(context=context)
    executor = SingleThreadedExecutor(context=context)
    node = Listener(context, [(topics.ODOM, Odometry, DEEP), (topics.JOINT_STATES, __import__(
        "sensor_msgs.msg", fromlist=["JointState"]).JointState, DEEP)], name="sim_time_node",
        parameter_overrides=[Parameter("use_sim_time", value=True)])
    executor.add_node(node)
    # paused until discovery has matched the player's publishers to this node (on a busy
    # machine that can take longer than the 2.5 s the replay lasts), then resumed by its service
    proc = subprocess.Popen([str(LEGGED_NAV), "replay", str(REFERENCE), "--rate", "2", "--quiet", "--paused",
                             "--topics", topics.CLOCK, topics.ODOM, topics.JOINT_STATES],
                            env=_env(domain), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    from std_srvs.srv import Trigger

    resume = node.create_client(Trigger, "/bag_player/resume")
    try:
        deadline = time.monotonic() + 90.0
        while not (resume.service_is_ready() and all(node.count_publishers(t) >= 1 for t in
                                                       (topics.CLOCK, topics.ODOM, topics.JOINT_STATES))):
            assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()[1]
            executor.spin_once(timeout_sec=0.05)
        future = resume.call_async(Trigger.Request())
        executor.spin_until_future_complete(future, timeout_sec=30)
        assert future.result().success
        seen_times = []
        while proc.poll() is None and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
            seen_times.append(node.get_clock().now().nanoseconds * 1e-9)
        _, err = proc.communicate(timeout=30)
        for _ in range(20):
            executor.spin_once(timeout_sec=0.02)
    finally:
        proc.kill()
        executor.remove_node(node)
        node.destroy_node()
        executor.shutdown()
        rclpy.shutdown(context=context)
    assert proc.returncode == 0, err
    assert len(node.got[topics.ODOM]) > 100 and len(node.got[topics.JOINT_STATES]) > 100
    times = np.array(seen_times)
    assert times.max() == pytest.approx(5.0, abs=0.1)          # the node's clock followed the bag's /clock
    assert np.all(np.diff(times) >= 0.0)
