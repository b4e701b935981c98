"""The simulated Go1's sensors: the IMU from MuJoCo's sensors, and the joint encoders (no rclpy).

MuJoCo computes, at the ``imu`` site on the trunk (the base frame), a ``framequat``
(orientation), a ``gyro`` (angular velocity, site frame) and an ``accelerometer``
(specific force a - g, site frame); they are the values of the last physics step's
forward pass, one physics step old, as a real IMU's samples are a little late. The
model adds what a MEMS IMU adds:

- white noise per sample of standard deviation ``density * sqrt(rate)`` (a noise
  density in units/sqrt(Hz) sampled at the control rate), on the gyro and the
  accelerometer;
- a constant bias (a vector, in the IMU frame) on each;
- on the orientation (the IMU's own attitude filter), a small random rotation of
  ``orientation_noise`` rad standard deviation per axis.

Encoders: joint positions and velocities with optional white noise. All noise comes
from one seeded generator, so a lockstep run is repeatable.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import mujoco
import numpy as np

from legged_density_planner.common import robot
from legged_density_planner.common.interfaces import ImuReading, SensorReadings
from legged_density_planner.common.validation import finite_vector3, integer_at_least, nonnegative_number
from legged_density_planner.ros.cdr import stamped_seconds
from mujoco_bridge import kernels

IMU_SITE = "imu"
IMU_SENSORS = (("imu_quat", mujoco.mjtSensor.mjSENS_FRAMEQUAT, 4),
               ("imu_gyro", mujoco.mjtSensor.mjSENS_GYRO, 3),
               ("imu_accel", mujoco.mjtSensor.mjSENS_ACCELEROMETER, 3))


def add_imu(spec: mujoco.MjSpec, body: str) -> None:
    """An ``imu`` site at the origin of ``body`` with the three IMU sensors on it."""
    spec.body(body).add_site(name=IMU_SITE, pos=[0, 0, 0], size=[0.005, 0, 0])
    for name, kind, _ in IMU_SENSORS:
        sensor = spec.add_sensor()
        sensor.name, sensor.type = name, kind
        sensor.objtype, sensor.objname = mujoco.mjtObj.mjOBJ_SITE, IMU_SITE


@dataclass(frozen=True)
class SensorNoise:
    """Noise of the simulated sensors (the bridge's parameters give the defaults and their source)."""

    gyro_noise_density: float = 0.0          # rad/s/sqrt(Hz)
    accel_noise_density: float = 0.0         # m/s^2/sqrt(Hz)
    gyro_bias: np.ndarray = field(default_factory=lambda: np.zeros(3))    # rad/s, IMU frame
    accel_bias: np.ndarray = field(default_factory=lambda: np.zeros(3))   # m/s^2, IMU frame
    orientation_noise: float = 0.0           # rad per axis
    joint_position_noise: float = 0.0        # rad
    joint_velocity_noise: float = 0.0        # rad/s
    seed: int = 0

    def __post_init__(self):
        for name in ("gyro_noise_density", "accel_noise_density", "orientation_noise",
                     "joint_position_noise", "joint_velocity_noise"):
            object.__setattr__(self, name, nonnegative_number(name, getattr(self, name)))
        object.__setattr__(self, "gyro_bias", finite_vector3("gyro_bias", self.gyro_bias))
        object.__setattr__(self, "accel_bias", finite_vector3("accel_bias", self.accel_bias))
        integer_at_least("seed", self.seed, 0)

    def imu_variances(self, sample_dt: float) -> tuple[float, float, float]:
        """Per-sample variances of (orientation per axis, angular velocity, acceleration) noise,
        as the /imu message states them (the biases are not in them: they are unknown)."""
        return (self.orientation_noise ** 2, self.gyro_noise_density ** 2 / sample_dt,
                self.accel_noise_density ** 2 / sample_dt)


class SensorModel:
    """Reads the IMU sensors of a compiled model and adds the noise of ``SensorNoise``.

    ``fault`` (None, "nan" or "frozen") makes the IMU broken: its values non-finite, or
    the same sample (with its old stamp) again and again, as a sensor that stopped.
    """

    def __init__(self, model: mujoco.MjModel, sample_dt: float, noise: SensorNoise | None = None):
        self.noise = noise or SensorNoise()
        self.sample_dt = sample_dt
        self._address = {}
        for name, kind, size in IMU_SENSORS:
            sid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SENSOR, name)
            if sid < 0:
                raise KeyError(f"sensor {name} is not in the MuJoCo model (see sensors.add_imu)")
            self._address[name] = int(model.sensor_adr[sid])
        self._draws()
        self.reset()

    def reset(self) -> None:
        self.rng = np.random.default_rng(self.noise.seed)
        self.fault: str | None = None
        self._last_imu: ImuReading | None = None

    def _draws(self) -> None:
        """The white noise's scales in the order the draws are made (the joint encoders' 12 + 12,
        then the IMU's orientation, gyro and accelerometer 3 each; what is off draws nothing),
        and where the IMU's land in ``kernels.imu_sample``'s noise (9,)."""
        n, root_dt = self.noise, math.sqrt(self.sample_dt)
        joints = [np.full(robot.NUM_JOINTS, s) for s in (n.joint_position_noise, n.joint_velocity_noise) if s > 0.0]
        imu = [(k, s) for k, s in enumerate((n.orientation_noise, n.gyro_noise_density / root_dt,
                                             n.accel_noise_density / root_dt)) if s > 0.0]
        self._joint_scales = np.concatenate(joints) if joints else np.zeros(0)
        self._all_scales = np.concatenate([self._joint_scales] + [np.full(3, s) for _, s in imu])
        self._imu_slots = np.array([3 * k + i for k, _ in imu for i in range(3)], dtype=int)

    def _imu(self, data: mujoco.MjData, white: np.ndarray) -> ImuReading:
        """The IMU sample of now: MuJoCo's values plus bias and the noise drawn (``white``, in
        the order of ``_draws``), or the fault's."""
        n, a = self.noise, self._address
        noise = np.zeros(9)
        noise[self._imu_slots] = white
        s = kernels.imu_sample(data.sensordata, a["imu_quat"], a["imu_gyro"], a["imu_accel"], n.gyro_bias,
                               n.accel_bias, noise, n.orientation_noise > 0.0)
        gyro = s[4:7]
        if self.fault == "nan":
            gyro = np.full(3, np.nan)
        # stamped as its message is: the loop's estimator then computes with the time a node fed
        # /imu sees (a raw 2.519999999999944 against the stamp's 2.52 once put an MPC update on
        # the other side of a liftoff than its replay)
        reading = ImuReading(t=stamped_seconds(float(data.time)), quat=s[0:4], gyro=gyro, accel=s[7:10])
        self._last_imu = reading
        return reading

    def readings(self, data: mujoco.MjData, q: np.ndarray, dq: np.ndarray, foot_force: np.ndarray) -> SensorReadings:
        """IMU, encoders (with their noise) and foot forces of now; a frozen IMU draws no noise."""
        n = self.noise
        frozen = self.fault == "frozen" and self._last_imu is not None
        scales = self._joint_scales if frozen else self._all_scales
        # one draw of all the white noise: numpy's normal(0, s) is s times the standard normal drawn
        white = self.rng.standard_normal(scales.size) * scales if scales.size else scales
        j = 0
        if n.joint_position_noise > 0.0:
            q, j = q + white[0:robot.NUM_JOINTS], robot.NUM_JOINTS
        if n.joint_velocity_noise > 0.0:
            dq, j = dq + white[j:j + robot.NUM_JOINTS], j + robot.NUM_JOINTS
        imu = self._last_imu if frozen else self._imu(data, white[j:])
        return SensorReadings(t=stamped_seconds(float(data.time)), imu=imu, q=q, dq=dq, foot_force=foot_force)
