"""The supervisor of a run: sends the goal, follows the robot (its true motion,
/ground_truth/odom), measures what the summary says, and the state estimate (/odom)
against the truth."""

from __future__ import annotations

import math
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry, Path as PathMsg
from rclpy.parameter import Parameter
from trajectory_msgs.msg import MultiDOFJointTrajectory

from legged_density_planner.ros import cdr, codec as ros_codec, layout, params, topics
from legged_density_planner.ros.node import StackNode
from legged_density_planner.ros.qos import LATEST, RELIABLE
from legged_density_planner.stack.report import (FALL_HEIGHT, WindowSpeed, bridge_laid_down, estimation_errors,
                                                 odom_sample)

#: Sim seconds a run goes on after the planner stopped, at most, for the robot to stand.
PLANNER_STOP_GRACE_S = 3.0
TRUTHS_KEPT = 200   # true samples kept to match an estimate of the same stamp that comes later
STATUS_TOPICS = {"planner": topics.PLANNER_STATUS, "nmpc": topics.MPC_STATUS, "wbc": topics.WBC_STATUS,
                 "estimator": topics.ESTIMATOR_STATUS}


def _odometry(raw: bytes | None) -> cdr.OdometryData | None:
    """The arrays of an Odometry's bytes; None when nothing new came, and for bytes that are
    not an Odometry (the bridge and the estimator never send such; the run's judge leaves
    them out rather than guess from them)."""
    if raw is None:
        return None
    try:
        return cdr.decode_odometry(raw)
    except ValueError:
        return None


