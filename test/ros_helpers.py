"""Small test nodes and spin helpers for in-process ROS tests."""

from __future__ import annotations

import subprocess
import sys
import time

from rclpy.node import Node

from mujoco_bridge.stand_node import StandNode


def StandCommander(context, **kwargs):  # noqa: N802 - reads like the node class it makes
    """A StandNode on the test's Context."""
    return StandNode(context=context, **kwargs)


class Recorder(Node):
    """Keeps the last message (and optionally all) of some topics."""

    def __init__(self, context, subscriptions, keep_all=()):
        super().__init__("test_recorder", context=context)
        self.last = {}
        self.all = {name: [] for name in keep_all}
        for topic, msg_type, qos in subscriptions:
            self.create_subscription(msg_type, topic, self._make(topic), qos)

    def _make(self, topic):
        def callback(msg):
            self.last[topic] = msg
            if topic in self.all:
                self.all[topic].append(msg)
        return callback


def spin_until(executor, predicate, timeout=60.0):
    """Spin ``executor`` until ``predicate()`` is true; fail after ``timeout`` wall seconds."""
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise TimeoutError(f"condition not met within {timeout} s")
        executor.spin_once(timeout_sec=0.05)


def fifo_permitted() -> bool:
    """Whether a process started here may switch itself to SCHED_FIFO."""
    probe = "import os; os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))"
    return subprocess.run([sys.executable, "-c", probe], capture_output=True).returncode == 0
