"""The obstacle mapper's loops as numba kernels (no rclpy): a scan's segmentation, the circle fit
and its split, and the rays into the seen grid. ``test/test_obstacle_mapper.py`` checks the fit
against a closed-form circle and numpy's least squares, the segmentation and the rays against
plain-Python versions.

The circle fit is the geometric least-squares fit (the sum of squared distances of the points
to the circle, Gauss-Newton with a Levenberg damping), started from the algebraic (Kasa) fit in
centred coordinates. Its covariance is sigma^2 (J^T J)^-1 at the solution, with sigma^2 the
residual variance, floored at the sensor's: a short arc leaves the centre and the radius free
along the line of sight, and the covariance says how free.
"""

from __future__ import annotations

import math

import numpy as np

from legged_density_planner.common.jit import B1, F1, F1C, F2, float64, helper, int64, kernel, types

I8_2 = types.int8[:, :]
I2C = int64[:, ::1]

# fit_circle's result vector, by index
CX, CY, R, RMS, C_XX, C_XY, C_XR, C_YY, C_YR, C_RR, OK = range(11)
N_FIT = 11
_ITERATIONS = 30


@helper
def _solve3(a00, a01, a02, a11, a12, a22, b0, b1, b2):
    """x = A^-1 b for a symmetric 3x3 A (cofactors); (x0, x1, x2, det)."""
    c00 = a11 * a22 - a12 * a12
    c01 = a02 * a12 - a01 * a22
    c02 = a01 * a12 - a02 * a11
    c11 = a00 * a22 - a02 * a02
    c12 = a01 * a02 - a00 * a12
    c22 = a00 * a11 - a01 * a01
    det = a00 * c00 + a01 * c01 + a02 * c02
    if not abs(det) > 0.0:
        return 0.0, 0.0, 0.0, 0.0
    inv = 1.0 / det
    return ((c00 * b0 + c01 * b1 + c02 * b2) * inv, (c01 * b0 + c11 * b1 + c12 * b2) * inv,
            (c02 * b0 + c12 * b1 + c22 * b2) * inv, det)


@helper
def _normal(x, y, lo, hi, cx, cy, r):
    """Gauss-Newton's normal equations of the geometric circle fit at (cx, cy, r) over points
    lo..hi-1: (ok, J^T J upper triangle a00 a01 a02 a11 a12 a22, J^T e g0 g1 g2, sum of e^2),
    e_i = |p_i - c| - r; ok is False when a point lies on the centre."""
    a00 = a01 = a02 = a11 = a12 = a22 = 0.0
    g0 = g1 = g2 = 0.0
    sse = 0.0
    for i in range(lo, hi):
        dx = x[i] - cx
        dy = y[i] - cy
        d = math.sqrt(dx * dx + dy * dy)
        if d == 0.0:
            return False, a00, a01, a02, a11, a12, a22, g0, g1, g2, sse
        e = d - r
        j0 = -dx / d
        j1 = -dy / d
        a00 += j0 * j0
        a01 += j0 * j1
        a02 -= j0
        a11 += j1 * j1
        a12 -= j1
        a22 += 1.0
        g0 += j0 * e
        g1 += j1 * e
        g2 -= e
        sse += e * e
    return True, a00, a01, a02, a11, a12, a22, g0, g1, g2, sse


