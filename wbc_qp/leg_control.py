"""What the leg controllers share (no rclpy): their interface, the stance decision, the swing target.

A leg controller (the whole-body QP, the baseline J^T f mapping) turns the robot
state and the MPC output of a tick into a :class:`LegCommand`; when it cannot, it
raises :class:`LegControlError` with its status, and the caller decides what to do.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from legged_density_planner.common import contact
from legged_density_planner.common.interfaces import LegCommand, MpcOutput, RobotState


class LegControlError(RuntimeError):
    """A leg controller has no command for this tick; the message is its status."""


class LegController(Protocol):
    """command(state, mpc) -> LegCommand, or LegControlError.

    ``update_kinematics=False``: the controller's Go1Kinematics already hold ``state``
    (another controller sharing them has just updated them for this tick).
    """

    def command(self, state: RobotState, mpc: MpcOutput, update_kinematics: bool = True) -> LegCommand:
        ...


def stance_at(mpc: MpcOutput, t: float, contact_measured,
              early_fraction: float = contact.EARLY_TOUCHDOWN_FRACTION) -> np.ndarray:
    """Which legs are in stance at t: swing windows of the MPC output, corrected by contact.

    Per leg :func:`legged_density_planner.common.contact.planned_swing_stance`: a swing
    ends early when the foot touches down after ``early_fraction`` of it; a swing past
    its touchdown time without contact is late and stays a swing (reaching down).
    """
    stance = np.ones(4, dtype=bool)
    for i, traj in enumerate(mpc.swing):
        if traj is not None:
            stance[i] = contact.planned_swing_stance(t, traj.t0, traj.t1, bool(contact_measured[i]),
                                                     early_fraction)
    return stance


def swing_target(traj, t: float, late_speed: float):
    """(p, v, a) of a swing trajectory at t; past touchdown time it reaches down (late)."""
    if t <= traj.t1:
        return traj.evaluate(t)
    p, _, _ = traj.evaluate(traj.t1)
    p = p.copy()
    p[2] -= late_speed * (t - traj.t1)
    return p, np.array([0.0, 0.0, -late_speed]), np.zeros(3)
