"""body_planner_node in process: sim time driven by the test's /clock (ros_helpers.FakeWorld),
a robot that follows the reference, plans replanned from it at 10 Hz."""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402
from geometry_msgs.msg import PoseStamped  # noqa: E402
from nav_msgs.msg import Path  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from ros_helpers import FakeWorld, advance  # noqa: E402
from std_msgs.msg import Float64MultiArray, String  # noqa: E402
from trajectory_msgs.msg import MultiDOFJointTrajectory  # noqa: E402

from body_planner.body_planner_node import BodyPlannerNode, main  # noqa: E402
from body_planner.core import Mode  # noqa: E402
from legged_density_planner.common import robot  # noqa: E402
from legged_density_planner.ros import codec as ros_codec, params, topics  # noqa: E402
from legged_density_planner.ros.qos import LATCHED, RELIABLE  # noqa: E402

DT = 0.01          # s of sim time per /clock step


class World(FakeWorld):
    """Sim time, a robot that follows the latest reference exactly, a straight-line planner."""

    def __init__(self, context):
        super().__init__(context, name="test_body_planner_world", dt=DT)
        self.pub_plan = self.create_publisher(Path, topics.PLAN, RELIABLE)
        self.references: list[MultiDOFJointTrajectory] = []
        self.gaits: list[str] = []
        self.statuses: list[DiagnosticStatus] = []
        self.create_subscription(MultiDOFJointTrajectory, topics.BODY_REFERENCE, self.references.append,
                                 RELIABLE)
        self.create_subscription(String, topics.GAIT_COMMAND, lambda m: self.gaits.append(m.data), LATCHED)
        self.create_subscription(DiagnosticArray, topics.BODY_PLANNER_STATUS,
                                 lambda m: self.statuses.append(m.status[0]), RELIABLE)
        self.goal = None            # the straight-line planner's goal (None: no plans)
        self.follow = True

    def publish_plan(self, points, frame="odom"):
        msg = Path(header=ros_codec.header(self.t, frame))
        for x, y in points:
            pose = PoseStamped(header=ros_codec.header(self.t, frame))
            pose.pose.position.x, pose.pose.position.y = float(x), float(y)
            pose.pose.orientation.w = 1.0
            msg.poses.append(pose)
        self.pub_plan.publish(msg)

    def move(self):
        if self.follow and self.references:
            reference = ros_codec.base_reference(self.references[-1])
            p, self.yaw, v, self.yaw_rate = reference.sample(self.t)
            self.pos[:2], self.vel[:2] = p[:2], v[:2]

    def step(self):
        super().step()
        if self.goal is not None and self.k % 10 == 0:
            xy = self.pos[:2]
            n = max(1, int(math.ceil(np.linalg.norm(np.subtract(self.goal, xy)) / 0.1)))
            self.publish_plan(xy + np.linspace(0, 1, n + 1)[:, None] * (np.asarray(self.goal) - xy))


@pytest.fixture
def setup(executor):
    def make(**overrides):
        node = BodyPlannerNode(context=executor.context,
                               parameter_overrides=[Parameter(k, value=v) for k, v in overrides.items()])
        world = World(executor.context)
        executor.add_node(node)
        executor.add_node(world)
        return node, world
    return make


def decoded(msg):
    return ros_codec.base_reference(msg)


def test_walks_a_plan_and_stands_at_the_goal(executor, setup):
    node, world = setup()
    advance(executor, world, 0.5)
    assert world.references == [] and world.gaits == []            # no plan: /cmd_vel drives the NMPC
    assert world.statuses and "waiting for a plan" in world.statuses[-1].message
    world.goal = (1.5, 0.0)
    advance(executor, world, until=lambda: world.references)
    first = decoded(world.references[0])
    assert first.times[0] == pytest.approx(world.t, abs=DT + 1e-9)     # starts now ...
    assert np.allclose(first.pos[0, :2], world.pos[:2], atol=1e-6)        # ... at the robot
    assert first.pos[0, 2] == pytest.approx(robot.nominal_stand()[0])
    assert first.times[-1] - first.times[0] >= 1.5
    advance(executor, world, 0.05)
    assert world.gaits == ["trot"]
    advance(executor, world, until=lambda: "stand" in world.gaits, timeout=10.0)
    assert world.gaits == ["trot", "stand"]
    assert np.linalg.norm(world.pos[:2] - world.goal) < node.core.settings.goal_tolerance
    n = len(world.references)
    advance(executor, world, 1.0)                                  # holding: still published
    assert len(world.references) >= n + 15
    hold = decoded(world.references[-1])
    assert np.abs(hold.vel).max() < 1e-9 and np.linalg.norm(hold.pos[0, :2] - world.pos[:2]) < 1e-6
    status = world.statuses[-1]
    assert status.level == DiagnosticStatus.OK and "goal reached" in status.message
    values = {kv.key: kv.value for kv in status.values}
    assert values["mode"] == "holding" and values["gait"] == "stand" and values["goals_reached"] == "1"
    # references are published at publish_rate (20 Hz of sim time), continuous
    stamps = [ros_codec.from_time(m.header.stamp) for m in world.references]
    assert np.median(np.diff(stamps)) == pytest.approx(0.05, abs=1e-6)
    for a, b in zip(world.references[:-1], world.references[1:]):
        ra, rb = decoded(a), decoded(b)
        assert np.linalg.norm(ra.sample(rb.times[0])[0] - rb.pos[0]) < 2e-3


