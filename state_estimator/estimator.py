"""The state estimator of the control loop: what the controllers see of the robot, made from
its sensors (no rclpy).

Each tick, from :class:`SensorReadings` (IMU, joint encoders, foot forces) and, when the
MPC has one, its gait schedule:

1. checks the readings: an IMU sample that is not finite, not a unit quaternion, or
   older than ``imu_timeout`` (stale), or encoders that are not finite, is a fault: the
   estimate is not updated from it, it is reported (``fault``), and the last good base
   state is kept (the control loop then stands the robot);
2. decides the stance the filter anchors: a foot the floor pushes with more than
   ``stance_force`` N and, when the MPC's schedule is known, that the schedule has in
   stance; the contact flags the controllers get are the feet pushed with more than
   ``contact_force`` N (the foot sensors);
3. leg kinematics (Pinocchio, the base at the origin): each foot's position r_b,
   velocity J dq and angular velocity w_rel relative to the base, in the base frame; in
   the world frame r = R r_b and, since a stance foot sphere of radius rho rolls without
   slipping (its centre moves at w_foot x rho e_z, w_foot = R (w + w_rel)),
   u = R (J dq + w x r_b) - w_foot x rho e_z, with R the IMU orientation and w the gyro;
4. the :class:`~state_estimator.kalman.LinearKalmanFilter`: predicted with the IMU's
   acceleration R a_imu + g, corrected with r, u and the stance.

The output is a :class:`RobotState` (position and velocity from the filter, orientation
and angular velocity from the IMU, joints from the encoders, stance as the contacts)
and its covariances.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace

import numpy as np
import pinocchio as pin

from legged_density_planner.common import robot
from legged_density_planner.common.interfaces import Estimate, RobotState, SensorReadings
from legged_density_planner.common.rotations import quat_to_matrix
from legged_density_planner.common.timing import UpdateTimer
from legged_density_planner.common.validation import nonnegative_number, positive_number
from state_estimator import kernels
from state_estimator.kalman import GRAVITY, KalmanSettings, LinearKalmanFilter

QUAT_NORM_TOLERANCE = 0.05


@dataclass(frozen=True)
class EstimatorSettings:
    kalman: KalmanSettings = field(default_factory=KalmanSettings)
    contact_force: float = 1.0          # N: a foot pushed harder than this touches the floor (contact flag)
    stance_force: float = 20.0          # N: a foot pushed harder than this (and planned in stance) anchors the filter
    imu_timeout: float = 0.02           # s: an IMU sample older than this is stale
    max_dt: float = 0.05                # s: a longer gap between ticks is predicted over max_dt only
    orientation_std: float = 0.002      # rad: the reported orientation covariance (the IMU's attitude)
    angular_velocity_std: float = 0.01  # rad/s: the reported angular velocity covariance

    def __post_init__(self):
        nonnegative_number("contact_force", self.contact_force)
        nonnegative_number("stance_force", self.stance_force)
        for name in ("imu_timeout", "max_dt", "orientation_std", "angular_velocity_std"):
            positive_number(name, getattr(self, name))


class LegKinematics:
    """Feet relative to the base from the joint encoders (Pinocchio, the base at the origin)."""

    def __init__(self):
        self.model = robot.pinocchio_model()
        self.data = self.model.createData()
        self.foot_ids = [self.model.getFrameId(f) for f in robot.FOOT_FRAMES]
        self._q = robot.pin_q(np.zeros(3), [0.0, 0.0, 0.0, 1.0], np.zeros(robot.NUM_JOINTS))
        self._v = np.zeros(self.model.nv)

    def relative(self, q, dq) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(r_b, J dq, w_rel), each (4, 3), base frame: the foot sphere centres relative to the base,
        their velocities relative to the base, and the feet's angular velocities relative to it."""
        self._q[7:] = q
        self._v[6:] = dq
        model, data = self.model, self.data
        pin.forwardKinematics(model, data, self._q, self._v)
        pin.updateFramePlacements(model, data)
        oMf = data.oMf
        pos, vel, ang = np.empty((4, 3)), np.empty((4, 3)), np.empty((4, 3))
        for k, i in enumerate(self.foot_ids):
            pos[k] = oMf[i].translation
            twist = pin.getFrameVelocity(model, data, i, pin.LOCAL_WORLD_ALIGNED)
            vel[k], ang[k] = twist.linear, twist.angular
        return pos, vel, ang


