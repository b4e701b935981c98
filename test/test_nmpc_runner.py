"""NmpcRunner, the NMPC stage's policy without rclpy: reference choice, cmd_vel limits, gaits, schedule."""

from dataclasses import replace

import math

import numpy as np
import pytest

from centroidal_nmpc.controller import LocomotionSettings
from centroidal_nmpc.model import from_pinocchio
from centroidal_nmpc.mpc import MpcSettings
from centroidal_nmpc.reference import from_twist
from centroidal_nmpc.runner import RESUME_AFTER_SOLVED, STEADY_GAP_NODES, STEADY_UPDATES, NmpcRunner, RunnerSettings
from legged_density_planner.common import robot
from legged_density_planner.common.interfaces import RobotState

DT = 0.03


@pytest.fixture(scope="module")
def model():
    return from_pinocchio()


def make_runner(model, gait="stand", failures=5, **limits):
    settings = LocomotionSettings(gait=gait, mpc=MpcSettings(dt=DT, max_consecutive_failures=failures))
    return NmpcRunner(settings, RunnerSettings(**limits), model=model)


def standing(t: float) -> RobotState:
    height, stand = robot.nominal_stand()
    return RobotState(t, np.array([0.0, 0.0, height]), np.array([0, 0, 0, 1.0]), np.zeros(3), np.zeros(3),
                      stand, np.zeros(12), np.ones(4, bool))


def spy_references(runner, monkeypatch) -> list:
    """The references the runner hands to the controller, in order."""
    seen, real = [], runner.ctl.update

    def update(state, reference):
        seen.append(reference)
        return real(state, reference)
    monkeypatch.setattr(runner.ctl, "update", update)
    return seen


def body_reference(t0: float):
    return from_twist(t0, (0.0, 0.0), 0.0, (0.4, 0.0), 0.0, 0.3, 1.0, DT)


def trotting(model, **limits):
    """A runner that trots (the trot asked for and held STEADY_UPDATES updates) and the sim time
    of its next update."""
    runner = make_runner(model, **limits)
    runner.request_gait("trot")
    for k in range(STEADY_UPDATES + 1):
        runner.update(standing(k * DT))
    assert runner.ctl.gait == "trot"
    return runner, (STEADY_UPDATES + 1) * DT


def test_fresh_body_reference_is_tracked_then_cmd_vel_when_stale(model, monkeypatch):
    runner, t = trotting(model, reference_timeout=0.1)
    seen = spy_references(runner, monkeypatch)
    ref = body_reference(t)
    runner.set_body_reference(ref, t)
    runner.set_cmd_vel(0.2, 0.1, 0.3, t)
    up = runner.update(standing(t + 0.09))                  # 0.09 s old: fresh
    assert up.reference_source == "body_planner" and seen[-1] is ref
    up = runner.update(standing(t + 0.12))                  # 0.12 s old: stale
    assert up.reference_source == "cmd_vel" and seen[-1] is not ref
    assert [e.level for e in up.events] == ["warning"] and "timed out" in up.events[0].text
    # the teleop twist, at yaw 0: world = body; from the body reference's twist, reached at cmd_accel
    pos, yaw, vel, yaw_rate = seen[-1].sample(t + 0.12)
    np.testing.assert_allclose(vel, [0.4, 0.0, 0.0], atol=1e-12)     # the body reference's 0.4 m/s
    pos, yaw, vel, yaw_rate = seen[-1].sample(t + 0.12 + 0.5)
    np.testing.assert_allclose(vel[:2], [0.2 * math.cos(yaw), 0.2 * math.sin(yaw)] + 0.1 * np.array(
        [-math.sin(yaw), math.cos(yaw)]), atol=1e-4)          # (sampled between nodes)
    assert yaw_rate == pytest.approx(0.3)
    up = runner.update(standing(t + 0.15))
    assert up.reference_source == "cmd_vel" and up.events == ()     # dropped: warned once
    assert runner.counters["body_references"] == 1 and runner.reference_source == "cmd_vel"


