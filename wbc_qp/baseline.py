"""The baseline leg controller (no rclpy): the simple mapping other Python stacks use.

Stance legs: tau = h_leg(q, v) - J_leg^T f, the MPC's contact force mapped through
the foot Jacobian, plus gravity and Coriolis compensation (Pinocchio's nonlinear
effects). Swing legs: a Cartesian PD on the swing target, tau = J_leg^T F + h_leg.
The joint command for the bridge carries tau_ff, and q*, qd* for its PD law:
qd* is the joint velocity that moves each foot as planned (zero for stance feet).
A :class:`wbc_qp.leg_control.LegController`, like the whole-body QP.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from legged_density_planner.common.contact import EARLY_TOUCHDOWN_FRACTION
from legged_density_planner.common.interfaces import LegCommand, MpcOutput, RobotState
from legged_density_planner.common.kinematics import Go1Kinematics
from wbc_qp.leg_control import LegControlError, stance_at, swing_target


@dataclass(frozen=True)
class BaselineSettings:
    swing_kp: float = 500.0       # N / m, Cartesian
    swing_kd: float = 10.0        # N s / m
    late_speed: float = 0.3       # m/s: a late swing keeps reaching down at this speed
    joint_kp: float = 0.0         # the bridge's PD gains sent with the command
    joint_kd: float = 1.0
    early_touchdown_fraction: float = EARLY_TOUCHDOWN_FRACTION   # of a swing, see common.contact

    def __post_init__(self):
        if not (0.0 <= self.early_touchdown_fraction <= 1.0):
            raise ValueError(f"early_touchdown_fraction must be in [0, 1], got {self.early_touchdown_fraction!r}")


class BaselineController:
    """Constant: settings. No state between ticks (the kinematics are updated per state)."""

    def __init__(self, settings: BaselineSettings | None = None, kin: Go1Kinematics | None = None):
        self.settings = settings or BaselineSettings()
        self.kin = kin or Go1Kinematics()

    def command(self, state: RobotState, mpc: MpcOutput, update_kinematics: bool = True) -> LegCommand:
        """The tick's command; LegControlError if it is not finite (nothing non-finite goes on)."""
        s = self.settings
        if update_kinematics:
            self.kin.update(state)
        kin = self.kin
        t = state.t
        J = kin.foot_jacobians()                        # (4, 3, 18)
        h = kin.nle()
        feet = kin.foot_positions()
        feet_vel = J @ kin.v
        forces = mpc.forces_at(t)
        stance = stance_at(mpc, t, state.foot_contact, s.early_touchdown_fraction)
        tau = np.zeros(12)
        qd = np.zeros(12)
        for i in range(4):
            dofs = kin.leg_dofs[i]
            cols = slice(dofs[0], dofs[-1] + 1)
            J_leg = J[i][:, cols]
            J_rest = J[i].copy()
            J_rest[:, cols] = 0.0
            v_other = J_rest @ kin.v                     # foot velocity due to the base motion
            if stance[i] or mpc.swing[i] is None:
                f = forces[i] if stance[i] else np.zeros(3)
                tau[3 * i:3 * i + 3] = h[cols] - J_leg.T @ f
                v_des = np.zeros(3)
            else:
                p_des, v_des, _ = swing_target(mpc.swing[i], t, s.late_speed)
                F = s.swing_kp * (p_des - feet[i]) + s.swing_kd * (v_des - feet_vel[i])
                tau[3 * i:3 * i + 3] = h[cols] + J_leg.T @ F
            qd[3 * i:3 * i + 3] = np.linalg.lstsq(J_leg, v_des - v_other, rcond=1e-6)[0]
        if not (np.all(np.isfinite(tau)) and np.all(np.isfinite(qd))):
            raise LegControlError(f"baseline command not finite: tau {tau.tolist()}, qd* {qd.tolist()}")
        return LegCommand(q=state.q.copy(), qd=qd, tau=tau,  # the bridge clips and counts
                          stance=stance, kp=np.full(12, s.joint_kp), kd=np.full(12, s.joint_kd))
