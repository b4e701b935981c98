"""The density planner's gradient-flow integration as numba kernels (no rclpy).

:func:`integrate` is the loop of :func:`legged_density_planner.planning.planner.plan_path`:
the density and its gradient at a point (:meth:`DensityField.evaluate_point`'s arithmetic),
the modified, saturated flow (``planner._velocity``'s), and the Euler step with its
clearance cap, rho-monotonicity halving and Heun error control, step after step, writing
the path into arrays. It returns to Python where a decision needs more than arithmetic:
at a candidate critical point (the flow vanishing), where ``plan_path`` classifies it with
the Hessian and either stops or resumes the kernel. ``test/test_planner_kernels.py`` checks
the kernels against the field's numpy evaluation and the Python flow, which stay the
reference.

The obstacle table (n, 6) holds per disc (cx, cy, r, r^2, s^2, 1 / (s^2 - r^2))
(``DensityField.kernel_table``). ``DensityField.evaluate_point`` and ``smooth_step_scalar``
and the planner's ``flow_velocity`` call these kernels too: there is one scalar path.
"""

from __future__ import annotations

import math

from legged_density_planner.common.jit import F1, F2, float64, helper, int64, kernel, types

_EXP_CUTOFF = 708.0       # density._EXP_CUTOFF
_T_CLIP = 1e-3            # density._T_CLIP
RHO_SLACK = 1e-12         # a step is accepted when rho_new >= rho_old (1 - RHO_SLACK) (rounding slack)
MAX_HALVINGS = 60         # step reductions before the integration gives up on a step

# integrate's status codes
GOAL_REACHED, HORIZON, STEP_LIMIT, CANDIDATE, COLLAPSED = 0, 1, 2, 3, 4
# the parameter vector of integrate (float64), by index
P_ALPHA, P_V_FLOOR, P_GAIN, P_SATURATION, P_MIN_SPEED, P_NEAR_GOAL_GAIN, P_DELTA, P_GOAL_TOL, P_HORIZON, \
    P_ADAPTIVE, P_REL, P_CLEARANCE_FRACTION, P_MAX_STEP, P_STALL_TOL, P_DT = range(15)
N_PARAMS = 15


@helper
def _smooth_step(t):
    """(fbar(t), dfbar/dt) of density's smooth step (its module docstring has the numerics)."""
    if t <= 0.0:
        return 0.0, 0.0
    if t >= 1.0:
        return 1.0, 0.0
    tc = min(max(t, _T_CLIP), 1.0 - _T_CLIP)
    one_minus = 1.0 - tc
    z = (1.0 - 2.0 * tc) / (tc * one_minus)
    az = abs(z)
    if az > _EXP_CUTOFF:
        return (0.0 if z > 0.0 else 1.0), 0.0
    e = math.exp(-az)
    inv = 1.0 / (1.0 + e)
    value = e * inv if z >= 0.0 else inv
    return value, e * inv * inv * (1.0 / (tc * tc) + 1.0 / (one_minus * one_minus))


@helper
def _evaluate(table, goal_x, goal_y, alpha, v_floor, x, y):
    prod = 1.0
    gpx = 0.0
    gpy = 0.0
    clearance = math.inf
    for k in range(table.shape[0]):
        dx = x - table[k, 0]
        dy = y - table[k, 1]
        d2 = dx * dx + dy * dy
        c = math.sqrt(d2) - table[k, 2]
        if c < clearance:
            clearance = c
        if d2 >= table[k, 4]:
            continue
        if d2 <= table[k, 3]:
            prod = 0.0
            gpx = 0.0
            gpy = 0.0
            continue
        value, dvalue = _smooth_step((d2 - table[k, 3]) * table[k, 5])
        kk = dvalue * 2.0 * table[k, 5] * prod
        gpx = value * gpx + kk * dx
        gpy = value * gpy + kk * dy
        prod *= value
    ex = x - goal_x
    ey = y - goal_y
    v = ex * ex + ey * ey
    if v < v_floor:
        return math.inf, 0.0, 0.0, clearance
    v_alpha = math.exp(-alpha * math.log(v))
    rho = prod * v_alpha
    kg = 2.0 * alpha * rho / v
    return rho, v_alpha * gpx - kg * ex, v_alpha * gpy - kg * ey, clearance


@helper
def _saturate(ux, uy, limit):
    m = max(abs(ux), abs(uy))
    if m > limit:
        k = limit / m
        return ux * k, uy * k
    return ux, uy


@helper
def _velocity(table, goal_x, goal_y, p, x, y, rho, grx, gry):
    """(ux, uy, blend b, gain * |grad rho|): planner._velocity."""
    delta = p[P_DELTA]
    ex = x - goal_x
    ey = y - goal_y
    d2 = ex * ex + ey * ey
    outer2 = 4.0 * delta * delta
    if delta <= 0.0 or d2 >= outer2:
        b = 0.0
    elif d2 <= delta * delta:
        b = 1.0
    else:
        b, _ = _smooth_step((outer2 - d2) / (outer2 - delta * delta))
    fx = p[P_GAIN] * grx
    fy = p[P_GAIN] * gry
    raw = math.hypot(fx, fy)
    min_speed = p[P_MIN_SPEED]
    if b >= 1.0:
        fx = 0.0
        fy = 0.0
    else:
        if raw == 0.0 and rho == 0.0 and min_speed > 0.0:
            # rho underflows to 0 in a shell next to a disc: radially away from the nearest one
            best, kbest = math.inf, 0
            for k in range(table.shape[0]):
                c = math.hypot(x - table[k, 0], y - table[k, 1]) - table[k, 2]
                if c < best:
                    best, kbest = c, k
            fx, fy = x - table[kbest, 0], y - table[kbest, 1]
            n = math.hypot(fx, fy)
            fx, fy = fx / n * min_speed, fy / n * min_speed
        else:
            fx, fy = _saturate(fx, fy, p[P_SATURATION])
            sp = math.hypot(fx, fy)
            if 0.0 < sp < min_speed:
                k = min_speed / sp
                fx, fy = fx * k, fy * k
    if b > 0.0:
        ax, ay = _saturate(-p[P_NEAR_GOAL_GAIN] * ex, -p[P_NEAR_GOAL_GAIN] * ey, p[P_SATURATION])
        return (1.0 - b) * fx + b * ax, (1.0 - b) * fy + b * ay, b, raw
    return fx, fy, 0.0, raw


