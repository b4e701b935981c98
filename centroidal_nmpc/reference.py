"""The base reference the MPC tracks: a timed trajectory of position, yaw and velocities."""

from __future__ import annotations

import math
import numpy as np
from legged_density_planner.common.interfaces import BaseReference
from legged_density_planner.common.rotations import wrap_angle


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


class TwistIntegrator:
    """Teleoperation reference: integrates /cmd_vel into a reference pose that the robot chases.

    Re-anchoring the reference on the measured pose every update would leave a
    velocity bias uncorrected; integrating it makes the error show up as position
    error. The reference pose is kept within ``max_lead`` (m) and ``max_yaw_lead``
    (rad) of the robot so it cannot run away after a push or a stall.
    """

    def __init__(self, max_lead: float = 0.3, max_yaw_lead: float = 0.5):
        self.max_lead = max_lead
        self.max_yaw_lead = max_yaw_lead
        self.pose = None          # (x, y, yaw)
        self.t = None

    def reset(self) -> None:
        self.pose, self.t = None, None

    def reference(self, t: float, robot_xy, robot_yaw: float, v_body_xy, yaw_rate: float, height: float,
                  horizon: float, dt: float) -> BaseReference:
        if self.pose is None:
            self.pose, self.t = np.array([robot_xy[0], robot_xy[1], robot_yaw], float), t
        elapsed = max(t - self.t, 0.0)
        x, y, yaw = self.pose
        vx, vy = v_body_xy
        x += elapsed * (vx * math.cos(yaw) - vy * math.sin(yaw))
        y += elapsed * (vx * math.sin(yaw) + vy * math.cos(yaw))
        yaw += elapsed * yaw_rate
        # unwrap the robot's yaw next to the reference, then bound the leads
        robot_yaw = yaw + wrap_angle(robot_yaw - yaw)
        lead = np.array([x - robot_xy[0], y - robot_xy[1]])
        dist = float(np.linalg.norm(lead))
        if dist > self.max_lead:
            x, y = np.asarray(robot_xy, float) + lead * (self.max_lead / dist)
        yaw = robot_yaw + float(np.clip(yaw - robot_yaw, -self.max_yaw_lead, self.max_yaw_lead))
        self.pose, self.t = np.array([x, y, yaw]), t
        return from_twist(t, (x, y), yaw, v_body_xy, yaw_rate, height, horizon, dt)
