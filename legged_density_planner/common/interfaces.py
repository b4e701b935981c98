"""The plain dataclasses that pass between the stages (no rclpy, no Pinocchio).

Stages never import each other: they meet here. The planner takes
:class:`CircularObstacle` s, the body planner produces a :class:`BaseReference`,
the NMPC takes a :class:`RobotState` and a reference and produces an
:class:`MpcOutput` (forces, contacts, :class:`SwingTrajectory` s, prediction), the
whole-body controller turns that into a :class:`LegCommand`, and the driver takes a
:class:`JointCommand`. The driver's sensors (:class:`SensorReadings`: IMU, encoders, foot
forces) go to the state estimator, which makes the :class:`RobotState` the controllers use.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field as dataclass_field
from typing import Protocol, Sequence

import numpy as np

from legged_density_planner.common import robot
from legged_density_planner.common.rotations import quat_to_matrix
from legged_density_planner.common.validation import finite_number, point2


# --------------------------------------------------------------------------- the world


@dataclass(frozen=True)
class CircularObstacle:
    """A disc unsafe set ||x - center|| <= radius with sensing disc ||x - center|| <= sensing_radius.

    ``radius`` is the radius the density uses (already inflated by the robot size if
    :meth:`inflated` made it); ``physical_radius`` is the radius of the object itself
    and defaults to ``radius``. Both are kept so tools can draw and report either.
    """

    center: tuple[float, float]
    radius: float
    sensing_radius: float
    physical_radius: float | None = dataclass_field(default=None)

    def __post_init__(self) -> None:
        center = point2("center", self.center)
        radius = finite_number("radius", self.radius)
        sensing = finite_number("sensing_radius", self.sensing_radius)
        if radius <= 0.0:
            raise ValueError(f"radius must be > 0, got {self.radius!r}")
        if sensing <= radius:
            raise ValueError(f"sensing_radius must be larger than radius ({radius!r}), "
                             f"got sensing_radius = {self.sensing_radius!r}")
        if not sensing * sensing - radius * radius > 0.0:
            raise ValueError(f"sensing_radius**2 - radius**2 must be a positive double, got "
                             f"sensing_radius = {sensing!r}, radius = {radius!r}")
        if self.physical_radius is None:
            physical = radius
        else:
            physical = finite_number("physical_radius", self.physical_radius)
            if not 0.0 < physical <= radius:
                raise ValueError(f"physical_radius must be in (0, radius = {radius!r}], "
                                 f"got {self.physical_radius!r}")
        object.__setattr__(self, "center", center)
        object.__setattr__(self, "radius", radius)
        object.__setattr__(self, "sensing_radius", sensing)
        object.__setattr__(self, "physical_radius", physical)

    @property
    def inflation(self) -> float:
        """How much ``radius`` exceeds ``physical_radius`` (the robot radius once inflated)."""
        return self.radius - self.physical_radius

    def inflated(self, robot_radius: float) -> "CircularObstacle":
        """A copy with radius and sensing_radius grown by ``robot_radius`` (physical radius kept)."""
        rr = finite_number("robot_radius", robot_radius)
        if rr < 0.0:
            raise ValueError(f"robot_radius must be >= 0, got {robot_radius!r}")
        return CircularObstacle(center=self.center, radius=self.radius + rr,
                                sensing_radius=self.sensing_radius + rr,
                                physical_radius=self.physical_radius)

    def as_row(self) -> tuple[float, float, float, float]:
        """(cx, cy, r, s), the layout of the /obstacles topic."""
        return (self.center[0], self.center[1], self.radius, self.sensing_radius)


def obstacles_from_flat(values: Sequence[float], name: str = "obstacles") -> list[CircularObstacle]:
    """Parse a flat list cx, cy, r, s, cx, cy, r, s, ... into obstacles (ValueError names the entry)."""
    values = list(values)
    if len(values) % 4 != 0:
        raise ValueError(f"{name} must hold a multiple of 4 numbers (cx, cy, r, s per obstacle), "
                         f"got {len(values)} numbers")
    out = []
    for i in range(0, len(values), 4):
        cx, cy, r, s = values[i:i + 4]
        try:
            out.append(CircularObstacle(center=(cx, cy), radius=r, sensing_radius=s))
        except ValueError as exc:
            raise ValueError(f"{name}[{i // 4}]: {exc}") from exc
    return out


# --------------------------------------------------------------------------- the robot


_STATE_FIELDS = (("base_pos", 3), ("base_quat", 4), ("base_lin_vel", 3), ("base_ang_vel", 3), ("q", 12), ("dq", 12),
                 ("foot_contact", 4))


@dataclass(frozen=True)
class RobotState:
    """What the state estimator (here: the simulator's ground truth) reports."""

    t: float
    base_pos: np.ndarray        # (3,) world
    base_quat: np.ndarray       # (4,) x, y, z, w
    base_lin_vel: np.ndarray    # (3,) world frame
    base_ang_vel: np.ndarray    # (3,) base frame
    q: np.ndarray               # (12,) canonical joint order
    dq: np.ndarray              # (12,)
    foot_contact: np.ndarray    # (4,) bool, FL FR RL RR

    def __post_init__(self):
        values = [getattr(self, name) for name, _ in _STATE_FIELDS]
        for (name, size), value in zip(_STATE_FIELDS, values):
            if np.shape(value) != (size,):
                raise ValueError(f"robot state {name} must have {size} values, got shape {np.shape(value)}")
        try:        # one finiteness test of all the numbers; the field is found only on failure
            finite = bool(np.isfinite(np.concatenate(values, dtype=float)).all())
        except (TypeError, ValueError):
            finite = False
        if not finite:
            for (name, _), value in zip(_STATE_FIELDS, values):
                value = np.asarray(value)
                if not np.all(np.isfinite(value.astype(float))):
                    raise ValueError(f"robot state {name} is not finite: {value.tolist()}")

    @functools.cached_property
    def rotation(self) -> np.ndarray:
        """The base's rotation matrix (base -> world), computed once per state (shared by every
        reader of the state: not to be modified, like the state's arrays)."""
        return quat_to_matrix(self.base_quat)

    @property
    def yaw(self) -> float:
        R = self.rotation
        return float(np.arctan2(R[1, 0], R[0, 0]))

    def pin_q(self) -> np.ndarray:
        return robot.pin_q(self.base_pos, self.base_quat, self.q)

    def pin_v(self) -> np.ndarray:
        """Pinocchio free-flyer velocity: base linear and angular velocity in the base frame."""
        return np.concatenate([self.rotation.T @ self.base_lin_vel, self.base_ang_vel, self.dq])


@dataclass(frozen=True)
class ImuReading:
    """One IMU sample: orientation (x, y, z, w; IMU = base frame -> world), angular velocity
    (rad/s) and specific force a - g (m/s^2), both in the IMU frame. May hold non-finite
    values (a broken sensor): the estimator checks them."""

    t: float
    quat: np.ndarray
    gyro: np.ndarray
    accel: np.ndarray


@dataclass(frozen=True)
class SensorReadings:
    """What a Go1's low-level state gives at one control tick: the IMU, the joint encoders
    (canonical order) and the floor-on-foot forces (4, 3), world frame, FL FR RL RR."""

    t: float
    imu: ImuReading
    q: np.ndarray
    dq: np.ndarray
    foot_force: np.ndarray


@dataclass(frozen=True)
class Estimate:
    """One tick's state estimate: the state for the controllers, its covariances (world
    frame), the stance it used, and the fault of this tick ("" when the readings were good;
    the state is then the last good one)."""

    state: RobotState
    position_cov: np.ndarray     # (3, 3)
    velocity_cov: np.ndarray     # (3, 3)
    stance: np.ndarray           # (4,) bool
    fault: str = ""


# --------------------------------------------------------------------------- references


@dataclass(frozen=True)
class BaseReference:
    """Samples of the base reference (world frame). Beyond the last sample it holds still."""

    times: np.ndarray       # (K,) increasing, s
    pos: np.ndarray         # (K, 3) base position
    yaw: np.ndarray         # (K,) unwrapped
    vel: np.ndarray         # (K, 3) base linear velocity, world
    yaw_rate: np.ndarray    # (K,)

    def __post_init__(self):
        k = len(self.times)
        for name, shape in (("pos", (k, 3)), ("yaw", (k,)), ("vel", (k, 3)), ("yaw_rate", (k,))):
            value = getattr(self, name)
            if np.shape(value) != shape:
                raise ValueError(f"reference {name} must have shape {shape}, got {np.shape(value)}")
            if not np.all(np.isfinite(value)):
                raise ValueError(f"reference {name} is not finite")
        if k == 0 or not np.all(np.isfinite(self.times)):
            raise ValueError("reference times must be finite and non-empty")
        if k > 1 and np.any(np.diff(self.times) <= 0):
            raise ValueError("reference times must be strictly increasing")

    def sample(self, t: float):
        """(pos (3,), yaw, vel (3,), yaw_rate) at time t, linearly interpolated."""
        ts = self.times
        if t >= ts[-1]:
            return self.pos[-1].copy(), float(self.yaw[-1]), np.zeros(3), 0.0
        if t <= ts[0]:
            return self.pos[0].copy(), float(self.yaw[0]), self.vel[0].copy(), float(self.yaw_rate[0])
        i = int(np.searchsorted(ts, t)) - 1
        a = (t - ts[i]) / (ts[i + 1] - ts[i])
        lerp = lambda v: (1 - a) * v[i] + a * v[i + 1]  # noqa: E731
        return lerp(self.pos), float(lerp(self.yaw)), lerp(self.vel), float(lerp(self.yaw_rate))

    def sample_many(self, t) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`sample` at each of the times ``t`` (n,) at once: pos (n, 3), yaw (n,), vel
        (n, 3), yaw_rate (n,)."""
        t, ts = np.asarray(t, float), self.times
        columns = np.column_stack([self.pos, self.yaw, self.vel, self.yaw_rate])          # (K, 8)
        out = np.column_stack([np.interp(t, ts, columns[:, c]) for c in range(8)])        # held at the ends
        out[t >= ts[-1], 4:8] = 0.0                     # beyond the last sample it holds still
        return out[:, 0:3], out[:, 3], out[:, 4:7], out[:, 7]


XY_WINDOW = (0.1, 0.8)   # fraction of the swing over which the foot moves in x and y


def _quintic(s):
    """Min-jerk blend 0 -> 1 and its first two derivatives wrt s, s in [0, 1]."""
    return (10 * s**3 - 15 * s**4 + 6 * s**5, 30 * s**2 - 60 * s**3 + 30 * s**4,
            60 * s - 180 * s**2 + 120 * s**3)


def _z_coefficients(z0: float, z1: float, apex: float) -> np.ndarray:
    """Degree-6 polynomial in s: z(0)=z0, z(1)=z1, z'(0)=z'(1)=z''(0)=z''(1)=0, z(1/2)=apex."""
    # z(s) = z0 + (z1 - z0) q(s) + c * s^3 (1 - s)^3 with q the quintic; the bump term has zero
    # value, slope and curvature at both ends, so only z(1/2) fixes c.
    mid = z0 + (z1 - z0) * 0.5
    return np.array([z0, z1, (apex - mid) / (0.5**3 * 0.5**3)])


@dataclass(frozen=True)
class SwingTrajectory:
    start: np.ndarray       # liftoff position (3,)
    end: np.ndarray         # touchdown position (3,)
    t0: float               # liftoff time
    t1: float               # touchdown time
    height: float           # apex above the higher end

    def evaluate(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(position, velocity, acceleration) at time t (clamped to [t0, t1])."""
        duration = max(self.t1 - self.t0, 1e-6)
        s = min(max((t - self.t0) / duration, 0.0), 1.0)
        a, b = XY_WINDOW
        s_xy = min(max((s - a) / (b - a), 0.0), 1.0)
        q_xy, dq_xy, ddq_xy = _quintic(s_xy)
        xy_duration = duration * (b - a)
        start, end = np.asarray(self.start, float), np.asarray(self.end, float)
        pos = start + (end - start) * q_xy
        vel = (end - start) * dq_xy / xy_duration
        acc = (end - start) * ddq_xy / xy_duration**2
        q, dq, ddq = _quintic(s)
        z0, z1, c = _z_coefficients(start[2], end[2], max(start[2], end[2]) + self.height)
        bump = s**3 * (1 - s) ** 3
        dbump = 3 * s**2 * (1 - s) ** 3 - 3 * s**3 * (1 - s) ** 2
        ddbump = 6 * s * (1 - s) ** 3 - 18 * s**2 * (1 - s) ** 2 + 6 * s**3 * (1 - s)
        pos[2] = z0 + (z1 - z0) * q + c * bump
        vel[2] = ((z1 - z0) * dq + c * dbump) / duration
        acc[2] = ((z1 - z0) * ddq + c * ddbump) / duration**2
        return pos, vel, acc


# --------------------------------------------------------------------------- commands


@dataclass(frozen=True)
class MpcOutput:
    t0: float
    dt: float
    forces: np.ndarray                  # (N, 12) world, per node
    contacts: np.ndarray                # (N, 4) bool
    states: np.ndarray                  # (N + 1, 12) predicted centroidal states
    swing: tuple                        # per leg: SwingTrajectory or None
    stance_now: np.ndarray              # (4,) FSM stance at t0
    gait: str
    ok: bool
    status: str
    timings_ms: dict
    request_stand: bool = False

    def node(self, t: float) -> int:
        return int(min(max(math.floor((t - self.t0) / self.dt + 1e-9), 0), len(self.forces) - 1))

    def contacts_at(self, t: float) -> np.ndarray:
        """(4,) bool: the legs the schedule has in stance at time t (piecewise constant per node)."""
        return np.asarray(self.contacts[self.node(t)], bool)

    def forces_at(self, t: float) -> np.ndarray:
        """(4, 3) contact forces to apply at time t (piecewise constant per node)."""
        return self.forces[self.node(t)].reshape(4, 3)


@dataclass(frozen=True)
class LegCommand:
    q: np.ndarray        # (12,) q*
    qd: np.ndarray       # (12,) qd*
    tau: np.ndarray      # (12,) tau_ff
    stance: np.ndarray   # (4,) which legs were treated as stance
    kp: np.ndarray       # (12,)
    kd: np.ndarray       # (12,)


@dataclass(frozen=True)
class JointCommand:
    """q*, qd*, tau_ff in canonical order, and the sim time it was issued for."""

    q: np.ndarray
    qd: np.ndarray
    tau: np.ndarray
    stamp: float = 0.0


# --------------------------------------------------------------------------- the control loop
class TickController(Protocol):
    """A controller the control loop calls every tick (ros2_control's ``update``)."""

    def update(self, state: RobotState, mpc: MpcOutput | None) -> LegCommand | None:
        """The command for this tick, or None while it has none yet (the loop then waits)."""


class TickEstimator(Protocol):
    """A state estimator the control loop calls every tick, before the controller."""

    def update(self, readings: SensorReadings, planned_stance) -> Estimate | None:
        """The estimate from this tick's sensors and the MPC's planned stance (4,) or None
        (unknown); None before the first good readings."""


class MpcFeed(Protocol):
    """How the control loop hands the state to the MPC at the MPC's update times and takes
    its newest output back: in the loop's own thread, a worker thread, or another process."""

    def due(self, t: float) -> bool:
        """Whether an MPC update is due for the state at ``t``."""

    def submit(self, state: RobotState) -> None:
        """The state of an update that is due (solved now, later, or elsewhere)."""

    def ready(self, t: float) -> bool:
        """Whether the output of the update due at or before ``t`` has come back (lockstep)."""

    def latest(self) -> MpcOutput | None:
        """The newest MPC output (None before the first)."""
