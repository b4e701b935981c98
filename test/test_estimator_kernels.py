"""The estimator's numba kernels against the numpy expressions they replaced (written out here),
to 1e-12, on random states, covariances, stance sets and leg readings."""

import numpy as np

from legged_density_planner.common.rotations import cross, quat_to_matrix
from state_estimator import kernels
from state_estimator.kalman import KalmanSettings, LinearKalmanFilter
from test_wbc_kernels import close_to_1e12 as _close

S = KalmanSettings()


def _random_filter_state(rng):
    x = rng.normal(size=18)
    L = rng.normal(size=(18, 18)) * 0.05
    P = L @ L.T + np.eye(18) * 1e-4
    stance = rng.random(4) < 0.6
    return x, P, stance


def test_predict_is_the_numpy_expression():
    rng = np.random.default_rng(11)
    for _ in range(20):
        x, P, stance = _random_filter_state(rng)
        a, dt = rng.normal(size=3) * 3, float(rng.uniform(0.001, 0.02))
        # the numpy of LinearKalmanFilter.predict before the kernel
        xe, Pe = x.copy(), P.copy()
        xe[0:3] += xe[3:6] * dt + 0.5 * a * dt * dt
        xe[3:6] += a * dt
        Pe[0:3, :] += dt * Pe[3:6, :]
        Pe[:, 0:3] += dt * Pe[:, 3:6]
        qa, i3 = S.accel_noise ** 2, np.arange(3)
        Pe[i3, i3] += qa * dt ** 3 / 3.0
        Pe[i3, i3 + 3] += qa * dt ** 2 / 2.0
        Pe[i3 + 3, i3] += qa * dt ** 2 / 2.0
        Pe[i3 + 3, i3 + 3] += qa * dt
        foot_q = np.where(stance, 1.0, S.swing_factor) * (S.foot_drift ** 2 * dt)
        Pe[np.arange(6, 18), np.arange(6, 18)] += np.repeat(foot_q, 3)
        kernels.predict(x, P, a, dt, stance, S.accel_noise, S.foot_drift, S.swing_factor)
        _close(x, xe)
        _close(P, Pe)


def test_correct_is_the_numpy_expression():
    rng = np.random.default_rng(12)
    kf = LinearKalmanFilter(S)
    H = kf.H
    for _ in range(20):
        x, P, stance = _random_filter_state(rng)
        r, u = rng.normal(size=(4, 3)) * 0.3, rng.normal(size=(4, 3))
        # the numpy of LinearKalmanFilter.correct before the kernel
        y = np.concatenate([r.ravel(), (-u).ravel(), np.full(4, S.foot_radius)])
        factor = np.where(stance, 1.0, S.swing_factor)
        variance = kf._variance * np.concatenate([np.repeat(factor, 3), np.repeat(factor, 3), factor])
        innovation = y - H @ x
        PHt = P @ H.T
        Sm = H @ PHt + np.diag(variance)
        K = np.linalg.solve(Sm, PHt.T).T
        xe = x + K @ innovation
        IKH = np.eye(18) - K @ H
        Pe = IKH @ P @ IKH.T + (K * variance) @ K.T
        Pe = 0.5 * (Pe + Pe.T)
        got = kernels.correct(x, P, H, r, u, stance, kf._variance, S.swing_factor, S.foot_radius)
        _close(got, innovation)
        _close(x, xe)
        _close(P, Pe)
        assert np.array_equal(P, P.T)


def test_leg_measurements_are_the_numpy_expression():
    rng = np.random.default_rng(13)
    for _ in range(20):
        quat = rng.normal(size=4)
        R = quat_to_matrix(quat / np.linalg.norm(quat))
        gyro = rng.normal(size=3) * 2
        r_b, v_b, w_b = rng.normal(size=(4, 3)) * 0.3, rng.normal(size=(4, 3)), rng.normal(size=(4, 3)) * 5
        # the numpy of StateEstimator._estimate before the kernel
        r = r_b @ R.T
        rolling = cross((w_b + gyro) @ R.T, np.array([0.0, 0.0, S.foot_radius]))
        u = (v_b + cross(gyro, r_b)) @ R.T - rolling
        got_r, got_u = kernels.leg_measurements(R, gyro, r_b, v_b, w_b, S.foot_radius)
        _close(got_r, r)
        _close(got_u, u)
