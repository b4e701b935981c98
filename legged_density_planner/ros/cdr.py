"""The large messages of the outer layers as CDR bytes, without Python message objects.

A nav_msgs/Path of a few hundred poses, the /body_reference MultiDOFJointTrajectory and
the /mpc/solution JointTrajectory (76 doubles per node) cost rclpy one Python object per
field to build or to take, and the bridge's state messages (Odometry, Imu, JointState) go
out at every publish tick and NMPC update; here they are written and read with
``struct`` straight from and into arrays, in the wire format rclpy itself
uses (little-endian plain CDR, XCDR1: a 4-byte encapsulation header, then each
primitive aligned to its size counted from the end of that header). A publisher takes
these bytes as they are; a ``raw=True`` subscription hands them over. No rclpy here.

Past the first element, the poses of a Path whose frame ids are all one string, the
points of a body reference without accelerations and those of an /mpc/solution with
positions only are records of one size and layout, so they are written and read as one
numpy structured array; anything else (mixed frame ids, accelerations) goes element by
element, as the first element does.
"""

from __future__ import annotations

import math
import struct
from typing import NamedTuple

import numpy as np

from legged_density_planner.common.interfaces import BaseReference
from legged_density_planner.common.validation import MAX_ABS_COORDINATE
from legged_density_planner.ros.inputs import MAX_SEQUENCE, first_out_of_range
from legged_density_planner.ros.layout import (BASE_JOINT, MAX_MPC_POINTS, MPC_CHANNELS, check_reference_ranges,
                                               reference_from_rows)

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

    def doubles(self, values) -> None:
        """A sequence<double>: its count, then (aligned to 8 unless empty: rclpy pads no empty
        sequence) the values."""
        v = np.asarray(values, "<f8").ravel()
        self.pack(_U32, v.size)
        if v.size:
            self.align(8)
            self.buf += v.tobytes()

    def offset(self) -> int:
        """The position counted from the end of the encapsulation header (alignment origin)."""
        return len(self.buf) - 4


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

    def doubles(self, n: int) -> np.ndarray:
        """The ``n`` doubles of a sequence<double> whose count was just read (aligned to 8
        unless empty), as a new array."""
        if not n:
            return np.zeros(0)
        self.align(8)
        if self.pos + 8 * n > len(self.raw):
            raise ValueError(f"{self.what}: truncated at byte {self.pos}")
        values = np.frombuffer(self.raw, "<f8", n, self.pos).astype(float)
        self.pos += 8 * n
        return values


def _stamps_sec_nanosec(seconds, what: str) -> tuple[np.ndarray, np.ndarray]:
    """:func:`to_sec_nanosec` of every element of ``seconds`` (ValueError if one is not a
    finite time an int32 ``sec`` holds)."""
    s = np.asarray(seconds, float)
    if not np.all(np.isfinite(s)) or (s.size and not (-2.0 ** 31 <= s.min() and s.max() < 2.0 ** 31 - 1)):
        raise ValueError(f"{what}: stamps must be finite and within int32 seconds")
    sec = np.floor(s)
    nanosec = np.rint((s - sec) * 1e9)        # round half to even, as Python's round()
    carry = nanosec >= 1e9
    return (sec + carry).astype(np.int64), np.where(carry, nanosec - 1e9, nanosec).astype(np.int64)


def _pose_dtype(frame_bytes: int) -> np.dtype:
    """A PoseStamped starting 8-aligned: stamp, frame_id (u32 length with the NUL, bytes), pad, 7 doubles."""
    pose_at = 12 + frame_bytes + (-(12 + frame_bytes)) % 8
    return np.dtype({"names": ["sec", "nanosec", "length", "frame", "pose"],
                     "formats": ["<i4", "<u4", "<u4", f"S{frame_bytes}", ("<f8", 7)],
                     "offsets": [0, 4, 8, 12, pose_at], "itemsize": pose_at + 56})


