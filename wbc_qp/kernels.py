"""The whole-body QP's per-tick arithmetic as numba kernels (no rclpy, no Pinocchio calls).

Pinocchio computes the rigid-body terms (M, h, Jacobians, drifts, CoM, centroidal
inertia); these kernels turn them into the QP of :mod:`wbc_qp.wbc` and its solution into
torques. Each one replaces a chain of numpy calls on 3-vectors and 18-column matrices
whose call overhead was the WBC tick's cost; ``test/test_wbc_kernels.py`` checks each
against the numpy expression it replaced.

Decision variables x = (dv (18), f (3 per stance leg, legs in ascending order)).
"""

from __future__ import annotations

import numpy as np

from legged_density_planner.common.jit import B1, F1, F1C, F2, F2C, F3, boolean, float64, kernel, helper, types

NV = 18
GRAVITY = 9.81


@helper
def _cross(a, b):
    out = np.empty(3)
    out[0] = a[1] * b[2] - a[2] * b[1]
    out[1] = a[2] * b[0] - a[0] * b[2]
    out[2] = a[0] * b[1] - a[1] * b[0]
    return out


@helper
def _matvec3(R, v):
    out = np.empty(3)
    for i in range(3):
        out[i] = R[i, 0] * v[0] + R[i, 1] * v[1] + R[i, 2] * v[2]
    return out


@kernel(F1C(F1, F1, F1, F2, F2, float64, F2, F1, F2, F1, F1, F1))
def base_acceleration(x_ref, com, v_com, forces, feet, mass, R, base_ang_vel, Ig, attitude_error, base_pos, gains):
    """The desired classical acceleration (6,) of the base origin, world-aligned.

    Linear, of the CoM: sum f / m - g + kp (x_ref[0:3] - com) + kd (x_ref[6:9] / m - v_com).
    Angular: Ig^-1 (sum (p_i - com) x f_i - omega x Ig omega) + kp log(R_ref R^T)
    + kd (Ig^-1 L_ref - omega), omega = R w_base, ``attitude_error`` = log(R_ref R^T).
    The base origin's linear acceleration then differs from the CoM's by
    -a_ang x r - omega x (omega x r), r = com - base_pos.
    ``gains``: (kp_lin, kd_lin, kp_ang, kd_ang).
    """
    kp_lin, kd_lin, kp_ang, kd_ang = gains[0], gains[1], gains[2], gains[3]
    f_sum = np.zeros(3)
    torque = np.zeros(3)
    r = np.empty(3)
    for i in range(4):
        for j in range(3):
            f_sum[j] += forces[i, j]
            r[j] = feet[i, j] - com[j]
        t = _cross(r, forces[i])
        for j in range(3):
            torque[j] += t[j]
    a_lin = np.empty(3)
    for j in range(3):
        a_lin[j] = (f_sum[j] / mass + (-GRAVITY if j == 2 else 0.0)
                    + kp_lin * (x_ref[j] - com[j]) + kd_lin * (x_ref[6 + j] / mass - v_com[j]))
    omega = _matvec3(R, base_ang_vel)
    gyro = _cross(omega, _matvec3(Ig, omega))
    rhs = np.empty((3, 2))
    for j in range(3):
        rhs[j, 0] = x_ref[9 + j]
        rhs[j, 1] = torque[j] - gyro[j]
    out = np.empty(6)
    if not (np.all(np.isfinite(rhs)) and np.all(np.isfinite(Ig))):
        out[:] = np.nan        # as numpy's solve would give it: the QP then fails on it (LAPACK's would raise)
        return out
    sol = np.linalg.solve(np.ascontiguousarray(Ig), rhs)     # omega_ref, a_ang_ff
    for j in range(3):
        out[3 + j] = sol[j, 1] + kp_ang * attitude_error[j] + kd_ang * (sol[j, 0] - omega[j])
        r[j] = com[j] - base_pos[j]
    w_w_r = _cross(omega, _cross(omega, r))
    a_r = _cross(out[3:], r)
    for j in range(3):
        out[j] = a_lin[j] - a_r[j] - w_w_r[j]
    return out


@helper
def _add_task(H, g, A, b, w):
    """H[:NV, :NV] += w A^T A, g[:NV] -= w A^T b for a task A dv = b (A: rows x NV)."""
    rows = A.shape[0]
    for i in range(NV):
        s = 0.0
        for k in range(rows):
            s += A[k, i] * b[k]
        g[i] -= w * s
        for j in range(i, NV):
            s = 0.0
            for k in range(rows):
                s += A[k, i] * A[k, j]
            H[i, j] += w * s
            if j != i:
                H[j, i] += w * s


