"""Rotations without Pinocchio: quaternions (x, y, z, w), roll-pitch-yaw, yaw helpers.

Conventions: a quaternion maps the base frame to the world frame; roll-pitch-yaw
is R = Rz(yaw) Ry(pitch) Rx(roll).
"""

from __future__ import annotations

import math

import numpy as np


def quat_to_matrix(q_xyzw) -> np.ndarray:
    """Rotation matrix of a unit quaternion (x, y, z, w)."""
    x, y, z, w = q_xyzw
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def skew(v) -> np.ndarray:
    """[v]x, the matrix of the cross product v x ."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


_NEXT = np.array([1, 2, 0])
_PREV = np.array([2, 0, 1])


def cross(a, b) -> np.ndarray:
    """a x b over the last axis (length 3): (a1 b2 - a2 b1, a2 b0 - a0 b2, a0 b1 - a1 b0), the
    products and differences np.cross computes, without its axis handling (which costs more
    than the arithmetic for the stack's few vectors). Two single vectors go through Python
    floats (the same IEEE operations), batches through numpy."""
    if np.ndim(a) == 1 and np.ndim(b) == 1:
        a0, a1, a2 = a.tolist() if isinstance(a, np.ndarray) else a
        b0, b1, b2 = b.tolist() if isinstance(b, np.ndarray) else b
        return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])
    a, b = np.asarray(a), np.asarray(b)
    return np.take(a, _NEXT, -1) * np.take(b, _PREV, -1) - np.take(a, _PREV, -1) * np.take(b, _NEXT, -1)


def rot_x(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0, 0], [0, c, -s], [0, s, c]])


def rot_y(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1.0, 0], [-s, 0, c]])


def rot_z(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def rpy_to_matrix(rpy) -> np.ndarray:
    """R = Rz(yaw) Ry(pitch) Rx(roll)."""
    return rot_z(rpy[2]) @ rot_y(rpy[1]) @ rot_x(rpy[0])


def matrix_to_rpy(R) -> np.ndarray:
    """(roll, pitch, yaw) of R = Rz(yaw) Ry(pitch) Rx(roll), pitch in [-pi/2, pi/2]."""
    pitch = math.asin(max(-1.0, min(1.0, -R[2, 0])))
    roll = math.atan2(R[2, 1], R[2, 2])
    yaw = math.atan2(R[1, 0], R[0, 0])
    return np.array([roll, pitch, yaw])


def quat_xyzw_to_rpy(q) -> np.ndarray:
    return matrix_to_rpy(quat_to_matrix(q))


def yaw_of_quat(q_xyzw) -> float:
    """Heading atan2(R10, R00) of a quaternion (x, y, z, w)."""
    x, y, z, w = q_xyzw
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def yaw_quat_xyzw(yaw: float) -> np.ndarray:
    """The quaternion (x, y, z, w) of a rotation by ``yaw`` about z."""
    return np.array([0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)])


def wrap_angle(a: float) -> float:
    """a wrapped to [-pi, pi)."""
    return (a + math.pi) % (2 * math.pi) - math.pi
