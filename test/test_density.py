"""The density of the paper (Section III): values, exactness, analytic gradient, numerics, input."""

from __future__ import annotations

import math

import numpy as np
import pytest

from legged_density_planner.planning.density import (
    CircularObstacle,
    DensityField,
    obstacles_from_flat,
    smooth_step,
    smooth_step_and_derivative,
    smooth_step_scalar,
)


def _f(t):
    return math.exp(-1.0 / t) if t > 0 else 0.0


def _fbar_reference(t):
    """fbar straight from the paper's definition (only where it does not underflow)."""
    return _f(t) / (_f(t) + _f(1.0 - t))


def _worlds():
    """Several worlds: none, one disc, the paper's two-disc quadruped world (inflated),
    overlapping sensing regions, a goal inside a sensing ring, and a large alpha."""
    quad = [CircularObstacle((3.0, 0.1), 0.5, 1.5).inflated(0.35),
            CircularObstacle((7.0, -1.0), 0.5, 1.5).inflated(0.35)]
    return {
        "empty": DensityField((10.0, 0.0), [], alpha=0.2),
        "one": DensityField((10.0, 0.0), [CircularObstacle((5.0, 0.0), 0.5, 1.5)], alpha=0.2),
        "quadruped": DensityField((10.0, 0.0), quad, alpha=0.2),
        "overlap": DensityField((2.0, -1.0), [CircularObstacle((5.0, 0.0), 1.0, 2.5),
                                              CircularObstacle((6.5, 1.5), 0.7, 2.0),
                                              CircularObstacle((4.0, 3.0), 0.4, 0.9)], alpha=0.7),
        "goal_in_ring": DensityField((6.9, 0.0), [CircularObstacle((5.0, 0.0), 1.0, 3.0),
                                                  CircularObstacle((9.0, 4.0), 2.0, 2.5)],
                                     alpha=0.002),
        "big_alpha": DensityField((0.0, 0.0), [CircularObstacle((3.0, 3.0), 1.5, 3.0)], alpha=3.0),
    }


def _five_point_gradient(field, pts, h):
    grad = np.empty_like(pts)
    for axis in range(2):
        e = np.zeros(2)
        e[axis] = h
        grad[:, axis] = (-field.rho(pts + 2 * e) + 8 * field.rho(pts + e)
                         - 8 * field.rho(pts - e) + field.rho(pts - 2 * e)) / (12 * h)
    return grad


# ------------------------------------------------------------------ smooth step


def test_smooth_step_matches_the_paper_definition():
    t = np.linspace(-1.0, 2.0, 3001)
    value = smooth_step(t)
    reference = np.array([_fbar_reference(x) if 0.0 < x < 1.0 else (1.0 if x >= 1 else 0.0)
                          for x in t])
    # _fbar_reference divides underflowed values near 0 and 1 only where both are 0:
    ok = (t <= 0.0) | (t >= 1.0) | ((t > 0.01) & (t < 0.99))
    np.testing.assert_allclose(value[ok], reference[ok], rtol=1e-12, atol=1e-300)
    assert np.all(value[t <= 0.0] == 0.0) and np.all(value[t >= 1.0] == 1.0)
    assert np.all(np.diff(value) >= 0.0)  # monotone
    inner = (t > 0.0) & (t < 1.0)
    np.testing.assert_allclose(value[inner] + smooth_step(1.0 - t[inner]), 1.0, atol=1e-15)


def test_smooth_step_derivative_and_scalar_version():
    t = np.linspace(0.002, 0.998, 2001)
    value, deriv = smooth_step_and_derivative(t)
    # finite differences on the lower half (near 1, fbar = 1 - tiny loses the digits);
    # the upper half follows from the symmetry fbar(1 - t) = 1 - fbar(t).
    low = t <= 0.5
    h = 1e-4 * t[low]
    numeric = (-smooth_step(t[low] + 2 * h) + 8 * smooth_step(t[low] + h)
               - 8 * smooth_step(t[low] - h) + smooth_step(t[low] - 2 * h)) / (12 * h)
    np.testing.assert_allclose(deriv[low], numeric, rtol=1e-6, atol=0.0)
    np.testing.assert_allclose(deriv, deriv[::-1], rtol=1e-9)
    assert deriv.max() == pytest.approx(2.0, rel=1e-6)  # the maximum, at t = 1/2
    for x in np.concatenate([t, [-1.0, 0.0, 1e-320, 1e-5, 1 - 1e-12, 1.0, 5.0]]):
        v, d = smooth_step_scalar(float(x))
        vv, dd = smooth_step_and_derivative(np.array([x]))
        assert v == pytest.approx(vv[0], rel=1e-14, abs=0.0)
        assert d == pytest.approx(dd[0], rel=1e-12, abs=0.0)


