"""The stack's rclpy Node: endpoints without rclpy's default QoS-event handlers, and its
parameter services served by a poll.

rclpy gives every publisher and subscription two event handlers by default (warnings
for an incompatible QoS or type). Each is a Waitable that every executor wait adds to
its wait set, polls and enters, so in a process with tens of endpoints they cost more
than the endpoints themselves (benchmarks/bench_overhead.py measures a wait). The stack's
QoS profiles are fixed in :mod:`legged_density_planner.ros.qos` and tested to match,
and an outside tool such as RViz keeps its own handlers and reports a mismatch on its
side. A caller who wants the events passes ``event_callbacks`` as usual.

The services every rclpy node starts (six for its parameters, one for its message types'
descriptions) were most of the entities an executor's wait set holds in a process of
several nodes, each entered and polled on every wake-up. They are moved to a callback
group no executor waits on (:class:`Polled`), and a steady-clock timer of the node takes
and answers their requests every ``SERVICE_POLL_PERIOD`` wall seconds: ``ros2 param get``
and ``set`` work as before and wait at most that long more. A node's own services keep
their callbacks.
"""

from __future__ import annotations

from rclpy.callback_groups import CallbackGroup
from rclpy.clock import Clock, ClockType
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.exceptions import InvalidHandle
from rclpy.node import Node

NO_PUBLISHER_EVENTS = PublisherEventCallbacks(use_default_callbacks=False)
NO_SUBSCRIPTION_EVENTS = SubscriptionEventCallbacks(use_default_callbacks=False)
SERVICE_POLL_PERIOD = 0.1      # wall s between two takes of a node's parameter services' requests
# the services rclpy's Node starts by itself (rclpy.parameter_service, type_description_service)
NODE_SERVICES = ("describe_parameters", "get_parameter_types", "get_parameters", "list_parameters",
                 "set_parameters", "set_parameters_atomically", "get_type_description")


class Polled(CallbackGroup):
    """The callback group of entities their node takes from itself on a timer (``take_message``
    of a subscription, ``service_take_request`` of a service): an executor never waits on them
    nor runs their callbacks, so an arriving message or request wakes nobody and waits in its
    reader's history (its QoS depth) until it is taken."""

    def can_execute(self, entity) -> bool:
        return False

    def beginning_execution(self, entity) -> bool:
        return False

    def ending_execution(self, entity) -> None:
        pass


class StackNode(Node):
    """An rclpy Node whose publishers and subscriptions (its /clock one included) get no
    default event handlers unless ``event_callbacks`` is given, and whose parameter and type
    description services are answered by a poll every ``SERVICE_POLL_PERIOD`` wall s."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._polled_services = [srv for srv in self.services if srv.srv_name.rsplit("/", 1)[-1] in NODE_SERVICES]
        self._service_poll_timer = None
        if self._polled_services:
            group = Polled()
            for srv in self._polled_services:
                srv.callback_group = group
                group.add_entity(srv)
            self._service_poll_timer = self.create_timer(SERVICE_POLL_PERIOD, self._serve_polled,
                                                         clock=Clock(clock_type=ClockType.STEADY_TIME))

    def _serve_polled(self) -> None:
        """Answer every request waiting at the polled services (what an executor does with a
        ready service: take, call, send)."""
        for srv in self._polled_services:
            while True:
                try:
                    with srv.handle:
                        request, header = srv.handle.service_take_request(srv.srv_type.Request)
                except InvalidHandle:       # destroyed with the node
                    break
                if header is None:
                    break
                srv.send_response(srv.callback(request, srv.srv_type.Response()), header)

    def create_publisher(self, *args, event_callbacks=None, **kwargs):
        return super().create_publisher(*args, event_callbacks=event_callbacks or NO_PUBLISHER_EVENTS, **kwargs)

    def create_subscription(self, *args, event_callbacks=None, **kwargs):
        return super().create_subscription(*args, event_callbacks=event_callbacks or NO_SUBSCRIPTION_EVENTS,
                                           **kwargs)