def test_cmd_vel_is_zero_after_its_timeout_and_not_followed_standing(model, monkeypatch):
    runner, t = trotting(model, cmd_vel_timeout=0.2, cmd_accel=1e6, cmd_yaw_accel=1e6)     # no smoothing
    seen = spy_references(runner, monkeypatch)
    runner.set_cmd_vel(0.2, 0.0, 0.3, t)
    runner.update(standing(t + 0.2))
    assert np.hypot(*seen[-1].sample(t + 0.2 + DT)[2][:2]) == pytest.approx(0.2, abs=1e-4)    # at once
    runner.update(standing(t + 0.21))
    _, _, vel, yaw_rate = seen[-1].sample(t + 0.21 + DT)     # a command is followed from its update on
    assert np.all(vel == 0.0) and yaw_rate == 0.0
    # standing, a /cmd_vel does not move the reference: the pose is held where it was
    runner = make_runner(model)
    seen = spy_references(runner, monkeypatch)
    runner.set_cmd_vel(0.5, 0.0, 0.5, 0.0)
    for k in range(5):
        runner.update(standing(k * DT))
    assert np.all(seen[-1].vel == 0.0) and np.all(seen[-1].pos[:, :2] == 0.0) and np.all(seen[-1].yaw == 0.0)


def test_a_body_reference_arriving_during_an_update_is_kept(model, monkeypatch):
    runner = make_runner(model, reference_timeout=0.1)
    runner.set_body_reference(body_reference(0.0), 0.0)
    newer = body_reference(0.2)
    real = runner.ctl.update

    def update(state, reference):          # the ROS thread delivers while the worker solves
        runner.set_body_reference(newer, 0.2)
        return real(state, reference)
    monkeypatch.setattr(runner.ctl, "update", update)
    assert runner.update(standing(0.2)).reference_source == "cmd_vel"    # the old one was stale
    seen = spy_references(runner, monkeypatch)
    assert runner.update(standing(0.23)).reference_source == "body_planner" and seen[-1] is newer


def test_cmd_vel_is_clamped_counted_and_non_finite_refused(model):
    runner = make_runner(model, max_vx=0.3, max_vy=0.2, max_wz=1.0)
    assert runner.set_cmd_vel(0.5, -0.1, 2.0, 0.0)
    assert runner.cmd_vel == (0.3, -0.1, 1.0) and runner.counters["clamped_cmd_vel"] == 1
    assert not runner.set_cmd_vel(0.1, 0.2, -1.0, 0.1)                   # on the limit is not clamped
    assert runner.counters["clamped_cmd_vel"] == 1
    for args, field in (((np.nan, 0.0, 0.0), "vx"), ((0.0, np.inf, 0.0), "vy"), ((0.0, 0.0, -np.inf), "wz")):
        with pytest.raises(ValueError, match=f"cmd_vel {field} must be finite"):
            runner.set_cmd_vel(*args, 0.2)
    with pytest.raises(ValueError, match="cmd_vel time"):
        runner.set_cmd_vel(0.0, 0.0, 0.0, np.nan)
    assert runner.cmd_vel == (0.1, 0.2, -1.0) and runner.counters["rejected_inputs"] == 4
    runner.configure(replace(runner.limits, max_vx=0.05))                # at run time
    assert runner.set_cmd_vel(0.1, 0.0, 0.0, 0.3) and runner.cmd_vel[0] == 0.05


def test_cmd_vel_yaw_rate_is_clamped_to_the_lateral_acceleration(model):
    """1 m/s with 1.5 rad/s is a 0.67 m radius at 1.5 m/s^2 (the trot fell on 1 m at 1 m/s, and
    at 0.75 m/s^2 within 25 s): the yaw rate goes to max_lateral_accel / |v|, sign kept; turning in
    place is not limited by it."""
    runner = make_runner(model)
    assert runner.set_cmd_vel(1.0, 0.0, -1.5, 0.0) and runner.counters["clamped_cmd_vel"] == 1
    assert runner.cmd_vel == pytest.approx((1.0, 0.0, -0.6))
    assert runner.set_cmd_vel(0.6, 0.45, 1.5, 0.1) and runner.cmd_vel[2] == pytest.approx(0.6 / 0.75)   # |v| 0.75
    assert not runner.set_cmd_vel(0.0, 0.0, 1.5, 0.2) and runner.cmd_vel == (0.0, 0.0, 1.5)
    assert not runner.set_cmd_vel(0.3, 0.0, 1.5, 0.3)                   # 0.45 m/s^2: within it


