"""The NMPC's per-update arithmetic over the horizon as numba kernels (no rclpy, no Pinocchio).

The rollout of the centroidal model (explicit Euler, node after node) was a chain of
numpy calls on 3-vectors and 3x3 matrices per node, two rollouts per SQP update;
so was its linearisation at every node, and the sparse QP's dynamics rows were assembled
from index arrays by scipy. ``test/test_nmpc_kernels.py`` checks the kernels against the
model's numpy dynamics and Jacobians (:meth:`centroidal_nmpc.model.CentroidalModel.dynamics`,
``jacobians_batch``), which stay the reference, and against scipy's assembly.
The gravity shares (``mpc.gravity_forces``: per node the smallest stance forces that carry
the weight with no moment about the CoM) are a closed form here (:func:`gravity_shares`), not
a least-squares solve: a kernel around numba's ``lstsq`` was no faster than numpy's stacked
pseudo-inverse and compiled 7 s longer.

State x (12): CoM position, ZYX Euler angles, linear momentum, angular momentum (world);
input u (12): the contact force of each foot (FL, FR, RL, RR), world.
"""

from __future__ import annotations

import math

import numpy as np

from legged_density_planner.common.jit import F1, F2, F2C, F3, float64, helper, int64, kernel, types

NX = 12
NU = 12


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


@helper
def _euler_step(x, u, feet, dt, mass, gravity, inertia_body_inv, out):
    """out = x + dt f(x, u, feet) for one node (x, out: (12,), u: (12,), feet: (4, 3)); scalars
    only, nothing allocated but the rotation (the rollout calls it at every node)."""
    roll, pitch, yaw = x[3], x[4], x[5]
    R = _rpy_matrix(roll, pitch, yaw)
    v0 = R[0, 0] * x[9] + R[1, 0] * x[10] + R[2, 0] * x[11]      # omega = R Ib^-1 R^T h_ang
    v1 = R[0, 1] * x[9] + R[1, 1] * x[10] + R[2, 1] * x[11]
    v2 = R[0, 2] * x[9] + R[1, 2] * x[10] + R[2, 2] * x[11]
    Ib = inertia_body_inv
    w0 = Ib[0, 0] * v0 + Ib[0, 1] * v1 + Ib[0, 2] * v2
    w1 = Ib[1, 0] * v0 + Ib[1, 1] * v1 + Ib[1, 2] * v2
    w2 = Ib[2, 0] * v0 + Ib[2, 1] * v1 + Ib[2, 2] * v2
    omega0 = R[0, 0] * w0 + R[0, 1] * w1 + R[0, 2] * w2
    omega1 = R[1, 0] * w0 + R[1, 1] * w1 + R[1, 2] * w2
    omega2 = R[2, 0] * w0 + R[2, 1] * w1 + R[2, 2] * w2
    cy, sy, cp, tp = math.cos(yaw), math.sin(yaw), math.cos(pitch), math.tan(pitch)
    a = cy * omega0 + sy * omega1
    fx = fy = fz = 0.0
    tx = ty = tz = 0.0
    for leg in range(4):
        f0, f1, f2 = u[3 * leg], u[3 * leg + 1], u[3 * leg + 2]
        r0, r1, r2 = feet[leg, 0] - x[0], feet[leg, 1] - x[1], feet[leg, 2] - x[2]
        fx += f0
        fy += f1
        fz += f2
        tx += r1 * f2 - r2 * f1
        ty += r2 * f0 - r0 * f2
        tz += r0 * f1 - r1 * f0
    out[0] = x[0] + dt * (x[6] / mass)
    out[1] = x[1] + dt * (x[7] / mass)
    out[2] = x[2] + dt * (x[8] / mass)
    out[3] = x[3] + dt * (a / cp)
    out[4] = x[4] + dt * (-sy * omega0 + cy * omega1)
    out[5] = x[5] + dt * (a * tp + omega2)
    out[6] = x[6] + dt * fx
    out[7] = x[7] + dt * fy
    out[8] = x[8] + dt * (fz - mass * gravity)
    out[9] = x[9] + dt * tx
    out[10] = x[10] + dt * ty
    out[11] = x[11] + dt * tz


