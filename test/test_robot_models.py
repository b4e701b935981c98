"""One Go1 description, two engines: Pinocchio and MuJoCo agree on kinematics and mass."""

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from legged_density_planner.common import robot
from mujoco_bridge import model as mjmodel


@pytest.fixture(scope="module")
def engines():
    mj = mjmodel.build_spec().compile()
    return robot.pinocchio_model(), mj, mjmodel.indices(mj)


def test_urdf_is_found_from_the_installed_package():
    path = robot.go1_urdf_path()
    assert path.is_file() and "example-robot-data" in str(path) and "site-packages" in str(path)


def test_limits_come_from_the_urdf(engines):
    pmodel, mj, ix = engines
    limits = robot.urdf_joint_limits()
    expected = np.tile([23.7, 23.7, 35.55], 4)
    np.testing.assert_allclose(limits.effort, expected)
    np.testing.assert_allclose(pmodel.effortLimit[6:], expected)
    np.testing.assert_allclose(mj.actuator_forcerange[ix.actuator, 1], expected)     # the PD actuators' force
    np.testing.assert_allclose(mj.actuator_forcerange[ix.actuator, 0], -expected)
    assert mj.actuator_forcelimited[ix.actuator].all() and not mj.actuator_ctrllimited[ix.actuator].any()
    np.testing.assert_allclose(mj.dof_damping[ix.qvel], limits.damping)
    np.testing.assert_allclose(mj.dof_frictionloss[ix.qvel], limits.friction)
    np.testing.assert_allclose(mj.jnt_range[[mj.dof_jntid[d] for d in ix.qvel]],
                               np.column_stack([limits.lower, limits.upper]))


def test_orders_differ_and_are_mapped_by_name(engines):
    _, mj, ix = engines
    mj_order = [mj.joint(int(mj.dof_jntid[d])).name for d in sorted(ix.qvel)]
    assert mj_order[:3] == ["FR_hip_joint", "FR_thigh_joint", "FR_calf_joint"]
    assert robot.JOINT_NAMES[:3] == ("FL_hip_joint", "FL_thigh_joint", "FL_calf_joint")
    perm = robot.permutation(mj_order, robot.JOINT_NAMES)
    assert [mj_order[i] for i in perm] == list(robot.JOINT_NAMES)


def test_total_mass_agrees(engines):
    pmodel, mj, _ = engines
    assert robot.total_mass() == pytest.approx(13.1005, abs=1e-3)
    # MuJoCo drops only the URDF's 1e-6 kg dummy base inertia.
    assert mj.body_mass.sum() == pytest.approx(robot.total_mass(), abs=2e-6)


def test_feet_and_com_agree_in_50_random_configurations(engines):
    pmodel, mj, ix = engines
    pdata, mdata = pmodel.createData(), mujoco.MjData(mj)
    rng = np.random.default_rng(7)
    limits = robot.urdf_joint_limits()
    foot_ids = [pmodel.getFrameId(f) for f in robot.FOOT_FRAMES]
    for _ in range(50):
        pos = rng.uniform([-2, -2, 0.1], [2, 2, 0.6])
        quat = rng.normal(size=4)
        quat /= np.linalg.norm(quat)                       # x, y, z, w
        joints = rng.uniform(np.maximum(limits.lower, -3), np.minimum(limits.upper, 3))
        q = robot.pin_q(pos, quat, joints)
        pin.framesForwardKinematics(pmodel, pdata, q)
        com_pin = pin.centerOfMass(pmodel, pdata, q)
        mdata.qpos[:3] = pos
        mdata.qpos[3:7] = [quat[3], quat[0], quat[1], quat[2]]
        mdata.qpos[ix.qpos] = joints
        mujoco.mj_kinematics(mj, mdata)
        mujoco.mj_comPos(mj, mdata)
        feet_pin = np.array([pdata.oMf[i].translation for i in foot_ids])
        feet_mj = mdata.site_xpos[ix.foot_site]
        np.testing.assert_allclose(feet_mj, feet_pin, atol=1e-3)
        com_mj = mdata.subtree_com[ix.base_body]
        np.testing.assert_allclose(com_mj, com_pin, atol=1e-3)


def test_foot_sphere_radius(engines):
    _, mj, ix = engines
    np.testing.assert_allclose(mj.geom_size[ix.foot_geom, 0], robot.FOOT_RADIUS)


def test_nominal_stand_matches_srdf():
    base, joints = robot.srdf_standing_pose()
    height, stand = robot.nominal_stand()
    np.testing.assert_allclose(stand, joints)
    assert 0.25 < height < 0.30


def test_static_stand_torques_hold_the_robot_in_mujoco():
    """Pinocchio's static torques hold the MuJoCo Go1 up even with very soft PD gains."""
    from mujoco_bridge.sim import DriverSettings, Go1Sim
    from legged_density_planner.common.interfaces import JointCommand

    tau = robot.static_stand_torques()
    assert tau.shape == (12,) and np.all(np.abs(tau) < robot.urdf_joint_limits().effort)
    height, q = robot.nominal_stand()
    results = {}
    for label, ff in (("feedforward", tau), ("none", np.zeros(12))):
        sim = Go1Sim(settings=DriverSettings(kp=8.0, kd=0.3))
        for _ in range(1000):
            sim.set_command(JointCommand(q, np.zeros(12), ff, sim.time))
            sim.step_control()
        results[label] = sim.state().base_pos[2]
    assert abs(results["feedforward"] - height) < 0.005
    assert height - results["none"] > 0.03     # without it the same gains sag
