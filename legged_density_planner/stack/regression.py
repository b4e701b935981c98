"""Regression from recorded runs: one node fed a bag's recorded inputs, in lockstep with the
bag's time, in an in-process executor; what it publishes is collected and compared with
what the run recorded.

    outputs = feed_node(bag_dir, lambda ctx: BodyPlannerNode(context=ctx), inputs=[topics.PLAN],
                        before_clock=[topics.ODOM], outputs=[topics.BODY_REFERENCE])
    worst = compare(recorded[topics.BODY_REFERENCE], outputs[topics.BODY_REFERENCE])

**The order of a lockstep run, rebuilt.** In the stack's lockstep bringup the control loop
steps its ticks and publishes each tick's state (stamped with the tick) and, every few
ticks, ``/clock``; then everything those trigger runs to completion
(``ros.spin.spin_until_idle``), the planners' timers among them, whose outputs are stamped
with the clock tick that fired them; then the next tick starts from that state, the NMPC
solving first, then the WBC. So :func:`feed_node` publishes each recorded input and each
recorded ``/clock`` in the order of their bag stamps, and runs every callback they make
ready after each one; at equal stamps:

* the topics of ``before_clock`` go out before ``/clock``: the state that the timer-driven
  nodes (the planners, which poll the newest ``/odom`` at their timer) find when the clock
  tick fires them;
* then ``/clock``, then the rest in the order of ``inputs``: the loop's next tick starts
  from the state stamped t with the references sent at clock t (``/body_reference`` before
  the state when the NMPC is fed), and the WBC gets the NMPC solution stamped t (computed
  from the state of t) before that state.

Every input message is seen by the node (a callback run after each), as a node in the
lockstep bringup sees every tick it is sent. Messages are placed at their header stamp
(``ros2 bag record`` stores receive times). :func:`compare` matches
outputs by header stamp and returns the largest difference of any numeric field.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy

from legged_density_planner.ros import codec as ros_codec, layout, topics as stack_topics
from legged_density_planner.ros.node import StackNode
from legged_density_planner.ros.spin import spin_until_idle
from legged_density_planner.stack import bag
from legged_density_planner.stack.player import replay_qos
from legged_density_planner.stack.recorder import message_class

_COLLECT = QoSProfile(depth=100000, reliability=ReliabilityPolicy.RELIABLE)


@dataclass(frozen=True)
class Difference:
    """The worst match of two message streams: topic, header stamp (s), field and |a - b|."""

    topic: str
    stamp: float | None
    field: str
    value: float
    compared: int

    def __str__(self) -> str:
        where = "" if self.stamp is None else f" at t = {self.stamp:.3f} s"
        return f"{self.topic}{where}: {self.field} differs by {self.value:.3g} ({self.compared} messages compared)"


class _Feeder(StackNode):
    """Publishes recorded bytes and collects the node's outputs as bytes."""

    def __init__(self, context, info: bag.BagInfo, inputs, outputs):
        super().__init__("regression_feeder", context=context)
        self.pubs = {}
        for topic in list(inputs) + [stack_topics.CLOCK]:
            ti = info.topics.get(bag.resolve_in(info, topic))
            if ti is None:
                raise ValueError(f"{info.path}: no {topic} recorded (a needed input)")
            self.pubs[topic] = self.create_publisher(message_class(ti.msgtype), topic, replay_qos(ti.offered_qos))
        self.collected: dict[str, list[tuple[int, bytes]]] = {t: [] for t in outputs}
        for topic in outputs:
            ti = info.topics.get(bag.resolve_in(info, topic))
            if ti is None:
                raise ValueError(f"{info.path}: no {topic} recorded (nothing to compare with)")
            self.create_subscription(message_class(ti.msgtype), topic, self._collector(topic), _COLLECT, raw=True)

    def _collector(self, topic):
        clock = self.get_clock()

        def callback(raw: bytes) -> None:
            self.collected[topic].append((clock.now().nanoseconds, bytes(raw)))
        return callback


def _order(inputs: Sequence[str], before_clock: Sequence[str]):
    rank = {t: k for k, t in enumerate(inputs)}

    def key(item):
        stamp, topic, _ = item
        side = 1 if topic == stack_topics.CLOCK else (0 if topic in before_clock else 2)
        return (stamp, side, rank.get(topic, 0))
    return key


