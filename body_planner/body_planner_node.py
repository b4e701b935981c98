"""body_planner_node: the density path lifted to the NMPC's base reference (a thin shell).

Subscribes /plan (nav_msgs/Path in odom: the whole path from the robot to the goal,
replanned at 10 Hz), /odom and /planner/rings (the density's discs and sensing rings: in a
ring too narrow for ``max_speed`` the walk slows to the speed it leaves room to turn from,
logged once per ring and named in the status). Every 1 / publish_rate s of sim time it publishes
/body_reference (trajectory_msgs/MultiDOFJointTrajectory, layout in ros_codec): the
reference over ``horizon`` from now, sampled every ``sample_dt``, continuous across
replans, timed within the speed, yaw rate and acceleration limits, stopping at the goal.
It sends /gait_command (std_msgs/String) when the gait it wants changes: "trot" while a
plan is walked, "stand" once the goal is reached (the robot's pose is then held) or the
density planner has stopped (its /planner/status value ``stop_reason``: the status then
says the robot holds because the planner stopped, not that the goal is reached). With
no plan it publishes nothing, so the NMPC falls back to /cmd_vel. A stale plan (none for
``plan_timeout``) gives a safe stop on the last path, a standing hold, and after
``release_timeout`` the reference is given up. A refused path (empty, not finite, not in
odom, starting farther than ``max_start_offset`` from the robot) gets an ERROR status
naming the field and the value, and the last good reference is kept.
Status: /body_planner/status (diagnostic_msgs/DiagnosticArray). No mathematics here:
see body_planner.core.
"""

from __future__ import annotations

import math
import sys
import time

import numpy as np

from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import OccupancyGrid, Odometry, Path
from std_msgs.msg import Float64MultiArray, String
from trajectory_msgs.msg import MultiDOFJointTrajectory

from body_planner.core import BodyPlanner, BodyPlannerSettings
from legged_density_planner.ros import cdr, params, codec as ros_codec, topics
from legged_density_planner.common import robot
from legged_density_planner.common.timing import UpdateTimer
from legged_density_planner.ros.inputs import InputRefusals, check_stamp
from legged_density_planner.ros.node import StackNode
from legged_density_planner.ros.qos import LATCHED, LATEST, RELIABLE
from legged_density_planner.ros.spin import run_node

NODE_NAME = "body_planner"
PLANNER_STATUS_NAME = "density_planner_node"   # the status name of legged_density_planner's node
MAX_STATUS_VALUES = 200
MAX_REASON_LENGTH = 200     # characters of a stop_reason kept
STATUS_MAX_AGE = 5.0        # s: an older planner status is refused
MAX_PLAN_COORDINATE = 10_000.0   # m from the odom origin
MAX_RINGS = 256             # rings on one /planner/rings message (the density planner's own bound)


def _odd(value) -> str | None:
    return None if value % 2 == 1 else "must be odd (a centred window)"


