"""legged-nav report: the metrics a bag determines and the plots, from the bag alone
(stack.report), checked on the committed reference run against its live summary."""

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from legged_density_planner.common.scenario import load_scenario
from legged_density_planner.stack import bag, plots, report
from ros_helpers import fully_qualified_topics

topics = fully_qualified_topics()    # the bag's names of the stack's topics (root namespace)

DATA = Path(__file__).resolve().parent / "data"
REFERENCE = DATA / "reference_run"
LIVE = json.loads((DATA / "reference_run_summary.json").read_text())
SCENARIO = load_scenario(DATA / "reference_scenario.yaml")


def test_report_of_the_reference_run_agrees_with_its_live_summary(tmp_path):
    rep = report.write_report(REFERENCE, tmp_path)
    written = json.loads((tmp_path / "summary.json").read_text())
    assert written == rep
    assert rep["world_from"] == "bag custom_data" and rep["scenario"] == LIVE["scenario"]
    # the bag's last /odom (the estimate) against the live supervisor's ground truth of the same
    # tick: the estimator's position error apart (0.2 mm in the recording of 2026-12-21)
    assert rep["final_distance_m"] == pytest.approx(LIVE["final_distance_m"], abs=5e-3)
    # every /odom of the bag (the estimate; this bag holds no ground truth) against the ground
    # truth the live supervisor polled: within the estimator's few millimetres (2.1 mm more
    # clearance in the recording of 2026-12-21; "never more than it saw" held only while the
    # two happened to agree)
    assert rep["min_clearance_m"] == pytest.approx(LIVE["min_clearance_m"], abs=5e-3)
    # the live supervisor samples the reference it holds when it reads the truth, the report the
    # newest stamped at or before each /odom (the estimate): both RMS over the same walk, the
    # estimator's error apart (3.1 mm in the recording of 2026-12-21)
    assert rep["tracking_rms_m"] == pytest.approx(LIVE["tracking_rms_m"], abs=6e-3)
    assert rep["fell"] is LIVE["fell"] is False and rep["obstacle_contacts"] == LIVE["obstacle_contacts"] == 0
    assert rep["sim_time_s"] == LIVE["sim_time_s"]
    assert rep["reached_goal"] is False          # a 5 s cut of the walk: 1.4 m to go
    assert rep["planner_stop_reason"] == ""       # still planning
    assert rep["message_counts"][topics.ODOM] == 2501
    assert all(rep["timings"][k]["median"] > 0 for k in ("planner_ms", "mpc_ms", "wbc_ms"))
    assert [Path(p).name for p in rep["plots"]] == list(plots.FILES)
    assert all(Path(p).stat().st_size > 30_000 for p in rep["plots"])
    # without plots (legged-nav report --no-plots): the same metrics, no picture
    assert rep["skipped_messages"] == []
    bare = report.write_report(REFERENCE, tmp_path / "bare", plots=False)
    assert bare["plots"] == [] and not list((tmp_path / "bare").glob("*.png"))
    assert {k: v for k, v in bare.items() if k != "plots"} == {k: v for k, v in rep.items() if k != "plots"}


