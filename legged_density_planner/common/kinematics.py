"""The robot's measured state and its Pinocchio kinematics/dynamics, shared by MPC and WBC.

One :class:`Go1Kinematics` (model + data) is updated once per tick from a
:class:`RobotState`; the controllers then read foot positions, velocities,
Jacobians, the CoM, centroidal momentum, mass matrix and nonlinear effects from it.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from legged_density_planner.common import robot
from legged_density_planner.common.interfaces import RobotState


class Go1Kinematics:
    """Pinocchio model + data of the Go1; call :meth:`update` once per state."""

    def __init__(self):
        self.model = robot.pinocchio_model()
        self.data = self.model.createData()
        self.foot_ids = [self.model.getFrameId(f) for f in robot.FOOT_FRAMES]
        self.leg_dofs = [np.arange(6 + 3 * i, 9 + 3 * i) for i in range(len(robot.LEGS))]
        self.state: RobotState | None = None
        self._lower = np.tril_indices(self.model.nv, -1)

    def update(self, state: RobotState) -> None:
        q, v = state.pin_q(), state.pin_v()
        pin.computeAllTerms(self.model, self.data, q, v)   # M, nle, Jacobians, com, momentum, ...
        pin.forwardKinematics(self.model, self.data, q, v, np.zeros(self.model.nv))  # a = 0: drift
        pin.updateFramePlacements(self.model, self.data)
        self.q, self.v = q, v
        self.state = state

    def foot_positions(self) -> np.ndarray:
        return np.array([self.data.oMf[i].translation for i in self.foot_ids])

    def foot_jacobians(self) -> np.ndarray:
        """(4, 3, 18) linear foot Jacobians in the world-aligned frame."""
        return np.array([pin.getFrameJacobian(self.model, self.data, i, pin.LOCAL_WORLD_ALIGNED)[:3]
                         for i in self.foot_ids])

    def foot_jacobian_dot_times_v(self) -> np.ndarray:
        """(4, 3): dJ/dt v, the drift term of the foot accelerations (world-aligned, classical)."""
        out = []
        for i in self.foot_ids:
            acc = pin.getFrameClassicalAcceleration(self.model, self.data, i, pin.LOCAL_WORLD_ALIGNED)
            out.append(acc.linear)
        return np.array(out)

    def foot_velocities(self) -> np.ndarray:
        return self.foot_jacobians() @ self.v

    def com(self) -> np.ndarray:
        return self.data.com[0].copy()

    def centroidal_momentum(self) -> np.ndarray:
        return np.array(self.data.hg.vector)   # linear (3), angular (3) about the CoM, world

    def nle(self) -> np.ndarray:
        return self.data.nle.copy()

    def mass_matrix(self) -> np.ndarray:
        """M (nv, nv), symmetric: Pinocchio's CRBA fills the upper triangle, copied to the lower."""
        M = self.data.M.copy()
        M[self._lower] = M.T[self._lower]
        return M