SPECS = [
    params.Spec("max_speed", 0.5, "speed limit along the path, m/s (at most the trot's bound)", 0.01,
                robot.MAX_TROT_SPEED),
    params.Spec("max_yaw_rate", 0.8, "yaw rate limit, rad/s (at most the trot's bound)", 0.01,
                robot.MAX_TROT_YAW_RATE),
    params.Spec("max_accel", 0.5, "acceleration limit along the path, m/s^2", 0.01, 10.0),
    params.Spec("max_yaw_accel", 1.5, "yaw acceleration limit, rad/s^2", 0.01, 20.0),
    params.Spec("max_lateral_accel", 0.6, "centripetal acceleration limit on curves (curvature x speed^2), m/s^2",
                0.01, 10.0),
    params.Spec("resample_step", 0.02, "arc-length grid of the smoothed path, m", 0.001, 0.5),
    params.Spec("smoothing_window", 21, "moving-average window on x, y, points (odd; 1: off)", 1, 401,
                check=_odd),
    params.Spec("yaw_filter_length", 0.1, "arc-length constant of the first-order yaw filter, m (0: off)",
                0.0, 5.0),
    params.Spec("turn_in_place_angle", 0.6, "yaw errors larger than this are turned out standing, rad",
                0.01, 4.0),
    params.Spec("min_turn_length", 0.5, "remaining paths shorter than this keep the yaw, m", 0.0, 10.0),
    params.Spec("blend_time", 1.0, "shortest correction onto a new path, s", 0.01, 10.0),
    params.Spec("projection_window", 1.0, "the carrot is looked for this far along a new path, m",
                0.0, 10.0),
    params.Spec("max_start_offset", 1.0, "a path starting farther from the robot is refused, m",
                0.01, 100.0),
    params.Spec("max_lead", 0.5, "a reference farther from the robot is re-anchored on it, m", 0.01, 10.0),
    params.Spec("max_standing_lead", 0.05, "the same while the robot stands (slower than stop_speed), m",
                0.001, 10.0),
    params.Spec("goal_tolerance", 0.15, "robot distance to the path end for 'goal reached', m", 0.001, 10.0),
    params.Spec("stop_speed", 0.1, "speed below which the robot counts as stopped, m/s", 0.001, 1.0),
    params.Spec("resume_distance", 0.3, "at the goal, only a path ending farther away restarts, m",
                0.001, 10.0),
    params.Spec("horizon", 2.0, "length of the published reference, s", 0.05, 30.0),
    params.Spec("sample_dt", 0.03, "sampling of the published reference, s", 0.005, 1.0),
    params.Spec("plan_timeout", 1.0, "sim s without a new /plan before a safe stop", 0.01, 60.0),
    params.Spec("release_timeout", 5.0, "sim s without a new /plan before the reference is given up",
                0.02, 3600.0),
    params.Spec("path_lookahead", 50.0, "metres of each /plan that are used (bounds the work per plan), m",
                1.0, 1000.0),
    params.Spec("sight_radius", 0.4, "with /map/seen: the disc round the reference that must have been seen "
                "(the robot stops within what its sensor has seen), m", 0.01, 5.0),
    params.Spec("publish_rate", 20.0, "reference messages per second of sim time", 0.5, 200.0,
                read_only=True),
    params.Spec("status_rate", 2.0, "status messages per second of sim time", 0.1, 50.0),
]
NODE_ONLY = ("publish_rate", "status_rate")


def settings_from(values: dict) -> BodyPlannerSettings:
    """The core's settings from the parameters (ValueError for an inconsistent set)."""
    fields = {k: v for k, v in values.items() if k not in NODE_ONLY}
    return BodyPlannerSettings(height=robot.nominal_stand()[0], **fields)


