"""obstacle_mapper_node: circular obstacles from the trunk lidar (a thin shell; see obstacle_mapper.mapper).

Subscribes /scan (sensor_msgs/LaserScan, frame ``lidar``) and /odom (the estimate, with its
covariance). Each scan is put at the estimated pose of its stamp (interpolated between the
/odom messages around it; a scan waits up to ``pose_wait`` s of sim time for the /odom after
it) and handed to the core. Publishes:

- /obstacles (std_msgs/Float64MultiArray rows cx, cy, r, s; the density planner's input): the
  confirmed obstacles, inflated, whenever one is mapped, merged or removed, and at most
  ``publish_rate`` times a second when a centre or radius moved by more than
  ``publish_tolerance`` (each change restarts the planner's watch, so small refinements wait);
- /obstacles/mapped_markers (visualization_msgs/MarkerArray, latched): the mapped discs
  (``mapped``: the published radius; ``fit``: the fitted one, taller and thinner);
- /map/seen (nav_msgs/OccupancyGrid, latched, ``seen_map_rate``): what the lidar has seen, for
  the body planner's sight limit and RViz;
- /obstacle_mapper/status (diagnostic_msgs/DiagnosticArray, ``status_rate``): what it mapped
  (each obstacle's centre, fitted and published radius, stds, points, the range it was first
  seen at) and what it refused (segments by reason; scans refused by reason).

A scan with NaN or negative ranges, the wrong number of beams, angles that do not increase
or do not match the configured lidar, a stamp older than ``scan_max_age`` or ahead of the
clock, a frame other than ``lidar``, or one without a pose is refused and counted; the map
is kept as it was.
"""

from __future__ import annotations

import math
import sys
import time

import numpy as np

from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import OccupancyGrid, Odometry
from sensor_msgs.msg import LaserScan
from std_msgs.msg import Float64MultiArray
from visualization_msgs.msg import Marker, MarkerArray

from legged_density_planner.common.lidar import LIDAR_FRAME, LidarSpec
from legged_density_planner.common.timing import UpdateTimer
from legged_density_planner.ros import codec as ros_codec, params, topics
from legged_density_planner.ros.inputs import InputRefusals, check_stamp
from legged_density_planner.ros.node import StackNode
from legged_density_planner.ros.qos import LATCHED, RELIABLE
from legged_density_planner.ros.spin import run_node
from obstacle_mapper.mapper import MapperSettings, ObstacleMapper, PoseEstimate, PoseHistory, Scan, check_pose

NODE_NAME = "obstacle_mapper"
MAX_PENDING_SCANS = 8
REFUSAL_WARN_S = 2.0        # s of sim time a refused scan keeps the status at WARN

