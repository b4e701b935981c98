"""The baseline leg controller (no rclpy): the simple mapping other Python stacks use.

Stance legs: tau = h_leg(q, v) - J_leg^T f, the MPC's contact force mapped through
the foot Jacobian, plus gravity and Coriolis compensation (Pinocchio's nonlinear
effects). Swing legs: a Cartesian PD on the swing target, tau = J_leg^T F + h_leg.
The joint command for the bridge carries tau_ff, and q*, qd* for its PD law:
qd* is the joint velocity that moves each foot as planned (zero for stance feet).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from legged_density_planner.common.interfaces import MpcOutput
from legged_density_planner.common.kinematics import Go1Kinematics
from legged_density_planner.common.interfaces import RobotState
from legged_density_planner.common.interfaces import LegCommand


@dataclass(frozen=True)
class BaselineSettings:
    swing_kp: float = 500.0       # N / m, Cartesian
    swing_kd: float = 10.0        # N s / m
    late_speed: float = 0.3       # m/s: a late swing keeps reaching down at this speed
    joint_kp: float = 0.0         # the bridge's PD gains sent with the command
    joint_kd: float = 1.0


def stance_at(mpc: MpcOutput, t: float, contact_measured) -> np.ndarray:
    """Which legs are in stance at t: swing windows of the MPC output, corrected by contact.

    A swing ends early when the foot touches down after 60 % of it; a swing past its
    touchdown time without contact is late and stays a swing (reaching down).
    """
    stance = np.ones(4, dtype=bool)
    for i, traj in enumerate(mpc.swing):
        if traj is None:
            continue
        if traj.t0 <= t < traj.t1:
            progress = (t - traj.t0) / max(traj.t1 - traj.t0, 1e-9)
            stance[i] = bool(contact_measured[i]) and progress >= 0.6
        elif t >= traj.t1 and not contact_measured[i] and t < traj.t1 + 0.2:
            stance[i] = False                    # late touchdown
    return stance


def swing_target(traj, t: float, late_speed: float):
    """(p, v, a) of a swing trajectory at t; past touchdown time it reaches down (late)."""
    if t <= traj.t1:
        return traj.evaluate(t)
    p, _, _ = traj.evaluate(traj.t1)
    p = p.copy()
    p[2] -= late_speed * (t - traj.t1)
    return p, np.array([0.0, 0.0, -late_speed]), np.zeros(3)


class BaselineController:
    def __init__(self, settings: BaselineSettings | None = None, kin: Go1Kinematics | None = None):
        self.settings = settings or BaselineSettings()
        self.kin = kin or Go1Kinematics()

    def command(self, state: RobotState, mpc: MpcOutput, update_kinematics: bool = True) -> LegCommand:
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
        stance = stance_at(mpc, t, state.foot_contact)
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
        return LegCommand(q=state.q.copy(), qd=qd, tau=tau,  # the bridge clips and counts
                          stance=stance, kp=np.full(12, s.joint_kp), kd=np.full(12, s.joint_kd))
