"""The state estimator: the Kalman filter against known trajectories (no MuJoCo), the leg
kinematics and the IMU against MuJoCo, faults, the node on its own, and (slow) the filter's
consistency and accuracy on a trot in MuJoCo."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
from nav_msgs.msg import Odometry
from rclpy.parameter import Parameter

from legged_density_planner.common import robot
from legged_density_planner.common.interfaces import ImuReading, JointCommand, MpcOutput, SensorReadings
from legged_density_planner.common.rotations import quat_to_matrix, quat_xyzw_to_rpy, yaw_quat_xyzw
from legged_density_planner.ros import codec as ros_codec, topics
from legged_density_planner.ros.qos import RELIABLE
from mujoco_bridge.loop import ControlLoop, robot_state
from mujoco_bridge.sensors import SensorNoise
from mujoco_bridge.sim import Go1Sim
from mujoco_bridge.stand import StandController
from ros_helpers import Recorder, spin_until
from state_estimator.estimator import EstimatorSettings, StateEstimator, imu_fault, unjoined_sensors
from state_estimator.estimator_node import StateEstimatorNode
from state_estimator.kalman import GRAVITY, KalmanSettings, LinearKalmanFilter

CHI2_3_95 = 7.815     # 95 % quantile of chi^2 with 3 degrees of freedom
CHI2_3_025 = 0.216    # 2.5 % quantile


def _synthetic_walk(kf, seconds=4.0, dt=0.002, accel_noise=0.0, rng=None):
    """A base moving with a(t) = (0.3 sin t, 0.2 cos 2t, 0) over four planted feet; the filter
    is fed the exact relative foot positions and velocities (plus noise on the acceleration)."""
    feet = np.array([[0.2, 0.15, 0.02], [0.2, -0.15, 0.02], [-0.2, 0.15, 0.02], [-0.2, -0.15, 0.02]])
    p, v = np.array([0.0, 0.0, 0.3]), np.zeros(3)
    kf.initialize(p, feet - p)
    stance = np.ones(4, bool)
    errors = []
    for k in range(int(seconds / dt)):
        t = k * dt
        a = np.array([0.3 * math.sin(t), 0.2 * math.cos(2 * t), 0.0])
        p = p + v * dt + 0.5 * a * dt * dt
        v = v + a * dt
        measured = a + (rng.normal(0, accel_noise, 3) if rng is not None else 0.0)
        kf.predict(measured, dt, stance)
        kf.correct(feet - p, -np.tile(v, (4, 1)), stance)    # u_i = -v for planted feet
        errors.append((kf.position - p, kf.velocity - v, kf.P[3:6, 3:6].copy()))
    return errors


def test_filter_follows_a_known_trajectory_exactly_without_noise():
    kf = LinearKalmanFilter()
    errors = _synthetic_walk(kf)
    pos_err = max(np.abs(e[0]).max() for e in errors)
    vel_err = max(np.abs(e[1]).max() for e in errors)
    assert pos_err < 1e-9 and vel_err < 1e-9


def test_filter_is_consistent_on_noisy_acceleration():
    """With the acceleration noise the filter assumes, the velocity NEES stays in its chi^2 bounds."""
    dt, sigma = 0.002, 0.5
    kf = LinearKalmanFilter(KalmanSettings(accel_noise=sigma * math.sqrt(dt)))   # white noise of std sigma per sample
    errors = _synthetic_walk(kf, dt=dt, accel_noise=sigma, rng=np.random.default_rng(3))
    nees = np.array([e_v @ np.linalg.solve(P, e_v) for _, e_v, P in errors])
    assert np.mean(nees < CHI2_3_95) > 0.9
    assert CHI2_3_025 < nees.mean() < CHI2_3_95


def test_a_swing_foot_is_let_go_and_re_anchored_at_touchdown():
    kf = LinearKalmanFilter()
    feet = np.array([[0.2, 0.15, 0.02], [0.2, -0.15, 0.02], [-0.2, 0.15, 0.02], [-0.2, -0.15, 0.02]])
    p = np.array([0.0, 0.0, 0.3])
    kf.initialize(p, feet - p)
    moved = feet.copy()
    moved[0] += [0.1, 0.0, 0.0]            # foot 0 stepped 10 cm forward while in swing
    swing = np.array([False, True, True, True])
    for _ in range(50):
        kf.predict(np.zeros(3), 0.002, swing)
        kf.correct(moved - p, np.zeros((4, 3)), swing)
    assert np.allclose(kf.feet[0], moved[0], atol=5e-3)           # followed the kinematics
    assert np.allclose(kf.position, p, atol=1e-4)                  # the base did not follow the foot


def test_settings_refuse_bad_values_naming_them():
    with pytest.raises(ValueError, match="accel_noise"):
        KalmanSettings(accel_noise=-1.0)
    with pytest.raises(ValueError, match="swing_factor"):
        KalmanSettings(swing_factor=0.5)
    with pytest.raises(ValueError, match="imu_timeout"):
        EstimatorSettings(imu_timeout=float("nan"))
    with pytest.raises(ValueError, match="gyro_bias"):
        SensorNoise(gyro_bias=[0.0, 0.0])


class StandingSim(Go1Sim):
    """A Go1 at (0.5, -0.3), yaw 0.7, that holds the SRDF stance: the stand command is sent
    again before every control step (the driver damps after command_timeout without one)."""

    def __init__(self, noise=None):
        super().__init__(sensor_noise=noise)
        height, self._stand = robot.nominal_stand()
        self._tau = robot.static_stand_torques()
        self.reset([0.5, -0.3, height], yaw=0.7)

    def step_control(self):
        self.set_command(JointCommand(self._stand, np.zeros(12), self._tau, self.time))
        return super().step_control()


def _standing_sim(noise=None):
    return StandingSim(noise)


def test_imu_reads_mujocos_orientation_rate_and_specific_force():
    sim = _standing_sim()
    for _ in range(200):
        st = sim.step_control()
    imu = st.sensors.imu
    # orientation and rate are those of the base (one physics step old); at rest a = 0: f = -g
    assert abs(abs(float(np.dot(imu.quat, st.base_quat))) - 1.0) < 1e-4
    assert np.allclose(imu.gyro, st.base_ang_vel, atol=0.05)
    assert np.allclose(quat_to_matrix(imu.quat) @ imu.accel, -GRAVITY, atol=0.3)


def test_sensor_noise_has_the_configured_spread_and_bias_and_repeats_with_its_seed():
    noise = SensorNoise(gyro_noise_density=2.4e-4, accel_noise_density=1.7e-3, gyro_bias=[0.01, 0.0, 0.0],
                        orientation_noise=0.001, seed=5)
    clean, noisy, again = _standing_sim(), _standing_sim(noise), _standing_sim(noise)
    gyro_err, first = [], []
    for _ in range(400):
        a, b, c = clean.step_control(), noisy.step_control(), again.step_control()
        gyro_err.append(b.sensors.imu.gyro - a.sensors.imu.gyro)
        first.append(np.array_equal(b.sensors.imu.accel, c.sensors.imu.accel))
    gyro_err = np.array(gyro_err)
    expected_std = 2.4e-4 / math.sqrt(clean.settings.control_dt)
    assert all(first)                                            # the same seed, the same noise
    assert abs(gyro_err[:, 0].mean() - 0.01) < 3 * expected_std / math.sqrt(len(gyro_err))
    assert 0.8 < gyro_err[:, 1].std() / expected_std < 1.2


def test_leg_kinematics_put_the_feet_where_mujoco_has_them():
    sim = _standing_sim()
    est = StateEstimator(initial_xy=(0.5, -0.3))
    for _ in range(100):
        st = sim.step_control()
    r_b, _, _ = est.kin.relative(st.q, st.dq)
    R = quat_to_matrix(st.base_quat)
    assert np.allclose(st.base_pos + r_b @ R.T, st.foot_pos, atol=1e-6)


def test_standing_estimate_matches_the_truth():
    sim = _standing_sim(SensorNoise(gyro_noise_density=2.4e-4, accel_noise_density=1.7e-3, orientation_noise=0.001))
    est = StateEstimator(initial_xy=(0.5, -0.3))
    for _ in range(1000):
        st = sim.step_control()
        out = est.update(st.sensors, None)
    assert not out.fault and out.stance.all()
    assert np.linalg.norm(out.state.base_pos - st.base_pos) < 0.01
    assert np.linalg.norm(out.state.base_lin_vel - st.base_lin_vel) < 0.02
    assert abs(out.state.yaw - 0.7) < 0.01


def _readings(t, quat=(0, 0, 0, 1), gyro=(0, 0, 0), accel=(0, 0, 9.81), imu_t=None, q=None):
    _, stand = robot.nominal_stand()
    imu = ImuReading(t if imu_t is None else imu_t, np.array(quat, float), np.array(gyro, float),
                     np.array(accel, float))
    return SensorReadings(t, imu, stand if q is None else q, np.zeros(12), np.tile([0.0, 0.0, 40.0], (4, 1)))


@pytest.mark.parametrize("bad, reason", [
    (dict(gyro=(math.nan, 0, 0)), "imu gyro is not finite"),
    (dict(accel=(0, math.inf, 0)), "imu accel is not finite"),
    (dict(quat=(0, 0, 0, 3.0)), "not 1"),
    (dict(imu_t=0.5), "imu stale"),
    (dict(q=np.full(12, math.nan)), "encoder q"),
])
def test_bad_or_stale_sensors_are_a_fault_and_the_last_good_state_is_kept(bad, reason):
    est = StateEstimator()
    good = est.update(_readings(1.0), None)
    assert reason in imu_fault(_readings(1.002, **bad), 0.02)
    out = est.update(_readings(1.002, **bad), None)
    assert reason in out.fault and est.counters["faults"] == 1
    assert np.array_equal(out.state.base_pos, good.state.base_pos) and out.state.t == 1.002
    assert np.all(np.isfinite(out.state.base_lin_vel))
    back = est.update(_readings(1.004), None)
    assert back.fault == "" and est.fault == ""


def test_an_imu_fault_in_the_loop_stands_the_robot_and_the_mpc_is_not_fed():
    """The loop with a stand controller and a 'walking' MPC stand-in: from the first NaN of the
    IMU on, the controller is called without MPC output (its safe stand) and the MPC gets no
    state, also once the IMU is good again (the fault latches)."""
    sim = _standing_sim()

    class Feed:
        submitted = []

        def due(self, t):
            return True

        def submit(self, state):
            self.submitted.append(state.t)

        def ready(self, t):
            return True

        def latest(self):
            return SimpleNamespace(contacts_at=lambda t: np.ones(4, bool))

    calls = []

    class Controller:
        def __init__(self):
            self.stand = StandController()

        def update(self, state, mpc):
            calls.append((state.t, mpc))
            return self.stand.update(state, None)

    feed = Feed()
    loop = ControlLoop(sim, Controller(), feed, StateEstimator(initial_xy=(0.5, -0.3)))
    for _ in range(50):
        loop.tick(wait_for_mpc=False)
    sim.sensors.fault = "nan"
    loop.tick(wait_for_mpc=False)      # this tick's sample was taken before the fault
    n_fed = len(feed.submitted)
    for _ in range(100):
        loop.tick(wait_for_mpc=False)
    assert len(feed.submitted) == n_fed                           # not fed while faulty
    assert "imu gyro is not finite" in loop.estimate.fault
    sim.sensors.fault = None
    for _ in range(50):
        loop.tick(wait_for_mpc=False)
    assert loop.estimate.fault == "" and "imu gyro is not finite" in loop.fault   # latched
    assert len(feed.submitted) == n_fed and not sim.fallen


def test_a_frozen_imu_is_stale_after_its_timeout():
    sim = _standing_sim()
    est = StateEstimator(EstimatorSettings(imu_timeout=0.02))
    for _ in range(20):
        est.update(sim.step_control().sensors, None)
    sim.sensors.fault = "frozen"
    faults = [est.update(sim.step_control().sensors, None).fault for _ in range(20)]
    assert faults[:10] == [""] * 10 and "imu stale" in faults[-1]


def _node_with_sensor_publishers(executor, overrides, keep_status=False):
    """A StateEstimatorNode on its own, and a Recorder that publishes its three sensor topics
    and keeps every /odom (and status) it answers with."""
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import Imu, JointState

    node = StateEstimatorNode(context=executor.context, parameter_overrides=overrides)
    rec = Recorder(executor.context, [(topics.ODOM, Odometry, RELIABLE),
                                      (topics.ESTIMATOR_STATUS, DiagnosticArray, RELIABLE)],
                   keep_all=(topics.ODOM,) + ((topics.ESTIMATOR_STATUS,) if keep_status else ()))
    pub = rec.create_publisher
    pubs = {topics.IMU: pub(Imu, topics.IMU, RELIABLE), topics.JOINT_STATES: pub(JointState, topics.JOINT_STATES, RELIABLE),
            topics.FOOT_CONTACTS: pub(JointState, topics.FOOT_CONTACTS, RELIABLE)}
    for n in (node, rec):
        executor.add_node(n)
    spin_until(executor, lambda: all(p.get_subscription_count() for p in pubs.values()), timeout=10)
    return node, rec, pubs


def test_the_node_on_its_own_publishes_odom_from_the_sensor_topics(executor):
    """/imu, /joint_states and /foot_contacts of one stamp in, /odom of that stamp out with the
    filter's covariance; a NaN IMU message gives no /odom and a fault on the status."""
    from trajectory_msgs.msg import JointTrajectory

    node, rec, pubs = _node_with_sensor_publishers(executor, [Parameter("initial_pose", value=[1.0, 2.0, 0.0])])
    _, stand = robot.nominal_stand()

    def send(t, gyro=(0.0, 0.0, 0.0)):
        reading = ImuReading(t, np.array(yaw_quat_xyzw(0.0)), np.array(gyro), np.array([0.0, 0.0, 9.81]))
        pubs[topics.IMU].publish(ros_codec.imu(reading))
        pubs[topics.JOINT_STATES].publish(ros_codec.joint_state(t, stand, np.zeros(12), np.zeros(12)))
        pubs[topics.FOOT_CONTACTS].publish(ros_codec.foot_contacts(t, np.ones(4, bool), np.tile([0, 0, 40.0], (4, 1))))

    for k in range(5):      # one tick at a time: the subscriptions keep the newest message only
        send(0.002 * k)
        spin_until(executor, lambda: len(rec.all[topics.ODOM]) == k + 1, timeout=10)
    last = rec.all[topics.ODOM][-1]
    pos, _, _, _ = ros_codec.odometry_arrays(last)
    assert abs(pos[0] - 1.0) < 1e-3 and abs(pos[1] - 2.0) < 1e-3
    assert ros_codec.from_time(last.header.stamp) == pytest.approx(0.008)
    assert last.pose.covariance[0] > 0 and np.isfinite(last.twist.covariance).all()
    # the MPC's schedule (its planned stance) comes in on /mpc/solution: rear legs in swing
    contacts = np.tile([True, True, False, False], (4, 1))
    plan = MpcOutput(t0=0.0, dt=0.03, forces=np.zeros((4, 12)), contacts=contacts, states=np.zeros((5, 12)),
                     swing=(None,) * 4, stance_now=contacts[0], gait="trot", ok=True, status="ok", timings_ms={})
    pub_plan = rec.create_publisher(JointTrajectory, topics.MPC_SOLUTION, RELIABLE)
    spin_until(executor, lambda: pub_plan.get_subscription_count() > 0, timeout=10)
    pub_plan.publish(ros_codec.mpc_solution(plan, 0.03))
    spin_until(executor, lambda: node.planned is not None, timeout=10)
    send(0.008 + 1e-3)
    spin_until(executor, lambda: len(rec.all[topics.ODOM]) == 6, timeout=10)
    assert node.estimator.last.stance.tolist() == [True, True, False, False]
    send(0.010, gyro=(math.nan, 0.0, 0.0))

    def refusal_reported():     # refused at the node's boundary, before the filter (which keeps its state)
        status = rec.last.get(topics.ESTIMATOR_STATUS)
        return status is not None and ros_codec.status_values(status)["last_refused"].startswith(
            "/imu: angular_velocity.x must be finite")

    spin_until(executor, refusal_reported, timeout=10)
    assert len(rec.all[topics.ODOM]) == 6       # none for the faulty readings
    send(0.012)
    spin_until(executor, lambda: len(rec.all[topics.ODOM]) == 7, timeout=10)


