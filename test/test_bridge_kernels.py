"""The driver's numba kernels against MuJoCo's own answers and the Python they replaced (written
out here): the per-step checks, the feet's contact forces (``mujoco.mj_contactForce``, both
friction cones) to 1e-12, and the IMU's sample and its noise draws (the same numbers, draw for
draw, as one ``normal`` call per vector made)."""

import math

import mujoco
import numpy as np
import pytest

from legged_density_planner.common import robot
from mujoco_bridge import kernels
from mujoco_bridge import model as mjmodel
from mujoco_bridge.sensors import SensorModel, SensorNoise
from mujoco_bridge.sim import Go1Sim, JointCommand

TOL = 1e-12


def _old_flags(sim):
    """The checks as the driver made them in Python before the kernel, as step_flags' bits."""
    d, ix = sim.data, sim.ix
    robots, obstacles, feet = set(ix.robot_geoms.tolist()), set(ix.obstacle_geoms.tolist()), set(ix.foot_geom.tolist())
    flags = 0
    if (np.abs(d.actuator_force[ix.actuator]) >= sim.effort_limit).any():
        flags |= kernels.CLIPPED
    for a, b in d.contact.geom.tolist():
        mine, other = (a, b) if a in robots else (b, a)
        if mine not in robots:
            continue
        if other in obstacles:
            flags |= kernels.TOUCHING_OBSTACLE
        elif other == ix.floor_geom and mine not in feet:
            flags |= kernels.OFF_FEET
    r = ix.root_qpos
    if d.qpos[r + 2] < sim.settings.fall_height:
        flags |= kernels.LOW
    _w, x, y, _z = d.qpos[r + 3:r + 7]
    if 1.0 - 2.0 * (x * x + y * y) < math.cos(sim.settings.fall_tilt):
        flags |= kernels.TIPPED
    return flags


def _flags(sim):
    d = sim.data
    return kernels.step_flags(d.actuator_force, sim._first_actuator, sim.effort_limit, d.contact.geom,
                              sim._geom_kind, d.qpos, sim.ix.root_qpos, sim.settings.fall_height,
                              sim._cos_fall_tilt)


def _episodes():
    """Go1Sims stepped into each of the checks' cases: standing, a post among the legs, a
    torque past the limits, dropped on its side (tipped), lying in damping (low, off its feet)."""
    height, stand = robot.nominal_stand()
    zero = np.zeros(12)
    post = Go1Sim(obstacles=[(0.3, 0.0, 0.1)])
    clipped = Go1Sim()
    side = Go1Sim()
    side.reset(base_pos=[0.0, 0.0, 0.5])
    side.data.qpos[side.ix.root_qpos + 3:side.ix.root_qpos + 7] = [math.cos(0.7), math.sin(0.7), 0.0, 0.0]
    lying = Go1Sim()
    for k in range(300):
        for sim in (post, clipped):
            tau = np.full(12, 100.0) if sim is clipped and k % 50 == 0 else robot.static_stand_torques()
            sim.set_command(JointCommand(stand, zero, tau, sim.time))
        for sim in (post, clipped, side, lying):
            sim.step_control()
            yield sim


def test_step_flags_are_the_python_checks_they_replaced():
    seen = 0
    for sim in _episodes():
        flags = _flags(sim)
        assert flags == _old_flags(sim)
        seen |= flags
    # every bit came up in these episodes (and so was compared)
    assert seen == (kernels.CLIPPED | kernels.TOUCHING_OBSTACLE | kernels.OFF_FEET | kernels.LOW | kernels.TIPPED)


@pytest.mark.parametrize("cone", ["elliptic", "pyramidal"])
def test_foot_forces_are_mujocos_contact_forces_in_the_world_frame(cone):
    settings = mjmodel.load_settings()
    settings["physics"]["cone"] = cone
    sim = Go1Sim(mujoco_settings=settings)
    assert sim._pyramidal == (cone == "pyramidal")
    rng = np.random.default_rng(4)
    height, stand = robot.nominal_stand()
    checked = 0
    for k in range(400):
        # a stand with random joint targets now and then: feet slide, lift and land
        q = stand + (rng.normal(size=12) * 0.3 if k % 40 > 30 else 0.0)
        sim.set_command(JointCommand(q, np.zeros(12), robot.static_stand_torques(), sim.time))
        sim.step_control()
        contact, force = sim.foot_contacts()
        expected_contact, expected = np.zeros(4, bool), np.zeros((4, 3))
        wrench = np.zeros(6)
        legs = {int(g): leg for leg, g in enumerate(sim.ix.foot_geom)}
        for i, (g1, g2) in enumerate(sim.data.contact.geom.tolist()):
            for g, sign in ((g1, -1.0), (g2, 1.0)):
                if g in legs:
                    mujoco.mj_contactForce(sim.model, sim.data, i, wrench)
                    expected[legs[g]] += sign * (sim.data.contact.frame[i].reshape(3, 3).T @ wrench[:3])
                    expected_contact[legs[g]] = True
        np.testing.assert_array_equal(contact, expected_contact)
        np.testing.assert_allclose(force, expected, rtol=0, atol=TOL * max(1.0, np.abs(expected).max()))
        checked += int(contact.sum())
    assert checked > 400                       # feet were in contact most of the time


