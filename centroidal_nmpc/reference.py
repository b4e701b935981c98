"""The base reference the MPC tracks: a timed trajectory of position, yaw and velocities."""

from __future__ import annotations

import math
import numpy as np
from legged_density_planner.common.interfaces import BaseReference
from legged_density_planner.common.rotations import wrap_angle


def from_twist(t0: float, pos_xy, yaw0: float, v_body_xy, yaw_rate: float, height: float,
               horizon: float, dt: float, start=None, max_accel: float = math.inf,
               max_yaw_accel: float = math.inf) -> BaseReference:
    """Integrate a body-frame twist from a pose over ``horizon`` (teleoperation).

    Without ``start`` the twist is constant. With ``start`` (the body-frame twist (vx, vy, wz)
    at ``t0``) the twist goes from it to the target (``v_body_xy``, ``yaw_rate``) at most
    ``max_accel`` (m/s^2, on the planar velocity vector) and ``max_yaw_accel`` (rad/s^2)
    fast, sample by sample; yaw and position are the trapezoidal integrals."""
    n = int(math.ceil(horizon / dt)) + 1
    times = t0 + dt * np.arange(n)
    target = np.array([v_body_xy[0], v_body_xy[1], yaw_rate], float)
    twist = np.tile(target, (n, 1))
    if start is None:
        yaw = yaw0 + yaw_rate * (times - t0)
    else:
        twist[0] = start
        for k in range(1, n):
            twist[k] = slew(twist[k - 1], target, max_accel * dt, max_yaw_accel * dt)
        yaw = np.empty(n)
        yaw[0] = yaw0
        yaw[1:] = yaw0 + np.cumsum(0.5 * dt * (twist[1:, 2] + twist[:-1, 2]))
    vx, vy = twist[:, 0], twist[:, 1]
    vel = np.column_stack([vx * np.cos(yaw) - vy * np.sin(yaw), vx * np.sin(yaw) + vy * np.cos(yaw),
                           np.zeros(n)])
    pos = np.zeros((n, 3))
    pos[0, :2] = pos_xy
    for k in range(1, n):      # exact for constant speed along the arc is not needed at this dt
        pos[k, :2] = pos[k - 1, :2] + 0.5 * dt * (vel[k - 1, :2] + vel[k, :2])
    pos[:, 2] = height
    return BaseReference(times, pos, yaw, vel, twist[:, 2].copy())


def slew(current, target, max_step: float, max_yaw_step: float) -> np.ndarray:
    """``current`` (vx, vy, wz) moved toward ``target``: the planar velocity by at most
    ``max_step`` (along the difference vector, so the direction of a change is kept), the yaw
    rate by at most ``max_yaw_step``."""
    current, target = np.asarray(current, float), np.asarray(target, float)
    out = target.copy()
    dv = target[:2] - current[:2]
    norm = math.hypot(dv[0], dv[1])
    if norm > max_step:
        out[:2] = current[:2] + dv * (max_step / norm)
    out[2] = current[2] + min(max(target[2] - current[2], -max_yaw_step), max_yaw_step)
    return out


def _ramp_mean(start, end, elapsed: float, max_accel: float, max_yaw_accel: float) -> np.ndarray:
    """The mean twist over ``elapsed`` s of a slew from ``start`` to ``end``: each part ramps at
    its acceleration (the planar velocity along its difference vector) and then holds ``end``, so
    a ramp shorter than the interval (a step, at infinite acceleration) is not averaged as if it
    had taken all of it."""
    start, end = np.asarray(start, float), np.asarray(end, float)
    if elapsed <= 0.0:
        return end.copy()
    ramp_xy = min(math.hypot(*(end[:2] - start[:2])) / max_accel, elapsed)
    ramp_wz = min(abs(end[2] - start[2]) / max_yaw_accel, elapsed)
    ramps = np.array([ramp_xy, ramp_xy, ramp_wz])
    return end - 0.5 * (end - start) * ramps / elapsed