@kernel(types.Tuple((F2C, F1C))(F2, F1, F3, F2, F2, F1, B1, B1, F3, F1, F1, F1, F2, F1))
def qp_cost(J_base, rhs_base, Jf, drift_f, feet, v, stance, swing_active, swing_targets, q, dq, q_nominal,
            forces, weights):
    """(H, g) of 0.5 x^T H x + g^T x: the weighted tasks sum_i w_i |A_i x - b_i|^2 and w_reg |x|^2.

    Base: J_b dv = ``rhs_base`` (a_base - dJ_b v). Swing feet (``swing_active``):
    J_i dv = a_i - dJ_i v, a_i = a_des + kp (p_des - p_i) + kd (v_des - J_i v), with
    ``swing_targets[i]`` = (p_des, v_des, a_des). Posture: dv_j = kp (q_nom - q) - kd dq.
    Forces of the stance legs: f = ``forces``[leg].
    ``weights``: (w_base, w_swing, w_force, w_posture, w_reg, swing_kp, swing_kd, posture_kp, posture_kd).
    """
    w_base, w_swing, w_force, w_posture, w_reg = weights[0], weights[1], weights[2], weights[3], weights[4]
    swing_kp, swing_kd, posture_kp, posture_kd = weights[5], weights[6], weights[7], weights[8]
    nc = 0
    for i in range(4):
        if stance[i]:
            nc += 1
    n = NV + 3 * nc
    H = np.zeros((n, n))
    g = np.zeros(n)
    _add_task(H, g, J_base, rhs_base, w_base)
    b = np.empty(3)
    for i in range(4):
        if stance[i] or not swing_active[i]:
            continue
        for r in range(3):
            vel = 0.0
            for c in range(NV):
                vel += Jf[i, r, c] * v[c]
            a_i = (swing_targets[i, 2, r] + swing_kp * (swing_targets[i, 0, r] - feet[i, r])
                   + swing_kd * (swing_targets[i, 1, r] - vel))
            b[r] = a_i - drift_f[i, r]
        _add_task(H, g, Jf[i], b, w_swing)
    for j in range(6, NV):
        H[j, j] += w_posture
        g[j] -= w_posture * (posture_kp * (q_nominal[j - 6] - q[j - 6]) - posture_kd * dq[j - 6])
    k = NV
    for i in range(4):
        if stance[i]:
            for r in range(3):
                H[k, k] += w_force
                g[k] -= w_force * forces[i, r]
                k += 1
    for j in range(n):
        H[j, j] += w_reg
    return H, g


@kernel(types.Tuple((F2C, F1C, F2C, F1C, F1C))(F2, F1, F3, F2, B1, F1, F1, F1, F1, float64, boolean,
                                                 float64, float64, float64))
def qp_constraints(M, h, Jf, drift_f, stance, dq, effort, friction, damping, torque_margin, keep_friction_room,
                   mu, fz_min, fz_max):
    """(A, b, C, lo, hi) of the QP's constraints on x = (dv, f).

    Equalities: the floating-base rows M_b dv - J_cb^T f = -h_b (6), then the stance feet
    J_c dv = -dJ_c v (3 per stance leg). Inequalities: the torque rows
    -limit <= M_j dv + h_j - J_cj^T f <= limit (12), limit = margin effort, less the room
    for the friction feed-forward (friction + damping (|dq| + 1)) if ``keep_friction_room``;
    then per stance leg the friction pyramid |fx|, |fy| <= mu fz (4 rows, lower -1e20)
    and fz_min <= fz <= fz_max.
    """
    nc = 0
    for i in range(4):
        if stance[i]:
            nc += 1
    n = NV + 3 * nc
    A = np.zeros((6 + 3 * nc, n))
    b = np.zeros(6 + 3 * nc)
    C = np.zeros((12 + 5 * nc, n))
    lo = np.empty(12 + 5 * nc)
    hi = np.empty(12 + 5 * nc)
    for r in range(6):
        for c in range(NV):
            A[r, c] = M[r, c]
        b[r] = -h[r]
    for r in range(12):
        for c in range(NV):
            C[r, c] = M[6 + r, c]
        limit = torque_margin * effort[r]
        if keep_friction_room:
            limit = limit - friction[r] - damping[r] * (abs(dq[r]) + 1.0)
        lo[r] = -limit - h[6 + r]
        hi[r] = limit - h[6 + r]
    k = 0
    for i in range(4):
        if not stance[i]:
            continue
        col = NV + 3 * k
        for rr in range(3):
            row = 6 + 3 * k + rr
            for c in range(NV):
                A[row, c] = Jf[i, rr, c]
                # the stance foot's force in the base rows (-J_cb^T) and in the torque rows (-J_cj^T)
                if c < 6:
                    A[c, col + rr] = -Jf[i, rr, c]
                else:
                    C[c - 6, col + rr] = -Jf[i, rr, c]
            b[row] = -drift_f[i, rr]
        r0 = 12 + 5 * k
        C[r0, col], C[r0, col + 2] = 1.0, -mu
        C[r0 + 1, col], C[r0 + 1, col + 2] = -1.0, -mu
        C[r0 + 2, col + 1], C[r0 + 2, col + 2] = 1.0, -mu
        C[r0 + 3, col + 1], C[r0 + 3, col + 2] = -1.0, -mu
        C[r0 + 4, col + 2] = 1.0
        for rr in range(4):
            lo[r0 + rr] = -1e20
            hi[r0 + rr] = 0.0
        lo[r0 + 4], hi[r0 + 4] = fz_min, fz_max
        k += 1
    return A, b, C, lo, hi


