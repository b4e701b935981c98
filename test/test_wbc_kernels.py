"""The WBC's numba kernels against the numpy expressions they replaced (written out here), to 1e-12,
on Pinocchio's terms of random Go1 states and random stance sets."""


import numpy as np
import pinocchio as pin

from legged_density_planner.common import robot
from legged_density_planner.common.interfaces import RobotState
from legged_density_planner.common.kinematics import Go1Kinematics
from legged_density_planner.common.rotations import cross, quat_to_matrix
from wbc_qp import kernels

NV = 18
TOL = 1e-12


def _cases(n=12, seed=3):
    """(kin, state, rng) for random base poses, joint angles, velocities and contact sets."""
    rng = np.random.default_rng(seed)
    kin = Go1Kinematics()
    _, stand = robot.nominal_stand()
    for k in range(n):
        quat = rng.normal(size=4)
        quat /= np.linalg.norm(quat)
        contact = rng.random(4) < 0.6 if k else np.ones(4, bool)
        state = RobotState(0.1 * k, rng.normal(size=3) * 0.3 + [0, 0, 0.3], quat, rng.normal(size=3),
                           rng.normal(size=3) * 2, stand + rng.normal(size=12) * 0.3, rng.normal(size=12) * 3,
                           contact)
        kin.update(state)
        yield kin, state, rng


def _terms(kin):
    return (kin.mass_matrix(), kin.nle(), kin.foot_jacobians(), kin.foot_jacobian_dot_times_v(),
            kin.foot_positions())


def close_to_1e12(actual, expected):
    """Equal shapes, and every entry within TOL times the largest entry (at least 1) of ``expected``."""
    actual, expected = np.asarray(actual), np.asarray(expected)
    assert actual.shape == expected.shape
    scale = max(1.0, float(np.max(np.abs(expected))))
    np.testing.assert_allclose(actual, expected, rtol=0, atol=TOL * scale)


def test_base_acceleration_is_the_numpy_expression():
    for kin, state, rng in _cases():
        mass = kin.data.mass[0]
        x_ref = rng.normal(size=12) + np.r_[kin.com(), np.zeros(9)]
        forces = rng.normal(size=(4, 3)) * 30 + [0, 0, 30]
        feet = kin.foot_positions()
        gains = np.array([40.0, 8.0, 300.0, 25.0])
        R = quat_to_matrix(state.base_quat)
        err = rng.normal(size=3) * 0.1
        com, v_com, Ig = kin.com(), kin.centroidal_momentum()[0:3] / mass, kin.data.Ig.inertia
        # the numpy of WholeBodyQP._base_task before the kernel
        a_ff = forces.sum(axis=0) / mass + np.array([0.0, 0.0, -9.81])
        a_lin = a_ff + gains[0] * (x_ref[0:3] - com) + gains[1] * (x_ref[6:9] / mass - v_com)
        omega = R @ state.base_ang_vel
        torque = cross(feet - com, forces).sum(axis=0)
        omega_ref, a_ang_ff = np.linalg.solve(Ig, np.column_stack([x_ref[9:12], torque - cross(omega, Ig @ omega)])).T
        a_ang = a_ang_ff + gains[2] * err + gains[3] * (omega_ref - omega)
        r = com - state.base_pos
        expected = np.concatenate([a_lin - cross(a_ang, r) - cross(omega, cross(omega, r)), a_ang])
        actual = kernels.base_acceleration(x_ref, com, v_com, forces, feet, mass, R, state.base_ang_vel, Ig, err,
                                           state.base_pos, gains)
        close_to_1e12(actual, expected)


def _task(H, g, A, b, w):
    H[:NV, :NV] += w * A.T @ A
    g[:NV] -= w * A.T @ b


def test_qp_cost_is_the_numpy_expression():
    for kin, state, rng in _cases():
        M, h, Jf, drift_f, feet = _terms(kin)
        stance = state.foot_contact.copy()
        swing_active = ~stance & (rng.random(4) < 0.8)
        targets = rng.normal(size=(4, 3, 3))
        J_base = pin.getFrameJacobian(kin.model, kin.data, kin.model.getFrameId(robot.BASE_LINK),
                                      pin.LOCAL_WORLD_ALIGNED)
        rhs_base = rng.normal(size=6)
        forces = rng.normal(size=(4, 3)) * 40
        q_nom = robot.nominal_stand()[1]
        w = np.array([1.0, 100.0, 0.01, 1e-4, 1e-6, 350.0, 37.0, 20.0, 4.0])
        # the numpy of WholeBodyQP._cost before the kernel
        legs = np.flatnonzero(stance)
        n = NV + 3 * len(legs)
        H, g = np.zeros((n, n)), np.zeros(n)
        _task(H, g, J_base, rhs_base, w[0])
        feet_vel = Jf @ kin.v
        for i in np.flatnonzero(swing_active):
            p_des, v_des, a_des = targets[i]
            a_i = a_des + w[5] * (p_des - feet[i]) + w[6] * (v_des - feet_vel[i])
            _task(H, g, Jf[i], a_i - drift_f[i], w[1])
        H[np.arange(6, NV), np.arange(6, NV)] += w[3]
        g[6:NV] -= w[3] * (w[7] * (q_nom - state.q) - w[8] * state.dq)
        H[np.arange(NV, n), np.arange(NV, n)] += w[2]
        g[NV:] -= w[2] * forces[legs].ravel()
        H[np.arange(n), np.arange(n)] += w[4]
        H_k, g_k = kernels.qp_cost(J_base, rhs_base, Jf, drift_f, feet, np.asarray(kin.v), stance, swing_active,
                                   targets, state.q, state.dq, np.array(q_nom), forces, w)
        close_to_1e12(H_k, H)
        close_to_1e12(g_k, g)


