"""Leaving a merged disc that contains the robot (no rclpy).

:mod:`~legged_density_planner.planning.assumptions` replaces discs that are too close
(overlapping, touching, or a gap under 2m) by one disc D (centre c, radius R) enclosing
all of them. A robot can stand inside D but outside every member, e.g. inside a pocket
of posts. No disc world that keeps the paper's assumptions can have that pose outside
its unsafe set: the overlapping members form one connected wall, and any convex cover
of a wall that bends round the pose contains the pose. So the plan has two parts:

1. an escape polyline from the pose to an exit point e outside D, found on a visibility
   graph: nodes on a regular k-gon around every original inflated disc near D (vertices
   at radius (r_i + eps) / cos(pi / k), so each polygon edge keeps eps from its own
   disc), exit nodes on the circle |x - c| = R + eps, and the pose; an edge exists when
   its exact point-to-segment distance to every original inflated disc exceeds eps / 2
   (the pose's own edges: half the pose's clearance if that is smaller). Dijkstra to a
   sink joined to each exit e with weight L(e), the shortest length from e to the goal
   round D (tangent, arc, tangent; |e - g| if that segment misses D), gives the
   polyline minimising  length to e + L(e);
2. the paper's density flow from e in the repaired world, which keeps (A) and (B), so
   its almost-everywhere convergence holds from e.

Exits closer than ``cone`` (angle at c) to the ray from the goal through c, beyond c,
are left out: that ray is the stable line of D's saddle, and a flow started near it
lingers there. What is kept: every segment of the escape is exactly clear of the
original inflated discs (safety as for the flow). What is weaker: the escape is a
resolution-complete graph search (k nodes per disc), not the density's flow; where it
finds no exit the start is refused as before.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from legged_density_planner.common.interfaces import CircularObstacle


@dataclass(frozen=True)
class Escape:
    """An escape polyline ``points`` (M, 2) from the pose to ``exit`` (its last point),
    its exact smallest clearance to the original inflated discs, and ``members`` of D."""

    points: np.ndarray
    members: tuple[int, ...]
    clearance: float

    @property
    def exit(self) -> tuple[float, float]:
        return float(self.points[-1, 0]), float(self.points[-1, 1])

    @property
    def length(self) -> float:
        return float(np.sum(np.hypot(*np.diff(self.points, axis=0).T)))


def segment_clearance(a: np.ndarray, b: np.ndarray, discs) -> np.ndarray:
    """Exact smallest distance of the segments a[k] - b[k] (broadcast, (..., 2)) to the
    discs, minus their radius: min_i (|proj - c_i| - r_i)."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    d = b - a
    dd = np.sum(d * d, axis=-1)
    best = np.full(np.broadcast_shapes(a.shape, b.shape)[:-1], np.inf)
    for ob in discs:
        c = np.asarray(ob.center, dtype=float)
        u = np.divide(np.sum((c - a) * d, axis=-1), dd, out=np.zeros_like(dd), where=dd > 0.0)
        u = np.clip(u, 0.0, 1.0)
        closest = a + u[..., None] * d
        best = np.minimum(best, np.hypot(*np.moveaxis(closest - c, -1, 0)) - ob.radius)
    return best


def around_length(e, g, center, radius) -> float:
    """Shortest length from e to g outside the open disc (center, radius), both outside it:
    |e - g| if the segment misses the disc, else sqrt(d_e^2 - R^2) + sqrt(d_g^2 - R^2)
    + R (theta - acos(R / d_e) - acos(R / d_g)), theta the angle e-c-g."""
    ex, ey = e[0] - center[0], e[1] - center[1]
    gx, gy = g[0] - center[0], g[1] - center[1]
    de, dg = math.hypot(ex, ey), math.hypot(gx, gy)
    if de <= radius or dg <= radius:
        return math.hypot(e[0] - g[0], e[1] - g[1])
    theta = math.acos(max(-1.0, min(1.0, (ex * gx + ey * gy) / (de * dg))))
    wrap = math.acos(radius / de) + math.acos(radius / dg)
    if theta <= wrap:
        return math.hypot(e[0] - g[0], e[1] - g[1])
    return math.sqrt(de * de - radius * radius) + math.sqrt(dg * dg - radius * radius) + radius * (theta - wrap)