_D = MapperSettings()
SPECS = [
    # the core (obstacle_mapper.mapper.MapperSettings)
    params.Spec("ground_height", _D.ground_height, "returns below this height are the floor, m", 0.0, 1.0),
    params.Spec("max_height", _D.max_height, "returns above this height are not of the scan plane, m", 0.01, 10.0),
    params.Spec("self_radius", _D.self_radius, "returns this near the base are the robot's own, m", 0.0, 2.0),
    params.Spec("map_range", _D.map_range, "farther returns are not mapped, m", 0.1, 1000.0),
    params.Spec("breakpoint_angle_deg", _D.breakpoint_angle_deg, "segmentation: the Borges-Aldon angle, deg",
                0.5, 89.0),
    params.Spec("min_gap", _D.min_gap, "segmentation: the least breakpoint distance, m", 0.001, 2.0),
    params.Spec("min_points", _D.min_points, "points of a segment that can start an obstacle", 3, 1000),
    params.Spec("fit_tolerance", _D.fit_tolerance, "a circle fit's RMS may be this many noise sigmas", 0.5, 100.0),
    params.Spec("radius_min", _D.radius_min, "smallest radius mapped, m", 0.001, 10.0),
    params.Spec("radius_max", _D.radius_max, "largest radius mapped, m", 0.01, 50.0),
    params.Spec("max_fit_std", _D.max_fit_std, "largest centre/radius std of a fit that starts an obstacle, m",
                0.001, 10.0),
    params.Spec("gate", _D.gate, "median distance of a segment to a mapped circle to belong to it, m", 0.001, 2.0),
    params.Spec("points_per_bin", _D.points_per_bin, "points kept per 5 deg of an obstacle's bearing", 1, 1000),
    params.Spec("confirm_scans", _D.confirm_scans, "scans an obstacle is seen in before it is published", 1, 100),
    params.Spec("confirm_std", _D.confirm_std, "... and its centre std + radius std at most this, m", 0.001, 10.0),
    params.Spec("confirm_anyway_scans", _D.confirm_anyway_scans, "... or seen in this many scans", 1, 1000),
    params.Spec("tentative_scans", _D.tentative_scans, "scans an unconfirmed obstacle may go unseen", 1, 10000),
    params.Spec("see_through_beams", _D.see_through_beams, "beams through an obstacle's inner half: a strike",
                1, 10000),
    params.Spec("see_through_scans", _D.see_through_scans, "strikes in a row that remove an obstacle", 1, 10000),
    params.Spec("inflation_sigmas", _D.inflation_sigmas, "published radius: fit + this many sigmas + accuracy",
                0.1, 20.0),
    params.Spec("sensing_width", _D.sensing_width, "sensing radius - published radius of a mapped obstacle, m",
                0.01, 10.0),
    params.Spec("seen_range", _D.seen_range, "a beam without a return marks this far as seen, m", 0.1, 100.0),
    params.Spec("seen_resolution", _D.seen_resolution, "cell of /map/seen, m", 0.01, 2.0, read_only=True),
    params.Spec("seen_size", _D.seen_size, "side of /map/seen, centred on the first pose, m", 1.0, 500.0,
                read_only=True),
    params.Spec("footprint_radius", _D.footprint_radius, "the robot's own disc, marked seen, m", 0.0, 2.0),
    # the lidar it reads: the bridge's parameters of the same names (config/bridge.yaml)
    *params.lidar_specs(),
    # the node
    params.Spec("pose_tolerance", 0.02, "a scan's pose: the /odom poses around its stamp at most 2x this apart, "
                "or one within this, s", 0.001, 1.0),
    params.Spec("pose_wait", 0.1, "how long a scan waits for the /odom after its stamp, s of sim time", 0.0, 5.0),
    params.Spec("scan_max_age", 0.5, "older scans are refused, s", 0.01, 60.0),
    params.Spec("publish_rate", 5.0, "most /obstacles per second for refinements, 1/s of sim time", 0.1, 100.0),
    params.Spec("publish_tolerance", 0.02, "a refinement this large (centre or radius) is published, m",
                0.0, 1.0),
    params.Spec("seen_map_rate", 2.0, "/map/seen per second of sim time (when it changed)", 0.1, 50.0,
                read_only=True),
    params.Spec("marker_height", 0.8, "height of the mapped cylinders in the markers, m", 0.01, 10.0),
    params.Spec("status_rate", 2.0, "status messages per second of sim time", 0.1, 50.0, read_only=True),
]
SETTINGS = MapperSettings.names()


def settings_from(values: dict) -> MapperSettings:
    return MapperSettings(**{k: values[k] for k in SETTINGS})


def scan_from(msg: LaserScan) -> Scan:
    ranges = msg.ranges
    r = np.frombuffer(ranges, dtype=np.float32) if hasattr(ranges, "typecode") else np.asarray(ranges, np.float32)
    return Scan(ros_codec.from_time(msg.header.stamp), msg.header.frame_id, float(msg.angle_min),
                float(msg.angle_max), float(msg.angle_increment), float(msg.range_min), float(msg.range_max),
                r.astype(float), float(msg.time_increment), float(msg.scan_time))


def pose_from(msg: Odometry, now: float, max_age: float) -> PoseEstimate:
    """The estimated pose of an /odom (its frames, stamp, numbers and ranges checked as every reader
    checks them, and the position covariance finite and positive semi-definite)."""
    pos, quat, _, _ = ros_codec.checked_odometry(msg, now, max_age, ros_codec.STATE_MAX_AHEAD)
    cov = np.asarray(msg.pose.covariance, float).reshape(6, 6)[:2, :2]
    pose = PoseEstimate(ros_codec.from_time(msg.header.stamp), pos, quat, cov)
    check_pose(pose)
    return pose