@kernel(F2C(F1, F2, F3, float64, float64, float64, F2))
def rollout(x0, U, feet, dt, mass, gravity, inertia_body_inv):
    """X (N + 1, 12): x_{k+1} = x_k + dt f(x_k, u_k, feet_k), x_0 = ``x0``, for U (N, 12) and
    feet (N, 4, 3); f is :meth:`centroidal_nmpc.model.CentroidalModel.dynamics`."""
    n = U.shape[0]
    X = np.empty((n + 1, NX))
    for i in range(NX):
        X[0, i] = x0[i]
    for k in range(n):
        _euler_step(X[k], U[k], feet[k], dt, mass, gravity, inertia_body_inv, X[k + 1])
    return X


@kernel(F2C(F2, F2, F3, float64, float64, float64, F2))
def steps(X, U, feet, dt, mass, gravity, inertia_body_inv):
    """(N, 12): x_k + dt f(x_k, u_k, feet_k) at every node k of X (N, 12), U (N, 12) and feet
    (N, 4, 3), each from its own x_k (a multiple-shooting SQP's node maps)."""
    n = U.shape[0]
    out = np.empty((n, NX))
    for k in range(n):
        _euler_step(X[k], U[k], feet[k], dt, mass, gravity, inertia_body_inv, out[k])
    return out


@helper
def _matmul3(a, b):
    out = np.zeros((3, 3))
    for i in range(3):
        for j in range(3):
            out[i, j] = a[i, 0] * b[0, j] + a[i, 1] * b[1, j] + a[i, 2] * b[2, j]
    return out


