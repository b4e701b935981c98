"""The feedback planner: the paper's flow, safety under discretisation, convergence, stalls."""

from __future__ import annotations

import math
from collections import Counter

import numpy as np
import pytest

from legged_density_planner.planning.density import DensityField
from legged_density_planner.common.interfaces import CircularObstacle
from legged_density_planner.planning.figures import (
    SINGLE_INTEGRATOR_START,
    single_integrator_figure,
    single_integrator_runs,
)
from legged_density_planner.planning.planner import (
    PlannedPath,
    PlannerSettings,
    PlanStatus,
    classify_critical_point,
    flow_velocity,
    path_length,
    plan_path,
    saturate,
    segments_clear_of_unsafe,
)

ROBOT_RADIUS = 0.35


def quadruped_world(alpha: float = 0.2) -> DensityField:
    """The paper's two-obstacle Gazebo world, discs inflated by the robot radius."""
    obs = [CircularObstacle((3.0, 0.1), 0.5, 1.5).inflated(ROBOT_RADIUS),
           CircularObstacle((7.0, -1.0), 0.5, 1.5).inflated(ROBOT_RADIUS)]
    return DensityField((10.0, 0.0), obs, alpha=alpha)


def assert_safe(field: DensityField, path: PlannedPath) -> None:
    assert not field.in_unsafe(path.points).any()
    assert segments_clear_of_unsafe(field, path.points).all()
    assert np.all(field.signed_clearance(path.points) > 0.0)


def random_world(rng: np.random.Generator) -> DensityField:
    """1 to 8 discs whose sensing discs are pairwise disjoint (so the unsafe discs are
    disjoint too), the goal outside every sensing disc; alpha = 0.2."""
    while True:
        goal = rng.uniform(-8.0, 8.0, 2)
        n = int(rng.integers(1, 9))
        obstacles: list[CircularObstacle] = []
        for _ in range(2000):
            if len(obstacles) == n:
                break
            c = rng.uniform(-10.0, 10.0, 2)
            r = rng.uniform(0.3, 2.0)
            s = r + rng.uniform(0.3, 2.0)
            if np.hypot(*(goal - c)) <= s:
                continue
            if any(np.hypot(*(c - np.asarray(o.center))) <= s + o.sensing_radius for o in obstacles):
                continue
            obstacles.append(CircularObstacle(tuple(c), r, s))
        if len(obstacles) == n:
            return DensityField(tuple(goal), obstacles, alpha=0.2)


def random_safe_starts(rng, field: DensityField, count: int) -> np.ndarray:
    out = []
    while len(out) < count:
        p = rng.uniform(-12.0, 12.0, 2)
        if not field.in_unsafe(p):
            out.append(p)
    return np.array(out)


# ------------------------------------------------------------------ safety and convergence


def test_random_worlds_are_safe_and_converge():
    """200 seeded worlds x 20 random safe starts (anywhere outside the unsafe discs,
    sensing rings included): no point and no segment in an unsafe set; >= 99 % reach the
    goal; every other run stops at a saddle and says so."""
    rng = np.random.default_rng(20240613)
    outcomes = Counter()
    others = []
    for world in range(200):
        field = random_world(rng)
        assert not field.overlapping_sensing_pairs() and not field.goal_in_sensing_region()
        for start in random_safe_starts(rng, field, 20):
            path = plan_path(field, start)
            assert_safe(field, path)
            assert np.array_equal(path.points[0], start)
            outcomes[path.reason] += 1
            if path.reached_goal:
                assert np.hypot(*(path.points[-1] - field.goal)) <= 0.05
            else:
                others.append((world, start, path.reason, path.message))
    runs = sum(outcomes.values())
    assert runs == 4000
    assert outcomes[PlanStatus.GOAL_REACHED] >= 0.99 * runs, outcomes
    for world, start, reason, message in others:
        assert reason is PlanStatus.SADDLE and "saddle" in message, (world, start, reason, message)


