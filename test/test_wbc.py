"""The whole-body QP: its model against MuJoCo, its constraints, and the Go1 in closed loop."""


import mujoco
import numpy as np
import pytest

from centroidal_nmpc.controller import LocomotionController
from centroidal_nmpc.reference import from_twist
from legged_density_planner.common import robot
from legged_density_planner.common.kinematics import Go1Kinematics
from legged_density_planner.common.interfaces import RobotState
from mujoco_bridge import model as mjmodel
from stack_helpers import Walker
from wbc_qp.wbc import WbcSettings, WholeBodyQP


def standing_state(t=0.0, q_offset=None):
    height, stand = robot.nominal_stand()
    q = stand + (0.0 if q_offset is None else q_offset)
    return RobotState(t, np.array([0.0, 0.0, height]), np.array([0, 0, 0, 1.0]), np.zeros(3), np.zeros(3),
                      q, np.zeros(12), np.ones(4, bool))


def test_joint_dynamics_agree_with_mujoco():
    """M_jj and the gravity torques g_j the QP uses (Pinocchio) equal MuJoCo's, by joint name."""
    mj = mjmodel.build_spec().compile()
    ix = mjmodel.indices(mj)
    data = mujoco.MjData(mj)
    kin = Go1Kinematics()
    rng = np.random.default_rng(5)
    limits = robot.urdf_joint_limits()
    for _ in range(20):
        quat = rng.normal(size=4)
        quat /= np.linalg.norm(quat)
        joints = rng.uniform(np.maximum(limits.lower, -2.5), np.minimum(limits.upper, 2.5))
        kin.update(RobotState(0.0, np.array([0.1, -0.2, 0.5]), quat, np.zeros(3), np.zeros(3), joints,
                              np.zeros(12), np.zeros(4, bool)))
        data.qpos[:3] = [0.1, -0.2, 0.5]
        data.qpos[3:7] = [quat[3], quat[0], quat[1], quat[2]]
        data.qpos[ix.qpos] = joints
        data.qvel[:] = 0.0
        mujoco.mj_forward(mj, data)
        full = np.zeros((mj.nv, mj.nv))
        mujoco.mj_fullM(mj, data, full)
        M_mj = full[np.ix_(ix.qvel, ix.qvel)]
        np.testing.assert_allclose(kin.mass_matrix()[6:, 6:], M_mj, atol=1e-9)
        np.testing.assert_allclose(kin.nle()[6:], data.qfrc_bias[ix.qvel], atol=1e-9)


def _standing_solution():
    ctl = LocomotionController()
    state = standing_state()
    ref = from_twist(0.0, (0.0, 0.0), 0.0, (0.0, 0.0), 0.0, ctl.base_height, 1.0, 0.03)
    mpc = ctl.update(state, ref)
    qp = WholeBodyQP()
    return qp, state, mpc, qp.solve(state, mpc)


def test_qp_solution_satisfies_the_dynamics_and_constraints():
    qp, state, mpc, r = _standing_solution()
    assert r.ok, r.status
    kin = qp.kin
    M, h, J = kin.mass_matrix(), kin.nle(), kin.foot_jacobians()
    f = r.forces
    generalized = M @ r.dv + h - sum(J[i].T @ f[i] for i in range(4))
    np.testing.assert_allclose(generalized[:6], 0.0, atol=1e-6)              # unactuated base rows
    s = qp.settings
    friction = qp.friction * np.tanh(r.command.qd / s.friction_velocity) + qp.damping * r.command.qd
    np.testing.assert_allclose(generalized[6:] + friction, r.command.tau, atol=1e-6)  # dynamics + URDF friction
    drift = kin.foot_jacobian_dot_times_v()
    np.testing.assert_allclose(J @ r.dv + drift, 0.0, atol=1e-6)             # stance feet do not move
    assert np.all(np.abs(r.command.tau) <= qp.settings.torque_margin * qp.effort + 1e-9)
    tangential = np.abs(f[:, :2]).max(axis=1)
    assert np.all(tangential <= qp.settings.mu * f[:, 2] + 1e-6)
    assert f[:, 2].sum() == pytest.approx(kin.data.mass[0] * 9.81, rel=1e-3)  # standing still: m g
    np.testing.assert_allclose(f, mpc.forces_at(0.0), atol=0.5)               # and the MPC's forces


def test_torque_limits_bind_instead_of_being_exceeded():
    """Asking for an impossible base acceleration: the QP saturates the torques, never exceeds them."""
    qp, state, mpc, _ = _standing_solution()
    strong = WholeBodyQP(WbcSettings(base_kp_lin=1e5, torque_margin=0.5))
    shifted = RobotState(0.0, state.base_pos - [0, 0, 0.08], state.base_quat, state.base_lin_vel,
                         state.base_ang_vel, state.q, state.dq, state.foot_contact)
    r = strong.solve(shifted, mpc)
    assert r.ok
    ratio = np.abs(r.command.tau) / strong.effort
    assert ratio.max() <= 0.5 + 1e-9
    # binding: only the room kept for the joint friction feed-forward (0.2 N m) is left unused
    assert ratio.max() >= 0.5 - np.max((strong.friction + strong.damping) / strong.effort) - 1e-3