@helper
def _rotation_factors(roll, pitch, yaw):
    """Rx, Ry, Rz and their derivatives by their angles (R = Rz Ry Rx)."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    Rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    Ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    Rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    dRx = np.array([[0.0, 0.0, 0.0], [0.0, -sr, -cr], [0.0, cr, -sr]])
    dRy = np.array([[-sp, 0.0, cp], [0.0, 0.0, 0.0], [-cp, 0.0, -sp]])
    dRz = np.array([[-sy, -cy, 0.0], [cy, -sy, 0.0], [0.0, 0.0, 0.0]])
    return Rx, Ry, Rz, dRx, dRy, dRz


@kernel(types.UniTuple(float64[:, :, ::1], 2)(F2, F2, F3, float64, float64, F2))
def step_jacobians(X, U, feet, dt, mass, inertia_body_inv):
    """(A, B), each (n, 12, 12): x_{k+1} = x_k + dt f(x_k, u_k, feet_k) linearised at each of the
    n nodes, A = I + dt df/dx and B = dt df/du, with the analytic Jacobians of
    :meth:`centroidal_nmpc.model.CentroidalModel.jacobians_batch`."""
    n = X.shape[0]
    A = np.zeros((n, NX, NX))
    B = np.zeros((n, NX, NX))
    Ib = inertia_body_inv
    for k in range(n):
        roll, pitch, yaw = X[k, 3], X[k, 4], X[k, 5]
        Rx, Ry, Rz, dRx, dRy, dRz = _rotation_factors(roll, pitch, yaw)
        RyRx = _matmul3(Ry, Rx)
        R = _matmul3(Rz, RyRx)
        dR = (_matmul3(Rz, _matmul3(Ry, dRx)), _matmul3(Rz, _matmul3(dRy, Rx)), _matmul3(dRz, RyRx))
        RIb = _matmul3(R, Ib)
        Iw = np.zeros((3, 3))                       # R Ib^-1 R^T
        for i in range(3):
            for j in range(3):
                Iw[i, j] = RIb[i, 0] * R[j, 0] + RIb[i, 1] * R[j, 1] + RIb[i, 2] * R[j, 2]
        h = X[k, 9:12]
        omega = np.zeros(3)
        for i in range(3):
            omega[i] = Iw[i, 0] * h[0] + Iw[i, 1] * h[1] + Iw[i, 2] * h[2]
        d_omega_d_rpy = np.zeros((3, 3))            # column c: (dR_c Ib^-1 R^T + R Ib^-1 dR_c^T) h
        for c in range(3):
            dRIb = _matmul3(dR[c], Ib)
            D = dR[c]
            for i in range(3):
                acc = 0.0
                for j in range(3):
                    m_ij = dRIb[i, 0] * R[j, 0] + dRIb[i, 1] * R[j, 1] + dRIb[i, 2] * R[j, 2] \
                        + RIb[i, 0] * D[j, 0] + RIb[i, 1] * D[j, 1] + RIb[i, 2] * D[j, 2]
                    acc += m_ij * h[j]
                d_omega_d_rpy[i, c] = acc
        # the Euler rates (ZYX) of omega and their Jacobians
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
        rates_rpy = _matmul3(d_omega, d_omega_d_rpy)
        rates_h = _matmul3(d_omega, Iw)
        for i in range(NX):
            A[k, i, i] = 1.0
        for i in range(3):
            A[k, i, 6 + i] += dt / mass
            for j in range(3):
                A[k, 3 + i, 3 + j] += dt * (d_rpy[i, j] + rates_rpy[i, j])
                A[k, 3 + i, 9 + j] += dt * rates_h[i, j]
        fx = fy = fz = 0.0
        for leg in range(4):
            fx += U[k, 3 * leg]
            fy += U[k, 3 * leg + 1]
            fz += U[k, 3 * leg + 2]
        # d/dc of sum (p_i - c) x f_i = [sum f]x
        A[k, 9, 1], A[k, 9, 2] = -dt * fz, dt * fy
        A[k, 10, 0], A[k, 10, 2] = dt * fz, -dt * fx
        A[k, 11, 0], A[k, 11, 1] = -dt * fy, dt * fx
        for leg in range(4):
            c0 = 3 * leg
            rx, ry, rz = feet[k, leg, 0] - X[k, 0], feet[k, leg, 1] - X[k, 1], feet[k, leg, 2] - X[k, 2]
            B[k, 6, c0], B[k, 7, c0 + 1], B[k, 8, c0 + 2] = dt, dt, dt
            B[k, 9, c0 + 1], B[k, 9, c0 + 2] = -dt * rz, dt * ry       # [r]x
            B[k, 10, c0], B[k, 10, c0 + 2] = dt * rz, -dt * rx
            B[k, 11, c0], B[k, 11, c0 + 1] = -dt * ry, dt * rx
    return A, B


@kernel(F2C(F2, F3, F2, float64))
def gravity_shares(contacts, feet, com, weight):
    """(N, 12): per node the minimum-norm stance forces f_j whose sum is the weight (0, 0, W)
    exactly and whose moment about the CoM is as near zero as the stance allows (least squares in
    the moment: a trot's two feet cannot make the moment about the line through them); swing
    feet 0, each f_z then clipped at 0. contacts (N, 4) 1.0 / 0.0, feet (N, 4, 3), com (N, 3).

    With rho_j = r_j - mean(r) (r_j = foot - CoM) the constraints decouple: sum f_j = F and
    sum rho_j x f_j = M' = -mean(r) x F. The Lagrange conditions give f_j = F / m + mu x rho_j
    with J mu = M', J = sum_j (|rho_j|^2 I - rho_j rho_j^T): mu = J^-1 M' for a stance that spans
    a plane; for feet on a line (direction d; J = sum |rho_j|^2 (I - d d^T)) mu = (I - d d^T) M' /
    sum |rho_j|^2, the pseudo-inverse; mu = 0 for one foot."""
    n = contacts.shape[0]
    out = np.zeros((n, NU))
    for k in range(n):
        m = 0
        rb0 = rb1 = rb2 = 0.0
        for leg in range(4):
            if contacts[k, leg] > 0.5:
                m += 1
                rb0 += feet[k, leg, 0] - com[k, 0]
                rb1 += feet[k, leg, 1] - com[k, 1]
                rb2 += feet[k, leg, 2] - com[k, 2]
        if m == 0:
            continue
        rb0, rb1, rb2 = rb0 / m, rb1 / m, rb2 / m
        m0, m1, m2 = -rb1 * weight, rb0 * weight, 0.0          # M' = -mean(r) x (0, 0, W)
        j00 = j11 = j22 = j01 = j02 = j12 = 0.0                 # J, and the longest rho
        s = 0.0
        d0 = d1 = d2 = 0.0
        longest = 0.0
        for leg in range(4):
            if contacts[k, leg] > 0.5:
                p0 = feet[k, leg, 0] - com[k, 0] - rb0
                p1 = feet[k, leg, 1] - com[k, 1] - rb1
                p2 = feet[k, leg, 2] - com[k, 2] - rb2
                q = p0 * p0 + p1 * p1 + p2 * p2
                s += q
                j00 += q - p0 * p0
                j11 += q - p1 * p1
                j22 += q - p2 * p2
                j01 -= p0 * p1
                j02 -= p0 * p2
                j12 -= p1 * p2
                if q > longest:
                    longest, d0, d1, d2 = q, p0, p1, p2
        mu0 = mu1 = mu2 = 0.0
        if m > 1 and s > 1e-18:
            # the adjugate of J, written out here as obstacle_mapper.kernels._solve3 is there: numba's
            # on-disk cache does not notice a change to a helper in another file
            c00 = j11 * j22 - j12 * j12
            c01 = j02 * j12 - j01 * j22
            c02 = j01 * j12 - j02 * j11
            c11 = j00 * j22 - j02 * j02
            c12 = j01 * j02 - j00 * j12
            c22 = j00 * j11 - j01 * j01
            det = j00 * c00 + j01 * c01 + j02 * c02
            third = (j00 + j11 + j22) / 3.0
            if det > 1e-9 * third * third * third:               # the feet span a plane
                mu0 = (c00 * m0 + c01 * m1 + c02 * m2) / det
                mu1 = (c01 * m0 + c11 * m1 + c12 * m2) / det
                mu2 = (c02 * m0 + c12 * m1 + c22 * m2) / det
            else:                                                # on a line: the pseudo-inverse
                norm = math.sqrt(longest)
                d0, d1, d2 = d0 / norm, d1 / norm, d2 / norm
                along = d0 * m0 + d1 * m1 + d2 * m2
                mu0, mu1, mu2 = (m0 - along * d0) / s, (m1 - along * d1) / s, (m2 - along * d2) / s
        share = weight / m
        for leg in range(4):
            if contacts[k, leg] > 0.5:
                p0 = feet[k, leg, 0] - com[k, 0] - rb0
                p1 = feet[k, leg, 1] - com[k, 1] - rb1
                p2 = feet[k, leg, 2] - com[k, 2] - rb2
                out[k, 3 * leg] = mu1 * p2 - mu2 * p1            # mu x rho_j
                out[k, 3 * leg + 1] = mu2 * p0 - mu0 * p2
                out[k, 3 * leg + 2] = max(share + mu0 * p1 - mu1 * p0, 0.0)
    return out


@kernel(types.Tuple((float64[::1], int64[::1], int64[::1]))(F3, F3, int64[::1]))
def dynamics_constraints(A, B, force):
    """The sparse QP's equality rows dx_{k+1} - A_k dx_k - B_k du_k = 0 as CSC arrays (data,
    row indices, column pointers) of the (12 N) x (12 N + len(force)) matrix over z = (dx_1 ..
    dx_N, du): a column of dx_{k+1} holds its identity entry and -A_{k+1}'s column, a column of
    du (force entry ``force[v]`` of U.ravel(), node force[v] // 12) -B_k's column; only nonzero
    entries, rows increasing within a column (what scipy's COO conversion gives)."""
    n = A.shape[0]
    nx = n * NX
    nu = force.shape[0]
    data = np.empty(nx * (NX + 1) + nu * NX)
    rows = np.empty(nx * (NX + 1) + nu * NX, np.int64)
    ptr = np.empty(nx + nu + 1, np.int64)
    m = 0
    for k in range(n):
        for i in range(NX):
            ptr[k * NX + i] = m
            data[m] = 1.0
            rows[m] = k * NX + i
            m += 1
            if k + 1 < n:
                for r in range(NX):
                    value = A[k + 1, r, i]
                    if value != 0.0:
                        data[m] = -value
                        rows[m] = (k + 1) * NX + r
                        m += 1
    for v in range(nu):
        ptr[nx + v] = m
        k, j = force[v] // NU, force[v] % NU
        for r in range(NX):
            value = B[k, r, j]
            if value != 0.0:
                data[m] = -value
                rows[m] = k * NX + r
                m += 1
    ptr[nx + nu] = m
    return data[:m].copy(), rows[:m].copy(), ptr


KERNELS = (rollout, steps, step_jacobians, dynamics_constraints, gravity_shares)