@pytest.mark.parametrize("settings", [
    dict(dt=10.0, gain=1e4, saturation=math.inf, method="euler"),
    dict(dt=5.0, gain=1e3, saturation=50.0, method="adaptive", max_step_length=100.0),
    dict(dt=1.0, gain=100.0, saturation=3.0, method="euler", clearance_fraction=0.99),
    dict(dt=0.1, gain=25.0, saturation=0.5, method="euler", min_speed=0.0),
])
def test_safety_survives_abusive_step_sizes(settings):
    """Whatever dt and gain: no step ends in or crosses an unsafe set, and each step is at
    most clearance_fraction times the clearance at its start."""
    rng = np.random.default_rng(7)
    fraction = settings.get("clearance_fraction", PlannerSettings().clearance_fraction)
    for _ in range(15):
        field = random_world(rng)
        for start in random_safe_starts(rng, field, 5):
            path = plan_path(field, start, max_steps=5000, **settings)
            assert_safe(field, path)
            steps = np.hypot(*np.diff(path.points, axis=0).T)
            clearance = field.signed_clearance(path.points[:-1])
            assert np.all(steps <= fraction * clearance * (1 + 1e-12))


def test_paper_quadruped_world_reaches_goal():
    field = quadruped_world()
    path = plan_path(field, (0.0, 0.0))
    assert path.reached_goal and path.reason is PlanStatus.GOAL_REACHED
    assert_safe(field, path)
    assert np.hypot(*(path.points[-1] - np.array([10.0, 0.0]))) <= 0.05
    assert 10.0 < path.length < 13.0
    assert path.length == pytest.approx(path_length(path.points))
    assert path.min_clearance == pytest.approx(field.signed_clearance(path.points).min())
    assert np.all(np.diff(path.times) > 0.0) and path.times[0] == 0.0
    # the same geometry whatever the (adaptive) step bound
    fine = plan_path(field, (0.0, 0.0), dt=0.01)
    assert fine.length == pytest.approx(path.length, rel=0.01)


# ------------------------------------------------------------------ it is the paper's flow


def test_steps_follow_the_saturated_density_gradient():
    """Away from the near-goal blend each step is along grad rho, with inf-norm speed
    min(gain * |grad|_inf, saturation) (floored at min_speed), as in the authors' code."""
    field = quadruped_world()
    s = PlannerSettings(method="euler", dt=0.02, gain=20.0, saturation=0.5, min_speed=0.0)
    path = plan_path(field, (0.0, 0.0), s)
    pts = path.points
    far = np.hypot(*(pts[:-1] - field.goal).T) > 2 * s.near_goal_radius
    grad = field.gradient(pts[:-1][far])
    step = np.diff(pts, axis=0)[far]
    dt = np.diff(path.times)[far]
    velocity = step / dt[:, None]
    cos = np.sum(grad * velocity, axis=1) / (np.linalg.norm(grad, axis=1) * np.linalg.norm(velocity, axis=1))
    assert np.all(cos > 1 - 1e-9)
    expected = np.minimum(s.gain * np.max(np.abs(grad), axis=1), s.saturation)
    np.testing.assert_allclose(np.max(np.abs(velocity), axis=1), expected, rtol=1e-9)


def test_rho_increases_along_the_path_and_speed_is_bounded():
    field = quadruped_world()
    for method in ("adaptive", "euler"):
        path = plan_path(field, (0.0, 0.0), method=method)
        far = np.hypot(*(path.points - field.goal).T) > 2 * PlannerSettings().near_goal_radius
        rho = field.rho(path.points[far])
        assert np.all(np.diff(rho) >= -1e-12 * rho[1:])
        v = np.diff(path.points, axis=0) / np.diff(path.times)[:, None]
        assert np.max(np.abs(v)) <= 0.5 * (1 + 1e-12)  # the inf-norm saturation


def test_saturate_is_inf_norm_scaling():
    assert saturate(3.0, -1.0, 0.5) == pytest.approx((0.5, -1.0 / 6.0))
    assert saturate(0.1, 0.2, 0.5) == (0.1, 0.2)
    assert saturate(-4.0, 4.0, 1.0) == pytest.approx((-1.0, 1.0))


def test_near_goal_blend_is_remark_1():
    """Inside the near-goal ball the velocity is the linear attractor -k (x - goal); outside
    twice that radius it is the saturated flow; the goal is reached from close by."""
    field = quadruped_world()
    s = PlannerSettings(near_goal_radius=0.3, near_goal_gain=2.0)
    inside = np.array([10.1, 0.05])
    assert flow_velocity(field, inside, s) == pytest.approx(-2.0 * (inside - field.goal))
    outside = np.array([9.0, 0.5])
    g = field.gradient(outside) * s.gain
    assert flow_velocity(field, outside, s) == pytest.approx(np.array(saturate(*g, 0.5)))
    path = plan_path(field, (10.2, -0.1), s)
    assert path.reached_goal and len(path.points) < 200
    # the attractor acts only in a ball free of unsafe points: a goal 0.2 m from a disc
    near = DensityField((10.0, 0.0), [CircularObstacle((10.0, 1.2), 1.0, 1.15)], alpha=0.2)
    for start in [(10.0, 0.1), (10.15, 0.05), (8.0, 1.0), (12.0, 2.0), (10.0, -1.0)]:
        p = plan_path(near, start, s)
        assert p.reached_goal, p.message
        assert_safe(near, p)