def test_limits_are_validated():
    with pytest.raises(ValueError, match="max_vy"):
        RunnerSettings(max_vy=-0.1)
    with pytest.raises(ValueError, match="reference_timeout"):
        RunnerSettings(reference_timeout=0.0)
    with pytest.raises(ValueError, match="cmd_vel_timeout"):
        RunnerSettings(cmd_vel_timeout=float("nan"))


def test_unknown_gait_is_refused_and_a_known_one_switches(model):
    runner = make_runner(model)
    with pytest.raises(ValueError, match="'gallop'"):
        runner.request_gait("gallop")
    assert runner.requested_gait == "stand" and runner.counters["rejected_inputs"] == 1
    with pytest.raises(ValueError, match="'gallop'"):
        make_runner(model, gait="gallop")
    runner.request_gait("trot")
    for k in range(STEADY_UPDATES):
        up = runner.update(standing(k * DT))
        assert runner.ctl.gait == "stand"
    up = runner.update(standing(STEADY_UPDATES * DT))
    assert runner.ctl.gait == "trot" and up.events[0].level == "info" and "gait trot from" in up.events[0].text


def test_a_walking_gait_starts_only_once_the_updates_come_at_the_mpc_rate(model):
    """A restarted NMPC solved once while the loop stood without it, then 0.21 s later: its trot
    had begun at that first update. Now the trot waits for STEADY_UPDATES updates in a row at
    most STEADY_GAP_NODES dt apart; the stand itself is never held back."""
    runner = make_runner(model)
    runner.request_gait("trot")
    up = runner.update(standing(8.304))                 # its first update: not steady
    assert runner.ctl.gait == "stand" and "gait trot held at t = 8.304 s" in up.events[0].text
    assert runner.counters["held_gait_starts"] == 1
    t = 8.514                                           # 7 dt later: still not steady
    runner.update(standing(t))
    assert runner.ctl.gait == "stand" and runner.steady_updates == 0
    for k in range(1, STEADY_UPDATES):                  # at the MPC rate, as the loop follows it
        up = runner.update(standing(t + k * DT))
        assert runner.ctl.gait == "stand" and not up.events     # held and logged once
    up = runner.update(standing(t + STEADY_UPDATES * DT))
    assert runner.ctl.gait == "trot" and runner.steady_updates == STEADY_UPDATES
    assert runner.counters["held_gait_starts"] == 1
    gap = t + (STEADY_UPDATES + 1 + STEADY_GAP_NODES) * DT   # a gap while trotting: it keeps trotting,
    runner.request_gait("stand")                                # and a stand is taken at once
    runner.update(standing(gap))
    assert runner.steady_updates == 0 and runner.ctl.schedule.current.is_stand


def moving(t: float, vx: float = 0.8, wz: float = 0.0) -> RobotState:
    state = standing(t)
    return RobotState(t, state.base_pos, state.base_quat, np.array([vx, 0.0, 0.0]), np.array([0.0, 0.0, wz]),
                      state.q, state.dq, state.foot_contact)