def test_unjoined_sensors_names_the_late_or_missing_kind():
    kinds = ("imu", "joints", "contacts")
    assert unjoined_sensors({"imu": 1.0, "joints": 1.0}, kinds, 0.998, 0.02) == (1.0, [])      # arriving
    assert unjoined_sensors({"imu": 0.9, "joints": 1.0, "contacts": 1.0}, kinds, 0.9, 0.02) == (1.0, ["imu"])
    assert unjoined_sensors({"imu": 0.985, "joints": 1.0, "contacts": 1.0}, kinds, 0.98, 0.02) == (1.0, [])
    assert unjoined_sensors({"joints": 1.0, "contacts": 1.0}, kinds, 0.95, 0.02) == (1.0, ["imu"])  # missing
    assert unjoined_sensors({"imu": 1.1, "joints": 1.0}, kinds, 1.0, 0.02) == (1.1, ["joints", "contacts"])


def test_the_node_on_its_own_reports_a_stale_imu_that_keeps_ticks_from_joining(executor):
    """Issue "Four defects...", 2: an IMU whose stamp stops advancing (0.1 s older than the
    tick at the end, inside the 1 s every state input may have) was joined with nothing, so
    the node published no /odom and said OK. Now each tick not joined within imu_timeout is a
    counted fault, WARN on the status naming /imu, the status never OK while no /odom goes
    out, and the next joined tick ends it."""
    from legged_density_planner.ros.spin import spin_until_idle

    node, rec, pubs = _node_with_sensor_publishers(executor, [], keep_status=True)
    _, stand = robot.nominal_stand()

    def send(t, imu_t):
        reading = ImuReading(imu_t, np.array(yaw_quat_xyzw(0.0)), np.zeros(3), np.array([0.0, 0.0, 9.81]))
        pubs[topics.IMU].publish(ros_codec.imu(reading))
        pubs[topics.JOINT_STATES].publish(ros_codec.joint_state(t, stand, np.zeros(12), np.zeros(12)))
        pubs[topics.FOOT_CONTACTS].publish(ros_codec.foot_contacts(t, np.ones(4, bool), np.tile([0, 0, 40.0], (4, 1))))
        for _ in range(3):      # in one process a message is handed over before publish returns
            spin_until_idle(executor)

    dt, frozen_at = 0.002, 0.010
    for k in range(6):
        send(k * dt, k * dt)
    assert len(rec.all[topics.ODOM]) == 6
    statuses = len(rec.all[topics.ESTIMATOR_STATUS])
    ticks = [round(frozen_at + k * dt, 6) for k in range(1, 51)]      # to 0.11 s: the IMU 0.1 s behind
    for t in ticks:
        send(t, frozen_at)
    assert len(rec.all[topics.ODOM]) == 6                          # no tick joined
    late = [t for t in ticks if t - frozen_at > node.p["imu_timeout"] + 1e-9]
    assert node.estimator.counters["faulty_ticks"] == len(late) and node.estimator.counters["faults"] == 1
    assert node.estimator.fault.startswith("sensors not joined: /imu late for the tick at t = 0.1100 s")
    after = [ros_codec.status_values(m) | {"level": m.status[0].level} for m in rec.all[topics.ESTIMATOR_STATUS][statuses:]]
    assert after and all(v["fault"].startswith("sensors not joined: /imu late") for v in after), after
    assert all(v["level"] == b"\x01" for v in after)              # WARN, never OK
    send(ticks[-1] + dt, ticks[-1] + dt)                           # the IMU comes again
    assert len(rec.all[topics.ODOM]) == 7 and node.estimator.fault == ""
    last = rec.all[topics.ESTIMATOR_STATUS][-1]
    assert last.status[0].level == b"\x00" and int(ros_codec.status_values(last)["faulty_ticks"]) == len(late)


