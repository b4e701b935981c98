"""The body planner core (no rclpy): the density path lifted to a timed base reference.

The density planner's path has the right geometry but no usable timing (the flow is
singular at the goal and far too slow elsewhere). This module

1. **smooths the geometry** as the paper's code does, but on a uniform arc-length grid:
   the path is resampled every ``resample_step`` metres, a centred moving average of
   ``smoothing_window`` points smooths x and y (the window shrinks symmetrically at the
   ends, so the start and the goal stay where they are), and the tangent angle is
   unwrapped and passed through a recursive first-order filter, forwards and then
   backwards (zero phase: no lag of the yaw behind the tangent). The velocities vx, vy
   are the derivative of the smoothed geometry times the speed, so they are smoothed by
   the same moving average and stay consistent with the positions (filtering them
   separately, as the paper's code does, would break that);
2. **times it with a speed profile the Go1 can walk**: the largest speed v(s) below
   ``max_speed``, below ``max_yaw_rate / |kappa|`` (the yaw follows the tangent, so its
   rate is kappa v), below ``sqrt(max_lateral_accel / |kappa|)`` (the centripetal
   acceleration kappa v^2 the trot holds on a curve: at 1 m/s it held 0.7 m/s^2 for 25 s and fell
   at 0.75 and 0.8 within 25 s) and below ``sqrt(max_yaw_accel / (2 |kappa'|))``, reached with an
   acceleration of at most ``max_accel`` (and ``max_yaw_accel / (2 |kappa|)``, so that
   d(kappa v)/dt = kappa' v^2 + kappa a stays within ``max_yaw_accel``), and brought to
   zero at the end of the path: the classic forward/backward pass over v^2, with a
   constant acceleration on each segment, so s(t), v(t) are exact and the published
   velocities are the derivative of the published positions. Inside the density
   planner's sensing rings (:meth:`BodyPlanner.set_rings`) the speed is also kept where a
   robot could still turn away (at ``max_lateral_accel``) or stop (at ``max_accel``) before
   the unsafe disc, both from the ring's edge heading at its centre and from the path's own
   heading (:func:`ring_speed_cap`): a ring too narrow for ``max_speed`` slows the walk there,
   and the path's message names it;
3. **keeps the reference continuous**: the reference is a *carrot* state (position,
   velocity, yaw, yaw rate) that is a function of time. A new path is joined from the
   carrot's state at the time it arrives: the carrot is projected onto the new path
   (its speed along the new tangent is kept), and what is left over (a lateral offset,
   a change of direction, a yaw difference) is removed by a cubic Hermite correction
   that starts with exactly that error and its rate and vanishes, with zero rate, after
   a time chosen so that the correction alone stays within the speed/acceleration
   limits. The new reference therefore equals the old one in position, velocity, yaw
   and yaw rate at the switch. While walking, the new path is smoothed with the last
   half metre of the old one in front of it (:func:`stitch`), so the carrot's spot gets
   the same smoothing in every plan (a path starting at the robot is raw at its start).
   A yaw error larger than ``turn_in_place_angle`` (a new goal behind the robot) is
   removed standing on the spot before walking. The corrections add to the new path's
   own motion, so for the ``blend_time`` after a replan the limits can be exceeded by
   what the correction adds (at the density path's kinks: up to 15 % in yaw rate).

:class:`BodyPlanner` is the workspace the node drives: the robot state from the
odometry, the paths from /plan, and ``update(t)`` at the publishing rate, which
returns the reference to publish, the gait and a status. Modes: ``idle`` (no plan:
nothing is published, the NMPC falls back to /cmd_vel), ``tracking``, ``stopping``
(the plan went stale: decelerate to a standstill along the last path) and ``holding``
(at the goal, or after a stop: the pose is held with the stand gait). While the density
planner reports a ``stop_reason`` (:meth:`BodyPlanner.set_planner_stop`, from its status)
its one-point hold path is held as such: the status says the planner stopped, and no goal
is counted as reached. Every refusal
raises ValueError naming the field and the value; the previous reference is kept.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from enum import Enum

import numpy as np

from body_planner import kernels
from legged_density_planner.common.interfaces import BaseReference, CircularObstacle
from legged_density_planner.common.rotations import wrap_angle
from legged_density_planner.common.seen_map import SeenMap
from legged_density_planner.common.rotations import quat_to_matrix
from legged_density_planner.common.validation import (check_nonnegative_fields, check_positive_fields,
                                                      positive_number)
from legged_density_planner.common.robot import MAX_TROT_YAW_RATE, check_trot_speed, nominal_stand

_EPS = 1e-9            # lengths (m) and errors below this are zero
_MIN_SPEED = 1e-3      # m/s: floor of the curvature speed limit (keeps segment times finite)
_MAX_NAMED_RINGS = 3   # rings named in a path's message (the rest counted)
_SLOWER = 1e-6         # m/s: a ring's cap below max_speed by more than this slows the walk


# ---------------------------------------------------------------------------- settings
#: The settings that may be 0; every other one but height (None: nominal) and smoothing_window
#: (an odd integer) must be a finite number > 0.
_NONNEGATIVE_SETTINGS = ("yaw_filter_length", "min_turn_length", "projection_window")


@dataclass(frozen=True)
class BodyPlannerSettings:
    """Limits of the walk, the smoothing and the supervision (SI units)."""

    max_speed: float = 0.5            # m/s, forward speed along the path (at most robot.MAX_TROT_SPEED)
    max_yaw_rate: float = 0.8         # rad/s (at most robot.MAX_TROT_YAW_RATE)
    max_accel: float = 0.5            # m/s^2, along the path
    max_yaw_accel: float = 1.5        # rad/s^2
    max_lateral_accel: float = 0.6    # m/s^2, kappa v^2 on curves (at 1 m/s, a radius of at least 1.67 m)
    height: float | None = None       # m, standing base height (None: the Go1's nominal stance)
    resample_step: float = 0.02       # m, arc-length grid of the smoothed path
    smoothing_window: int = 21        # points of the moving average on x, y (odd; 1: off)
    yaw_filter_length: float = 0.1    # m, arc-length constant of the first-order yaw filter (0: off)
    turn_in_place_angle: float = 0.6  # rad, larger yaw errors are turned out standing first
    min_turn_length: float = 0.5      # m, shorter remaining paths keep the yaw (no turn to a goal behind)
    blend_time: float = 1.0           # s, shortest correction onto a new path
    projection_window: float = 1.0    # m, the carrot is projected onto the path within this of its start
    max_start_offset: float = 1.0     # m, a path starting farther from the robot is refused
    max_lead: float = 0.5             # m, a carrot farther ahead of the robot is re-anchored on it
    max_standing_lead: float = 0.05   # m, the same for a robot that stands (has not begun to follow)
    goal_tolerance: float = 0.15      # m, robot distance to the path end for "goal reached"
    stop_speed: float = 0.1           # m/s, robot speed below which it counts as stopped
    resume_distance: float = 0.3      # m, at the goal only a path ending farther away restarts the walk
    horizon: float = 2.0              # s, length of the published reference
    sample_dt: float = 0.03           # s, sampling of the published reference
    plan_timeout: float = 1.0         # s without a new path before a safe stop
    release_timeout: float = 5.0      # s without a new path before the reference is given up (/cmd_vel)
    path_lookahead: float = 50.0      # m of a path that is used (the rest waits for the next replan)
    sight_radius: float = 0.4         # m, with a seen map: the disc round the carrot that must have been seen

    def __post_init__(self) -> None:
        positive = [f.name for f in fields(self)
                    if f.name not in _NONNEGATIVE_SETTINGS + ("height", "smoothing_window")]
        check_positive_fields(self, positive, prefix="body planner setting ")
        check_nonnegative_fields(self, _NONNEGATIVE_SETTINGS, prefix="body planner setting ")
        check_trot_speed("body planner setting max_speed", self.max_speed)          # the gait's bounds
        check_trot_speed("body planner setting max_yaw_rate", self.max_yaw_rate, MAX_TROT_YAW_RATE, "rad/s")
        if self.height is not None:
            positive_number("body planner setting height", self.height)
        w = self.smoothing_window
        if isinstance(w, bool) or not isinstance(w, int) or w < 1 or w % 2 == 0:
            raise ValueError(f"body planner setting smoothing_window must be an odd integer >= 1, got {w!r}")
        if self.resume_distance < self.goal_tolerance:
            raise ValueError(f"body planner setting resume_distance ({self.resume_distance}) must be >= "
                             f"goal_tolerance ({self.goal_tolerance})")
        if self.release_timeout <= self.plan_timeout:
            raise ValueError(f"body planner setting release_timeout ({self.release_timeout}) must be > "
                             f"plan_timeout ({self.plan_timeout})")
        if self.sample_dt > self.horizon:
            raise ValueError(f"body planner setting sample_dt ({self.sample_dt}) must be <= "
                             f"horizon ({self.horizon})")


# ---------------------------------------------------------------------------- geometry
def validate_path(points, name: str = "path") -> np.ndarray:
    """``points`` as a finite (N, 2) float array, N >= 1; ValueError naming the point otherwise."""
    try:
        a = np.asarray(points, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a list of (x, y) points: {exc}") from exc
    if a.size == 0:
        raise ValueError(f"{name} is empty (no points)")
    if a.ndim != 2 or a.shape[1] != 2:
        raise ValueError(f"{name} must be an (N, 2) array of points, got shape {a.shape}")
    bad = ~np.all(np.isfinite(a), axis=1)
    if bad.any():
        k = int(np.argmax(bad))
        raise ValueError(f"{name}[{k}] = ({a[k, 0]!r}, {a[k, 1]!r}) is not finite "
                         f"({int(bad.sum())} of {len(a)} points)")
    return a


def truncated(points: np.ndarray, length: float) -> np.ndarray:
    """The path up to arc length ``length`` (cut at the first point past it): the cost of
    smoothing and timing then stays bounded however long the plan is. A cut path ends far
    beyond the stopping distance, and the planner's next replan extends it."""
    s = arc_length(points)
    if s[-1] <= length:
        return points
    return points[:int(np.searchsorted(s, length)) + 1]