@kernel(types.Tuple((F1C, F1C, F1C, F2C))(F2, F1, F3, B1, F1, F1, F1, float64, F1, F1, float64, boolean))
def torque_recovery(M, h, Jf, stance, x, q, dq, dt, friction, damping, friction_velocity, compensate_friction):
    """(tau, q*, qd*, forces (4, 3)) from the QP's x = (dv, f).

    tau = M_j dv + h_j - J_cj^T f (+ friction tanh(qd* / v_f) + damping qd* if
    ``compensate_friction``); qd* = dq + dv dt / 2 (the tick's mean velocity);
    q* = q + dq dt / 2 + dv dt^2 / 8 (the position at the tick's middle).
    """
    forces = np.zeros((4, 3))
    k = 0
    for i in range(4):
        if stance[i]:
            for r in range(3):
                forces[i, r] = x[NV + 3 * k + r]
            k += 1
    tau = np.empty(12)
    qd_des = np.empty(12)
    q_des = np.empty(12)
    for j in range(12):
        s = h[6 + j]
        for c in range(NV):
            s += M[6 + j, c] * x[c]
        for i in range(4):
            if stance[i]:
                for r in range(3):
                    s -= Jf[i, r, 6 + j] * forces[i, r]
        dv = x[6 + j]
        qd_des[j] = dq[j] + dv * (dt / 2)
        if compensate_friction:
            s += friction[j] * np.tanh(qd_des[j] / friction_velocity) + damping[j] * qd_des[j]
        tau[j] = s
        q_des[j] = q[j] + dq[j] * (dt / 2) + dv * (dt * dt / 8)
    return tau, q_des, qd_des, forces


F3C = float64[:, :, ::1]


@helper
def _quintic(s):
    return (10 * s**3 - 15 * s**4 + 6 * s**5, 30 * s**2 - 60 * s**3 + 30 * s**4,
            60 * s - 180 * s**2 + 120 * s**3)


@kernel(F3C(B1, F2, F2, F1, F1, F1, float64, float64, float64, float64))
def swing_targets(active, start, end, t0, t1, height, t, late_speed, xy_from, xy_to):
    """(p_des, v_des, a_des) (4, 3, 3) of each ``active`` leg's swing trajectory at ``t`` (zeros
    for the others), as ``SwingTrajectory.evaluate`` (common.interfaces) defines it: x and y on
    a min-jerk blend over the fraction [``xy_from``, ``xy_to``] of the swing, z a degree-6
    polynomial through the apex ``height`` above the higher end; past its touchdown time ``t1``
    a foot reaches down from the touchdown point at ``late_speed`` (leg_control.swing_target)."""
    out = np.zeros((start.shape[0], 3, 3))
    for i in range(start.shape[0]):
        if not active[i]:
            continue
        late = t > t1[i]
        te = t1[i] if late else t
        duration = max(t1[i] - t0[i], 1e-6)
        s = min(max((te - t0[i]) / duration, 0.0), 1.0)
        s_xy = min(max((s - xy_from) / (xy_to - xy_from), 0.0), 1.0)
        q_xy, dq_xy, ddq_xy = _quintic(s_xy)
        xy_duration = duration * (xy_to - xy_from)
        for r in range(2):
            d = end[i, r] - start[i, r]
            out[i, 0, r] = start[i, r] + d * q_xy
            out[i, 1, r] = d * dq_xy / xy_duration
            out[i, 2, r] = d * ddq_xy / xy_duration**2
        q, dq, ddq = _quintic(s)
        z0, z1 = start[i, 2], end[i, 2]
        mid = z0 + (z1 - z0) * 0.5
        c = (max(z0, z1) + height[i] - mid) / (0.5**3 * 0.5**3)
        bump = s**3 * (1 - s) ** 3
        dbump = 3 * s**2 * (1 - s) ** 3 - 3 * s**3 * (1 - s) ** 2
        ddbump = 6 * s * (1 - s) ** 3 - 18 * s**2 * (1 - s) ** 2 + 6 * s**3 * (1 - s)
        out[i, 0, 2] = z0 + (z1 - z0) * q + c * bump
        out[i, 1, 2] = ((z1 - z0) * dq + c * dbump) / duration
        out[i, 2, 2] = ((z1 - z0) * ddq + c * ddbump) / duration**2
        if late:
            out[i, 0, 2] -= late_speed * (t - t1[i])
            for r in range(3):
                out[i, 1, r] = 0.0
                out[i, 2, r] = 0.0
            out[i, 1, 2] = -late_speed
    return out


KERNELS = (base_acceleration, qp_cost, qp_constraints, torque_recovery, swing_targets)
