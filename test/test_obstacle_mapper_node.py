"""obstacle_mapper_node in-process: scans made by geometry (scan_truth) and the odometry of
ros_helpers.FakeWorld in, /obstacles, the markers, /map/seen and its status out; bad scans
refused and counted with the map kept."""

from __future__ import annotations

import math

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from nav_msgs.msg import OccupancyGrid  # noqa: E402
from ros_helpers import FakeWorld, advance  # noqa: E402
from scan_truth import true_ranges  # noqa: E402
from sensor_msgs.msg import LaserScan  # noqa: E402
from std_msgs.msg import Float64MultiArray  # noqa: E402
from visualization_msgs.msg import MarkerArray  # noqa: E402

from legged_density_planner.common.interfaces import obstacles_from_flat  # noqa: E402
from legged_density_planner.common.lidar import LidarSpec  # noqa: E402
from legged_density_planner.ros import codec as ros_codec, topics  # noqa: E402
from legged_density_planner.ros.qos import LATCHED, RELIABLE  # noqa: E402
from obstacle_mapper.mapper_node import ObstacleMapperNode  # noqa: E402

SPEC = LidarSpec()
WORLD = [(3.0, 0.1, 0.5), (7.0, -1.0, 0.5)]


class World(FakeWorld):
    """Odometry (FakeWorld) and a scan of WORLD every third step (33 Hz); records the outputs."""

    def __init__(self, context):
        super().__init__(context, name="test_mapper_world", pos=(0.0, 0.0, 0.3))
        self.rng = np.random.default_rng(0)
        self.pub_scan = self.create_publisher(LaserScan, topics.SCAN, RELIABLE)
        self.obstacles: list[list[float]] = []
        self.statuses = []
        self.seen = None
        self.markers = None
        self.bad_scan = None          # a function of the LaserScan to send instead, once
        self.create_subscription(Float64MultiArray, topics.OBSTACLES, lambda m: self.obstacles.append(list(m.data)),
                                 RELIABLE)
        self.create_subscription(DiagnosticArray, topics.MAPPER_STATUS, lambda m: self.statuses.append(m.status[0]),
                                 RELIABLE)
        self.create_subscription(OccupancyGrid, topics.SEEN_MAP, lambda m: setattr(self, "seen", m), LATCHED)
        self.create_subscription(MarkerArray, topics.MAPPED_OBSTACLE_MARKERS, lambda m: setattr(self, "markers", m),
                                 LATCHED)

    def publish(self) -> None:
        if self.k % 3 == 0:      # the scan first: the mapper waits for the /odom of its stamp
            r = true_ranges(SPEC, self.pos, (0.0, 0.0, self.yaw), WORLD)
            finite = np.isfinite(r)
            r[finite] += self.rng.normal(0, 0.01, int(finite.sum()))
            msg = ros_codec.laser_scan(self.t, SPEC, r)
            if self.bad_scan is not None:
                msg, self.bad_scan = self.bad_scan(msg), None
            self.pub_scan.publish(msg)
        super().publish()

    def values(self) -> dict:
        return {kv.key: kv.value for kv in self.statuses[-1].values}


@pytest.fixture
def world(ros_context, executor):
    w = World(ros_context)
    node = ObstacleMapperNode(context=ros_context)
    executor.add_node(w)
    executor.add_node(node)
    return w, node


def test_the_node_maps_the_world_and_publishes_it(world, executor):
    w, node = world
    advance(executor, w, seconds=1.5)
    assert w.obstacles, "no /obstacles"
    got = obstacles_from_flat(w.obstacles[-1])
    assert len(got) == 2
    for o, (cx, cy, r) in zip(sorted(got, key=lambda o: o.center[0]), WORLD):
        assert math.dist(o.center, (cx, cy)) + r <= o.radius < r + 0.15      # holds the cylinder, not much more
        assert o.sensing_radius == pytest.approx(o.radius + 0.5)
    assert len(w.obstacles) <= 5, "refinements below publish_tolerance are not published"
    assert w.seen is not None and ros_codec.decode_seen_map(w.seen).seen_fraction() > 0.05
    assert {m.ns for m in w.markers.markers} >= {"mapped", "fit"}
    v = w.values()
    assert int(v["obstacles"]) == 2 and int(v["scans"]) >= 30 and v["update_ms_median"]
    assert node.core.counters["scans"] >= 45
    assert "first_seen" in v["obstacle_0"] and w.statuses[-1].level == b"\x00"


@pytest.mark.parametrize("mutate, reason", [
    (lambda m: _set(m, ranges=[float("nan")] * 1081), "content"),
    (lambda m: _set(m, ranges=[1.0] * 10), "content"),
    (lambda m: _set(m, angle_increment=-m.angle_increment), "content"),
    (lambda m: _frame(m, "base"), "content"),
    (lambda m: _stamp(m, -5.0), "stamp"),
    (lambda m: _stamp(m, +5.0), "stamp"),
])
def test_a_bad_scan_is_refused_counted_and_the_map_kept(world, executor, mutate, reason):
    w, node = world
    advance(executor, w, seconds=1.0)
    before = node.core.rows()
    w.bad_scan = mutate
    advance(executor, w, seconds=0.05)
    assert node.scan_refusals.get(reason) == 1
    assert node.core.rows() == pytest.approx(before, abs=0.02)
    node.publish_status()
    executor.spin_once(timeout_sec=0.0)
    st = w.statuses[-1]
    assert st.level == b"\x01" and "scans refused" in st.message
    assert int(w.values()[f"refused_scans_{reason}"]) == 1 and int(w.values()["refused_scan"]) == 1


def test_a_scan_without_a_pose_is_refused(ros_context, executor):
    node = ObstacleMapperNode(context=ros_context)
    w = World(ros_context)
    executor.add_node(node)
    executor.add_node(w)
    w.pub_scan.publish(ros_codec.laser_scan(0.0, SPEC, np.full(1081, np.inf)))   # no /odom ever
    for _ in range(30):
        executor.spin_once(timeout_sec=0.0)
    w.t = 1.0
    w.publish()       # the clock moves on past pose_wait: the scan cannot wait any longer
    for _ in range(30):
        executor.spin_once(timeout_sec=0.0)
    assert node.scan_refusals.get("no_pose") == 1


def _set(msg, **fields):
    for k, v in fields.items():
        setattr(msg, k, v)
    return msg


def _frame(msg, frame):
    msg.header.frame_id = frame
    return msg


def _stamp(msg, dt):
    t = ros_codec.from_time(msg.header.stamp) + dt
    msg.header.stamp = ros_codec.to_time(max(t, 0.0))
    return msg


def test_parameters_at_run_time_are_checked_as_a_whole(world, executor):
    from rclpy.parameter import Parameter

    w, node = world
    ok = node.set_parameters([Parameter("breakpoint_angle_deg", value=15.0)])[0]
    assert ok.successful and node.core.settings.breakpoint_angle_deg == 15.0
    bad = node.set_parameters([Parameter("radius_min", value=2.0)])[0]
    assert not bad.successful and "radius_max must be > radius_min" in bad.reason
    assert node.core.settings.radius_min == 0.03
    advance(executor, w, seconds=0.5)
    assert len(node.core.obstacles()) == 2