def test_a_stand_asked_for_while_walking_waits_until_the_robot_is_slow(model, monkeypatch):
    """Asked for at 1 m/s, the stand planted four feet under a trunk still at 1 m/s and the robot
    fell. Now it is held while the robot moves faster than STAND_SPEED (or turns faster than
    STAND_YAW_RATE), logged and counted once, the /cmd_vel reference brought to rest meanwhile;
    then it starts. A failures' safe stand is not held."""
    runner, t = trotting(model, cmd_accel=1e6, cmd_yaw_accel=1e6)
    seen = spy_references(runner, monkeypatch)
    runner.set_cmd_vel(0.8, 0.0, 0.0, t)
    runner.update(moving(t))
    runner.request_gait("stand")
    up = runner.update(moving(t + DT))
    assert runner.ctl.gait == "trot" and f"gait stand held at t = {t + DT:.3f} s while the robot moves" in \
        up.events[0].text
    assert np.allclose(seen[-1].vel[1:], 0.0)                  # the command set aside: to rest at once here
    up = runner.update(moving(t + 2 * DT, vx=0.0, wz=0.5))     # turning: still held, logged once
    assert runner.ctl.gait == "trot" and not up.events and runner.counters["held_stands"] == 1
    runner.update(moving(t + 3 * DT, vx=0.05))                 # slow: the stand starts
    assert runner.ctl.schedule.gait_at(t + 3 * DT + 1.0).is_stand and runner.counters["held_stands"] == 1
    # the safe stand after repeated failures is taken at once, moving or not
    runner, t = trotting(model, failures=1)
    failing = lambda *a: (None, False, "QP not solved: test", 0)  # noqa: E731
    monkeypatch.setattr(runner.ctl.mpc, "_solve_qp", failing)
    monkeypatch.setattr(runner.ctl.mpc, "_solve_sparse_qp", failing)
    assert runner.update(moving(t)).output.request_stand
    runner.update(moving(t + DT))
    assert runner.ctl.schedule.gait_at(t + DT + 1.0).is_stand and runner.counters["held_stands"] == 0


def test_updates_are_due_every_dt(model):
    runner = make_runner(model)
    assert runner.next_update is None and runner.due(0.0)
    up = runner.update(standing(0.0))
    assert up.next_update == runner.next_update == DT
    assert not runner.due(0.5 * DT) and runner.due(DT)
    up = runner.update(standing(DT))
    assert up.next_update == DT + DT and not runner.due(1.5 * DT) and runner.due(2 * DT)
    assert runner.counters["updates"] == 2 and len(runner.timer.samples_ms) == 2


def test_updates_are_due_every_update_period_when_it_is_set(model):
    """update_period 0.01 over nodes of dt = 0.03: 100 Hz, the horizon's nodes unchanged; the
    status says both; a period longer than dt is refused, named."""
    settings = LocomotionSettings(gait="stand", mpc=MpcSettings(dt=DT, update_period=0.01))
    runner = NmpcRunner(settings, RunnerSettings(), model=model)
    assert runner.update(standing(0.0)).next_update == pytest.approx(0.01)
    assert not runner.due(0.005) and runner.due(0.01)
    out = runner.update(standing(0.01)).output
    assert out.dt == DT and len(out.forces) == settings.mpc.nodes
    values = runner.status_values()
    assert (values["dt"], values["update_period"]) == (DT, 0.01)
    assert MpcSettings(dt=DT).period == DT
    with pytest.raises(ValueError, match=r"update_period must be 0 \(dt\) or in \[0.001, dt = 0.03\] s, got 0.05"):
        MpcSettings(dt=DT, update_period=0.05)