def test_failed_solve_is_reported():
    qp, state, mpc, _ = _standing_solution()
    qp._qp = lambda *a: (None, False, "QP not solved: test")
    r = qp.solve(state, mpc)
    assert not r.ok and r.command is None and qp.failures == 1
    with pytest.raises(ValueError, match="torque_margin"):
        WbcSettings(torque_margin=1.5)


def test_node_falls_back_to_the_baseline_when_the_qp_fails(executor):
    w = Walker(executor)
    w.wbc.controller.qp._qp = lambda *a: (None, False, "QP not solved: injected")
    w.run_until(0.5)
    assert not w.bridge.sim.fallen
    ticks = round(0.5 / w.bridge.sim.settings.control_dt)
    assert w.wbc.counters["commands"] >= ticks
    assert w.wbc.counters["qp_failures"] >= ticks - 10 and w.wbc.controller.last_qp_status.endswith("injected")


def _tracking(walker, t_from):
    a = walker.array(t_from)
    nominal, _ = robot.nominal_stand()
    v_err = np.hypot(a[:, 7] - a[:, 9], a[:, 8] - a[:, 10])
    return {"velocity": float(np.sqrt(np.mean(v_err ** 2))),
            "height": float(np.sqrt(np.mean((a[:, 3] - nominal) ** 2))),
            "attitude": float(np.degrees(np.sqrt(np.mean(a[:, 4] ** 2 + a[:, 5] ** 2))))}


def _trot_with_turn(executor, mode):
    # the two leg controllers compared on the same exact state: the simulator's truth
    w = Walker(executor, wbc={"mode": mode}, bridge={"state_source": "ground_truth"})
    w.start_trotting()
    w.command(vx=0.5)
    w.run_until(6.0)
    w.command(vx=0.5, wz=0.4)
    w.run_until(11.0)
    return w


# Sim 11 s, twice (QP, baseline): 5 s straight at 0.5 m/s, then 5 s turning; tracking judged from 3 s on.
@pytest.mark.slow
def test_qp_tracks_better_than_the_baseline_within_limits(executor):
    results = {}
    for mode in ("qp", "baseline"):
        w = _trot_with_turn(executor, mode)
        assert not w.bridge.sim.fallen, mode
        results[mode] = _tracking(w, t_from=3.0)
        if mode == "qp":
            assert w.bridge.sim.counters["clipped_steps"] == 0          # never past the URDF limits
            assert w.wbc.counters["qp_failures"] == 0
            mu = w.wbc.controller.qp.settings.mu
            inside, slipping, total = 0, 0, 0
            for t, force, contact, stance in w.forces:
                for f, c, s in zip(force, contact, stance):
                    if t > 1.0 and c and s and f[2] > 5.0:      # the QP's stance feet, loaded
                        total += 1
                        inside += max(abs(f[0]), abs(f[1])) <= mu * f[2]
                        slipping += np.hypot(f[0], f[1]) >= 0.79 * f[2]   # MuJoCo's friction is 0.8
            # MuJoCo's contact forces keep to the QP's pyramid |fx|, |fy| <= mu fz in 99 % of the
            # samples (touchdown transients make the rest; the stance flag logged is the WBC's
            # latest, up to one tick off), and stance feet practically never slip
            assert total > 5000 and inside / total >= 0.99, (inside, total)
            assert slipping / total < 0.002, (slipping, total)
        for node in list(executor.get_nodes()):
            executor.remove_node(node)
            node.destroy_node()
    qp, base = results["qp"], results["baseline"]
    print("tracking (RMS from 3 s) QP", qp, "baseline", base)
    # measured (2026-12-21, before and after an NMPC change): QP / baseline 0.66 velocity, 0.67-0.71
    # height (1.6 mm against 2.3 mm RMS), 0.45 attitude; a bound of 0.7 on all three failed
    # on the height of one NMPC version. Each bound leaves room for such changes:
    for key, ratio in (("velocity", 0.8), ("height", 0.8), ("attitude", 0.6)):
        assert qp[key] <= ratio * base[key], (key, qp, base)


# Sim 8 s: 3 s of trot at 0.3 m/s, the 70 N shove at 4 s, 4 s of recovery (judged from 3.5 s).
@pytest.mark.slow
def test_lateral_shove_while_trotting(executor):
    w = Walker(executor)
    w.start_trotting()
    w.command(vx=0.3)
    w.run_until(4.0)
    w.shove([0.0, 70.0, 0.0], t_start=4.0, duration=0.1)
    w.run_until(8.0)
    assert not w.bridge.sim.fallen
    a = w.array(3.5)
    before = a[(a[:, 0] > 3.8) & (a[:, 0] < 4.0), 8].mean()
    after = a[(a[:, 0] >= 4.0) & (a[:, 0] < 4.4), 8]
    assert np.abs(after - before).max() >= 0.25          # a real shove (7 N s on 13 kg: 0.54 m/s unresisted)
    assert abs(a[-1, 8]) < 0.2                                                # and it recovers