class TwistIntegrator:
    """Teleoperation reference: integrates /cmd_vel into a reference pose that the robot chases.

    Re-anchoring the reference on the measured pose every update would leave a
    velocity bias uncorrected; integrating it makes the error show up as position
    error. The reference pose is kept within ``max_lead`` (m) and ``max_yaw_lead``
    (rad) of the robot so it cannot run away after a push or a stall.

    The commanded twist is followed at most ``max_accel`` (m/s^2) and ``max_yaw_accel``
    (rad/s^2) fast, as a velocity smoother does: the integrator keeps the twist it has reached
    (``twist``, body frame; at the first reference after a reset, ``start_twist``: the runner
    gives the twist of the body reference it takes over from, so a hand-over at speed is no step
    to 0), and each reference runs from it to the command within those limits. A step of
    /cmd_vel from 0 to 1 m/s made the trunk pitch and the robot fall within 0.7 s; the default
    0.5 m/s^2 is the body planner's ``max_accel``.

    A command is followed from the first reference that receives it: over the time since the
    previous reference the twist moves toward the command in force then (``target``), and the new
    one applies from ``t`` on. Taking the new command over that interval back-dated each change
    by up to an update period, which put the reference pose v x period ahead (1.8 cm at 1 m/s
    and 33 Hz, measured against a reference integrated every control tick).
    """

    def __init__(self, max_lead: float = 0.3, max_yaw_lead: float = 0.5, max_accel: float = 0.5,
                 max_yaw_accel: float = 1.5):
        self.max_lead = max_lead
        self.max_yaw_lead = max_yaw_lead
        self.max_accel = max_accel
        self.max_yaw_accel = max_yaw_accel
        self.pose = None          # (x, y, yaw)
        self.twist = np.zeros(3)  # (vx, vy, wz) reached, body frame
        self.target = np.zeros(3)  # the command in force since ``t``, body frame
        self.t = None

    def reset(self) -> None:
        self.pose, self.t = None, None

    def reference(self, t: float, robot_xy, robot_yaw: float, v_body_xy, yaw_rate: float, height: float,
                  horizon: float, dt: float, start_twist=(0.0, 0.0, 0.0)) -> BaseReference:
        """The reference from ``t``; ``start_twist`` (body frame vx, vy, wz) starts the twist
        after a reset."""
        target = np.array([v_body_xy[0], v_body_xy[1], yaw_rate], float)
        if self.pose is None:
            self.pose, self.t = np.array([robot_xy[0], robot_xy[1], robot_yaw], float), t
            self.twist, self.target = np.array(start_twist, float), target
        elapsed = max(t - self.t, 0.0)
        twist = slew(self.twist, self.target, self.max_accel * elapsed, self.max_yaw_accel * elapsed)
        mean = _ramp_mean(self.twist, twist, elapsed, self.max_accel, self.max_yaw_accel)
        x, y, yaw = self.pose
        x += elapsed * (mean[0] * math.cos(yaw) - mean[1] * math.sin(yaw))
        y += elapsed * (mean[0] * math.sin(yaw) + mean[1] * math.cos(yaw))
        yaw += elapsed * mean[2]
        # unwrap the robot's yaw next to the reference, then bound the leads
        robot_yaw = yaw + wrap_angle(robot_yaw - yaw)
        lead = np.array([x - robot_xy[0], y - robot_xy[1]])
        dist = float(np.linalg.norm(lead))
        if dist > self.max_lead:
            x, y = np.asarray(robot_xy, float) + lead * (self.max_lead / dist)
        yaw = robot_yaw + float(np.clip(yaw - robot_yaw, -self.max_yaw_lead, self.max_yaw_lead))
        self.pose, self.twist, self.target, self.t = np.array([x, y, yaw]), twist, target, t
        return from_twist(t, (x, y), yaw, target[:2], target[2], height, horizon, dt, start=twist,
                          max_accel=self.max_accel, max_yaw_accel=self.max_yaw_accel)
