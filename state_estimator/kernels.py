"""The estimator's per-tick arithmetic as numba kernels (no rclpy, no Pinocchio calls): the
Kalman prediction and correction of :mod:`state_estimator.kalman` and the leg-kinematics glue
of :mod:`state_estimator.estimator`. ``test/test_estimator_kernels.py`` checks each against
the numpy expression it replaced.

State x (18) = (p, v, f_1 .. f_4); measurements y (28) = (r_i (12), -u_i (12), foot heights (4)).
"""

from __future__ import annotations

import numpy as np

from legged_density_planner.common.jit import B1, F1, F1C, F2, F2C, float64, kernel, types

N_FEET = 4
N_STATE = 18
N_MEAS = 28


@kernel(types.void(F1, F2, F1, float64, B1, float64, float64, float64))
def predict(x, P, accel, dt, stance, accel_noise, foot_drift, swing_factor):
    """In place: x <- A x + B a, P <- A P A^T + Q, A = [[I, dt I, 0], [0, I, 0], [0, 0, I]],
    Q = diag(qa dt^3/3, qa dt (with qa dt^2/2 off the diagonal), foot_drift^2 dt per foot,
    times ``swing_factor`` for a swing foot), qa = accel_noise^2."""
    for j in range(3):
        x[j] += x[3 + j] * dt + 0.5 * accel[j] * dt * dt
        x[3 + j] += accel[j] * dt
    n = P.shape[0]
    for j in range(3):          # rows first, then columns: P <- A P, then (A P) A^T
        for c in range(n):
            P[j, c] += dt * P[3 + j, c]
    for r in range(n):
        for j in range(3):
            P[r, j] += dt * P[r, 3 + j]
    qa = accel_noise * accel_noise
    for j in range(3):
        P[j, j] += qa * dt ** 3 / 3.0
        P[j, j + 3] += qa * dt ** 2 / 2.0
        P[j + 3, j] += qa * dt ** 2 / 2.0
        P[j + 3, j + 3] += qa * dt
    for i in range(N_FEET):
        q = (1.0 if stance[i] else swing_factor) * (foot_drift * foot_drift * dt)
        for j in range(3):
            P[6 + 3 * i + j, 6 + 3 * i + j] += q


@kernel(F1C(F1, F2, F2, F2, F2, B1, F1, float64, float64))
def correct(x, P, H, feet_relative, feet_velocity, stance, base_variance, swing_factor, foot_radius):
    """In place, the Kalman update with the leg kinematics (Joseph form, symmetrised); returns the
    innovation (28,). y = (r_i, -u_i, foot_radius); the variances of a swing foot's rows are
    ``base_variance`` times ``swing_factor``."""
    y = np.empty(N_MEAS)
    variance = np.empty(N_MEAS)
    for i in range(N_FEET):
        factor = 1.0 if stance[i] else swing_factor
        for j in range(3):
            y[3 * i + j] = feet_relative[i, j]
            y[12 + 3 * i + j] = -feet_velocity[i, j]
            variance[3 * i + j] = base_variance[3 * i + j] * factor
            variance[12 + 3 * i + j] = base_variance[12 + 3 * i + j] * factor
        y[24 + i] = foot_radius
        variance[24 + i] = base_variance[24 + i] * factor
    Hc = np.ascontiguousarray(H)
    Pc = np.ascontiguousarray(P)
    innovation = y - Hc @ np.ascontiguousarray(x)
    PHt = Pc @ Hc.T
    S = Hc @ PHt
    for k in range(N_MEAS):
        S[k, k] += variance[k]
    K = np.linalg.solve(S, np.ascontiguousarray(PHt.T)).T        # P H^T S^-1 (S symmetric)
    K = np.ascontiguousarray(K)
    x_new = x + K @ innovation
    IKH = np.eye(N_STATE) - K @ Hc
    KV = K * variance
    P_new = IKH @ Pc @ IKH.T + KV @ K.T
    for r in range(N_STATE):
        x[r] = x_new[r]
        for c in range(N_STATE):
            P[r, c] = 0.5 * (P_new[r, c] + P_new[c, r])
    return innovation


@kernel(types.UniTuple(F2C, 2)(F2, F1, F2, F2, F2, float64))
def leg_measurements(R, gyro, r_b, v_b, w_b, foot_radius):
    """(r, u), each (4, 3), world-aligned: the feet relative to the base r = R r_b, and each foot
    sphere centre's velocity relative to the base less its rolling on the floor:
    u = R (v_b + gyro x r_b) - (R (w_b + gyro)) x (radius e_z)."""
    r = np.empty((N_FEET, 3))
    u = np.empty((N_FEET, 3))
    a = np.empty(3)
    w = np.empty(3)
    for i in range(N_FEET):
        a[0] = v_b[i, 0] + gyro[1] * r_b[i, 2] - gyro[2] * r_b[i, 1]
        a[1] = v_b[i, 1] + gyro[2] * r_b[i, 0] - gyro[0] * r_b[i, 2]
        a[2] = v_b[i, 2] + gyro[0] * r_b[i, 1] - gyro[1] * r_b[i, 0]
        for j in range(3):
            r[i, j] = R[j, 0] * r_b[i, 0] + R[j, 1] * r_b[i, 1] + R[j, 2] * r_b[i, 2]
            w[j] = (R[j, 0] * (w_b[i, 0] + gyro[0]) + R[j, 1] * (w_b[i, 1] + gyro[1])
                    + R[j, 2] * (w_b[i, 2] + gyro[2]))
        # (w x (radius e_z)) = radius (w_y, -w_x, 0)
        u[i, 0] = R[0, 0] * a[0] + R[0, 1] * a[1] + R[0, 2] * a[2] - w[1] * foot_radius
        u[i, 1] = R[1, 0] * a[0] + R[1, 1] * a[1] + R[1, 2] * a[2] + w[0] * foot_radius
        u[i, 2] = R[2, 0] * a[0] + R[2, 1] * a[1] + R[2, 2] * a[2]
    return r, u


KERNELS = (predict, correct, leg_measurements)
