"""Footholds (Raibert heuristic) and swing-foot trajectories (no rclpy).

Foothold: the hip's ground projection at touchdown, plus v T_stance / 2 (the foot
is centred under the hip in the middle of stance), plus k (v - v_ref) to catch
velocity errors, plus the centripetal term of a turning base.

Swing: x and y follow a quintic (min-jerk) with zero velocity and acceleration at
both ends, over the middle of the swing only (XY_WINDOW): the foot first lifts,
and has stopped moving sideways before it can reach the ground, so it touches
down without sliding even when it lands early. z follows the degree-6 polynomial
with the same end conditions over the whole swing and an apex of ``height`` above
the higher end at mid swing. Position, velocity and acceleration are continuous.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

XY_WINDOW = (0.1, 0.8)   # fraction of the swing over which the foot moves in x and y

import numpy as np


def raibert_foothold(hip_xy_at_touchdown, v_world_xy, v_ref_world_xy, stance_time: float,
                     k_feedback: float, yaw_rate: float = 0.0, height: float = 0.27,
                     gravity: float = 9.81, ground_z: float = 0.0, foot_radius: float = 0.02,
                     max_offset: float = 0.15) -> np.ndarray:
    """Touchdown point (x, y, z of the foot centre) for one leg."""
    hip = np.asarray(hip_xy_at_touchdown, float)
    v = np.asarray(v_world_xy, float)
    v_ref = np.asarray(v_ref_world_xy, float)
    offset = v * stance_time / 2.0 + k_feedback * (v - v_ref)
    # centripetal: 0.5 sqrt(h/g) (v x omega_z)
    offset += 0.5 * math.sqrt(height / gravity) * np.array([v[1] * yaw_rate, -v[0] * yaw_rate])
    norm = np.linalg.norm(offset)
    if norm > max_offset:
        offset *= max_offset / norm
    xy = hip + offset
    return np.array([xy[0], xy[1], ground_z + foot_radius])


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
