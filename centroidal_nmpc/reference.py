"""The base reference the MPC tracks: a timed trajectory of position, yaw and velocities."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


def wrap_angle(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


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


def from_twist(t0: float, pos_xy, yaw0: float, v_body_xy, yaw_rate: float, height: float,
               horizon: float, dt: float) -> BaseReference:
    """Integrate a constant body-frame twist from a pose over ``horizon`` (teleoperation)."""
    n = int(math.ceil(horizon / dt)) + 1
    times = t0 + dt * np.arange(n)
    yaw = yaw0 + yaw_rate * (times - t0)
    vx, vy = v_body_xy
    vel = np.column_stack([vx * np.cos(yaw) - vy * np.sin(yaw), vx * np.sin(yaw) + vy * np.cos(yaw),
                           np.zeros(n)])
    pos = np.zeros((n, 3))
    pos[0, :2] = pos_xy
    for k in range(1, n):      # exact for constant speed along the arc is not needed at this dt
        pos[k, :2] = pos[k - 1, :2] + 0.5 * dt * (vel[k - 1, :2] + vel[k, :2])
    pos[:, 2] = height
    return BaseReference(times, pos, yaw, vel, np.full(n, float(yaw_rate)))