def arc_length(points: np.ndarray) -> np.ndarray:
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])


def drop_repeats(points: np.ndarray) -> np.ndarray:
    """The points without zero-length steps (the first and the last point kept)."""
    if len(points) < 2:
        return points
    step = np.linalg.norm(np.diff(points, axis=0), axis=1)
    keep = np.concatenate([[True], step > _EPS])
    out = points[keep]
    if not keep[-1]:
        out[-1] = points[-1]
    return out


def resample(points: np.ndarray, step: float) -> np.ndarray:
    """The polyline resampled uniformly in arc length, spacing at most ``step`` (>= 2 segments)."""
    points = drop_repeats(points)
    s = arc_length(points)
    if s[-1] <= _EPS:
        return points[:1].copy()
    n = max(2, int(math.ceil(s[-1] / step)))
    grid = np.linspace(0.0, s[-1], n + 1)
    return np.column_stack([np.interp(grid, s, points[:, 0]), np.interp(grid, s, points[:, 1])])


def moving_average(x: np.ndarray, window: int) -> np.ndarray:
    """Centred moving average over ``window`` (odd) samples along axis 0; near the ends the
    window shrinks symmetrically, so the first and last samples are kept and nothing lags."""
    x = np.asarray(x, float)
    n = len(x)
    if window <= 1 or n < 3:
        return x.copy()
    half = np.minimum(window // 2, np.minimum(np.arange(n), n - 1 - np.arange(n)))
    c = np.concatenate([np.zeros((1,) + x.shape[1:]), np.cumsum(x, axis=0)])
    i = np.arange(n)
    total = c[i + half + 1] - c[i - half]
    count = (2 * half + 1).reshape((n,) + (1,) * (x.ndim - 1))
    return total / count


def first_order_filter(x: np.ndarray, coefficient: float) -> np.ndarray:
    """The recursive first-order (exponential) filter y_k = y_{k-1} + c (x_k - y_{k-1}), y_0 = x_0
    (:func:`body_planner.kernels.first_order_filter`)."""
    return kernels.first_order_filter(np.asarray(x, float), float(coefficient))


def zero_phase_filter(x: np.ndarray, coefficient: float) -> np.ndarray:
    """The first-order filter run forwards and then backwards: no lag, the same smoothing twice.

    Both ends are extended along their local slope over eight time constants, so that the
    start-up transients die out before the data and a linear trend passes unchanged up to
    the ends (instead of lagging there)."""
    x = np.asarray(x, float)
    n = len(x)
    if n < 2 or coefficient >= 1.0:
        return x.copy()
    m = min(n - 1, int(math.ceil(1.0 / coefficient)))
    pad = int(math.ceil(8.0 / coefficient))
    k = np.arange(pad, 0, -1)
    left = x[0] - (x[m] - x[0]) / m * k
    right = x[-1] + (x[-1] - x[-1 - m]) / m * k[::-1]
    padded = np.concatenate([left, x, right])
    y = first_order_filter(first_order_filter(padded, coefficient)[::-1], coefficient)[::-1]
    return y[pad:pad + n]


def tangent_yaw(points: np.ndarray) -> np.ndarray:
    """Unwrapped angle of the tangent at every point (central differences, one-sided at the ends)."""
    d = np.gradient(points, axis=0)
    return np.unwrap(np.arctan2(d[:, 1], d[:, 0]))


@dataclass(frozen=True)
class PathGeometry:
    """A smoothed path: points (M, 2), arc length s (M,) from 0, yaw (M,) unwrapped and its
    curvature kappa = dyaw/ds (M,).

    The position is linear in s between the points (the velocity is exactly the tangent
    times the speed); the curvature is linear and the yaw quadratic in s (the yaw rate
    kappa v is continuous in time, so its rate of change is bounded, not a train of steps)."""

    points: np.ndarray
    s: np.ndarray
    yaw: np.ndarray
    kappa: np.ndarray

    @staticmethod
    def from_yaw(points: np.ndarray, s: np.ndarray, yaw: np.ndarray) -> PathGeometry:
        """The geometry whose curvature is the derivative of ``yaw`` (re-integrated, so that the
        quadratic yaw meets the points)."""
        if len(s) < 2:
            return PathGeometry(points, s, yaw, np.zeros(len(s)))
        kappa = np.gradient(yaw, s)
        psi = yaw[0] + np.concatenate([[0.0], np.cumsum(0.5 * np.diff(s) * (kappa[:-1] + kappa[1:]))])
        return PathGeometry(points, s, psi, kappa)

    @property
    def length(self) -> float:
        return float(self.s[-1])

    @property
    def is_point(self) -> bool:
        return len(self.s) < 2

    def evaluate(self, s):
        """(pos (K, 2), unit tangent (K, 2), yaw (K,), kappa (K,)) at arc lengths ``s`` (K,)."""
        s = np.atleast_1d(np.asarray(s, float))
        if self.is_point:
            k = len(s)
            return (np.repeat(self.points[:1], k, axis=0), np.zeros((k, 2)),
                    np.full(k, float(self.yaw[0])), np.zeros(k))
        i = np.clip(np.searchsorted(self.s, s, side="right") - 1, 0, len(self.s) - 2)
        ds = self.s[i + 1] - self.s[i]
        sigma = np.clip(s - self.s[i], 0.0, ds)
        d = self.points[i + 1] - self.points[i]
        pos = self.points[i] + (sigma / ds)[:, None] * d
        dkappa = (self.kappa[i + 1] - self.kappa[i]) / ds
        yaw = self.yaw[i] + self.kappa[i] * sigma + 0.5 * dkappa * sigma * sigma
        return pos, d / ds[:, None], yaw, self.kappa[i] + dkappa * sigma

    def project(self, p, s_max: float = math.inf) -> float:
        """Arc length of the point of the path nearest to ``p`` among s <= ``s_max``."""
        if self.is_point:
            return 0.0
        a, b = self.points[:-1], self.points[1:]
        d = b - a
        u = np.clip(np.sum((np.asarray(p, float) - a) * d, axis=1) / np.sum(d * d, axis=1), 0.0, 1.0)
        candidates = self.s[:-1] + u * np.diff(self.s)
        dist = np.linalg.norm(a + u[:, None] * d - p, axis=1)
        dist[self.s[:-1] > s_max] = np.inf
        return float(candidates[int(np.argmin(dist))])

    def _rows(self, s) -> tuple:
        pos, _, yaw, kappa = self.evaluate(s)
        return pos, np.atleast_1d(s).astype(float), yaw, kappa

    def tail(self, s0: float) -> PathGeometry:
        """The path from arc length ``s0`` on (s restarting at 0, at least two segments)."""
        if self.is_point or s0 >= self.length - _EPS:
            return PathGeometry(self.points[-1:].copy(), np.zeros(1), self.yaw[-1:].copy(), np.zeros(1))
        keep = self.s > s0 + _EPS
        if keep.sum() == 1:                 # one segment left: split it, so a rest-to-rest timing exists
            first = self._rows([s0, 0.5 * (s0 + self.length)])
        else:
            first = self._rows([s0])
        points = np.vstack([first[0], self.points[keep]])
        s = np.concatenate([first[1], self.s[keep]]) - s0
        return PathGeometry(points, s, np.concatenate([first[2], self.yaw[keep]]),
                            np.concatenate([first[3], self.kappa[keep]]))

    def head(self, length: float) -> PathGeometry:
        """The first ``length`` metres of the path."""
        if self.is_point or length >= self.length:
            return self
        if length <= _EPS:
            return PathGeometry(self.points[:1].copy(), np.zeros(1), self.yaw[:1].copy(), np.zeros(1))
        keep = self.s < length - _EPS
        last = self._rows([length])
        return PathGeometry(np.vstack([self.points[keep], last[0]]), np.concatenate([self.s[keep], last[1]]),
                            np.concatenate([self.yaw[keep], last[2]]),
                            np.concatenate([self.kappa[keep], last[3]]))

    def with_constant_yaw(self, yaw: float) -> PathGeometry:
        n = len(self.s)
        return PathGeometry(self.points, self.s, np.full(n, float(yaw)), np.zeros(n))

    def shifted_yaw(self, turns: int) -> PathGeometry:
        return PathGeometry(self.points, self.s, self.yaw + 2.0 * math.pi * turns, self.kappa)


def point_geometry(xy, yaw: float) -> PathGeometry:
    return PathGeometry(np.asarray(xy, float).reshape(1, 2), np.zeros(1), np.array([float(yaw)]), np.zeros(1))


def smooth_path(points, settings: BodyPlannerSettings) -> PathGeometry:
    """Resample, moving average on x, y, zero-phase first-order filter on the tangent yaw."""
    raw = validate_path(points)
    grid = resample(raw, settings.resample_step)
    if len(grid) < 2:
        return point_geometry(grid[0], 0.0)
    smooth = drop_repeats(moving_average(grid, settings.smoothing_window))
    if len(smooth) < 2:
        return point_geometry(smooth[0], 0.0)
    s = arc_length(smooth)
    yaw = tangent_yaw(smooth)
    if settings.yaw_filter_length > 0:
        step = s[-1] / (len(s) - 1)
        yaw = zero_phase_filter(yaw, 1.0 - math.exp(-step / settings.yaw_filter_length))
    return PathGeometry.from_yaw(smooth, s, yaw)


# ---------------------------------------------------------------------------- timing
@dataclass(frozen=True)
class Timing:
    """Speed v (M,) and time t (M,) at the path's arc lengths s (M,); constant acceleration
    on each segment, at rest after the last point."""

    s: np.ndarray
    v: np.ndarray
    t: np.ndarray

    @property
    def duration(self) -> float:
        return float(self.t[-1])

    def evaluate(self, tau):
        """(s, v) at times ``tau`` (K,) after the start of the motion."""
        tau = np.atleast_1d(np.asarray(tau, float))
        if len(self.s) < 2:
            return np.zeros(len(tau)), np.zeros(len(tau))
        i = np.clip(np.searchsorted(self.t, tau, side="right") - 1, 0, len(self.s) - 2)
        ds = self.s[i + 1] - self.s[i]
        v0, v1 = self.v[i], self.v[i + 1]
        a = (v1 * v1 - v0 * v0) / (2.0 * ds)
        dt = np.clip(tau - self.t[i], 0.0, self.t[i + 1] - self.t[i])
        s = np.minimum(self.s[i] + v0 * dt + 0.5 * a * dt * dt, self.s[i + 1])
        v = np.maximum(v0 + a * dt, 0.0)
        after = tau >= self.t[-1]
        s[after], v[after] = self.s[-1], 0.0
        return s, v


def _safe_ratio(num, den) -> np.ndarray:
    """num / |den|, +inf where den is 0."""
    den = np.abs(np.asarray(den, float))
    out = np.full(den.shape, np.inf)
    np.divide(num, den, out=out, where=den > 0)
    return out


# ---------------------------------------------------------------------------- room to turn
def ring_array(rings) -> np.ndarray:
    """``rings`` (a sequence of CircularObstacle, or rows cx, cy, r, s) as a (K, 4) float array;
    ValueError naming the ring and the value (not finite, r <= 0, s <= r)."""
    rows = [o.as_row() if isinstance(o, CircularObstacle) else o for o in rings]
    try:
        out = np.asarray(rows, float).reshape(len(rows), 4) if rows else np.zeros((0, 4))
    except (TypeError, ValueError):
        raise ValueError(f"rings must be rows (cx, cy, r, s), got {rows!r}") from None
    for k, (cx, cy, r, s) in enumerate(out):
        if not np.all(np.isfinite((cx, cy, r, s))) or not 0.0 < r < s:
            raise ValueError(f"rings[{k}] (cx, cy, r, s) = {tuple(out[k].tolist())} must be finite with "
                             f"0 < r < s")
    return out


def head_on_speed(rings: np.ndarray, lateral_accel: float, accel: float) -> np.ndarray:
    """(K,) the speed each ring leaves room for when it is entered heading at its centre:
    :func:`room_to_turn` at the ring's outer edge (width w = s - r: a turn of radius up to
    w (1 + w / (2 r)) clears the disc, a stop needs at most w)."""
    r, w = rings[:, 2], rings[:, 3] - rings[:, 2]
    return np.sqrt(np.maximum(lateral_accel * w * (1.0 + w / (2.0 * r)), 2.0 * accel * w))


def ring_speed_cap(points, tangents, rings: np.ndarray, lateral_accel: float, accel: float):
    """The body planner's speed cap in the sensing rings: inside ring k at most the ring's
    :func:`head_on_speed` (the room it leaves a robot that first senses disc k at the ring's edge,
    heading at it: the paper's robot only knows of an obstacle inside its ring) and at most
    :func:`room_to_turn` from the path's own position and heading. Returns (cap (M,), per_ring
    (K,)) as :func:`room_to_turn` does."""
    return _ring_caps(points, tangents, rings, lateral_accel, accel,
                      head_on_speed(rings, lateral_accel, accel))


def room_to_turn(points, tangents, rings: np.ndarray, lateral_accel: float, accel: float):
    """The speed at each point of a path from which the robot, heading along the path, still has
    room to avoid the unsafe disc of every sensing ring the point lies in (the paper's rings:
    inside ring k, |x - c_k| <= s_k, the density knows of disc k). Returns (cap (M,), per_ring
    (K,)): the cap (+inf where no ring binds) and each ring's smallest cap along the path (+inf:
    none).

    A robot at p heading along the unit tangent u towards the disc (u . (p - c) < 0) at speed v
    gets away if either manoeuvre clears it:

    * **turn** away at lateral acceleration a_lat, on the circle of radius R = v^2 / a_lat
      tangent to u on the side away from c (centre q = p + R m, m the unit normal of u with
      e = m . (p - c) >= 0). Along that circle the distance to c falls to |q - c| - R and then
      rises, so the turn clears the disc iff |q - c| >= R + r, i.e. D^2 - r^2 >= 2 R (r - e) with
      D = |p - c|: any R when e >= r (the heading passes the disc), else
      R <= (D^2 - r^2) / (2 (r - e));
    * **stop** at ``accel`` within the distance L to the disc along u: v^2 <= 2 accel L (no limit
      where the ray misses the disc, e >= r).

    A point heading away from c (or along the circle) needs neither. Outside its ring an obstacle
    sets no cap: the density does not see it there (the robot reacts within the ring, so the ring
    must leave the room). Nor inside its disc: the density planner does not plan into a disc
    except to leave a merged one along its escape polyline, which must not be held there."""
    return _ring_caps(points, tangents, rings, lateral_accel, accel, None)


def _ring_caps(points, tangents, rings, lateral_accel, accel, ceiling):
    """:func:`room_to_turn`, each ring's cap also at most ``ceiling[k]`` where given."""
    points = np.asarray(points, float)
    tangents = np.asarray(tangents, float)
    m, k = len(points), len(rings)
    cap = np.full(m, np.inf)
    per_ring = np.full(k, np.inf)
    for j in range(k):
        cx, cy, r, s = rings[j]
        rel = points - (cx, cy)
        d2 = np.einsum("ij,ij->i", rel, rel)
        inside = np.flatnonzero((d2 <= s * s) & (d2 > r * r))
        if inside.size == 0:
            continue
        rel, d2, u = rel[inside], d2[inside], tangents[inside]
        along = np.einsum("ij,ij->i", u, rel)                     # u . (p - c): < 0 approaching
        e = np.abs(u[:, 0] * rel[:, 1] - u[:, 1] * rel[:, 0])     # |m . (p - c)|: the heading's miss distance
        room = (d2 - r * r).clip(min=0.0)
        limited = (along < 0.0) & (e < r)
        radius = np.full(inside.size, np.inf)
        radius[limited] = room[limited] / (2.0 * (r - e[limited]))
        stop = np.full(inside.size, np.inf)
        stop[limited] = (-along[limited] - np.sqrt(r * r - e[limited] ** 2)).clip(min=0.0)
        v = np.sqrt(np.maximum(lateral_accel * radius, 2.0 * accel * stop))
        if ceiling is not None:
            v = np.minimum(v, ceiling[j])
        cap[inside] = np.minimum(cap[inside], v)
        per_ring[j] = float(v.min())
    return cap, per_ring


def speed_profile(geometry: PathGeometry, v0: float, settings: BodyPlannerSettings, cap=None) -> Timing:
    """The fastest timing of ``geometry`` from speed ``v0`` to rest at its end within the limits
    (forward/backward pass over v^2) and below ``cap`` (M,) where given. The start speed is
    lowered if the path is too short or too curved to keep it (the caller corrects the difference)."""
    s = geometry.s
    if geometry.is_point:
        return Timing(s.copy(), np.zeros(1), np.zeros(1))
    ds = np.diff(s)
    kappa = np.abs(geometry.kappa)
    near = kappa.copy()                               # the largest |kappa| of the adjacent segments
    near[:-1] = np.maximum(near[:-1], kappa[1:])
    near[1:] = np.maximum(near[1:], kappa[:-1])
    vlim = np.minimum(settings.max_speed, _safe_ratio(settings.max_yaw_rate, near))
    vlim = np.minimum(vlim, np.sqrt(_safe_ratio(settings.max_lateral_accel, near)))
    seg_dkappa = np.sqrt(_safe_ratio(0.5 * settings.max_yaw_accel, np.diff(geometry.kappa) / ds))
    vlim[:-1] = np.minimum(vlim[:-1], seg_dkappa)
    vlim[1:] = np.minimum(vlim[1:], seg_dkappa)
    if cap is not None:
        vlim = np.minimum(vlim, cap)
    vlim = np.maximum(vlim, _MIN_SPEED)
    accel = np.minimum(settings.max_accel,
                       _safe_ratio(0.5 * settings.max_yaw_accel, np.maximum(kappa[:-1], kappa[1:])))
    # forward (accelerate at most accel) and backward (brake at most accel, to rest at the end)
    v = np.sqrt(kernels.speed_squared(float(max(v0, 0.0)) ** 2, vlim * vlim, 2.0 * accel * ds))
    seg_t = 2.0 * ds / np.maximum(v[:-1] + v[1:], _MIN_SPEED)
    return Timing(s.copy(), v, np.concatenate([[0.0], np.cumsum(seg_t)]))


# ---------------------------------------------------------------------------- continuity
@dataclass(frozen=True)
class Blend:
    """A cubic Hermite correction c(tau): c(0) = error, c'(0) = rate, c = c' = 0 from ``duration`` on."""

    duration: float
    error: np.ndarray
    rate: np.ndarray

    def evaluate(self, tau):
        tau = np.atleast_1d(np.asarray(tau, float))
        n = len(self.error)
        if self.duration <= 0:
            return np.zeros((len(tau), n)), np.zeros((len(tau), n))
        T = self.duration
        u = np.clip(tau / T, 0.0, 1.0)[:, None]
        h00, h10 = 2 * u**3 - 3 * u**2 + 1, u**3 - 2 * u**2 + u
        d00, d10 = (6 * u**2 - 6 * u) / T, 3 * u**2 - 4 * u + 1
        c = self.error * h00 + self.rate * T * h10
        dc = self.error * d00 + self.rate * d10
        c[u[:, 0] >= 1.0], dc[u[:, 0] >= 1.0] = 0.0, 0.0
        return c, dc


def blend_duration(error, rate, speed: float, accel: float, minimum: float) -> float:
    """The shortest duration (>= ``minimum``) for which the Hermite correction of ``error``
    with initial ``rate`` adds at most ``speed`` (beyond |rate|) and ``accel``:
    |c'| <= 1.5 |e| / T + |r|, |c''| <= 6 |e| / T^2 + 4 |r| / T."""
    e, r = float(np.linalg.norm(error)), float(np.linalg.norm(rate))
    if e < _EPS and r < _EPS:
        return 0.0
    return max(minimum, 1.5 * e / speed, (4 * r + math.sqrt(16 * r * r + 24 * accel * e)) / (2 * accel))


@dataclass(frozen=True)
class CarrotState:
    """The reference at one time: base position (2,) and velocity (2,) in the world, yaw, yaw rate."""

    pos: np.ndarray
    vel: np.ndarray
    yaw: float
    yaw_rate: float


@dataclass(frozen=True)
class Trajectory:
    """The timed reference for t >= t0: stand ``hold`` s at the start (turning), walk
    ``geometry`` (the rest of ``path`` from arc length ``s_start``) with ``timing``, then rest
    at its end; plus the continuity corrections."""

    t0: float
    geometry: PathGeometry
    timing: Timing
    hold: float
    pos_blend: Blend
    yaw_blend: Blend
    path: PathGeometry
    s_start: float
    sight_limit: float = math.inf     # m along ``geometry`` where the carrot stops: unseen beyond (inf: none)
    ring_limits: tuple = ()           # (ring index, speed m/s): rings whose room to turn slows the walk

    @property
    def sight_limited(self) -> bool:
        return math.isfinite(self.sight_limit)

    @property
    def end_time(self) -> float:
        return self.t0 + max(self.hold + self.timing.duration, self.pos_blend.duration,
                             self.yaw_blend.duration)

    @property
    def final_pos(self) -> np.ndarray:
        return self.geometry.points[-1].copy()

    def walked(self, t: float) -> bool:
        """Whether the carrot has walked the whole path by ``t`` (corrections may still run)."""
        return t >= self.t0 + self.hold + self.timing.duration

    def arc_length_at(self, t: float) -> float:
        """The carrot's arc length on ``path`` at time ``t`` (without the corrections)."""
        s, _ = self.timing.evaluate([max(t - self.t0 - self.hold, 0.0)])
        return self.s_start + float(s[0])

    def evaluate(self, times):
        """(pos (K, 2), vel (K, 2), yaw (K,), yaw_rate (K,)) at ``times`` (K,)."""
        tau = np.maximum(np.atleast_1d(np.asarray(times, float)) - self.t0, 0.0)
        s, v = self.timing.evaluate(np.maximum(tau - self.hold, 0.0))
        pos, tangent, yaw, kappa = self.geometry.evaluate(s)
        vel = tangent * v[:, None]
        yaw_rate = kappa * v
        cp, dcp = self.pos_blend.evaluate(tau)
        cy, dcy = self.yaw_blend.evaluate(tau)
        return pos + cp, vel + dcp, yaw + cy[:, 0], yaw_rate + dcy[:, 0]

    def state(self, t: float) -> CarrotState:
        pos, vel, yaw, yaw_rate = self.evaluate([t])
        return CarrotState(pos[0], vel[0], float(yaw[0]), float(yaw_rate[0]))

    def reference(self, t: float, horizon: float, dt: float, height: float) -> BaseReference:
        """Samples every ``dt`` over [t, t + horizon] as the NMPC's BaseReference."""
        n = int(math.ceil(horizon / dt - 1e-9)) + 1
        times = t + dt * np.arange(n)
        pos, vel, yaw, yaw_rate = self.evaluate(times)
        return BaseReference(times, np.column_stack([pos, np.full(n, float(height))]), yaw,
                             np.column_stack([vel, np.zeros(n)]), yaw_rate)


def join(geometry: PathGeometry, t0: float, start: CarrotState, settings: BodyPlannerSettings,
         yaw: float | None = None, seen: SeenMap | None = None, robot_pos=None,
         rings: np.ndarray | None = None) -> Trajectory:
    """The trajectory along ``geometry`` that continues ``start`` (the carrot at ``t0``).

    ``seen``: what the robot's sensor has seen; the carrot then comes to rest where the disc of
    ``sight_radius`` round it would first reach what has not been seen (the robot at
    ``robot_pos`` can stop within what it has seen), and the trajectory says so.

    ``rings`` (K, 4) rows cx, cy, r, s: the density planner's discs; inside each sensing ring the
    speed is kept where a robot could still turn or stop before the disc (:func:`ring_speed_cap`,
    at ``max_lateral_accel`` and ``max_accel``), and the trajectory names the rings that slowed it.

    ``yaw``: keep this yaw instead of following the tangent (None: the tangent, unless the
    remaining path is shorter than ``min_turn_length``, where the carrot's yaw is kept)."""
    window = float(np.linalg.norm(start.pos - geometry.points[0])) + settings.projection_window
    s0 = geometry.project(start.pos, window)
    rest = geometry.tail(s0)
    if yaw is None and (rest.is_point or rest.length < settings.min_turn_length):
        yaw = start.yaw
    if yaw is not None:
        rest = rest.with_constant_yaw(start.yaw + wrap_angle(yaw - start.yaw))
    else:
        rest = rest.shifted_yaw(int(round((start.yaw - rest.yaw[0]) / (2 * math.pi))))
    yaw_error = start.yaw - float(rest.yaw[0])
    turn = abs(yaw_error) > settings.turn_in_place_angle
    _, tangent, _, _ = rest.evaluate([0.0])
    v0 = 0.0 if turn else max(0.0, float(start.vel @ tangent[0]))
    sight = math.inf
    if seen is not None and not rest.is_point:
        limit = seen.sight_limit(rest.points, settings.sight_radius,
                                 footprint=start.pos if robot_pos is None else robot_pos)
        if limit < rest.length - _EPS:
            sight = limit
            rest = rest.head(limit)
    cap, limits = None, ()
    if rings is not None and len(rings) and not rest.is_point:
        _, tangents, _, _ = rest.evaluate(rest.s)
        cap, per_ring = ring_speed_cap(rest.points, tangents, rings, settings.max_lateral_accel,
                                       settings.max_accel)
        limits = tuple((k, float(v)) for k, v in enumerate(per_ring) if v < settings.max_speed - _SLOWER)
    timing = speed_profile(rest, v0, settings, cap)
    start_vel = tangent[0] * timing.v[0]
    start_yaw_rate = float(rest.kappa[0] * timing.v[0])
    e_pos, e_vel = start.pos - rest.points[0], start.vel - start_vel
    e_yaw, e_rate = np.array([yaw_error]), np.array([start.yaw_rate - start_yaw_rate])
    t_pos = blend_duration(e_pos, e_vel, settings.max_speed, settings.max_accel, settings.blend_time)
    t_yaw = blend_duration(e_yaw, e_rate, settings.max_yaw_rate, settings.max_yaw_accel,
                           settings.blend_time)
    return Trajectory(t0, rest, timing, t_yaw if turn else 0.0,
                      Blend(t_pos, e_pos, e_vel), Blend(t_yaw, e_yaw, e_rate), geometry, s0, sight, limits)


def history_length(settings: BodyPlannerSettings) -> float:
    """How much of the path behind the carrot the smoothing needs to treat the carrot's spot
    as an inner point: half the moving average and three yaw-filter lengths."""
    return (settings.smoothing_window // 2 + 1) * settings.resample_step + 3.0 * settings.yaw_filter_length


def stitch(trajectory: Trajectory, t: float, raw: np.ndarray, settings: BodyPlannerSettings):
    """The points to smooth for a new raw path while walking: the last metres of the current
    path behind the carrot (moved onto the carrot), the carrot, then the new path after the
    carrot's projection on it. None when they do not join smoothly (the new path leaves the
    carrot backwards, over half a smoothing window, or passes farther than ``max_lead`` from it).

    A new path starts at the robot, behind the carrot; smoothed alone, its start (where the
    carrot is) would only see a shrunken moving-average window and the raw flow direction
    there, and the yaw would wobble from plan to plan. With the history in front of it, the
    carrot's spot is smoothed the same way in every plan."""
    path = trajectory.path
    if path.is_point or len(raw) < 2:
        return None
    carrot = trajectory.state(t)
    s_c = min(trajectory.arc_length_at(t), path.length)
    here, tangent, _, _ = path.evaluate([s_c])
    raw = drop_repeats(raw)
    s_raw = arc_length(raw)
    if len(raw) < 2:
        return None
    line = PathGeometry(raw, s_raw, np.zeros(len(raw)), np.zeros(len(raw)))
    window = float(np.linalg.norm(carrot.pos - raw[0])) + settings.projection_window
    s_p = line.project(carrot.pos, window)
    p_on, _, _, _ = line.evaluate([s_p])
    if float(np.linalg.norm(p_on[0] - carrot.pos)) > settings.max_lead:
        return None
    ahead = s_raw > s_p + _EPS
    if not ahead.any():
        return None
    look = min(s_p + (settings.smoothing_window // 2 + 1) * settings.resample_step, line.length)
    p_look, _, _, _ = line.evaluate([look])
    direction = p_look[0] - carrot.pos
    if float(np.linalg.norm(direction)) > _EPS:
        turn = math.atan2(tangent[0, 0] * direction[1] - tangent[0, 1] * direction[0],
                          float(tangent[0] @ direction))
        if abs(turn) > 0.5 * math.pi:   # the new path leaves backwards: a cusp, do not smooth across
            return None
    behind = path.head(s_c).tail(max(s_c - history_length(settings), 0.0))
    past = behind.points[:-1] + (carrot.pos - here[0])
    return np.vstack([past, carrot.pos[None, :], raw[ahead]])


def stop(trajectory: Trajectory, t: float, settings: BodyPlannerSettings) -> Trajectory:
    """A trajectory that decelerates from the carrot's state at ``t`` to a standstill along the
    path it was following (within ``max_accel``), keeping the yaw."""
    start = trajectory.state(t)
    speed = float(np.linalg.norm(start.vel))
    s_c = trajectory.arc_length_at(t)
    path = trajectory.path.head(s_c + speed * speed / (2 * settings.max_accel) + settings.resample_step)
    return join(path, t, start, settings, yaw=start.yaw)


# ---------------------------------------------------------------------------- the workspace
class Mode(str, Enum):
    IDLE = "idle"            # no plan: nothing published (the NMPC falls back to /cmd_vel)
    TRACKING = "tracking"    # walking the latest path
    STOPPING = "stopping"    # the plan went stale: decelerating along the last path
    HOLDING = "holding"      # at the goal (or stopped): holding the pose, standing


GAIT = {Mode.IDLE: None, Mode.TRACKING: "trot", Mode.STOPPING: "trot", Mode.HOLDING: "stand"}


@dataclass(frozen=True)
class PlanarState:
    """What the body planner needs of the odometry: world-frame xy, yaw, velocity, yaw rate."""

    t: float
    pos: np.ndarray
    yaw: float
    vel: np.ndarray
    yaw_rate: float

    @property
    def speed(self) -> float:
        return float(np.linalg.norm(self.vel))

    def carrot(self) -> CarrotState:
        return CarrotState(self.pos.copy(), self.vel.copy(), self.yaw, self.yaw_rate)


def _rotation(q_xyzw) -> np.ndarray:

    return quat_to_matrix(q_xyzw)


def robot_state(t: float, pos, quat_xyzw, lin_vel_body, ang_vel_body) -> PlanarState:
    """From the odometry (pose in odom, twist in base); ValueError naming a bad field."""
    values = {"pose.position": pos, "pose.orientation": quat_xyzw, "twist.linear": lin_vel_body,
              "twist.angular": ang_vel_body}
    arrays = {}
    for name, value in values.items():
        a = np.asarray(value, float)
        if not np.all(np.isfinite(a)):
            raise ValueError(f"odometry {name} is not finite: {a.tolist()}")
        arrays[name] = a
    q = arrays["pose.orientation"]
    norm = float(np.linalg.norm(q))
    if norm < 0.5:
        raise ValueError(f"odometry pose.orientation is not a unit quaternion: {q.tolist()}")
    R = _rotation(q / norm)
    vel = R @ arrays["twist.linear"]
    omega = R @ arrays["twist.angular"]
    return PlanarState(float(t), arrays["pose.position"][:2].copy(), math.atan2(R[1, 0], R[0, 0]),
                      vel[:2].copy(), float(omega[2]))


@dataclass(frozen=True)
class Update:
    """What to publish now: the reference (None: publish nothing), the gait, a status."""

    reference: BaseReference | None
    gait: str | None
    level: str
    message: str
    mode: Mode


class BodyPlanner:
    """The state of the body planner between messages (settings + the current trajectory)."""

    def __init__(self, settings: BodyPlannerSettings | None = None):
        self.settings = self._resolved(settings or BodyPlannerSettings())
        self.robot: PlanarState | None = None
        self.counters = {"paths": 0, "paths_refused": 0, "odometry_refused": 0, "reanchors": 0,
                         "stops": 0, "goals_reached": 0, "releases": 0, "unstitched": 0,
                         "sight_limited": 0, "seen_maps": 0, "ring_limited": 0}
        self.seen: SeenMap | None = None
        self.rings: np.ndarray | None = None
        self.reset()

    @staticmethod
    def _resolved(settings: BodyPlannerSettings) -> BodyPlannerSettings:
        if settings.height is None:

            settings = replace(settings, height=nominal_stand()[0])
        return settings

    def configure(self, settings: BodyPlannerSettings) -> None:
        """New settings (they apply from the next path on)."""
        self.settings = self._resolved(settings)

    def reset(self) -> None:
        self.mode = Mode.IDLE
        self.trajectory: Trajectory | None = None
        self.at_goal = False
        self.last_path_time: float | None = None
        self.reason = "waiting for a plan"
        self.last_refusal: tuple[float, str] | None = None
        self.planner_stop = ""

    # ---- inputs -----------------------------------------------------------------------
    def set_seen_map(self, seen: SeenMap | None) -> None:
        """What the robot's sensor has seen (None: the world is known, no sight limit). It applies
        from the next path on: each path is timed to stop within what has been seen."""
        if seen is not None and not isinstance(seen, SeenMap):
            raise ValueError(f"seen map must be a SeenMap, got {seen!r}")
        self.seen = seen
        if seen is not None:
            self.counters["seen_maps"] += 1

    def set_rings(self, rings) -> list[str]:
        """The density planner's discs and sensing rings (CircularObstacle s or rows cx, cy, r, s;
        None: none known, no room-to-turn limit). They apply from the next path on. Returns one
        line per ring too tight for ``max_speed`` head-on (where the walk will slow). ValueError
        naming the ring and value; the rings held are kept then."""
        self.rings = None if rings is None else ring_array(rings)
        return self.tight_rings()

    def tight_ring_speeds(self) -> list[tuple[int, float]]:
        """(index, head-on speed) of the rings that leave less room than ``max_speed`` needs when
        entered head-on."""
        if self.rings is None or not len(self.rings):
            return []
        s = self.settings
        speeds = head_on_speed(self.rings, s.max_lateral_accel, s.max_accel)
        return [(k, float(v)) for k, v in enumerate(speeds) if v < s.max_speed - _SLOWER]

    def tight_rings(self) -> list[str]:
        """One line for each of :meth:`tight_ring_speeds`."""
        lines = []
        for k, v in self.tight_ring_speeds():
            cx, cy, r, s = self.rings[k]
            lines.append(f"ring {k} at ({cx:.2f}, {cy:.2f}) (r {r:.2f} m, s {s:.2f} m) leaves room to turn or "
                         f"stop head-on from {v:.2f} m/s only (max_speed {self.settings.max_speed:g} m/s): "
                         f"the walk slows there")
        return lines

    def set_robot(self, t: float, pos, quat_xyzw, lin_vel_body, ang_vel_body) -> None:
        try:
            self.robot = robot_state(t, pos, quat_xyzw, lin_vel_body, ang_vel_body)
        except ValueError:
            self.counters["odometry_refused"] += 1
            raise

    def refuse(self, t: float, message: str) -> None:
        """Record a refused path (counted; the status reports it for ``plan_timeout``)."""
        self.counters["paths_refused"] += 1
        self.last_refusal = (t, message)

    def _refuse(self, t: float, message: str):
        self.refuse(t, message)
        raise ValueError(message)

    def set_path(self, t: float, points, name: str = "path") -> str:
        """Adopt a new path (from the robot to the goal) at time ``t``; returns what was done.

        Raises ValueError naming the field and the value (empty, not finite, starting too
        far from the robot, no odometry yet); the current reference is kept then."""
        s = self.settings
        try:
            raw = validate_path(points, name)
        except ValueError as exc:
            self._refuse(t, str(exc))
        if self.robot is None:
            self._refuse(t, f"{name} not used: no odometry yet (robot position unknown)")
        robot = self.robot
        offset = float(np.linalg.norm(raw[0] - robot.pos))
        if offset > s.max_start_offset:
            self._refuse(t, f"{name}[0] = ({raw[0, 0]:.3f}, {raw[0, 1]:.3f}) is {offset:.3f} m from the "
                            f"robot at ({robot.pos[0]:.3f}, {robot.pos[1]:.3f}) "
                            f"(max_start_offset {s.max_start_offset} m)")
        raw = truncated(raw, s.path_lookahead)
        geometry = smooth_path(raw, s)
        self.counters["paths"] += 1
        self.last_path_time = t
        end_distance = float(np.linalg.norm(geometry.points[-1] - robot.pos))
        if self.mode is Mode.HOLDING and self.at_goal and end_distance <= s.resume_distance:
            return "holding at the goal"
        if (self.mode in (Mode.IDLE, Mode.HOLDING) and end_distance <= s.goal_tolerance
                and robot.speed <= s.stop_speed):
            if self.mode is Mode.HOLDING and not self.at_goal and self.planner_stop:
                return self.reason
            self._hold(t, at_goal=True)
            return self.reason if self.planner_stop else "at the goal already: holding"
        message = f"tracking a {geometry.length:.2f} m path"
        if self.trajectory is None or self.mode is Mode.IDLE:
            start = robot.carrot()
        else:
            start = self.trajectory.state(t)
            lead = float(np.linalg.norm(start.pos - robot.pos))
            # a robot still standing (its gait switch late, say) is not following: the
            # reference must not run ahead of it at speed, it starts again from the robot
            standing = robot.speed <= s.stop_speed
            limit = s.max_standing_lead if standing else s.max_lead
            if lead > limit:
                self.counters["reanchors"] += 1
                message += (f"; re-anchored on the robot: the reference was {lead:.2f} m away "
                            f"({'max_standing_lead' if standing else 'max_lead'} {limit} m)")
                start = replace(robot.carrot(), yaw=start.yaw + wrap_angle(robot.yaw - start.yaw))
            elif self.mode in (Mode.TRACKING, Mode.STOPPING):
                stitched = stitch(self.trajectory, t, raw, s)
                if stitched is not None:
                    geometry = smooth_path(stitched, s)
                else:
                    self.counters["unstitched"] += 1
        self.trajectory = join(geometry, t, start, s, seen=self.seen, robot_pos=robot.pos, rings=self.rings)
        if self.trajectory.sight_limited:
            self.counters["sight_limited"] += 1
            message += (f"; sight-limited: stopping {self.trajectory.sight_limit:.2f} m ahead "
                        f"(not yet seen beyond; sight_radius {s.sight_radius} m)")
        if self.trajectory.ring_limits:
            self.counters["ring_limited"] += 1
            message += "; room to turn: " + ", ".join(
                f"at most {v:.2f} m/s in ring {k} at ({self.rings[k, 0]:.2f}, {self.rings[k, 1]:.2f})"
                for k, v in self.trajectory.ring_limits[:_MAX_NAMED_RINGS])
            if len(self.trajectory.ring_limits) > _MAX_NAMED_RINGS:
                message += f" and {len(self.trajectory.ring_limits) - _MAX_NAMED_RINGS} more rings"
        self.mode, self.at_goal = Mode.TRACKING, False
        self.reason = message
        return message

    def _hold(self, t: float, at_goal: bool) -> None:
        """Hold the robot's pose (x, y, yaw), joined continuously from the current reference."""
        robot = self.robot
        start = self.trajectory.state(t) if self.trajectory is not None else robot.carrot()
        self.trajectory = join(point_geometry(robot.pos, robot.yaw), t, start, self.settings,
                               yaw=robot.yaw)
        at_goal = at_goal and not self.planner_stop
        self.mode, self.at_goal = Mode.HOLDING, at_goal
        if at_goal:
            self.counters["goals_reached"] += 1
            self.reason = (f"goal reached: holding ({robot.pos[0]:.3f}, {robot.pos[1]:.3f}), "
                           f"yaw {robot.yaw:.3f}")
        elif self.planner_stop:
            self._say_planner_stopped()

    def set_planner_stop(self, reason: str) -> None:
        """The density planner's ``stop_reason`` ("" while it plans). While it is set, the
        one-point path the planner sends is its hold: the robot holds there, and that is not
        a goal reached. A hold adopted as "goal reached" before the planner's status said so
        (the two topics are not ordered) is relabelled and not counted."""
        self.planner_stop = str(reason or "")
        if self.planner_stop and self.mode is Mode.HOLDING and self.at_goal:
            self.at_goal = False
            self.counters["goals_reached"] -= 1
            self._say_planner_stopped()

    def _say_planner_stopped(self) -> None:
        robot = self.robot
        self.reason = (f"holding ({robot.pos[0]:.3f}, {robot.pos[1]:.3f}) because the planner stopped "
                       f"({self.planner_stop}): the goal is not reached")

    # ---- the cycle --------------------------------------------------------------------
    def update(self, t: float) -> Update:
        s = self.settings
        if self.mode is not Mode.IDLE and self.last_path_time is not None:
            age = t - self.last_path_time
            if self.mode is Mode.TRACKING and age > s.plan_timeout:
                self.counters["stops"] += 1
                self.trajectory = stop(self.trajectory, t, s)
                self.mode = Mode.STOPPING
                self.reason = (f"plan stale: no new path for {age:.2f} s (plan_timeout "
                               f"{s.plan_timeout} s): stopping on the last path")
            elif self.mode is Mode.HOLDING and age > s.release_timeout:
                self.counters["releases"] += 1
                self.mode, self.trajectory = Mode.IDLE, None
                self.reason = (f"released: no new path for {age:.2f} s (release_timeout "
                               f"{s.release_timeout} s); /cmd_vel drives the NMPC")
        robot = self.robot
        done = (self.trajectory is not None and self.trajectory.walked(t)
                and float(np.linalg.norm(self.trajectory.state(t).vel)) <= s.stop_speed)
        if done and robot is not None and robot.speed <= s.stop_speed:
            if self.mode is Mode.TRACKING and not self.trajectory.sight_limited:
                if float(np.linalg.norm(robot.pos - self.trajectory.final_pos)) <= s.goal_tolerance:
                    self._hold(t, at_goal=True)
            elif self.mode is Mode.STOPPING:
                self._hold(t, at_goal=False)
                self.reason = self.reason.replace("stopping on the last path", "stopped, holding")
        return Update(self._reference(t), GAIT[self.mode], *self.status(t), self.mode)

    def _reference(self, t: float) -> BaseReference | None:
        if self.mode is Mode.IDLE or self.trajectory is None:
            return None
        s = self.settings
        return self.trajectory.reference(t, s.horizon, s.sample_dt, s.height)

    def describe(self, t: float) -> dict:
        """Numbers for the status: the reference now, the robot, the age of the last path."""
        out = {"path_age": "" if self.last_path_time is None else f"{t - self.last_path_time:.3f}",
               "last_refusal": "" if self.last_refusal is None else self.last_refusal[1]}
        if self.trajectory is not None and self.mode is not Mode.IDLE:
            st = self.trajectory.state(t)
            out.update(reference_x=f"{st.pos[0]:.3f}", reference_y=f"{st.pos[1]:.3f}",
                       reference_yaw=f"{st.yaw:.3f}", reference_speed=f"{np.linalg.norm(st.vel):.3f}",
                       path_end_distance=f"{np.linalg.norm(self.trajectory.final_pos - st.pos):.3f}")
        if self.rings is not None:
            out["rings"] = len(self.rings)
            out["tight_rings"] = len(self.tight_rings())
        if self.trajectory is not None and self.mode is not Mode.IDLE:
            out["ring_speed_limits"] = " ".join(f"{k}:{v:.2f}" for k, v in self.trajectory.ring_limits)
        if self.robot is not None:
            out.update(robot_x=f"{self.robot.pos[0]:.3f}", robot_y=f"{self.robot.pos[1]:.3f}",
                       robot_yaw=f"{self.robot.yaw:.3f}", robot_speed=f"{self.robot.speed:.3f}")
            if self.trajectory is not None and self.mode is not Mode.IDLE:
                out["reference_lead"] = f"{np.linalg.norm(self.trajectory.state(t).pos - self.robot.pos):.3f}"
        return out

    def status(self, t: float) -> tuple[str, str]:
        """(level, message) of the body planner at ``t``."""
        s = self.settings
        if self.last_refusal is not None and t - self.last_refusal[0] <= s.plan_timeout:
            kept = "no reference" if self.mode is Mode.IDLE else "last good reference kept"
            return "ERROR", f"path refused ({kept}): {self.last_refusal[1]}"
        if self.mode is Mode.TRACKING:
            st = self.trajectory.state(t)
            left = float(np.linalg.norm(self.trajectory.final_pos - st.pos))
            return "OK", f"{self.reason}; {left:.2f} m to its end, speed {np.linalg.norm(st.vel):.2f} m/s"
        if self.mode is Mode.HOLDING and self.at_goal:
            return "OK", self.reason
        if self.mode is Mode.IDLE and self.counters["releases"] == 0:
            return "OK", f"{self.reason} (nothing published: /cmd_vel drives the NMPC)"
        return "WARN", self.reason