class ObstacleMapperNode(StackNode):
    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **params.sim_time_by_default(kwargs))
        self.specs = SPECS
        self.values = params.declare(self, self.specs)
        try:
            self.core = ObstacleMapper(settings_from(self.values), LidarSpec.from_values(self.values), LIDAR_FRAME)
        except ValueError as exc:
            raise params.ParameterError(str(exc)) from exc
        params.install_validator(self, self.specs, self._on_parameters)
        self.history = PoseHistory(span=max(1.0, 2 * self.values["scan_max_age"]))
        self.pending: list[Scan] = []
        self.timer_stats = UpdateTimer(period_ms=1e3 / self.core.lidar.rate)
        self.refusals = InputRefusals(self, lambda: self.publish_status(), status_interval=0.5)
        self.scan_refusals: dict[str, int] = {}
        self._refused_at = -math.inf
        self.published: list[float] | None = None
        self._last_publish = -math.inf
        self._seen_dirty = False
        self._last_event = ""

        self.pub_obstacles = self.create_publisher(Float64MultiArray, topics.OBSTACLES, RELIABLE)
        self.pub_markers = self.create_publisher(MarkerArray, topics.MAPPED_OBSTACLE_MARKERS, LATCHED)
        self.pub_seen = self.create_publisher(OccupancyGrid, topics.SEEN_MAP, LATCHED)
        self.pub_status = self.create_publisher(DiagnosticArray, topics.MAPPER_STATUS, RELIABLE)
        self.create_subscription(Odometry, topics.ODOM, self._on_odom, RELIABLE)
        self.create_subscription(LaserScan, topics.SCAN, self._on_scan, RELIABLE)
        self.create_timer(1.0 / self.values["seen_map_rate"], self._publish_seen)
        self.create_timer(1.0 / self.values["status_rate"], self.publish_status)
        lidar = self.core.lidar
        self.get_logger().info(
            f"obstacle mapper ready: lidar {lidar.fov_deg:g} deg, {lidar.beams} beams, {lidar.range_min:g}-"
            f"{lidar.range_max:g} m; obstacles published inflated by {self.values['inflation_sigmas']:g} sigma "
            f"+ {lidar.accuracy:g} m, sensing width {self.values['sensing_width']:g} m")

    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    # ---- parameters -------------------------------------------------------------------
    def _on_parameters(self, changes: dict) -> str | None:
        merged = {**self.values, **changes}
        try:
            self.core.configure(settings_from(merged))
        except ValueError as exc:
            return f"parameter(s) {', '.join(sorted(changes))} refused: {exc}"
        self.values = merged
        return None

    # ---- inputs -----------------------------------------------------------------------
    def _on_odom(self, msg: Odometry) -> None:
        try:
            pose = pose_from(msg, self._now(), self.values["scan_max_age"])
        except ValueError as exc:
            self.refusals.refuse(topics.ODOM, str(exc))
            return
        self.history.add(pose)
        self._drain()

    def _on_scan(self, msg: LaserScan) -> None:
        try:
            scan = scan_from(msg)
            check_stamp("/scan header.stamp", scan.stamp, self._now(), self.values["scan_max_age"],
                        ros_codec.STATE_MAX_AHEAD)
        except ValueError as exc:
            self._refuse_scan("stamp", str(exc))
            return
        self.pending.append(scan)
        if len(self.pending) > MAX_PENDING_SCANS:
            self._refuse_scan("no_pose", f"/scan at {self.pending[0].stamp:.3f} s: no /odom came after it")
            self.pending.pop(0)
        self._drain()

    def _drain(self) -> None:
        """Map the scans whose pose is known: an /odom at or after their stamp has come (or they
        have waited ``pose_wait``)."""
        tol = self.values["pose_tolerance"]
        while self.pending:
            scan = self.pending[0]
            if self.history.newest < scan.stamp and self._now() - scan.stamp < self.values["pose_wait"]:
                return
            self.pending.pop(0)
            pose = self.history.at(scan.stamp, tol)
            if pose is None:
                self._refuse_scan("no_pose", f"/scan at {scan.stamp:.3f} s: no /odom within {tol:g} s of it "
                                             f"(newest {self.history.newest:.3f} s)")
                continue
            self._map(scan, pose)

    def _refuse_scan(self, reason: str, text: str) -> None:
        self.scan_refusals[reason] = self.scan_refusals.get(reason, 0) + 1
        self._refused_at = self._now()
        self.refusals.refuse(topics.SCAN, text)

    def _map(self, scan: Scan, pose: PoseEstimate) -> None:
        start = time.perf_counter()
        try:
            events = self.core.update(scan, pose)
        except ValueError as exc:
            self._refuse_scan("content", str(exc))
            return
        self.timer_stats.add((time.perf_counter() - start) * 1e3)
        self._seen_dirty = True
        for event in events:
            self.get_logger().info(event)
            self._last_event = event
        self._maybe_publish(scan.stamp, bool(events))

    # ---- outputs ----------------------------------------------------------------------
    def _maybe_publish(self, stamp: float, changed: bool) -> None:
        rows = self.core.rows()
        old = self.published
        if old is not None and not changed:
            if len(rows) == len(old):
                moved = max((abs(a - b) for a, b in zip(rows, old)), default=0.0)
                if moved <= self.values["publish_tolerance"]:
                    return
            if stamp - self._last_publish < 1.0 / self.values["publish_rate"]:
                return
        if old is None and not rows:
            return
        self.published = rows
        self._last_publish = stamp
        self.pub_obstacles.publish(Float64MultiArray(data=[float(v) for v in rows]))
        self._publish_markers(stamp)

    def _publish_markers(self, stamp: float) -> None:
        obs = self.core.obstacles()
        h = self.values["marker_height"]
        mapped = ros_codec.cylinder_markers(stamp, [(o.cx, o.cy, o.radius) for o in obs], h, namespace="mapped",
                                            rgba=(0.2, 0.5, 0.9, 0.5))
        fit = ros_codec.cylinder_markers(stamp, [(o.cx, o.cy, o.radius_fit) for o in obs], 1.2 * h,
                                         namespace="fit", rgba=(0.1, 0.2, 0.8, 0.9))
        out = MarkerArray(markers=mapped.markers[:1])
        out.markers.extend(m for arr in (mapped, fit) for m in arr.markers if m.action != Marker.DELETEALL)
        self.pub_markers.publish(out)

    def _publish_seen(self) -> None:
        if self._seen_dirty and self.core.seen is not None:
            self._seen_dirty = False
            self.pub_seen.publish(ros_codec.seen_map(self._now(), self.core.seen))

    def status_values(self) -> dict:
        core = self.core
        values = {f"{k}": v for k, v in core.counters.items()}
        values.update({f"refused_segments_{k}": v for k, v in core.refused.items()})
        values.update({f"refused_scans_{k}": v for k, v in sorted(self.scan_refusals.items())})
        values["obstacles"] = len(core.obstacles())
        values["tentative"] = len(core.obstacles(include_tentative=True)) - values["obstacles"]
        for o in core.obstacles():
            values[f"obstacle_{o.id}"] = (f"({o.cx:.3f}, {o.cy:.3f}) r_fit {o.radius_fit:.3f} r {o.radius:.3f} "
                                          f"s {o.sensing_radius:.3f} std_c {o.std_center:.4f} std_r "
                                          f"{o.std_radius:.4f} points {o.points} scans {o.scans} first_seen "
                                          f"{o.first_seen:.2f} s at {o.first_range:.2f} m")
        values["seen_fraction"] = "" if core.seen is None else f"{core.seen.seen_fraction():.4f}"
        values["last_event"] = self._last_event
        values.update(self.timer_stats.status_values())
        values.update(self.refusals.status_values())
        return values

    def publish_status(self) -> None:
        values = self.status_values()
        refused = sum(self.scan_refusals.values())
        if refused and self._now() - self._refused_at <= REFUSAL_WARN_S:
            level, message = "WARN", f"{refused} scans refused, last: {self.refusals.last}"
        elif not self.core.counters["scans"]:
            level, message = "OK", "waiting for /scan and /odom"
        else:
            level, message = "OK", (f"{values['obstacles']} obstacles mapped ({values['tentative']} tentative) "
                                    f"from {self.core.counters['scans']} scans")
        self.pub_status.publish(ros_codec.status(self._now(), NODE_NAME, level, message, values))


def main(args=None) -> int:
    return run_node(ObstacleMapperNode, "obstacle_mapper_node", args)


if __name__ == "__main__":
    sys.exit(main())