# A MultiDOFJointTrajectoryPoint starting at 4 mod 8 with one transform, one velocity and no
# acceleration: counts, the doubles (8-aligned), time_from_start; it ends at 4 mod 8 again.
_POINT_DTYPE = np.dtype({"names": ["n_transforms", "transform", "n_velocities", "velocity", "n_accelerations",
                                   "sec", "nanosec"],
                         "formats": ["<u4", ("<f8", 7), "<u4", ("<f8", 6), "<u4", "<i4", "<u4"],
                         "offsets": [0, 4, 60, 68, 116, 120, 124], "itemsize": 128})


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
    rows = np.zeros((n, 7))
    rows[:, :p.shape[1]] = p
    if orientations is None:
        rows[:, 6] = 1.0
    else:
        rows[:, 3:] = orientations
    stamps = np.asarray(stamps, float)
    w = _Writer()
    w.time(stamp)
    w.string(frame_id)
    w.pack(_U32, n)
    first = 0
    while first < n and w.offset() % 8:        # element by element until the records are 8-aligned
        w.time(float(stamps[first]))
        w.string(frame_id)
        w.pack(_7D, *rows[first].tolist(), align=8)
        first += 1
    if first < n:
        frame = frame_id.encode("utf-8")
        records = np.zeros(n - first, _pose_dtype(len(frame) + 1))
        records["sec"], records["nanosec"] = _stamps_sec_nanosec(stamps[first:], "nav_msgs/Path")
        records["length"] = len(frame) + 1
        records["frame"] = frame
        records["pose"] = rows[first:]
        w.buf += records.tobytes()
    return bytes(w.buf)


def decode_path(raw) -> PathData:
    """The arrays of a nav_msgs/Path in CDR bytes; ValueError if they are not one."""
    r = _Reader(raw, "nav_msgs/Path")
    stamp = r.time()
    frame = r.string()
    n = r.count(limit=MAX_PATH_POSES)
    stamps, rows = np.empty(n), np.empty((n, 7))
    i, tried = 0, False
    while i < n:
        if not tried and r.pos % 8 == 4 and r.pos + 12 <= len(r.raw):   # 8-aligned: the rest as records?
            tried = True       # once: a path that does not fit is read pose by pose (linear time)
            (length,) = _U32.unpack_from(r.raw, r.pos + 8)
            if 0 < length <= 1 << 16:
                records = _uniform_poses(r, length, n - i)
                if records is not None:
                    stamps[i:] = records["sec"] + records["nanosec"] * 1e-9
                    rows[i:] = records["pose"]
                    break
        stamps[i] = r.time()
        r.string()
        rows[i] = r.unpack(_7D, align=8)
        i += 1
    return PathData(stamp, frame, stamps, rows[:, :3], rows[:, 3:])


class OdometryData(NamedTuple):
    stamp: float
    position: np.ndarray        # (3,)
    orientation: np.ndarray     # (4,) x, y, z, w
    linear: np.ndarray          # (3,) twist.twist.linear (the child frame's, as the stack sends it)
    angular: np.ndarray         # (3,)


_COVARIANCE_BYTES = 36 * 8


def decode_odometry(raw) -> OdometryData:
    """The stamp, pose and twist of a nav_msgs/Odometry in CDR bytes (covariances skipped);
    ValueError if they are not one."""
    r = _Reader(raw, "nav_msgs/Odometry")
    stamp = r.time()
    r.string()                      # header.frame_id
    r.string()                      # child_frame_id
    pose = r.unpack(_7D, align=8)
    r.pos += _COVARIANCE_BYTES
    twist = r.unpack(_6D, align=8)
    if r.pos + _COVARIANCE_BYTES > len(r.raw):
        raise ValueError(f"{r.what}: truncated at byte {r.pos}")
    return OdometryData(stamp, np.array(pose[:3]), np.array(pose[3:]), np.array(twist[:3]), np.array(twist[3:]))


# ---- the state topics (the bridge's, at every publish tick and every NMPC update) ------------
def _doubles_block(w: _Writer, *arrays) -> None:
    """Fixed-size double fields one after the other (aligned to 8 once: each keeps it)."""
    w.align(8)
    w.buf += np.concatenate([np.asarray(a, "<f8").ravel() for a in arrays]).tobytes()


def encode_odometry(stamp: float, frame_id: str, child_frame_id: str, position, orientation, linear, angular,
                    pose_covariance=None, twist_covariance=None) -> bytes:
    """nav_msgs/Odometry: pose (position, orientation x, y, z, w) and twist (linear, angular)
    with their 6x6 covariances row-major (zeros if None), as rclpy serializes it."""
    w = _Writer()
    w.time(stamp)
    w.string(frame_id)
    w.string(child_frame_id)
    zeros = np.zeros(36)
    _doubles_block(w, position, orientation, zeros if pose_covariance is None else pose_covariance,
                   linear, angular, zeros if twist_covariance is None else twist_covariance)
    return bytes(w.buf)