@helper
def _fit(x, y, lo, hi, sigma_floor, out):
    """The geometric circle fit of points lo..hi-1 into ``out`` (N_FIT); out[OK] = 1 on success."""
    for k in range(N_FIT):
        out[k] = 0.0
    m = hi - lo
    if m < 3:
        return
    mx = 0.0
    my = 0.0
    for i in range(lo, hi):
        mx += x[i]
        my += y[i]
    mx /= m
    my /= m
    # Kasa: u^2 + v^2 + D u + E v + F = 0 in centred coordinates u = x - mx, v = y - my
    s_uu = s_uv = s_vv = s_u = s_v = 0.0
    b_u = b_v = b_1 = 0.0
    for i in range(lo, hi):
        u = x[i] - mx
        v = y[i] - my
        z = u * u + v * v
        s_uu += u * u
        s_uv += u * v
        s_vv += v * v
        s_u += u
        s_v += v
        b_u -= z * u
        b_v -= z * v
        b_1 -= z
    D, E, F, det = _solve3(s_uu, s_uv, s_u, s_vv, s_v, float(m), b_u, b_v, b_1)
    if det == 0.0:
        return
    cx = -0.5 * D
    cy = -0.5 * E
    r2 = cx * cx + cy * cy - F
    if not r2 > 0.0:
        return
    r = math.sqrt(r2)
    lam = 1e-6
    for _ in range(_ITERATIONS):
        ok, a00, a01, a02, a11, a12, a22, g0, g1, g2, sse = _normal(x, y, lo, hi, mx + cx, my + cy, r)
        if not ok:
            return
        d0, d1, d2, det = _solve3(a00 * (1.0 + lam), a01, a02, a11 * (1.0 + lam), a12, a22 * (1.0 + lam),
                                  -g0, -g1, -g2)
        if det == 0.0:
            return
        cx += d0
        cy += d1
        r += d2
        if not (math.isfinite(cx) and math.isfinite(cy) and r > 0.0):
            return
        if abs(d0) + abs(d1) + abs(d2) < 1e-10:
            break
    # residuals and J^T J at the solution
    ok, a00, a01, a02, a11, a12, a22, _, _, _, sse = _normal(x, y, lo, hi, mx + cx, my + cy, r)
    if not ok:
        return
    dof = m - 3 if m > 3 else 1
    var = max(sse / dof, sigma_floor * sigma_floor)
    # the covariance: var * (J^T J)^-1, column by column
    c0x, c0y, c0r, det = _solve3(a00, a01, a02, a11, a12, a22, 1.0, 0.0, 0.0)
    if det == 0.0:
        return
    c1x, c1y, c1r, _ = _solve3(a00, a01, a02, a11, a12, a22, 0.0, 1.0, 0.0)
    c2x, c2y, c2r, _ = _solve3(a00, a01, a02, a11, a12, a22, 0.0, 0.0, 1.0)
    out[CX] = cx + mx
    out[CY] = cy + my
    out[R] = r
    out[RMS] = math.sqrt(sse / m)
    out[C_XX] = var * c0x
    out[C_XY] = var * c0y
    out[C_XR] = var * c0r
    out[C_YY] = var * c1y
    out[C_YR] = var * c1r
    out[C_RR] = var * c2r
    out[OK] = 1.0 if (out[C_XX] >= 0.0 and out[C_YY] >= 0.0 and out[C_RR] >= 0.0) else 0.0


@kernel(F1C(F1, F1, float64))
def fit_circle(x, y, sigma_floor):
    """The geometric least-squares circle through points (x, y): the N_FIT vector
    (cx, cy, r, rms, cov xx xy xr yy yr rr, ok)."""
    out = np.zeros(N_FIT)
    _fit(x, y, 0, x.shape[0], sigma_floor, out)
    return out


@kernel(types.UniTuple(float64, 2)(F1, F1, int64, int64, float64))
def best_split(x, y, min_points, stride, sigma_floor):
    """The split index k (min_points <= k <= n - min_points, every ``stride``-th) whose two circle
    fits leave the least total squared residual; (k, that total), (-1, inf) if none fits."""
    n = x.shape[0]
    out = np.zeros(N_FIT)
    best_k = -1.0
    best = math.inf
    k = min_points
    while k <= n - min_points:
        _fit(x, y, 0, k, sigma_floor, out)
        if out[OK] > 0.0:
            total = out[RMS] * out[RMS] * k
            _fit(x, y, k, n, sigma_floor, out)
            if out[OK] > 0.0:
                total += out[RMS] * out[RMS] * (n - k)
                if total < best:
                    best = total
                    best_k = float(k)
        k += stride
    return best_k, best


@kernel(I2C(F1, F1, F1, B1, float64, float64, float64))
def segments(x, y, ranges, valid, ratio, noise, min_gap):
    """Runs of consecutive valid beams whose neighbours are closer than the adaptive breakpoint
    distance max(min_gap, r * ratio + 3 sqrt(2) noise) (Borges and Aldon's rule: ``ratio`` =
    sin(dphi) / sin(lambda - dphi)); (k, 2) rows of [first, last + 1] beam indices."""
    n = x.shape[0]
    out = np.empty((n, 2), np.int64)
    k = 0
    start = -1
    for i in range(n):
        if not valid[i]:
            if start >= 0:
                out[k, 0] = start
                out[k, 1] = i
                k += 1
                start = -1
            continue
        if start < 0:
            start = i
            continue
        gap = math.hypot(x[i] - x[i - 1], y[i] - y[i - 1])
        limit = max(min_gap, min(ranges[i], ranges[i - 1]) * ratio + 4.243 * noise)
        if gap > limit:
            out[k, 0] = start
            out[k, 1] = i
            k += 1
            start = i
    if start >= 0:
        out[k, 0] = start
        out[k, 1] = n
        k += 1
    return out[:k].copy()


