"""density_planner_node: the density planner behind ROS 2 topics (a thin shell over the core).

Inputs: /goal_pose (geometry_msgs/PoseStamped, frame odom), /odom (nav_msgs/Odometry),
obstacles from the parameters ``scenario_file`` and/or ``obstacles`` (flat cx, cy, r, s, ...)
and at run time from /obstacles (std_msgs/Float64MultiArray, rows cx, cy, r, s; a
message replaces the whole set). Obstacle radii are physical; the planner inflates
radius and sensing radius by ``robot_radius``.

Every 1 / replan_rate seconds of the node clock (sim time with use_sim_time) it plans
from the current base position and publishes the feedback plan over ``horizon`` on
/plan/horizon and the whole path to the goal on /plan (nav_msgs/Path; pose stamps are
now + the flow time; orientations are left at identity, the body planner sets yaw),
the density as a 0-100 heat map on /density_grid, the discs on /planner/markers and the
discs the density uses (inflated, rings repaired) on /planner/rings (std_msgs/
Float64MultiArray rows cx, cy, r, s, for the body planner's room to turn; all three when
they change, transient local), and a diagnostic status on /planner/status.

Bad input (a NaN anywhere, a goal inside an inflated unsafe set, sensing_radius not
larger than radius, the robot inside an unsafe set, a bad parameter) is refused with a
logged reason and an ERROR status; the last good goal, obstacles and plan are kept.

With ``restore_assumptions`` (default) the paper's assumptions are restored at every
change of goal, obstacles or parameters (planning.assumptions): sensing radii shrunk,
too-close pairs merged; the status (WARN) and its value ``assumptions`` say which radii
changed, from what to what and why. A robot inside a merged disc (a pocket of posts)
first leaves it along an escape polyline (planning.escape; a WARN status says so). A
goal that cannot be kept outside the rings is
refused (ERROR naming the obstacles and distances; values ``refused_goal`` "x, y" and
``refused_goal_reason`` ``refused_goal:<kind>``). When the progress watch
(planning.watch) or an obstacle update ends the plan, the node publishes plans that hold
the robot's pose and the status value ``stop_reason`` (``saddle``, ``local_maximum``,
``stalled``, ``no_progress``, ``refused_goal:<kind>``, ``refused_start:inside_merged``
where no escape exists; empty while it plans) until the goal or the obstacles change; the
body planner reads it and reports its hold as the planner's stop, not a goal reached. Without
``restore_assumptions``, overlapping rings and a goal in a ring are warnings (WARN).
"""

from __future__ import annotations

import math
import sys
import time

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import OccupancyGrid, Odometry, Path
from rclpy.exceptions import ParameterUninitializedException
from rclpy.parameter import Parameter
from rcl_interfaces.msg import ParameterDescriptor
from std_msgs.msg import Float64MultiArray
from visualization_msgs.msg import MarkerArray

from legged_density_planner.ros import cdr, params, codec as ros_codec, topics
from legged_density_planner.planning.density import (CircularObstacle, grid_bounds, heat_map,
                                            obstacles_from_flat)
from legged_density_planner.planning.planner import FeedbackPlanner, PlannedPath, PlannerSettings
from legged_density_planner.planning.watch import WatchSettings
from legged_density_planner.ros.inputs import InputRefusals, check_frame, check_numbers, check_stamp
from legged_density_planner.ros.node import StackNode
from legged_density_planner.ros.spin import run_node
from legged_density_planner.common.timing import UpdateTimer
from legged_density_planner.ros.qos import LATCHED, RELIABLE
from legged_density_planner.common import scenario

NODE_NAME = "density_planner_node"
_D = PlannerSettings()  # the core's defaults are the node's defaults
_W = WatchSettings()
BIG = 1e9
MAX_GOAL_DISTANCE = 10_000.0   # m: goals and obstacle centres beyond this from the odom origin are refused
MAX_OBSTACLE_RADIUS = 1_000.0  # m: the largest sensing radius of an obstacle on /obstacles
MAX_OBSTACLES = 256            # discs on one /obstacles message
GOAL_MAX_AGE = 60.0            # s: a goal stamped longer ago is refused (stamp 0: unset, taken)

