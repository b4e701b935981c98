"""The NMPC's per-update arithmetic over the horizon as numba kernels (no rclpy, no Pinocchio).

The rollout of the centroidal model (explicit Euler, node after node) was a chain of
numpy calls on 3-vectors and 3x3 matrices per node, two rollouts per SQP update;
``test/test_nmpc_kernels.py`` checks the kernel against the model's numpy dynamics
(:meth:`centroidal_nmpc.model.CentroidalModel.dynamics`), which stay the reference.
The gravity shares (``mpc.gravity_forces``, a least-squares solve per node) stay numpy:
as a kernel around numba's ``lstsq`` they were no faster here and compiled 7 s longer.

State x (12): CoM position, ZYX Euler angles, linear momentum, angular momentum (world);
input u (12): the contact force of each foot (FL, FR, RL, RR), world.
"""

from __future__ import annotations

import math

import numpy as np

from legged_density_planner.common.jit import F1, F2, F2C, F3, float64, helper, kernel

NX = 12


@helper
def _rpy_matrix(roll, pitch, yaw):
    """R = Rz(yaw) Ry(pitch) Rx(roll)."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    R = np.empty((3, 3))
    R[0, 0] = cy * cp
    R[0, 1] = cy * sp * sr - sy * cr
    R[0, 2] = cy * sp * cr + sy * sr
    R[1, 0] = sy * cp
    R[1, 1] = sy * sp * sr + cy * cr
    R[1, 2] = sy * sp * cr - cy * sr
    R[2, 0] = -sp
    R[2, 1] = cp * sr
    R[2, 2] = cp * cr
    return R


@kernel(F2C(F1, F2, F3, float64, float64, float64, F2))
def rollout(x0, U, feet, dt, mass, gravity, inertia_body_inv):
    """X (N + 1, 12): x_{k+1} = x_k + dt f(x_k, u_k, feet_k), x_0 = ``x0``, for U (N, 12) and
    feet (N, 4, 3); f is :meth:`centroidal_nmpc.model.CentroidalModel.dynamics`."""
    n = U.shape[0]
    X = np.empty((n + 1, NX))
    for i in range(NX):
        X[0, i] = x0[i]
    dx = np.empty(NX)
    v = np.empty(3)
    w = np.empty(3)
    omega = np.empty(3)
    for k in range(n):
        roll, pitch, yaw = X[k, 3], X[k, 4], X[k, 5]
        R = _rpy_matrix(roll, pitch, yaw)
        for i in range(3):            # omega = R Ib^-1 R^T h_ang
            v[i] = R[0, i] * X[k, 9] + R[1, i] * X[k, 10] + R[2, i] * X[k, 11]
        for i in range(3):
            w[i] = inertia_body_inv[i, 0] * v[0] + inertia_body_inv[i, 1] * v[1] + inertia_body_inv[i, 2] * v[2]
        for i in range(3):
            omega[i] = R[i, 0] * w[0] + R[i, 1] * w[1] + R[i, 2] * w[2]
        cy, sy, cp, tp = math.cos(yaw), math.sin(yaw), math.cos(pitch), math.tan(pitch)
        a = cy * omega[0] + sy * omega[1]
        for i in range(3):
            dx[i] = X[k, 6 + i] / mass
        dx[3] = a / cp
        dx[4] = -sy * omega[0] + cy * omega[1]
        dx[5] = a * tp + omega[2]
        fx = fy = fz = 0.0
        tx = ty = tz = 0.0
        for leg in range(4):
            f0, f1, f2 = U[k, 3 * leg], U[k, 3 * leg + 1], U[k, 3 * leg + 2]
            r0, r1, r2 = feet[k, leg, 0] - X[k, 0], feet[k, leg, 1] - X[k, 1], feet[k, leg, 2] - X[k, 2]
            fx += f0
            fy += f1
            fz += f2
            tx += r1 * f2 - r2 * f1
            ty += r2 * f0 - r0 * f2
            tz += r0 * f1 - r1 * f0
        dx[6], dx[7], dx[8] = fx, fy, fz - mass * gravity
        dx[9], dx[10], dx[11] = tx, ty, tz
        for i in range(NX):
            X[k + 1, i] = X[k, i] + dt * dx[i]
    return X


KERNELS = (rollout,)
