"""ros.node.StackNode: no default QoS-event handlers on its endpoints (nor its /clock
subscription), and messages still flow; handlers given explicitly are kept."""

from __future__ import annotations

from rclpy.event_handler import PublisherEventCallbacks
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from std_msgs.msg import Float64

from legged_density_planner.ros.node import StackNode


def _handlers(endpoint) -> int:
    return len(endpoint.event_handlers)


def test_stack_node_endpoints_carry_no_default_event_handlers(ros_context):
    plain = Node("plain", context=ros_context)
    node = StackNode("stack", context=ros_context, parameter_overrides=[Parameter("use_sim_time", value=True)])
    got = []
    try:
        assert _handlers(plain.create_publisher(Float64, "x", 1)) == 2        # rclpy's default
        pub = node.create_publisher(Float64, "x", 1)
        sub = node.create_subscription(Float64, "x", got.append, 1)
        assert _handlers(pub) == 0 and _handlers(sub) == 0
        assert all(_handlers(s) == 0 for s in node.subscriptions)             # /clock's and /parameter_events'
        assert all(_handlers(p) == 0 for p in node.publishers)
        wanted = node.create_publisher(Float64, "y", 1,
                                       event_callbacks=PublisherEventCallbacks(incompatible_qos=lambda e: None))
        assert _handlers(wanted) >= 1
        executor = SingleThreadedExecutor(context=ros_context)
        executor.add_node(node)
        for _ in range(50):
            pub.publish(Float64(data=2.5))
            executor.spin_once(timeout_sec=0.02)
            if got:
                break
        assert got and got[0].data == 2.5
    finally:
        node.destroy_node()
        plain.destroy_node()


def test_stack_node_answers_its_parameter_services_by_poll_not_from_the_wait_set(ros_context):
    """The parameter and type-description services are in no wait set of the executor; a client
    still lists, gets and sets the parameters (a bad value refused with its reason), within a
    few poll periods; a service of the node's own keeps its callback."""
    import time

    from rcl_interfaces.msg import SetParametersResult
    from rcl_interfaces.srv import GetParameters, ListParameters, SetParameters
    from std_srvs.srv import Trigger

    from legged_density_planner.ros import node as ros_node

    node = StackNode("polled", context=ros_context, parameter_overrides=[Parameter("gain", value=2.0)])
    node.declare_parameter("gain", 1.0)
    node.add_on_set_parameters_callback(lambda params: SetParametersResult(
        successful=all(p.value > 0 for p in params), reason="gain must be positive"))
    own = node.create_service(Trigger, "polled/own", lambda req, res: res)
    caller = Node("caller", context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    try:
        executor.add_node(node)
        executor.add_node(caller)
        polled = {s.srv_name.rsplit("/", 1)[-1] for s in node.services if not executor.can_execute(s)}
        assert polled == set(ros_node.NODE_SERVICES)
        assert executor.can_execute(own)

        def call(srv_type, name, request):
            client = caller.create_client(srv_type, f"/polled/{name}")
            assert client.wait_for_service(timeout_sec=10.0)
            start = time.monotonic()
            future = client.call_async(request)
            executor.spin_until_future_complete(future, timeout_sec=10.0)
            assert future.done(), f"{name} was not answered"
            return future.result(), time.monotonic() - start

        listed, _ = call(ListParameters, "list_parameters", ListParameters.Request())
        assert "gain" in listed.result.names
        got, waited = call(GetParameters, "get_parameters", GetParameters.Request(names=["gain"]))
        assert got.values[0].double_value == 2.0
        assert waited < 10 * ros_node.SERVICE_POLL_PERIOD
        bad = Parameter("gain", value=-1.0).to_parameter_msg()
        refused, _ = call(SetParameters, "set_parameters", SetParameters.Request(parameters=[bad]))
        assert not refused.results[0].successful and "positive" in refused.results[0].reason
        good = Parameter("gain", value=3.0).to_parameter_msg()
        accepted, _ = call(SetParameters, "set_parameters", SetParameters.Request(parameters=[good]))
        assert accepted.results[0].successful and node.get_parameter("gain").value == 3.0
    finally:
        caller.destroy_node()
        node.destroy_node()