def test_smooth_step_never_warns_at_extreme_arguments():
    # pytest.ini turns RuntimeWarning into errors: these would overflow/underflow naively.
    t = np.array([5e-324, 1e-300, 1e-200, 1e-5, 1e-3, 1.0 - 1e-16, 1.0 - 1e-3, -1e300, 1e300])
    value, deriv = smooth_step_and_derivative(t)
    assert np.all(np.isfinite(value)) and np.all(np.isfinite(deriv))
    assert value[0] == 0.0 and value[-1] == 1.0 and value[-2] == 0.0


# ------------------------------------------------------------------ exactness


def test_phi_is_exactly_zero_in_unsafe_set_and_one_outside_sensing_region():
    rng = np.random.default_rng(1)
    ob = CircularObstacle((1.0, -2.0), 0.8, 2.1)
    field = DensityField((10.0, 5.0), [ob], alpha=0.2)
    angle = rng.uniform(0, 2 * np.pi, 5000)

    def ring(r):
        return np.column_stack([1.0 + r * np.cos(angle), -2.0 + r * np.sin(angle)])

    inside = ring(rng.uniform(0.0, 0.8, angle.size))
    inside[0] = (1.0, -2.0)
    boundary = ring(np.full(angle.size, 0.8 * (1 - 1e-15)))
    outside = ring(rng.uniform(2.1 * (1 + 1e-15), 9.0, angle.size))
    for pts in (inside, boundary):
        assert np.all(field.phi(pts) == 0.0)
        assert np.all(field.rho(pts) == 0.0)
        assert np.all(field.gradient(pts) == 0.0)
        assert np.all(field.in_unsafe(pts))
    assert np.all(field.phi(outside) == 1.0)
    # outside: rho is exactly the obstacle-free density
    free = DensityField((10.0, 5.0), [], alpha=0.2)
    assert np.array_equal(field.rho(outside), free.rho(outside))
    assert np.array_equal(field.gradient(outside), free.gradient(outside))
    # strictly inside the ring, away from the numerically-zero shell: 0 < Phi < 1
    mid = ring(rng.uniform(0.9, 2.0, angle.size))
    phi = field.phi(mid)
    assert np.all((phi > 0.0) & (phi < 1.0))
    assert not field.in_unsafe(mid).any() and field.in_sensing_region(mid).all()


def test_rho_is_the_paper_formula():
    rng = np.random.default_rng(2)
    obs = [CircularObstacle((2.0, 1.0), 0.6, 1.7), CircularObstacle((5.0, -1.0), 1.0, 2.2)]
    field = DensityField((8.0, 0.5), obs, alpha=0.3)
    pts = rng.uniform([-1, -4], [10, 4], size=(500, 2))
    for p, rho, phi in zip(pts, field.rho(pts), field.phi(pts)):
        expect_phi = []
        for ob in obs:
            t = ((p[0] - ob.center[0]) ** 2 + (p[1] - ob.center[1]) ** 2 - ob.radius ** 2) / (
                ob.sensing_radius ** 2 - ob.radius ** 2)
            expect_phi.append(0.0 if t <= 0 else 1.0 if t >= 1 else
                              (_fbar_reference(t) if 0.01 < t < 0.99 else float(smooth_step(t))))
        v = (p[0] - 8.0) ** 2 + (p[1] - 0.5) ** 2
        assert phi == pytest.approx(expect_phi, rel=1e-12, abs=1e-300)
        assert rho == pytest.approx(np.prod(expect_phi) / v ** 0.3, rel=1e-12, abs=1e-300)


# ------------------------------------------------------------------ gradient