def encode_imu(stamp: float, frame_id: str, orientation, orientation_covariance, angular_velocity,
               angular_velocity_covariance, linear_acceleration, linear_acceleration_covariance) -> bytes:
    """sensor_msgs/Imu (orientation x, y, z, w; 3x3 covariances row-major), as rclpy serializes it."""
    w = _Writer()
    w.time(stamp)
    w.string(frame_id)
    _doubles_block(w, orientation, orientation_covariance, angular_velocity, angular_velocity_covariance,
                   linear_acceleration, linear_acceleration_covariance)
    return bytes(w.buf)


class JointStateEncoder:
    """sensor_msgs/JointState CDR bytes for a fixed header frame and fixed names: everything
    up to the first value sequence is laid out once; each message writes the stamp and the
    three sequences (empty ones without padding, as rclpy writes them)."""

    def __init__(self, names, frame_id: str = ""):
        self.names = tuple(str(n) for n in names)
        w = _Writer()
        w.time(0.0)
        w.string(frame_id)
        w.pack(_U32, len(self.names))
        for name in self.names:
            w.string(name)
        self._head = bytes(w.buf)

    def encode(self, stamp: float, position=(), velocity=(), effort=()) -> bytes:
        w = _Writer()
        w.buf = bytearray(self._head)
        w.buf[4:12] = _I32_U32.pack(*to_sec_nanosec(stamp))
        for values in (position, velocity, effort):
            w.doubles(values)
        return bytes(w.buf)


class JointStateData(NamedTuple):
    stamp: float
    name: tuple[str, ...]
    position: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray


def decode_joint_state(raw, max_joints: int = 1000) -> JointStateData:
    """The stamp, names and the three value sequences of a sensor_msgs/JointState in CDR
    bytes; ValueError if they are not one."""
    r = _Reader(raw, "sensor_msgs/JointState")
    stamp = r.time()
    r.string()                      # header.frame_id
    names = tuple(r.string() for _ in range(r.count(limit=max_joints)))
    values = [r.doubles(r.count(limit=max_joints)) for _ in range(3)]
    return JointStateData(stamp, names, *values)


def _uniform_poses(r: _Reader, frame_bytes: int, n: int):
    """The next ``n`` poses as records if every frame_id has ``frame_bytes`` bytes (NUL-ended),
    else None with ``r`` where it was."""
    dtype = _pose_dtype(frame_bytes)
    if r.pos + n * dtype.itemsize > len(r.raw):
        return None
    records = np.frombuffer(r.raw, dtype, count=n, offset=r.pos)
    terminators = np.frombuffer(r.raw, np.uint8, count=n * dtype.itemsize, offset=r.pos)[
        12 + frame_bytes - 1::dtype.itemsize]
    if not (np.all(records["length"] == frame_bytes) and not np.any(terminators)):
        return None
    r.pos += n * dtype.itemsize
    return records