def test_goal_deep_in_a_sensing_ring_can_make_a_trap():
    """A goal inside a sensing ring (warned about by goal_in_sensing_region) has
    Phi(goal) << 1, so its peak of rho is extremely narrow and rho can have a local
    maximum elsewhere: the planner reports it instead of claiming the goal."""
    field = DensityField((10.0, 0.0), [CircularObstacle((10.0, 1.2), 1.0, 2.0)], alpha=0.2)
    assert field.goal_in_sensing_region() == [0]
    assert field.phi(field.goal)[0] < 0.01
    path = plan_path(field, (10.0, -2.0))
    assert path.reason is PlanStatus.LOCAL_MAXIMUM
    assert_safe(field, path)
    assert plan_path(field, (10.0, 0.05)).reached_goal  # inside the near-goal ball


def test_horizon_limited_plan():
    field = quadruped_world()
    full = plan_path(field, (0.0, 0.0))
    short = plan_path(field, (0.0, 0.0), horizon=2.0)
    assert short.reason is PlanStatus.HORIZON and not short.reached_goal
    assert short.duration == pytest.approx(2.0, rel=1e-9)
    assert np.array_equal(short.points[0], [0.0, 0.0])
    assert 0.3 < short.length < full.length
    # replanning from later poses: the horizon plan starts at the current pose
    pose = full.points[len(full.points) // 2]
    again = plan_path(field, pose, horizon=2.0)
    assert np.array_equal(again.points[0], pose) and again.duration == pytest.approx(2.0)
    # close to the goal a horizon plan ends at the goal
    assert plan_path(field, (9.5, 0.2), horizon=20.0).reached_goal


# ------------------------------------------------------------------ stalls and traps


def test_saddle_is_detected_and_reported():
    """Start, disc centre and goal on one line: the flow runs into the saddle in front of
    the disc (the measure-zero set of starts the paper's a.e. result excludes)."""
    field = DensityField((10.0, 0.0), [CircularObstacle((5.0, 0.0), 0.5, 1.5)], alpha=0.2)
    path = plan_path(field, (0.0, 0.0))
    assert path.reason is PlanStatus.SADDLE and not path.reached_goal
    assert "saddle" in path.message
    end = path.points[-1]
    assert end[1] == 0.0 and 3.5 < end[0] < 4.5
    assert np.linalg.norm(field.gradient(end)) < 1e-5
    assert classify_critical_point(field, end) is PlanStatus.SADDLE
    # off the line by a little: it goes around and reaches the goal
    assert plan_path(field, (0.0, 1e-3)).reached_goal


def test_local_maximum_trap_with_overlapping_sensing_regions():
    """Overlapping sensing regions (outside the paper's assumptions) can make a pocket
    where rho has a local maximum: reported as such, not as the goal."""
    field = DensityField((10.0, 0.0), [CircularObstacle((5.0, 0.0), 1.0, 2.0),
                                       CircularObstacle((4.0, 2.0), 1.0, 2.0),
                                       CircularObstacle((4.0, -2.0), 1.0, 2.0)], alpha=0.2)
    assert field.overlapping_sensing_pairs()
    path = plan_path(field, (0.0, 0.5))
    assert path.reason is PlanStatus.LOCAL_MAXIMUM and "local maximum" in path.message
    assert_safe(field, path)


def test_slow_flow_is_not_a_stall():
    """Deep in a ring (Phi ~ exp(-1/t)) or far away with a large alpha the flow is tiny
    but not critical: min_speed keeps it moving, and it is not misreported as a saddle."""
    ob = CircularObstacle((0.0, 0.0), 1.0, 2.0)
    field = DensityField((6.0, 0.0), [ob], alpha=0.2)
    shell = field.zero_density_shell()[0]
    for r in (0.5 * (shell[0] + shell[1]), 1.0 + 1e-2, 1.05):  # rho == 0 there, then tiny
        start = (r * math.cos(2.0), r * math.sin(2.0))
        assert (field.rho(start) == 0.0) == (r < shell[1])
        path = plan_path(field, start)
        assert path.reached_goal, (r, path.message)
        assert_safe(field, path)
    big_alpha = quadruped_world(alpha=5.0)
    assert plan_path(big_alpha, (0.0, 0.0)).reached_goal
    # without the speed floor the pure flow far away is just slow: honest step limit
    slow = plan_path(big_alpha, (0.0, 0.0), min_speed=0.0, max_steps=200)
    assert slow.reason is PlanStatus.STEP_LIMIT


# ------------------------------------------------------------------ the paper's single-integrator study


def test_single_integrator_study_is_safe_and_reaches_the_target():
    runs = single_integrator_runs()
    assert [len(runs["a"]), len(runs["b"])] == [3, 2]
    lengths = {}
    for panel in ("a", "b"):
        for label, field, path in runs[panel]:
            assert path.reached_goal, (label, path.message)
            assert_safe(field, path)
            assert np.array_equal(path.points[0], SINGLE_INTEGRATOR_START)
            lengths[label] = path.length
            # the same worlds with the adaptive integrator reach the goal too
            adaptive = plan_path(field, SINGLE_INTEGRATOR_START)
            assert adaptive.reached_goal and adaptive.length == pytest.approx(path.length, rel=0.06)
    # (a) a larger sensing radius s2 takes a wider detour around disc 2
    a = [path.length for _, _, path in runs["a"]]
    assert a[0] < a[1] < a[2]

    # (b) at dt = 0.1 explicit Euler zig-zags for alpha = 0.2, not for alpha = 0.002
    def sharp_turns(points):
        d = np.diff(points, axis=0)
        heading = np.arctan2(d[:, 1], d[:, 0])
        return int(np.sum(np.abs(np.angle(np.exp(1j * np.diff(heading)))) > 0.5))

    (_, _, coarse_02), (_, _, coarse_0002) = runs["b"]
    assert sharp_turns(coarse_02.points) > 20
    assert sharp_turns(coarse_0002.points) == 0


def test_single_integrator_figure(tmp_path):
    import matplotlib.image

    files = single_integrator_figure(tmp_path / "figs")
    assert len(files) == 2
    for f in files:
        assert f.exists() and f.suffix == ".png" and f.stat().st_size > 30_000
        img = matplotlib.image.imread(f)
        assert img.shape[0] > 400 and img.shape[1] > 600
        assert img[..., :3].std() > 0.1  # not a blank canvas


# ------------------------------------------------------------------ bad input


def test_bad_planner_input_names_field_and_value():
    field = quadruped_world()
    with pytest.raises(ValueError, match=r"start .*obstacles\[0\]"):
        plan_path(field, (3.0, 0.1))
    with pytest.raises(ValueError, match=r"start\[1\].*nan"):
        plan_path(field, (0.0, float("nan")))
    with pytest.raises(ValueError, match=r"start.*shape"):
        plan_path(field, np.zeros((2, 2)))
    with pytest.raises(ValueError, match="field must be a DensityField"):
        plan_path("field", (0.0, 0.0))
    with pytest.raises(ValueError, match=r"unknown planner setting.*'gian'"):
        plan_path(field, (0.0, 0.0), gian=3.0)
    for name, value in [("gain", 0.0), ("gain", -1.0), ("dt", float("nan")), ("dt", 0.0),
                        ("saturation", -0.5), ("max_steps", 0), ("max_steps", 2.5),
                        ("horizon", -2.0), ("goal_tolerance", 0.0), ("near_goal_radius", -0.1),
                        ("clearance_fraction", 1.0), ("method", "rk4"), ("min_speed", 0.9),
                        ("step_rtol", 0.0), ("stall_tolerance", float("inf"))]:
        with pytest.raises(ValueError) as err:
            plan_path(field, (0.0, 0.0), **{name: value})
        assert name in str(err.value) and repr(value) in str(err.value), str(err.value)


def test_planned_path_is_immutable():
    path = plan_path(quadruped_world(), (0.0, 0.0), horizon=1.0)
    with pytest.raises(ValueError):
        path.points[0, 0] = 1.0
    with pytest.raises(Exception):
        path.reason = PlanStatus.SADDLE  # type: ignore[misc]
