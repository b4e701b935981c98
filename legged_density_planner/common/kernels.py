"""The shared pieces' numba kernels (no rclpy): the seen map's sight limit
(:meth:`legged_density_planner.common.seen_map.SeenMap.sight_limit`). ``test/test_obstacle_mapper.py``
checks it against a plain-Python version."""

from __future__ import annotations

import math

from legged_density_planner.common.jit import F1, float64, kernel, types

I8_2 = types.int8[:, :]


@kernel(float64(I8_2, float64, float64, float64, F1, F1, F1, float64, float64, float64))
def sight_limit_kernel(cells, x0, y0, res, px, py, s, radius, fx, fy):
    """:meth:`SeenMap.sight_limit`'s loop: for each path point the cells the disc of ``radius``
    touches; the first point with an unseen one (or one off the grid) ends the sight. The cells
    the same disc touches round the robot (fx, fy) or round the path's first point are the
    robot's own."""
    ny, nx = cells.shape
    r2 = radius * radius
    half = 0.5 * res
    reach = int(math.ceil(radius / res)) + 1
    for k in range(px.shape[0]):
        ci = int(math.floor((py[k] - y0) / res))
        cj = int(math.floor((px[k] - x0) / res))
        for i in range(ci - reach, ci + reach + 1):
            yc = y0 + (i + 0.5) * res
            dy = max(abs(yc - py[k]) - half, 0.0)        # to the nearest point of the cell
            for j in range(cj - reach, cj + reach + 1):
                xc = x0 + (j + 0.5) * res
                dx = max(abs(xc - px[k]) - half, 0.0)
                if dx * dx + dy * dy > r2:               # the disc does not touch the cell
                    continue
                ox = max(abs(xc - fx) - half, 0.0)
                oy = max(abs(yc - fy) - half, 0.0)
                if ox * ox + oy * oy <= r2:      # the robot's own footprint (the cells its disc touches)
                    continue
                ox = max(abs(xc - px[0]) - half, 0.0)
                oy = max(abs(yc - py[0]) - half, 0.0)
                if ox * ox + oy * oy <= r2:      # where the path starts: the robot is there
                    continue
                if i < 0 or j < 0 or i >= ny or j >= nx or cells[i, j] == -1:
                    return s[k - 1] if k > 0 else 0.0
    return s[s.shape[0] - 1]


KERNELS = (sight_limit_kernel,)