# ---- /body_reference: trajectory_msgs/MultiDOFJointTrajectory -----------------------------
def encode_base_reference(reference: BaseReference, frame_id: str = "odom") -> bytes:
    """The body reference (layout in ros.layout): header.stamp = t0; point k holds the pose
    (translation, yaw-only rotation), the velocity (linear, angular.z = yaw rate) and
    time_from_start = t_k - t0."""
    times = np.asarray(reference.times, float)
    t0 = float(times[0])
    n = len(times)
    half = [0.5 * y for y in reference.yaw.tolist()]            # math.sin/cos, as rclpy's encoders use
    transforms = np.zeros((n, 7))
    transforms[:, 0:3] = reference.pos
    transforms[:, 5] = [math.sin(h) for h in half]
    transforms[:, 6] = [math.cos(h) for h in half]
    velocities = np.zeros((n, 6))
    velocities[:, 0:3] = reference.vel
    velocities[:, 5] = reference.yaw_rate
    dt = times - t0
    sec = np.floor(dt)
    nanosec = np.minimum(np.rint((dt - sec) * 1e9), 999_999_999)
    w = _Writer()
    w.time(t0)
    w.string(frame_id)
    w.pack(_U32, 1)
    w.string(BASE_JOINT)
    w.pack(_U32, n)
    first = 0
    while first < n and w.offset() % 8 != 4:     # element by element until the points are records
        w.pack(_U32, 1)
        w.pack(_7D, *transforms[first].tolist(), align=8)
        w.pack(_U32, 1)
        w.pack(_6D, *velocities[first].tolist(), align=8)
        w.pack(_U32, 0)
        w.pack(_I32_U32, int(sec[first]), int(nanosec[first]))
        first += 1
    if first < n:
        points = np.zeros(n - first, _POINT_DTYPE)
        points["n_transforms"] = points["n_velocities"] = 1
        points["transform"], points["velocity"] = transforms[first:], velocities[first:]
        points["sec"], points["nanosec"] = sec[first:], nanosec[first:]
        w.buf += points.tobytes()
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
    transforms, velocities = np.empty((n, 7)), np.empty((n, 6))
    offsets = np.empty((n, 2))   # time_from_start: sec, nanosec
    k, tried = 0, False
    while k < n:
        if not tried and r.pos % 8 == 0:     # once: points that do not fit are read one by one (linear time)
            tried = True
            if _uniform_points(r, n - k, transforms[k:], velocities[k:], offsets[k:]):
                break
        if r.count() != 1:
            raise ValueError(f"{what} point {k} needs one transform and one velocity")
        transforms[k] = r.unpack(_7D, align=8)
        if r.count() != 1:
            raise ValueError(f"{what} point {k} needs one transform and one velocity")
        velocities[k] = r.unpack(_6D, align=8)
        for _ in range(r.count(limit=1024)):      # accelerations (not used)
            r.unpack(_6D, align=8)
        offsets[k] = r.unpack(_I32_U32)
        k += 1
    qx, qy, qz, qw = transforms[:, 3], transforms[:, 4], transforms[:, 5], transforms[:, 6]
    with np.errstate(over="ignore", invalid="ignore"):     # a huge or NaN component is simply not unit
        unit_yaw = (np.abs(qx) <= 1e-6) & (np.abs(qy) <= 1e-6) & (np.abs(qz * qz + qw * qw - 1.0) <= 1e-3)
    if not np.all(unit_yaw):
        k = int(np.argmin(unit_yaw))
        raise ValueError(f"{what} point {k} rotation must be a unit yaw-only quaternion, got "
                         f"{transforms[k, 3:].tolist()}")
    angular = velocities[:, 3:5]
    finite = np.all(np.isfinite(angular) & (np.abs(angular) <= 1e100), axis=1)
    if not np.all(finite):
        k = int(np.argmin(finite))
        raise ValueError(f"{what} point {k} velocities[0].angular must be finite, got {velocities[k, 3:].tolist()}")
    a = np.empty((n, 9))
    a[:, 0] = t0 + offsets[:, 0] + offsets[:, 1] * 1e-9
    a[:, 1:4] = transforms[:, 0:3]
    a[:, 4] = [2.0 * math.atan2(z, w) for z, w in zip(qz.tolist(), qw.tolist())]
    a[:, 5:8] = velocities[:, 0:3]
    a[:, 8] = velocities[:, 5]
    reference = reference_from_rows(a)
    check_reference_ranges(reference)
    return reference


def _uniform_points(r: _Reader, n: int, transforms, velocities, offsets) -> bool:
    """Read the next ``n`` points as :data:`_POINT_DTYPE` records into the arrays if each has one
    transform, one velocity and no acceleration (``r`` at 4 mod 8); else False, ``r`` unmoved."""
    size = n * _POINT_DTYPE.itemsize
    if r.pos + size > len(r.raw):
        return False
    points = np.frombuffer(r.raw, _POINT_DTYPE, count=n, offset=r.pos)
    if not (np.all(points["n_transforms"] == 1) and np.all(points["n_velocities"] == 1)
            and not np.any(points["n_accelerations"])):
        return False
    transforms[:], velocities[:] = points["transform"], points["velocity"]
    offsets[:, 0], offsets[:, 1] = points["sec"], points["nanosec"]
    r.pos += size
    return True


