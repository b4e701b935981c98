"""The density planner's numba kernels (planning.kernels) against the field's numpy evaluation
and the Python flow they compile, and the integration's properties (the step rules)."""

import numpy as np
import pytest

from legged_density_planner.planning import kernels, planner
from legged_density_planner.planning.density import CircularObstacle, DensityField


def random_field(rng, n=6, alpha=0.2):
    obstacles = []
    while len(obstacles) < n:
        c = rng.uniform(-4, 4, 2)
        r = rng.uniform(0.2, 0.6)
        if np.hypot(*(c - (5.0, 0.5))) > r + 0.3 and np.hypot(*c) > r + 0.3:
            obstacles.append(CircularObstacle(tuple(c), r, r + rng.uniform(0.3, 1.0)))
    return DensityField((5.0, 0.5), obstacles, alpha=alpha)


def params_of(field, s, delta):
    p = np.empty(kernels.N_PARAMS)
    p[kernels.P_ALPHA], p[kernels.P_V_FLOOR] = field.alpha, field.v_floor
    p[kernels.P_GAIN], p[kernels.P_SATURATION], p[kernels.P_MIN_SPEED] = s.gain, s.saturation, s.min_speed
    p[kernels.P_NEAR_GOAL_GAIN], p[kernels.P_DELTA] = s.near_goal_gain, delta
    return p


def test_the_density_kernel_is_the_fields_numpy_evaluation():
    rng = np.random.default_rng(5)
    for _ in range(5):
        field = random_field(rng)
        pts = rng.uniform(-5, 6, (300, 2))
        rho, grad = field.rho_and_gradient(pts)
        clearance = field.signed_clearance(pts)
        got = np.array([kernels.evaluate(field.kernel_table, *field.goal, field.alpha, field.v_floor, x, y)
                        for x, y in pts])
        np.testing.assert_allclose(got[:, 0], rho, rtol=1e-12, atol=1e-300)
        np.testing.assert_allclose(got[:, 1:3], grad, rtol=1e-9, atol=1e-12 * np.max(np.abs(grad)))
        np.testing.assert_allclose(got[:, 3], clearance, atol=1e-12)
        # and bit for bit the scalar path it was compiled from
        for (x, y), row in zip(pts[:50], got[:50]):
            assert tuple(row) == field.evaluate_point(x, y)


def test_the_flow_kernel_is_the_flow_of_the_numpy_gradient():
    """Outside 2 delta of the goal u = saturate(gain grad rho) (raised to min_speed), inside delta
    u = saturate(-k (x - goal)), between them a convex blend of the two; grad rho from numpy."""
    rng = np.random.default_rng(6)
    s = planner.PlannerSettings()
    for _ in range(3):
        field = random_field(rng)
        delta = planner._effective_near_goal_radius(field, s)
        p = params_of(field, s, delta)
        goal = np.asarray(field.goal)
        pts = np.concatenate([rng.uniform(-5, 6, (200, 2)), goal + rng.normal(0, 0.3, (100, 2))])
        pts = pts[field.rho(pts) > 0]
        grad = field.gradient(pts)
        for (x, y), g in zip(pts, grad):
            flow = np.array(planner.saturate(*(s.gain * g), s.saturation))
            speed = np.hypot(*flow)
            if 0 < speed < s.min_speed:
                flow *= s.min_speed / speed
            attract = np.array(planner.saturate(*(-s.near_goal_gain * (np.array([x, y]) - goal)), s.saturation))
            d = np.hypot(x - goal[0], y - goal[1])
            ux, uy, b, raw = kernels.velocity(field.kernel_table, goal, p, x, y)
            assert raw == pytest.approx(s.gain * np.hypot(*g), rel=1e-9, abs=1e-300)
            if d >= 2 * delta:
                assert b == 0.0
                np.testing.assert_allclose((ux, uy), flow, rtol=1e-9, atol=1e-12)
            elif d <= delta:
                assert b == 1.0
                np.testing.assert_allclose((ux, uy), attract, rtol=1e-12, atol=1e-15)
            else:
                assert 0.0 <= b <= 1.0          # the smooth step saturates numerically near its ends
                np.testing.assert_allclose((ux, uy), (1 - b) * flow + b * attract, rtol=1e-9, atol=1e-12)


def test_the_shell_where_rho_underflows_flows_radially_away():
    """Right outside a disc rho is numerically 0 and so is its gradient: the flow's limit there
    is radially away from the nearest disc, at min_speed."""
    ob = CircularObstacle((0.0, 0.0), 1.0, 2.0)
    field = DensityField((5.0, 0.0), [ob], alpha=0.2)
    s = planner.PlannerSettings()
    p = params_of(field, s, planner._effective_near_goal_radius(field, s))
    x, y = 0.0, 1.0005                          # in the zero-density shell (width ~2 mm)
    assert field.evaluate_point(x, y)[0] == 0.0
    ux, uy, _, _ = kernels.velocity(field.kernel_table, np.asarray(field.goal), p, x, y)
    assert ux == pytest.approx(0.0, abs=1e-12) and uy == pytest.approx(s.min_speed)


def test_plan_path_keeps_the_step_rules():
    """Every accepted step: rho does not decrease (outside the near-goal blend), it is at most
    clearance_fraction of the clearance and max_step_length long, the path stays safe."""
    rng = np.random.default_rng(8)
    s = planner.PlannerSettings()
    reached = 0
    for _ in range(6):
        field = random_field(rng)
        plan = planner.plan_path(field, (0.0, 0.0), s)
        pts = plan.points
        rho = field.rho(pts)
        clearance = field.signed_clearance(pts)
        steps = np.hypot(*np.diff(pts, axis=0).T)
        assert np.all(clearance > 0.0)
        assert np.all(steps <= np.minimum(s.clearance_fraction * clearance[:-1], s.max_step_length) + 1e-12)
        far = np.hypot(*(pts[:-1] - field.goal).T) > 2 * s.near_goal_radius
        assert np.all(rho[1:][far] >= rho[:-1][far] * (1 - kernels.RHO_SLACK))
        assert plan.min_clearance == pytest.approx(float(np.min(clearance)))
        assert np.all(np.diff(plan.times) > 0)
        reached += plan.reached_goal
    assert reached >= 4


def test_the_step_limit_and_the_horizon_stop_the_kernel():
    field = DensityField((5.0, 0.0), [], alpha=0.2)
    plan = planner.plan_path(field, (0.0, 0.0), max_steps=3)
    assert plan.reason is planner.PlanStatus.STEP_LIMIT and len(plan.points) == 4
    plan = planner.plan_path(field, (0.0, 0.0), horizon=1.0)
    assert plan.reason is planner.PlanStatus.HORIZON and plan.times[-1] == pytest.approx(1.0)
    assert plan.points[-1][0] == pytest.approx(0.5, rel=1e-9)        # saturated at 0.5 m/s along x
