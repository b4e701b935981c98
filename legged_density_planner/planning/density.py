"""The analytic navigation density of the paper (Section III), no rclpy.

    rho(x) = prod_k Phi_k(x) / V(x)^alpha,        V(x) = ||x - goal||^2

    f(t)    = exp(-1/t) for t > 0, 0 otherwise
    fbar(t) = f(t) / (f(t) + f(1 - t))            (smooth step: 0 for t <= 0, 1 for t >= 1)
    Phi_k   = fbar((||x - c_k||^2 - r_k^2) / (s_k^2 - r_k^2))

Phi_k is exactly 0 in the unsafe disc ||x - c_k|| <= r_k and exactly 1 outside the
sensing disc ||x - c_k|| >= s_k. The gradient is analytic and vectorised.

Numerics (no warnings, no NaN anywhere except as documented):

* For 0 < t < 1, fbar(t) = 1 / (1 + exp(z)) with z = 1/t - 1/(1-t) = (1-2t)/(t(1-t)).
  It is evaluated as e/(1+e) or 1/(1+e) with e = exp(-|z|); e is set to exactly 0
  where |z| > 708 (exp(-708) is the smallest power that is still a normal double),
  so exp never underflows or overflows. fbar is then exactly 0 for t below about
  1/709 (the true value is below 1e-307) and exactly 1 for t above 1 - 1/709.
  The ring of a disc where the density is numerically 0 although the point is safe
  is therefore a shell of width about (s^2 - r^2) / (1418 r) just outside the unsafe
  disc (2 mm for r = 0.85, s = 1.85). The planner never goes there (it keeps rho
  non-decreasing); :meth:`DensityField.zero_density_shell` says where it is.
* dfbar/dt = fbar (1 - fbar) (1/t^2 + 1/(1-t)^2); its maximum is 2, at t = 1/2.
* The goal is the only singular point: V^-alpha -> inf. Points closer to the goal
  than :attr:`DensityField.goal_singular_radius` = exp(-150 / (1 + alpha)) metres
  (5e-55 m for alpha = 0.2) are treated as *the goal*: ``rho`` returns ``+inf``
  there and ``gradient`` returns ``(0, 0)`` (the target equilibrium; Remark 1's
  modified flow also vanishes there). Nothing is raised. Outside that tiny ball
  every intermediate quantity stays below about 1e150, so nothing overflows.
* Coordinates and lengths are metres and must satisfy |value| <= MAX_ABS_COORDINATE
  (1e100) so that squared distances stay finite. Larger or non-finite input is a
  ValueError naming the argument and the value.

The goal must lie outside every unsafe disc (the construction needs Phi(goal) > 0);
a goal inside one is a ValueError. A goal inside a sensing region or overlapping
sensing regions are allowed (the paper's theory assumes neither): see
:meth:`DensityField.goal_in_sensing_region` and
:meth:`DensityField.overlapping_sensing_pairs` for warnings.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterable

import numpy as np
from legged_density_planner.common.interfaces import CircularObstacle, obstacles_from_flat  # noqa: F401 - the planner's inputs
from legged_density_planner.planning import kernels
from legged_density_planner.common.validation import (MAX_ABS_COORDINATE, finite_number, point2,
                                                      positive_number)

#: |z| above which exp(-|z|) is replaced by exactly 0 (exp(-708) is a normal double).
_EXP_CUTOFF = 708.0
#: t is clipped to [_T_CLIP, 1 - _T_CLIP] before forming z; for t below the clip,
#: |z| > 998 > _EXP_CUTOFF anyway, so the clip changes no value.
_T_CLIP = 1e-3


# --------------------------------------------------------------------------- smooth step


def smooth_step(t) -> np.ndarray:
    """fbar(t) = f(t) / (f(t) + f(1-t)), elementwise; exactly 0 for t <= 0, 1 for t >= 1."""
    value, _ = smooth_step_and_derivative(t)
    return value


def smooth_step_and_derivative(t) -> tuple[np.ndarray, np.ndarray]:
    """fbar(t) and dfbar/dt, elementwise, without floating point warnings."""
    t = np.asarray(t, dtype=float)
    shape = t.shape
    t = t.reshape(-1)
    if not np.all(np.isfinite(t)):
        raise ValueError(f"smooth_step: t must be finite, got {t[~np.isfinite(t)][:3]!r}")
    value = (t >= 1.0).astype(float)
    deriv = np.zeros_like(value)
    mid = (t > 0.0) & (t < 1.0)
    if np.any(mid):
        v, d = _smooth_step_open_interval(t[mid])
        value[mid] = v
        deriv[mid] = d
    return value.reshape(shape), deriv.reshape(shape)


def _smooth_step_open_interval(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """fbar and its derivative for 0 < t < 1 (arrays)."""
    tc = np.clip(t, _T_CLIP, 1.0 - _T_CLIP)
    one_minus = 1.0 - tc
    z = (1.0 - 2.0 * tc) / (tc * one_minus)
    az = np.abs(z)
    e = np.exp(-np.minimum(az, _EXP_CUTOFF))
    e[az > _EXP_CUTOFF] = 0.0
    inv = 1.0 / (1.0 + e)
    value = np.where(z >= 0.0, e * inv, inv)
    deriv = e * inv * inv * (1.0 / (tc * tc) + 1.0 / (one_minus * one_minus))
    return value, deriv


def smooth_step_scalar(t: float) -> tuple[float, float]:
    """(fbar(t), dfbar/dt) for one float (the planner's kernel, ``planning.kernels.smooth_step``)."""
    return kernels.smooth_step(float(t))


# --------------------------------------------------------------------------- validation


def as_points(points, name: str = "points") -> tuple[np.ndarray, tuple[int, ...]]:
    """Validate ``points`` of shape (2,) or (N, 2); return an (N, 2) float array and the
    leading shape of the result (``()`` for a single point, ``(N,)`` otherwise)."""
    try:
        arr = np.asarray(points, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be an array of shape (2,) or (N, 2), got {points!r}") from exc
    if arr.ndim == 1 and arr.shape == (2,):
        lead: tuple[int, ...] = ()
        arr = arr.reshape(1, 2)
    elif arr.ndim == 2 and arr.shape[1] == 2:
        lead = (arr.shape[0],)
    else:
        raise ValueError(f"{name} must have shape (2,) or (N, 2), got shape {arr.shape}")
    bad_mask = ~np.isfinite(arr) | (np.abs(np.nan_to_num(arr, nan=0.0, posinf=np.inf)) > MAX_ABS_COORDINATE)
    if bad_mask.any():
        i, j = (int(v) for v in np.argwhere(bad_mask)[0])
        where = f"{name}[{j}]" if lead == () else f"{name}[{i}, {j}]"
        value = float(arr[i, j])
        rule = ("be finite" if not math.isfinite(value)
                else f"satisfy |coordinate| <= {MAX_ABS_COORDINATE:g}")
        got = arr[i].tolist()
        raise ValueError(f"{name} must {rule}, got {where} = {value!r} (in {got})")
    return arr, lead


# --------------------------------------------------------------------------- obstacles


# --------------------------------------------------------------------------- the field


class DensityField:
    """rho(x) = prod_k Phi_k(x) / ||x - goal||^(2 alpha) for circular obstacles.

    The obstacles are used as given (inflate them first with
    :meth:`CircularObstacle.inflated` for a robot of non-zero size).
    """

    def __init__(self, goal, obstacles: Iterable[CircularObstacle] = (), alpha: float = 0.2):
        self._goal = point2("goal", goal)
        alpha_f = positive_number("alpha", alpha)
        self._alpha = alpha_f
        obstacles = tuple(obstacles)
        for i, ob in enumerate(obstacles):
            if not isinstance(ob, CircularObstacle):
                raise ValueError(f"obstacles[{i}] must be a CircularObstacle, got {ob!r}")
        self._obstacles = obstacles
        k = len(obstacles)
        self._c = np.array([ob.center for ob in obstacles], dtype=float).reshape(k, 2)
        self._r = np.array([ob.radius for ob in obstacles], dtype=float)
        self._s = np.array([ob.sensing_radius for ob in obstacles], dtype=float)
        self._r2 = self._r ** 2
        self._w = self._s ** 2 - self._r2
        self._s2 = self._s ** 2
        # per disc (cx, cy, r, r^2, s^2, 1 / (s^2 - r^2)): the rows of the planner's kernels (planning.kernels)
        self.kernel_table = np.array([(ob.center[0], ob.center[1], ob.radius, ob.radius ** 2, ob.sensing_radius ** 2,
                                       1.0 / (ob.sensing_radius ** 2 - ob.radius ** 2)) for ob in obstacles],
                                     dtype=float).reshape(k, 6)
        # Points with V < V_floor count as the goal (see module docstring).
        self._v_floor = math.exp(-300.0 / (1.0 + alpha_f))
        for i, ob in enumerate(obstacles):
            dx, dy = self._goal[0] - ob.center[0], self._goal[1] - ob.center[1]
            if dx * dx + dy * dy <= ob.radius ** 2:
                raise ValueError(
                    f"goal {self._goal} lies inside the unsafe set of obstacles[{i}] "
                    f"(center {ob.center}, radius {ob.radius}): the density needs Phi(goal) > 0")

    # ---------------------------------------------------------------- properties
    @property
    def goal(self) -> tuple[float, float]:
        return self._goal

    @property
    def alpha(self) -> float:
        return self._alpha

    @property
    def v_floor(self) -> float:
        """V below which a point counts as the goal (see the module docstring)."""
        return self._v_floor

    @property
    def obstacles(self) -> tuple[CircularObstacle, ...]:
        return self._obstacles

    @property
    def goal_singular_radius(self) -> float:
        """Points closer to the goal than this count as the goal (rho = inf, gradient = 0)."""
        return math.sqrt(self._v_floor)

    def with_goal(self, goal) -> "DensityField":
        return DensityField(goal, self._obstacles, self._alpha)

    def with_obstacles(self, obstacles: Iterable[CircularObstacle]) -> "DensityField":
        return DensityField(self._goal, obstacles, self._alpha)

    def __repr__(self) -> str:
        return (f"DensityField(goal={self._goal}, obstacles={list(self._obstacles)}, "
                f"alpha={self._alpha})")

    # ---------------------------------------------------------------- vectorised API
    def phi(self, points) -> np.ndarray:
        """Phi_k at each point: shape (N, K) for (N, 2) input, (K,) for a single point."""
        pts, lead = as_points(points)
        t = self._t(pts)
        value, _ = smooth_step_and_derivative(t)
        return value.reshape(lead + (len(self._obstacles),))

    def rho(self, points) -> np.ndarray:
        """rho at each point, shape (N,) (or () for a single point); +inf at the goal."""
        pts, lead = as_points(points)
        rho, _ = self._rho_grad(pts, want_grad=False)
        return rho.reshape(lead)

    def gradient(self, points) -> np.ndarray:
        """Analytic grad rho, shape (N, 2) (or (2,)); (0, 0) at the goal."""
        pts, lead = as_points(points)
        _, grad = self._rho_grad(pts, want_grad=True)
        return grad.reshape(lead + (2,))

    def rho_and_gradient(self, points) -> tuple[np.ndarray, np.ndarray]:
        pts, lead = as_points(points)
        rho, grad = self._rho_grad(pts, want_grad=True)
        return rho.reshape(lead), grad.reshape(lead + (2,))

    def in_unsafe(self, points) -> np.ndarray:
        """True where a point lies in some unsafe disc (||x - c_k|| <= r_k, boundary included)."""
        pts, lead = as_points(points)
        if not self._obstacles:
            return np.zeros(lead, dtype=bool)
        d2 = self._d2(pts)
        return np.any(d2 <= self._r2, axis=1).reshape(lead)

    def in_sensing_region(self, points) -> np.ndarray:
        """True where a point lies in some sensing ring r_k < ||x - c_k|| < s_k."""
        pts, lead = as_points(points)
        if not self._obstacles:
            return np.zeros(lead, dtype=bool)
        d2 = self._d2(pts)
        return np.any((d2 > self._r2) & (d2 < self._s2), axis=1).reshape(lead)

    def signed_clearance(self, points) -> np.ndarray:
        """min_k (||x - c_k|| - r_k): Euclidean distance to the nearest unsafe disc,
        negative inside one; +inf without obstacles."""
        pts, lead = as_points(points)
        if not self._obstacles:
            return np.full(lead, np.inf)
        dist = np.sqrt(self._d2(pts))
        return np.min(dist - self._r, axis=1).reshape(lead)

    def nearest_obstacle(self, point) -> tuple[int, CircularObstacle]:
        """(index, obstacle) of the unsafe disc with the smallest signed clearance to a point."""
        if not self._obstacles:
            raise ValueError("the field has no obstacles")
        pts, _ = as_points(point, "point")
        dist = np.sqrt(self._d2(pts[:1]))[0] - self._r
        k = int(np.argmin(dist))
        return k, self._obstacles[k]

    def zero_density_shell(self) -> list[tuple[float, float]]:
        """Per obstacle, the radii (r_k, r_k + width) between which Phi_k is numerically 0
        although the point is safe (fbar underflows, see the module docstring)."""
        out = []
        for ob in self._obstacles:
            w = ob.sensing_radius ** 2 - ob.radius ** 2
            # fbar(t) == 0 exactly for z(t) > _EXP_CUTOFF; find that t by bisection.
            lo, hi = 0.0, 0.5
            for _ in range(200):
                mid = 0.5 * (lo + hi)
                if smooth_step_scalar(mid)[0] == 0.0:
                    lo = mid
                else:
                    hi = mid
            out.append((ob.radius, math.sqrt(ob.radius ** 2 + lo * w)))
        return out

    # ---------------------------------------------------------------- warnings helpers
    def _pairs_closer_than(self, reach, touching: bool) -> list[tuple[int, int]]:
        """Index pairs (i, j), i < j, whose centres are closer than reach(i) + reach(j)."""
        obs = self._obstacles
        pairs = []
        for i in range(len(obs)):
            for j in range(i + 1, len(obs)):
                dist = math.hypot(obs[i].center[0] - obs[j].center[0], obs[i].center[1] - obs[j].center[1])
                limit = reach(obs[i]) + reach(obs[j])
                if dist < limit or (touching and dist == limit):
                    pairs.append((i, j))
        return pairs

    def overlapping_sensing_pairs(self) -> list[tuple[int, int]]:
        """Index pairs (i, j), i < j, whose sensing discs overlap (||c_i - c_j|| < s_i + s_j)."""
        return self._pairs_closer_than(lambda o: o.sensing_radius, touching=False)

    def overlapping_unsafe_pairs(self) -> list[tuple[int, int]]:
        """Index pairs whose unsafe discs overlap or touch."""
        return self._pairs_closer_than(lambda o: o.radius, touching=True)

    def goal_in_sensing_region(self) -> list[int]:
        """Indices of the obstacles whose sensing ring contains the goal (Phi_k(goal) < 1)."""
        gx, gy = self._goal
        return [i for i, ob in enumerate(self._obstacles)
                if (gx - ob.center[0]) ** 2 + (gy - ob.center[1]) ** 2 < ob.sensing_radius ** 2]

    # ---------------------------------------------------------------- scalar fast path
    def evaluate_point(self, x: float, y: float) -> tuple[float, float, float, float]:
        """(rho, d rho/dx, d rho/dy, clearance) at one point with plain floats.

        The same mathematics as :meth:`rho_and_gradient` (the tests check they agree),
        without numpy's per-call overhead: the planner's kernel (``planning.kernels.evaluate``).
        ``clearance`` is :meth:`signed_clearance` (``inf`` without obstacles).
        The caller guarantees finite x, y.
        """
        return kernels.evaluate(self.kernel_table, self._goal[0], self._goal[1], self._alpha, self._v_floor,
                                float(x), float(y))

    # ---------------------------------------------------------------- internals
    def _d2(self, pts: np.ndarray) -> np.ndarray:
        dx = pts[:, 0:1] - self._c[:, 0]
        dy = pts[:, 1:2] - self._c[:, 1]
        return dx * dx + dy * dy

    def _t(self, pts: np.ndarray) -> np.ndarray:
        """Normalised ring coordinate t_k, computed only where 0 < t < 1 (elsewhere -1 or 2),
        so no division can overflow whatever the ring width."""
        d2 = self._d2(pts)
        num = d2 - self._r2
        inside_ring = (num > 0.0) & (d2 < self._s2)
        t = np.where(d2 >= self._s2, 2.0, -1.0)
        rows, cols = np.nonzero(inside_ring)
        t[rows, cols] = num[rows, cols] / self._w[cols]
        return t

    def _rho_grad(self, pts: np.ndarray, want_grad: bool) -> tuple[np.ndarray, np.ndarray | None]:
        n = pts.shape[0]
        prod = np.ones(n)
        grad_p = np.zeros((n, 2)) if want_grad else None
        if self._obstacles:
            px = pts[:, 0]
            py = pts[:, 1]
            d2 = self._d2(pts)
            # Sparse: only (point, obstacle) entries inside a sensing disc differ from Phi = 1.
            rows, cols = np.nonzero(d2 < self._s2)  # row-major, so rows are sorted
            if rows.size:
                num = d2[rows, cols] - self._r2[cols]
                phi_e = np.zeros(rows.size)  # 0 in the unsafe disc (num <= 0)
                dphi_e = np.zeros(rows.size)  # d Phi / d(d2)
                ring = np.flatnonzero(num > 0.0)
                w = self._w[cols[ring]]
                value, deriv = _smooth_step_open_interval(num[ring] / w)
                phi_e[ring] = value
                dphi_e[ring] = deriv / w
                starts = np.flatnonzero(np.concatenate(([True], rows[1:] != rows[:-1])))
                urows = rows[starts]
                prow = np.multiply.reduceat(phi_e, starts)
                prod[urows] = prow
                if want_grad:
                    counts = np.diff(np.append(starts, rows.size))
                    # prod_{j != k} Phi_j = P / Phi_k where Phi_k > 0 (quotient <= 1, no
                    # overflow); where Phi_k == 0 its derivative is 0 too, so the term is 0.
                    leave = np.divide(np.repeat(prow, counts), phi_e,
                                      out=np.zeros(rows.size), where=phi_e > 0.0)
                    coef = 2.0 * leave * dphi_e
                    grad_p[urows, 0] = np.add.reduceat(coef * (px[rows] - self._c[cols, 0]), starts)
                    grad_p[urows, 1] = np.add.reduceat(coef * (py[rows] - self._c[cols, 1]), starts)
        ex = pts[:, 0] - self._goal[0]
        ey = pts[:, 1] - self._goal[1]
        v = ex * ex + ey * ey
        at_goal = v < self._v_floor
        v_safe = np.where(at_goal, 1.0, v)
        v_alpha = np.exp(-self._alpha * np.log(v_safe))  # V^-alpha
        rho = prod * v_alpha
        rho[at_goal] = np.inf
        if not want_grad:
            return rho, None
        kg = 2.0 * self._alpha * prod * v_alpha / v_safe
        grad = np.empty((n, 2))
        grad[:, 0] = v_alpha * grad_p[:, 0] - kg * ex
        grad[:, 1] = v_alpha * grad_p[:, 1] - kg * ey
        grad[at_goal] = 0.0
        return rho, grad


# --------------------------------------------------------------------------- heat map


@dataclass(frozen=True)
class HeatMap:
    """rho sampled on a grid, scaled to 0..100 (an occupancy-grid style heat map).

    ``data`` is (height, width) int8, row-major from ``origin`` (the lower-left corner
    of cell (0, 0)); cell centres are origin + (i + 0.5) * resolution. 100 means rho is at
    least ``reference`` (the largest rho on the grid outside two cells around the goal,
    where rho -> inf); 0 means rho = 0 (unsafe sets and the numerically-zero shell).
    """

    origin: tuple[float, float]
    resolution: float
    width: int
    height: int
    data: np.ndarray
    reference: float


def grid_bounds(field: DensityField, points=(), margin: float = 2.0) -> tuple[float, float, float, float]:
    """(x_min, y_min, x_max, y_max) around the goal, ``points`` and every sensing disc, plus margin."""
    xs = [field.goal[0]]
    ys = [field.goal[1]]
    for p in points:
        xs.append(float(p[0]))
        ys.append(float(p[1]))
    lo_x, lo_y = min(xs), min(ys)
    hi_x, hi_y = max(xs), max(ys)
    for ob in field.obstacles:
        lo_x = min(lo_x, ob.center[0] - ob.sensing_radius)
        hi_x = max(hi_x, ob.center[0] + ob.sensing_radius)
        lo_y = min(lo_y, ob.center[1] - ob.sensing_radius)
        hi_y = max(hi_y, ob.center[1] + ob.sensing_radius)
    return (lo_x - margin, lo_y - margin, hi_x + margin, hi_y + margin)


def heat_map(field: DensityField, bounds, resolution: float, max_cells: int = 4_000_000) -> HeatMap:
    """Sample rho at the cell centres of a grid covering ``bounds`` (x_min, y_min, x_max, y_max)."""
    res = positive_number("resolution", resolution)
    x0, y0, x1, y1 = (finite_number(f"bounds[{i}]", v) for i, v in enumerate(bounds))
    if not (x1 > x0 and y1 > y0):
        raise ValueError(f"bounds must be (x_min, y_min, x_max, y_max) with max > min, got {tuple(bounds)}")
    width = max(1, int(math.ceil((x1 - x0) / res)))
    height = max(1, int(math.ceil((y1 - y0) / res)))
    if width * height > max_cells:
        raise ValueError(f"a grid of {width} x {height} cells exceeds max_cells = {max_cells} "
                         f"(bounds {tuple(bounds)}, resolution {resolution!r})")
    cx = x0 + (np.arange(width) + 0.5) * res
    cy = y0 + (np.arange(height) + 0.5) * res
    gx, gy = np.meshgrid(cx, cy)
    rho = field.rho(np.column_stack([gx.ravel(), gy.ravel()]))
    near_goal = np.hypot(gx.ravel() - field.goal[0], gy.ravel() - field.goal[1]) <= 2.0 * res
    finite = rho[~near_goal & np.isfinite(rho)]
    reference = float(finite.max()) if finite.size else 0.0
    if reference > 0.0:
        scaled = np.minimum(rho, reference) / reference  # inf -> 1
    else:
        scaled = np.where(rho > 0.0, 1.0, 0.0)
    data = np.rint(100.0 * scaled).astype(np.int8).reshape(height, width)
    data.setflags(write=False)
    return HeatMap(origin=(x0, y0), resolution=res, width=width, height=height, data=data,
                   reference=reference)