@kernel(types.int64(I8_2, float64, float64, float64, float64, float64, F1, F1, B1))
def raycast(cells, x0, y0, res, sx, sy, ex, ey, hit):
    """Marks the cells each beam from (sx, sy) to (ex, ey) crosses as seen (free if unseen) and
    the end cell of a beam with ``hit`` occupied: an exact cell walk (Amanatides and Woo).
    Returns how many cells were seen for the first time."""
    ny, nx = cells.shape
    fresh = 0
    gx = (sx - x0) / res
    gy = (sy - y0) / res
    for b in range(ex.shape[0]):
        tx = (ex[b] - x0) / res
        ty = (ey[b] - y0) / res
        j = int(math.floor(gx))
        i = int(math.floor(gy))
        jend = int(math.floor(tx))
        iend = int(math.floor(ty))
        dx = tx - gx
        dy = ty - gy
        step_j = 1 if dx > 0 else -1
        step_i = 1 if dy > 0 else -1
        t_dx = abs(1.0 / dx) if dx != 0.0 else math.inf
        t_dy = abs(1.0 / dy) if dy != 0.0 else math.inf
        t_mx = ((j + 1 - gx) if dx > 0 else (gx - j)) * t_dx if dx != 0.0 else math.inf
        t_my = ((i + 1 - gy) if dy > 0 else (gy - i)) * t_dy if dy != 0.0 else math.inf
        for _ in range(abs(jend - j) + abs(iend - i) + 1):
            if i == iend and j == jend:
                break
            if 0 <= i < ny and 0 <= j < nx and cells[i, j] == -1:
                cells[i, j] = 0
                fresh += 1
            if t_mx < t_my:
                t_mx += t_dx
                j += step_j
            else:
                t_my += t_dy
                i += step_i
        if 0 <= iend < ny and 0 <= jend < nx:
            if hit[b]:
                if cells[iend, jend] == -1:
                    fresh += 1
                cells[iend, jend] = 100
            elif cells[iend, jend] == -1:
                cells[iend, jend] = 0
                fresh += 1
    return fresh


@kernel(types.int64(I8_2, float64, float64, float64, float64, float64, float64, types.int8, types.boolean))
def fill_disc(cells, x0, y0, res, cx, cy, radius, value, only_unseen):
    """Sets the cells whose centre lies within ``radius`` of (cx, cy) to ``value`` (only the
    unseen ones with ``only_unseen``); returns how many changed."""
    ny, nx = cells.shape
    changed = 0
    r2 = radius * radius
    i0 = max(0, int(math.floor((cy - radius - y0) / res)))
    i1 = min(ny - 1, int(math.floor((cy + radius - y0) / res)))
    j0 = max(0, int(math.floor((cx - radius - x0) / res)))
    j1 = min(nx - 1, int(math.floor((cx + radius - x0) / res)))
    for i in range(i0, i1 + 1):
        dy = y0 + (i + 0.5) * res - cy
        for j in range(j0, j1 + 1):
            dx = x0 + (j + 0.5) * res - cx
            if dx * dx + dy * dy <= r2 and cells[i, j] != value:
                if only_unseen and cells[i, j] != -1:
                    continue
                cells[i, j] = value
                changed += 1
    return changed


@kernel(types.void(types.float64[:, :, ::1], types.int64[::1], types.int64[::1], float64, float64, F1, F1))
def add_points(store, fill, head, cx, cy, x, y):
    """Puts points into an obstacle's bearing bins round (cx, cy): store (bins, per_bin, 2), each
    bin a ring of its newest ``per_bin`` points (``fill`` how many, ``head`` where the next goes)."""
    bins, per_bin, _ = store.shape
    for k in range(x.shape[0]):
        b = int(math.floor((math.atan2(y[k] - cy, x[k] - cx) + math.pi) * (bins / (2.0 * math.pi))))
        b = min(max(b, 0), bins - 1)
        store[b, head[b], 0] = x[k]
        store[b, head[b], 1] = y[k]
        head[b] = (head[b] + 1) % per_bin
        if fill[b] < per_bin:
            fill[b] += 1


@kernel(types.UniTuple(float64, 2)(F2, F1, F1))
def nearest_circle(circles, x, y):
    """The circle (rows cx, cy, r) on which the points lie best: (index, median |distance to the
    circle|); (-1, inf) without circles."""
    best = -1.0
    best_d = math.inf
    d = np.empty(x.shape[0])
    for c in range(circles.shape[0]):
        for k in range(x.shape[0]):
            d[k] = abs(math.hypot(x[k] - circles[c, 0], y[k] - circles[c, 1]) - circles[c, 2])
        m = np.median(d)
        if m < best_d:
            best_d = m
            best = float(c)
    return best, best_d


KERNELS = (fit_circle, best_split, segments, raycast, fill_disc, add_points, nearest_circle)