@kernel(types.UniTuple(float64, 2)(float64,))
def smooth_step(t):
    """(fbar(t), dfbar/dt) for one float: density.smooth_step_scalar."""
    return _smooth_step(t)


@kernel(types.UniTuple(float64, 4)(F2, float64, float64, float64, float64, float64, float64))
def evaluate(table, goal_x, goal_y, alpha, v_floor, x, y):
    """(rho, d rho/dx, d rho/dy, clearance) at (x, y): DensityField.evaluate_point."""
    return _evaluate(table, goal_x, goal_y, alpha, v_floor, x, y)


@kernel(types.UniTuple(float64, 4)(F2, F1, F1, float64, float64))
def velocity(table, goal, p, x, y):
    """(ux, uy, b, raw) of the flow at (x, y): planner._velocity."""
    rho, grx, gry, _ = _evaluate(table, goal[0], goal[1], p[P_ALPHA], p[P_V_FLOOR], x, y)
    return _velocity(table, goal[0], goal[1], p, x, y, rho, grx, gry)


@kernel(types.Tuple((int64, int64, int64))(F2, F1, F1, F1, int64, int64, F1, F1, F1, int64))
def integrate(table, goal, p, state, max_steps, skip_check, xs, ys, ts, n):
    """Step the flow from ``state`` = (x, y, t, h_next, min_clearance), at most ``max_steps``
    steps, appending each accepted point to ``xs``/``ys``/``ts`` from index ``n``; ``state``
    is updated in place. ``skip_check``: the first iteration does not stop at a candidate
    critical point (``plan_path`` found it was only a slow flow). Returns (status, the new
    count of points, the steps used)."""
    x, y, t, h_next, min_clear = state[0], state[1], state[2], state[3], state[4]
    gx0, gy0 = goal[0], goal[1]
    alpha, v_floor = p[P_ALPHA], p[P_V_FLOOR]
    horizon = p[P_HORIZON]
    adaptive = p[P_ADAPTIVE] > 0.5
    rel = p[P_REL]
    rho, grx, gry, clear = _evaluate(table, gx0, gy0, alpha, v_floor, x, y)
    k1x, k1y, b, raw = _velocity(table, gx0, gy0, p, x, y, rho, grx, gry)
    status = STEP_LIMIT
    used = 0
    check = skip_check == 0
    while used < max_steps:
        ex = x - gx0
        ey = y - gy0
        dist_goal = math.hypot(ex, ey)
        if dist_goal <= p[P_GOAL_TOL]:
            status = GOAL_REACHED
            break
        if t >= horizon * (1.0 - 1e-12):
            status = HORIZON
            break
        speed = math.hypot(k1x, k1y)
        log_grad = raw / (p[P_GAIN] * rho) if rho > 0.0 else math.inf
        if check and ((b == 0.0 and log_grad < p[P_STALL_TOL]) or speed == 0.0):
            status = CANDIDATE
            break
        check = True
        used += 1
        h = h_next if adaptive else p[P_DT]
        if horizon < math.inf:
            h = min(h, horizon - t)
        max_len = min(p[P_CLEARANCE_FRACTION] * clear, p[P_MAX_STEP], dist_goal)
        if h * speed > max_len:
            h = max_len / speed
        growth = 2.0
        accepted = False
        nx = ny = nrho = ngx = ngy = nclear = 0.0
        v1x = v1y = vb = vraw = 0.0
        for _attempt in range(MAX_HALVINGS):
            nx = x + h * k1x
            ny = y + h * k1y
            nrho, ngx, ngy, nclear = _evaluate(table, gx0, gy0, alpha, v_floor, nx, ny)
            if not nclear > 0.0:
                h *= 0.5
                continue
            if b == 0.0 and nrho < rho * (1.0 - RHO_SLACK):
                h *= 0.5
                continue
            v1x, v1y, vb, vraw = _velocity(table, gx0, gy0, p, nx, ny, nrho, ngx, ngy)
            if adaptive:
                dk = math.hypot(v1x - k1x, v1y - k1y)
                if dk > rel * speed:
                    h *= max(0.2, 0.9 * rel * speed / dk)
                    continue
                growth = 2.0 if dk == 0.0 else min(2.0, 0.9 * rel * speed / dk)
            accepted = True
            break
        if not accepted:
            status = COLLAPSED
            break
        k1x, k1y, b, raw = v1x, v1y, vb, vraw
        x, y, rho, grx, gry, clear = nx, ny, nrho, ngx, ngy, nclear
        t += h
        xs[n] = x
        ys[n] = y
        ts[n] = t
        n += 1
        if clear < min_clear:
            min_clear = clear
        h_next = h * growth
    state[0], state[1], state[2], state[3], state[4] = x, y, t, h_next, min_clear
    return status, n, used


KERNELS = (evaluate, velocity, integrate, smooth_step)     # test_jit: one signature each, cached