@pytest.mark.parametrize("name", list(_worlds()))
def test_gradient_matches_central_finite_differences(name):
    field = _worlds()[name]
    rng = np.random.default_rng(abs(hash(name)) % 2**32)
    gx, gy = field.goal
    pts = rng.uniform([gx - 12, gy - 9], [gx + 12, gy + 9], size=(10_000, 2))
    # put a good share of the points in the sensing rings, where the gradient is interesting
    for k, ob in enumerate(field.obstacles):
        n = 2_000 // max(1, len(field.obstacles))
        r = rng.uniform(ob.radius, ob.sensing_radius, n)
        a = rng.uniform(0, 2 * np.pi, n)
        pts[k * n:(k + 1) * n] = np.column_stack([ob.center[0] + r * np.cos(a),
                                                  ob.center[1] + r * np.sin(a)])
    rho, grad = field.rho_and_gradient(pts)
    np.testing.assert_array_equal(grad, field.gradient(pts))
    np.testing.assert_array_equal(rho, field.rho(pts))
    free_rho = DensityField(field.goal, [], field.alpha).rho(pts)
    dist_goal = np.hypot(pts[:, 0] - gx, pts[:, 1] - gy)
    # "rho not tiny": Phi product >= 1e-6; and away from the goal's singularity
    use = (rho >= 1e-6 * free_rho) & (dist_goal > 0.05)
    assert use.sum() > 8_000
    numeric = _five_point_gradient(field, pts[use], h=1e-4)
    err = np.linalg.norm(grad[use] - numeric, axis=1) / np.linalg.norm(grad[use], axis=1)
    assert err.max() <= 1e-6, f"worst relative error {err.max():.3g} at {pts[use][err.argmax()]}"
    # and where rho is tiny the gradient is tiny too (absolute agreement)
    tiny = (rho < 1e-6 * free_rho) & (dist_goal > 0.05)
    if tiny.any():
        numeric_tiny = _five_point_gradient(field, pts[tiny], h=1e-5)
        assert np.max(np.abs(grad[tiny] - numeric_tiny)) <= 1e-6 * np.max(free_rho)


def test_scalar_fast_path_agrees_with_vectorised_api():
    rng = np.random.default_rng(3)
    for field in _worlds().values():
        pts = rng.uniform(np.array(field.goal) - 10, np.array(field.goal) + 10, size=(3000, 2))
        rho, grad = field.rho_and_gradient(pts)
        clearance = field.signed_clearance(pts)
        scalar = np.array([field.evaluate_point(float(x), float(y)) for x, y in pts])
        np.testing.assert_allclose(scalar[:, 0], rho, rtol=1e-12, atol=1e-300)
        np.testing.assert_allclose(scalar[:, 1:3], grad, rtol=1e-10,
                                   atol=1e-14 * max(1.0, np.abs(grad).max()))
        np.testing.assert_allclose(scalar[:, 3], clearance, rtol=1e-12)


def test_gradient_formula_at_known_points():
    # Without obstacles: grad rho = -2 alpha (x - g) / V^(alpha + 1), magnitude 2 alpha d^(-2 alpha - 1)
    field = DensityField((10.0, 0.0), [], alpha=0.2)
    g = field.gradient([0.0, 0.0])
    assert g == pytest.approx([2 * 0.2 * 10.0 ** (-1.4), 0.0], rel=1e-13)
    assert np.linalg.norm(g) == pytest.approx(0.016, abs=5e-4)  # the DESIGN.md number


# ------------------------------------------------------------------ continuity across rings


@pytest.mark.parametrize("direction", [(1.0, 0.0), (0.6, 0.8), (-0.28, 0.96)])
def test_rho_and_gradient_are_continuous_across_the_rings(direction):
    ob = CircularObstacle((0.0, 0.0), 1.0, 2.0)
    field = DensityField((6.0, 1.0), [ob], alpha=0.2)
    u = np.asarray(direction) / np.linalg.norm(direction)
    maxima = []
    for spacing in (1e-2, 1e-3, 1e-4):
        s = np.arange(0.9, 2.1, spacing)  # crosses r = 1 and s = 2
        pts = s[:, None] * u
        rho, grad = field.rho_and_gradient(pts)
        maxima.append((np.max(np.abs(np.diff(rho))), np.max(np.linalg.norm(np.diff(grad, axis=0), axis=1))))
    for (r0, g0), (r1, g1) in zip(maxima, maxima[1:]):
        # Lipschitz: ten times finer spacing, about ten times smaller jumps
        assert r1 <= 0.2 * r0 and g1 <= 0.2 * g0
    # one-sided limits at the boundaries agree
    for radius in (1.0, 2.0):
        inner, outer = field.rho_and_gradient(np.array([(radius - 1e-9) * u, (radius + 1e-9) * u]))
        assert abs(inner[0] - inner[1]) < 1e-8
        assert np.linalg.norm(outer[0] - outer[1]) < 1e-6


