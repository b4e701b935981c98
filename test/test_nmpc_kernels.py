"""The NMPC's numba kernel against the numpy it replaced (the model's own numpy dynamics, node
after node), to 1e-12 of the largest entry, on random states and horizons."""

import numpy as np

from centroidal_nmpc import kernels
from centroidal_nmpc.model import NX, from_pinocchio

TOL = 1e-12
MODEL = from_pinocchio()


def close_to_1e12(actual, expected):
    actual, expected = np.asarray(actual), np.asarray(expected)
    assert actual.shape == expected.shape
    scale = max(1.0, float(np.max(np.abs(expected))))
    np.testing.assert_allclose(actual, expected, rtol=0, atol=TOL * scale)


def _horizon(rng, n=17, spread=1.0):
    """x0, U (n, 12), feet (n, 4, 3) about a trotting Go1's; ``spread`` scales the deviations."""
    x0 = np.concatenate([rng.normal(size=3) * 0.02 * spread + [0, 0, 0.3], rng.normal(size=3) * 0.1 * spread,
                         rng.normal(size=3) * 5.0, rng.normal(size=3) * 0.05 * spread])
    U = rng.normal(size=(n, 12)) * 2 * spread + np.tile([0, 0, 32.0], 4)
    feet = rng.normal(size=(n, 4, 3)) * 0.03 * spread + [[0.19, 0.13, 0], [0.19, -0.13, 0], [-0.19, 0.13, 0],
                                                          [-0.19, -0.13, 0]]
    return x0, U, feet


def test_the_rollout_is_the_models_numpy_dynamics_node_after_node():
    rng = np.random.default_rng(7)
    dt = 0.03
    # one node from states far from the stand (tilted, spinning): the dynamics themselves
    for _ in range(200):
        x0, U, feet = _horizon(rng, n=1, spread=4.0)
        close_to_1e12(kernels.rollout(x0, U, feet, dt, MODEL.mass, MODEL.gravity, MODEL.inertia_body_inv),
                      np.stack([x0, MODEL.step(x0, U[0], feet[0], dt)]))
    # a whole horizon about the stand (far from it a horizon of Euler steps amplifies round-off)
    for _ in range(20):
        x0, U, feet = _horizon(rng)
        expected = np.empty((len(U) + 1, NX))       # CentroidalNMPC.rollout before the kernel
        expected[0] = x0
        for k in range(len(U)):
            expected[k + 1] = MODEL.step(expected[k], U[k], feet[k], dt)
        got = kernels.rollout(x0, U, feet, dt, MODEL.mass, MODEL.gravity, MODEL.inertia_body_inv)
        close_to_1e12(got, expected)
    # strided views (a slice of a longer horizon, the feet as the controller hands them) are taken as they are
    got = kernels.rollout(x0[::1], U[::2], feet[::2], dt, MODEL.mass, MODEL.gravity, MODEL.inertia_body_inv)
    assert got.shape == (len(U[::2]) + 1, NX) and np.all(np.isfinite(got))


def test_the_node_maps_are_the_models_numpy_step_from_each_node():
    """kernels.steps (a multiple-shooting SQP's x_k + dt f(x_k, u_k)) against CentroidalModel.step
    from every node's own state, far from the stand too, and strided inputs as they come."""
    rng = np.random.default_rng(5)
    dt = 0.03
    for spread in (1.0, 4.0):
        for _ in range(30):
            x0, U, feet = _horizon(rng, spread=spread)
            X = x0 + rng.normal(size=(len(U), NX)) * 0.05 * spread       # unrelated states at the nodes
            expected = np.stack([MODEL.step(X[k], U[k], feet[k], dt) for k in range(len(U))])
            close_to_1e12(kernels.steps(X, U, feet, dt, MODEL.mass, MODEL.gravity, MODEL.inertia_body_inv), expected)
    got = kernels.steps(X[::2], U[::2], feet[::2], dt, MODEL.mass, MODEL.gravity, MODEL.inertia_body_inv)
    close_to_1e12(got, expected[::2])


def test_the_linearisation_is_the_models_numpy_jacobians_at_every_node():
    """kernels.step_jacobians against CentroidalModel.step_jacobians_batch (whose analytic
    Jacobians test_nmpc_core.py checks against finite differences), far from the stand too."""
    rng = np.random.default_rng(11)
    dt = 0.03
    for spread in (1.0, 4.0):
        for _ in range(50):
            x0, U, feet = _horizon(rng, spread=spread)
            X = kernels.rollout(x0, U, feet, dt, MODEL.mass, MODEL.gravity, MODEL.inertia_body_inv)[:-1]
            A, B = kernels.step_jacobians(X, U, feet, dt, MODEL.mass, MODEL.inertia_body_inv)
            A_ref, B_ref = MODEL.step_jacobians_batch(X, U, feet, dt)
            close_to_1e12(A, A_ref)
            close_to_1e12(B, B_ref)


def test_the_dynamics_rows_are_scipys_csc_of_the_blocks():
    """kernels.dynamics_constraints against the same rows assembled from (row, column, value)
    triplets by scipy (I on the diagonal, -A_k and -B_k of the stance forces), on random
    stance sets: the same entries, the same order (so the QP is the same to the last bit)."""
    import scipy.sparse as sp

    rng = np.random.default_rng(13)
    dt, n = 0.03, 17
    for _ in range(30):
        x0, U, feet = _horizon(rng)
        X = kernels.rollout(x0, U, feet, dt, MODEL.mass, MODEL.gravity, MODEL.inertia_body_inv)[:-1]
        A, B = kernels.step_jacobians(X, U, feet, dt, MODEL.mass, MODEL.inertia_body_inv)
        A[rng.random(A.shape) < 0.05] = 0.0                          # exact zeros are left out
        stance = np.flatnonzero(rng.random(4 * n) < 0.6)
        force = (3 * stance[:, None] + np.arange(3)).ravel()
        nx, nu = n * NX, force.size
        rows, cols, vals = list(range(nx)), list(range(nx)), [1.0] * nx
        for k in range(1, n):
            for r, c in zip(*np.nonzero(A[k])):
                rows.append(k * NX + r), cols.append((k - 1) * NX + c), vals.append(-A[k, r, c])
        for v, f in enumerate(force):
            for r in np.flatnonzero(B[f // 12, :, f % 12]):
                rows.append((f // 12) * NX + r), cols.append(nx + v), vals.append(-B[f // 12, r, f % 12])
        expected = sp.csc_matrix((vals, (rows, cols)), shape=(nx, nx + nu))
        data, indices, indptr = kernels.dynamics_constraints(A, B, force.astype(np.int64))
        np.testing.assert_array_equal(indptr, expected.indptr)
        np.testing.assert_array_equal(indices, expected.indices)
        np.testing.assert_array_equal(data, expected.data)
