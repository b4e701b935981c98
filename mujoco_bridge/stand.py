"""The stand controller as a loop controller (no rclpy): the SRDF stance held by the driver's
PD law, tau_ff = the static torques that carry the robot on four feet (Pinocchio)."""

from __future__ import annotations

import numpy as np

from legged_density_planner.common import robot
from legged_density_planner.common.interfaces import LegCommand, MpcOutput, RobotState


class StandController:
    """q* = SRDF stance, qd* = 0, tau_ff = static stand torques (zero without ``feedforward``),
    gains kp / kd on every joint."""

    def __init__(self, kp: float = 40.0, kd: float = 1.0, feedforward: bool = True):
        _, q = robot.nominal_stand()
        n = robot.NUM_JOINTS
        tau = robot.static_stand_torques() if feedforward else np.zeros(n)
        self.command = LegCommand(q=q, qd=np.zeros(n), tau=tau, stance=np.ones(4, bool),
                                  kp=np.full(n, float(kp)), kd=np.full(n, float(kd)))

    def update(self, state: RobotState, mpc: MpcOutput | None) -> LegCommand:
        return self.command
