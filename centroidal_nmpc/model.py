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
from dataclasses import dataclass

import numpy as np

from legged_density_planner import robot
from legged_density_planner.kinematics import Go1Kinematics, quat_to_matrix

NX, NU = 12, 12
GRAVITY = 9.81
IDX_POS, IDX_RPY, IDX_HLIN, IDX_HANG = slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12)


def skew(v) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def rot_x(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0, 0], [0, c, -s], [0, s, c]])


def rot_y(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1.0, 0], [-s, 0, c]])


def rot_z(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def _d_rot_x(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[0.0, 0, 0], [0, -s, -c], [0, c, -s]])


def _d_rot_y(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[-s, 0, c], [0, 0.0, 0], [-c, 0, -s]])


def _d_rot_z(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[-s, -c, 0], [c, -s, 0], [0, 0, 0.0]])


def rpy_to_matrix(rpy) -> np.ndarray:
    """R = Rz(yaw) Ry(pitch) Rx(roll)."""
    return rot_z(rpy[2]) @ rot_y(rpy[1]) @ rot_x(rpy[0])


def matrix_to_rpy(R) -> np.ndarray:
    pitch = math.asin(max(-1.0, min(1.0, -R[2, 0])))
    roll = math.atan2(R[2, 1], R[2, 2])
    yaw = math.atan2(R[1, 0], R[0, 0])
    return np.array([roll, pitch, yaw])


def quat_xyzw_to_rpy(q) -> np.ndarray:
    return matrix_to_rpy(quat_to_matrix(q))


def euler_rates(rpy, omega) -> np.ndarray:
    """d(roll, pitch, yaw)/dt from the world-frame angular velocity (ZYX convention)."""
    _, pitch, yaw = rpy
    cy, sy = math.cos(yaw), math.sin(yaw)
    cp, tp = math.cos(pitch), math.tan(pitch)
    a = cy * omega[0] + sy * omega[1]
    return np.array([a / cp, -sy * omega[0] + cy * omega[1], a * tp + omega[2]])


def _euler_rates_jacobians(rpy, omega):
    """(d rates / d rpy, d rates / d omega)."""
    _, pitch, yaw = rpy
    cy, sy = math.cos(yaw), math.sin(yaw)
    cp, sp, tp = math.cos(pitch), math.sin(pitch), math.tan(pitch)
    a = cy * omega[0] + sy * omega[1]
    da_dyaw = -sy * omega[0] + cy * omega[1]
    d_rpy = np.zeros((3, 3))
    d_rpy[0, 1] = a * sp / cp ** 2
    d_rpy[0, 2] = da_dyaw / cp
    d_rpy[1, 2] = -cy * omega[0] - sy * omega[1]
    d_rpy[2, 1] = a / cp ** 2
    d_rpy[2, 2] = da_dyaw * tp
    d_omega = np.array([[cy / cp, sy / cp, 0.0], [-sy, cy, 0.0], [cy * tp, sy * tp, 1.0]])
    return d_rpy, d_omega


@dataclass(frozen=True)
class CentroidalModel:
    """Constant part of the model: mass, body-frame centroidal inertia, CoM offset, gravity."""

    mass: float
    inertia_body: np.ndarray      # (3, 3) at the CoM, in the trunk frame
    com_offset_body: np.ndarray   # CoM relative to the base origin, trunk frame (nominal posture)
    gravity: float = GRAVITY

    @property
    def inertia_body_inv(self) -> np.ndarray:
        return np.linalg.inv(self.inertia_body)

    # ---- continuous dynamics --------------------------------------------------------
    def dynamics(self, x, u, feet) -> np.ndarray:
        """dx/dt for state x (12), forces u (12) and foot positions ``feet`` (4, 3)."""
        c, rpy, hlin, hang = x[0:3], x[3:6], x[6:9], x[9:12]
        f = u.reshape(4, 3)
        R = rpy_to_matrix(rpy)
        omega = R @ (np.linalg.solve(self.inertia_body, R.T @ hang))
        dx = np.empty(NX)
        dx[0:3] = hlin / self.mass
        dx[3:6] = euler_rates(rpy, omega)
        dx[6:9] = f.sum(axis=0) + np.array([0.0, 0.0, -self.mass * self.gravity])
        dx[9:12] = np.cross(feet - c, f).sum(axis=0)
        return dx

    def jacobians(self, x, u, feet) -> tuple[np.ndarray, np.ndarray]:
        """Analytic (df/dx, df/du) of :meth:`dynamics`."""
        c, rpy, hlin, hang = x[0:3], x[3:6], x[6:9], x[9:12]
        f = u.reshape(4, 3)
        roll, pitch, yaw = rpy
        Rx, Ry, Rz = rot_x(roll), rot_y(pitch), rot_z(yaw)
        R = Rz @ Ry @ Rx
        dR = (Rz @ Ry @ _d_rot_x(roll), Rz @ _d_rot_y(pitch) @ Rx, _d_rot_z(yaw) @ Ry @ Rx)
        Ib_inv = self.inertia_body_inv
        Iw_inv = R @ Ib_inv @ R.T
        omega = Iw_inv @ hang
        d_rates_d_rpy, d_rates_d_omega = _euler_rates_jacobians(rpy, omega)
        d_omega_d_rpy = np.column_stack([(dRk @ Ib_inv @ R.T + R @ Ib_inv @ dRk.T) @ hang for dRk in dR])
        A = np.zeros((NX, NX))
        A[0:3, 6:9] = np.eye(3) / self.mass
        A[3:6, 3:6] = d_rates_d_rpy + d_rates_d_omega @ d_omega_d_rpy
        A[3:6, 9:12] = d_rates_d_omega @ Iw_inv
        A[9:12, 0:3] = skew(f.sum(axis=0))          # d/dc of sum (p_i - c) x f_i
        B = np.zeros((NX, NU))
        for i in range(4):
            B[6:9, 3 * i:3 * i + 3] = np.eye(3)
            B[9:12, 3 * i:3 * i + 3] = skew(feet[i] - c)
        return A, B

    # ---- discrete (explicit Euler) ---------------------------------------------------
    def step(self, x, u, feet, dt) -> np.ndarray:
        return x + dt * self.dynamics(x, u, feet)

    def step_jacobians(self, x, u, feet, dt):
        A, B = self.jacobians(x, u, feet)
        return np.eye(NX) + dt * A, dt * B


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