class Supervisor:
    """A node of the bringup: sends goals, follows the run, measures what the summary says."""

    def __init__(self, context, world, options):
        # a tool's node: no parameter services and (as every stack node) no type-description
        # service (in a lockstep process every service is in each executor pass's wait set;
        # README "Status"); and no sim time: it goes by the stamps of what it reads, and a /clock
        # subscription would wake its executor at every /clock for nothing
        self.node = StackNode("supervisor", **params.sim_time_by_default(
            {"context": context, "start_parameter_services": False,
             "parameter_overrides": [Parameter("use_sim_time", value=False)]}))
        self.world, self.options = world, options
        self.goal = tuple(world.goal)
        self.pending_goals = sorted(options.goal_changes)
        self.pub_goal = self.node.create_publisher(PoseStamped, topics.GOAL_POSE, RELIABLE)
        # the robot's true motion is what the run is judged on; /odom (the estimate) against it
        # (both read as bytes, into arrays: an rclpy Odometry object costs several times more)
        self.latest_truth = ros_codec.LatestMessage(self.node, Odometry, topics.GROUND_TRUTH_ODOM, RELIABLE,
                                                    faults=False)
        self.latest_odom = ros_codec.LatestMessage(self.node, Odometry, topics.ODOM, RELIABLE, faults=False)
        self.estimated = options.state == "estimated"
        self.truths: dict = {}              # stamp -> (pos, quat, world velocity) of recent truths
        self.estimation_pairs: list = []    # (truth, estimate) at equal stamps
        # the newest body reference, taken at each tick (no executor wake-up per message)
        self.latest_reference = ros_codec.LatestMessage(self.node, MultiDOFJointTrajectory, topics.BODY_REFERENCE,
                                                        LATEST, faults=False)
        self.latest_plan = ros_codec.LatestMessage(self.node, PathMsg, topics.PLAN, RELIABLE)  # read in tick()
        self.status = {}
        self.status_wall = {}               # topic -> time.monotonic() of its newest status
        for topic in (topics.BRIDGE_STATUS,) + tuple(STATUS_TOPICS.values()):
            self.node.create_subscription(DiagnosticArray, topic, self._status_callback(topic), RELIABLE)
        self.t = 0.0
        self.pos = None
        self.speed = 0.0
        self.plans = 0
        self.min_clearance = math.inf
        self.min_height = math.inf      # the lowest true base height after the start
        self.tracking_sq, self.tracking_n = 0.0, 0
        self.window_speed = WindowSpeed()   # max_base_speed: the true base's speed over a trot cycle
        self.tracking_error = None      # m: the newest base position against the body reference (xy)
        self.reference = None
        self.settled_since = None
        self.fallen = False
        self.last_goal_sent = -math.inf
        self.goals_sent = 0                 # /goal_pose messages sent (again every 0.2 s until a plan to it exists)
        self.first_goal_sent = None         # sim s of the first
        self.first_tick = None
        self.planner_stop = None        # (sim time first seen, stop_reason) once the planner has stopped

    def realtime_factor(self) -> float | None:
        """Sim seconds per wall second since the bridge's clock started (start-up left out)."""
        if self.first_tick is None:
            return None
        wall = time.monotonic() - self.first_tick[0]
        return round((self.t - self.first_tick[1]) / wall, 3) if wall > 0 else None

    def destroy(self) -> None:
        self.latest_truth.destroy()
        self.latest_odom.destroy()
        self.latest_reference.destroy()
        self.latest_plan.destroy()
        self.node.destroy_node()

    def _status_callback(self, topic):
        def callback(msg):
            self.status[topic] = (ros_codec.status_values(msg), msg.status[0].message)
            self.status_wall[topic] = time.monotonic()
        return callback

    def send_goal(self, goal) -> None:
        msg = PoseStamped(header=ros_codec.header(self.t))
        msg.pose.position.x, msg.pose.position.y = (float(v) for v in goal)
        msg.pose.orientation.w = 1.0
        self.pub_goal.publish(msg)
        self.goals_sent += 1
        if self.first_goal_sent is None:
            self.first_goal_sent = self.t

    def _on_plan(self, raw: bytes) -> None:
        try:
            positions = cdr.decode_path(raw).positions
        except ValueError:
            return
        if len(positions) and math.hypot(positions[-1, 0] - self.goal[0], positions[-1, 1] - self.goal[1]) < 0.5:
            self.plans += 1

    def _on_reference(self, raw: bytes | None) -> None:
        if raw is None:
            return
        try:
            self.reference = cdr.decode_base_reference(raw)
        except ValueError:
            pass

    def _on_odom(self, odom: cdr.OdometryData) -> None:
        pos, v_body = odom.position, odom.linear
        self.t = odom.stamp
        if self.first_tick is None and self.t > 0.0:    # the clock has started: (wall, sim) then
            self.first_tick = (time.monotonic(), self.t)
        self.pos = pos
        self.speed = float(np.linalg.norm(v_body[:2]))
        self.fallen = self.fallen or bool(pos[2] < FALL_HEIGHT and self._low_is_a_fall())
        self.min_height = min(self.min_height, float(pos[2]))
        self.window_speed.add(self.t, float(pos[0]), float(pos[1]))
        for o in self.world.obstacles:
            clearance = math.hypot(pos[0] - o.center[0], pos[1] - o.center[1]) - o.physical_radius
            self.min_clearance = min(self.min_clearance, clearance)
        if self.reference is not None and self.plans:
            ref_pos, _, _, _ = self.reference.sample(self.t)
            self.tracking_error = float(np.linalg.norm(pos[:2] - ref_pos[:2]))
            self.tracking_sq += self.tracking_error ** 2
            self.tracking_n += 1
        within = self.distance() <= self.options.goal_tolerance and self.speed < 0.1
        self.settled_since = (self.settled_since if self.settled_since is not None else self.t) if within else None

    def laid_down(self) -> bool:
        """The bridge's damping mode laid the robot down, upright (its commands stopped): low, not fallen."""
        return bridge_laid_down(self.status.get(topics.BRIDGE_STATUS, ({}, ""))[0])

    def _low_is_a_fall(self) -> bool:
        """Whether a base below FALL_HEIGHT is a fall: not once the damping mode has laid the robot
        down, and while the bridge's damping mode lowers it, only if the bridge says it fell (the
        truth of the tick that lays it down can come before the status that says so: README
        "Faults")."""
        if self.laid_down():
            return False
        if self.status_value(topics.BRIDGE_STATUS, "damping_mode") == "True":
            return self.status_value(topics.BRIDGE_STATUS, "fallen") == "True"
        return True

    def distance(self) -> float:
        if self.pos is None:
            return math.inf
        return math.hypot(self.pos[0] - self.goal[0], self.pos[1] - self.goal[1])

    def tick(self) -> None:
        """Take the newest body reference, /ground_truth/odom and /odom; send the goal until a
        plan to it exists; apply scheduled goal changes."""
        self._on_reference(self.latest_reference.take_raw())
        truth = _odometry(self.latest_truth.take_raw())
        if truth is not None:
            self._on_odom(truth)
            stamp, *sample = odom_sample(truth)
            self.truths[stamp] = sample
            if len(self.truths) > TRUTHS_KEPT:
                self.truths.pop(next(iter(self.truths)))
        odom = _odometry(self.latest_odom.take_raw()) if self.estimated else None
        if odom is not None:
            stamp, *estimate = odom_sample(odom)
            if stamp in self.truths:
                self.estimation_pairs.append((self.truths[stamp], estimate))
        if self.plans == 0:
            plan = self.latest_plan.take_raw()
            if plan is not None:
                self._on_plan(plan)
        if self.pending_goals and self.t >= self.pending_goals[0][0]:
            _, goal = self.pending_goals.pop(0)
            self.goal, self.plans, self.settled_since = tuple(goal), 0, None
            self.last_goal_sent = -math.inf
        if self.plans == 0 and self.pos is not None and self.t - self.last_goal_sent >= 0.2:
            self.send_goal(self.goal)
            self.last_goal_sent = self.t

    def done(self, max_sim_time: float) -> str | None:
        if self.fallen:
            return "fell"
        if self.t >= max_sim_time:
            return "max_sim_time"
        if not self.pending_goals and self.settled_since is not None \
                and self.t - self.settled_since >= self.options.settle_time:
            return "goal_reached"
        reason = self.planner_stop_reason()
        if reason and (self.planner_stop is None or self.planner_stop[1] != reason):
            self.planner_stop = (self.t, reason)
        if reason and (self.speed < 0.1 or self.t - self.planner_stop[0] >= PLANNER_STOP_GRACE_S):
            return reason       # the planner holds the robot: the run ends once it stands
        return None

    def planner_stop_reason(self) -> str:
        """The planner's stop_reason (it holds the robot: a trap, a saddle, no progress, its goal
        refused), or the refusal of this supervisor's goal; "" while it plans."""
        reason = self.status_value(topics.PLANNER_STATUS, "stop_reason", "") or ""
        refused = self.status_value(topics.PLANNER_STATUS, "refused_goal", "") or ""
        if not reason and refused:
            try:
                x, y = (float(v) for v in refused.split(","))
            except ValueError:
                return ""
            if math.hypot(x - self.goal[0], y - self.goal[1]) < 1e-9:
                reason = self.status_value(topics.PLANNER_STATUS, "refused_goal_reason", "") or "refused_goal"
        return reason

    def max_base_speed(self) -> float | None:
        """The base's highest planar speed over a trot cycle (report.WindowSpeed), None before
        half a second of samples."""
        return self.window_speed.max

    def estimation(self) -> dict | None:
        """The estimate against the truth over the run (report.estimation_errors), None without an estimator."""
        return estimation_errors(self.estimation_pairs) if self.estimated else None

    def live_numbers(self) -> dict:
        """The run as it goes, flat (a live view plots them by key): sim time, distance to the
        goal, speed, clearance, tracking error (newest and RMS), the estimate's position error
        (newest pair), each stage's update time (median and max, ms, from its status)."""
        estimate_error = None
        if self.estimation_pairs:
            (truth_pos, *_), (estimate_pos, *_) = self.estimation_pairs[-1]
            estimate_error = float(np.linalg.norm(truth_pos - estimate_pos))
        numbers = {"t": self.t, "distance_to_goal_m": self.distance(), "speed_m_s": self.speed,
                   "min_clearance_m": self.min_clearance, "fell": self.fallen,
                   "tracking_error_m": self.tracking_error,
                   "tracking_rms_m": math.sqrt(self.tracking_sq / self.tracking_n) if self.tracking_n else None,
                   "estimate_error_m": estimate_error, "realtime_factor": self.realtime_factor()}
        for stage, topic in STATUS_TOPICS.items():
            timings = layout.timings_from_status(self.status.get(topic, ({}, ""))[0])
            numbers[f"{stage}_update_ms_median"] = timings["median"]
            numbers[f"{stage}_update_ms_max"] = timings["max"]
        return numbers

    def status_value(self, topic: str, key: str, default=None):
        values = self.status.get(topic, ({}, ""))[0]
        return values.get(key, default)