# ------------------------------------------------------------------ the goal and numerics


def test_goal_is_documented_singular_point_and_nothing_warns():
    field = _worlds()["quadruped"]
    assert field.rho([10.0, 0.0]) == np.inf
    assert np.array_equal(field.gradient([10.0, 0.0]), [0.0, 0.0])
    rho, grad = field.rho_and_gradient(np.array([[10.0, 1e-30], [10.0 + 1e-12, -1e-12]]))
    assert np.all(np.isfinite(rho)) and np.all(np.isfinite(grad)) and np.all(rho > 1e4)
    at_origin = DensityField((0.0, 0.0), field.obstacles, alpha=0.2)
    tiny = at_origin.goal_singular_radius
    assert 0.0 < tiny < 1e-50
    rho, grad = at_origin.rho_and_gradient(np.array([[2 * tiny, 0.0], [0.0, -1e-40], [0.5 * tiny, 0.0]]))
    assert np.all(np.isfinite(rho[:2])) and np.all(np.isfinite(grad)) and np.all(rho[:2] > 1e10)
    assert rho[2] == np.inf and np.array_equal(grad[2], [0.0, 0.0])  # counts as the goal
    # far away and inside the numerically-zero shell: finite, no warnings
    far = np.array([[1e90, -1e90], [-1e99, 3.0]])
    assert np.all(np.isfinite(field.gradient(far))) and np.all(field.rho(far) >= 0.0)
    ob = field.obstacles[0]
    shell_r = field.zero_density_shell()[0]
    assert ob.radius < shell_r[1] < ob.radius + 0.01
    p = np.array([[ob.center[0] + 0.5 * (shell_r[0] + shell_r[1]), ob.center[1]]])
    assert field.rho(p)[0] == 0.0 and not field.in_unsafe(p)[0]


def test_single_point_and_batch_shapes():
    field = _worlds()["one"]
    assert np.shape(field.rho([1.0, 2.0])) == ()
    assert field.gradient((1.0, 2.0)).shape == (2,)
    assert field.phi([1.0, 2.0]).shape == (1,)
    assert field.rho(np.zeros((0, 2))).shape == (0,)
    assert field.gradient(np.ones((7, 2))).shape == (7, 2)
    assert field.in_unsafe([5.0, 0.0]) and not field.in_unsafe([0.0, 0.0])
    assert field.signed_clearance([5.0, 3.0]) == pytest.approx(2.5)


def test_signed_clearance_and_membership_brute_force():
    field = _worlds()["overlap"]
    rng = np.random.default_rng(4)
    pts = rng.uniform(-2, 10, size=(2000, 2))
    centers = np.array([o.center for o in field.obstacles])
    radii = np.array([o.radius for o in field.obstacles])
    dist = np.linalg.norm(pts[:, None, :] - centers[None], axis=2)
    np.testing.assert_allclose(field.signed_clearance(pts), np.min(dist - radii, axis=1), rtol=1e-12)
    np.testing.assert_array_equal(field.in_unsafe(pts), np.any(dist <= radii, axis=1))


# ------------------------------------------------------------------ obstacles, helpers, bad input


def test_inflated_keeps_physical_radius():
    ob = CircularObstacle((3.0, 0.1), 0.5, 1.5)
    big = ob.inflated(0.35)
    assert big.radius == pytest.approx(0.85) and big.sensing_radius == pytest.approx(1.85)
    assert big.physical_radius == 0.5 and big.inflation == pytest.approx(0.35)
    assert big.center == (3.0, 0.1) and ob.radius == 0.5  # frozen, original unchanged
    with pytest.raises(Exception):
        ob.radius = 2.0  # type: ignore[misc]
    assert big.inflated(0.1).physical_radius == 0.5
    assert ob.inflated(0.0) == ob
    assert big.as_row() == (3.0, 0.1, pytest.approx(0.85), pytest.approx(1.85))


def test_warning_helpers():
    field = _worlds()["overlap"]
    assert field.overlapping_sensing_pairs() == [(0, 1), (0, 2)]
    assert field.goal_in_sensing_region() == []
    assert _worlds()["goal_in_ring"].goal_in_sensing_region() == [0]
    assert _worlds()["quadruped"].overlapping_sensing_pairs() == []
    assert _worlds()["quadruped"].overlapping_unsafe_pairs() == []


