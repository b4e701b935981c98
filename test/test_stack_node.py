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
