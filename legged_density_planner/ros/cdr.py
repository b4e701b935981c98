"""The two large messages of the outer layers as CDR bytes, without Python message objects.

A nav_msgs/Path of a few hundred poses and the /body_reference MultiDOFJointTrajectory
cost rclpy one Python object per field to build or to take; here they are written and
read with ``struct`` straight from and into arrays, in the wire format rclpy itself
uses (little-endian plain CDR, XCDR1: a 4-byte encapsulation header, then each
primitive aligned to its size counted from the end of that header). A publisher takes
these bytes as they are; a ``raw=True`` subscription hands them over. No rclpy here.
"""

from __future__ import annotations

import math
import struct
from typing import NamedTuple

import numpy as np

from legged_density_planner.common.interfaces import BaseReference
from legged_density_planner.ros.layout import BASE_JOINT, check_reference_ranges, reference_from_rows

ENCAPSULATION = b"\x00\x01\x00\x00"      # CDR little endian, no options
MAX_POINTS = 10_000      # points of a body reference that are decoded
MAX_PATH_POSES = 50_000  # poses of a path (the planner's default max_steps gives at most 20,001)
_I32_U32 = struct.Struct("<iI")
_U32 = struct.Struct("<I")
_7D = struct.Struct("<7d")
_6D = struct.Struct("<6d")


def stamped_seconds(seconds: float) -> float:
    """``seconds`` as a message stamp carries it: sec + nanosec * 1e-9 of :func:`to_sec_nanosec`
    (what a node reading the stamp sees; the control loop hands its stages the same value, so
    a stage fed over topics, or from a bag, computes with the time the loop's stages had)."""
    sec, nanosec = to_sec_nanosec(seconds)
    return sec + nanosec * 1e-9


def to_sec_nanosec(seconds: float) -> tuple[int, int]:
    """(sec, nanosec) of builtin_interfaces/Time for ``seconds`` (ros.codec.to_time uses it)."""
    sec = math.floor(seconds)
    nanosec = int(round((seconds - sec) * 1e9))
    if nanosec >= 1_000_000_000:
        sec, nanosec = sec + 1, nanosec - 1_000_000_000
    return int(sec), nanosec


class _Writer:
    def __init__(self):
        self.buf = bytearray(ENCAPSULATION)

    def align(self, n: int) -> None:
        pad = (-(len(self.buf) - 4)) % n
        if pad:
            self.buf += b"\x00" * pad

    def pack(self, st: struct.Struct, *values, align: int = 4) -> None:
        self.align(align)
        self.buf += st.pack(*values)

    def string(self, text: str) -> None:
        data = text.encode("utf-8") + b"\x00"
        self.pack(_U32, len(data))
        self.buf += data

    def time(self, seconds: float) -> None:
        self.pack(_I32_U32, *to_sec_nanosec(seconds))


class _Reader:
    def __init__(self, raw, what: str):
        self.raw, self.what = memoryview(raw), what
        if len(raw) < 4 or bytes(self.raw[:2]) != ENCAPSULATION[:2]:
            raise ValueError(f"{what}: not little-endian plain CDR")
        self.pos = 4

    def align(self, n: int) -> None:
        self.pos += (-(self.pos - 4)) % n

    def unpack(self, st: struct.Struct, align: int = 4):
        self.align(align)
        if self.pos + st.size > len(self.raw):
            raise ValueError(f"{self.what}: truncated at byte {self.pos}")
        values = st.unpack_from(self.raw, self.pos)
        self.pos += st.size
        return values

    def count(self, limit: int = 1_000_000) -> int:
        (n,) = self.unpack(_U32)
        if n > limit:
            raise ValueError(f"{self.what}: sequence length {n} exceeds {limit}")
        return n

    def string(self) -> str:
        n = self.count(limit=1 << 16)
        end = self.pos + n
        if n == 0 or end > len(self.raw) or self.raw[end - 1] != 0:
            raise ValueError(f"{self.what}: bad string at byte {self.pos}")
        text = bytes(self.raw[self.pos:end - 1]).decode("utf-8", errors="replace")
        self.pos = end
        return text

    def time(self) -> float:
        sec, nanosec = self.unpack(_I32_U32)
        return sec + nanosec * 1e-9


# ---- nav_msgs/Path ----------------------------------------------------------------------
class PathData(NamedTuple):
    stamp: float
    frame_id: str
    stamps: np.ndarray          # (N,) pose header stamps, s
    positions: np.ndarray       # (N, 3)
    orientations: np.ndarray    # (N, 4) x, y, z, w