def test_parameters_set_at_run_time_reach_the_filter_and_bad_ones_are_refused(executor):
    node = StateEstimatorNode(context=executor.context)
    executor.add_node(node)
    assert node.set_parameters([Parameter("foot_velocity_noise", value=0.5)])[0].successful
    assert node.estimator.filter.measurement_variance(np.ones(4, bool))[12] == pytest.approx(0.25)
    for name, value in (("foot_velocity_noise", -1.0), ("swing_factor", 0.5), ("accel_noise", math.nan)):
        result = node.set_parameters([Parameter(name, value=value)])[0]
        assert not result.successful and name in result.reason, (name, result.reason)
    assert node.p["foot_velocity_noise"] == 0.5
    assert node.estimator.filter.measurement_variance(np.ones(4, bool))[12] == pytest.approx(0.25)


# Sim 6 s: 3 s straight and 2 s turning after the 1 s start: the NEES statistics need 2500 ticks.
@pytest.mark.slow
def test_on_a_trot_the_estimate_is_consistent_and_close_to_the_truth(executor):
    """The control loop walks on the estimate (sensor noise at its defaults): a trot forward and
    a turn. Velocity NEES: at least 95 % of ticks under the chi^2_3 95 % bound and its mean
    inside the two-sided 95 % interval of one sample; errors well inside the issue's bounds."""
    from stack_helpers import Walker

    w = Walker(executor)
    loop = w.bridge.loop
    rows = []
    step = loop._apply_and_step

    def logged(cmd, t):
        step(cmd, t)
        est, truth = loop.estimate, robot_state(loop.state)
        e_v = est.state.base_lin_vel - truth.base_lin_vel
        tilt = quat_xyzw_to_rpy(est.state.base_quat)[:2] - quat_xyzw_to_rpy(truth.base_quat)[:2]
        rows.append([truth.t, *(est.state.base_pos - truth.base_pos), *e_v,
                     float(e_v @ np.linalg.solve(est.velocity_cov, e_v)), float(np.degrees(np.linalg.norm(tilt)))])

    loop._apply_and_step = logged
    w.start_trotting()
    w.command(0.5, 0.0, 0.0)
    w.run_until(4.0)
    w.command(0.3, 0.0, 0.4)
    w.run_until(6.0)
    assert not w.bridge.sim.fallen
    a = np.array(rows)
    walking = a[a[:, 0] > 1.0]
    nees = walking[:, 7]
    assert np.mean(nees < CHI2_3_95) >= 0.95, np.mean(nees < CHI2_3_95)
    assert CHI2_3_025 < nees.mean() < 9.35, nees.mean()
    assert np.hypot(a[-1, 1], a[-1, 2]) < 0.05                     # horizontal drift over the walk
    assert np.sqrt(np.mean(np.sum(walking[:, 4:7] ** 2, axis=1))) < 0.05
    assert np.sqrt(np.mean(walking[:, 3] ** 2)) < 0.01
    assert np.sqrt(np.mean(walking[:, 8] ** 2)) < 0.5