def test_a_message_that_cannot_be_decoded_is_left_out_of_the_plots_and_named(tmp_path):
    """A bag with a truncated /mpc/solution, a /body_reference whose last 16 bytes are 0xff
    (a sequence length past the buffer) and a /plan cut short: the report has its metrics and its three plots, without those messages,
    and names each (topic and bag time); without the list to name them in, the bag reader and
    the plotting readers refuse them, naming the bag time (before, one bad /mpc/solution cost
    the report everything: rosbags' SerdeError out of the read)."""
    info = bag.bag_info(REFERENCE)
    messages = bag.read_bag(REFERENCE, decode="raw")
    bad = {}
    for topic in (topics.MPC_SOLUTION, topics.BODY_REFERENCE, topics.PLAN):
        k = len(messages[topic]) // 2
        stamp, raw = messages[topic][k]
        if topic == topics.BODY_REFERENCE:
            raw = raw[:-16] + b"\xff" * 16
        else:
            raw = raw[: len(raw) // 2]
        messages[topic][k] = (stamp, raw)
        bad[topic] = stamp
    out = tmp_path / "bag"
    bag.write_bag(out, ((topic, stamp, bag.Serialized(info.topics[topic].msgtype, bytes(raw)))
                        for topic, entries in messages.items() for stamp, raw in entries))
    rep = report.write_report(out, tmp_path / "out", scenario=SCENARIO)
    assert [Path(p).name for p in rep["plots"]] == list(plots.FILES)
    # named as the report asks for them: the stack's relative names (ros.topics)
    named = {"/" + entry.split(" at ")[0]: entry for entry in rep["skipped_messages"]}
    assert set(named) == set(bad), rep["skipped_messages"]
    for topic, stamp in bad.items():
        assert named[topic].startswith(f"{topic[1:]} at {stamp * 1e-9:.3f} s: ")
    good = report.write_report(REFERENCE, tmp_path / "good", scenario=SCENARIO, plots=False)
    for key in ("final_distance_m", "min_clearance_m", "fell", "sim_time_s"):
        assert rep[key] == good[key], key
    at = {topic: f"{topic[1:]} at {stamp * 1e-9:.3f} s: " for topic, stamp in bad.items()}   # relative names
    with pytest.raises(bag.BagError, match=f"a message cannot be decoded: /{at[topics.MPC_SOLUTION]}"):
        bag.read_bag(out, [topics.MPC_SOLUTION])
    raw = bag.read_bag(out, bag.RUN_TOPICS, decode="raw")
    with pytest.raises(ValueError, match=at[topics.BODY_REFERENCE]):
        bag.body_reference(raw)
    with pytest.raises(ValueError, match=at[topics.PLAN]):
        bag.planned_paths(raw)


def test_the_world_is_rebuilt_from_the_planner_markers_of_a_bag_without_custom_data(tmp_path):
    stripped = tmp_path / "bag"
    bag.copy_bag(REFERENCE, stripped, custom_data={})
    assert bag.bag_info(stripped).custom_data == {}
    world, alpha, source = report.bag_world(stripped)
    assert alpha is None and source.startswith(topics.PLANNER_MARKERS)
    assert world.robot_radius == pytest.approx(SCENARIO.robot_radius, abs=1e-9)
    assert world.goal == pytest.approx(SCENARIO.goal)
    assert (world.start.x, world.start.y) == pytest.approx((SCENARIO.start.x, SCENARIO.start.y), abs=0.01)
    assert len(world.obstacles) == len(SCENARIO.obstacles)
    for got, want in zip(world.obstacles, SCENARIO.obstacles):
        assert got.center == pytest.approx(want.center, abs=1e-9)
        assert got.physical_radius == pytest.approx(want.physical_radius, abs=1e-9)
        assert got.sensing_radius == pytest.approx(want.sensing_radius, abs=1e-9)
    a = report.bag_metrics(stripped, world)
    b = report.bag_metrics(REFERENCE, SCENARIO)
    for key in ("final_distance_m", "min_clearance_m", "tracking_rms_m", "fell"):
        assert a[key] == b[key], key


def test_a_bag_that_cannot_be_reported_on_is_a_clear_error(tmp_path):
    with pytest.raises(bag.BagError, match="no such bag"):
        report.write_report(tmp_path / "missing", tmp_path / "out")
    (tmp_path / "not_a_bag").mkdir()
    with pytest.raises(bag.BagError, match="not a readable rosbag2"):
        report.write_report(tmp_path / "not_a_bag", tmp_path / "out")
    no_world = tmp_path / "no_world"
    bag.copy_bag(REFERENCE, no_world, [topics.CLOCK, topics.ODOM], custom_data={})
    with pytest.raises(report.ReportError, match="no scenario in its custom data"):
        report.write_report(no_world, tmp_path / "out")
    no_odom = tmp_path / "no_odom"
    bag.copy_bag(REFERENCE, no_odom, [topics.CLOCK, topics.PLANNER_MARKERS])
    with pytest.raises(report.ReportError, match="no /odom"):
        report.write_report(no_odom, tmp_path / "out")


def test_report_command_line(tmp_path):
    exe = Path(sys.executable).parent / "legged-nav"
    done = subprocess.run([str(exe), "report", str(REFERENCE), "--out", str(tmp_path / "out"), "--no-plots"],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert "final_distance_m" in done.stdout and (tmp_path / "out" / "summary.json").is_file()
    assert "outputs in" in done.stdout and not list((tmp_path / "out").glob("*.png"))    # --no-plots
    bad = subprocess.run([str(exe), "report", str(tmp_path), "--out", str(tmp_path / "x")],
                         capture_output=True, text=True, timeout=300)
    assert bad.returncode == 2 and "not a readable rosbag2" in bad.stderr and "Traceback" not in bad.stderr


def test_scenario_round_trips_through_the_bag_custom_data():
    data = report.bag_custom_data(SCENARIO, 0.2)
    world, alpha, _ = report.bag_world(REFERENCE)
    assert alpha == pytest.approx(0.2)
    from legged_density_planner.common.scenario import parse_scenario
    import yaml
    again = parse_scenario(yaml.safe_load(data[report.SCENARIO_KEY]))
    assert again.obstacles == SCENARIO.obstacles and again.goal == SCENARIO.goal and world.goal == SCENARIO.goal
    assert math.isfinite(again.max_sim_time)


def test_the_supervisor_leaves_a_low_base_to_the_bridge_while_its_damping_mode_lowers_it(ros_context):
    """A base under FALL_HEIGHT is a fall unless the bridge's damping mode laid the robot down,
    and while the bridge says it is in damping mode only if it also says fallen: the truth of
    the tick that lays the robot down can come before the status that says so (a fault run
    ended as a fall on the tick its bridge reported it laid down: README "Faults")."""
    from rclpy.serialization import serialize_message

    from legged_density_planner.ros import cdr, codec as ros_codec, topics as stack_topics
    from legged_density_planner.stack.bringup import RunOptions
    from legged_density_planner.stack.supervisor import Supervisor

    def low(t):
        return cdr.decode_odometry(serialize_message(ros_codec.odometry(t, [1.0, 0.0, 0.1199], [0, 0, 0, 1.0],
                                                                        [0, 0, 0], [0, 0, 0])))

    def supervisor(values):
        sup = Supervisor(ros_context, load_scenario("paper_two_obstacles"),
                         RunOptions(scenario="paper_two_obstacles", out="/tmp/unused"))
        if values is not None:
            sup.status[stack_topics.BRIDGE_STATUS] = (dict({"damped_down": "0", "fallen": "False"}, **values), "")
        return sup

    cases = [(None, True), ({"damping_mode": "False"}, True),             # no damping: a fall
             ({"damping_mode": "True"}, False),                             # being laid down
             ({"damping_mode": "True", "damped_down": "1"}, False),         # laid down
             ({"damping_mode": "True", "fallen": "True"}, True)]            # the bridge saw it fall
    for values, fell in cases:
        sup = supervisor(values)
        try:
            sup._on_odom(low(2.5))
            assert sup.fallen == fell, values
        finally:
            sup.destroy()


def test_the_live_supervisor_reads_the_state_from_its_bytes(ros_context):
    """The supervisor takes /ground_truth/odom and /odom as bytes into arrays (cdr): the
    same sample as the message's (report.odom_sample), the pair of one stamp matched, the
    clearance from the true position; bytes that are no Odometry change nothing."""
    import time

    import numpy as np
    from nav_msgs.msg import Odometry
    from rclpy.node import Node
    from rclpy.serialization import serialize_message

    from legged_density_planner.ros import cdr, codec as ros_codec
    from legged_density_planner.ros.qos import RELIABLE
    from legged_density_planner.stack.bringup import RunOptions
    from legged_density_planner.stack.supervisor import Supervisor

    world = load_scenario("paper_two_obstacles")
    sup = Supervisor(ros_context, world, RunOptions(scenario="paper_two_obstacles", out="/tmp/unused"))
    bridge = Node("bridge_stand_in", context=ros_context)
    try:
        truth_pub = bridge.create_publisher(Odometry, topics.GROUND_TRUTH_ODOM, RELIABLE)
        odom_pub = bridge.create_publisher(Odometry, topics.ODOM, RELIABLE)
        truth = ros_codec.odometry(1.25, [2.0, 0.5, 0.31], [0, 0, 0.1736482, 0.9848078], [0.4, 0.1, 0.0], [0, 0, 0.2])
        estimate = ros_codec.odometry(1.25, [2.01, 0.49, 0.30], [0, 0, 0.1736482, 0.9848078], [0.41, 0.1, 0.0],
                                      [0, 0, 0.2])
        assert cdr.decode_odometry(serialize_message(truth)).stamp == 1.25

        def tick_until(predicate, publish):
            deadline = time.monotonic() + 10
            while not predicate():
                assert time.monotonic() < deadline, "the supervisor did not take the message"
                publish()
                time.sleep(0.02)
                sup.tick()

        tick_until(lambda: sup.t == 1.25 and sup.estimation_pairs,
                   lambda: (truth_pub.publish(truth), odom_pub.publish(estimate)))
        stamp, *expected = report.odom_sample(truth)
        assert stamp == sup.t and np.array_equal(sup.pos, expected[0])
        for got, want in zip(sup.estimation_pairs[0], (expected, report.odom_sample(estimate)[1:])):
            assert all(np.array_equal(a, b) for a, b in zip(got, want))
        assert sup.speed == pytest.approx(math.hypot(0.4, 0.1))
        nearest = min(math.hypot(2.0 - o.center[0], 0.5 - o.center[1]) - o.physical_radius for o in world.obstacles)
        assert sup.min_clearance == pytest.approx(nearest)
        garbage = serialize_message(truth)[:40]        # cut off inside the pose
        for _ in range(10):
            truth_pub.publish(garbage)
            time.sleep(0.02)
            sup.tick()
        assert sup.t == 1.25 and np.array_equal(sup.pos, expected[0])
    finally:
        bridge.destroy_node()
        sup.destroy()