def test_qp_constraints_are_the_numpy_rows():
    limits = robot.urdf_joint_limits()
    effort, friction, damping = (np.array(a, float) for a in (limits.effort, limits.friction, limits.damping))
    mu, fz_min, fz_max, margin = 0.5, 1.0, 160.0, 0.9
    for kin, state, _ in _cases():
        M, h, Jf, drift_f, _ = _terms(kin)
        stance = state.foot_contact
        legs = np.flatnonzero(stance)
        nc = len(legs)
        Jc = Jf[legs].reshape(3 * nc, NV)
        for room in (True, False):
            # the numpy of floating_base_rows, stance_contact_rows, torque_limit_rows, friction_rows
            A_c = np.zeros((3 * nc, NV + 3 * nc))
            A_c[:, :NV] = Jc
            A = np.vstack([np.hstack([M[0:6], -Jc[:, 0:6].T]), A_c])
            b = np.concatenate([-h[0:6], -drift_f[legs].ravel()])
            limit = margin * effort - (friction + damping * (np.abs(state.dq) + 1.0) if room else 0.0)
            C_f = np.zeros((5 * nc, NV + 3 * nc))
            lo_f, hi_f = np.full(5 * nc, -1e20), np.zeros(5 * nc)
            for j in range(nc):
                r, c = 5 * j, NV + 3 * j
                C_f[r:r + 4, c:c + 3] = [[1, 0, -mu], [-1, 0, -mu], [0, 1, -mu], [0, -1, -mu]]
                C_f[r + 4, c + 2] = 1.0
                lo_f[r + 4], hi_f[r + 4] = fz_min, fz_max
            C = np.vstack([np.hstack([M[6:], -Jc[:, 6:].T]), C_f])
            lo = np.concatenate([-limit - h[6:], lo_f])
            hi = np.concatenate([limit - h[6:], hi_f])
            got = kernels.qp_constraints(M, h, Jf, drift_f, stance, state.dq, effort, friction, damping, margin,
                                         room, mu, fz_min, fz_max)
            for actual, expected in zip(got, (A, b, C, lo, hi)):
                close_to_1e12(actual, expected)


def test_torque_recovery_is_the_numpy_expression():
    limits = robot.urdf_joint_limits()
    friction, damping = np.array(limits.friction, float), np.array(limits.damping, float)
    dt, v_f = 0.002, 0.05
    for kin, state, rng in _cases():
        M, h, Jf, _, _ = _terms(kin)
        stance = state.foot_contact
        legs = np.flatnonzero(stance)
        x = rng.normal(size=NV + 3 * len(legs)) * 10
        Jc = Jf[legs].reshape(3 * len(legs), NV)
        for compensate in (True, False):
            # the numpy of WholeBodyQP._torque_recovery before the kernel
            dv, f = x[:NV], x[NV:]
            forces = np.zeros((4, 3))
            forces[legs] = f.reshape(-1, 3)
            qd_des = state.dq + dv[6:] * (dt / 2)
            tau = M[6:] @ dv + h[6:] - Jc[:, 6:].T @ f
            if compensate:
                tau = tau + friction * np.tanh(qd_des / v_f) + damping * qd_des
            q_des = state.q + state.dq * (dt / 2) + dv[6:] * (dt * dt / 8)
            got = kernels.torque_recovery(M, h, Jf, stance, x, state.q, state.dq, dt, friction, damping, v_f,
                                          compensate)
            for actual, expected in zip(got, (tau, q_des, qd_des, forces)):
                close_to_1e12(actual, expected)


def test_non_finite_input_gives_non_finite_output_instead_of_an_exception():
    """A poisoned MPC force reaches the QP as nan (which then fails and is reported), as in numpy."""
    kin, state, _ = next(_cases(1))
    forces = np.full((4, 3), np.nan)
    a = kernels.base_acceleration(np.zeros(12), kin.com(), np.zeros(3), forces, kin.foot_positions(),
                                  kin.data.mass[0], np.eye(3), np.zeros(3), kin.data.Ig.inertia, np.zeros(3),
                                  np.zeros(3), np.ones(4))
    assert a.shape == (6,) and np.all(np.isnan(a))


def test_swing_targets_are_the_swing_trajectories_evaluation():
    """kernels.swing_targets against SwingTrajectory.evaluate and leg_control.swing_target (its
    late reach-down) on random swings, before liftoff, during the swing and late; inactive legs 0."""
    from legged_density_planner.common.interfaces import XY_WINDOW, SwingTrajectory
    from wbc_qp.leg_control import swing_target

    rng = np.random.default_rng(11)
    for _ in range(40):
        trajs = [SwingTrajectory(rng.normal(size=3) * 0.3, rng.normal(size=3) * 0.3, t0, t0 + rng.uniform(0.05, 0.4),
                                 rng.uniform(0.02, 0.12)) for t0 in rng.uniform(0.0, 1.0, 4)]
        active = rng.random(4) < 0.7
        arrays = [np.array([getattr(tr, name) for tr in trajs], float) for name in ("start", "end", "t0", "t1", "height")]
        for t in (trajs[0].t0 - 0.1, *rng.uniform(0.0, 1.6, 6), trajs[1].t1, trajs[2].t1 + 0.05):
            got = kernels.swing_targets(active, *arrays, float(t), 0.3, *XY_WINDOW)
            for i in range(4):
                expected = np.array(swing_target(trajs[i], t, 0.3)) if active[i] else np.zeros((3, 3))
                close_to_1e12(got[i], expected)
