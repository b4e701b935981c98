"""The planar lidar on the trunk: its model and its geometry, shared by the bridge (which
simulates it) and the obstacle mapper (which reads it). No rclpy, no MuJoCo.

The defaults are a Hokuyo UTM-30LX's, the planar scanner of its class carried on legged
robots (Hokuyo's UTM-30LX specification sheet): 270 deg field of view in 1081 steps of
0.25 deg, 25 ms per scan (40 Hz), guaranteed range 0.1-30 m, repeated accuracy
sigma < 10 mm up to 10 m and < 30 mm beyond, accuracy +-30 mm up to 10 m (+-50 mm beyond).
The repeated accuracy is the white noise the bridge draws; the accuracy is a bound the
mapper adds to what it maps (it is not drawn: a systematic error per unit). A beam without
a return reads +inf (REP 117).

Frames: the scan is taken in the sensor frame ``lidar`` (x forward along the middle beam,
z up, beams counter-clockwise from ``angle_min``), mounted on ``base`` at ``mount_xyz``
with roll-pitch-yaw ``mount_rpy``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from legged_density_planner.common.rotations import quat_to_matrix, rpy_to_matrix
from legged_density_planner.common.validation import (finite_number, finite_vector3, integer_at_least,
                                                      nonnegative_number, number_in_range, positive_number)

LIDAR_FRAME = "lidar"


@dataclass(frozen=True)
class LidarSpec:
    """What the sensor is and where it sits (defaults: Hokuyo UTM-30LX on the Go1's head)."""

    rate: float = 40.0                  # Hz, scans per second
    fov_deg: float = 270.0              # field of view, centred on the sensor's x axis
    beams: int = 1081                   # beams per scan (0.25 deg apart)
    range_min: float = 0.1              # m
    range_max: float = 30.0             # m
    noise_near: float = 0.01            # m, 1 sigma up to noise_split
    noise_far: float = 0.03             # m, 1 sigma beyond
    noise_split: float = 10.0           # m
    accuracy: float = 0.03              # m, the systematic bound (not drawn; the mapper inflates by it)
    mount_xyz: np.ndarray = field(default_factory=lambda: np.array([0.2, 0.0, 0.1]))   # m, in base
    mount_rpy: np.ndarray = field(default_factory=lambda: np.zeros(3))                 # rad

    def __post_init__(self):
        positive_number("lidar_rate", self.rate)
        number_in_range("lidar_fov_deg", self.fov_deg, 0.0, 360.0, open_low=True)
        integer_at_least("lidar_beams", self.beams, 2)
        positive_number("lidar_range_min", self.range_min)
        if not positive_number("lidar_range_max", self.range_max) > self.range_min:
            raise ValueError(f"lidar_range_max must be > lidar_range_min ({self.range_min}), "
                             f"got {self.range_max!r}")
        for name in ("noise_near", "noise_far", "accuracy"):
            nonnegative_number(f"lidar_{name}", getattr(self, name))
        positive_number("lidar_noise_split", self.noise_split)
        object.__setattr__(self, "mount_xyz", finite_vector3("lidar_mount_xyz", self.mount_xyz))
        object.__setattr__(self, "mount_rpy", finite_vector3("lidar_mount_rpy", self.mount_rpy))

    # ------------------------------------------------------------------ the beams
    @property
    def angle_min(self) -> float:
        return -0.5 * math.radians(self.fov_deg)

    @property
    def angle_max(self) -> float:
        return 0.5 * math.radians(self.fov_deg)

    @property
    def angle_increment(self) -> float:
        return (self.angle_max - self.angle_min) / (self.beams - 1)

    def angles(self) -> np.ndarray:
        """The beam angles in the sensor frame, rad (angle_min + k * angle_increment)."""
        return self.angle_min + self.angle_increment * np.arange(self.beams)

    def directions(self) -> np.ndarray:
        """(beams, 3) unit beam directions in the sensor frame."""
        a = self.angles()
        return np.column_stack([np.cos(a), np.sin(a), np.zeros_like(a)])

    def noise_sigma(self, ranges) -> np.ndarray:
        """The 1-sigma range noise at each range (repeated accuracy)."""
        r = np.asarray(ranges, float)
        return np.where(r <= self.noise_split, self.noise_near, self.noise_far)

    # ------------------------------------------------------------------ frames
    def mount_rotation(self) -> np.ndarray:
        return rpy_to_matrix(self.mount_rpy)

    def sensor_pose(self, base_pos, base_quat_xyzw) -> tuple[np.ndarray, np.ndarray]:
        """(origin, rotation) of the sensor frame in the world for a base pose."""
        R_base = quat_to_matrix(base_quat_xyzw)
        return np.asarray(base_pos, float) + R_base @ self.mount_xyz, R_base @ self.mount_rotation()

    def points(self, ranges, base_pos, base_quat_xyzw) -> tuple[np.ndarray, np.ndarray]:
        """World points of the returns of a scan taken at a base pose, and the mask of the
        beams that returned (finite, within [range_min, range_max]); (n, 3) and (beams,)."""
        r = np.asarray(ranges, float)
        ok = np.isfinite(r) & (r >= self.range_min) & (r <= self.range_max)
        origin, R = self.sensor_pose(base_pos, base_quat_xyzw)
        local = self.directions()[ok] * r[ok, None]
        return origin + local @ R.T, ok

    @staticmethod
    def from_values(values: dict, prefix: str = "lidar_") -> "LidarSpec":
        """A spec from parameter values named ``lidar_rate``, ``lidar_fov_deg``, ... (those absent
        keep their defaults)."""
        kwargs = {}
        for name in ("rate", "fov_deg", "beams", "range_min", "range_max", "noise_near", "noise_far",
                     "noise_split", "accuracy", "mount_xyz", "mount_rpy"):
            if prefix + name in values:
                kwargs[name] = values[prefix + name]
        if "beams" in kwargs:
            kwargs["beams"] = int(kwargs["beams"])
        return LidarSpec(**kwargs)


def finite_pose(name: str, pos, quat_xyzw) -> tuple[np.ndarray, np.ndarray]:
    """A finite position and a unit quaternion, or ValueError naming ``name``."""
    p = np.asarray(pos, float).ravel()
    q = np.asarray(quat_xyzw, float).ravel()
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        raise ValueError(f"{name} position must be 3 finite numbers, got {p.tolist()}")
    if q.shape != (4,) or not np.all(np.isfinite(q)) or abs(float(np.linalg.norm(q)) - 1.0) > 1e-3:
        raise ValueError(f"{name} orientation must be a unit quaternion, got {q.tolist()}")
    for k, v in enumerate(p):
        finite_number(f"{name} position[{k}]", float(v))
    return p, q / np.linalg.norm(q)