def _extent_problem(v) -> str | None:
    """grid_extent: [0.0] (automatic) or finite x_min < x_max, y_min < y_max within MAX_GOAL_DISTANCE."""
    if list(v) == [0.0]:
        return None
    if len(v) != 4 or not all(math.isfinite(x) and abs(x) <= MAX_GOAL_DISTANCE for x in v):
        return f"needs [0.0] or 4 finite values within {MAX_GOAL_DISTANCE:g} m"
    return None if v[0] < v[2] and v[1] < v[3] else "needs x_min < x_max and y_min < y_max"


SPECS = [
    params.Spec("alpha", 0.2, "exponent of V = ||x - goal||^2 in rho", 1e-6, 100.0),
    params.Spec("gain", _D.gain, "u = gain * grad rho", 1e-6, 1e6),
    params.Spec("saturation", _D.saturation, "inf-norm limit of the flow, m/s", 1e-3, 100.0),
    params.Spec("min_speed", _D.min_speed, "speed floor of the flow, m/s (0: pure flow)", 0.0, 100.0),
    params.Spec("dt", _D.dt, "integration step (euler) / first step (adaptive), s", 1e-5, 10.0),
    params.Spec("method", _D.method, "integrator", choices=("adaptive", "euler")),
    params.Spec("max_steps", _D.max_steps, "integration steps per plan", 1, 10_000_000),
    params.Spec("max_step_length", _D.max_step_length, "longest step (point spacing), m", 1e-4, 100.0),
    params.Spec("horizon", 2.0, "flow time of the feedback plan, s", 1e-3, 1e4),
    params.Spec("replan_rate", 10.0, "replanning cycles per second of the node clock", 0.01, 1000.0),
    params.Spec("goal_tolerance", _D.goal_tolerance, "stop radius around the goal, m", 1e-4, 100.0),
    params.Spec("near_goal_radius", _D.near_goal_radius,
                "Remark 1: pure linear attractor inside this radius, m", 0.0, 100.0),
    params.Spec("near_goal_gain", _D.near_goal_gain, "gain of the linear attractor, 1/s", 1e-6, 1e6),
    params.Spec("robot_radius", 0.35, "inflation of radius and sensing radius, m", 0.0, 100.0),
    params.Spec("restore_assumptions", True,
                "shrink sensing radii / merge close pairs / refuse goals so the paper's assumptions hold"),
    params.Spec("margin", 0.1, "repair margin: narrowest ring, goal-to-ring and merge distance, m",
                1e-4, 10.0),
    params.Spec("critical_point_radius", _W.critical_point_radius,
                "stop when this near a path's critical end point (saddle, trap), m", 1e-3, 100.0),
    params.Spec("critical_point_dwell", _W.critical_point_dwell,
                "for this long, s", 0.0, 1e4),
    params.Spec("progress_timeout", _W.progress_timeout,
                "stop when the distance to the goal has not fallen for this long, s (0: off)", 0.0, 1e6),
    params.Spec("progress_distance", _W.progress_distance,
                "by this much, m", 1e-4, 100.0),
    params.Spec("arrival_radius", _W.arrival_radius,
                "no progress is needed this near the goal, m", 1e-4, 100.0),
    params.Spec("scenario_file", "", "scenario name or YAML path for the obstacles (and goal)",
                read_only=True),
    params.Spec("use_scenario_goal", True, "take the initial goal from the scenario", read_only=True),
    params.Spec("use_scenario_obstacles", True, "take the scenario's obstacles (false: only /obstacles and the "
                "obstacles parameter, e.g. from the obstacle mapper)", read_only=True),
    params.Spec("grid_resolution", 0.1, "cell size of /density_grid, m", 1e-3, 100.0),
    params.Spec("grid_margin", 2.0, "margin of the automatic grid extent, m", 0.0, 1e4),
    params.Spec("grid_extent", [0.0], "x_min, y_min, x_max, y_max of /density_grid ([0.0]: automatic)",
                check=lambda v: _extent_problem(v)),
    params.Spec("marker_height", 0.5, "height of the obstacle cylinders in /planner/markers, m",
                0.0, 100.0),
]
SETTINGS_PARAMETERS = ("gain", "saturation", "min_speed", "dt", "method", "max_steps",
                       "max_step_length", "goal_tolerance", "near_goal_radius", "near_goal_gain")