class EscapeGraph:
    """The visibility graph of the module docstring for one merged disc ``disc`` (of the
    input obstacles ``members``), built once per world; :meth:`plan` per pose.

    ``unsafe``: every original inflated disc (what the escape must miss); ``planning``:
    the repaired discs (an exit must lie outside all of them); ``eps``: the clearance of
    the nodes (the margin); ``ring_nodes`` per disc, ``exit_nodes`` on the exit circle."""

    def __init__(self, disc: CircularObstacle, members, unsafe, planning, goal, eps: float,
                 ring_nodes: int = 24, exit_nodes: int = 72, cone_deg: float = 45.0):
        self.disc = disc
        self.members = tuple(members)
        self.unsafe = tuple(unsafe)
        self.eps = float(eps)
        c = np.asarray(disc.center, dtype=float)
        R = disc.radius
        nodes = []
        step = 2.0 * math.pi / ring_nodes
        ring = np.column_stack([np.cos(np.arange(ring_nodes) * step), np.sin(np.arange(ring_nodes) * step)])
        for ob in self.unsafe:
            oc = np.asarray(ob.center, dtype=float)
            if np.hypot(*(oc - c)) - ob.radius < R + 2.0 * self.eps:
                nodes.append(oc + ring * (ob.radius + self.eps) / math.cos(step / 2.0))
        axis = c - np.asarray(goal, dtype=float)
        axis = axis / max(np.hypot(*axis), 1e-300)
        angles = np.arange(exit_nodes) * 2.0 * math.pi / exit_nodes
        exits = c + (R + self.eps) * np.column_stack([np.cos(angles), np.sin(angles)])
        off_axis = (exits - c) @ axis < (R + self.eps) * math.cos(math.radians(cone_deg))
        outside = np.ones(len(exits), dtype=bool)
        for ob in planning:
            outside &= np.hypot(*(exits - np.asarray(ob.center)).T) > ob.radius + 0.5 * self.eps
        exits = exits[off_axis & outside]
        ring_pts = np.vstack(nodes) if nodes else np.zeros((0, 2))
        pts = np.vstack([ring_pts, exits])
        keep = segment_clearance(pts, pts, self.unsafe) > 0.5 * self.eps
        is_exit = np.concatenate([np.zeros(len(ring_pts), bool), np.ones(len(exits), bool)])[keep]
        self.nodes = pts[keep]
        n = len(self.nodes)
        clear = segment_clearance(self.nodes[:, None, :], self.nodes[None, :, :], self.unsafe)
        length = np.hypot(*np.moveaxis(self.nodes[:, None, :] - self.nodes[None, :, :], -1, 0))
        weights = np.where((clear > 0.5 * self.eps) & (length > 0.0), length, 0.0)
        sink = np.zeros((n + 1, n + 1))
        sink[:n, :n] = weights
        for k in np.flatnonzero(is_exit):
            sink[k, n] = sink[n, k] = around_length(self.nodes[k], goal, disc.center, R)
        self._sink = n
        if n:
            self.cost, self._pred = dijkstra(csr_matrix(sink), directed=False, indices=n,
                                             return_predecessors=True)
        else:
            self.cost, self._pred = np.zeros(1), np.zeros(1, dtype=int)

    def plan(self, pose) -> Escape | None:
        """The cheapest escape from ``pose`` (outside every original inflated disc), or None."""
        p = np.asarray(pose, dtype=float)
        if not len(self.nodes):
            return None
        own = float(segment_clearance(p, p, self.unsafe))
        if not own > 0.0:
            return None
        need = 0.5 * min(self.eps, own)
        clear = segment_clearance(p[None, :], self.nodes, self.unsafe)
        total = np.hypot(*(self.nodes - p).T) + self.cost[:-1]
        total[~(clear > need) | ~np.isfinite(self.cost[:-1])] = np.inf
        k = int(np.argmin(total))
        if not np.isfinite(total[k]):
            return None
        path = [p]
        while k != self._sink and k >= 0:
            path.append(self.nodes[k])
            k = int(self._pred[k])
        points = np.array(path)
        points.setflags(write=False)
        clearance = float(np.min(segment_clearance(points[:-1], points[1:], self.unsafe)))
        return Escape(points, self.members, clearance)