def feed_node(path, make_node: Callable[[Context], Node], inputs: Sequence[str], outputs: Sequence[str], *,
              before_clock: Sequence[str] = (), until: float | None = None) -> dict[str, list[tuple[int, bytes]]]:
    """Feed the node that ``make_node(context)`` builds (``use_sim_time`` on, as the stack's
    nodes default to) the recorded ``inputs`` and ``before_clock`` topics of the bag at
    ``path`` with its ``/clock``, in the order the module docstring gives, up to bag time
    ``until`` (s; default: the end); returns topic -> [(node time ns, CDR bytes)] of what it
    published on ``outputs``. The node runs alone in a Context of its own (no other
    process hears it with ``ROS_AUTOMATIC_DISCOVERY_RANGE=OFF``)."""
    info = bag.bag_info(path)
    fed = list(inputs) + [t for t in before_clock if t not in inputs]
    context = Context()
    rclpy.init(context=context)
    executor = SingleThreadedExecutor(context=context)
    node = feeder = None
    try:
        feeder = _Feeder(context, info, fed, outputs)
        node = make_node(context)
        executor.add_node(feeder)
        executor.add_node(node)
        spin_until_idle(executor)
        limit = math.inf if until is None else int(round(until * 1e9))
        stamped = {t for t in fed + [stack_topics.CLOCK]
                   if ros_codec.starts_with_stamp(message_class(info.topics[bag.resolve_in(info, t)].msgtype))}
        messages = []
        for stamp, topic, raw in bag.iter_raw(path, fed + [stack_topics.CLOCK]):
            if topic in stamped:        # the header stamp (what the stack's recorder stores; other recorders differ)
                stamp = ros_codec.cdr_stamp_ns(raw)
            if stamp <= limit:
                messages.append((stamp, topic, raw))
        messages.sort(key=_order(list(inputs), before_clock))
        for _stamp, topic, raw in messages:
            feeder.pubs[topic].publish(raw)
            spin_until_idle(executor)
        return feeder.collected
    finally:
        for n in (node, feeder):
            if n is not None:
                executor.remove_node(n)
                n.destroy_node()
        executor.shutdown()
        rclpy.shutdown(context=context)


def _numbers(value, prefix: str, out: dict) -> None:
    """Flatten a rosbags message into field path -> float array (strings: compared for equality)."""
    if isinstance(value, (bool, int, float, np.integer, np.floating)):
        out[prefix] = np.asarray([float(value)])
    elif isinstance(value, np.ndarray):
        out[prefix] = value.astype(float).ravel()
    elif isinstance(value, str):
        out[prefix] = value
    elif isinstance(value, (list, tuple)):
        out[prefix + ".len"] = np.asarray([float(len(value))])
        for k, item in enumerate(value):
            _numbers(item, f"{prefix}[{k}]", out)
    elif hasattr(value, "__dataclass_fields__"):
        for name in value.__dataclass_fields__:
            _numbers(getattr(value, name), f"{prefix}.{name}" if prefix else name, out)


def header_stamp(raw: bytes) -> float | None:
    """The header stamp (s) of a stamped message's CDR bytes (None if too short)."""
    ns = ros_codec.cdr_stamp_ns(raw)
    return None if ns is None else ns * 1e-9


def _stamp(msg) -> float | None:
    header = getattr(msg, "header", None)
    return None if header is None else layout.from_time(header.stamp)


def compare(topic: str, msgtype: str, recorded: Sequence[bytes], replayed: Sequence[bytes],
            skip: Sequence[str] = ()) -> Difference:
    """The largest |recorded - replayed| over every numeric field of the messages, matched by
    header stamp (unstamped: in order); a recorded message without a replayed one, a field
    only one side has, a differing string or array length counts as an infinite difference.
    ``skip``: field paths (prefixes) left out."""
    def decode(raws):
        msgs = [bag.deserialize(r, msgtype) for r in raws]
        return {(_stamp(m) if _stamp(m) is not None else k): m for k, m in enumerate(msgs)}

    a, b = decode(recorded), decode(replayed)
    worst = Difference(topic, None, "-", 0.0, 0)
    n = 0
    for key, ma in a.items():
        stamp = key if isinstance(key, float) else None
        mb = b.get(key)
        if mb is None:
            return Difference(topic, stamp, "message missing from the replay", math.inf, n)
        fa, fb = {}, {}
        _numbers(ma, "", fa)
        _numbers(mb, "", fb)
        n += 1
        for name in sorted(set(fa) | set(fb)):
            if any(name.startswith(s) for s in skip):
                continue
            va, vb = fa.get(name), fb.get(name)
            if isinstance(va, str) or isinstance(vb, str) or va is None or vb is None or va.shape != vb.shape:
                diff = 0.0 if (isinstance(va, str) and va == vb) else math.inf
            elif not np.array_equal(np.isnan(va), np.isnan(vb)):
                diff = math.inf                   # NaN on one side only
            else:
                both = ~np.isnan(va)
                x, y = va[both], vb[both]
                diff = float(np.max(np.where(x == y, 0.0, np.abs(x - y)))) if both.any() else 0.0   # inf == inf
            if diff > worst.value:
                worst = Difference(topic, stamp, name, diff, n)
    return Difference(worst.topic, worst.stamp, worst.field, worst.value, n)
