"""Goals next to an obstacle (no rclpy): plan to where the assumptions hold, then a straight
segment under the paper's near-goal controller.

:func:`~legged_density_planner.planning.assumptions.restore_assumptions` needs 2 x margin
between an inflated disc and the goal for a sensing ring; a goal closer than that (but
outside the disc) is one a robot fits at, and users park robots next to walls. Remark 1
of the paper ends every path with the pure linear attractor -k (x - goal) inside a ball
round the goal; its flow is a straight line to the goal. So such a goal is reached in two
parts:

1. the density flow to ``via``, the point nearest the goal at which (A) and (B) can be
   restored (the convergence guarantee holds to it): candidates on the circle of radius
   r_k + 2m round each disc k the goal is too close to, from the goal's own direction
   outwards in steps of :data:`ANGLE_STEP_DEG` up to :data:`MAX_ANGLE_DEG` either side,
   nearest to the goal first;
2. the straight segment ``via`` -> goal, timed by the saturated linear attractor, accepted
   only if it is exactly clear of every inflated disc (the exact point-to-segment
   distance, :func:`~legged_density_planner.planning.escape.segment_clearance`).

From the radial candidate the segment runs straight towards the disc's centre and stops
at the goal, so it is clear of that disc by the goal's own distance to it; the other
discs decide whether it is taken. Where no candidate passes, the goal is refused
(``too_close``) naming why.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from legged_density_planner.common.validation import point2, positive_number
from legged_density_planner.planning.assumptions import AssumptionError, Restored, restore_assumptions
from legged_density_planner.planning.escape import segment_clearance

ANGLE_STEP_DEG = 5.0
MAX_ANGLE_DEG = 90.0
#: how much farther than r + 2m a candidate lies (so that the repair's bound holds in floating point)
RING_SLACK = 1e-6


@dataclass(frozen=True)
class Approach:
    """How a goal too close to a disc for a ring is reached: the flow to ``via`` (planned on
    ``restored``), then the straight segment to ``goal`` with ``clearance`` (m, exact) to the
    inflated discs. ``members``: the input obstacles the goal is too close to."""

    goal: tuple[float, float]
    via: tuple[float, float]
    restored: Restored
    clearance: float
    members: tuple[int, ...]

    @property
    def length(self) -> float:
        return math.hypot(self.goal[0] - self.via[0], self.goal[1] - self.via[1])

    def describe(self) -> str:
        return (f"goal ({self.goal[0]:.3f}, {self.goal[1]:.3f}) is too close to obstacles {list(self.members)} "
                f"for a sensing ring: the density plans to ({self.via[0]:.3f}, {self.via[1]:.3f}), where the "
                f"assumptions hold, and the near-goal controller (Remark 1) finishes along a {self.length:.3f} m "
                f"straight segment exactly clear of every inflated disc by {self.clearance:.3f} m")


def too_close(goal, obstacles, margin: float) -> list[int]:
    """The (inflated) discs the goal is outside of but closer to than 2 x margin while inside
    their sensing disc: the ones that leave no ring between them and the goal."""
    g = point2("goal", goal)
    m = positive_number("margin", margin)
    out = []
    for k, ob in enumerate(obstacles):
        d = math.hypot(g[0] - ob.center[0], g[1] - ob.center[1])
        if ob.radius < d <= ob.sensing_radius and d < ob.radius + 2.0 * m:
            out.append(k)
    return out


def candidates(goal, obstacles, margin: float, ks) -> list[tuple[float, float]]:
    """The via points to try, nearest to the goal first (see the module docstring)."""
    g = point2("goal", goal)
    n = int(round(MAX_ANGLE_DEG / ANGLE_STEP_DEG))
    out = []
    for k in ks:
        ob = obstacles[k]
        cx, cy = ob.center
        theta = math.atan2(g[1] - cy, g[0] - cx)
        radius = (ob.radius + 2.0 * margin) * (1.0 + RING_SLACK)
        for j in range(-n, n + 1):
            a = theta + math.radians(j * ANGLE_STEP_DEG)
            out.append((cx + radius * math.cos(a), cy + radius * math.sin(a)))
    out.sort(key=lambda p: math.hypot(p[0] - g[0], p[1] - g[1]))    # stable: -j before +j at a tie
    return out


def plan_approach(goal, obstacles, margin: float) -> Approach:
    """The :class:`Approach` to ``goal`` among the inflated ``obstacles``, or
    :class:`AssumptionError` (``too_close``) naming why there is none; ValueError for a goal
    the repair refuses for another reason (inside a disc: nothing to approach)."""
    g = point2("goal", goal)
    obstacles = tuple(obstacles)
    ks = too_close(g, obstacles, margin)
    if not ks:
        raise ValueError(f"goal ({g[0]:.3f}, {g[1]:.3f}) is not too close to any obstacle for a ring: "
                         f"nothing to approach")
    for ob in obstacles:
        if math.hypot(g[0] - ob.center[0], g[1] - ob.center[1]) <= ob.radius:
            raise AssumptionError("inside_unsafe", f"goal ({g[0]:.3f}, {g[1]:.3f}) lies inside an inflated disc")
    reasons = {"no ring": 0, "segment blocked": 0}
    for via in candidates(g, obstacles, margin, ks):
        if any(math.hypot(via[0] - ob.center[0], via[1] - ob.center[1]) <= ob.radius for ob in obstacles):
            reasons["segment blocked"] += 1
            continue
        clearance = float(segment_clearance(np.array(via), np.array(g), obstacles))
        if not clearance > 0.0:
            reasons["segment blocked"] += 1
            continue
        try:
            restored = restore_assumptions(via, obstacles, margin)
        except AssumptionError:
            reasons["no ring"] += 1
            continue
        return Approach(goal=g, via=via, restored=restored, clearance=clearance, members=tuple(ks))
    raise AssumptionError(
        "too_close",
        f"goal ({g[0]:.3f}, {g[1]:.3f}) is closer than 2 * margin = {2.0 * margin:g} m to obstacles {ks} "
        f"(no sensing ring fits between them), and no straight segment reaches it from a point where the "
        f"assumptions hold: of {sum(reasons.values())} points on the circles of radius r + 2 * margin within "
        f"{MAX_ANGLE_DEG:g} deg of the goal's direction, {reasons['segment blocked']} see the goal only through "
        f"an inflated disc and {reasons['no ring']} break the assumptions themselves")


def segment_plan(start, goal, *, gain: float, saturation: float, dt: float, goal_tolerance: float):
    """(points (M, 2), times (M,)) of the saturated linear attractor sat(-gain (x - goal)) from
    ``start``: a straight line to the goal (Remark 1), sampled every ``dt`` s until the first
    point within ``goal_tolerance``. The speed along the unit direction u is
    min(gain d, saturation / max(|u_x|, |u_y|)) (the planner's inf-norm saturation)."""
    sx, sy = float(start[0]), float(start[1])
    gx, gy = float(goal[0]), float(goal[1])
    d = math.hypot(gx - sx, gy - sy)
    if d <= goal_tolerance or d == 0.0:
        return np.array([[sx, sy]]), np.zeros(1)
    ux, uy = (gx - sx) / d, (gy - sy) / d
    v_max = saturation / max(abs(ux), abs(uy)) if math.isfinite(saturation) else math.inf
    d_sat = v_max / gain            # beyond it the speed is saturated
    dists, times = [d], [0.0]
    t = 0.0
    while d > goal_tolerance and len(dists) < 100000:
        if d - d_sat > 1e-12:       # saturated: constant speed, up to the linear region's edge
            step = min(v_max * dt, d - d_sat)
            h = step / v_max
            d -= step
        else:                       # linear: d(t) = d0 exp(-gain t)
            h = dt
            d *= math.exp(-gain * h)
        t += h
        dists.append(d)
        times.append(t)
    dist = np.array(dists)
    points = np.column_stack([gx - ux * dist, gy - uy * dist])
    return points, np.array(times)