class TfEncoder:
    """``tf2_msgs/msg/TFMessage`` CDR bytes for a fixed list of (parent, child) frame pairs:
    the frame names fix the message's layout, so it is laid out once and each message only
    writes the stamp and the 7 doubles of each transform into a copy of the template, far
    cheaper than building the message for rosbags' serializer (README "Watching a run");
    test_transforms checks both give the same bytes)."""

    def __init__(self, pairs):
        self.pairs = tuple((str(p), str(c)) for p, c in pairs)
        w = _Writer()
        w.pack(_U32, len(self.pairs))
        stamp_at, values_at = [], []
        for parent, child in self.pairs:
            stamp_at.append(len(w.buf) + (-(w.offset()) % 4))
            w.pack(_I32_U32, 0, 0)
            w.string(parent)
            w.string(child)
            w.align(8)
            values_at.append(len(w.buf))
            w.buf += b"\x00" * 56
        self._template = bytes(w.buf)
        self._stamp_bytes = (np.array(stamp_at)[:, None] + np.arange(8)).ravel()       # byte indices
        self._value_bytes = (np.array(values_at)[:, None] + np.arange(56)).ravel()

    def encode(self, stamp_ns: int, translations, rotations) -> bytes:
        """Every transform stamped ``stamp_ns``; ``translations`` (n, 3), ``rotations`` (n, 4) x, y, z, w."""
        n = len(self.pairs)
        t = np.asarray(translations, float).reshape(n, 3)
        q = np.asarray(rotations, float).reshape(n, 4)
        out = np.frombuffer(self._template, dtype=np.uint8).copy()
        sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
        out[self._stamp_bytes] = np.tile(np.frombuffer(_I32_U32.pack(sec, nanosec), dtype=np.uint8), n)
        out[self._value_bytes] = np.concatenate([t, q], axis=1).astype("<f8").view(np.uint8).ravel()
        return out.tobytes()


# ---- /mpc/solution (trajectory_msgs/JointTrajectory, layout in ros.layout.MPC_CHANNELS) ------
_NC = len(MPC_CHANNELS)
# a point with positions only, from an offset of 4 mod 8: n_positions, the doubles (aligned),
# the empty velocities, accelerations and effort, time_from_start
_MPC_POINT_DTYPE = np.dtype({"names": ["n_positions", "positions", "n_velocities", "n_accelerations", "n_effort",
                                       "sec", "nanosec"],
                             "formats": ["<u4", ("<f8", _NC), "<u4", "<u4", "<u4", "<i4", "<u4"],
                             "offsets": [0, 4, 4 + 8 * _NC, 8 + 8 * _NC, 12 + 8 * _NC, 16 + 8 * _NC, 20 + 8 * _NC],
                             "itemsize": 24 + 8 * _NC})


def _names_bytes(names) -> tuple[bytes, np.ndarray]:
    """A sequence<string>'s bytes from a 4-aligned offset (the same wherever that is), and the
    mask of its bytes that are not padding (a writer may leave any value in those: rclpy's do)."""
    w = _Writer()
    w.pack(_U32, len(names))
    meaningful = [True] * 4
    for name in names:
        before = len(w.buf)
        w.string(name)
        pad = len(w.buf) - before - 4 - len(name.encode("utf-8")) - 1
        meaningful += [False] * pad + [True] * (len(w.buf) - before - pad)
    return bytes(w.buf[len(ENCAPSULATION):]), np.array(meaningful)


_MPC_NAMES, _MPC_NAMES_MEANINGFUL = _names_bytes(MPC_CHANNELS)
_MPC_NAMES_EXPECTED = np.frombuffer(_MPC_NAMES, np.uint8)[_MPC_NAMES_MEANINGFUL]


def _offsets_sec_nanosec(times) -> tuple[list, list]:
    """time_from_start of each point as ros.codec.mpc_solution writes it: sec = floor(t),
    nanosec = round((t - sec) 1e9)."""
    sec = [int(math.floor(t)) for t in times]
    return sec, [int(round((t - s) * 1e9)) for t, s in zip(times, sec)]


def encode_mpc_solution(t0: float, table, times, frame_id: str = "odom") -> bytes:
    """The /mpc/solution of ``table`` (points x MPC_CHANNELS, checked by the caller) and the
    points' ``times`` from ``t0``: header.stamp t0, joint_names MPC_CHANNELS, point k's
    positions = table[k], time_from_start = times[k] (ros.codec.mpc_solution_bytes)."""
    table = np.ascontiguousarray(table, dtype="<f8")
    n = len(table)
    sec, nanosec = _offsets_sec_nanosec(times)
    w = _Writer()
    w.time(t0)
    w.string(frame_id)
    w.align(4)
    w.buf += _MPC_NAMES
    w.pack(_U32, n)
    first = 0
    while first < n and w.offset() % 8 != 4:     # element by element until the points are records
        w.doubles(table[first])
        for _ in range(3):                       # velocities, accelerations, effort: empty
            w.doubles(())
        w.pack(_I32_U32, sec[first], nanosec[first])
        first += 1
    if first < n:
        points = np.zeros(n - first, _MPC_POINT_DTYPE)
        points["n_positions"] = _NC
        points["positions"] = table[first:]
        points["sec"], points["nanosec"] = sec[first:], nanosec[first:]
        w.buf += points.tobytes()
    return bytes(w.buf)


