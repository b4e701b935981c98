"""common.rotations against independent truths (numpy, Pinocchio)."""

import numpy as np
import pinocchio as pin
import pytest

from legged_density_planner.common import rotations as rot


@pytest.mark.parametrize("shape", [(3,), (4, 3), (17, 4, 3)])
def test_cross_is_numpys_cross_to_the_bit(shape):
    rng = np.random.default_rng(len(shape))
    a, b = rng.normal(size=shape), rng.normal(size=shape)
    assert np.array_equal(rot.cross(a, b), np.cross(a, b))
    assert np.array_equal(rot.cross(a, b[..., :1, :] if len(shape) > 1 else b), np.cross(a, b[..., :1, :]
                                                                                    if len(shape) > 1 else b))


def test_quaternion_rpy_and_yaw_agree_with_pinocchio():
    rng = np.random.default_rng(7)
    for _ in range(50):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        R = pin.Quaternion(q[3], q[0], q[1], q[2]).toRotationMatrix()
        np.testing.assert_allclose(rot.quat_to_matrix(q), R, atol=1e-12)
        np.testing.assert_allclose(rot.rpy_to_matrix(rot.quat_xyzw_to_rpy(q)), R, atol=1e-9)
        np.testing.assert_allclose(rot.yaw_of_quat(q), pin.rpy.matrixToRpy(R)[2], atol=1e-9)
    yaw = 2.5
    np.testing.assert_allclose(rot.quat_to_matrix(rot.yaw_quat_xyzw(yaw)), pin.rpy.rpyToMatrix(0, 0, yaw),
                               atol=1e-12)
    assert rot.wrap_angle(3 * np.pi) == pytest.approx(-np.pi)
    np.testing.assert_allclose(rot.skew([1.0, 2.0, 3.0]) @ [4.0, 5.0, 6.0], np.cross([1, 2, 3], [4, 5, 6]))