def encode_path(stamp: float, stamps, positions, frame_id: str = "odom", orientations=None) -> bytes:
    """nav_msgs/Path: header (stamp, frame_id) and one PoseStamped per row of ``positions``
    ((N, 2) or (N, 3)) at ``stamps``; orientations (N, 4) x, y, z, w (default identity)."""
    p = np.asarray(positions, float)
    n = len(p)
    p = p.reshape(n, p.shape[-1] if p.ndim == 2 else 2)
    xyz = np.zeros((n, 3))
    xyz[:, :p.shape[1]] = p
    quat = np.tile([0.0, 0.0, 0.0, 1.0], (n, 1)) if orientations is None else np.asarray(orientations, float)
    rows = np.column_stack([xyz, quat]).tolist()
    w = _Writer()
    w.time(stamp)
    w.string(frame_id)
    w.pack(_U32, n)
    for t, row in zip(np.asarray(stamps, float).tolist(), rows):
        w.time(t)
        w.string(frame_id)
        w.pack(_7D, *row, align=8)
    return bytes(w.buf)


def decode_path(raw) -> PathData:
    """The arrays of a nav_msgs/Path in CDR bytes; ValueError if they are not one."""
    r = _Reader(raw, "nav_msgs/Path")
    stamp = r.time()
    frame = r.string()
    n = r.count(limit=MAX_PATH_POSES)
    stamps, rows = np.empty(n), np.empty((n, 7))
    for i in range(n):
        stamps[i] = r.time()
        r.string()
        rows[i] = r.unpack(_7D, align=8)
    return PathData(stamp, frame, stamps, rows[:, :3], rows[:, 3:])


# ---- /body_reference: trajectory_msgs/MultiDOFJointTrajectory -----------------------------
def encode_base_reference(reference: BaseReference, frame_id: str = "odom") -> bytes:
    """The body reference (layout in ros.layout): header.stamp = t0; point k holds the pose
    (translation, yaw-only rotation), the velocity (linear, angular.z = yaw rate) and
    time_from_start = t_k - t0."""
    t0 = float(reference.times[0])
    w = _Writer()
    w.time(t0)
    w.string(frame_id)
    w.pack(_U32, 1)
    w.string(BASE_JOINT)
    w.pack(_U32, len(reference.times))
    for t, p, yaw, v, yaw_rate in zip(reference.times.tolist(), reference.pos.tolist(), reference.yaw.tolist(),
                                      reference.vel.tolist(), reference.yaw_rate.tolist()):
        w.pack(_U32, 1)
        w.pack(_7D, p[0], p[1], p[2], 0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2), align=8)
        w.pack(_U32, 1)
        w.pack(_6D, v[0], v[1], v[2], 0.0, 0.0, yaw_rate, align=8)
        w.pack(_U32, 0)
        dt = t - t0
        sec = int(math.floor(dt))
        w.pack(_I32_U32, sec, min(int(round((dt - sec) * 1e9)), 999_999_999))
    return bytes(w.buf)


def decode_base_reference(raw) -> BaseReference:
    """A BaseReference from /body_reference CDR bytes (yaw unwrapped along the points).

    Raises ValueError naming what is wrong (layout, empty, not finite, times not increasing)."""
    what = "body reference"
    r = _Reader(raw, what)
    t0 = r.time()
    frame = r.string()
    if frame not in ("", "odom"):
        raise ValueError(f"{what} header.frame_id {frame!r} must be 'odom' (no TF lookup here)")
    names = [r.string() for _ in range(r.count(limit=1024))]
    if names != [BASE_JOINT]:
        raise ValueError(f"{what} must have joint_names ['{BASE_JOINT}'], got {names}")
    n = r.count(limit=MAX_POINTS)
    if n == 0:
        raise ValueError(f"{what} has no points")
    a = np.empty((n, 9))
    for k in range(n):
        if r.count() != 1:
            raise ValueError(f"{what} point {k} needs one transform and one velocity")
        tx, ty, tz, qx, qy, qz, qw = r.unpack(_7D, align=8)
        if not (abs(qx) <= 1e-6 and abs(qy) <= 1e-6 and abs(qz * qz + qw * qw - 1.0) <= 1e-3):
            raise ValueError(f"{what} point {k} rotation must be a unit yaw-only quaternion, got "
                             f"{[qx, qy, qz, qw]}")
        if r.count() != 1:
            raise ValueError(f"{what} point {k} needs one transform and one velocity")
        vx, vy, vz, wx, wy, wz = r.unpack(_6D, align=8)
        if not all(math.isfinite(v) and abs(v) <= 1e100 for v in (wx, wy)):
            raise ValueError(f"{what} point {k} velocities[0].angular must be finite, got {[wx, wy, wz]}")
        for _ in range(r.count(limit=1024)):      # accelerations (not used)
            r.unpack(_6D, align=8)
        sec, nanosec = r.unpack(_I32_U32)
        a[k] = (t0 + sec + nanosec * 1e-9, tx, ty, tz, 2.0 * math.atan2(qz, qw), vx, vy, vz, wz)
    reference = reference_from_rows(a)
    check_reference_ranges(reference)
    return reference