def _quat_multiply(a, b):
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array([aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz])


def _small_rotation_quat(rotvec):
    angle = float(np.linalg.norm(rotvec))
    if angle < 1e-12:
        return np.array([0.0, 0.0, 0.0, 1.0])
    axis = rotvec / angle
    return np.concatenate([axis * math.sin(angle / 2), [math.cos(angle / 2)]])


class _OldSensors:
    """The sensor model's noise as it was drawn before the one-draw kernel: one ``normal`` call
    per vector, in the order encoders' positions, velocities, the IMU's orientation, gyro, accel."""

    def __init__(self, noise, sample_dt, address):
        self.n, self.dt, self.a = noise, sample_dt, address
        self.rng = np.random.default_rng(noise.seed)

    def _white(self, density):
        return np.zeros(3) if density == 0.0 else self.rng.normal(0.0, density / math.sqrt(self.dt), 3)

    def readings(self, sensordata, q, dq):
        n, a = self.n, self.a
        if n.joint_position_noise > 0.0:
            q = q + self.rng.normal(0.0, n.joint_position_noise, 12)
        if n.joint_velocity_noise > 0.0:
            dq = dq + self.rng.normal(0.0, n.joint_velocity_noise, 12)
        w, x, y, z = sensordata[a["imu_quat"]:a["imu_quat"] + 4]
        quat = np.array([x, y, z, w])
        if n.orientation_noise > 0.0:
            quat = _quat_multiply(quat, _small_rotation_quat(self.rng.normal(0.0, n.orientation_noise, 3)))
        gyro = sensordata[a["imu_gyro"]:a["imu_gyro"] + 3] + n.gyro_bias + self._white(n.gyro_noise_density)
        accel = sensordata[a["imu_accel"]:a["imu_accel"] + 3] + n.accel_bias + self._white(n.accel_noise_density)
        return q, dq, quat, gyro, accel


NOISES = [
    SensorNoise(),
    SensorNoise(gyro_noise_density=2.4e-4, accel_noise_density=1.7e-3, gyro_bias=[0.001, -0.001, 0.0005],
                accel_bias=[0.02, 0.0, -0.01], orientation_noise=0.001, seed=3),
    SensorNoise(accel_noise_density=1.7e-3, joint_velocity_noise=0.01, seed=7),
    SensorNoise(orientation_noise=0.3, joint_position_noise=0.002, joint_velocity_noise=0.01, seed=9),
]


@pytest.mark.parametrize("noise", NOISES, ids=["none", "imu", "accel+velocity", "orientation+encoders"])
def test_the_imu_sample_and_the_noise_draws_are_the_numpy_they_replaced(noise):
    sim = Go1Sim()
    model = SensorModel(sim.model, 0.002, noise)
    old = _OldSensors(noise, 0.002, model._address)
    rng = np.random.default_rng(1)
    data = mujoco.MjData(sim.model)
    for k in range(50):
        data.sensordata[:] = rng.normal(size=sim.model.nsensordata)
        q, dq = rng.normal(size=12), rng.normal(size=12)
        got = model.readings(data, q, dq, np.zeros((4, 3)))
        q_old, dq_old, quat, gyro, accel = old.readings(data.sensordata, q, dq)
        for actual, expected in ((got.q, q_old), (got.dq, dq_old), (got.imu.quat, quat), (got.imu.gyro, gyro),
                                 (got.imu.accel, accel)):
            np.testing.assert_allclose(actual, expected, rtol=0, atol=TOL * max(1.0, np.abs(expected).max()))


def test_a_frozen_imu_draws_no_imu_noise_and_a_nan_fault_still_does():
    noise = NOISES[3]                            # orientation and both encoders' noise
    sim = Go1Sim()
    model = SensorModel(sim.model, 0.002, noise)
    data = mujoco.MjData(sim.model)

    def draws_of_one_reading():
        before = np.random.default_rng()
        before.bit_generator.state = model.rng.bit_generator.state
        reading = model.readings(data, np.zeros(12), np.zeros(12), np.zeros((4, 3)))
        for n in range(40):
            if before.bit_generator.state == model.rng.bit_generator.state:
                return reading, n
            before.standard_normal()
        raise AssertionError("more than 40 draws")

    first, n_first = draws_of_one_reading()
    model.fault = "frozen"
    frozen, n_frozen = draws_of_one_reading()
    assert frozen.imu is first.imu and not np.array_equal(frozen.q, first.q)
    assert (n_first, n_frozen) == (27, 24)          # the frozen IMU's orientation noise is not drawn
    model.fault = "nan"
    broken, n_broken = draws_of_one_reading()
    assert n_broken == 27 and np.isnan(broken.imu.gyro).all() and np.isfinite(broken.imu.quat).all()
