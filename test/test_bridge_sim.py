"""The simulated motor driver (core, no ROS): PD law, safety, determinism, physics truths."""

import math

import numpy as np
import pytest

from legged_density_planner.common import robot
from mujoco_bridge.sim import (CommandError, DriverSettings, Go1Sim, JointCommand,
                               command_from_named, per_joint)


def stand_command(sim, tau=None):
    _, q = robot.nominal_stand()
    tau = robot.static_stand_torques() if tau is None else tau
    return JointCommand(q, np.zeros(12), tau, sim.time)


def run_stand(sim, seconds):
    heights = []
    for _ in range(int(round(seconds / sim.settings.control_dt))):
        sim.set_command(stand_command(sim))
        heights.append(sim.step_control().base_pos[2])
    return np.array(heights)


def test_pd_law_is_applied_at_each_physics_step():
    sim = Go1Sim(settings=DriverSettings(kp=30.0, kd=0.5))
    q_target = robot.nominal_stand()[1] + 0.05
    cmd = JointCommand(q_target, np.full(12, 0.1), np.full(12, 0.3), 0.0)
    sim.set_command(cmd)
    q, dq = sim.data.qpos[sim.ix.qpos].copy(), sim.data.qvel[sim.ix.qvel].copy()
    sim.step_physics()
    # the force MuJoCo's actuators applied in that step (from the state at its start)
    expected = 0.3 + 30.0 * (q_target - q) + 0.5 * (0.1 - dq)
    np.testing.assert_allclose(sim.data.actuator_force[sim.ix.actuator], expected, rtol=0, atol=1e-12)
    # new gains take effect at the next step; so does the damping mode after the command timeout
    sim.set_gains(10.0, 2.0)
    q, dq = sim.data.qpos[sim.ix.qpos].copy(), sim.data.qvel[sim.ix.qvel].copy()
    sim.step_physics()
    np.testing.assert_allclose(sim.data.actuator_force[sim.ix.actuator],
                               0.3 + 10.0 * (q_target - q) + 2.0 * (0.1 - dq), rtol=0, atol=1e-12)
    while sim.time <= sim.settings.command_timeout + 0.002:
        sim.step_physics()
    dq = sim.data.qvel[sim.ix.qvel].copy()
    sim.step_physics()
    assert sim.damping_mode and sim.counters["command_timeouts"] == 1
    np.testing.assert_allclose(sim.data.actuator_force[sim.ix.actuator], -sim.settings.damping_kd * dq,
                               rtol=0, atol=1e-12)
    np.testing.assert_array_equal(sim.state().tau, sim.data.actuator_force[sim.ix.actuator])


def test_torques_are_clipped_to_the_urdf_limits_and_counted():
    sim = Go1Sim()
    tau = np.full(12, 100.0)
    sim.set_command(JointCommand(sim.data.qpos[sim.ix.qpos].copy(), np.zeros(12), tau, 0.0))
    sim.step_control()
    np.testing.assert_allclose(sim.data.actuator_force[sim.ix.actuator], robot.urdf_joint_limits().effort)
    assert sim.counters["clipped_steps"] == sim.settings.substeps
    sim.set_command(stand_command(sim))          # within the limits: not clipped
    sim.step_control()
    assert sim.counters["clipped_steps"] == sim.settings.substeps and not sim.last_clipped


def test_stands_and_foot_forces_sum_to_weight():
    sim = Go1Sim()
    heights = run_stand(sim, 3.0)
    nominal, _ = robot.nominal_stand()
    assert np.all(np.abs(heights[500:] - nominal) < 0.02)
    st = sim.state()
    assert st.foot_contact.all()
    total = st.foot_force.sum(axis=0)
    assert total[2] == pytest.approx(sim.mass * 9.81, rel=0.01)
    assert np.linalg.norm(total[:2]) < 1.0
    assert sim.counters["falls"] == 0 and sim.counters["clipped_steps"] == 0


def test_zero_forces_free_fall_matches_gravity():
    """With the robot high above the floor and no command, the base falls with g."""
    sim = Go1Sim(settings=DriverSettings(damping_kd=0.0))
    sim.reset(base_pos=[0, 0, 3.0])
    t0, z0 = sim.time, sim.data.qpos[2]
    for _ in range(100):
        sim.step_physics()
    t = sim.time - t0
    assert sim.data.qpos[2] == pytest.approx(z0 - 0.5 * 9.81 * t * t, abs=2e-3)


