"""The Go1's centroidal model for the NMPC, built from Pinocchio (no rclpy).

State x (12): CoM position c (world), ZYX Euler angles (roll, pitch, yaw) of the
trunk, linear momentum h_lin = m dc/dt (world), angular momentum h_ang about the
CoM (world). Input u (12): the contact force of each foot (FL, FR, RL, RR), world.

    dc/dt     = h_lin / m
    dTheta/dt = E(Theta)^-1 omega,     omega = R I_b^-1 R^T h_ang
    dh_lin/dt = sum_i f_i + m g
    dh_ang/dt = sum_i (p_i - c) x f_i

Nonlinear in the orientation (R, E) and bilinear in the lever arms. The mass and
the body-frame centroidal inertia I_b come from Pinocchio (composite rigid body
inertia at a joint configuration, by default the SRDF stance). The analytic
Jacobians are checked against finite differences in the tests.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from legged_density_planner.common import robot
from legged_density_planner.common.kinematics import Go1Kinematics
from legged_density_planner.common.rotations import cross, matrix_to_rpy, rpy_to_matrix

NX, NU = 12, 12
GRAVITY = 9.81
IDX_POS, IDX_RPY, IDX_HLIN, IDX_HANG = slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12)


@dataclass(frozen=True)
class CentroidalModel:
    """Constant part of the model: mass, body-frame centroidal inertia, CoM offset, gravity."""

    mass: float
    inertia_body: np.ndarray      # (3, 3) at the CoM, in the trunk frame
    com_offset_body: np.ndarray   # CoM relative to the base origin, trunk frame (nominal posture)
    gravity: float = GRAVITY

    inertia_body_inv: np.ndarray = field(init=False, repr=False)

    def __post_init__(self):
        object.__setattr__(self, "inertia_body_inv", np.linalg.inv(self.inertia_body))

    # ---- continuous dynamics --------------------------------------------------------
    def dynamics(self, x, u, feet) -> np.ndarray:
        """dx/dt for state x (12), forces u (12) and foot positions ``feet`` (4, 3).

        The same equations as :meth:`dynamics_batch`, written for one state with
        scalar trigonometry; the NMPC's rollout is the numba kernel
        ``centroidal_nmpc.kernels.rollout`` of these equations (tested against this)."""
        roll, pitch, yaw = x[3], x[4], x[5]
        R = rpy_to_matrix((roll, pitch, yaw))
        omega = R @ (self.inertia_body_inv @ (R.T @ x[9:12]))
        cy, sy, cp, tp = math.cos(yaw), math.sin(yaw), math.cos(pitch), math.tan(pitch)
        a = cy * omega[0] + sy * omega[1]
        f = u.reshape(4, 3)
        dx = np.empty(NX)
        dx[0:3] = x[6:9] / self.mass
        dx[3] = a / cp
        dx[4] = -sy * omega[0] + cy * omega[1]
        dx[5] = a * tp + omega[2]
        dx[6:9] = f.sum(axis=0)
        dx[8] -= self.mass * self.gravity
        r = feet - x[0:3]
        dx[9] = np.dot(r[:, 1], f[:, 2]) - np.dot(r[:, 2], f[:, 1])
        dx[10] = np.dot(r[:, 2], f[:, 0]) - np.dot(r[:, 0], f[:, 2])
        dx[11] = np.dot(r[:, 0], f[:, 1]) - np.dot(r[:, 1], f[:, 0])
        return dx

    def dynamics_batch(self, X, U, feet) -> np.ndarray:
        """dx/dt for n states at once: X (n, 12), U (n, 12), feet (n, 4, 3)."""
        X, U, feet = np.asarray(X, float), np.asarray(U, float), np.asarray(feet, float)
        n = X.shape[0]
        c, rpy, hlin, hang = X[:, 0:3], X[:, 3:6], X[:, 6:9], X[:, 9:12]
        f = U.reshape(n, 4, 3)
        R = _rotations(rpy)
        omega = np.einsum("nij,jk,nlk,nl->ni", R, self.inertia_body_inv, R, hang)
        dX = np.empty((n, NX))
        dX[:, 0:3] = hlin / self.mass
        dX[:, 3:6] = _euler_rates_batch(rpy, omega)
        dX[:, 6:9] = f.sum(axis=1)
        dX[:, 8] -= self.mass * self.gravity
        dX[:, 9:12] = cross(feet - c[:, None, :], f).sum(axis=1)
        return dX

    def jacobians(self, x, u, feet) -> tuple[np.ndarray, np.ndarray]:
        """Analytic (df/dx, df/du) of :meth:`dynamics`."""
        A, B = self.jacobians_batch(x[None], u[None], np.asarray(feet)[None])
        return A[0], B[0]

    def jacobians_batch(self, X, U, feet) -> tuple[np.ndarray, np.ndarray]:
        """Analytic Jacobians of n (x, u, feet) at once: A (n, 12, 12), B (n, 12, 12)."""
        X, U, feet = np.asarray(X, float), np.asarray(U, float), np.asarray(feet, float)
        n = X.shape[0]
        c, rpy, hang = X[:, 0:3], X[:, 3:6], X[:, 9:12]
        f = U.reshape(n, 4, 3)
        roll, pitch, yaw = rpy[:, 0], rpy[:, 1], rpy[:, 2]
        Rx, Ry, Rz = _rot_x_batch(roll), _rot_y_batch(pitch), _rot_z_batch(yaw)
        R = Rz @ Ry @ Rx
        dR = (Rz @ Ry @ _d_rot_x_batch(roll), Rz @ _d_rot_y_batch(pitch) @ Rx, _d_rot_z_batch(yaw) @ Ry @ Rx)
        Ib_inv = self.inertia_body_inv
        Iw_inv = R @ Ib_inv @ np.swapaxes(R, 1, 2)
        omega = np.einsum("nij,nj->ni", Iw_inv, hang)
        d_rates_d_rpy, d_rates_d_omega = _euler_rates_jacobians_batch(rpy, omega)
        RT = np.swapaxes(R, 1, 2)
        d_omega_d_rpy = np.stack(
            [np.einsum("nij,nj->ni", dRk @ Ib_inv @ RT + R @ Ib_inv @ np.swapaxes(dRk, 1, 2), hang)
             for dRk in dR], axis=2)
        A = np.zeros((n, NX, NX))
        A[:, 0:3, 6:9] = np.eye(3) / self.mass
        A[:, 3:6, 3:6] = d_rates_d_rpy + d_rates_d_omega @ d_omega_d_rpy
        A[:, 3:6, 9:12] = d_rates_d_omega @ Iw_inv
        A[:, 9:12, 0:3] = _skew_batch(f.sum(axis=1))        # d/dc of sum (p_i - c) x f_i
        B = np.zeros((n, NX, NU))
        lever = _skew_batch((feet - c[:, None, :]).reshape(-1, 3)).reshape(n, 4, 3, 3)
        for i in range(4):
            B[:, 6:9, 3 * i:3 * i + 3] = np.eye(3)
            B[:, 9:12, 3 * i:3 * i + 3] = lever[:, i]
        return A, B

    # ---- discrete (explicit Euler) ---------------------------------------------------
    def step(self, x, u, feet, dt) -> np.ndarray:
        return x + dt * self.dynamics(x, u, feet)

    def step_jacobians(self, x, u, feet, dt):
        A, B = self.jacobians(x, u, feet)
        return np.eye(NX) + dt * A, dt * B

    def step_jacobians_batch(self, X, U, feet, dt):
        A, B = self.jacobians_batch(X, U, feet)
        return np.eye(NX) + dt * A, dt * B


def _rot_x_batch(a):
    c, s, o, z = np.cos(a), np.sin(a), np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([o, z, z], -1), np.stack([z, c, -s], -1), np.stack([z, s, c], -1)], -2)


def _rot_y_batch(a):
    c, s, o, z = np.cos(a), np.sin(a), np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([c, z, s], -1), np.stack([z, o, z], -1), np.stack([-s, z, c], -1)], -2)


def _rot_z_batch(a):
    c, s, o, z = np.cos(a), np.sin(a), np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1), np.stack([z, z, o], -1)], -2)


def _d_rot_x_batch(a):
    c, s, z = np.cos(a), np.sin(a), np.zeros_like(a)
    return np.stack([np.stack([z, z, z], -1), np.stack([z, -s, -c], -1), np.stack([z, c, -s], -1)], -2)


def _d_rot_y_batch(a):
    c, s, z = np.cos(a), np.sin(a), np.zeros_like(a)
    return np.stack([np.stack([-s, z, c], -1), np.stack([z, z, z], -1), np.stack([-c, z, -s], -1)], -2)


def _d_rot_z_batch(a):
    c, s, z = np.cos(a), np.sin(a), np.zeros_like(a)
    return np.stack([np.stack([-s, -c, z], -1), np.stack([c, -s, z], -1), np.stack([z, z, z], -1)], -2)


def _rotations(rpy) -> np.ndarray:
    return _rot_z_batch(rpy[:, 2]) @ _rot_y_batch(rpy[:, 1]) @ _rot_x_batch(rpy[:, 0])


def _skew_batch(v) -> np.ndarray:
    z = np.zeros(len(v))
    x, y, w = v[:, 0], v[:, 1], v[:, 2]
    return np.stack([np.stack([z, -w, y], -1), np.stack([w, z, -x], -1), np.stack([-y, x, z], -1)], -2)


def _euler_rates_batch(rpy, omega) -> np.ndarray:
    pitch, yaw = rpy[:, 1], rpy[:, 2]
    cy, sy, cp, tp = np.cos(yaw), np.sin(yaw), np.cos(pitch), np.tan(pitch)
    a = cy * omega[:, 0] + sy * omega[:, 1]
    return np.column_stack([a / cp, -sy * omega[:, 0] + cy * omega[:, 1], a * tp + omega[:, 2]])


def _euler_rates_jacobians_batch(rpy, omega):
    pitch, yaw = rpy[:, 1], rpy[:, 2]
    cy, sy = np.cos(yaw), np.sin(yaw)
    cp, sp, tp = np.cos(pitch), np.sin(pitch), np.tan(pitch)
    a = cy * omega[:, 0] + sy * omega[:, 1]
    da_dyaw = -sy * omega[:, 0] + cy * omega[:, 1]
    n = len(rpy)
    d_rpy = np.zeros((n, 3, 3))
    d_rpy[:, 0, 1] = a * sp / cp ** 2
    d_rpy[:, 0, 2] = da_dyaw / cp
    d_rpy[:, 1, 2] = -cy * omega[:, 0] - sy * omega[:, 1]
    d_rpy[:, 2, 1] = a / cp ** 2
    d_rpy[:, 2, 2] = da_dyaw * tp
    z, o = np.zeros(n), np.ones(n)
    d_omega = np.stack([np.stack([cy / cp, sy / cp, z], -1), np.stack([-sy, cy, z], -1),
                        np.stack([cy * tp, sy * tp, o], -1)], -2)
    return d_rpy, d_omega


def from_pinocchio(joints=None) -> CentroidalModel:
    """Mass and centroidal inertia of the Go1 from Pinocchio at a joint configuration."""
    import pinocchio as pin

    model = robot.pinocchio_model()
    data = model.createData()
    _, stand = robot.nominal_stand()
    joints = stand if joints is None else np.asarray(joints, float)
    q = robot.pin_q([0, 0, 0], [0, 0, 0, 1], joints)
    pin.ccrba(model, data, q, np.zeros(model.nv))
    com = pin.centerOfMass(model, data, q)
    inertia = np.array(data.Ig.inertia)                 # about the CoM, world = trunk frame here
    return CentroidalModel(mass=float(data.Ig.mass), inertia_body=inertia, com_offset_body=com.copy())


def centroidal_state(kin: Go1Kinematics) -> np.ndarray:
    """The 12-vector x of the robot's full state: CoM and momenta from Pinocchio (kin updated)."""
    x = np.empty(NX)
    x[0:3] = kin.com()
    x[3:6] = matrix_to_rpy(kin.state.rotation)
    x[6:12] = kin.centroidal_momentum()
    return x
