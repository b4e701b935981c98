"""Feedback plan from the density: integrate the paper's flow u = gain * grad rho (no rclpy).

The flow (Section IV, eq. (control), with the authors' saturation and Remark 1):

    flow(x)    = floor(sat(gain * grad rho(x)))      sat: scale the whole vector so that its
                                                      largest |component| <= saturation
                                                      floor: scale it up to min_speed if slower
    attract(x) = sat(-near_goal_gain * (x - goal))   linear attractor
    b(x)       = fbar(tau),  tau = (R^2 - d^2) / (R^2 - delta^2),   d = ||x - goal||, R = 2 delta
    u(x)       = (1 - b) flow(x) + b attract(x)

so u is the (saturated) density flow outside the ball of radius 2 delta around the goal,
the pure linear attractor inside the ball of radius delta = ``near_goal_radius`` (the
goal is then locally exponentially stable and the singular grad rho is never evaluated
at the goal), and a smooth blend in between. ``delta`` is reduced to a quarter of the
goal's clearance when an unsafe disc is closer to the goal than 4 delta, so the
attractor (which ignores obstacles) only acts in a ball free of unsafe points.

Saturation and the speed floor only rescale the speed, never the direction, so the
orbits (the path's geometry) are those of the paper's flow. The floor (``min_speed``,
0 disables it) matters where the flow is real but tiny: deep in a sensing ring
(Phi ~ exp(-1/t)), or far from the goal with a large alpha. In the thin shell next to
an unsafe disc where rho underflows to 0 the gradient is numerically 0; the direction
used there is its exact limit, radially away from the disc.

Integration (``method``) keeps safety whatever ``dt``, ``gain`` and ``saturation`` are:

* each step's length is at most ``clearance_fraction`` (< 1) times the current clearance
  to the nearest unsafe disc. The disc of that radius around the current point contains
  no unsafe point, so the whole segment between two path points is safe, and every point
  keeps a positive clearance;
* each step's length is also at most ``max_step_length`` and at most the distance to
  the goal;
* outside the near-goal blend a step is accepted only if rho does not decrease (up to a
  relative 1e-12); otherwise it is halved. The exact flow increases rho monotonically
  (d rho/dt = grad rho . u >= 0), so this only rejects steps where Euler overshoots;
  it also keeps the path out of the shell where rho is numerically 0.

``method="euler"`` is the paper's fixed-step explicit Euler with step ``dt`` (shortened
only by the rules above). ``method="adaptive"`` (default) is explicit Euler with error
control: a step is accepted if its embedded Heun error estimate h ||u(x_new) - u(x)|| / 2
is at most ``step_rtol`` times the step length (the velocity turns by at most about
2 step_rtol rad per step); the next step then grows by up to 2x. ``dt`` is
only its first trial step, so the number of steps follows the geometry, not the flow
time (the flow is slow where it rides a sensing ring). This removes the zig-zag of
fixed-step Euler (paper Fig. b) and is what the node uses.

The time stamps are the integration times of this flow (sum of the accepted steps); the
path's geometry comes from the flow, its timing is re-done by the body planner.

Termination (:class:`PlanStatus`): the goal is reached (d <= goal_tolerance); the
horizon is over (horizon-limited plans, the node's feedback plan); the flow vanished
away from the goal: ||grad log rho|| = ||grad rho|| / rho < ``stall_tolerance`` (this
vanishes only at critical points of rho, not where the flow is merely slow) and the
Hessian of rho says saddle (the measure-zero set of starts the paper's
almost-everywhere result excludes) or local maximum (possible when sensing regions
overlap or the goal lies deep in a sensing ring, outside the paper's assumptions); or
the step limit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from enum import Enum

import numpy as np

from legged_density_planner.common.validation import (check_positive_fields, integer_at_least,
                                                      nonnegative_number, number_in_range, positive_number)
from legged_density_planner.planning.assumptions import AssumptionError, Restored, restore_assumptions  # noqa: F401
from legged_density_planner.planning.density import CircularObstacle, DensityField, as_points
from legged_density_planner.planning import kernels
from legged_density_planner.planning.approach import Approach, plan_approach, segment_plan, too_close
from legged_density_planner.planning.escape import Escape, EscapeGraph, segment_clearance
from legged_density_planner.planning.watch import ProgressWatch, WatchSettings

# A step is accepted when rho_new >= rho_old * (1 - kernels.RHO_SLACK) (rounding slack), and is
# halved at most kernels.MAX_HALVINGS times before the integration gives up (planning.kernels).


class PlanStatus(str, Enum):
    """Why the integration stopped."""

    GOAL_REACHED = "goal_reached"
    HORIZON = "horizon"               # horizon-limited plan: time is up before the goal
    SADDLE = "saddle"                 # flow vanished at a saddle point of rho
    LOCAL_MAXIMUM = "local_maximum"   # flow vanished at a local maximum of rho (a trap)
    STALLED = "stalled"               # flow vanished (or steps collapsed) otherwise
    STEP_LIMIT = "step_limit"         # max_steps used up while still moving


@dataclass(frozen=True)
class PlannerSettings:
    """Tuning of the flow and its integration (defaults from the authors' code ranges)."""

    gain: float = 20.0               # u = gain * grad rho (paper code: 15 - 25)
    saturation: float = 0.5          # inf-norm limit of the flow, m/s (paper code: 0.175 - 0.5); inf: off
    dt: float = 0.05                 # euler: the step, s (paper code: 0.01 - 0.1); adaptive: first step
    max_steps: int = 20000
    horizon: float | None = None     # stop after this much flow time (None: run to the goal)
    goal_tolerance: float = 0.05     # stop radius around the goal, m
    near_goal_radius: float = 0.3    # delta of Remark 1: pure linear attractor inside, m (0: off)
    near_goal_gain: float = 2.0      # k of the linear attractor -k (x - goal), 1/s
    clearance_fraction: float = 0.5  # a step is at most this fraction of the clearance
    max_step_length: float = 0.1     # longest step, m
    stall_tolerance: float = 1e-6    # ||grad log rho|| (1/m) below this: test for a critical point
    min_speed: float = 0.05          # speed floor of the flow, m/s (same orbits; 0: pure flow)
    method: str = "adaptive"         # "adaptive": Euler with error control; "euler": fixed-step Euler
    step_rtol: float = 0.05          # adaptive: Heun error estimate / step length at most this

    def __post_init__(self) -> None:
        check_positive_fields(self, ("gain", "saturation", "dt", "goal_tolerance", "near_goal_gain",
                                     "max_step_length"), allow_inf=("saturation",))
        integer_at_least("max_steps", self.max_steps, 1)
        if self.horizon is not None:
            positive_number("horizon", self.horizon)
        nonnegative_number("near_goal_radius", self.near_goal_radius)
        number_in_range("clearance_fraction", self.clearance_fraction, 0.0, 1.0,
                        open_low=True, open_high=True)
        if self.method not in ("adaptive", "euler"):
            raise ValueError(f"method must be 'adaptive' or 'euler', got {self.method!r}")
        number_in_range("step_rtol", self.step_rtol, 0.0, 0.5, open_low=True)
        ms = nonnegative_number("min_speed", self.min_speed)
        if ms > self.saturation:
            raise ValueError(f"min_speed must not exceed saturation ({self.saturation!r}), "
                             f"got {self.min_speed!r}")
        nonnegative_number("stall_tolerance", self.stall_tolerance)


@dataclass(frozen=True)
class PlannedPath:
    """A planned path: points (M, 2), flow times (M,), and why it ended."""

    points: np.ndarray
    times: np.ndarray
    reached_goal: bool
    reason: PlanStatus
    message: str = ""
    min_clearance: float = math.inf  # smallest clearance to an unsafe disc over the points

    @property
    def length(self) -> float:
        return path_length(self.points)

    @property
    def duration(self) -> float:
        return float(self.times[-1]) if self.times.size else 0.0


def path_length(points) -> float:
    """Sum of the segment lengths of a polyline (M, 2)."""
    pts = np.asarray(points, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise ValueError(f"points must have shape (M, 2), got {pts.shape}")
    if pts.shape[0] < 2:
        return 0.0
    return float(np.sum(np.hypot(np.diff(pts[:, 0]), np.diff(pts[:, 1]))))


def saturate(ux: float, uy: float, limit: float) -> tuple[float, float]:
    """Scale (ux, uy) so that max(|ux|, |uy|) <= limit (direction kept; the authors' inf-norm)."""
    m = max(abs(ux), abs(uy))
    if m > limit:
        k = limit / m
        return ux * k, uy * k
    return ux, uy


def make_settings(settings: PlannerSettings | None = None, **overrides) -> PlannerSettings:
    """Settings with keyword overrides (unknown names are a ValueError naming them)."""
    base = settings if settings is not None else PlannerSettings()
    known = {f.name for f in fields(PlannerSettings)}
    unknown = sorted(set(overrides) - known)
    if unknown:
        raise ValueError(f"unknown planner setting(s) {unknown}; known: {sorted(known)}")
    return replace(base, **overrides) if overrides else base


def flow_velocity(field: DensityField, point, settings: PlannerSettings | None = None,
                  **overrides) -> np.ndarray:
    """The velocity u(x) of the modified, saturated flow at one point (the planner's field)."""
    s = make_settings(settings, **overrides)
    pts, _ = as_points(point, "point")
    x, y = float(pts[0, 0]), float(pts[0, 1])
    params = _flow_params(field, s, _effective_near_goal_radius(field, s))
    ux, uy, _, _ = kernels.velocity(field.kernel_table, np.asarray(field.goal, dtype=float), params, x, y)
    return np.array([ux, uy])


def _effective_near_goal_radius(field: DensityField, s: PlannerSettings) -> float:
    gx, gy = field.goal
    goal_clearance = field.evaluate_point(gx, gy)[3]
    return min(s.near_goal_radius, 0.25 * goal_clearance)


def _flow_params(field: DensityField, s: PlannerSettings, delta: float) -> np.ndarray:
    """The parameter vector of the flow and integration kernels (planning.kernels.P_*)."""
    p = np.empty(kernels.N_PARAMS)
    p[kernels.P_ALPHA], p[kernels.P_V_FLOOR] = field.alpha, field.v_floor
    p[kernels.P_GAIN], p[kernels.P_SATURATION], p[kernels.P_MIN_SPEED] = s.gain, s.saturation, s.min_speed
    p[kernels.P_NEAR_GOAL_GAIN], p[kernels.P_DELTA] = s.near_goal_gain, delta
    p[kernels.P_GOAL_TOL] = s.goal_tolerance
    p[kernels.P_HORIZON] = math.inf if s.horizon is None else s.horizon
    p[kernels.P_ADAPTIVE] = 1.0 if s.method == "adaptive" else 0.0
    p[kernels.P_REL], p[kernels.P_CLEARANCE_FRACTION] = 2.0 * s.step_rtol, s.clearance_fraction
    p[kernels.P_MAX_STEP], p[kernels.P_STALL_TOL], p[kernels.P_DT] = s.max_step_length, s.stall_tolerance, s.dt
    return p


def classify_critical_point(field: DensityField, point, newton_tolerance: float = 1e-3) -> PlanStatus:
    """Where the flow vanished: SADDLE or LOCAL_MAXIMUM of rho from the eigenvalues of its
    Hessian (central differences of the analytic gradient), or STALLED when the point is
    not near a critical point (the Newton step -H^-1 grad rho is longer than
    ``newton_tolerance`` m, i.e. the flow is merely very slow, e.g. far from the goal with
    a large alpha), when rho is numerically 0, or when the Hessian is degenerate."""
    p = np.asarray(point, dtype=float).reshape(2)
    rho, grad = field.rho_and_gradient(p)
    if not float(rho) > 0.0:
        return PlanStatus.STALLED
    h = 1e-5 * max(1.0, float(np.max(np.abs(p))))
    offsets = np.array([[h, 0.0], [-h, 0.0], [0.0, h], [0.0, -h]])
    g = field.gradient(p + offsets)
    hess = np.empty((2, 2))
    hess[:, 0] = (g[0] - g[1]) / (2 * h)
    hess[:, 1] = (g[2] - g[3]) / (2 * h)
    hess = 0.5 * (hess + hess.T)
    eig, vec = np.linalg.eigh(hess)
    scale = float(np.max(np.abs(eig)))
    tiny = 1e-6 * scale
    if not scale > 0.0 or np.min(np.abs(eig)) <= tiny:
        return PlanStatus.STALLED
    newton = vec @ ((vec.T @ grad) / eig)
    if float(np.hypot(*newton)) > newton_tolerance:
        return PlanStatus.STALLED
    if eig[0] < 0.0 < eig[1]:
        return PlanStatus.SADDLE
    if eig[1] < 0.0:
        return PlanStatus.LOCAL_MAXIMUM
    return PlanStatus.STALLED  # a local minimum of rho cannot stop gradient ascent


def plan_path(field: DensityField, start, settings: PlannerSettings | None = None,
              **overrides) -> PlannedPath:
    """Integrate the flow from ``start`` (shape (2,)) until the goal, the horizon, a stall or
    the step limit. Keyword overrides are :class:`PlannerSettings` fields, e.g.
    ``plan_path(field, (0, 0), horizon=2.0, dt=0.01)``.

    Raises ValueError if ``start`` is not a finite (2,) point or lies in an unsafe disc.
    """
    if not isinstance(field, DensityField):
        raise ValueError(f"field must be a DensityField, got {type(field).__name__}")
    s = make_settings(settings, **overrides)
    pts, lead = as_points(start, "start")
    if lead != ():
        raise ValueError(f"start must have shape (2,), got shape {np.shape(start)}")
    x, y = float(pts[0, 0]), float(pts[0, 1])
    ev = field.evaluate_point(x, y)
    if ev[3] <= 0.0:
        k, ob = field.nearest_obstacle((x, y))
        raise ValueError(f"start ({x}, {y}) lies inside the unsafe set of obstacles[{k}] "
                         f"(center {ob.center}, radius {ob.radius})")

    params = _flow_params(field, s, _effective_near_goal_radius(field, s))
    table, goal = field.kernel_table, np.asarray(field.goal, dtype=float)
    xs, ys, ts = np.empty(s.max_steps + 1), np.empty(s.max_steps + 1), np.empty(s.max_steps + 1)
    xs[0], ys[0], ts[0] = x, y, 0.0
    state = np.array([x, y, 0.0, s.dt, ev[3]])
    n, steps_left, skip = 1, s.max_steps, 0
    while True:
        code, n, used = kernels.integrate(table, goal, params, state, steps_left, skip, xs, ys, ts, n)
        steps_left -= used
        x, y = float(state[0]), float(state[1])
        if code != kernels.CANDIDATE:
            break
        # the flow vanishes here: a critical point of rho, or only a slow flow (min_speed keeps it moving)
        rho_here = field.evaluate_point(x, y)[0]
        k1x, k1y, _b, raw = kernels.velocity(table, goal, params, x, y)
        speed = math.hypot(k1x, k1y)
        critical = classify_critical_point(field, (x, y))
        if critical is not PlanStatus.STALLED or speed == 0.0 or s.min_speed == 0.0:
            break
        skip = 1
    dist_goal = math.hypot(x - field.goal[0], y - field.goal[1])
    if code == kernels.GOAL_REACHED:
        status, message = PlanStatus.GOAL_REACHED, f"within {s.goal_tolerance} m of the goal"
    elif code == kernels.HORIZON:
        status, message = PlanStatus.HORIZON, f"horizon {s.horizon} s reached"
    elif code == kernels.STEP_LIMIT:
        status, message = PlanStatus.STEP_LIMIT, f"max_steps = {s.max_steps} used up while still moving"
    elif code == kernels.COLLAPSED:
        status = PlanStatus.STALLED
        message = f"step size collapsed at ({x:.6g}, {y:.6g}): no step along the flow is accepted"
    else:
        status = critical
        what = {PlanStatus.SADDLE: "at a saddle point of rho",
                PlanStatus.LOCAL_MAXIMUM: "at a local maximum of rho (a trap)",
                }.get(status, "(no critical point could be identified)")
        if rho_here == 0.0:
            why = "rho is numerically 0 here (next to an unsafe disc) and min_speed = 0"
        elif speed == 0.0:
            why = f"the velocity is exactly 0 (gain*|grad rho| = {raw:.3g} m/s)"
        else:
            log_grad = raw / (s.gain * rho_here) if rho_here > 0.0 else math.inf
            why = (f"|grad log rho| = {log_grad:.3g} 1/m < stall_tolerance "
                   f"{s.stall_tolerance:g}, gain*|grad rho| = {raw:.3g} m/s")
        message = f"flow vanished {what} at ({x:.6g}, {y:.6g}): {why}, {dist_goal:.4g} m from the goal"
    min_clear = float(state[4])
    xs, ys, ts = xs[:n], ys[:n], ts[:n]

    points = np.column_stack([xs, ys])
    times = np.asarray(ts)
    points.setflags(write=False)
    times.setflags(write=False)
    return PlannedPath(points=points, times=times,
                       reached_goal=status is PlanStatus.GOAL_REACHED,
                       reason=status, message=message, min_clearance=min_clear)


def segments_clear_of_unsafe(field: DensityField, points) -> np.ndarray:
    """Per segment of a polyline (M, 2): True if the closed segment misses every unsafe disc
    (exact point-to-segment distance > radius). Shape (M - 1,)."""
    pts = np.asarray(points, dtype=float)
    if pts.shape[0] < 2:
        return np.ones(0, dtype=bool)
    return segment_clearance(pts[:-1], pts[1:], field.obstacles) > 0.0


# --------------------------------------------------------------------------- the replanning core


@dataclass(frozen=True)
class ReplanResult:
    """One replanning cycle: the plans (or None) and a status for diagnostics.

    ``stop_reason`` is set when the loop has stopped (the plans then hold the robot's
    pose): ``saddle``, ``local_maximum``, ``stalled``, ``no_progress`` (see
    :mod:`~legged_density_planner.planning.watch`), ``refused_goal:<kind>`` (the goal
    became impossible after an obstacle update) or ``refused_start:inside_merged`` (the
    robot inside a merged disc, outside its members, and no safe polyline leaves the disc;
    where one does, the plans begin with it: :mod:`~legged_density_planner.planning.escape`).
    """

    level: str                          # "OK", "WARN" or "ERROR"
    message: str
    horizon_plan: PlannedPath | None    # the feedback plan over the horizon from the pose
    full_plan: PlannedPath | None       # the whole path from the pose to the goal
    warnings: tuple[str, ...] = ()
    stop_reason: str = ""

    @property
    def ok(self) -> bool:
        return self.horizon_plan is not None


def hold_plan(point, reason: PlanStatus, message: str) -> PlannedPath:
    """A one-point plan that holds ``point`` (what a stopped loop publishes)."""
    points = np.array([[float(point[0]), float(point[1])]])
    times = np.zeros(1)
    points.setflags(write=False)
    times.setflags(write=False)
    return PlannedPath(points=points, times=times, reached_goal=False, reason=reason, message=message)


class FeedbackPlanner:
    """The state of a replanning loop (goal, obstacles, pose, tuning, last good plans), without
    ROS: the node converts messages and calls these methods.

    Obstacles are given with their *physical* radius and sensing radius; both are inflated
    by ``robot_radius`` for planning. With ``restore`` (default) the inflated world is
    then passed through :func:`~legged_density_planner.planning.assumptions.restore_assumptions`
    with ``margin`` at every change of goal, obstacles or tuning: sensing radii shrunk,
    too-close pairs merged, impossible goals refused (:class:`AssumptionError`, a
    ValueError); a pose inside a merged disc (but outside its members) is left along an
    escape polyline first. ``replan(now)`` also runs a
    :class:`~legged_density_planner.planning.watch.ProgressWatch` and stops the loop
    (hold plans, ``stop_reason``) when the robot will not reach the goal; a new goal,
    new obstacles or new tuning restart it. Every setter validates its input and raises
    ValueError naming the field and the value, leaving the previous state unchanged.
    """

    def __init__(self, settings: PlannerSettings | None = None, *, alpha: float = 0.2,
                 robot_radius: float = 0.35, horizon: float = 2.0, margin: float = 0.1,
                 restore: bool = True, watch: WatchSettings | None = None):
        self._settings = PlannerSettings() if settings is None else settings
        self._alpha = 0.2
        self._robot_radius = 0.0
        self._horizon = 2.0
        self._margin = 0.1
        self._restore = True
        self._goal: tuple[float, float] | None = None
        self._obstacles: tuple[CircularObstacle, ...] = ()
        self._pose: tuple[float, float] | None = None
        self._field: DensityField | None = None
        self._restored: Restored | None = None
        self._approach: Approach | None = None
        self._final_leg = False         # the robot is on the approach's final segment (latched, see _approach_plans)
        self._escapes: dict[int, EscapeGraph] = {}
        self._watch = ProgressWatch(watch)
        self._stopped: ReplanResult | None = None
        self.last_good: ReplanResult | None = None
        self.configure(alpha=alpha, robot_radius=robot_radius, horizon=horizon, margin=margin,
                       restore=restore, watch=watch)

    # ---------------------------------------------------------------- state
    @property
    def settings(self) -> PlannerSettings:
        return self._settings

    @property
    def alpha(self) -> float:
        return self._alpha

    @property
    def robot_radius(self) -> float:
        return self._robot_radius

    @property
    def horizon(self) -> float:
        return self._horizon

    @property
    def margin(self) -> float:
        return self._margin

    @property
    def restore(self) -> bool:
        return self._restore

    @property
    def watch_settings(self) -> WatchSettings:
        return self._watch.settings

    @property
    def goal(self) -> tuple[float, float] | None:
        return self._goal

    @property
    def pose(self) -> tuple[float, float] | None:
        return self._pose

    @property
    def obstacles(self) -> tuple[CircularObstacle, ...]:
        """The physical obstacles (not inflated)."""
        return self._obstacles

    @property
    def planning_obstacles(self) -> tuple[CircularObstacle, ...]:
        """The discs the density uses: inflated, and repaired / merged with ``restore``."""
        if self._field is not None:
            return self._field.obstacles
        return tuple(o.inflated(self._robot_radius) for o in self._obstacles)

    @property
    def field(self) -> DensityField | None:
        """The density of the current goal and inflated obstacles (None without a valid goal)."""
        return self._field

    @property
    def restored(self) -> Restored | None:
        """What the repair did for the current field (None without a field or ``restore``)."""
        return self._restored

    @property
    def stopped(self) -> ReplanResult | None:
        """The result the loop repeats since it stopped (None while it plans)."""
        return self._stopped

    # ---------------------------------------------------------------- setters
    def _make(self, goal, obstacles, alpha, robot_radius, margin, restore):
        """(field, restored, approach) for ``goal``: with ``restore``, a goal too close to a disc
        for a sensing ring is approached (:mod:`~legged_density_planner.planning.approach`): the
        field is then the density of the approach's via point."""
        inflated = [o.inflated(robot_radius) for o in obstacles]
        restored = approach = None
        if restore:
            try:
                restored = restore_assumptions(goal, inflated, margin)
            except AssumptionError as exc:
                # refused for want of room for a ring next to a disc (not for a pair or a merge)
                if exc.kind != "too_close" or not too_close(goal, inflated, margin):
                    raise
                approach = plan_approach(goal, inflated, margin)      # AssumptionError where none exists
                restored = approach.restored
                return DensityField(approach.via, restored.obstacles, alpha=alpha), restored, approach
            inflated = restored.obstacles
        return DensityField(goal, inflated, alpha=alpha), restored, approach

    def _make_field(self, goal, obstacles, alpha, robot_radius) -> DensityField:
        return self._make(goal, obstacles, alpha, robot_radius, self._margin, self._restore)[0]

    @property
    def approach(self) -> Approach | None:
        """How the current goal is approached when it is too close to a disc for a ring (else None)."""
        return self._approach

    def check_goal(self, goal) -> tuple[float, float]:
        """The goal as floats, or ValueError (non-finite, inside an inflated unsafe set, or
        refused by the repair: :class:`AssumptionError` with its ``kind``)."""
        field, _, approach = self._make(goal, self._obstacles, self._alpha, self._robot_radius,
                                        self._margin, self._restore)
        return approach.goal if approach is not None else field.goal

    def set_goal(self, goal) -> None:
        """A new goal (the watch restarts unless it is the current goal again)."""
        field, restored, approach = self._make(goal, self._obstacles, self._alpha, self._robot_radius,
                                               self._margin, self._restore)
        goal = approach.goal if approach is not None else field.goal
        if goal != self._goal:
            self._restart()
        self._goal, self._field, self._restored, self._approach = goal, field, restored, approach
        self._escapes = {}

    def set_obstacles(self, obstacles) -> None:
        """Replace the (physical) obstacles. Accepted even if the current goal ends up inside
        an inflated one: the world is what it is; replan() then reports the error."""
        obstacles = tuple(obstacles)
        for i, ob in enumerate(obstacles):
            if not isinstance(ob, CircularObstacle):
                raise ValueError(f"obstacles[{i}] must be a CircularObstacle, got {ob!r}")
        if obstacles != self._obstacles:
            self._restart()
        self._obstacles = obstacles
        self._rebuild()

    def set_pose(self, xy) -> None:
        pts, lead = as_points(xy, "pose")
        if lead != ():
            raise ValueError(f"pose must have shape (2,), got shape {np.shape(xy)}")
        self._pose = (float(pts[0, 0]), float(pts[0, 1]))

    def configure(self, settings: PlannerSettings | None = None, *, alpha: float | None = None,
                  robot_radius: float | None = None, horizon: float | None = None,
                  margin: float | None = None, restore: bool | None = None,
                  watch: WatchSettings | None = None) -> None:
        """Change tuning atomically (all or nothing); ValueError names the bad field."""
        new_settings = self._settings if settings is None else settings
        if not isinstance(new_settings, PlannerSettings):
            raise ValueError(f"settings must be PlannerSettings, got {new_settings!r}")
        new_alpha = self._alpha if alpha is None else alpha
        new_rr = self._robot_radius if robot_radius is None else robot_radius
        new_horizon = self._horizon if horizon is None else horizon
        new_margin = self._margin if margin is None else margin
        new_restore = self._restore if restore is None else restore
        new_watch = self._watch.settings if watch is None else watch
        make_settings(new_settings, horizon=new_horizon)  # validates horizon
        nonnegative_number("robot_radius", new_rr)
        positive_number("margin", new_margin)
        if not isinstance(new_restore, bool):
            raise ValueError(f"restore must be a bool, got {new_restore!r}")
        if not isinstance(new_watch, WatchSettings):
            raise ValueError(f"watch must be WatchSettings, got {new_watch!r}")
        DensityField((0.0, 0.0), [], alpha=new_alpha)  # validates alpha
        self._settings, self._alpha = new_settings, float(new_alpha)
        self._robot_radius, self._horizon = float(new_rr), float(new_horizon)
        self._margin, self._restore = float(new_margin), new_restore
        self._watch = ProgressWatch(new_watch)
        self._restart()
        self._rebuild()

    def _restart(self) -> None:
        self._watch.reset()
        self._stopped = None
        self._final_leg = False

    def _rebuild(self) -> None:
        self._field, self._restored, self._approach = None, None, None
        self._escapes = {}
        if self._goal is not None:
            try:
                self._field, self._restored, self._approach = self._make(
                    self._goal, self._obstacles, self._alpha, self._robot_radius, self._margin, self._restore)
            except ValueError:
                self._field = None  # replan() says why

    # ---------------------------------------------------------------- the cycle
    def warnings(self) -> tuple[str, ...]:
        """Conditions outside the paper's assumptions (the planner still plans; none with
        ``restore``, which removes them)."""
        out = []
        field = self._field
        if field is None:
            return ()
        for i, j in field.overlapping_sensing_pairs():
            out.append(f"sensing regions of obstacles[{i}] and obstacles[{j}] overlap "
                       f"(local maxima of rho, i.e. traps, are possible)")
        for k in field.goal_in_sensing_region():
            out.append(f"goal {field.goal} lies inside the sensing region of obstacles[{k}] "
                       f"(Phi(goal) = {float(field.phi(field.goal)[k]):.3g} < 1)")
        return tuple(out)

    def notes(self) -> tuple[str, ...]:
        """What the repair changed (radii from what to what and why, merges, an approach)."""
        notes = () if self._restored is None else self._restored.notes()
        return notes + ((self._approach.describe(),) if self._approach is not None else ())

    def _stop(self, reason: str, message: str, status: PlanStatus) -> ReplanResult:
        hold = hold_plan(self._pose, status, message)
        self._stopped = ReplanResult("ERROR", f"stopped ({reason}), holding the pose: {message}",
                                     hold, hold, stop_reason=reason)
        return self._stopped

    def _inside_merged(self, pose) -> tuple[int, tuple[int, ...]] | None:
        """(planning index, members) of the merged disc that contains ``pose`` while no member's
        inflated disc does, or None."""
        if self._restored is None:
            return None
        px, py = pose
        for k, (ob, members) in enumerate(zip(self._restored.obstacles, self._restored.members)):
            if len(members) > 1 and math.hypot(px - ob.center[0], py - ob.center[1]) <= ob.radius:
                inflated = [self._obstacles[i].inflated(self._robot_radius) for i in members]
                if all(math.hypot(px - o.center[0], py - o.center[1]) > o.radius for o in inflated):
                    return k, members
                return None
        return None

    def _escape_graph(self, k: int) -> EscapeGraph:
        """The escape graph of planning disc k (built once per world, see :mod:`.escape`)."""
        if k not in self._escapes:
            self._escapes[k] = EscapeGraph(self._restored.obstacles[k], self._restored.members[k],
                                           [o.inflated(self._robot_radius) for o in self._obstacles],
                                           self._restored.obstacles, self._goal, self._margin)
        return self._escapes[k]

    def _escape_plans(self, field: DensityField, escape: Escape) -> tuple[PlannedPath, PlannedPath]:
        """(horizon plan, full plan): the escape polyline, timed at the flow's top speed
        (``saturation``; max_step_length / dt if that is infinite), then the flow from its exit."""
        s = self._settings
        speed = s.saturation if math.isfinite(s.saturation) else s.max_step_length / s.dt
        pts = np.asarray(escape.points, dtype=float)
        times = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(pts, axis=0).T)) / speed])
        flow = plan_path(field, escape.exit, s)
        message = (f"{flow.message} (after a {escape.length:.2f} m escape from the merged disc of "
                   f"obstacles {list(escape.members)})")

        def join(tail: PlannedPath | None, head_pts, head_t) -> PlannedPath:
            if tail is None:
                p, t = head_pts, head_t
                reason, clear = PlanStatus.HORIZON, escape.clearance
                msg = f"horizon {self._horizon} s reached on the escape from the merged disc"
            else:
                p = np.vstack([head_pts, tail.points[1:]])
                t = np.concatenate([head_t, head_t[-1] + tail.times[1:]])
                reason = tail.reason
                clear, msg = min(escape.clearance, tail.min_clearance), message
                if tail is not flow:
                    msg = f"{tail.message} (after the escape from the merged disc)"
            return _frozen_path(p, t, reason, msg, clear)

        full = join(flow, pts, times)
        if times[-1] >= self._horizon:
            horizon = join(None, *_cut_polyline(pts, times, self._horizon))
        else:
            rest = plan_path(field, escape.exit, s, horizon=self._horizon - times[-1])
            horizon = join(rest, pts, times)
        return horizon, full

    def _approach_plans(self, field: DensityField) -> tuple[PlannedPath, PlannedPath] | None:
        """(horizon plan, full plan) to a goal too close to a disc for a ring: the flow to the
        approach's via point, then the near-goal controller's straight segment to the goal
        (:func:`~legged_density_planner.planning.approach.segment_plan`). Once the robot is as
        near the goal as the via point is, plus twice ``goal_tolerance`` (where the flow's end
        and the tracking leave it), and sees the goal along a segment exactly clear of the
        inflated discs, the plan is that controller's segment from the robot itself, latched
        until the goal, the obstacles or the tuning change (None if the segment is not clear)."""
        s, ap, pose = self._settings, self._approach, self._pose
        inflated = [o.inflated(self._robot_radius) for o in self._obstacles]
        goal = np.array(ap.goal, float)
        near = math.hypot(pose[0] - ap.goal[0], pose[1] - ap.goal[1]) <= ap.length + 2.0 * s.goal_tolerance
        from_pose = float(segment_clearance(np.array(pose, float), goal, inflated)) \
            if (self._final_leg or near) else None
        if not self._final_leg and near:
            self._final_leg = from_pose > 0.0
        segment = dict(gain=s.near_goal_gain, saturation=s.saturation, dt=s.dt, goal_tolerance=s.goal_tolerance)
        if self._final_leg:
            if not from_pose > 0.0:
                return None
            clear = from_pose
            pts, times = segment_plan(pose, ap.goal, **segment)
            message = (f"within {s.goal_tolerance} m of the goal" if len(pts) == 1 else
                       f"the near-goal controller's straight segment to the goal ({ap.length:.3f} m from the "
                       f"via point)")
            full = _frozen_path(pts, times, PlanStatus.GOAL_REACHED, message, clear)
            return _cut_at(full, self._horizon), full
        flow = plan_path(field, pose, s)
        if not flow.reached_goal:       # the flow stopped short of the via point: as it is
            return plan_path(field, pose, s, horizon=self._horizon), flow
        seg_pts, seg_t = segment_plan(flow.points[-1], ap.goal, **segment)
        clear = float(segment_clearance(np.array(flow.points[-1]), goal, inflated))
        if not clear > 0.0:
            return None
        pts = np.vstack([flow.points, seg_pts[1:]])
        times = np.concatenate([flow.times, flow.times[-1] + seg_t[1:]])
        full = _frozen_path(pts, times, PlanStatus.GOAL_REACHED,
                            f"{flow.message} at the via point, then the near-goal controller's "
                            f"{ap.length:.3f} m straight segment to the goal", min(flow.min_clearance, clear))
        return _cut_at(full, self._horizon), full

    def replan(self, now: float | None = None) -> ReplanResult:
        """Plan from the current pose: the horizon plan and the full path. On an error the
        result carries no plans and :attr:`last_good` is left as it was. With ``now`` (the
        loop's clock, s) the progress watch runs; once it stops the loop, every cycle
        returns the same hold result until the goal, the obstacles or the tuning change."""
        if self._goal is None:
            return ReplanResult("WARN", "waiting for a goal", None, None)
        if self._pose is None:
            return ReplanResult("WARN", "waiting for the robot pose", None, None)
        if self._stopped is not None:
            return self._stopped
        if self._field is None:
            try:
                self._make(self._goal, self._obstacles, self._alpha, self._robot_radius,
                           self._margin, self._restore)
            except ValueError as exc:
                kind = getattr(exc, "kind", "inside_unsafe")
                return self._stop(f"refused_goal:{kind}",
                                  f"goal refused after the obstacle update: {exc}", PlanStatus.STALLED)
            return ReplanResult("ERROR", "no density field", None, None)  # pragma: no cover
        field = self._field
        escape = None
        inside = self._inside_merged(self._pose)
        if inside is not None:
            k, members = inside
            escape = self._escape_graph(k).plan(self._pose)
            if escape is None:
                return self._stop("refused_start:inside_merged",
                                  f"robot pose ({self._pose[0]:.3f}, {self._pose[1]:.3f}) lies inside the "
                                  f"disc that encloses obstacles {list(members)} (merged because they are "
                                  f"too close to plan between) and no safe polyline leaves it: no plan "
                                  f"keeps the guarantees from here", PlanStatus.STALLED)
        try:
            if self._approach is not None and escape is None:
                plans = self._approach_plans(field)
                if plans is None:
                    return ReplanResult("ERROR", "the straight segment from the robot to the goal is not clear of "
                                                 "the inflated discs: no plan", None, None)
                horizon_plan, full_plan = plans
            elif escape is None:
                horizon_plan = plan_path(field, self._pose, self._settings, horizon=self._horizon)
                full_plan = plan_path(field, self._pose, self._settings)
            else:
                horizon_plan, full_plan = self._escape_plans(field, escape)
        except ValueError as exc:  # the robot inside an inflated unsafe set
            return ReplanResult("ERROR", f"robot pose refused: {exc}", None, None)
        if now is not None:
            # leaving a merged disc first leads away from the goal: progress is then
            # measured along the plan (its length), not as the straight distance
            stop = self._watch.update(now, self._pose, self._goal, full_plan.reason.value,
                                      full_plan.points[-1], full_plan.message,
                                      distance=None if escape is None else full_plan.length)
            if stop is not None:
                return self._stop(stop.reason, stop.message, full_plan.reason)
        warnings = self.warnings()
        if self._approach is not None:
            warnings += (("final leg: " if self._final_leg else "approach: ") + self._approach.describe(),)
        if escape is not None:
            ex, ey = escape.exit
            warnings += (f"escape: the robot is inside the disc that encloses obstacles {list(escape.members)} "
                         f"(merged because they are too close to plan between); the plan leaves it along a "
                         f"{escape.length:.2f} m visibility-graph polyline (exact clearance "
                         f"{escape.clearance:.3f} m to the inflated discs) to ({ex:.3f}, {ey:.3f}), then "
                         f"follows the density, whose convergence guarantee starts there",)
        level = "WARN" if warnings else "OK"
        message = f"full path {full_plan.reason.value}: {full_plan.message}"
        if not full_plan.reached_goal:
            level = "WARN"
        result = ReplanResult(level, message, horizon_plan, full_plan, warnings)
        self.last_good = result
        return result


def _frozen_path(points, times, reason: PlanStatus, message: str, clearance: float) -> PlannedPath:
    points, times = np.array(points, float), np.array(times, float)
    points.setflags(write=False)
    times.setflags(write=False)
    return PlannedPath(points=points, times=times, reached_goal=reason is PlanStatus.GOAL_REACHED, reason=reason,
                       message=message, min_clearance=float(clearance))


def _cut_polyline(pts, times, horizon: float):
    """(points, times) of a timed polyline up to ``horizon`` (its last point interpolated there;
    ``times[-1] >= horizon``)."""
    n = int(np.searchsorted(times, horizon))
    u = (horizon - times[n - 1]) / (times[n] - times[n - 1])
    cut = pts[n - 1] + u * (pts[n] - pts[n - 1])
    return np.vstack([pts[:n], cut]), np.concatenate([times[:n], [horizon]])


def _cut_at(path: PlannedPath, horizon: float) -> PlannedPath:
    """``path`` up to flow time ``horizon`` (itself if it ends before)."""
    if path.times[-1] <= horizon:
        return path
    return _frozen_path(*_cut_polyline(path.points, path.times, horizon), PlanStatus.HORIZON,
                        f"horizon {horizon} s reached", path.min_clearance)