def test_failed_solve_keeps_the_shifted_solution_then_requests_stand(model, monkeypatch):
    runner = make_runner(model, gait="trot", failures=2)
    good = runner.update(standing(0.0)).output
    assert good.ok and runner.ok
    failing = lambda *a: (None, False, "QP not solved: test", 0)  # noqa: E731
    monkeypatch.setattr(runner.ctl.mpc, "_solve_qp", failing)
    monkeypatch.setattr(runner.ctl.mpc, "_solve_sparse_qp", failing)
    up = runner.update(standing(DT))
    assert not up.output.ok and not up.output.request_stand and not runner.ok
    np.testing.assert_array_equal(up.output.forces[:-1], good.forces[1:])
    assert [(e.level, e.throttle_s > 0) for e in up.events] == [("error", True)]
    assert runner.counters["failures"] == 1 and runner.requested_gait == "trot"
    assert runner.last_status == "QP not solved: test"
    up = runner.update(standing(2 * DT))
    assert up.output.request_stand and runner.counters["failures"] == 2
    assert [e.text for e in up.events][-1] == "repeated MPC failures: switching to a safe stand"
    assert runner.requested_gait == "stand"
    values = runner.status_values()
    assert values["failures"] == 2 and values["last_status"] == up.output.status
    # solving again, the safe stand ends after RESUME_AFTER_SOLVED updates in a row: the trot
    # asked for before is asked for again (a restarted NMPC otherwise stood for good under the
    # body planner's trot); an outside request in the meantime wins
    monkeypatch.undo()
    k = 3
    while runner.requested_gait == "stand":
        up = runner.update(standing(k * DT))
        k += 1
        assert k < 3 + RESUME_AFTER_SOLVED + 2
    assert k == 3 + RESUME_AFTER_SOLVED + 1 and runner.requested_gait == "trot"
    assert "gait trot asked for again after 10 solved updates in the safe stand" in [e.text for e in up.events]
    assert runner.status_values()["resumed_gaits"] == 1


def test_an_outside_gait_request_during_the_failures_stand_wins(model, monkeypatch):
    runner = make_runner(model, gait="trot", failures=1)
    runner.update(standing(0.0))
    failing = lambda *a: (None, False, "QP not solved: test", 0)  # noqa: E731
    monkeypatch.setattr(runner.ctl.mpc, "_solve_sparse_qp", failing)
    monkeypatch.setattr(runner.ctl.mpc, "_solve_qp", failing)
    assert runner.update(standing(DT)).output.request_stand and runner.requested_gait == "stand"
    monkeypatch.undo()
    runner.request_gait("stand")                # the body planner asks to stand: nothing to resume
    for k in range(2, 4 + RESUME_AFTER_SOLVED):
        runner.update(standing(k * DT))
    assert runner.requested_gait == "stand" and runner.counters["resumed_gaits"] == 0


def test_a_standing_horizon_does_not_chase_a_moving_reference(model):
    """All four feet planted over the horizon (the stand gait, or a trot held back): a reference
    that runs away from the robot (a trotting body reference, a /cmd_vel) is replaced by one
    standing at the robot's base, and counted; a still reference a few cm off is kept (the MPC
    leans to it within the stance), and so is a moving one once the schedule walks."""
    from centroidal_nmpc.controller import LocomotionController, standing_reference

    height = robot.nominal_stand()[0]
    state = standing(0.0)
    moving = from_twist(0.0, (0.0, 0.0), 0.0, (0.5, 0.0), 0.0, height, 0.6, DT)
    held = standing_reference(moving, state, height, 0.0, 17, DT)
    np.testing.assert_allclose(held.pos[:, :2], 0.0, atol=1e-12)
    np.testing.assert_allclose(held.vel, 0.0, atol=1e-12)
    assert np.allclose(held.pos[:, 2], height) and held.times[0] == 0.0 and held.times[-1] >= 17 * DT
    still_off = from_twist(0.0, (0.05, 0.03), 0.0, (0.0, 0.0), 0.0, height, 0.6, DT)
    assert standing_reference(still_off, state, height, 0.0, 17, DT) is None
    ctl = LocomotionController(LocomotionSettings(gait="stand", mpc=MpcSettings(dt=DT)), model)
    out = ctl.update(state, moving)
    assert ctl.standing_references == 1 and out.ok
    assert np.max(np.abs(out.states[:, 0])) < 0.02          # predicted CoM stays over the feet
    ctl.update(replace(state, t=DT), still_off)
    assert ctl.standing_references == 1
    ctl.request_gait("trot", 2 * DT)
    ctl.update(replace(state, t=2 * DT), moving)
    assert ctl.standing_references == 1                      # walking: the moving reference is kept