class BodyPlannerNode(StackNode):
    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **params.sim_time_by_default(kwargs))
        self.specs = SPECS
        self.values = params.declare(self, self.specs)
        try:
            settings = settings_from(self.values)
        except ValueError as exc:
            raise params.ParameterError(str(exc)) from exc
        params.install_validator(self, self.specs, self._on_parameters)
        self.core = BodyPlanner(settings)
        self.gait_sent: str | None = None
        self.mode = self.core.mode
        self._next_status = -math.inf
        # every refusal gets its status: the inputs are slow (/plan at 10 Hz, /odom read at publish_rate)
        self.timer_stats = UpdateTimer()    # the core's work: a path's retiming (set_path) and each cycle's update
        self.refusals = InputRefusals(self, lambda: self.publish_status(self._now()), status_interval=0.0)

        self.pub_reference = self.create_publisher(MultiDOFJointTrajectory, topics.BODY_REFERENCE, RELIABLE)
        self.pub_gait = self.create_publisher(String, topics.GAIT_COMMAND, LATCHED)   # sent on change only
        self.pub_status = self.create_publisher(DiagnosticArray, topics.BODY_PLANNER_STATUS, RELIABLE)
        # the newest plan only, as CDR bytes read straight into arrays (ros.cdr)
        self.create_subscription(Path, topics.PLAN, self._on_plan, LATEST, raw=True)
        # the density planner's stop_reason: its one-point plan is then a hold, not the goal
        self.create_subscription(DiagnosticArray, topics.PLANNER_STATUS, self._on_planner_status, RELIABLE)
        # what the robot's sensor has seen (--perception lidar): each path is timed to stop within it
        self.create_subscription(OccupancyGrid, topics.SEEN_MAP, self._on_seen_map, LATCHED)
        # the density's discs and sensing rings: the walk keeps room to turn in them
        self.create_subscription(Float64MultiArray, topics.PLANNER_RINGS, self._on_rings, LATCHED)
        self._tight_said: set[str] = set()
        self.odom_stamp = -math.inf
        self.odom = ros_codec.LatestMessage(self, Odometry, topics.ODOM, RELIABLE)  # read by ticks and plans
        self.timer = self.create_timer(1.0 / self.values["publish_rate"], self._tick)
        s = self.core.settings
        self.get_logger().info(
            f"body planner: max_speed {s.max_speed} m/s, max_yaw_rate {s.max_yaw_rate} rad/s, "
            f"max_accel {s.max_accel} m/s^2, height {s.height:.3f} m, reference {s.horizon} s "
            f"every {s.sample_dt} s at {self.values['publish_rate']:g} Hz")

    def _clock_now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _now(self) -> float:
        """Sim time: the node clock, or the newest /odom stamp where that is ahead. /odom is
        taken fresh from DDS while the clock is set by a callback, which a descheduled node
        runs late: a reference must never start in the robot's past."""
        return max(self.get_clock().now().nanoseconds * 1e-9, self.odom_stamp)

    # ---- parameters -------------------------------------------------------------------
    def _on_parameters(self, changes: dict) -> str | None:
        merged = {**self.values, **changes}
        try:
            settings = settings_from(merged)
        except ValueError as exc:
            return f"parameter(s) {', '.join(sorted(changes))} refused: {exc}"
        self.core.configure(settings)
        self.values = merged
        return None

    # ---- inputs -----------------------------------------------------------------------
    def _on_odom(self, msg: Odometry) -> None:
        try:
            stamp = ros_codec.from_time(msg.header.stamp)
            arrays = ros_codec.checked_odometry(msg, self.get_clock().now().nanoseconds * 1e-9)
            self.core.set_robot(stamp, *arrays)
            self.odom_stamp = stamp
        except ValueError as exc:
            self.refusals.refuse(topics.ODOM, str(exc))

    def _on_planner_status(self, msg: DiagnosticArray) -> None:
        """The density planner's stop_reason: only from a status of the planner (by name),
        stamped within STATUS_MAX_AGE, with at most MAX_STATUS_VALUES values."""
        try:
            if not msg.status:
                raise ValueError("status is empty")
            st = msg.status[0]
            if st.name != PLANNER_STATUS_NAME:
                raise ValueError(f"status[0].name {st.name[:100]!r} is not the density planner's "
                                 f"{PLANNER_STATUS_NAME!r}")
            if len(msg.status) > 1 or len(st.values) > MAX_STATUS_VALUES:
                raise ValueError(f"a planner status has one entry of at most {MAX_STATUS_VALUES} values, got "
                                 f"{len(msg.status)} entries, {len(st.values)} values")
            check_stamp("header.stamp", ros_codec.from_time(msg.header.stamp), self._clock_now(), STATUS_MAX_AGE,
                        ros_codec.STATE_MAX_AHEAD)
        except ValueError as exc:
            self.refusals.refuse(topics.PLANNER_STATUS, str(exc))
            return
        reason = ros_codec.status_values(msg).get("stop_reason", "")[:MAX_REASON_LENGTH]
        if reason != self.core.planner_stop:
            self.core.set_planner_stop(reason)
            self.publish_status(self._now())

    def _on_seen_map(self, msg: OccupancyGrid) -> None:
        try:
            # an old map is still true (the world is static, a seen cell stays seen): only the future is refused
            check_stamp("/map/seen header.stamp", ros_codec.from_time(msg.header.stamp), self._clock_now(),
                        math.inf, ros_codec.STATE_MAX_AHEAD)
            self.core.set_seen_map(ros_codec.decode_seen_map(msg))
        except ValueError as exc:
            self.refusals.refuse(topics.SEEN_MAP, str(exc))

    def _on_rings(self, msg: Float64MultiArray) -> None:
        try:
            data = np.asarray(msg.data, float)
            if data.size % 4 or data.size > 4 * MAX_RINGS:
                raise ValueError(f"/planner/rings holds {data.size} numbers: rows of 4 (cx, cy, r, s), at most "
                                 f"{MAX_RINGS} rows")
            far = np.flatnonzero(~(np.abs(data) <= MAX_PLAN_COORDINATE))
            if far.size:
                i = int(far[0])
                raise ValueError(f"/planner/rings data[{i}] = {data[i]!r} must be finite and within "
                                 f"{MAX_PLAN_COORDINATE:g} m (row {i // 4}: cx, cy, r, s)")
            tight = self.core.set_rings(data.reshape(-1, 4))
        except ValueError as exc:
            self.refusals.refuse(topics.PLANNER_RINGS, str(exc))
            return
        for line in tight:               # each once (a mapped world republishes its rings as it grows)
            if line not in self._tight_said:
                self.get_logger().warning(line)
        self._tight_said = set(tight)

    def _on_plan(self, raw: bytes) -> None:
        self._take_odom()
        now = self._now()
        try:
            plan = cdr.decode_path(raw)
            frame = plan.frame_id
            if frame not in ("", ros_codec.ODOM_FRAME):
                raise ValueError(f"/plan header.frame_id {frame!r} is not {ros_codec.ODOM_FRAME!r} (no TF lookup here)")
            check_stamp("/plan header.stamp", plan.stamp, self._clock_now(), self.values["plan_timeout"],
                        ros_codec.STATE_MAX_AHEAD)
            for label, values, bound in (("positions", plan.positions, MAX_PLAN_COORDINATE),
                                         ("orientations", plan.orientations, 1.0 + 1e-6)):
                bad = np.flatnonzero(~np.all(np.isfinite(values) & (np.abs(np.nan_to_num(values)) <= bound), axis=1))
                if bad.size:
                    i = int(bad[0])
                    raise ValueError(f"/plan poses[{i}] {label} {values[i].tolist()} must be finite and within "
                                     f"{bound:g} in magnitude")
        except ValueError as exc:
            self.core.refuse(now, str(exc))
            self._refused(now, str(exc))
            return
        points = plan.positions[:, :2]
        t0 = time.perf_counter()
        try:
            message = self.core.set_path(now, points, name="/plan poses")
        except ValueError as exc:
            self._refused(now, str(exc))
            return
        finally:
            self.timer_stats.add((time.perf_counter() - t0) * 1e3)
        if "re-anchored" in message:
            self.get_logger().warning(message)
        if self.core.mode != self.mode:
            self._tick()                    # a new plan is published at once, not a period later

    def _refused(self, now: float, reason: str) -> None:
        kept = "last good reference kept" if self.core.trajectory is not None else "no reference"
        self.refusals.refuse(topics.PLAN, f"path refused ({kept}): {reason}")

    # ---- the cycle --------------------------------------------------------------------
    def _take_odom(self) -> None:
        odom = self.odom.take()
        if odom is not None:
            self._on_odom(odom)

    def _tick(self) -> None:
        self._take_odom()
        now = self._now()
        t0 = time.perf_counter()
        update = self.core.update(now)
        self.timer_stats.add((time.perf_counter() - t0) * 1e3)
        if update.gait is not None and update.gait != self.gait_sent:
            self.gait_sent = update.gait            # on change only: the NMPC may itself fall back to stand
            self.pub_gait.publish(String(data=update.gait))
            self.get_logger().info(f"gait {update.gait}")
        if update.reference is not None:
            self.pub_reference.publish(cdr.encode_base_reference(update.reference))
        if update.mode != self.mode:
            change = f"{self.mode.value} -> {update.mode.value}: {update.message}"
            if update.level == "OK":
                self.get_logger().info(change)
            else:
                self.get_logger().warning(change)
            self.mode = update.mode
            self._next_status = -math.inf
        if now >= self._next_status:
            self._next_status = now + 1.0 / self.values["status_rate"]
            self.publish_status(now, update)

    def publish_status(self, now: float, update=None) -> None:
        if update is None:
            level, message = self.core.status(now)
        else:
            level, message = update.level, update.message
        values = dict(self.core.counters, **self.refusals.status_values(), mode=self.core.mode.value,
                      gait=self.gait_sent or "",
                      **self.core.describe(now), **self.timer_stats.status_values())
        self.pub_status.publish(ros_codec.status(now, NODE_NAME, level, message, values))


    def destroy_node(self):
        self.odom.destroy()      # the hidden node of the polled /odom subscription
        return super().destroy_node()

def main(args=None) -> int:
    return run_node(BodyPlannerNode, "body_planner_node", args)


if __name__ == "__main__":
    sys.exit(main())