def test_a_stopped_planners_hold_is_reported_as_such(executor, setup):
    """The density planner's hold after a stop (one-point plans, stop_reason on its status):
    the robot stands, the status says the planner stopped, no goal is counted."""
    node, world = setup()
    pub_status = world.create_publisher(DiagnosticArray, topics.PLANNER_STATUS, RELIABLE)
    world.goal = (3.0, 0.0)
    advance(executor, world, 1.0)
    assert world.gaits == ["trot"]
    world.goal = None
    for _ in range(30):                                  # the planner holds the pose from now on
        world.publish_plan([world.pos[:2].copy()])
        pub_status.publish(ros_codec.status(world.t, "density_planner_node", "ERROR", "stopped (no_progress)",
                                            {"stop_reason": "no_progress"}))
        advance(executor, world, 0.1)
    advance(executor, world, until=lambda: "stand" in world.gaits, timeout=5.0)
    advance(executor, world, 0.6)
    status = world.statuses[-1]
    values = {kv.key: kv.value for kv in status.values}
    assert values["mode"] == "holding" and values["goals_reached"] == "0"
    assert status.level == DiagnosticStatus.WARN
    assert "because the planner stopped (no_progress)" in status.message, status.message


def test_bad_paths_are_refused_and_the_last_reference_is_kept(executor, setup):
    node, world = setup()
    world.goal = (3.0, 0.0)
    advance(executor, world, 1.5)
    world.goal = None                                              # only bad plans from now on
    for bad, frame, words in [([], "odom", ["/plan poses", "empty"]),
                              ([(world.pos[0], 0.0), (float("nan"), 0.0)], "odom", ["/plan poses[1]", "nan"]),
                              ([(world.pos[0] + 2.0, 1.0), (3.0, 0.0)], "odom",
                               ["/plan poses[0]", "max_start_offset"]),
                              ([(world.pos[0], 0.0), (3.0, 0.0)], "map", ["frame_id", "'map'"])]:
        n_status, n_ref = len(world.statuses), len(world.references)
        world.publish_plan(bad, frame)
        advance(executor, world, until=lambda n=n_status: any(s.level == DiagnosticStatus.ERROR
                                                               for s in world.statuses[n:]), timeout=0.2)
        error = next(s for s in world.statuses[n_status:] if s.level == DiagnosticStatus.ERROR)
        assert "refused" in error.message and "last good reference kept" in error.message
        for word in words:
            assert word in error.message
        advance(executor, world, 0.1)
        assert len(world.references) > n_ref and node.core.mode is Mode.TRACKING
    assert node.core.counters["paths_refused"] == 4
    # the kept reference went on walking the last good path, continuously
    speeds = [np.linalg.norm(decoded(m).vel[0]) for m in world.references[-6:]]
    assert min(speeds) > 0.4
    for a, b in zip(world.references[:-1], world.references[1:]):
        assert np.linalg.norm(decoded(a).sample(decoded(b).times[0])[0] - decoded(b).pos[0]) < 2e-3


def test_the_density_planners_rings_slow_the_walk_where_they_leave_no_room_to_turn(executor, setup):
    """A ring 0.4 m wide beside the straight way at max_speed 1 m/s: the walk slows to the 0.63
    m/s it leaves room to stop from (2 x 0.5 m/s^2 x 0.4 m) while in it, the status names it;
    bad rings are refused naming the topic and the rings held are kept."""
    node, world = setup(max_speed=1.0, max_yaw_rate=1.5)
    pub_rings = world.create_publisher(Float64MultiArray, topics.PLANNER_RINGS, LATCHED)
    ring = (3.0, 1.1, 0.85, 1.25)
    pub_rings.publish(Float64MultiArray(data=list(ring)))
    advance(executor, world, until=lambda: node.core.rings is not None, timeout=1.0)
    world.goal = (7.0, 0.0)
    speeds = []
    advance(executor, world, until=lambda: (speeds.append((world.pos[:2].copy(), np.linalg.norm(world.vel[:2])))
                                            or "stand" in world.gaits), timeout=20.0)
    pos = np.array([p for p, _ in speeds])
    speed = np.array([v for _, v in speeds])
    in_ring = np.linalg.norm(pos - ring[:2], axis=1) <= ring[3]
    assert in_ring.any() and speed[in_ring].max() <= math.sqrt(0.4) + 0.03
    assert speed[~in_ring].max() > 0.95
    assert node.core.counters["ring_limited"] > 0
    tracking = [s for s in world.statuses if "room to turn" in s.message]
    assert tracking and "in ring 0 at (3.00, 1.10)" in tracking[0].message
    values = {kv.key: kv.value for kv in tracking[0].values}
    assert values["rings"] == "1" and values["tight_rings"] == "1"
    for count, (bad, words) in enumerate([([3.0, 1.1, 0.85], "holds 3 numbers"),
                                          ([3.0, 1.1, 1.5, 1.25], "rings[0]")], start=1):
        pub_rings.publish(Float64MultiArray(data=bad))

        def refused(count=count):
            values = {kv.key: kv.value for kv in world.statuses[-1].values}
            return values.get("refused_planner_rings") == str(count) and values

        advance(executor, world, until=refused, timeout=1.0)
        assert "planner/rings" in refused()["last_refused"] and words in refused()["last_refused"]
        assert np.array_equal(node.core.rings, [ring])


