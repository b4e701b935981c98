"""The body planner's sequential loops over a path's points as numba kernels (no rclpy):
the first-order filter of the tangent yaw and the speed profile's forward and backward
passes over v^2. Each was a Python loop over the hundreds of points of a path, run for
every new plan; ``test/test_body_planner.py`` checks them against the Python loops they
replaced (written out there)."""

from __future__ import annotations

import numpy as np

from legged_density_planner.common.jit import F1, F1C, float64, kernel


@kernel(F1C(F1, float64))
def first_order_filter(x, coefficient):
    """The recursive first-order (exponential) filter y_k = y_{k-1} + c (x_k - y_{k-1}), y_0 = x_0."""
    n = x.shape[0]
    y = np.empty(n)
    if n == 0:
        return y
    acc = x[0]
    y[0] = acc
    for k in range(1, n):
        acc = acc + coefficient * (x[k] - acc)
        y[k] = acc
    return y


@kernel(F1C(float64, F1, F1))
def speed_squared(v0_squared, limit_squared, reach):
    """v^2 (M,) at a path's points from ``v0_squared`` at the first to rest at the last: each
    below ``limit_squared`` (M,), and across segment i changing by at most ``reach[i]`` (M - 1,:
    2 a ds), accelerating on a forward pass and braking on a backward one."""
    m = limit_squared.shape[0]
    v2 = np.empty(m)
    v2[0] = v0_squared
    for i in range(m - 1):                       # accelerate at most accel
        v2[i + 1] = min(limit_squared[i + 1], v2[i] + reach[i])
    v2[m - 1] = 0.0                              # stop at the end
    for i in range(m - 2, -1, -1):               # decelerate at most accel
        v2[i] = min(v2[i], v2[i + 1] + reach[i])
    return v2


KERNELS = (first_order_filter, speed_squared)
