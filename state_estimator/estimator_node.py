"""state_estimator_node: the Go1's base state from its IMU, joint encoders and foot forces.

The policies and the mathematics are those of the core state_estimator.estimator
(a linear Kalman filter: IMU prediction, leg-kinematics correction of the stance feet).

- **on its own** (``ros2 run ... state_estimator_node``): joins /imu, /joint_states and
  /foot_contacts of one stamp, takes the planned stance from the latest /mpc/solution,
  and publishes /odom (nav_msgs/Odometry with covariances) stamped with the readings'
  time; /estimator/status says what it did (faults, counters, update times).
- **composed** (the control loop of the bringup): ``loop_estimator.update(readings,
  planned_stance)`` is called by the loop every tick; the bridge publishes /odom.

A fault (IMU not finite, not a unit quaternion, stale; encoders not finite) is
reported on the status and in the log; /odom is not published for it (on its own)
and the loop stands the robot (composed). On its own, a tick whose three topics have
not joined within ``imu_timeout`` (one of them late or missing: an IMU whose stamp stops
advancing, say) is the same fault, named with the late topic, status WARN.
"""

from __future__ import annotations

import sys
from types import SimpleNamespace

from diagnostic_msgs.msg import DiagnosticArray
from sensor_msgs.msg import Imu, JointState
from trajectory_msgs.msg import JointTrajectory
from nav_msgs.msg import Odometry

from legged_density_planner.common import scenario
from legged_density_planner.ros import codec as ros_codec, params, topics
from legged_density_planner.ros.inputs import InputRefusals
from legged_density_planner.ros.node import StackNode
from legged_density_planner.ros.qos import LATEST, RELIABLE
from legged_density_planner.ros.spin import run_node
from state_estimator.estimator import EstimatorSettings, StateEstimator, unjoined_sensors
from state_estimator.kalman import KalmanSettings

# the topics of the SensorAssembler's kinds (a late one is named in the fault)
JOINED_TOPICS = {"imu": topics.IMU, "joints": topics.JOINT_STATES, "contacts": topics.FOOT_CONTACTS}
LATE_PREFIX = "sensors not joined:"

KALMAN_FIELDS = ("accel_noise", "foot_drift", "foot_position_noise", "foot_velocity_noise", "foot_height_noise",
                 "swing_factor", "foot_radius", "initial_position_std", "initial_velocity_std")


SPECS = [
    params.Spec("scenario", "", "scenario name or YAML path: the start pose is the filter's initial x, y",
                check=scenario.scenario_problem, read_only=True),
    params.Spec("start_from_scenario", True, "start at the scenario's start pose", read_only=True),
    params.Spec("initial_pose", [0.0, 0.0, 0.0], "x, y, yaw of the base at start (without a scenario start)",
                check=lambda v: None if len(v) == 3 else "needs 3 values (x, y, yaw)", read_only=True),
    params.Spec("accel_noise", 0.2, "prediction error of the IMU acceleration, m/s^2/sqrt(Hz)", 1e-6, 100.0),
    params.Spec("foot_drift", 0.01, "random walk of a stance foot (slip), m/sqrt(s)", 1e-6, 10.0),
    params.Spec("foot_position_noise", 0.005, "leg kinematics position error, m", 1e-6, 1.0),
    params.Spec("foot_velocity_noise", 0.08, "relative foot velocity error, m/s", 1e-6, 10.0),
    params.Spec("foot_height_noise", 0.005, "stance foot height off the floor, m", 1e-6, 1.0),
    params.Spec("swing_factor", 1e4, "variance multiplier of a swing foot", 1.0, 1e12),
    params.Spec("foot_radius", 0.02, "height of the foot sphere centre on the floor, m", 0.0, 0.2),
    params.Spec("initial_position_std", 0.01, "initial position standard deviation, m", 1e-6, 10.0),
    params.Spec("initial_velocity_std", 0.05, "initial velocity standard deviation, m/s", 1e-6, 10.0),
    params.Spec("contact_force", 1.0, "a foot pushed harder than this (N) touches the floor: the contact flag "
                "the controllers get", 0.0, 500.0),
    params.Spec("stance_force", 20.0, "a foot pushed harder than this (N), and in stance in the MPC's "
                "schedule, anchors the filter", 0.0, 500.0),
    params.Spec("imu_timeout", 0.02, "s: an IMU sample older than this is stale (a fault)", 1e-4, 10.0),
    params.Spec("max_dt", 0.05, "s: the longest gap the filter predicts over", 1e-4, 1.0),
    params.Spec("orientation_std", 0.002, "the orientation standard deviation /odom states, rad", 1e-6, 1.0),
    params.Spec("angular_velocity_std", 0.01, "the angular velocity standard deviation /odom states, rad/s",
                1e-6, 10.0),
    params.Spec("status_rate", 2.0, "status messages per sim second", 0.1, 50.0),
]