WATCH_PARAMETERS = ("critical_point_radius", "critical_point_dwell", "progress_timeout",
                    "progress_distance", "arrival_radius")
OBSTACLES_PARAMETER = "obstacles"


def _settings_from(values: dict) -> PlannerSettings:
    return PlannerSettings(**{name: values[name] for name in SETTINGS_PARAMETERS})


def _watch_from(values: dict) -> WatchSettings:
    return WatchSettings(**{name: values[name] for name in WATCH_PARAMETERS})


class DensityPlannerNode(StackNode):
    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **params.sim_time_by_default(kwargs))
        self.specs = SPECS
        self.values = params.declare(self, self.specs)
        self.declare_parameter(OBSTACLES_PARAMETER, Parameter.Type.DOUBLE_ARRAY, ParameterDescriptor(
            description="obstacles as a flat list cx, cy, r, s, ... (physical radii, metres)"))
        self.values[OBSTACLES_PARAMETER] = self._obstacles_parameter()
        params.install_validator(self, self.specs, self._on_parameters)

        self.core = FeedbackPlanner(_settings_from(self.values), alpha=self.values["alpha"],
                                    robot_radius=self.values["robot_radius"],
                                    horizon=self.values["horizon"], margin=self.values["margin"],
                                    restore=self.values["restore_assumptions"],
                                    watch=_watch_from(self.values))
        self.counters = {"goals_refused": 0, "odom_refused": 0, "obstacles_refused": 0,
                         "parameters_refused": 0, "plans": 0, "cycles_without_plan": 0}
        self.last_refusal = ""
        self._refusal_text = ""
        # every refusal gets its status: the planner's inputs are slow (goals, obstacles, /odom read at 10 Hz)
        self.refusals = InputRefusals(self, lambda: self._publish_status("ERROR", self._refusal_text
                                                                         or f"input refused: {self.refusals.last}"),
                                      status_interval=0.0)
        self._logged_goal = None
        self.refused_goal = ("", "")     # (x, y) and the kind of the last goal refused, until one is accepted
        self.stop_reason = ""
        self.timer_stats = UpdateTimer(period_ms=1e3 / self.values["replan_rate"])
        self._visuals_dirty = True
        self._load_world()

        self.pub_plan = self.create_publisher(Path, topics.PLAN, RELIABLE)
        self.pub_horizon = self.create_publisher(Path, topics.PLAN_HORIZON, RELIABLE)
        self.pub_grid = self.create_publisher(OccupancyGrid, topics.DENSITY_GRID, LATCHED)
        self.pub_markers = self.create_publisher(MarkerArray, topics.PLANNER_MARKERS, LATCHED)
        self.pub_rings = self.create_publisher(Float64MultiArray, topics.PLANNER_RINGS, LATCHED)
        self.pub_status = self.create_publisher(DiagnosticArray, topics.PLANNER_STATUS, RELIABLE)
        self.create_subscription(PoseStamped, topics.GOAL_POSE, self._on_goal, RELIABLE)
        self.odom = ros_codec.LatestMessage(self, Odometry, topics.ODOM, RELIABLE)   # read at each replan
        self.create_subscription(Float64MultiArray, topics.OBSTACLES, self._on_obstacles, RELIABLE)
        self.timer = self.create_timer(1.0 / self.values["replan_rate"], self.replan)
        self.get_logger().info(
            f"density planner ready: {len(self.core.obstacles)} obstacles, goal {self.core.goal}, "
            f"replanning at {self.values['replan_rate']:g} Hz, horizon {self.values['horizon']:g} s")

    # ---- parameters -------------------------------------------------------------------
    def _obstacles_parameter(self) -> list[float]:
        try:
            value = self.get_parameter(OBSTACLES_PARAMETER).value
        except ParameterUninitializedException:
            return []
        return list(value or [])

    def _load_world(self) -> None:
        """Obstacles from the scenario file and the ``obstacles`` parameter; the scenario's goal."""
        obstacles: list[CircularObstacle] = []
        goal = None
        name = self.values["scenario_file"]
        if name:

            world = scenario.load_scenario(name)
            if self.values["use_scenario_obstacles"]:
                obstacles.extend(world.obstacles)
            goal = world.goal if self.values["use_scenario_goal"] else None
            if world.robot_radius != self.values["robot_radius"]:
                self.get_logger().warning(
                    f"scenario robot_radius {world.robot_radius} differs from the parameter "
                    f"robot_radius {self.values['robot_radius']}: using the parameter")
        obstacles.extend(obstacles_from_flat(self.values[OBSTACLES_PARAMETER]))
        self.core.set_obstacles(obstacles)
        if goal is not None:
            try:
                self.core.set_goal(goal)
            except ValueError as exc:
                self._note_refused_goal(goal, exc)
                self.get_logger().error(f"scenario goal refused: {exc}")
        for note in self.core.notes():
            self.get_logger().warning(f"assumptions restored: {note}")

    def _on_parameters(self, changes: dict) -> str | None:
        """Validate the whole new parameter set with the core; apply it or give the reason."""
        merged = {**self.values, **changes}
        try:
            settings = _settings_from(merged)
            obstacles = None
            if OBSTACLES_PARAMETER in changes:
                obstacles = obstacles_from_flat(list(changes[OBSTACLES_PARAMETER] or []))
            self.core.configure(settings, alpha=merged["alpha"],
                                robot_radius=merged["robot_radius"], horizon=merged["horizon"],
                                margin=merged["margin"], restore=merged["restore_assumptions"],
                                watch=_watch_from(merged))
        except (ValueError, TypeError) as exc:
            self.counters["parameters_refused"] += 1
            self.last_refusal = f"parameters {sorted(changes)}: {exc}"
            return f"parameter(s) {', '.join(sorted(changes))} refused: {exc}"
        if obstacles is not None:
            self.core.set_obstacles(obstacles)
        if "replan_rate" in changes and changes["replan_rate"] != self.values["replan_rate"]:
            self.timer.cancel()
            self.destroy_timer(self.timer)
            self.timer = self.create_timer(1.0 / changes["replan_rate"], self.replan)
            self.timer_stats.period_ms = 1e3 / changes["replan_rate"]
        self.values = merged
        self._visuals_dirty = True
        return None

    # ---- inputs -----------------------------------------------------------------------
    def _refuse(self, counter: str, what: str, reason: str, topic: str) -> None:
        self.counters[counter] += 1
        self.last_refusal = f"{what}: {reason}"
        self._refusal_text = f"{what} refused: {reason}"
        self.refusals.refuse(topic, reason)
        self._refusal_text = ""


    def _on_goal(self, msg: PoseStamped) -> None:
        """A goal (x, y) in odom; refused when not finite, beyond MAX_GOAL_DISTANCE, stamped
        (0 means unset) more than GOAL_MAX_AGE ago or ahead of the clock, or in another frame."""
        p = msg.pose.position
        try:
            check_numbers(msg)
            check_frame("header.frame_id", msg.header.frame_id, ("", ros_codec.ODOM_FRAME))
            stamp = ros_codec.from_time(msg.header.stamp)
            if stamp != 0.0:
                check_stamp("header.stamp", stamp, self._now(), GOAL_MAX_AGE, ros_codec.STATE_MAX_AHEAD)
            o = msg.pose.orientation
            norm = math.sqrt(o.x * o.x + o.y * o.y + o.z * o.z + o.w * o.w)
            if not abs(norm - 1.0) <= 1e-3:
                raise ValueError(f"pose.orientation must be a unit quaternion (the goal's heading is free, but the "
                                 f"pose must be one), got ({o.x!r}, {o.y!r}, {o.z!r}, {o.w!r})")
            if not max(abs(p.x), abs(p.y)) <= MAX_GOAL_DISTANCE:
                raise ValueError(f"goal ({p.x!r}, {p.y!r}) must be within {MAX_GOAL_DISTANCE:g} m of the odom origin")
        except ValueError as exc:
            self._refuse("goals_refused", "goal", str(exc), topics.GOAL_POSE)
            return
        try:
            self.core.set_goal((p.x, p.y))
        except ValueError as exc:
            self._note_refused_goal((p.x, p.y), exc)
            self._refuse("goals_refused", "goal", str(exc), topics.GOAL_POSE)
            return
        self.refused_goal = ("", "")
        if self.core.goal != self._logged_goal:
            self._logged_goal = self.core.goal
            self.get_logger().info(f"new goal {self.core.goal}")
            for note in self.core.notes():
                self.get_logger().warning(f"assumptions restored: {note}")
        self._visuals_dirty = True
        for warning in self.core.warnings():
            self.get_logger().warning(warning)

    def _note_refused_goal(self, goal, exc: ValueError) -> None:
        """Remember a refused goal for the status: ``refused_goal`` "x, y" and its kind."""
        kind = getattr(exc, "kind", "invalid")
        self.refused_goal = (f"{float(goal[0])!r}, {float(goal[1])!r}", f"refused_goal:{kind}")

    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _on_odom(self, msg: Odometry) -> bool:
        """The robot's pose from /odom (checked as every state input is); False if refused."""
        try:
            pos = ros_codec.checked_odometry(msg, self._now())[0]
            self.core.set_pose((pos[0], pos[1]))
        except ValueError as exc:
            self._refuse("odom_refused", "odometry", str(exc), topics.ODOM)
            return False
        return True

    def _on_obstacles(self, msg: Float64MultiArray) -> None:
        try:
            if len(msg.data) > 4 * MAX_OBSTACLES:
                raise ValueError(f"{topics.OBSTACLES} holds {len(msg.data)} numbers: at most {MAX_OBSTACLES} discs "
                                 f"({4 * MAX_OBSTACLES} numbers)")
            obstacles = obstacles_from_flat(list(msg.data), name=topics.OBSTACLES)
            for i, o in enumerate(obstacles):
                if not (max(abs(o.center[0]), abs(o.center[1])) <= MAX_GOAL_DISTANCE
                        and o.sensing_radius <= MAX_OBSTACLE_RADIUS):
                    raise ValueError(f"{topics.OBSTACLES}[{i}] must lie within {MAX_GOAL_DISTANCE:g} m of the origin "
                                     f"with a sensing radius of at most {MAX_OBSTACLE_RADIUS:g} m, got centre "
                                     f"{tuple(o.center)}, sensing radius {o.sensing_radius!r}")
        except ValueError as exc:
            self._refuse("obstacles_refused", "obstacles", str(exc), topics.OBSTACLES)
            return
        self.core.set_obstacles(obstacles)
        self._visuals_dirty = True
        for note in self.core.notes():
            self.get_logger().warning(f"assumptions restored: {note}")
        for warning in self.core.warnings():
            self.get_logger().warning(warning)

    # ---- the cycle --------------------------------------------------------------------
    def replan(self) -> None:
        now = self._now()
        odom = self.odom.take()
        if odom is not None and self._on_odom(odom):
            # the plan starts at this pose: stamp it no earlier than the pose (a descheduled
            # node runs its /clock callback late; /odom is taken fresh from DDS)
            now = max(now, ros_codec.from_time(odom.header.stamp))
        if self._visuals_dirty and self.core.field is not None:
            self._publish_visuals(now)
        t0 = time.perf_counter()
        result = self.core.replan(now)
        self.timer_stats.add((time.perf_counter() - t0) * 1e3)
        if result.stop_reason != self.stop_reason:
            self.stop_reason = result.stop_reason
            if result.stop_reason:
                self.get_logger().error(result.message)
        if not result.ok:
            self.counters["cycles_without_plan"] += 1
            if result.level == "ERROR":
                self.last_refusal = result.message
                self.get_logger().error(f"no new plan, last good plan kept: {result.message}",
                                        throttle_duration_sec=1.0)
            self._publish_status(result.level, result.message)
            return
        self.counters["plans"] += 1
        self.pub_horizon.publish(self.path_bytes(now, result.horizon_plan))
        self.pub_plan.publish(self.path_bytes(now, result.full_plan))
        for warning in result.warnings:
            self.get_logger().warning(warning, throttle_duration_sec=5.0)
        notes = tuple(f"assumptions restored: {n}" for n in self.core.notes())
        message = "; ".join((result.message,) + result.warnings + notes)
        level = "WARN" if notes and result.level == "OK" else result.level
        self._publish_status(level, message, result)

    # ---- outputs ----------------------------------------------------------------------
    @staticmethod
    def path_bytes(now: float, plan: PlannedPath) -> bytes:
        """The plan as a serialized nav_msgs/Path (pose k stamped now + t_k, identity orientation)."""
        return cdr.encode_path(now, now + plan.times, plan.points)

    def _publish_visuals(self, now: float) -> None:
        field = self.core.field
        self._visuals_dirty = False
        # the discs the density uses, for the body planner's room to turn
        self.pub_rings.publish(Float64MultiArray(data=[float(v) for o in field.obstacles for v in o.as_row()]))
        extent = self.values["grid_extent"]
        try:
            if len(extent) == 4:
                bounds = tuple(extent)
            else:
                bounds = grid_bounds(field, [self.core.pose] if self.core.pose else [],
                                     margin=self.values["grid_margin"])
            grid = heat_map(field, bounds, self.values["grid_resolution"])
        except ValueError as exc:
            self.get_logger().error(f"no density grid: {exc}")
        else:
            self.pub_grid.publish(ros_codec.density_grid(now, grid.origin, grid.resolution, grid.data))
        # the user's goal (an approached goal's density is that of its via point: README "Goals next to an obstacle")
        self.pub_markers.publish(ros_codec.planner_markers(now, self.core.obstacles, field.obstacles, self.core.goal,
                                                           self.values["marker_height"]))

    def _publish_status(self, level: str, message: str, result=None) -> None:
        values = dict(self.counters)
        stop_reason = self.stop_reason
        if not stop_reason and self.core.goal is None and self.refused_goal[1]:
            stop_reason = self.refused_goal[1]     # nothing to walk to: the refusal ends the run
        values.update(goal=self.core.goal, pose=self.core.pose, obstacles=len(self.core.obstacles),
                      last_refusal=self.last_refusal, stop_reason=stop_reason, **self.refusals.status_values(),
                      refused_goal=self.refused_goal[0], refused_goal_reason=self.refused_goal[1],
                      assumptions="; ".join(self.core.notes()), **self.timer_stats.status_values())
        if result is not None and result.full_plan is not None:
            values.update(reason=result.full_plan.reason.value,
                          full_path_length=f"{result.full_plan.length:.3f}",
                          horizon_points=len(result.horizon_plan.points),
                          min_clearance=f"{result.full_plan.min_clearance:.3f}")
        now = self.get_clock().now().nanoseconds * 1e-9
        self.pub_status.publish(ros_codec.status(now, NODE_NAME, level, message, values))


    def destroy_node(self):
        self.odom.destroy()      # the hidden node of the polled /odom subscription
        return super().destroy_node()

def main(args=None) -> int:
    return run_node(DensityPlannerNode, "density_planner_node", args)


if __name__ == "__main__":
    sys.exit(main())
