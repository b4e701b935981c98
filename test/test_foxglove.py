"""The run live in Foxglove (stack.foxglove_live): a WebSocket client speaking the Foxglove SDK's
protocol (the `websockets` package) against the server, in unit and on a lockstep run."""

import json
import socket
import time

import numpy as np
import pinocchio as pin
import pytest

from legged_density_planner.common import robot
from legged_density_planner.ros import cdr, topics
from legged_density_planner.stack import bag, foxglove_live as fl, transforms as tf
from legged_density_planner.stack.foxglove_client import FoxgloveClient as Client
from stack_helpers import SHORT_WALK

def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_addresses_are_parsed_or_refused_by_name():
    assert fl.parse_address(None) == ("127.0.0.1", 8765)
    assert fl.parse_address("0.0.0.0:9000") == ("0.0.0.0", 9000)
    assert fl.parse_address("9001") == ("127.0.0.1", 9001)
    for bad in ("host:port", "host:70000", ":80"):
        with pytest.raises(ValueError, match="--foxglove address"):
            fl.parse_address(bad)


def test_the_meshes_are_served_from_example_robot_data_and_nothing_else():
    uri = "package://example-robot-data/robots/go1_description/meshes/calf.dae"
    data = fl.serve_asset(uri)
    assert data is not None and data.lstrip().startswith(b"<?xml")
    for bad in ("package://example-robot-data/../../../../etc/passwd", "package://other/robots/x.dae",
                "file:///etc/passwd", "package://example-robot-data/robots/go1_description/meshes/none.dae"):
        assert fl.serve_asset(bad) is None, bad


def test_a_port_in_use_is_a_clear_error(ros_context):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        with pytest.raises(fl.FoxgloveError, match=f"127.0.0.1:{port}.*in use"):
            fl.FoxgloveView("127.0.0.1", port, context=ros_context)


def test_a_client_gets_the_latched_model_and_nothing_is_subscribed_without_one(executor):
    from ros_helpers import spin_until

    view = fl.FoxgloveView("127.0.0.1", 0, context=executor.context)
    executor.add_node(view)
    spin_until(executor, lambda: True, timeout=0.5)
    assert view.forwarding == {}                       # no client: no ROS subscription at all
    client = Client(view.port, ["/tf_static", "/robot_description", "/odom"])
    try:
        spin_until(executor, lambda: client.messages["/tf_static"] and client.messages["/robot_description"]
                   and topics.ODOM in view.forwarding, timeout=30)
    finally:
        client.stop()
    assert client.channels["/odom"]["schemaName"] == "nav_msgs/msg/Odometry"
    assert client.channels["/odom"]["encoding"] == "cdr" and client.channels["/odom"]["schemaEncoding"] == "ros2msg"
    static = tf.decode_tf(client.messages["/tf_static"][0][1])
    assert {t.child for _, t in static} >= {f"{leg}_foot" for leg in robot.LEGS}
    urdf = bag.typestore().deserialize_cdr(client.messages["/robot_description"][0][1], tf.STRING_TYPE).data
    assert set(robot.JOINT_NAMES) <= set(pin.buildModelFromXML(urdf).names)
    # the client gone, the subscriptions go too
    spin_until(executor, lambda: not view.forwarding, timeout=30)




@pytest.mark.slow
def test_a_lockstep_run_is_served_live_and_its_transforms_match_the_odom(tmp_path):
    """A client connects to a lockstep run, gets the channel advertisements, subscribes to the
    transforms, the GRFs, the plan and the summary, and the base poses it gets are the run's /odom."""
    from legged_density_planner.stack.bringup import RunOptions, run_scenario

    scenario = tmp_path / "walk.yaml"
    scenario.write_text(SHORT_WALK)
    port = free_port()
    client = Client(port, ["/tf", "/foxglove/grf", "/foxglove/summary", "/plan", "/density_grid"])
    try:
        summary = run_scenario(RunOptions(scenario=str(scenario), out=tmp_path / "out", quiet=True, plots=False,
                                          max_sim_time=3.0, foxglove=f"127.0.0.1:{port}"))
    finally:
        client.stop()
    assert client.error is None or "ConnectionClosed" in client.error, client.error
    assert summary["foxglove"]["address"] == f"127.0.0.1:{port}" and summary["foxglove"]["forwarded"] > 0
    assert client.server_info is not None and "/odom" in client.channels
    odom = {stamp: cdr.decode_odometry(raw)
            for stamp, raw in bag.read_bag(tmp_path / "out" / "bag", ["/odom"], decode="raw")["/odom"]}
    bases = [(s, t) for _, raw in client.messages["/tf"] for s, t in tf.decode_tf(raw) if t.child == "base"]
    assert len(bases) > 50, len(bases)                        # 100 Hz of sim time, from the moment it subscribed
    for stamp, t in bases:
        np.testing.assert_allclose(t.translation, odom[stamp].position, atol=1e-12)
    assert client.messages["/plan"] and client.messages["/density_grid"]      # forwarded as published (CDR)
    grf = [raw for _, raw in client.messages["/foxglove/grf"]]
    assert grf, "no GRF arrows"
    numbers = [json.loads(raw) for _, raw in client.messages["/foxglove/summary"]]
    assert numbers and 0 < numbers[-1]["t"] <= summary["sim_time_s"] + 1e-6
    assert numbers[-1]["distance_to_goal_m"] < 1.3
    assert numbers[-1]["tracking_error_m"] is not None and numbers[-1]["nmpc_update_ms_median"] > 0
    assert numbers[-1]["estimate_error_m"] < 0.1


@pytest.mark.slow
def test_a_port_in_use_leaves_the_run_going_without_foxglove(tmp_path):
    from legged_density_planner.stack.bringup import RunOptions, run_scenario

    scenario = tmp_path / "walk.yaml"
    scenario.write_text(SHORT_WALK)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        summary = run_scenario(RunOptions(scenario=str(scenario), out=tmp_path / "out", quiet=True, record=False,
                                          max_sim_time=0.5, foxglove=f"127.0.0.1:{port}"))
    assert "in use" in summary["foxglove"]["error"] and not summary["fell"]
    assert summary["sim_time_s"] >= 0.49


def test_under_a_namespace_the_channels_carry_its_prefix():
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor

    context = Context()
    rclpy.init(context=context, args=["--ros-args", "-r", "__ns:=/robot1"])
    executor = SingleThreadedExecutor(context=context)
    try:
        view = fl.FoxgloveView("127.0.0.1", 0, context=context)
        executor.add_node(view)
        client = Client(view.port, ["/robot1/tf_static"])
        try:
            deadline = time.monotonic() + 30
            while not client.messages["/robot1/tf_static"] and time.monotonic() < deadline:
                executor.spin_once(timeout_sec=0.05)
        finally:
            client.stop()
            executor.remove_node(view)
            view.destroy_node()
            executor.shutdown()
        assert {"/robot1/odom", "/robot1/tf", "/robot1/robot_description", "/robot1/foxglove/grf"} <= set(client.channels)
        assert not any(t.startswith("/odom") for t in client.channels)
        assert client.messages["/robot1/tf_static"]
    finally:
        rclpy.shutdown(context=context)
