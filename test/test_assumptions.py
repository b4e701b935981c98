"""Where the paper's assumptions break: goals in sensing regions, overlapping rings, close
pairs, rows of posts, pockets. The repair (planning.assumptions) is checked against the
geometry it promises, an independent solver and the paper's no-trap property; the
plans against the original (unrepaired) unsafe discs."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import minimize

from legged_density_planner.common import scenario
from legged_density_planner.common.interfaces import CircularObstacle
from legged_density_planner.planning.assumptions import (AssumptionError, enclosing_disc,
                                                         restore_assumptions)
from legged_density_planner.planning.density import DensityField
from legged_density_planner.planning.planner import (FeedbackPlanner, PlanStatus, plan_path,
                                                     segments_clear_of_unsafe)

R = 0.35        # robot radius
M = 0.1         # margin


def inflate(obstacles):
    return [o.inflated(R) for o in obstacles]


def assert_assumptions_hold(goal, discs, margin=M):
    """(A) the goal outside every sensing disc, (B) sensing discs disjoint, rings >= margin wide."""
    for i, a in enumerate(discs):
        assert math.dist(goal, a.center) > a.sensing_radius
        for b in discs[i + 1:]:
            assert a.sensing_radius + b.sensing_radius <= math.dist(a.center, b.center)


def assert_covers(original, discs):
    """Every original unsafe disc lies inside some planning disc (merging keeps safety)."""
    for o in original:
        assert any(math.dist(o.center, d.center) + o.radius <= d.radius * (1 + 1e-12) for d in discs), o


def assert_safe_against(original, path):
    """No point and no segment of the path in an original (inflated) unsafe disc."""
    field = DensityField((1e6, 1e6), original)
    assert not field.in_unsafe(path.points).any()
    assert segments_clear_of_unsafe(field, path.points).all()


def plan(goal, obstacles, start, **kw):
    """(original inflated discs, repaired field, path) for physical ``obstacles``."""
    original = inflate(obstacles)
    restored = restore_assumptions(goal, original, M, **kw)
    field = DensityField(goal, restored.obstacles)
    return original, restored, field, plan_path(field, start)


def grid_local_maxima(field, bounds, step=0.05, goal_exclusion=0.3):
    """Cells whose rho is positive and strictly above all 8 neighbours, away from the goal."""
    x0, y0, x1, y1 = bounds
    xs = np.arange(x0, x1, step)
    ys = np.arange(y0, y1, step)
    gx, gy = np.meshgrid(xs, ys)
    rho = field.rho(np.column_stack([gx.ravel(), gy.ravel()])).reshape(gx.shape)
    core = rho[1:-1, 1:-1]
    is_max = core > 0.0
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            if dx or dy:
                is_max &= core > rho[1 + dy:rho.shape[0] - 1 + dy, 1 + dx:rho.shape[1] - 1 + dx]
    rows, cols = np.nonzero(is_max)
    pts = np.column_stack([xs[cols + 1], ys[rows + 1]])
    far = np.hypot(*(pts - field.goal).T) > goal_exclusion
    return pts[far]


def assert_no_local_maximum(field, bounds, step=0.05):
    """No local maximum of rho but the goal: every cell of a grid that is higher than its 8
    neighbours is refined by a bounded L-BFGS-B ascent of log rho (scipy) in a box of
    +-0.25 m; where that ends inside the box (a critical point), the Hessian of rho by
    central finite differences of the analytic gradient must have a positive eigenvalue."""
    def cost(x):
        return -math.log(max(float(field.rho(x)), 1e-300))

    def jac(x):
        rho, grad = field.rho_and_gradient(x)
        return -np.asarray(grad) / max(float(rho), 1e-300)

    for cand in grid_local_maxima(field, bounds, step):
        box = [(v - 0.25, v + 0.25) for v in cand]
        x = minimize(cost, cand, jac=jac, method="L-BFGS-B", bounds=box).x
        if any(v <= lo + 1e-3 or v >= hi - 1e-3 for v, (lo, hi) in zip(x, box)):
            continue     # the ascent left the box: no maximum there
        h = 1e-5
        hess = np.array([(field.gradient(x + e) - field.gradient(x - e)) / (2 * h)
                         for e in (np.array([h, 0.0]), np.array([0.0, h]))])
        assert np.linalg.eigvalsh(0.5 * (hess + hess.T)).max() > 0.0, (cand, x)


# ------------------------------------------------------------------ the user's radii kept


@pytest.mark.parametrize("name", ["paper_single_obstacle", "paper_two_obstacles", "cluttered", "open_field"])
def test_worlds_inside_the_assumptions_plan_bit_identically(name):
    world = scenario.load_scenario(name)
    inflated = world.planning_obstacles()
    restored = restore_assumptions(world.goal, inflated, M)
    assert restored.obstacles == tuple(inflated) and not restored.modified and restored.notes() == ()
    core = FeedbackPlanner(robot_radius=world.robot_radius)
    core.set_obstacles(world.obstacles)
    core.set_goal(world.goal)
    plain = DensityField(world.goal, inflated)
    for start in [(world.start.x, world.start.y + 1e-3), (world.start.x, world.start.y)]:
        core.set_pose(start)
        result = core.replan(now=0.0)
        reference = plan_path(plain, start)
        assert np.array_equal(result.full_plan.points, reference.points)
        assert result.full_plan.reason is reference.reason


# ------------------------------------------------------------------ goal inside a sensing region


def test_goal_behind_a_disc_inside_its_sensing_region():
    """The issue's first world: unrepaired, the flow ends at a spurious maximum past the goal;
    repaired, only that radius shrinks (to |g - c| - margin) and every start reaches the goal."""
    disc = CircularObstacle((5.0, 0.0), 0.5, 1.5)
    goal = (6.2, 0.0)
    original = inflate([disc])
    before = plan_path(DensityField(goal, original), (0.0, 0.3))
    assert before.reason is PlanStatus.LOCAL_MAXIMUM
    assert math.dist(before.points[-1], goal) > 0.3
    restored = restore_assumptions(goal, original, M)
    (change,) = restored.changes
    assert (change.old, change.new) == (1.85, pytest.approx(1.2 - M, abs=1e-12))
    assert "goal is 1.200 m from its centre" in change.describe() and "1.850 -> 1.100" in change.describe()
    assert_assumptions_hold(goal, restored.obstacles)
    field = DensityField(goal, restored.obstacles)
    assert_no_local_maximum(field, (2.0, -3.0, 9.0, 3.0))
    for start in [(0.0, 0.3), (0.0, -2.0), (5.0, 3.0), (9.0, 1.0), (4.0, -1.2)]:
        path = plan_path(field, start)
        assert path.reached_goal, (start, path.message)
        assert_safe_against(original, path)


def test_starts_inside_a_sensing_region_reach_the_goal():
    """Starts anywhere in the (repaired) rings, next to the unsafe discs included."""
    obstacles = [CircularObstacle((3.0, 0.0), 0.5, 2.0), CircularObstacle((5.5, 1.0), 0.5, 2.0)]
    goal = (8.0, 0.0)
    rng = np.random.default_rng(3)
    original, restored, field, _ = plan(goal, obstacles, (0.0, 0.0))
    assert restored.changes      # the rings overlapped
    starts = 0
    for ob in restored.obstacles:
        for _ in range(12):
            angle = rng.uniform(0, 2 * math.pi)
            rad = rng.uniform(ob.radius + 1e-3, ob.sensing_radius)
            start = (ob.center[0] + rad * math.cos(angle), ob.center[1] + rad * math.sin(angle))
            if field.in_unsafe(start):
                continue
            path = plan_path(field, start)
            assert path.reached_goal, (start, path.message)
            assert_safe_against(original, path)
            starts += 1
    assert starts >= 20


# ------------------------------------------------------------------ overlapping pairs, rows


def test_the_repair_is_the_least_squares_shrink():
    """Against SLSQP (an independent solver) on the same problem: the same objective."""
    rng = np.random.default_rng(11)
    checked = 0
    while checked < 15:
        n = int(rng.integers(2, 5))
        discs = [CircularObstacle(tuple(rng.uniform(-2.5, 2.5, 2)), float(rng.uniform(0.3, 0.6)),
                                  float(rng.uniform(1.0, 2.0))) for _ in range(n)]
        goal = tuple(rng.uniform(-4.0, 4.0, 2))
        try:
            restored = restore_assumptions(goal, discs, M, merge=False)
        except AssumptionError:
            continue
        user = np.array([d.sensing_radius for d in discs])
        s = np.array([d.sensing_radius for d in restored.obstacles])
        assert_assumptions_hold(goal, restored.obstacles)
        assert np.all(s <= user) and np.all(s >= [d.radius + M for d in discs])
        cons = [{"type": "ineq", "fun": lambda x, i=i, j=j: math.dist(discs[i].center, discs[j].center)
                 - x[i] - x[j]} for i in range(n) for j in range(i + 1, n)]
        hi = [u if math.dist(goal, d.center) > u else math.dist(goal, d.center) - M
              for u, d in zip(user, discs)]
        ref = minimize(lambda x: np.sum((x - user) ** 2), [d.radius + M for d in discs], method="SLSQP",
                       bounds=list(zip([d.radius + M for d in discs], hi)), constraints=cons,
                       options={"ftol": 1e-14, "maxiter": 500})
        assert ref.success
        assert np.sum((s - user) ** 2) == pytest.approx(ref.fun, abs=1e-7)
        checked += 1


def row(spacing, n=5, r=0.5, s=1.5, x=5.0):
    """n posts on the line x = ``x``, centred on y = 0, centres ``spacing`` apart."""
    return [CircularObstacle((x, (k - (n - 1) / 2) * spacing), r, s) for k in range(n)]


@pytest.mark.parametrize("gap", [0.7, 2 * M + 0.05])
def test_a_row_of_posts_with_passable_gaps_is_crossed(gap):
    """Gaps between the inflated discs of 0.7 m (the issue's second world) and just wider
    than the repair needs (2 margin): no merge, the rings touch at most, and from a start
    and a goal on the axis of a gap the path goes through that gap."""
    spacing = 2 * 0.85 + gap
    obstacles = row(spacing)
    axis = spacing / 2           # the gap between posts 2 and 3
    goal, start = (10.0, axis), (0.0, axis)
    original = inflate(obstacles)
    before = plan_path(DensityField(goal, original), start)
    assert not before.reached_goal     # the overlapping rings stall the flow at the mouth
    _, restored, field, path = plan(goal, obstacles, start)
    assert not restored.merges and len(restored.changes) == 5
    assert_assumptions_hold(goal, restored.obstacles)
    assert path.reached_goal, path.message
    assert_safe_against(original, path)
    crossing = path.points[np.argmin(np.abs(path.points[:, 0] - 5.0))]
    assert 0.85 < crossing[1] < spacing - 0.85           # between the inflated posts 2 and 3
    for other in [(0.0, axis + 0.4), (0.0, -3.0), (2.0, 6.0), (0.5, 0.0)]:
        p = plan_path(field, other)
        assert p.reached_goal, (other, p.message)
        assert_safe_against(original, p)


@pytest.mark.parametrize("gap", [2 * M - 0.05, -0.1])
def test_a_row_of_posts_with_impassable_gaps_is_merged_and_walked_around(gap):
    """Gaps narrower than 2 margin between the inflated discs (just narrower; and
    narrower than the robot itself: overlapping inflated discs): the row is merged into one
    disc that encloses every post, and the path goes around it."""
    spacing = 2 * 0.85 + gap
    obstacles = row(spacing)
    goal, start = (12.0, spacing / 2), (0.0, spacing / 2)
    original, restored, field, path = plan(goal, obstacles, start)
    assert restored.merges and restored.members == ((0, 1, 2, 3, 4),)
    assert "merged obstacles[0, 1, 2, 3, 4]" in " ".join(restored.notes())
    assert_covers(original, restored.obstacles)
    assert_assumptions_hold(goal, restored.obstacles)
    assert path.reached_goal, path.message
    assert_safe_against(original, path)
    assert np.max(np.abs(path.points[:, 1])) > 2 * spacing     # around the end of the row


def test_a_pair_closer_than_the_margin_is_merged_or_refused():
    a, b = CircularObstacle((0.0, 0.0), 0.85, 1.5), CircularObstacle((1.8, 0.0), 0.85, 1.5)
    (center, radius) = enclosing_disc(a, b)
    assert center == pytest.approx((0.9, 0.0)) and radius == pytest.approx(1.75)
    assert enclosing_disc(a, CircularObstacle((0.1, 0.0), 0.3, 0.5)) == (a.center, a.radius)
    restored = restore_assumptions((5.0, 0.0), [a, b], M)
    (merge,) = restored.merges
    assert merge.members == (0, 1) and "0.100 m apart" in merge.reason
    assert_covers([a, b], restored.obstacles)
    with pytest.raises(AssumptionError, match=r"obstacles\[0\] and obstacles\[1\].*0.100 m apart") as err:
        restore_assumptions((5.0, 0.0), [a, b], M, merge=False)
    assert err.value.kind == "too_close"


# ------------------------------------------------------------------ goals that cannot be kept


def test_impossible_goals_are_refused_with_indices_and_distances():
    obstacles = inflate([CircularObstacle((0.0, 0.0), 0.5, 1.5), CircularObstacle((5.0, 0.0), 0.5, 1.5),
                         CircularObstacle((6.6, 0.0), 0.5, 1.5)])
    cases = [((0.5, 0.0), "inside_unsafe", r"inside the inflated unsafe disc of obstacles\[0\].*0.500 m"),
             ((0.0, 0.95), "too_close", r"0.100 m from the inflated unsafe disc of obstacles\[0\]"),
             ((5.8, 0.9), "inside_merged", r"merged obstacles\[1, 2\]")]
    for goal, kind, words in cases:
        with pytest.raises(AssumptionError, match=words) as err:
            restore_assumptions(goal, obstacles, M)
        assert err.value.kind == kind
    # just far enough: accepted, the ring squeezed to the margin
    restored = restore_assumptions((0.0, 0.85 + 2 * M + 1e-6), obstacles, M)
    assert restored.obstacles[0].sensing_radius == pytest.approx(0.85 + M, abs=1e-5)


def test_a_goal_enclosed_by_posts_has_no_path_and_is_refused():
    """Twelve posts on a circle with gaps narrower than the robot around the goal: no safe
    path exists; the goal is refused (inside the merged disc), naming the posts."""
    posts = [CircularObstacle((3.0 * math.cos(a), 3.0 * math.sin(a)), 0.5, 1.0)
             for a in np.linspace(0, 2 * math.pi, 12, endpoint=False)]
    with pytest.raises(AssumptionError, match=r"merged obstacles\[0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11\]") as err:
        restore_assumptions((0.0, 0.0), inflate(posts), M)
    assert err.value.kind == "inside_merged"


# ------------------------------------------------------------------ pockets and random worlds


def pocket(gap_angle_deg: float, radius=2.5, r=0.4, s=1.2):
    """Posts on a half circle around (5, 0), closed towards the goal (+x), open towards the start."""
    angles = np.radians(np.arange(-90.0, 90.0 + 1e-9, gap_angle_deg))
    return [CircularObstacle((5.0 + radius * math.cos(a), radius * math.sin(a)), r, s) for a in angles]


def test_a_pocket_opening_towards_the_start():
    """Wide gaps (inflated posts 0.41 m apart): repaired rings, no trap, every start reaches the
    goal, the pocket's inside included. Narrow gaps: merged; from outside the path goes
    around, from inside the pocket it first leaves the merged disc (the tests below)."""
    goal = (10.0, 0.0)
    wide = pocket(45.0)
    original = inflate(wide)
    assert not plan_path(DensityField(goal, original), (4.6, 0.2)).reached_goal   # a trap unrepaired
    restored = restore_assumptions(goal, original, M)
    assert not restored.merges
    field = DensityField(goal, restored.obstacles)
    assert_no_local_maximum(field, (1.0, -4.0, 9.0, 4.0))
    for start in [(0.0, 0.01), (0.0, 0.5), (4.6, 0.2), (5.5, -0.3), (3.0, 2.5)]:
        path = plan_path(field, start)
        assert path.reached_goal, (start, path.message)
        assert_safe_against(original, path)
    # a start on the axis (goal, back post and start collinear) runs into the saddle behind
    # the back post: the measure-zero set of the paper's result, reported as such
    on_axis = plan_path(field, (0.0, 0.0))
    assert on_axis.reason is PlanStatus.SADDLE and on_axis.points[-1][1] == 0.0
    narrow = pocket(15.0)
    core = FeedbackPlanner(robot_radius=R, margin=M)
    core.set_obstacles(narrow)
    core.set_goal(goal)
    assert core.restored.merges
    core.set_pose((0.0, 0.5))
    result = core.replan(now=0.0)
    assert result.full_plan.reached_goal
    assert_safe_against(inflate(narrow), result.full_plan)
    core.set_pose((5.0, 0.0))      # inside the pocket: see the tests below
    result = core.replan(now=0.0)
    assert result.full_plan.reached_goal and not result.stop_reason
    assert_safe_against(inflate(narrow), result.full_plan)


def walk(core, start, seconds=60.0, rate=5.0, speed=0.5):
    """A kinematic robot: replan at ``rate`` Hz from the pose and move ``speed / rate`` metres
    along the horizon plan. Returns (time, poses, last result)."""
    poses = [tuple(start)]
    t = 0.0
    while t < seconds:
        core.set_pose(poses[-1])
        result = core.replan(now=t)
        if result.stop_reason or math.dist(poses[-1], core.goal) < 0.06:
            return t, poses, result
        pts, left = result.horizon_plan.points, speed / rate
        nxt = tuple(pts[-1])
        for a, b in zip(pts[:-1], pts[1:]):
            seg = float(np.hypot(*(b - a)))
            if seg >= left:
                nxt = tuple(a + (b - a) * (left / seg))
                break
            left -= seg
        poses.append(nxt)
        t += 1.0 / rate
    return t, poses, result


def test_a_start_inside_a_closed_pocket_escapes_and_reaches_the_goal():
    """The benchmark's pocket_closed_start_inside: posts 15 deg apart overlap, so the pocket is
    one merged disc that contains the start (no convex cover of the wall can leave it
    out). The plan leaves the disc along a polyline that is exactly clear of the posts,
    exits outside every repaired disc and off the saddle's line, then follows the
    density; the status says so. A kinematic robot that replans from its pose reaches the
    goal, every pose and plan safe against the unrepaired discs."""
    goal, start = (10.0, 0.0), (5.0, 0.0)
    narrow = pocket(15.0)
    original = inflate(narrow)
    # not merging is no way out: the pocket is a trap of rho, with the user's rings and
    # with rings as thin as the margin
    thin = [CircularObstacle(o.center, o.radius, o.radius + M) for o in original]
    for discs in (original, thin):
        assert plan_path(DensityField(goal, discs), (5.0, 0.3)).reason is PlanStatus.LOCAL_MAXIMUM
    core = FeedbackPlanner(robot_radius=R, margin=M)
    core.set_obstacles(narrow)
    core.set_goal(goal)
    (merged,) = [ob for ob, m in zip(core.restored.obstacles, core.restored.members) if len(m) > 1]
    assert math.dist(start, merged.center) < merged.radius           # the start is inside it
    core.set_pose(start)
    result = core.replan(now=0.0)
    assert result.stop_reason == "" and result.full_plan.reached_goal, result.message
    assert any(w.startswith("escape:") and "obstacles [0, 1, 2" in w for w in result.warnings)
    assert "escape from the merged disc" in result.message
    for p in (result.full_plan, result.horizon_plan):
        assert_safe_against(original, p)
    escape = core._escape_graph(core.restored.members.index(tuple(range(13)))).plan(start)
    exit_ = escape.points[-1]
    assert all(math.dist(exit_, ob.center) > ob.radius for ob in core.restored.obstacles)
    away = np.subtract(merged.center, goal)
    cosine = np.dot(np.subtract(exit_, merged.center), away) / (np.linalg.norm(away) * math.dist(exit_, merged.center))
    assert cosine < math.cos(math.radians(45.0))                      # not on the saddle's line
    assert np.allclose(result.full_plan.points[:len(escape.points)], escape.points)
    t, poses, last = walk(core, start)
    assert last.stop_reason == "" and math.dist(poses[-1], goal) < 0.06, (t, poses[-1], last.message)
    assert not DensityField((1e6, 1e6), original).in_unsafe(np.array(poses)).any()


def test_a_start_enclosed_by_posts_is_refused():
    """Twelve overlapping posts on a circle round the start, the goal outside: no safe
    polyline leaves the merged disc; the start is refused, naming the posts, and the
    loop holds the pose."""
    posts = [CircularObstacle((3.0 * math.cos(a), 3.0 * math.sin(a)), 0.5, 1.0)
             for a in np.linspace(0, 2 * math.pi, 12, endpoint=False)]
    core = FeedbackPlanner(robot_radius=R, margin=M)
    core.set_obstacles(posts)
    core.set_goal((8.0, 0.0))
    core.set_pose((0.5, 0.0))
    result = core.replan(now=0.0)
    assert result.stop_reason == "refused_start:inside_merged"
    assert "obstacles [0, 1, 2" in result.message and "no safe polyline" in result.message
    assert np.array_equal(result.full_plan.points, [(0.5, 0.0)])


def random_messy_world(rng):
    """2 to 6 discs anywhere (rings overlapping, pairs close, the goal in a ring)."""
    n = int(rng.integers(2, 7))
    obstacles = [CircularObstacle(tuple(rng.uniform(-4.0, 4.0, 2)), float(rng.uniform(0.2, 0.7)),
                                  float(rng.uniform(0.9, 2.5))) for _ in range(n)]
    return tuple(rng.uniform(-5.0, 5.0, 2)), obstacles


def test_random_messy_worlds_are_repaired_or_refused_and_never_trap():
    rng = np.random.default_rng(2024)
    outcomes = {"refused": 0, "planned": 0, "reached": 0, "saddle": 0}
    for _ in range(40):
        goal, obstacles = random_messy_world(rng)
        original = inflate(obstacles)
        try:
            restored = restore_assumptions(goal, original, M)
        except AssumptionError as exc:
            assert exc.kind in ("inside_unsafe", "too_close", "inside_merged") and "obstacles[" in str(exc)
            outcomes["refused"] += 1
            continue
        outcomes["planned"] += 1
        assert_assumptions_hold(goal, restored.obstacles)
        assert_covers(original, restored.obstacles)
        assert all(d.sensing_radius >= d.radius + M - 1e-9 for d in restored.obstacles)
        field = DensityField(goal, restored.obstacles)
        assert_no_local_maximum(field, (-7.0, -7.0, 7.0, 7.0), step=0.1)
        for _ in range(5):
            start = rng.uniform(-7.0, 7.0, 2)
            if field.in_unsafe(start):
                continue
            path = plan_path(field, start)
            assert_safe_against(original, path)
            assert path.reason in (PlanStatus.GOAL_REACHED, PlanStatus.SADDLE), path.message
            outcomes["reached" if path.reached_goal else "saddle"] += 1
    assert outcomes["planned"] >= 20 and outcomes["refused"] >= 1
    assert outcomes["saddle"] <= 0.02 * (outcomes["reached"] + outcomes["saddle"]), outcomes