_GOOD_SHAPES = [(4,), (3,), (3,), (robot.NUM_JOINTS,), (robot.NUM_JOINTS,)]


def imu_fault(readings: SensorReadings, timeout: float) -> str:
    """Why the readings cannot be used ("" when they can)."""
    imu = readings.imu
    try:        # the good tick in one test of all its numbers; the reason is found only on failure
        arrays = [np.asarray(v, float) for v in (imu.quat, imu.gyro, imu.accel, readings.q, readings.dq)]
        if ([a.shape for a in arrays] == _GOOD_SHAPES and np.isfinite(np.concatenate(arrays)).all()
                and abs(math.sqrt(float(arrays[0] @ arrays[0])) - 1.0) <= QUAT_NORM_TOLERANCE
                and math.isfinite(imu.t) and not readings.t - imu.t > timeout + 1e-9):
            return ""
    except (TypeError, ValueError):
        pass
    for name, value in (("quat", imu.quat), ("gyro", imu.gyro), ("accel", imu.accel)):
        arr = np.asarray(value, float)
        if arr.shape != ((4,) if name == "quat" else (3,)):
            return f"imu {name} has shape {arr.shape}"
        if not np.all(np.isfinite(arr)):
            return f"imu {name} is not finite: {arr.tolist()}"
    norm = float(np.linalg.norm(imu.quat))
    if abs(norm - 1.0) > QUAT_NORM_TOLERANCE:
        return f"imu quat has norm {norm:.4g}, not 1"
    if not math.isfinite(imu.t) or readings.t - imu.t > timeout + 1e-9:
        return f"imu stale: its sample is from t = {imu.t:.4f} s, now is {readings.t:.4f} s"
    for name in ("q", "dq"):
        arr = np.asarray(getattr(readings, name), float)
        if arr.shape != (robot.NUM_JOINTS,) or not np.all(np.isfinite(arr)):
            return f"encoder {name} is not {robot.NUM_JOINTS} finite values: {arr.tolist()}"
    return ""


def unjoined_sensors(stamps: dict, kinds, since: float, timeout: float) -> tuple[float, list]:
    """Which sensors keep a tick from joining, and the tick: ``stamps`` {kind: stamp} of the
    parts held for a join (every kind must arrive with one stamp), ``since`` the stamp of the
    last joined tick (or of the first message). The tick is the newest stamp held; a kind
    is late when its part is older than that tick by more than ``timeout`` (s), or missing
    while the tick is more than ``timeout`` after ``since``. (tick, []) while nothing is late."""
    newest = max(stamps.values())
    late = [k for k in kinds if (k in stamps and newest - stamps[k] > timeout + 1e-9)
            or (k not in stamps and newest - since > timeout + 1e-9)]
    return newest, late


