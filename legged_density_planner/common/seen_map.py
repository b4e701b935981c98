"""What the robot's sensor has seen, as a grid (no rclpy): the obstacle mapper builds it, the body
planner asks it how far along a path the robot may walk before it must be able to stop.

Cells: ``UNSEEN`` (-1, no beam has crossed it), ``FREE`` (0, a beam crossed it) and
``OCCUPIED`` (100, a return, or inside a mapped obstacle), as nav_msgs/OccupancyGrid holds
them (row-major, row = y, cell (0, 0) at ``origin``). The world is static: a seen cell stays
seen. Outside the grid is unseen.

:func:`sight_limit` is the arc length along a path up to which every cell that the disc of
``radius`` around every path point touches is seen (free or occupied: the planner keeps the robot out of what is
occupied; what has not been seen may hold an obstacle the planner does not know yet). The
cells that the disc touches round the path's first point are the robot's own footprint:
nothing but the robot is there, so they never limit; so are those round the robot's position.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from legged_density_planner.common.kernels import sight_limit_kernel
from legged_density_planner.common.validation import finite_number, positive_number

UNSEEN, FREE, OCCUPIED = -1, 0, 100


@dataclass
class SeenMap:
    """A grid of what has been seen: ``cells`` (ny, nx) int8, cell (i, j) covers
    x in origin_x + [j, j + 1) * resolution, y in origin_y + [i, i + 1) * resolution."""

    origin_x: float
    origin_y: float
    resolution: float
    cells: np.ndarray

    def __post_init__(self):
        finite_number("seen map origin x", self.origin_x)
        finite_number("seen map origin y", self.origin_y)
        positive_number("seen map resolution", self.resolution)
        cells = np.asarray(self.cells)
        if cells.ndim != 2 or cells.dtype != np.int8 or cells.size == 0:
            raise ValueError(f"seen map cells must be a non-empty 2-D int8 array, got {cells.dtype} "
                             f"of shape {cells.shape}")
        bad = ~np.isin(cells, (UNSEEN, FREE, OCCUPIED))
        if bad.any():
            raise ValueError(f"seen map cells must be -1, 0 or 100, got {int(cells[bad][0])}")
        self.cells = np.require(cells, requirements=["C", "W"])   # the kernels take a writable C array

    @staticmethod
    def empty(center_x: float, center_y: float, size: float, resolution: float) -> "SeenMap":
        n = max(1, int(math.ceil(positive_number("seen map size", size) / positive_number(
            "seen map resolution", resolution))))
        half = 0.5 * n * resolution
        return SeenMap(float(center_x) - half, float(center_y) - half, float(resolution),
                       np.full((n, n), UNSEEN, np.int8))

    @property
    def width(self) -> int:
        return self.cells.shape[1]

    @property
    def height(self) -> int:
        return self.cells.shape[0]

    def seen_fraction(self) -> float:
        return float(np.mean(self.cells != UNSEEN))

    def sight_limit(self, path_xy, radius: float, footprint=None) -> float:
        """Arc length along ``path_xy`` (n, 2) up to which the disc of ``radius`` around every
        point has been seen (the path's length if all of it; 0 if its second point is not). The
        cells the disc touches round ``footprint`` (the robot's position; default the path's first
        point) and of the path's first point are the robot's own and count as seen."""
        pts = np.ascontiguousarray(np.asarray(path_xy, float))
        if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) == 0 or not np.all(np.isfinite(pts)):
            raise ValueError(f"path must be (n, 2) finite points, got shape {np.shape(path_xy)}")
        positive_number("sight radius", radius)
        fx, fy = pts[0] if footprint is None else (float(footprint[0]), float(footprint[1]))
        s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(pts, axis=0).T))])
        return float(sight_limit_kernel(self.cells, self.origin_x, self.origin_y, self.resolution,
                                        pts[:, 0].copy(), pts[:, 1].copy(), s, float(radius), float(fx), float(fy)))