def _stalled_runs(model, budget_ms: float, updates: int = 12):
    """A robot that does not move (a stalled simulation) under the largest legal /cmd_vel,
    trotting: the statuses of ``updates`` updates and the runner."""
    settings = LocomotionSettings(gait="trot", mpc=MpcSettings(dt=DT, sqp_iterations=3, time_budget_ms=budget_ms))
    runner = NmpcRunner(settings, RunnerSettings(), model=model)
    runner.request_gait("trot")
    statuses, outputs = [], []
    for k in range(updates):
        t = k * DT
        runner.set_cmd_vel(1.0, 0.5, 1.5, t)
        up = runner.update(standing(t))
        statuses.append(up.output.status)
        outputs.append(up.output)
    return runner, statuses, outputs


def test_an_update_stops_at_its_time_budget_and_says_so(model):
    """Issue 27 #3. A budget no update can meet (10 us): an update stops its SQP after the first
    iteration ("solved (time budget spent ...)"); once the times per QP iteration are measured,
    each QP is capped at the iterations the budget allows (1), and its last iterate, made
    feasible, is the update ("inexact: ..."): the forces within the box and the friction
    pyramid, zero on swinging feet. Every one is counted as budget_exhausted and says so,
    what goes out stays in the published ranges, and none counts as a failure."""
    from legged_density_planner.ros import codec as ros_codec

    runner, statuses, outputs = _stalled_runs(model, budget_ms=0.01)
    # while the trot is held (the stand: its QPs can take no inner iteration, so nothing is measured)
    spent = next(k for k, s in enumerate(statuses) if s.startswith("inexact"))
    assert spent >= 2 and statuses[:spent] == ["solved (time budget spent after 1 of 3 SQP iterations)"] * spent
    assert all(s == "inexact: the time budget stopped the QP after 1 outer iterations" for s in statuses[spent:])
    assert len(statuses) - spent >= 8, statuses
    assert runner.ctl.mpc.ws.budget_exhausted == len(statuses)
    assert runner.status_values()["budget_exhausted"] == len(statuses)
    assert runner.counters["failures"] == 0 and not any(out.request_stand for out in outputs)
    mu, fz_max = runner.ctl.settings.mpc.mu, runner.ctl.settings.mpc.fz_max
    for out in outputs:
        ros_codec.mpc_solution(out, out.t0 + DT)                        # finite, within the ranges
        f = out.forces.reshape(-1, 4, 3)
        stance = out.contacts.astype(bool)
        tol = 0.0 if out.status.startswith("inexact") else 1e-4    # ProxSuite's eps_abs 1e-5 on a solved QP
        assert np.all(np.abs(f[~stance]) <= tol)
        assert np.all((f[:, :, 2] >= -tol) & (f[:, :, 2] <= fz_max + tol))
        assert np.all(np.abs(f[:, :, :2]) <= mu * f[:, :, 2:3] + tol)


def test_without_a_budget_the_update_is_repeatable(model):
    """Lockstep (time_budget 0): the same inputs give the same solution (to 1e-8: with several
    BLAS threads their sums differ in the last bits; `make test` runs with one, bit for bit),
    and nothing is counted against a budget."""
    a_runner, a_status, a = _stalled_runs(model, budget_ms=0.0, updates=6)
    _, b_status, b = _stalled_runs(model, budget_ms=0.0, updates=6)
    assert a_status == b_status and a_runner.ctl.mpc.ws.budget_exhausted == 0
    for x, y in zip(a, b):
        np.testing.assert_allclose(x.forces, y.forces, rtol=0, atol=1e-8)
        np.testing.assert_allclose(x.states, y.states, rtol=0, atol=1e-8)


def test_a_budget_the_updates_meet_changes_nothing(model):
    """Standing (QPs that ProxSuite solves in 0 inner iterations: no time per inner iteration is
    measured): a 30 ms budget cuts nothing and gives the unbudgeted solutions."""
    runs = []
    for budget in (0.0, 30.0):
        settings = LocomotionSettings(gait="stand", mpc=MpcSettings(dt=DT, time_budget_ms=budget))
        runner = NmpcRunner(settings, RunnerSettings(), model=model)
        runs.append([runner.update(standing(k * DT)).output for k in range(5)])
        assert runner.ctl.mpc.ws.budget_exhausted == 0
    for x, y in zip(*runs):
        assert x.status == y.status == "solved"
        np.testing.assert_array_equal(x.forces, y.forces)


