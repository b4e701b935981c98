"""Goals closer to an inflated disc than a sensing ring needs: the density to a via point where the
assumptions hold, then the near-goal controller's straight segment, exactly clear (planning.approach)."""

import math

import numpy as np
import pytest

from legged_density_planner.common.interfaces import CircularObstacle
from legged_density_planner.planning import approach as approach_module
from legged_density_planner.planning.approach import plan_approach, segment_plan
from legged_density_planner.planning.assumptions import AssumptionError, restore_assumptions, violations
from legged_density_planner.planning.escape import segment_clearance
from legged_density_planner.planning.planner import FeedbackPlanner, PlannerSettings
from test_watch import walk

R = 0.35        # robot radius
M = 0.1         # margin
DISC = CircularObstacle((2.0, 0.0), 0.4, 1.2)        # inflated: radius 0.75, sensing 1.55
INFLATED = DISC.inflated(R)


def _goal(gap, angle_deg):
    """A goal ``gap`` m outside the inflated disc, at ``angle_deg`` round it (180: in front of it,
    seen from the start at the origin; 0: behind it)."""
    a = math.radians(angle_deg)
    d = INFLATED.radius + gap
    return (DISC.center[0] + d * math.cos(a), DISC.center[1] + d * math.sin(a))


def _exactly_clear(points, discs):
    pts = np.asarray(points, float)
    return float(np.min(segment_clearance(pts[:-1], pts[1:], discs))) if len(pts) > 1 else math.inf


@pytest.mark.parametrize("gap", [0.05, 0.1, 0.15, 0.19])
@pytest.mark.parametrize("angle", [180.0, 0.0, 90.0, -135.0])
def test_a_goal_too_close_for_a_ring_is_planned_to_through_a_clear_segment(gap, angle):
    goal = _goal(gap, angle)
    with pytest.raises(AssumptionError) as err:            # the repair alone refuses it
        restore_assumptions(goal, [INFLATED], M)
    assert err.value.kind == "too_close"
    core = FeedbackPlanner(robot_radius=R, margin=M)
    core.set_obstacles([DISC])
    core.set_goal(goal)
    ap = core.approach
    assert ap is not None and ap.goal == pytest.approx(goal) and core.goal == ap.goal
    # the via point: the assumptions hold for it, and it lies on the ring circle r + 2m
    assert not violations(ap.restored.obstacles, {"goal": ap.via})
    assert math.dist(ap.via, INFLATED.center) == pytest.approx(INFLATED.radius + 2 * M, rel=1e-5)
    assert ap.clearance == pytest.approx(float(segment_clearance(np.array(ap.via), np.array(goal), [INFLATED])))
    assert ap.clearance > 0.0 and ap.length == pytest.approx(2 * M - gap, abs=1e-5)     # one disc: the radial point
    core.set_pose((0.0, 0.2))
    result = core.replan(now=0.0)
    assert result.ok and result.full_plan.reached_goal, result.message
    assert math.dist(result.full_plan.points[-1], goal) <= core.settings.goal_tolerance
    assert _exactly_clear(result.full_plan.points, [INFLATED]) > 0.0
    assert any(w.startswith("approach:") for w in result.warnings) and result.level == "WARN"
    assert any("straight segment" in n for n in core.notes())


@pytest.mark.parametrize("angle", [180.0, 0.0])
def test_a_robot_following_the_plans_reaches_the_goal_and_never_enters_a_disc(angle):
    goal = _goal(0.05, angle)
    core = FeedbackPlanner(robot_radius=R, margin=M)
    core.set_obstacles([DISC])
    core.set_goal(goal)
    trail = []
    real_set_pose = core.set_pose
    core.set_pose = lambda xy: (trail.append(tuple(xy)), real_set_pose(xy))[1]
    t, pose, result = walk(core, (0.0, 0.2), seconds=60.0)
    assert result.stop_reason == "" and math.dist(pose, goal) < 0.06, (t, pose, result.message)
    assert core._final_leg
    assert _exactly_clear(trail, [INFLATED]) > 0.0             # the walked polyline itself
    assert result.full_plan.reason.value == "goal_reached"