def settings_from(p: dict) -> EstimatorSettings:
    return EstimatorSettings(kalman=KalmanSettings(**{k: p[k] for k in KALMAN_FIELDS}),
                             contact_force=p["contact_force"], stance_force=p["stance_force"], imu_timeout=p["imu_timeout"], max_dt=p["max_dt"],
                             orientation_std=p["orientation_std"], angular_velocity_std=p["angular_velocity_std"])


class StateEstimatorNode(StackNode):
    """``composed=True``: the estimator of a control loop in this process, called as
    ``loop_estimator.update(readings, planned_stance)`` every tick."""

    def __init__(self, composed: bool = False, **kwargs):
        super().__init__("state_estimator", **params.sim_time_by_default(kwargs))
        self.specs = SPECS
        self.p = params.declare(self, self.specs)
        params.install_validator(self, self.specs, self._on_parameters)
        self.estimator = StateEstimator(settings_from(self.p), self._initial_xy())
        self.counters = self.estimator.counters
        self.refusals = InputRefusals(self, lambda: self.publish_status(self.get_clock().now().nanoseconds * 1e-9))
        self.planned = None            # the latest MPC output (its contact schedule)
        self._next_status = 0.0
        self._reported_fault = ""
        self.pub_status = self.create_publisher(DiagnosticArray, topics.ESTIMATOR_STATUS, RELIABLE)
        self.loop_estimator = SimpleNamespace(update=self.loop_update)   # a TickEstimator
        if composed:
            self.get_logger().info("state estimator in the control loop")
            return
        self.pub_odom = self.create_publisher(Odometry, topics.ODOM, RELIABLE)
        self.assembler = ros_codec.SensorAssembler()
        self._joined_at = None         # stamp of the last joined tick (or of the first message)
        self._late_tick = None         # the newest tick already reported as not joined
        self._joined_topics = {k: self.resolve_topic_name(t) for k, t in JOINED_TOPICS.items()}   # /ns/imu, ...
        a = self.assembler
        ros_codec.subscribe_joined(self, ((Imu, topics.IMU, self._watched(a.add_imu)),
                                          (JointState, topics.JOINT_STATES, self._watched(a.add_joints)),
                                          (JointState, topics.FOOT_CONTACTS, self._watched(a.add_contacts))),
                                   self._on_readings, self.refusals, LATEST)
        self.create_subscription(JointTrajectory, topics.MPC_SOLUTION, self._on_solution, LATEST, raw=True)
        self.get_logger().info("state estimator: /imu, /joint_states, /foot_contacts -> /odom")

    def _initial_xy(self):
        p = self.p
        x, y, _ = p["initial_pose"]
        if p["scenario"] and p["start_from_scenario"]:
            start = scenario.load_scenario(p["scenario"]).start
            x, y = start.x, start.y
        return (x, y)

    def _on_parameters(self, changes: dict) -> str | None:
        values = dict(self.p, **changes)
        try:
            settings = settings_from(values)
        except ValueError as exc:
            return str(exc)
        self.p = values
        self.estimator.replace_settings(settings)
        return None

    # ---- inputs (on its own) -----------------------------------------------------------
    def _on_solution(self, msg: bytes) -> None:
        """The MPC's contact schedule (checked as the WBC checks a solution, from its CDR bytes)."""
        try:
            planned = ros_codec.checked_mpc_solution(msg, self.get_clock().now().nanoseconds * 1e-9,
                                                     ros_codec.STATE_MAX_AGE)[0]
        except ValueError as exc:
            self.refusals.refuse(topics.MPC_SOLUTION, str(exc))
            return
        self.planned = planned

    def _watched(self, add):
        """``add`` of the assembler, then the join watch: a part that completes no tick may
        show that a tick cannot join (a sensor late by more than imu_timeout)."""
        def watched(msg):
            joined = add(msg)
            if joined is None:
                self._check_join()
            return joined
        return watched

    def _check_join(self) -> None:
        """A tick whose sensors have not joined within imu_timeout is a fault of the estimator
        (counted, on the status as WARN naming the late topic, the last good state kept), once
        per tick; the next joined tick ends it."""
        pending = self.assembler.pending()
        if not pending:
            return
        if self._joined_at is None:
            self._joined_at = min(pending.values())
        tick, late = unjoined_sensors(pending, ros_codec.SensorAssembler.KINDS, self._joined_at, self.p["imu_timeout"])
        if not late or (self._late_tick is not None and tick <= self._late_tick):
            return
        self._late_tick = tick
        names = self._joined_topics
        held = ", ".join(f"{names[k]} at t = {pending[k]:.4f} s" if k in pending
                         else f"no {names[k]} since t = {self._joined_at:.4f} s" for k in late)
        reason = (f"{LATE_PREFIX} {', '.join(names[k] for k in late)} late for the tick at t = {tick:.4f} s "
                  f"({held}; imu_timeout {self.p['imu_timeout']} s): no /odom")
        self._report(self.estimator.report_fault(reason, tick), tick)

    def _on_readings(self, readings) -> None:
        self._joined_at = readings.t
        planned = None if self.planned is None else self.planned.contacts_at(readings.t)
        est = self.loop_update(readings, planned)
        if est is not None and not est.fault:
            self.pub_odom.publish(ros_codec.estimate_odometry_bytes(est, self.p["orientation_std"] ** 2,
                                                                    self.p["angular_velocity_std"] ** 2))

    # ---- the control loop's call --------------------------------------------------------
    def loop_update(self, readings, planned_stance):
        """The estimate of this tick (common.interfaces.Estimate), its faults logged and reported."""
        return self._report(self.estimator.update(readings, planned_stance), readings.t)

    def _report(self, est, t: float):
        """Log a fault when it starts or changes and when it ends; the status then at once."""
        fault = self.estimator.fault
        if fault != self._reported_fault:
            if fault:
                self.get_logger().error(f"state estimate: {fault} at t = {t:.3f} s: the last good "
                                        "state is kept (the control loop stands the robot)")
            else:
                self.get_logger().info(f"state estimate: sensors good again at t = {t:.3f} s")
            self._reported_fault = fault
            self.publish_status(t)
        elif t >= self._next_status:
            self.publish_status(t)
        return est

    def publish_status(self, t: float) -> None:
        self._next_status = t + 1.0 / self.p["status_rate"]
        values = dict(self.estimator.status_values(), **self.estimator.timer.status_values())
        values.update(self.refusals.status_values())
        fault = self.estimator.fault
        # never OK while no estimate goes out: a tick that did not join is a WARN (the sensors
        # may come again), a sensor value that cannot be used an ERROR
        level = ("WARN" if fault.startswith(LATE_PREFIX) else "ERROR") if fault else "OK"
        text = f"fault: {fault}" if fault else "estimating"
        self.pub_status.publish(ros_codec.status(t, "state_estimator", level, text, values))


def main(args=None) -> int:
    return run_node(StateEstimatorNode, "state_estimator_node", args)


if __name__ == "__main__":
    sys.exit(main())
