"""density_planner_node in-process, on the sim time and odometry of ros_helpers.FakeWorld:
plans from the odometry, keeps the last good state on bad input."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402
from geometry_msgs.msg import PoseStamped  # noqa: E402
from nav_msgs.msg import OccupancyGrid, Path  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402
from ros_helpers import FakeWorld, advance  # noqa: E402
from std_msgs.msg import Float64MultiArray  # noqa: E402
from visualization_msgs.msg import Marker, MarkerArray  # noqa: E402

from legged_density_planner.planning.density import grid_bounds, heat_map  # noqa: E402
from legged_density_planner.planning.planner_node import DensityPlannerNode, main  # noqa: E402
from legged_density_planner.ros import codec as ros_codec, topics  # noqa: E402
from legged_density_planner.ros.qos import LATCHED, RELIABLE  # noqa: E402

PAPER_OBSTACLES = [3.0, 0.1, 0.5, 1.5, 7.0, -1.0, 0.5, 1.5]  # physical (cx, cy, r, s) rows
INFLATED = [((3.0, 0.1), 0.85), ((7.0, -1.0), 0.85)]


class World(FakeWorld):
    """Sim time and odometry (FakeWorld), goals and obstacles; records what the planner publishes."""

    def __init__(self, context, t0: float = 0.0):
        super().__init__(context, name="test_planner_world", t0=t0)
        self.pub_goal = self.create_publisher(PoseStamped, topics.GOAL_POSE, RELIABLE)
        self.pub_obstacles = self.create_publisher(Float64MultiArray, topics.OBSTACLES, RELIABLE)
        self.plans: list[Path] = []
        self.horizons: list[Path] = []
        self.statuses: list[DiagnosticStatus] = []
        self.grid: OccupancyGrid | None = None
        self.markers: MarkerArray | None = None
        self.create_subscription(Path, topics.PLAN, self.plans.append, RELIABLE)
        self.create_subscription(Path, topics.PLAN_HORIZON, self.horizons.append, RELIABLE)
        self.create_subscription(DiagnosticArray, topics.PLANNER_STATUS,
                                 lambda m: self.statuses.append(m.status[0]), RELIABLE)
        self.create_subscription(OccupancyGrid, topics.DENSITY_GRID,
                                 lambda m: setattr(self, "grid", m), LATCHED)
        self.create_subscription(MarkerArray, topics.PLANNER_MARKERS,
                                 lambda m: setattr(self, "markers", m), LATCHED)
        self.rings: list[float] | None = None
        self.create_subscription(Float64MultiArray, topics.PLANNER_RINGS,
                                 lambda m: setattr(self, "rings", list(m.data)), LATCHED)

    def send_goal(self, x: float, y: float, frame: str = "odom") -> None:
        msg = PoseStamped()
        msg.header.frame_id = frame
        msg.pose.position.x, msg.pose.position.y = x, y
        msg.pose.orientation.w = 1.0
        self.pub_goal.publish(msg)

    def send_obstacles(self, rows) -> None:
        self.pub_obstacles.publish(Float64MultiArray(data=[float(v) for v in rows]))


def spin_until(executor, world, predicate, timeout: float = 15.0) -> None:
    """Advance sim time until ``predicate()`` (``timeout`` in s of sim time)."""
    advance(executor, world, until=predicate, timeout=timeout)


def points(path: Path) -> np.ndarray:
    return np.array([[p.pose.position.x, p.pose.position.y] for p in path.poses])


def stamps(path: Path) -> np.ndarray:
    return np.array([p.header.stamp.sec + 1e-9 * p.header.stamp.nanosec for p in path.poses])


def _through_dds(msg):
    """``msg`` as a subscriber gets it (float32 fields rounded)."""
    return deserialize_message(serialize_message(msg), type(msg))


def assert_avoids(pts: np.ndarray, discs) -> None:
    for center, radius in discs:
        c = np.asarray(center)
        a, b = pts[:-1], pts[1:]
        d = b - a
        u = np.clip(np.sum((c - a) * d, axis=1) / np.maximum(np.sum(d * d, axis=1), 1e-300), 0, 1)
        closest = a + u[:, None] * d
        assert np.min(np.linalg.norm(closest - c, axis=1)) > radius
        assert np.min(np.linalg.norm(pts - c, axis=1)) > radius


@pytest.fixture
def setup(executor):
    node = DensityPlannerNode(context=executor.context, parameter_overrides=[
        Parameter("obstacles", Parameter.Type.DOUBLE_ARRAY, PAPER_OBSTACLES),
        Parameter("replan_rate", value=20.0),
    ])
    world = World(executor.context)
    executor.add_node(node)
    executor.add_node(world)
    return node, world


def wait_for_new_plan(executor, world, predicate=lambda plan: True, timeout=15.0) -> Path:
    n = len(world.plans)
    spin_until(executor, world, lambda: len(world.plans) > n and predicate(world.plans[-1]), timeout)
    return world.plans[-1]


def wait_for_plan_after(executor, world, node, condition, timeout=15.0) -> Path:
    """The first plan made after ``condition()`` became true (plans already in flight, made
    before, are skipped by their stamp)."""
    spin_until(executor, world, condition, timeout)
    t0 = node.get_clock().now().nanoseconds * 1e-9

    def stamp(path):
        return path.header.stamp.sec + 1e-9 * path.header.stamp.nanosec

    return wait_for_new_plan(executor, world, lambda p: stamp(p) > t0, timeout)


def test_plan_from_the_current_pose_to_the_goal(executor, setup):
    node, world = setup
    spin_until(executor, world, lambda: any("waiting for a goal" in s.message for s in world.statuses))
    world.send_goal(10.0, 0.0)
    plan = wait_for_new_plan(executor, world)
    pts = points(plan)
    assert np.allclose(pts[0], [0.0, 0.0])
    assert np.linalg.norm(pts[-1] - [10.0, 0.0]) <= 0.05
    assert_avoids(pts, INFLATED)
    assert plan.header.frame_id == "odom"
    t = stamps(plan)
    assert np.all(np.diff(t) > 0)
    # the feedback plan over the horizon (2 s default) from the same pose
    spin_until(executor, world, lambda: len(world.horizons) > 0)
    horizon = world.horizons[-1]
    h = points(horizon)
    assert np.allclose(h[0], [0.0, 0.0]) and len(h) >= 3
    assert stamps(horizon)[-1] - stamps(horizon)[0] == pytest.approx(2.0, abs=1e-6)
    # status, grid and markers
    spin_until(executor, world, lambda: world.grid is not None and world.markers is not None)
    spin_until(executor, world, lambda: any(s.level == DiagnosticStatus.OK and "goal_reached" in s.message
                                     for s in world.statuses))
    grid = world.grid
    data = np.array(grid.data)
    assert grid.info.width * grid.info.height == data.size and data.min() >= 0 and data.max() == 100
    namespaces = [m.ns for m in world.markers.markers if m.action != Marker.DELETEALL]
    assert namespaces.count("physical") == 2 and namespaces.count("inflated") == 2
    assert namespaces.count("sensing") == 2
    discs = [m for m in world.markers.markers if m.action == Marker.ADD]
    physical = [m.scale.x / 2 for m in discs if m.ns == "physical"]
    inflated = [m.scale.x / 2 for m in discs if m.ns == "inflated"]
    assert [m.action for m in world.markers.markers].count(Marker.DELETEALL) == 1
    assert world.markers.markers[0].action == Marker.DELETEALL
    assert physical == pytest.approx([0.5, 0.5]) and inflated == pytest.approx([0.85, 0.85])
    # both are the codec's encoders of the core's numbers, unchanged on the way
    stamp = ros_codec.from_time(grid.header.stamp)
    field = node.core.field
    heat = heat_map(field, grid_bounds(field, [(0.0, 0.0)], margin=node.values["grid_margin"]),
                    node.values["grid_resolution"])
    assert grid == _through_dds(ros_codec.density_grid(stamp, heat.origin, heat.resolution, heat.data))
    assert (grid.info.width, grid.info.height) == (heat.width, heat.height)
    assert world.markers == _through_dds(ros_codec.planner_markers(
        stamp, node.core.obstacles, field.obstacles, field.goal, node.values["marker_height"]))
    # the discs the density uses, for the body planner's room to turn: inflated by robot_radius
    assert world.rings == [v for o in field.obstacles for v in o.as_row()]
    assert world.rings[2:4] == pytest.approx([0.85, 1.85])

    # moving the odometry moves the start of the next plan
    world.place(1.0, 2.0)
    plan = wait_for_new_plan(executor, world, lambda p: np.allclose(points(p)[0], [1.0, 2.0]))
    assert np.linalg.norm(points(plan)[-1] - [10.0, 0.0]) <= 0.05
    assert_avoids(points(plan), INFLATED)


def test_bad_goals_are_refused_and_the_old_plan_stays(executor, setup):
    node, world = setup
    world.send_goal(10.0, 0.0)
    wait_for_new_plan(executor, world)
    for bad, words in [((3.2, 0.3), ["inside", "obstacles[0]"]),      # inside an inflated disc
                       ((3.6, 0.1), ["inside", "obstacles[0]"]),      # only inside the inflation
                       ((float("nan"), 1.0), ["pose.position.x", "nan"]),
                       ((1.0, float("inf")), ["pose.position.y", "inf"])]:
        n_status = len(world.statuses)
        world.send_goal(*bad)
        spin_until(executor, world, lambda: any(s.level == DiagnosticStatus.ERROR
                                         for s in world.statuses[n_status:]))
        error = next(s for s in world.statuses[n_status:] if s.level == DiagnosticStatus.ERROR)
        assert "goal refused" in error.message
        for word in words:
            assert word in error.message
        plan = wait_for_new_plan(executor, world)
        assert np.linalg.norm(points(plan)[-1] - [10.0, 0.0]) <= 0.05  # the old goal is kept
    world.send_goal(5.0, 5.0, frame="map")
    spin_until(executor, world, lambda: any("frame_id 'map'" in s.message for s in world.statuses))
    assert node.counters["goals_refused"] == 5
    assert node.core.goal == (10.0, 0.0)


def test_robot_inside_an_unsafe_set_keeps_the_last_plan(executor, setup):
    node, world = setup
    world.send_goal(10.0, 0.0)
    wait_for_new_plan(executor, world)
    world.place(3.0, 0.6)  # inside the inflated disc (r = 0.85) around (3, 0.1)
    spin_until(executor, world, lambda: any("robot pose refused" in s.message for s in world.statuses))
    refused = [s for s in world.statuses if "robot pose refused" in s.message][0]
    assert refused.level == DiagnosticStatus.ERROR and "obstacles[0]" in refused.message
    c0 = node.counters["cycles_without_plan"]
    spin_until(executor, world, lambda: node.counters["cycles_without_plan"] >= c0 + 3)  # drain in-flight
    n_plans = len(world.plans)
    spin_until(executor, world, lambda: node.counters["cycles_without_plan"] >= c0 + 8)
    assert len(world.plans) == n_plans  # no new plan while the robot is inside
    assert all(np.allclose(points(p)[0], [0.0, 0.0]) for p in world.plans)
    assert node.core.last_good.full_plan is not None
    assert np.allclose(node.core.last_good.full_plan.points[0], [0.0, 0.0])
    world.place(0.5, 0.0)  # back outside: plans resume
    wait_for_new_plan(executor, world, lambda p: np.allclose(points(p)[0], [0.5, 0.0]))


def test_obstacles_change_at_run_time_and_bad_ones_are_refused(executor, setup):
    node, world = setup
    world.send_goal(10.0, 0.0)
    wait_for_new_plan(executor, world)
    # one new disc on the straight line; the plan goes around it
    world.send_obstacles([5.0, 0.4, 1.0, 2.0])
    plan = wait_for_plan_after(executor, world, node, lambda: len(node.core.obstacles) == 1)
    assert_avoids(points(plan), [((5.0, 0.4), 1.35)])
    assert np.linalg.norm(points(plan)[-1] - [10.0, 0.0]) <= 0.05
    for bad, words in [([5.0, 0.0, 1.0, 1.0], ["sensing_radius", "1.0"]),
                       ([5.0, float("nan"), 1.0, 2.0], ["center[1]", "nan"]),
                       ([5.0, 0.0, 1.0], ["multiple of 4"])]:
        n_status = len(world.statuses)
        world.send_obstacles(bad)
        spin_until(executor, world, lambda: any(s.level == DiagnosticStatus.ERROR
                                         for s in world.statuses[n_status:]))
        error = next(s for s in world.statuses[n_status:] if s.level == DiagnosticStatus.ERROR)
        assert "obstacles refused" in error.message
        for word in words:
            assert word in error.message
    assert [o.as_row() for o in node.core.obstacles] == [(5.0, 0.4, 1.0, 2.0)]
    # overlapping sensing regions: repaired (radii shrunk), planned, with a warning that says so
    world.send_obstacles([4.0, 2.0, 0.5, 1.5, 4.0, -1.5, 0.5, 1.5])
    spin_until(executor, world, lambda: any(s.level == DiagnosticStatus.WARN and "overlap" in s.message
                                     for s in world.statuses[-3:]))
    wait_for_new_plan(executor, world)
    # a goal inside a sensing region: repaired, planned, with a warning that says so
    world.send_obstacles([11.0, 0.0, 0.3, 1.5])
    spin_until(executor, world, lambda: any(s.level == DiagnosticStatus.WARN and "sensing region" in s.message
                                     for s in world.statuses[-3:]))


def values_of(status) -> dict:
    return {kv.key: kv.value for kv in status.values}


def test_assumptions_are_restored_and_stops_are_reported(executor):
    """A goal in a sensing region: the radius shrinks, the status says from what to what
    and why, the plan reaches the goal. A goal inside a disc: refused, named; one too close
    to it for a ring: approached through a via point. The
    repair off: the trap is reported in bounded time (no_progress for a robot that does
    not move, local_maximum at the trap) and the plans hold the pose."""
    node = DensityPlannerNode(context=executor.context, parameter_overrides=[
        Parameter("obstacles", Parameter.Type.DOUBLE_ARRAY, [5.0, 0.0, 0.5, 1.5]),
        Parameter("replan_rate", value=20.0), Parameter("progress_timeout", value=2.0)])
    world = World(executor.context)
    executor.add_node(node)
    executor.add_node(world)
    world.place(0.0, 0.3)
    # a goal inside the inflated disc before any goal: refused, the run has nothing to do
    world.send_goal(5.0, 0.8)
    spin_until(executor, world, lambda: any(values_of(s).get("stop_reason") == "refused_goal:inside_unsafe"
                                            for s in world.statuses))
    error = next(s for s in world.statuses if "goal refused" in s.message)
    assert "obstacles[0]" in error.message and "0.800 m from its centre" in error.message
    assert values_of(world.statuses[-1])["refused_goal"] == "5.0, 0.8"
    # 0.05 m outside it, too close for a ring: approached (a via point, then a clear straight segment)
    world.send_goal(5.0, 0.9)
    plan = wait_for_new_plan(executor, world, lambda p: np.linalg.norm(points(p)[-1] - [5.0, 0.9]) <= 0.05)
    assert_avoids(points(plan), [((5.0, 0.0), 0.85)])
    spin_until(executor, world, lambda: "approach:" in world.statuses[-1].message)
    assert world.statuses[-1].level == DiagnosticStatus.WARN
    assert values_of(world.statuses[-1])["refused_goal"] == ""
    # the goal 1.2 m behind the disc, inside its sensing region
    world.send_goal(6.2, 0.0)
    plan = wait_for_new_plan(executor, world, lambda p: np.linalg.norm(points(p)[-1] - [6.2, 0.0]) <= 0.05)
    assert_avoids(points(plan), [((5.0, 0.0), 0.85)])
    spin_until(executor, world, lambda: "1.850 -> 1.100" in values_of(world.statuses[-1]).get("assumptions", ""))
    spin_until(executor, world, lambda: world.rings == pytest.approx([5.0, 0.0, 0.85, 1.1]))   # the repaired ring
    last = world.statuses[-1]
    assert last.level == DiagnosticStatus.WARN and "inside its sensing region" in last.message
    assert values_of(last)["stop_reason"] == "" and values_of(last)["refused_goal"] == ""
    # the repair off: the flow ends at a spurious maximum; the robot (not moving) makes no progress
    assert node.set_parameters([Parameter("restore_assumptions", value=False)])[0].successful
    spin_until(executor, world, lambda: values_of(world.statuses[-1]).get("stop_reason") == "no_progress",
               timeout=5.0)
    assert world.statuses[-1].level == DiagnosticStatus.ERROR and "no progress" in world.statuses[-1].message
    hold = wait_for_new_plan(executor, world)
    assert np.allclose(points(hold), [[0.0, 0.3]]) and np.allclose(points(world.horizons[-1]), [[0.0, 0.3]])
    # a new goal plans again; a robot put at the trap is stopped there after the dwell
    world.send_goal(6.3, 0.0)
    plan = wait_for_new_plan(executor, world, lambda p: len(p.poses) > 1)
    trap = points(plan)[-1]
    assert np.linalg.norm(trap - [6.3, 0.0]) > 0.3
    world.place(*trap)
    spin_until(executor, world, lambda: values_of(world.statuses[-1]).get("stop_reason") == "local_maximum",
               timeout=5.0)
    hold = wait_for_new_plan(executor, world)
    assert np.allclose(points(hold), [trap], atol=1e-6)


def test_parameters_are_validated_and_applied(executor, setup):
    node, world = setup
    world.send_goal(10.0, 0.0)
    wait_for_new_plan(executor, world)
    for name, value, words in [
        ("alpha", -1.0, ["alpha", "-1.0"]),
        ("alpha", 0.0, ["alpha"]),
        ("gain", float("nan"), ["gain", "nan"]),
        ("horizon", 0.0, ["horizon"]),
        ("method", "rk45", ["method", "rk45"]),
        ("min_speed", 5.0, ["min_speed", "5.0"]),  # in range, but above the saturation
        ("max_steps", 0, ["max_steps", "0"]),
        ("grid_extent", [1.0, 2.0], ["grid_extent"]),
        ("obstacles", [1.0, 1.0, 1.0, 0.5], ["obstacles", "sensing_radius", "0.5"]),
        ("margin", 0.0, ["margin"]),
        ("critical_point_dwell", -1.0, ["critical_point_dwell"]),
    ]:
        result = node.set_parameters([Parameter(name, value=value)])[0]
        assert not result.successful, (name, value)
        for word in words:
            assert word in result.reason, (name, result.reason)
    assert node.core.alpha == 0.2 and node.core.settings.gain == 20.0
    # a good change is applied: a 1 s horizon
    assert node.set_parameters([Parameter("horizon", value=1.0)])[0].successful
    def duration(path):
        return stamps(path)[-1] - stamps(path)[0]

    spin_until(executor, world, lambda: bool(world.horizons) and abs(duration(world.horizons[-1]) - 1.0) < 1e-6)
    spin_until(executor, world, lambda: len(world.horizons) >= 3)  # and it stays so
    assert duration(world.horizons[-1]) == pytest.approx(1.0, abs=1e-6)
    # new obstacles by parameter
    assert node.set_parameters([Parameter("obstacles", Parameter.Type.DOUBLE_ARRAY,
                                          [5.0, 0.0, 0.5, 1.5])])[0].successful
    plan = wait_for_plan_after(executor, world, node, lambda: len(node.core.obstacles) == 1)
    assert_avoids(points(plan), [((5.0, 0.0), 0.85)])
    # the replanning rate can change (a new timer on the node clock), and plans keep coming
    assert node.timer.timer_period_ns == pytest.approx(1e9 / 20.0)
    assert node.set_parameters([Parameter("replan_rate", value=4.0)])[0].successful
    assert node.timer.timer_period_ns == pytest.approx(1e9 / 4.0)
    n = len(world.plans)
    spin_until(executor, world, lambda: len(world.plans) >= n + 3)


def test_scenario_file_gives_obstacles_and_goal(executor):
    node = DensityPlannerNode(context=executor.context, parameter_overrides=[
        Parameter("scenario_file", value="paper_two_obstacles")])
    world = World(executor.context)
    executor.add_node(node)
    executor.add_node(world)
    assert node.core.goal == (10.0, 0.0) and len(node.core.obstacles) == 2
    plan = wait_for_new_plan(executor, world)
    assert_avoids(points(plan), INFLATED)
    assert np.linalg.norm(points(plan)[-1] - [10.0, 0.0]) <= 0.05


def test_main_spins_and_shuts_down_cleanly():
    """main() inits the default context, spins, and returns on an external shutdown."""
    errors = []

    def run():
        try:
            main(args=["--ros-args", "-p", "replan_rate:=5.0"])
        except BaseException as exc:  # noqa: BLE001 - reported below
            errors.append(exc)

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 10.0
    while not rclpy.ok() and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(0.5)
    rclpy.shutdown()
    thread.join(timeout=10.0)
    assert not thread.is_alive() and not errors, errors


def test_replanning_runs_on_sim_time(executor):
    """With use_sim_time the replanning timer follows /clock: no /clock, no plans; plan
    stamps are sim time."""
    node = DensityPlannerNode(context=executor.context, parameter_overrides=[
        Parameter("obstacles", Parameter.Type.DOUBLE_ARRAY, PAPER_OBSTACLES),
        Parameter("use_sim_time", value=True), Parameter("replan_rate", value=10.0)])
    world = World(executor.context, t0=100.0)
    executor.add_node(node)
    executor.add_node(world)
    world.send_goal(10.0, 0.0)
    deadline = time.monotonic() + 1.0
    while time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.02)
    assert world.plans == []  # sim time stands still
    spin_until(executor, world, lambda: len(world.plans) >= 3)
    stamp = world.plans[-1].header.stamp
    assert 100.0 <= stamp.sec + 1e-9 * stamp.nanosec <= world.t
