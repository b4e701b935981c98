"""Scans made by geometry alone (no MuJoCo): the returns of vertical cylinders and a floor for a
lidar at a base pose, the independent truth the obstacle mapper's tests hold it to."""

from __future__ import annotations

import math

import numpy as np

from legged_density_planner.common.lidar import LidarSpec
from legged_density_planner.common.rotations import rpy_to_matrix
from obstacle_mapper.mapper import PoseEstimate, Scan


def quat_from_rpy(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """x, y, z, w of R = Rz(yaw) Ry(pitch) Rx(roll)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return np.array([sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
                     cr * cp * sy - sr * sp * cy, cr * cp * cy + sr * sp * sy])


def true_ranges(spec: LidarSpec, base_pos, rpy, cylinders, height: float = 0.8, floor: bool = True) -> np.ndarray:
    """Noise-free ranges: the nearest of each beam's hits on the cylinders (cx, cy, r; from z = 0
    to ``height``) and the floor z = 0; +inf beyond range_max or without a hit, -inf under range_min."""
    R = rpy_to_matrix(rpy)
    origin = np.asarray(base_pos, float) + R @ spec.mount_xyz
    dirs = spec.directions() @ (R @ spec.mount_rotation()).T
    best = np.full(spec.beams, np.inf)
    for cx, cy, r in cylinders:
        ox, oy = origin[0] - cx, origin[1] - cy
        a = dirs[:, 0] ** 2 + dirs[:, 1] ** 2
        b = 2 * (ox * dirs[:, 0] + oy * dirs[:, 1])
        c = ox * ox + oy * oy - r * r
        disc = b * b - 4 * a * c
        ok = (disc >= 0) & (a > 1e-12)
        t = np.where(ok, (-b - np.sqrt(np.where(ok, disc, 0.0))) / (2 * np.where(ok, a, 1.0)), np.inf)
        z = origin[2] + np.where(ok, t, 0.0) * dirs[:, 2]
        t = np.where(ok & (t > 0) & (z >= 0) & (z <= height), t, np.inf)
        best = np.minimum(best, t)
    if floor:
        down = dirs[:, 2] < -1e-12
        t = np.where(down, -origin[2] / np.where(down, dirs[:, 2], -1.0), np.inf)
        best = np.minimum(best, t)
    best[best > spec.range_max] = np.inf
    best[best < spec.range_min] = -np.inf
    return best


def scan_at(spec: LidarSpec, base_pos, yaw: float, cylinders, rng=None, stamp: float = 0.0, rpy=None,
            **kw) -> Scan:
    rpy = (0.0, 0.0, yaw) if rpy is None else rpy
    r = true_ranges(spec, base_pos, rpy, cylinders, **kw)
    if rng is not None:
        finite = np.isfinite(r)
        r[finite] += rng.normal(0.0, 1.0, int(finite.sum())) * spec.noise_sigma(r[finite])
    return Scan(stamp, "lidar", spec.angle_min, spec.angle_max, spec.angle_increment, spec.range_min,
                spec.range_max, r.astype(np.float32))


def pose_at(base_pos, yaw: float, stamp: float = 0.0, std: float = 0.0, rpy=None) -> PoseEstimate:
    rpy = (0.0, 0.0, yaw) if rpy is None else rpy
    return PoseEstimate(stamp, np.asarray(base_pos, float), quat_from_rpy(*rpy), np.eye(2) * std * std)