def _finite_doubles(values: np.ndarray, label: str) -> None:
    i = first_out_of_range(values)
    if i is not None:
        raise ValueError(f"{label}[{i}] must be finite with |x| <= {MAX_ABS_COORDINATE:g}, "
                         f"got {float(values.ravel()[i])!r}")


def _doubles(r: _Reader, k: int, field: str) -> np.ndarray:
    """A sequence<double> of point ``k``: at most MAX_SEQUENCE, finite, |x| <= 1e100."""
    m = r.count(limit=1 << 31)
    label = f"points[{k}].{field}"
    if m > MAX_SEQUENCE:
        raise ValueError(f"{label} has {m} elements, more than {MAX_SEQUENCE}")
    values = r.doubles(m)
    _finite_doubles(values, label)
    return values


def decode_mpc_solution(raw) -> tuple[float, str, np.ndarray, np.ndarray]:
    """(t0, frame_id, table (points x MPC_CHANNELS), the points' times from t0) of /mpc/solution
    CDR bytes, with the checks rclpy's message got (ros.inputs.check_numbers: every double finite
    with |x| <= 1e100, no sequence over MAX_SEQUENCE; the joint names and the point count of
    ros.layout.mpc_output). ValueError naming the field and the value; the layout's ranges are
    ros.layout.mpc_output_from_table's."""
    what = "MPC solution"
    r = _Reader(raw, what)
    t0 = r.time()
    frame = r.string()
    r.align(4)
    if r.pos + len(_MPC_NAMES) <= len(r.raw) and np.array_equal(
            np.frombuffer(r.raw, np.uint8, count=len(_MPC_NAMES), offset=r.pos)[_MPC_NAMES_MEANINGFUL],
            _MPC_NAMES_EXPECTED):
        r.pos += len(_MPC_NAMES)
    else:
        count = r.count(limit=1 << 31)
        if count > MAX_SEQUENCE:
            raise ValueError(f"joint_names has {count} elements, more than {MAX_SEQUENCE}")
        names = [r.string() for _ in range(count)]
        raise ValueError(f"MPC solution joint_names must be the {_NC} channels of ros.layout.MPC_CHANNELS, got "
                         f"{len(names)} names starting {names[:3]}")
    n = r.count(limit=1 << 31)
    if n > MAX_SEQUENCE:
        raise ValueError(f"points has {n} elements, more than {MAX_SEQUENCE}")
    if not 2 <= n <= MAX_MPC_POINTS:
        raise ValueError(f"MPC solution must have 2 to {MAX_MPC_POINTS} points, got {n}")
    table, offsets = np.empty((n, _NC)), np.empty((n, 2))
    k, tried = 0, False
    while k < n:
        if not tried and (r.pos - 4) % 8 == 4:   # once: points that do not fit are read one by one
            tried = True
            if _uniform_mpc_points(r, n - k, table[k:], offsets[k:]):
                break
        positions = _doubles(r, k, "positions")
        if len(positions) != _NC:
            raise ValueError(f"MPC solution points must have {_NC} positions each, got {len(positions)} at "
                             f"point {k}")
        table[k] = positions
        for field in ("velocities", "accelerations", "effort"):
            _doubles(r, k, field)
        offsets[k] = r.unpack(_I32_U32)
        k += 1
    i = first_out_of_range(table)
    if i is not None:
        k, j = divmod(i, _NC)
        raise ValueError(f"points[{k}].positions[{j}] must be finite with |x| <= {MAX_ABS_COORDINATE:g}, "
                         f"got {float(table[k, j])!r}")
    return t0, frame, table, offsets[:, 0] + offsets[:, 1] * 1e-9


def _uniform_mpc_points(r: _Reader, n: int, table, offsets) -> bool:
    """Read the next ``n`` points as :data:`_MPC_POINT_DTYPE` records if each has MPC_CHANNELS
    positions and nothing else; else False, ``r`` unmoved."""
    size = n * _MPC_POINT_DTYPE.itemsize
    if r.pos + size > len(r.raw):
        return False
    points = np.frombuffer(r.raw, _MPC_POINT_DTYPE, count=n, offset=r.pos)
    if not (np.all(points["n_positions"] == _NC) and not np.any(points["n_velocities"])
            and not np.any(points["n_accelerations"]) and not np.any(points["n_effort"])):
        return False
    table[:] = points["positions"]
    offsets[:, 0], offsets[:, 1] = points["sec"], points["nanosec"]
    r.pos += size
    return True