@pytest.mark.parametrize("kwargs, words", [
    (dict(center=(0.0, 0.0), radius=-1.0, sensing_radius=2.0), ["radius", "-1.0"]),
    (dict(center=(0.0, 0.0), radius=0.0, sensing_radius=2.0), ["radius", "0.0"]),
    (dict(center=(0.0, 0.0), radius=1.0, sensing_radius=1.0), ["sensing_radius", "1.0"]),
    (dict(center=(0.0, 0.0), radius=1.0, sensing_radius=0.5), ["sensing_radius", "0.5"]),
    (dict(center=(float("nan"), 0.0), radius=1.0, sensing_radius=2.0), ["center[0]", "nan"]),
    (dict(center=(0.0, 0.0), radius=float("inf"), sensing_radius=2.0), ["radius", "inf"]),
    (dict(center=(0.0, 0.0), radius=1.0, sensing_radius=float("nan")), ["sensing_radius", "nan"]),
    (dict(center=(0.0, 0.0, 1.0), radius=1.0, sensing_radius=2.0), ["center", "shape"]),
    (dict(center=(0.0, 0.0), radius="1", sensing_radius=2.0), ["radius", "'1'"]),
    (dict(center=(0.0, 0.0), radius=1.0, sensing_radius=2.0, physical_radius=1.5),
     ["physical_radius", "1.5"]),
])
def test_bad_obstacle_names_field_and_value(kwargs, words):
    with pytest.raises(ValueError) as err:
        CircularObstacle(**kwargs)
    for word in words:
        assert word in str(err.value)


def test_bad_field_input_names_argument_and_value():
    ob = CircularObstacle((5.0, 0.0), 0.5, 1.5)
    cases = [
        (lambda: DensityField((float("inf"), 0.0), [ob]), ["goal[0]", "inf"]),
        (lambda: DensityField((1.0,), [ob]), ["goal", "shape"]),
        (lambda: DensityField((10.0, 0.0), [ob], alpha=0.0), ["alpha", "0.0"]),
        (lambda: DensityField((10.0, 0.0), [ob], alpha=-0.2), ["alpha", "-0.2"]),
        (lambda: DensityField((10.0, 0.0), [ob], alpha=float("nan")), ["alpha", "nan"]),
        (lambda: DensityField((5.2, 0.1), [ob]), ["goal", "obstacles[0]", "unsafe"]),
        (lambda: DensityField((10.0, 0.0), [(5.0, 0.0, 0.5, 1.5)]), ["obstacles[0]"]),
        (lambda: ob.inflated(-0.1), ["robot_radius", "-0.1"]),
        (lambda: obstacles_from_flat([1, 2, 3]), ["obstacles", "multiple of 4"]),
        (lambda: obstacles_from_flat([0, 0, 1, 2, 5, 5, 2, 1]), ["obstacles[1]", "sensing_radius"]),
    ]
    for make, words in cases:
        with pytest.raises(ValueError) as err:
            make()
        for word in words:
            assert word in str(err.value), (words, str(err.value))
    field = DensityField((10.0, 0.0), [ob])
    for bad, words in [(np.zeros((3, 3)), ["points", "(3, 3)"]),
                       (np.array([[0.0, np.nan]]), ["points[0, 1]", "nan"]),
                       (np.array([0.0, np.nan]), ["points[1]", "nan"]),
                       (np.array([[0.0, 1.0], [np.inf, 1.0]]), ["points[1, 0]", "inf"]),
                       ("abc", ["points"]),
                       (np.array([[1e101, 0.0]]), ["points[0, 0]", "1e+101"])]:
        for method in (field.rho, field.gradient, field.phi, field.in_unsafe):
            with pytest.raises(ValueError) as err:
                method(bad)
            for word in words:
                assert word in str(err.value)


def test_obstacles_from_flat():
    obs = obstacles_from_flat([3.0, 0.1, 0.5, 1.5, 7.0, -1.0, 0.5, 1.5])
    assert [o.as_row() for o in obs] == [(3.0, 0.1, 0.5, 1.5), (7.0, -1.0, 0.5, 1.5)]
    assert obstacles_from_flat([]) == []