# Sim 4.5 s: a trot to 2 s, the IMU broken for 0.4 s, 2.1 s of the stand it latches.
@pytest.mark.slow
def test_a_broken_imu_while_trotting_stands_the_robot_and_it_stays_standing(executor):
    """0.4 s of NaN from the IMU mid-trot: the estimator reports it, the loop latches the WBC's
    safe stand (the MPC is not fed any more), and the robot stands on, after the IMU is back too."""
    from stack_helpers import Walker

    w = Walker(executor)
    w.start_trotting()
    w.command(0.3, 0.0, 0.0)
    w.run_until(2.0)
    sensors, wbc, est = w.bridge.sim.sensors, w.wbc.controller, w.loop.estimator.estimator
    stand_ticks = wbc.counters["safe_stand_ticks"]
    sensors.fault = "nan"
    w.run_until(2.4)
    assert est.counters["faults"] == 1 and "imu gyro is not finite" in est.last_fault_reason
    assert "imu gyro is not finite" in w.bridge.loop.fault
    sensors.fault = None
    w.run_until(4.5)
    assert est.fault == "" and "imu gyro is not finite" in w.bridge.loop.fault    # good again, still latched
    assert wbc.counters["safe_stand_ticks"] - stand_ticks >= 0.98 * 2.5 / 0.002
    st = w.bridge.sim.state()
    assert not st.fallen and st.base_pos[2] > 0.2 and np.linalg.norm(st.base_lin_vel) < 0.05
    status = w.bridge.status_values()
    assert "imu gyro is not finite" in status["estimator_fault"]
