"""Centroidal model, NMPC, gait schedule, FSM, footholds and swing (cores, no ROS)."""

import math
from dataclasses import replace as dataclasses_replace

import numpy as np
import pinocchio as pin
import pytest

from centroidal_nmpc import gait as gaits
from centroidal_nmpc.model import NX, centroidal_state, from_pinocchio
from legged_density_planner.common.rotations import matrix_to_rpy, rpy_to_matrix, skew
from centroidal_nmpc.mpc import CentroidalNMPC, MpcProblem, MpcSettings, gravity_forces
from centroidal_nmpc.reference import TwistIntegrator, from_twist, slew
from legged_density_planner.common.interfaces import BaseReference
from centroidal_nmpc.swing import raibert_foothold, swing_apex
from legged_density_planner.common.interfaces import SwingTrajectory
from legged_density_planner.common import robot
from legged_density_planner.common.kinematics import Go1Kinematics
from legged_density_planner.common.interfaces import RobotState


@pytest.fixture(scope="module")
def model():
    return from_pinocchio()


def standing_state():
    height, stand = robot.nominal_stand()
    return RobotState(0.0, np.array([0.0, 0.0, height]), np.array([0, 0, 0, 1.0]), np.zeros(3), np.zeros(3),
                      stand, np.zeros(12), np.ones(4, bool))


def test_model_comes_from_pinocchio(model):
    assert model.mass == pytest.approx(robot.total_mass(), abs=1e-9)
    pmodel = robot.pinocchio_model()
    data = pmodel.createData()
    _, stand = robot.nominal_stand()
    q = robot.pin_q([0, 0, 0], [0, 0, 0, 1], stand)
    pin.ccrba(pmodel, data, q, np.zeros(pmodel.nv))
    np.testing.assert_allclose(model.inertia_body, data.Ig.inertia)
    assert np.all(np.linalg.eigvalsh(model.inertia_body) > 0)


def test_linearisation_equals_finite_differences(model):
    rng = np.random.default_rng(3)
    eps = 1e-6
    for _ in range(20):
        x = rng.normal(size=NX)
        x[3:6] = rng.uniform(-0.6, 0.6, 3)
        u = rng.normal(scale=30.0, size=12)
        feet = rng.normal(scale=0.3, size=(4, 3))
        A, B = model.jacobians(x, u, feet)
        A_fd = np.column_stack([(model.dynamics(x + eps * e, u, feet) - model.dynamics(x - eps * e, u, feet))
                                / (2 * eps) for e in np.eye(NX)])
        B_fd = np.column_stack([(model.dynamics(x, u + eps * e, feet) - model.dynamics(x, u - eps * e, feet))
                                / (2 * eps) for e in np.eye(12)])
        np.testing.assert_allclose(A, A_fd, atol=1e-6 * max(1.0, np.abs(A).max()))
        np.testing.assert_allclose(B, B_fd, atol=1e-6)


def test_zero_forces_fall_with_gravity(model):
    x = np.zeros(NX)
    x[2] = 1.0
    dt, n = 0.01, 50
    for _ in range(n):
        x = model.step(x, np.zeros(12), np.zeros((4, 3)), dt)
    t = n * dt
    # explicit Euler of a free fall: z = z0 - g dt^2 n (n - 1) / 2, v = -g t
    assert x[8] / model.mass == pytest.approx(-9.81 * t)
    assert x[2] == pytest.approx(1.0 - 9.81 * dt * dt * n * (n - 1) / 2)
    np.testing.assert_allclose(x[3:6], 0.0)
    np.testing.assert_allclose(x[9:12], 0.0)


def test_euler_angles_round_trip():
    rng = np.random.default_rng(0)
    for _ in range(50):
        rpy = rng.uniform([-1, -1.4, -3], [1, 1.4, 3])
        np.testing.assert_allclose(matrix_to_rpy(rpy_to_matrix(rpy)), rpy, atol=1e-12)


def _standing_problem(model, settings, contacts=None):
    kin = Go1Kinematics()
    kin.update(standing_state())
    x0 = centroidal_state(kin)
    n = settings.nodes
    contacts = np.ones((n, 4), bool) if contacts is None else contacts
    return MpcProblem(x0, np.tile(x0, (n + 1, 1)), np.tile(kin.foot_positions(), (n, 1, 1)), contacts)


