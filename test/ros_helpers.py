"""Small test nodes and spin helpers for in-process ROS tests."""

from __future__ import annotations

import math
import subprocess
import sys
import time

import numpy as np
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from legged_density_planner.common import robot
from legged_density_planner.ros import codec as ros_codec, topics
from legged_density_planner.ros.qos import RELIABLE
from mujoco_bridge.stand_node import StandNode


def fully_qualified_topics(namespace: str = "/"):
    """``ros.topics`` with every name fully qualified in ``namespace`` (a bag's names of the
    stack's topics; live nodes in that namespace take them as well)."""
    from types import SimpleNamespace

    return SimpleNamespace(**{k: topics.resolve(v, namespace) if k.isupper() and isinstance(v, str) else v
                              for k, v in vars(topics).items() if not k.startswith("_")})


def StandCommander(context, **kwargs):  # noqa: N802 - reads like the node class it makes
    """A StandNode on the test's Context."""
    return StandNode(context=context, **kwargs)


class Recorder(Node):
    """Keeps the last message (and optionally all) of some topics."""

    def __init__(self, context, subscriptions, keep_all=(), node_name="test_recorder"):
        super().__init__(node_name, context=context)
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


class FakeWorld(Node):
    """A stand-in for the bridge: publishes /clock and /odom (and, if asked, /joint_states
    and /foot_contacts) of a base the test places, at a sim time the test advances.

    Nothing is published until the test calls :meth:`step` (t += dt, then :meth:`move`,
    then :meth:`publish`) or :meth:`publish`: the nodes under test, on sim time, stand
    still until then. The base is ``pos`` (x, y, z), ``yaw``, the world-frame velocity
    ``vel`` (3,) and ``yaw_rate``; /odom carries the twist in the base frame. The joints
    are ``q`` (default the nominal stand) at zero velocity; the feet are in contact where
    ``contact`` (4,) is true, with floor forces ``foot_forces`` (4, 3) (default zero).
    Subclasses override :meth:`move` for a base that moves on its own (e.g. along the
    latest reference).
    """

    def __init__(self, context, *, name: str = "fake_world", t0: float = 0.0, dt: float = 0.01,
                 pos=(0.0, 0.0, 0.27), joints: bool = False, contacts: bool = False):
        super().__init__(name, context=context)
        self.t0, self.dt, self.k = float(t0), float(dt), 0
        self.t = self.t0
        self.pos = np.array(pos, float)
        self.yaw, self.vel, self.yaw_rate = 0.0, np.zeros(3), 0.0
        self.q = robot.nominal_stand()[1] if joints else None
        self.contact = np.ones(len(topics.FOOT_ORDER), bool)
        self.foot_forces = np.zeros((len(topics.FOOT_ORDER), 3))
        self.pub_clock = self.create_publisher(Clock, topics.CLOCK, RELIABLE)
        self.pub_odom = self.create_publisher(Odometry, topics.ODOM, RELIABLE)
        self.pub_joints = self.create_publisher(JointState, topics.JOINT_STATES, RELIABLE) if joints else None
        self.pub_contacts = self.create_publisher(JointState, topics.FOOT_CONTACTS, RELIABLE) if contacts else None

    def place(self, x: float, y: float, yaw: float | None = None) -> None:
        """Put the base at (x, y) (and yaw), at rest."""
        self.pos[:2] = x, y
        if yaw is not None:
            self.yaw = float(yaw)
        self.vel[:], self.yaw_rate = 0.0, 0.0

    def odometry(self) -> Odometry:
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        v_body = [c * self.vel[0] + s * self.vel[1], -s * self.vel[0] + c * self.vel[1], self.vel[2]]
        return ros_codec.odometry(self.t, self.pos, [0.0, 0.0, math.sin(self.yaw / 2), math.cos(self.yaw / 2)],
                                  v_body, [0.0, 0.0, self.yaw_rate])

    def publish(self) -> None:
        """/clock, /odom (and /joint_states, /foot_contacts) at the current sim time."""
        self.pub_clock.publish(Clock(clock=ros_codec.to_time(self.t)))
        self.pub_odom.publish(self.odometry())
        if self.pub_joints is not None:
            zeros = np.zeros(len(self.q))
            self.pub_joints.publish(ros_codec.joint_state(self.t, self.q, zeros, zeros))
        if self.pub_contacts is not None:
            self.pub_contacts.publish(ros_codec.foot_contacts(self.t, self.contact, self.foot_forces))

    def move(self) -> None:
        """The base's own motion over the step just begun (default: it stays where it is)."""

    def step(self) -> None:
        self.k += 1
        self.t = self.t0 + self.k * self.dt
        self.move()
        self.publish()


def advance(executor, world: FakeWorld, seconds: float | None = None, until=None, timeout: float = 30.0,
            spins: int = 6) -> None:
    """Step ``world``'s sim time by its dt, running ``spins`` ready callbacks after each step,
    for ``seconds`` of sim time or until ``until()`` (which fails after ``timeout`` s of sim time)."""
    t_end = world.t + (seconds if seconds is not None else timeout)
    while world.t < t_end - 1e-9:
        world.step()
        for _ in range(spins):
            executor.spin_once(timeout_sec=0.0)
        if until is not None and until():
            return
    assert until is None, f"condition not met within {timeout} s of sim time"
