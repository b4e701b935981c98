"""The stack's rclpy Node: endpoints without rclpy's default QoS-event handlers.

rclpy gives every publisher and subscription two event handlers by default (warnings
for an incompatible QoS or type). Each is a Waitable that every executor wait adds to
its wait set, polls and enters, so in a process with tens of endpoints they cost more
than the endpoints themselves (benchmarks/bench_overhead.py measures a wait). The stack's
QoS profiles are fixed in :mod:`legged_density_planner.ros.qos` and tested to match,
and an outside tool such as RViz keeps its own handlers and reports a mismatch on its
side. A caller who wants the events passes ``event_callbacks`` as usual.
"""

from __future__ import annotations

from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.node import Node

NO_PUBLISHER_EVENTS = PublisherEventCallbacks(use_default_callbacks=False)
NO_SUBSCRIPTION_EVENTS = SubscriptionEventCallbacks(use_default_callbacks=False)


class StackNode(Node):
    """An rclpy Node whose publishers and subscriptions (its /clock one included) get no
    default event handlers unless ``event_callbacks`` is given."""

    def create_publisher(self, *args, event_callbacks=None, **kwargs):
        return super().create_publisher(*args, event_callbacks=event_callbacks or NO_PUBLISHER_EVENTS, **kwargs)

    def create_subscription(self, *args, event_callbacks=None, **kwargs):
        return super().create_subscription(*args, event_callbacks=event_callbacks or NO_SUBSCRIPTION_EVENTS,
                                           **kwargs)