def test_standing_forces_sum_to_weight(model):
    settings = MpcSettings()
    mpc = CentroidalNMPC(model, settings)
    problem = _standing_problem(model, settings)
    for _ in range(3):
        sol = mpc.solve(problem)
        assert sol.ok, sol.status
    f = sol.forces.reshape(-1, 4, 3)
    np.testing.assert_allclose(f.sum(axis=1)[:, 2], model.mass * model.gravity, rtol=1e-3)
    np.testing.assert_allclose(f.sum(axis=1)[:, :2], 0.0, atol=0.05)
    # the prediction stays where it is
    np.testing.assert_allclose(sol.states[-1, 0:3], problem.x0[0:3], atol=1e-3)


@pytest.mark.parametrize("form", ["sparse", "condensed"])
def test_constraints_hold_while_trotting(model, form):
    settings = MpcSettings(qp_form=form)
    mpc = CentroidalNMPC(model, settings)
    n = settings.nodes
    phase = (np.arange(n) // 8) % 2 == 0
    contacts = np.column_stack([phase, ~phase, ~phase, phase])
    problem = _standing_problem(model, settings, contacts)
    sol = mpc.solve(problem)
    assert sol.ok
    f = sol.forces.reshape(n, 4, 3)
    assert np.all(f[~contacts] == 0.0)                               # no force on swinging feet
    fz = f[..., 2]
    assert np.all(fz[contacts] >= -1e-4) and np.all(fz <= settings.fz_max + 1e-4)
    tangential = np.abs(f[..., :2]).max(axis=-1)
    assert np.all(tangential <= settings.mu * fz + 1e-4)              # friction pyramid


@pytest.mark.parametrize("form", ["sparse", "condensed"])
def test_failed_qp_keeps_the_shifted_solution_and_counts(model, monkeypatch, form):
    settings = MpcSettings(max_consecutive_failures=2, qp_form=form)
    mpc = CentroidalNMPC(model, settings)
    problem = _standing_problem(model, settings)
    good = mpc.solve(problem)
    failing = lambda *a: (None, False, "QP not solved: test", 0)  # noqa: E731
    monkeypatch.setattr(mpc, "_solve_qp", failing)
    monkeypatch.setattr(mpc, "_solve_sparse_qp", failing)
    bad = mpc.solve(problem)
    assert not bad.ok and mpc.failures_total == 1 and not bad.request_stand
    np.testing.assert_allclose(bad.forces[:-1], good.forces[1:])
    assert mpc.solve(problem).request_stand


def test_the_warm_start_shifts_by_the_nodes_elapsed(model):
    """The previous solution is shifted by the nodes elapsed since its stamp (rounded): none a
    third of a node later (100 Hz over 0.03 s nodes), one a node later, two at 2.2 nodes (a late
    update), all of them and no more past the horizon; one without stamps, as before."""
    settings = MpcSettings()
    mpc = CentroidalNMPC(model, settings)
    n, dt = settings.nodes, settings.dt
    problem = _standing_problem(model, settings)
    grav = np.zeros((n, 12))
    mpc.ws.U = np.arange(n, dtype=float)[:, None] + np.ones((n, 12))        # node k carries k + 1
    mpc.ws.stamp = 1.0
    first = lambda U: U[:, 0]                                                  # noqa: E731
    for stamp, shift in ((1.0 + dt / 3, 0), (1.0 + dt, 1), (1.0 + 2.2 * dt, 2), (1.0 + 3 * n * dt, n), (None, 1)):
        guess = first(mpc.initial_guess(problem, grav, stamp))
        expected = np.minimum(np.arange(n) + shift, n - 1) + 1.0
        np.testing.assert_array_equal(guess, expected, err_msg=f"stamp {stamp}")
    mpc.solve(problem, stamp=2.0)
    assert mpc.ws.stamp == 2.0


def test_sparse_and_condensed_forms_solve_the_same_qp(model):
    n = MpcSettings().nodes
    phase = (np.arange(n) // 8) % 2 == 0
    contacts = np.column_stack([phase, ~phase, ~phase, phase])
    forces = {}
    for form in ("sparse", "condensed"):
        settings = MpcSettings(qp_form=form, qp_eps_abs=1e-9)
        sol = CentroidalNMPC(model, settings).solve(_standing_problem(model, settings, contacts))
        assert sol.ok, (form, sol.status)
        forces[form] = sol.forces
    np.testing.assert_allclose(forces["sparse"], forces["condensed"], atol=1e-3)


def _moving_trot_problem(model, settings, speed=0.5):
    """A trot (diagonal pairs swapping every 8 nodes) under a reference moving at ``speed`` m/s."""
    n, dt = settings.nodes, settings.dt
    phase = (np.arange(n) // 8) % 2 == 0
    standing = _standing_problem(model, settings, np.column_stack([phase, ~phase, ~phase, phase]))
    x_ref = standing.x_ref.copy()
    x_ref[:, 0] += speed * dt * np.arange(n + 1)
    x_ref[:, 6] = model.mass * speed
    return MpcProblem(standing.x0, x_ref, standing.feet, standing.contacts)


def test_the_sparse_form_linearises_about_the_previous_states_and_converges_to_the_same_optimum(model):
    """Multiple shooting: after its first update the sparse form linearises about its previous
    solution's states, shifted with the inputs and from the measured x0 (kept states where the
    previous horizon reaches, then the model's rollout from its last one). The point differs
    from the condensed form's rollout, and yet both SQPs, iterated, reach the same optimum of
    the nonlinear problem (the dynamics are met at the end: no defects left)."""
    settings = MpcSettings(sqp_iterations=8, qp_eps_abs=1e-9)
    problem = _moving_trot_problem(model, settings)
    forces, states = {}, {}
    for form in ("sparse", "condensed"):
        mpc = CentroidalNMPC(model, dataclasses_replace(settings, qp_form=form))
        for _ in range(2):           # the second one from the first's solution, the same nodes
            sol = mpc.solve(problem, stamp=0.0)
            assert sol.ok, (form, sol.status)
        forces[form], states[form] = sol.forces, sol.states
    np.testing.assert_allclose(forces["sparse"], forces["condensed"], atol=1e-3 * model.mass * model.gravity)
    np.testing.assert_allclose(states["sparse"], states["condensed"], atol=1e-4)
    mpc = CentroidalNMPC(model, dataclasses_replace(settings, qp_form="sparse"))
    mpc.solve(problem, stamp=0.0)
    X = mpc.ws.X
    np.testing.assert_allclose(X, mpc.rollout(problem.x0, mpc.ws.U, problem.feet), atol=1e-6)   # no gaps left
    # shifted by the nodes elapsed, from x0, and continued by the model past the kept ones
    n, dt = settings.nodes, settings.dt
    x0 = problem.x0 + 0.01
    moved = MpcProblem(x0, problem.x_ref, problem.feet, problem.contacts)
    U = mpc.initial_guess(moved, np.zeros((n, 12)), 2 * dt)
    point = mpc.initial_states(moved, U, stamp=2 * dt)
    np.testing.assert_array_equal(point[0], x0)
    np.testing.assert_array_equal(point[1:n - 1], X[3:])
    np.testing.assert_allclose(point[n - 2:], mpc.rollout(X[-1], U[n - 2:], problem.feet[n - 2:]), atol=1e-12)


def test_bad_problem_is_refused(model):
    settings = MpcSettings()
    mpc = CentroidalNMPC(model, settings)
    problem = _standing_problem(model, settings)
    x0 = problem.x0.copy()
    x0[4] = math.nan
    with pytest.raises(ValueError, match="x0"):
        mpc.solve(MpcProblem(x0, problem.x_ref, problem.feet, problem.contacts))
    with pytest.raises(ValueError, match="feet"):
        mpc.solve(MpcProblem(problem.x0, problem.x_ref, problem.feet[:3], problem.contacts))
    with pytest.raises(ValueError, match="dt"):
        MpcSettings(dt=0.0)


def test_trot_schedule_and_transitions():
    sched = gaits.GaitSchedule()
    assert sched.contact(0.3).all()
    start = sched.switch_to(gaits.make_gait("trot", 0.48, 0.5), 1.0)
    assert start == 1.0
    c = sched.contact(1.1)
    assert list(c) == [False, True, True, False]        # FL + RR swing first
    assert list(sched.contact(1.3)) == [True, False, False, True]
    np.testing.assert_allclose(sched.swing_window(0, 1.1), (1.0, 1.24))
    table = sched.contact_table(1.0, 0.03, 16)
    assert (table.sum(axis=1) == 2).all()
    # trot -> stand only once the swinging pair has landed
    stop = sched.switch_to(gaits.STAND, 1.3)
    assert stop == pytest.approx(1.48)
    assert not sched.contact(1.4).all() and sched.contact(1.5).all() and sched.contact(5.0).all()


def _schedules(rng, count):
    """Random schedules of trot and stand segments (two periods) switched at random times."""
    for _ in range(count):
        sched, t = gaits.GaitSchedule(), 0.0
        for _ in range(rng.integers(1, 5)):
            t += rng.uniform(0.0, 1.0)
            sched.switch_to(gaits.make_gait(str(rng.choice(["trot", "stand"])), rng.choice([0.4, 0.48]), 0.5), t)
        yield sched, t


def test_next_liftoff_and_contact_table_match_the_schedule_sampled_densely():
    """The closed forms against :meth:`GaitSchedule.contact` itself: the first 1 ms sample after
    the liftoff found swings and the one before it stands (none within the horizon: every
    sample after a stance sample stands too); the table is contact() at each node's midpoint."""
    rng = np.random.default_rng(5)
    step, horizon = 0.001, 0.51
    for sched, end in _schedules(rng, 60):
        for _ in range(10):
            t, leg = rng.uniform(0.0, end + 1.0), int(rng.integers(4))
            lift = sched.next_liftoff(leg, t, horizon)
            samples = np.arange(t, t + horizon + 1e-9, step)
            contact = np.array([sched.contact(x)[leg] for x in samples])
            lifts = np.flatnonzero(contact[:-1] & ~contact[1:])         # stance sample, then swing
            if math.isinf(lift):
                assert lifts.size == 0 or samples[lifts[0] + 1] > t + horizon - step, (t, leg)
            else:
                assert t - 1e-12 < lift <= t + horizon
                assert sched.contact(lift - 1e-6)[leg] and not sched.contact(lift + 1e-6)[leg], (t, leg, lift)
                assert lifts.size and samples[lifts[0]] <= lift + 1e-9 <= samples[lifts[0] + 1] + 1e-9, (t, leg)
            table = sched.contact_table(t, 0.03, 17)
            assert (table == np.array([sched.contact(t + (k + 0.5) * 0.03) for k in range(17)])).all()


def test_next_liftoff_at_an_update_that_falls_on_a_liftoff():
    """An update a hair before a liftoff (the leg stands, as contact() says) plans that liftoff,
    not the next one: the trot's 0.24 s half period is 8 updates of 0.03 s, so every eighth
    update falls on a liftoff, and a last-bit difference in its time (a replay's stamp) must not
    move the planned swing by a period. At the liftoff itself the leg swings: the next period's."""
    sched = gaits.GaitSchedule()
    sched.switch_to(gaits.make_gait("trot", 0.48, 0.5), 0.12)
    t = 0.12 + 5 * 0.48                               # FL lifts at the cycle's start
    for before in (t - 1e-15, np.nextafter(t, 0.0), t - 1e-9):
        assert sched.contact(before)[0]
        assert sched.next_liftoff(0, before, 0.51) == pytest.approx(t, abs=1e-9)
    assert not sched.contact(t)[0] and sched.next_liftoff(0, t, 0.51) == pytest.approx(t + 0.48)


def test_fsm_early_and_late_touchdown():
    sched = gaits.GaitSchedule()
    sched.switch_to(gaits.make_gait("trot", 0.48, 0.5), 0.0)
    fsm = gaits.ContactFSM(early_fraction=0.6)
    measured = np.array([False, True, True, False])
    assert fsm.update(sched, 0.05, measured)[0] == gaits.SWING
    early = np.array([True, True, True, False])                # FL lands at 75 % of its swing
    assert fsm.update(sched, 0.18, early)[0] == gaits.STANCE
    late = np.array([True, False, False, False])               # RR not down when its stance starts
    assert fsm.update(sched, 0.25, late)[3] == gaits.LATE
    assert fsm.update(sched, 0.26, np.array([True, False, False, True]))[3] == gaits.STANCE


def test_swing_trajectory_is_smooth_and_hits_its_ends():
    traj = SwingTrajectory(np.array([0.0, 0.0, 0.02]), np.array([0.12, 0.03, 0.02]), 1.0, 1.24, 0.08)
    p0, v0, a0 = traj.evaluate(1.0)
    p1, v1, a1 = traj.evaluate(1.24)
    np.testing.assert_allclose(p0, [0, 0, 0.02])
    np.testing.assert_allclose(p1, [0.12, 0.03, 0.02], atol=1e-12)
    for v in (v0, v1, a0, a1):
        np.testing.assert_allclose(v, 0.0, atol=1e-9)
    assert traj.evaluate(1.12)[0][2] == pytest.approx(0.10)
    # velocity and acceleration are the derivatives of position (central differences)
    h = 1e-6
    for t in np.linspace(1.01, 1.23, 12):
        p, v, a = traj.evaluate(t)
        np.testing.assert_allclose((traj.evaluate(t + h)[0] - traj.evaluate(t - h)[0]) / (2 * h), v, atol=1e-5)
        np.testing.assert_allclose((traj.evaluate(t + h)[1] - traj.evaluate(t - h)[1]) / (2 * h), a, atol=1e-3)


def test_the_swing_apex_rises_with_the_reference_speed_when_asked():
    """swing_height_per_speed: the apex of a swing is swing_height + k |v_ref| at its touchdown,
    capped at max_swing_height; with k = 0 (the default) it is swing_height at every speed."""
    from centroidal_nmpc.controller import LocomotionController, LocomotionSettings

    assert swing_apex(0.08, 0.03, 1.0, 0.15) == pytest.approx(0.11)
    assert swing_apex(0.08, 0.03, -0.5, 0.15) == pytest.approx(0.095)
    assert swing_apex(0.08, 0.2, 1.0, 0.15) == 0.15 and swing_apex(0.08, 0.2, 1.0, 0.05) == 0.08

    def apexes(speed, **settings):
        ctl = LocomotionController(LocomotionSettings(gait="trot", **settings))
        ctl.request_gait("trot", 0.0)
        state = standing_state()
        ref = from_twist(0.0, (0.0, 0.0), 0.0, (speed, 0.0), 0.0, ctl.base_height, 1.0, 0.03)
        out = ctl.update(state, ref)
        heights = {round(sw.height, 9) for sw in out.swing if sw is not None}
        assert heights, "no swing planned within the horizon"
        return heights

    assert apexes(1.0) == apexes(0.0) == {0.08}
    assert apexes(1.0, swing_height_per_speed=0.03) == {0.11}
    assert apexes(0.5, swing_height_per_speed=0.03) == {0.095}
    assert apexes(0.0, swing_height_per_speed=0.03) == {0.08}
    assert apexes(1.0, swing_height_per_speed=0.1, max_swing_height=0.12) == {0.12}


def test_raibert_foothold():
    hip = np.array([0.2, 0.13])
    p = raibert_foothold(hip, [0.5, 0.0], [0.5, 0.0], 0.24, 0.03)
    np.testing.assert_allclose(p[:2], hip + [0.5 * 0.24 / 2, 0.0])
    faster = raibert_foothold(hip, [0.7, 0.0], [0.5, 0.0], 0.24, 0.03)
    assert faster[0] > p[0] + 0.7 * 0.12 - 0.5 * 0.12            # steps further out to brake
    assert p[2] == pytest.approx(robot.FOOT_RADIUS)


def test_gravity_forces_are_a_static_equilibrium(model):
    kin = Go1Kinematics()
    kin.update(standing_state())
    feet = kin.foot_positions()
    com = kin.com()
    contacts = np.array([[True, True, True, True], [True, False, False, True]])
    u = gravity_forces(model, contacts, np.tile(feet, (2, 1, 1)), np.tile(com, (2, 1)))
    f = u.reshape(2, 4, 3)
    weight = model.mass * model.gravity
    assert f[0].sum(axis=0)[2] == pytest.approx(weight, rel=1e-9)          # four feet: exact
    np.testing.assert_allclose(np.cross(feet - com, f[0]).sum(axis=0), 0.0, atol=1e-9)
    # a diagonal pair cannot cancel the moment of a CoM 1 mm off its line: it carries the whole
    # weight, and the moment left is the one about that line (least squares in the moment)
    assert f[1].sum(axis=0) == pytest.approx([0.0, 0.0, weight], abs=1e-9 * weight)
    assert np.all(f[1, [1, 2]] == 0.0)
    line = (feet[3] - feet[0]) / np.linalg.norm(feet[3] - feet[0])
    moment = np.cross(feet - com, f[1]).sum(axis=0)
    np.testing.assert_allclose(moment - (moment @ line) * line, 0.0, atol=1e-9 * weight)


def test_gravity_forces_are_the_least_squares_forces_that_carry_the_weight(model):
    """The closed form against numpy's lstsq node by node, on random stance sets, feet and CoMs:
    the minimum-norm forces with the force rows weighted 1e6 (the total exactly the weight, the
    moment in the least-squares sense: a trot's pair cannot make the moment about its line); for
    a stance that spans a plane the exact solution, plain lstsq's."""
    rng = np.random.default_rng(3)
    weight = np.array([0.0, 0.0, model.mass * model.gravity, 0.0, 0.0, 0.0])
    rows = np.array([1e6] * 3 + [1.0] * 3)
    for trial in range(40):
        n = 17
        contacts = rng.random((n, 4)) < 0.6
        if trial % 2:
            contacts[:] = [True, False, False, True]          # a trot's diagonal pairs: rank 5
            contacts[::3] = [False, True, True, False]
        feet = rng.normal(size=(n, 4, 3)) * 0.2
        com = rng.normal(size=(n, 3)) * 0.05 + [0.0, 0.0, 0.3]
        u = gravity_forces(model, contacts, feet, com).reshape(n, 4, 3)
        for k in range(n):
            legs = np.flatnonzero(contacts[k])
            expected = np.zeros((4, 3))
            if legs.size:
                A = np.hstack([np.vstack([np.eye(3), skew(feet[k, leg] - com[k])]) for leg in legs])
                f = np.linalg.lstsq(rows[:, None] * A, rows * weight, rcond=None)[0].reshape(-1, 3)
                if legs.size >= 3:
                    plain = np.linalg.lstsq(A, weight, rcond=None)[0].reshape(-1, 3)
                    np.testing.assert_allclose(plain, f, rtol=0, atol=1e-6 * weight[2])
                f[:, 2] = np.maximum(f[:, 2], 0.0)
                expected[legs] = f
            np.testing.assert_allclose(u[k], expected, rtol=0, atol=1e-6 * weight[2])


def test_twist_integrator_follows_the_command_and_bounds_its_lead():
    ti = TwistIntegrator(max_lead=0.3, max_accel=math.inf, max_yaw_accel=math.inf)     # no smoothing
    ref = ti.reference(0.0, (0.0, 0.0), 0.0, (0.5, 0.0), 0.0, 0.27, 0.5, 0.03)
    assert isinstance(ref, BaseReference)
    ref = ti.reference(0.2, (0.1, 0.0), 0.0, (0.5, 0.0), 0.0, 0.27, 0.5, 0.03)
    assert ref.pos[0, 0] == pytest.approx(0.1)                    # 0.2 s at 0.5 m/s
    ref = ti.reference(10.0, (0.1, 0.0), 0.0, (0.5, 0.0), 0.0, 0.27, 0.5, 0.03)
    assert ref.pos[0, 0] == pytest.approx(0.4)                    # robot stuck: lead capped at 0.3
    # a command is followed from the reference that receives it, not back-dated to the one before
    ti = TwistIntegrator(max_lead=10.0, max_accel=math.inf, max_yaw_accel=math.inf)
    ti.reference(0.0, (0.0, 0.0), 0.0, (0.0, 0.0), 0.0, 0.27, 0.5, 0.03)
    ref = ti.reference(0.2, (0.0, 0.0), 0.0, (1.0, 0.0), 0.5, 0.27, 0.5, 0.03)
    assert ref.pos[0, :2] == pytest.approx([0.0, 0.0]) and ref.yaw[0] == pytest.approx(0.0)
    ref = ti.reference(0.3, (0.0, 0.0), 0.0, (1.0, 0.0), 0.5, 0.27, 0.5, 0.03)
    assert ref.pos[0, 0] == pytest.approx(0.1, abs=1e-3) and ref.yaw[0] == pytest.approx(0.05)
    r = from_twist(0.0, (0, 0), 0.0, (0.0, 0.0), 1.0, 0.27, 1.0, 0.01)
    assert r.yaw[-1] == pytest.approx(1.0)
    with pytest.raises(ValueError, match="pos"):
        BaseReference(np.arange(3.0), np.zeros((2, 3)), np.zeros(3), np.zeros((3, 3)), np.zeros(3))


def test_twist_integrator_follows_a_step_within_its_accelerations():
    """A /cmd_vel step from standing to 1 m/s and 1 rad/s is followed at cmd_accel and
    cmd_yaw_accel (a velocity smoother): the twist reached and every reference over its horizon
    ramp at those rates, and the reference's positions and yaws are the integrals of its
    velocities (the trapezoid, checked by differences)."""
    ti = TwistIntegrator(max_lead=10.0, max_accel=0.5, max_yaw_accel=1.5)
    dt = 0.03
    ti.reference(0.0, (0.0, 0.0), 0.0, (1.0, 0.0), 1.0, 0.27, 0.6, dt)
    assert ti.twist == pytest.approx([0.0, 0.0, 0.0])              # from rest
    ref = ti.reference(0.2, (0.0, 0.0), 0.0, (1.0, 0.0), 1.0, 0.27, 0.6, dt)
    assert ti.twist == pytest.approx([0.1, 0.0, 0.3])              # 0.2 s at 0.5 m/s^2 and 1.5 rad/s^2
    speed = np.hypot(ref.vel[:, 0], ref.vel[:, 1])
    assert speed[0] == pytest.approx(0.1) and np.diff(speed) == pytest.approx(np.full(len(speed) - 1, 0.5 * dt))
    assert ref.yaw_rate[0] == pytest.approx(0.3)
    assert np.diff(ref.yaw_rate).max() <= 1.5 * dt + 1e-12 and ref.yaw_rate[-1] == pytest.approx(1.0)
    np.testing.assert_allclose(np.diff(ref.yaw), 0.5 * dt * (ref.yaw_rate[1:] + ref.yaw_rate[:-1]), atol=1e-12)
    np.testing.assert_allclose(np.diff(ref.pos[:, :2], axis=0), 0.5 * dt * (ref.vel[1:, :2] + ref.vel[:-1, :2]),
                               atol=1e-12)
    assert ref.pos[0, 0] == pytest.approx(0.5 * 0.5 * 0.2 ** 2)   # the integrated ramp: 1 cm
    # after a reset the twist starts at the one given (a hand-over at speed is not a step to 0)
    ti.reset()
    ref = ti.reference(1.0, (1.0, 0.0), 0.0, (0.0, 0.0), 0.0, 0.27, 0.6, dt, start_twist=(0.8, 0.0, 0.0))
    assert ref.vel[0, 0] == pytest.approx(0.8) and ref.vel[-1, 0] == pytest.approx(0.8 - 0.5 * 0.6, abs=0.5 * dt)
    # a direction change is slewed along the difference vector
    assert slew([1.0, 0.0, 0.0], [0.0, 1.0, 0.0], 0.1, 0.1)[:2] == pytest.approx(
        [1.0 - 0.1 / math.sqrt(2), 0.1 / math.sqrt(2)])


def test_the_worst_accepted_reference_cannot_make_a_solve_unbounded(monkeypatch):
    """A reference at the edge of what the NMPC takes (2 m off, 20 m/s, spinning at 50 rad/s)
    is solved within the iteration bound (SQP iterations x ProxSuite's max_iter, twice for a
    cold retry) and its forces stay in the box: the solve time is bounded by iterations,
    whatever the input; overruns of the period are counted and reported."""
    from centroidal_nmpc.controller import LocomotionController
    from centroidal_nmpc.runner import NmpcRunner, RunnerSettings

    runner = NmpcRunner(LocomotionController().settings, RunnerSettings())
    ctl = runner.ctl
    solutions = []
    solve = ctl.mpc.solve
    monkeypatch.setattr(ctl.mpc, "solve", lambda problem, **kw: solutions.append(solve(problem, **kw)) or solutions[-1])
    state = standing_state()
    k = 70
    times = np.linspace(0.0, 2.0, k)
    wild = BaseReference(times=times, pos=np.column_stack([np.full(k, 2.0), np.zeros(k), np.full(k, 0.3)]),
                         yaw=50.0 * times, vel=np.tile([20.0, 0.0, 0.0], (k, 1)), yaw_rate=np.full(k, 50.0))
    runner.set_body_reference(wild, 0.0)
    for i in range(5):
        update = runner.update(dataclasses_replace(state, t=i * ctl.settings.mpc.dt))
        fz = update.output.forces.reshape(-1, 4, 3)[:, :, 2]
        assert np.all(np.isfinite(update.output.forces))
        assert fz.max() <= ctl.settings.mpc.fz_max + 1e-6
    s = ctl.settings.mpc
    assert max(sol.qp_iterations for sol in solutions) <= 2 * s.sqp_iterations * s.qp_max_iter
    values = runner.status_values()
    assert values["update_ms_period"] == f"{s.dt * 1e3:g}" and int(values["update_overruns"]) == runner.timer.overruns
