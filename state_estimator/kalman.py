"""A linear Kalman filter for the base of a legged robot: IMU prediction, leg-odometry correction
(no rclpy, no Pinocchio).

State (18), world frame: x = (p, v, f_1 .. f_4): base position, base velocity, and the
positions of the four feet.

Prediction over dt with the world acceleration a = R a_imu + g (R the IMU orientation,
a_imu the specific force, g = (0, 0, -9.81)):

    p <- p + v dt + a dt^2 / 2,   v <- v + a dt,   f_i <- f_i

with process noise Q = diag(sigma_a^2 dt^3/3 I, sigma_a^2 dt I, sigma_f,i^2 dt I): a white
acceleration error of density sigma_a (m/s^2/sqrt(Hz)) and a random walk of each foot of
density sigma_f (m/sqrt(s)), the latter multiplied by ``swing_factor`` for a foot in swing
(it moves: the filter lets it go, and re-anchors it at touchdown).

Correction from leg kinematics, per foot i (r_i the foot relative to the base and u_i its
velocity relative to the base, both in the world frame, from the joint encoders and the gyro):

    f_i - p = r_i          (position; noise sigma_r)
    v = -u_i               (a stance foot does not move; noise sigma_u)
    f_i,z = foot_radius    (a stance foot is on the floor; noise sigma_h)

a swing foot's rows get their variances multiplied by ``swing_factor`` (they then carry
next to no information). All 28 rows are linear in x: y = H x + noise.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from legged_density_planner.common.validation import finite_number, positive_number
from state_estimator import kernels

GRAVITY = np.array([0.0, 0.0, -9.81])
N_FEET = 4
N_STATE = 6 + 3 * N_FEET
N_MEAS = 3 * N_FEET + 3 * N_FEET + N_FEET


@dataclass(frozen=True)
class KalmanSettings:
    """Noise densities and standard deviations of the filter (config/estimator.yaml has the defaults)."""

    accel_noise: float = 0.2              # m/s^2/sqrt(Hz): prediction error of the acceleration
    foot_drift: float = 0.01              # m/sqrt(s): random walk of a stance foot (slip)
    foot_position_noise: float = 0.005    # m: leg kinematics error
    foot_velocity_noise: float = 0.08     # m/s: relative foot velocity error (encoder velocity, impacts)
    foot_height_noise: float = 0.005      # m: how far a stance foot may be off the floor
    swing_factor: float = 1e4             # variance multiplier of a swing foot's process and measurement
    foot_radius: float = 0.02             # m: the foot sphere centre is this high on the floor
    initial_position_std: float = 0.01    # m
    initial_velocity_std: float = 0.05    # m/s

    def __post_init__(self):
        for name in ("accel_noise", "foot_drift", "foot_position_noise", "foot_velocity_noise",
                     "foot_height_noise", "swing_factor", "initial_position_std", "initial_velocity_std"):
            object.__setattr__(self, name, positive_number(name, getattr(self, name)))
        object.__setattr__(self, "foot_radius", finite_number("foot_radius", self.foot_radius))
        if self.swing_factor < 1.0:
            raise ValueError(f"swing_factor must be >= 1, got {self.swing_factor!r}")


def _observation() -> np.ndarray:
    """H (28, 18): relative foot positions, base velocity (one block per foot), foot heights."""
    H = np.zeros((N_MEAS, N_STATE))
    for i in range(N_FEET):
        rows = slice(3 * i, 3 * i + 3)
        H[rows, 0:3] = -np.eye(3)
        H[rows, 6 + 3 * i:9 + 3 * i] = np.eye(3)
        H[12 + 3 * i:15 + 3 * i, 3:6] = np.eye(3)
        H[24 + i, 6 + 3 * i + 2] = 1.0
    return H


class LinearKalmanFilter:
    """Constant: the settings and H. Mutable: the state x (18,) and its covariance P (18, 18)."""

    H = _observation()

    def __init__(self, settings: KalmanSettings | None = None):
        self.settings = settings or KalmanSettings()
        self.x = np.zeros(N_STATE)
        self.P = np.eye(N_STATE)
        self.initialized = False
        self.configure(self.settings)

    def configure(self, settings: KalmanSettings) -> None:
        """New noise settings from now on (the state and its covariance are kept)."""
        self.settings = s = settings
        self._variance = np.concatenate([np.full(3 * N_FEET, s.foot_position_noise ** 2),
                                         np.full(3 * N_FEET, s.foot_velocity_noise ** 2),
                                         np.full(N_FEET, s.foot_height_noise ** 2)])

    # ---- state views --------------------------------------------------------------
    @property
    def position(self) -> np.ndarray:
        return self.x[0:3].copy()

    @property
    def velocity(self) -> np.ndarray:
        return self.x[3:6].copy()

    @property
    def feet(self) -> np.ndarray:
        return self.x[6:].reshape(N_FEET, 3).copy()

    # ---- the filter ---------------------------------------------------------------
    def initialize(self, position, feet_relative) -> None:
        """Start at base ``position`` at rest, the feet at ``position + feet_relative`` (4, 3)."""
        s = self.settings
        p = np.asarray(position, float)
        self.x = np.concatenate([p, np.zeros(3), (p + np.asarray(feet_relative, float)).ravel()])
        self.P = np.diag(np.concatenate([np.full(3, s.initial_position_std ** 2),
                                         np.full(3, s.initial_velocity_std ** 2),
                                         np.full(3 * N_FEET, s.foot_position_noise ** 2)]))
        self.initialized = True

    def predict(self, accel_world, dt: float, stance) -> None:
        """Propagate x and P by ``dt`` with the world acceleration ``accel_world`` (a, not a - g)
        (:func:`state_estimator.kernels.predict`, in place)."""
        s = self.settings
        kernels.predict(self.x, self.P, np.asarray(accel_world, float), float(dt), np.asarray(stance, bool),
                        s.accel_noise, s.foot_drift, s.swing_factor)

    def measurement_variance(self, stance) -> np.ndarray:
        """The diagonal of the measurement covariance (28,) for this stance."""
        factor = np.where(np.asarray(stance, bool), 1.0, self.settings.swing_factor)
        return self._variance * np.concatenate([np.repeat(factor, 3), np.repeat(factor, 3), factor])

    def measurement(self, feet_relative, feet_velocity) -> np.ndarray:
        """y (28,): r_i, -u_i per foot and the foot radius as each foot's height."""
        r = np.asarray(feet_relative, float).reshape(N_FEET, 3)
        u = np.asarray(feet_velocity, float).reshape(N_FEET, 3)
        return np.concatenate([r.ravel(), (-u).ravel(), np.full(N_FEET, self.settings.foot_radius)])

    def correct(self, feet_relative, feet_velocity, stance) -> np.ndarray:
        """The Kalman update with the leg kinematics (Joseph form); returns the innovation (28,)
        (:func:`state_estimator.kernels.correct`, in place on x and P)."""
        s = self.settings
        return kernels.correct(self.x, self.P, self.H, np.asarray(feet_relative, float).reshape(N_FEET, 3),
                               np.asarray(feet_velocity, float).reshape(N_FEET, 3), np.asarray(stance, bool),
                               self._variance, s.swing_factor, s.foot_radius)