def test_identical_runs_end_in_the_same_state():
    finals = []
    for _ in range(2):
        sim = Go1Sim(obstacles=[(0.6, 0.0, 0.2)])
        run_stand(sim, 1.0)
        finals.append(np.concatenate([sim.data.qpos, sim.data.qvel]))
    np.testing.assert_allclose(finals[0], finals[1], atol=1e-9, rtol=0)


def test_command_timeout_gives_damping_mode():
    sim = Go1Sim(settings=DriverSettings(command_timeout=0.05, damping_kd=2.0))
    sim.set_command(stand_command(sim))
    sim.step_control()
    assert not sim.damping_mode
    for _ in range(40):                                  # 80 ms without a new command
        sim.step_control()
    assert sim.damping_mode
    assert sim.counters["command_timeouts"] == 1
    dq = sim.data.qvel[sim.ix.qvel]
    sim.step_physics()
    np.testing.assert_allclose(sim.data.actuator_force[sim.ix.actuator], -2.0 * dq, rtol=0, atol=1e-12)
    sim.set_command(stand_command(sim))                 # a fresh command ends damping mode
    sim.step_physics()
    assert not sim.damping_mode


@pytest.mark.parametrize("mutate, reason", [
    (lambda n, q, qd, t: (n, q[:-1], qd, t), "position"),
    (lambda n, q, qd, t: (n[:-1] + ["XX_hip_joint"], q, qd, t), "unknown joint"),
    (lambda n, q, qd, t: (n, q, qd[:3] + [math.nan] + qd[4:], t), "not finite"),
    (lambda n, q, qd, t: (n, q, qd, t[:5] + [math.inf] + t[6:]), "not finite"),
    (lambda n, q, qd, t: (n[:-1] + [n[0]], q, qd, t), "duplicate"),
])
def test_bad_commands_are_refused_with_a_reason(mutate, reason):
    names = list(robot.JOINT_NAMES)
    args = mutate(names, [0.0] * 12, [0.0] * 12, [0.0] * 12)
    with pytest.raises(CommandError, match=reason):
        command_from_named(*args)


def test_named_command_is_reordered_by_name():
    mj_order = [f"{leg}_{k}_joint" for leg in ("FR", "FL", "RR", "RL") for k in robot.JOINT_KINDS]
    _, stand = robot.nominal_stand()
    values = stand[robot.permutation(robot.JOINT_NAMES, mj_order)] + 0.01 * np.arange(12.0)  # within the limits
    cmd = command_from_named(mj_order, values, values, values)
    for i, name in enumerate(robot.JOINT_NAMES):
        assert cmd.q[i] == values[mj_order.index(name)]


def test_a_command_past_the_urdf_limits_is_refused_naming_the_joint():
    _, stand = robot.nominal_stand()
    limits = robot.urdf_joint_limits()
    zeros = np.zeros(12)
    for field, value in (("q", limits.upper[2] + 0.5), ("qd", 5 * limits.velocity[2]), ("tau", 2 * limits.effort[2])):
        arrays = {"q": stand.copy(), "qd": zeros.copy(), "tau": zeros.copy()}
        arrays[field][2] = value
        with pytest.raises(CommandError, match=f"{robot.JOINT_NAMES[2]} is .*outside the URDF limits"):
            command_from_named(robot.JOINT_NAMES, arrays["q"], arrays["qd"], arrays["tau"])


def test_drop_with_zero_gains_is_a_fall():
    sim = Go1Sim(settings=DriverSettings(kp=0.0, kd=0.0, damping_kd=0.0))
    sim.set_gains(0.0, 0.0)
    for _ in range(1000):
        sim.set_command(JointCommand(np.zeros(12), np.zeros(12), np.zeros(12), sim.time))
        sim.step_control()
        if sim.fallen:
            break
    assert sim.fallen and sim.counters["falls"] == 1


def test_walking_into_an_obstacle_counts_contact_steps():
    sim = Go1Sim(obstacles=[(0.3, 0.0, 0.1)])   # a post inside the robot's front legs
    run_stand(sim, 0.2)
    assert sim.counters["obstacle_contact_steps"] > 0


def test_settings_and_gains_validation_name_the_field():
    with pytest.raises(ValueError, match="control_dt"):
        DriverSettings(physics_dt=0.001, control_dt=0.0025)
    with pytest.raises(ValueError, match="command_timeout"):
        DriverSettings(command_timeout=-1.0)
    with pytest.raises(ValueError, match="kp"):
        per_joint("kp", [1.0, 2.0])
    with pytest.raises(ValueError, match="kd"):
        per_joint("kd", [1.0, -2.0, 3.0])