def test_a_stale_plan_gives_a_safe_stop_a_status_and_a_release(executor, setup):
    node, world = setup(release_timeout=2.5)
    world.goal = (5.0, 0.0)
    advance(executor, world, 2.0)
    world.goal = None                                              # the planner went quiet
    t_quiet = world.t
    advance(executor, world, until=lambda: any("plan stale" in s.message for s in world.statuses),
            timeout=1.5)
    stale = next(s for s in world.statuses if "plan stale" in s.message)
    assert stale.level == DiagnosticStatus.WARN and world.t - t_quiet <= 1.2
    advance(executor, world, until=lambda: world.gaits[-1:] == ["stand"], timeout=3.0)
    stop = [decoded(m) for m in world.references
            if ros_codec.from_time(m.header.stamp) >= t_quiet + 1.0]
    speeds = np.array([np.linalg.norm(r.vel[0]) for r in stop])
    assert speeds[0] > 0.4 and speeds[-1] < 0.01 and np.all(np.diff(speeds) < 1e-6)
    assert np.abs(np.diff(speeds) / 0.05).max() <= node.core.settings.max_accel * 1.05
    assert all(np.abs(r.pos[:, 1]).max() < 1e-6 for r in stop)     # stopped on the path
    advance(executor, world, until=lambda: any("released" in s.message for s in world.statuses),
            timeout=3.0)
    n = len(world.references)
    advance(executor, world, 1.2)                                  # nothing more: back to /cmd_vel
    assert len(world.references) == n and node.core.mode is Mode.IDLE
    assert world.statuses[-1].level == DiagnosticStatus.WARN


def test_parameters_are_declared_with_ranges_and_validated(executor, setup):
    node, world = setup()
    descriptor = node.describe_parameter("max_speed")
    assert descriptor.floating_point_range[0].to_value == pytest.approx(1.0)    # the trot's bound
    assert node.get_parameter("smoothing_window").value == 21
    assert node.get_parameter("use_sim_time").value is True
    for name, value, words in [("smoothing_window", 20, ["smoothing_window", "odd", "20"]),
                               ("resume_distance", 0.05, ["resume_distance", "goal_tolerance"]),
                               ("max_speed", float("nan"), ["max_speed", "nan"])]:
        result = node.set_parameters([Parameter(name, value=value)])[0]
        assert not result.successful
        for word in words:
            assert word in result.reason
    assert not node.set_parameters([Parameter("max_speed", value=10.0)])[0].successful   # out of range
    refused = node.set_parameters([Parameter("max_speed", value=1.2)])[0]              # above the trot's bound
    assert not refused.successful and "max_speed" in refused.reason and "1.2" in refused.reason
    assert "1.0" in refused.reason or "1]" in refused.reason, refused.reason
    assert node.set_parameters([Parameter("max_speed", value=1.0)])[0].successful
    assert node.set_parameters([Parameter("max_speed", value=0.3)])[0].successful
    assert node.core.settings.max_speed == 0.3
    with pytest.raises(params.ParameterError, match="release_timeout"):
        BodyPlannerNode(context=executor.context, parameter_overrides=[Parameter("release_timeout", value=0.5)])


def test_main_refuses_a_bad_parameter_and_shuts_down_cleanly(capsys):
    assert main(args=["--ros-args", "-p", "release_timeout:=0.5"]) == 2
    assert "release_timeout" in capsys.readouterr().err and not rclpy.ok()
    errors = []

    def run():
        try:
            errors.append(main(args=["--ros-args", "-p", "max_speed:=0.4"]))
        except BaseException as exc:  # noqa: BLE001 - reported below
            errors.append(exc)

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 10.0
    while not rclpy.ok() and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(0.3)
    rclpy.shutdown()
    thread.join(timeout=10.0)
    assert not thread.is_alive() and errors == [0], errors