def test_the_clock_rate_is_the_runs_seconds_per_wall_second():
    """ClockRate over the last updates' (wall, stamp) pairs: a clock at half real time gives 0.5,
    one that keeps real time (or, briefly, runs ahead of it) 1, a paused one its floor; a clock
    that went back (a new run) starts over at 1."""
    from centroidal_nmpc.mpc import ClockRate

    rate = ClockRate(samples=4, lowest=0.1)
    assert rate.observe(0.0, wall=10.0) == 1.0                      # one pair: nothing measured
    for k in range(1, 6):
        r = rate.observe(0.015 * k, wall=10.0 + 0.03 * k)
    assert r == pytest.approx(0.5)
    assert rate.observe(0.2, wall=10.2) == 1.0                      # ahead of the wall clock: 1
    for k in range(4):
        r = rate.observe(0.2, wall=10.3 + k)
    assert r == 0.1                                                 # paused: the floor
    assert rate.observe(0.0, wall=20.0) == 1.0 and rate.observe(0.03, wall=20.06) == pytest.approx(0.5)


def test_a_budget_is_in_the_runs_time_when_the_simulation_runs_slow(model):
    """Realtime on a loaded machine, where simulated time slows: stamps at half the wall clock's
    rate give a 30 ms budget 60 ms of wall time (a plan is late once the simulated robot has
    moved on by the budget); at real time the budget is wall time. The wall clock the rate
    reads is the test's (a loaded machine's own perf_counter between the stamp and the update
    once put the rate 5 % off)."""
    from centroidal_nmpc.mpc import ClockRate

    settings = LocomotionSettings(gait="stand", mpc=MpcSettings(dt=DT, time_budget_ms=30.0))
    for sim_per_wall, budget_wall in ((0.5, 60.0), (1.0, 30.0)):
        runner = NmpcRunner(settings, RunnerSettings(), model=model)
        now = [0.0]
        runner.ctl.mpc.clock_rate = ClockRate(clock=lambda: now[0])
        for k in range(6):
            now[0] = 100.0 + 2 * DT * k
            runner.update(standing(sim_per_wall * 2 * DT * k))
        assert runner.ctl.mpc.budget_wall_ms == pytest.approx(budget_wall, rel=0.05)
        assert runner.status_values()["time_budget_wall_ms"] == pytest.approx(budget_wall, rel=0.05)


def test_the_nodes_budget_is_one_node_in_realtime_and_none_in_lockstep():
    """Issue 27 #3: time_budget -1 (the default) is dt in realtime and no budget in lockstep
    (repeatable); a value >= 0 is taken as given; anything else between is refused, named.
    At 100 Hz over 0.03 s nodes it stays one node: a 10 ms budget cut the updates of a
    realtime run into inexact ones and it fell (twice in two, 2026-12-21)."""
    from centroidal_nmpc.nmpc_node import time_budget
    from legged_density_planner.ros.params import ParameterError

    def budget(time_budget_s, mode, dt=0.03, update_period=0.0):
        return time_budget({"time_budget": time_budget_s, "dt": dt, "update_period": update_period, "mode": mode})
    assert budget(-1.0, "realtime") == 0.03
    assert budget(-1.0, "realtime", dt=0.01) == 0.01
    assert budget(-1.0, "realtime", update_period=0.01) == 0.03          # 100 Hz over 0.03 s nodes
    assert budget(-1.0, "lockstep") == 0.0
    assert budget(0.05, "lockstep") == 0.05
    assert budget(0.0, "realtime") == 0.0
    with pytest.raises(ParameterError, match=r"time_budget must be -1 .* got -0\.5"):
        budget(-0.5, "realtime")