class StateEstimator:
    """Constant: settings and the leg kinematics. Mutable: the filter, the last good estimate,
    the fault state, counters and update times."""

    def __init__(self, settings: EstimatorSettings | None = None, initial_xy=(0.0, 0.0)):
        self.settings = settings or EstimatorSettings()
        self.kin = LegKinematics()
        self.filter = LinearKalmanFilter(self.settings.kalman)
        self.initial_xy = np.asarray(initial_xy, float)
        self.last: Estimate | None = None
        self.fault = ""
        self.counters = {"updates": 0, "faults": 0, "faulty_ticks": 0}
        self.last_fault_reason = ""
        self.timer = UpdateTimer()
        self._t: float | None = None

    def replace_settings(self, settings: EstimatorSettings) -> None:
        """New settings from the next update on (the filter's state is kept)."""
        self.settings = settings
        self.filter.configure(settings.kalman)

    def reset(self, initial_xy=None) -> None:
        if initial_xy is not None:
            self.initial_xy = np.asarray(initial_xy, float)
        self.filter = LinearKalmanFilter(self.settings.kalman)
        self.last, self.fault, self._t = None, "", None

    def touching(self, readings: SensorReadings, threshold: float | None = None) -> np.ndarray:
        """Feet the floor pushes with more than ``threshold`` N (default ``contact_force``: the
        foot sensors' contact flags the controllers get, e.g. to see an early touchdown)."""
        force = np.linalg.norm(np.asarray(readings.foot_force, float).reshape(4, 3), axis=1)
        return force > (self.settings.contact_force if threshold is None else threshold)

    def stance(self, readings: SensorReadings, planned=None) -> np.ndarray:
        """Feet the filter anchors: pushed with more than ``stance_force`` N, and in stance in the
        schedule when it is given."""
        pushed = self.touching(readings, self.settings.stance_force)
        return pushed if planned is None else pushed & np.asarray(planned, bool)

    def update(self, readings: SensorReadings, planned_stance=None) -> Estimate | None:
        """The estimate of this tick (None before the first good readings). A second call for
        the same time returns the last estimate unchanged."""
        if self._t is not None and readings.t <= self._t and self.last is not None:
            return self.last
        start = time.perf_counter()
        reason = imu_fault(readings, self.settings.imu_timeout)
        if reason:
            self._on_fault(reason, readings)
        else:
            self._estimate(readings, planned_stance)
        self.timer.add((time.perf_counter() - start) * 1e3)
        return self.last

    def _on_fault(self, reason: str, readings: SensorReadings) -> None:
        self.report_fault(reason, readings.t)

    def report_fault(self, reason: str, t: float) -> Estimate | None:
        """A tick at ``t`` that cannot be used, found by the caller (the node on its own: its
        sensors did not join, see :func:`unjoined_sensors`): the same latch as a fault of the
        readings. Counted, ``fault`` set until good readings come again, the last good state
        kept (returned, stamped ``t``, with the reason)."""
        if not self.fault:
            self.counters["faults"] += 1
        self.fault, self.last_fault_reason = reason, reason
        self.counters["faulty_ticks"] += 1
        self._t = t
        if self.last is not None:
            self.last = Estimate(replace(self.last.state, t=t), self.last.position_cov,
                                 self.last.velocity_cov, np.zeros(4, bool), reason)
        return self.last

    def _estimate(self, readings: SensorReadings, planned_stance) -> None:
        s, kf, imu = self.settings, self.filter, readings.imu
        quat = np.asarray(imu.quat, float) / np.linalg.norm(imu.quat)
        R = quat_to_matrix(quat)
        gyro = np.asarray(imu.gyro, float)
        r_b, v_b, w_b = self.kin.relative(readings.q, readings.dq)
        # a stance foot rolls on the floor: its sphere centre moves at w_foot x (radius e_z), so
        # v = w_foot x (radius e_z) - u with u the centre's velocity relative to the base
        r, u = kernels.leg_measurements(R, gyro, r_b, v_b, w_b, s.kalman.foot_radius)
        stance = self.stance(readings, planned_stance)
        if not kf.initialized:
            height = s.kalman.foot_radius - float(np.mean(r[:, 2]))
            kf.initialize(np.array([self.initial_xy[0], self.initial_xy[1], height]), r)
        else:
            dt = min(readings.t - self._t, s.max_dt)
            if self.fault:      # back from a fault: the velocity is not known any more
                kf.P[3:6, 3:6] += np.eye(3) * s.kalman.initial_velocity_std ** 2
            kf.predict(R @ np.asarray(imu.accel, float) + GRAVITY, dt, stance)
            kf.correct(r, u, stance)
        self.fault, self._t = "", readings.t
        self.counters["updates"] += 1
        state = RobotState(t=readings.t, base_pos=kf.position, base_quat=quat, base_lin_vel=kf.velocity,
                           base_ang_vel=gyro.copy(), q=np.asarray(readings.q, float).copy(),
                           dq=np.asarray(readings.dq, float).copy(), foot_contact=self.touching(readings))
        self.last = Estimate(state, kf.P[0:3, 0:3].copy(), kf.P[3:6, 3:6].copy(), stance)

    def status_values(self) -> dict:
        values = dict(self.counters)
        values.update(fault=self.fault, last_fault_reason=self.last_fault_reason,
                      initialized=self.filter.initialized)
        return values