def test_the_segment_is_the_saturated_linear_attractor():
    """Remark 1: x' = sat(-k (x - g)); straight, saturated far out (the inf-norm), exponential near."""
    s = PlannerSettings()
    start, goal = (0.0, 0.0), (1.0, 0.5)
    pts, times = segment_plan(start, goal, gain=s.near_goal_gain, saturation=s.saturation, dt=s.dt,
                              goal_tolerance=s.goal_tolerance)
    u = np.subtract(goal, start) / math.dist(start, goal)
    rel = pts - np.asarray(start)
    assert np.allclose(rel[:, 0] * u[1] - rel[:, 1] * u[0], 0.0, atol=1e-12)          # on the line
    d = np.hypot(*(np.asarray(goal) - pts).T)
    assert np.all(np.diff(d) < 0) and d[-1] <= s.goal_tolerance < d[-2]               # monotone, stops once within
    speed = -np.diff(d) / np.diff(times)
    v_max = s.saturation / max(abs(u[0]), abs(u[1]))
    assert np.all(speed <= v_max * (1 + 1e-12))
    linear = d[:-1] * s.near_goal_gain < v_max
    k = np.flatnonzero(linear)
    assert k.size > 5
    np.testing.assert_allclose(d[k + 1], d[k] * np.exp(-s.near_goal_gain * np.diff(times)[k]), rtol=1e-12)
    one, _ = segment_plan(goal, goal, gain=2.0, saturation=0.5, dt=0.05, goal_tolerance=0.05)
    assert one.shape == (1, 2)


def test_a_goal_in_a_corridor_is_approached_from_where_a_ring_fits_on_both_sides():
    """Between two discs 0.25 m apart: the radial point breaks the other disc's ring, so a point
    farther round is taken, whose segment is clear of both."""
    a, b = CircularObstacle((0.0, 0.0), 0.75, 1.5), CircularObstacle((0.0, 1.75), 0.75, 1.5)
    goal = (0.0, 0.85)
    ap = plan_approach(goal, [a, b], M)
    assert math.dist(ap.via, (0.0, 0.95)) > 0.1          # not the radial candidate
    assert not violations(ap.restored.obstacles, {"goal": ap.via})
    assert float(segment_clearance(np.array(ap.via), np.array(goal), [a, b])) == pytest.approx(ap.clearance)
    assert ap.clearance > 0.0


def test_without_a_clear_segment_the_goal_is_refused_and_says_why(monkeypatch):
    monkeypatch.setattr(approach_module, "MAX_ANGLE_DEG", 0.0)        # the radial candidate only
    goal = (2.0 - 0.8, 0.0)                                            # 0.05 m in front of the disc
    post = CircularObstacle((1.2 - 0.12, 0.0), 0.05, 0.1)              # on the radial segment
    with pytest.raises(AssumptionError, match="no straight segment reaches it") as err:
        plan_approach(goal, [INFLATED, post], M)
    assert err.value.kind == "too_close" and "see the goal only through an inflated disc" in str(err.value)
    core = FeedbackPlanner(robot_radius=0.0, margin=M)
    core.set_obstacles([INFLATED, post])
    with pytest.raises(AssumptionError):
        core.set_goal(goal)
    assert core.goal is None and core.approach is None                # the state is unchanged


def test_goals_the_repair_takes_or_that_lie_inside_a_disc_are_not_approached():
    core = FeedbackPlanner(robot_radius=R, margin=M)
    core.set_obstacles([DISC])
    core.set_goal(_goal(2 * M + 1e-6, 180.0))                         # a ring fits: the paper's own plan
    assert core.approach is None and core.field.goal == pytest.approx(_goal(2 * M + 1e-6, 180.0))
    with pytest.raises(AssumptionError) as err:
        core.set_goal(_goal(-0.01, 180.0))
    assert err.value.kind == "inside_unsafe"
    with pytest.raises(ValueError, match="nothing to approach"):
        plan_approach((10.0, 10.0), [INFLATED], M)
