"""Restoring the paper's assumptions on a world of discs before planning (no rclpy).

The density rho = prod_k Phi_k / V^alpha (density.py) is proven to give almost-everywhere
navigation for worlds where (A) the goal lies outside every sensing disc and (B) the
sensing discs are pairwise disjoint. Users draw goals next to walls and posts close
together; this module turns such a world into one that satisfies (A) and (B), or says
why it cannot.

For inflated discs i with centre c_i, unsafe radius r_i, the user's sensing radius
S_i, goal g and margin m > 0, the planning sensing radii s_i solve

    min sum_i (s_i - S_i)^2   s.t.   s_i + s_j <= |c_i - c_j|                (B)
                                     lo_i <= s_i <= hi_i
    hi_i = S_i if S_i < |g - c_i|, else |g - c_i| - m                          (A)
    lo_i = min(r_i + m, S_i)            (a ring at least m wide; never grown)

a QP (ProxSuite, :mod:`legged_density_planner.common.qp`) whose solution is then rounded
down until (A) and (B) hold exactly in floating point. Radii that already satisfy (A)
and (B) are returned unchanged, bit for bit (no solver is called when nothing is
violated), so worlds inside the assumptions plan exactly as without this module. The
QP is feasible iff |g - c_i| >= r_i + 2m for every disc and |c_i - c_j| >= r_i + r_j + 2m
for every pair (then s = lo is feasible).

Where that fails:

* a pair that cannot be separated, |c_i - c_j| < lo_i + lo_j (inflated discs closer than
  2m: overlapping, touching, or a gap the robot's centre could only pass with less than
  m of ring on each side), is replaced by one disc enclosing all their input discs
  (:func:`enclosing_all`: the smallest for a pair), repeated until no pair is too
  close; its ring is as wide as the widest of its members'. Every unsafe point of
  the members lies in the merged disc, so a path that avoids it avoids them (safety is
  kept), and the merged world satisfies (A) and (B) after the repair,
  so the paper's convergence holds for it. The price: the gap between the members is
  closed (it is narrower than 2m for the robot's centre) and the detour is longer.
* a robot pose inside a merged disc but outside its members (inside a pocket of posts)
  is not refused when a path leaves the disc: no disc world that keeps (A) and (B) can
  leave that pose outside its unsafe set (overlapping members form one wall, and any
  convex cover of a wall that bends round the pose contains it), so the replanning
  loop first leaves the disc along a visibility-graph polyline that is exactly clear of
  the members and exits outside every repaired disc, then follows the density
  (:mod:`~legged_density_planner.planning.escape`). Safety is kept on both parts; the
  convergence guarantee holds from the exit on, the escape itself is a
  resolution-complete graph search. Only where no polyline leaves is the start refused;
* a goal inside a (merged or original) inflated disc, or inside its sensing disc and
  closer than 2m to the unsafe disc (no ring of width m fits between the disc and the
  goal with a margin m), is refused with :class:`AssumptionError` naming the obstacle
  indices and the distances.

Why (A) and (B) leave no trap: with the rings disjoint, at most one Phi_k differs from
1 at any point. Outside the rings rho = V^-alpha has no critical point. In ring k,
grad rho = 0 needs grad Phi_k / Phi_k = alpha grad V / V; grad Phi_k points away from
c_k and grad V away from g, so the point lies on the ray from g through c_k, beyond
c_k. On the circle |x - c_k| = const, Phi_k is constant and V is largest exactly there,
so rho restricted to that circle is at its minimum: the point is a saddle or a minimum
of rho, never a maximum. Gradient ascent therefore reaches the goal from every start
except the stable manifolds of these saddles (a set of measure zero).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterable

import numpy as np

from legged_density_planner.common.interfaces import CircularObstacle
from legged_density_planner.common.qp import ProxQP
from legged_density_planner.common.validation import point2, positive_number

#: "Unbounded" lower bound of the pair rows of the QP.
_NO_BOUND = 1e20


class AssumptionError(ValueError):
    """A goal that cannot be planned to with the guarantees kept; ``kind`` says why:
    ``inside_unsafe``, ``too_close`` or ``inside_merged``."""

    def __init__(self, kind: str, message: str):
        super().__init__(message)
        self.kind = kind


@dataclass(frozen=True)
class RadiusChange:
    """A sensing radius the repair changed: planning obstacle ``index`` (made of the input
    obstacles ``members``), from ``old`` to ``new`` metres, and why."""

    index: int
    members: tuple[int, ...]
    old: float
    new: float
    reason: str

    def describe(self) -> str:
        return (f"{_names(self.members)} sensing radius {self.old:.3f} -> {self.new:.3f} m "
                f"({self.reason})")


@dataclass(frozen=True)
class Merge:
    """Input obstacles ``members`` replaced by the enclosing disc ``disc`` (before the radius repair)."""

    members: tuple[int, ...]
    disc: CircularObstacle
    reason: str

    def describe(self) -> str:
        c = self.disc.center
        return (f"{_names(self.members)} merged into one disc at ({c[0]:.3f}, {c[1]:.3f}), "
                f"radius {self.disc.radius:.3f} m ({self.reason})")


@dataclass(frozen=True)
class Restored:
    """The world the density is built on, and what was done to get it.

    ``obstacles[k]`` is made of the input obstacles ``members[k]`` (one index unless merged).
    Without changes and merges ``obstacles`` are the input objects themselves.
    """

    obstacles: tuple[CircularObstacle, ...]
    members: tuple[tuple[int, ...], ...]
    changes: tuple[RadiusChange, ...] = ()
    merges: tuple[Merge, ...] = ()

    @property
    def modified(self) -> bool:
        return bool(self.changes or self.merges)

    def notes(self) -> tuple[str, ...]:
        """One sentence per merge and per changed radius."""
        return tuple(m.describe() for m in self.merges) + tuple(c.describe() for c in self.changes)

    def merged_containing(self, point) -> tuple[int, ...] | None:
        """The members of a merged disc that contains ``point`` (None if there is none)."""
        x, y = point
        for ob, members in zip(self.obstacles, self.members):
            if len(members) > 1 and math.hypot(x - ob.center[0], y - ob.center[1]) <= ob.radius:
                return members
        return None


def _names(members: tuple[int, ...]) -> str:
    if len(members) == 1:
        return f"obstacles[{members[0]}]"
    return "merged obstacles[" + ", ".join(str(i) for i in members) + "]"


def enclosing_disc(a: CircularObstacle, b: CircularObstacle) -> tuple[tuple[float, float], float]:
    """(centre, radius) of the smallest disc containing the unsafe discs of ``a`` and ``b``."""
    (ax, ay), (bx, by) = a.center, b.center
    d = math.hypot(bx - ax, by - ay)
    if d + b.radius <= a.radius:
        return a.center, a.radius
    if d + a.radius <= b.radius:
        return b.center, b.radius
    radius = 0.5 * (d + a.radius + b.radius)
    k = (radius - a.radius) / d
    return (ax + k * (bx - ax), ay + k * (by - ay)), radius


def enclosing_all(discs) -> tuple[tuple[float, float], float]:
    """(centre, radius) of a disc containing every unsafe disc of ``discs``: the smallest
    for one or two discs; for more, the best of three centres (the smallest enclosing disc
    of the farthest pair, the mean of the centres, and pairwise enclosure in order), each
    with radius max_i |c - c_i| + r_i, so containment holds whichever is chosen."""
    discs = list(discs)
    if len(discs) == 1:
        return discs[0].center, discs[0].radius
    far = max(((a, b) for i, a in enumerate(discs) for b in discs[i + 1:]),
              key=lambda p: _distance(p[0].center, p[1].center) + p[0].radius + p[1].radius)
    chain = discs[0]
    for d in discs[1:]:
        c, r = enclosing_disc(chain, d)
        chain = CircularObstacle(c, r, r + 1.0)
    mean = (sum(d.center[0] for d in discs) / len(discs), sum(d.center[1] for d in discs) / len(discs))
    best = None
    for center in (enclosing_disc(*far)[0], mean, chain.center):
        radius = max(_distance(center, d.center) + d.radius for d in discs)
        if best is None or radius < best[1]:
            best = (center, radius)
    return best


def _merged(discs) -> CircularObstacle:
    """The disc that replaces ``discs``: enclosing them, ring as wide as the widest member's."""
    center, radius = enclosing_all(discs)
    ring = max(d.sensing_radius - d.radius for d in discs)
    inflation = max(d.inflation for d in discs)
    return CircularObstacle(center, radius, radius + ring, physical_radius=radius - inflation)


def _distance(a, b) -> float:
    return math.hypot(a[0] - b[0], a[1] - b[1])


def restore_assumptions(goal, obstacles: Iterable[CircularObstacle], margin: float = 0.1,
                        merge: bool = True) -> Restored:
    """The planning world for ``goal`` and the (inflated) ``obstacles``: see the module
    docstring. Raises :class:`AssumptionError` (a ValueError) for a goal that cannot be
    kept outside the rings, and for pairs that are too close when ``merge`` is False."""
    g = point2("goal", goal)
    m = positive_number("margin", margin)
    obstacles = tuple(obstacles)
    for i, ob in enumerate(obstacles):
        if not isinstance(ob, CircularObstacle):
            raise ValueError(f"obstacles[{i}] must be a CircularObstacle, got {ob!r}")
    if _satisfied(g, obstacles):
        return Restored(obstacles, tuple((i,) for i in range(len(obstacles))))
    _check_goal(g, obstacles, [(i,) for i in range(len(obstacles))], m)
    discs, members, merges = _merge_close_pairs(obstacles, m, merge)
    _check_goal(g, discs, members, m)
    radii = _repair_radii(g, discs, m)
    changes = []
    out = []
    for k, (ob, new) in enumerate(zip(discs, radii)):
        if new != ob.sensing_radius:
            changes.append(RadiusChange(k, members[k], ob.sensing_radius, new,
                                        _why(k, g, discs, members)))
            ob = CircularObstacle(ob.center, ob.radius, new, physical_radius=ob.physical_radius)
        out.append(ob)
    restored = Restored(tuple(out), tuple(members), tuple(changes), tuple(merges))
    assert _satisfied(g, restored.obstacles), restored   # the rounding below guarantees it
    return restored


@dataclass(frozen=True)
class Violation:
    """One broken assumption: ``kind`` is ``sensing_overlap`` (obstacles ``obstacles``) or
    ``<label>_in_sensing`` (the named point inside obstacle ``obstacles[0]``'s sensing disc)."""

    kind: str
    obstacles: tuple[int, ...]
    message: str


def violations(obstacles, points) -> list[Violation]:
    """Every breach of (A) and (B), tested exactly as :func:`restore_assumptions` tests them,
    for the (inflated) ``obstacles`` and the named ``points`` ({label: (x, y)}; (A) is stated
    for the goal, a generated world also asks it of the start): a point at distance
    <= s_k from centre k, and a pair with s_i + s_j > |c_i - c_j|. Empty when both hold."""
    obstacles = tuple(obstacles)
    out = []
    for i, a in enumerate(obstacles):
        for label, p in points.items():
            d = _distance(p, a.center)
            if not d > a.sensing_radius:
                out.append(Violation(f"{label}_in_sensing", (i,),
                                     f"{label} ({p[0]:.3f}, {p[1]:.3f}) is {d:.3f} m from the centre of "
                                     f"obstacles[{i}], inside its sensing radius {a.sensing_radius:.3f} m"))
        for j in range(i + 1, len(obstacles)):
            b = obstacles[j]
            d = _distance(a.center, b.center)
            if a.sensing_radius + b.sensing_radius > d:
                out.append(Violation("sensing_overlap", (i, j),
                                     f"the sensing regions of obstacles[{i}] and obstacles[{j}] overlap: centres "
                                     f"{d:.3f} m apart, sensing radii {a.sensing_radius:.3f} + "
                                     f"{b.sensing_radius:.3f} m"))
    return out


def _satisfied(g, obstacles) -> bool:
    """(A) and (B) exactly: goal outside every sensing disc, sensing discs disjoint."""
    return not violations(obstacles, {"goal": g})


def _check_goal(g, discs, members, m) -> None:
    for ob, mem in zip(discs, members):
        d = _distance(g, ob.center)
        what = f"the inflated unsafe disc of {_names(mem)} (centre ({ob.center[0]:.3f}, {ob.center[1]:.3f}), " \
               f"radius {ob.radius:.3f} m)"
        if d <= ob.radius:
            kind = "inside_merged" if len(mem) > 1 else "inside_unsafe"
            raise AssumptionError(kind, f"goal ({g[0]:.3f}, {g[1]:.3f}) lies inside {what}: "
                                        f"{d:.3f} m from its centre")
        if d <= ob.sensing_radius and d < ob.radius + 2.0 * m:
            kind = "inside_merged" if len(mem) > 1 else "too_close"
            raise AssumptionError(kind, f"goal ({g[0]:.3f}, {g[1]:.3f}) is {d - ob.radius:.3f} m from {what}, "
                                        f"less than 2 * margin = {2.0 * m:g} m: no sensing ring fits "
                                        f"between the disc and the goal")


def _merge_close_pairs(obstacles, m, merge):
    discs = list(obstacles)
    members = [(i,) for i in range(len(obstacles))]
    merges = []
    while True:
        worst = None
        for i in range(len(discs)):
            for j in range(i + 1, len(discs)):
                a, b = discs[i], discs[j]
                gap = _distance(a.center, b.center) - a.radius - b.radius
                room = min(a.radius + m, a.sensing_radius) + min(b.radius + m, b.sensing_radius)
                if _distance(a.center, b.center) < room and (worst is None or gap < worst[0]):
                    worst = (gap, i, j)
        if worst is None:
            return discs, members, merges
        gap, i, j = worst
        if gap > 1e-9:
            why = (f"their inflated discs are {gap:.3f} m apart, less than 2 * margin = {2.0 * m:g} m: "
                   f"their sensing regions cannot be separated")
        elif gap >= -1e-9:
            why = "their inflated discs touch"
        else:
            why = f"their inflated discs overlap by {-gap:.3f} m"
        if not merge:
            raise AssumptionError("too_close", f"{_names(members[i])} and {_names(members[j])}: {why}")
        new_members = tuple(sorted(members[i] + members[j]))
        disc = _merged([obstacles[k] for k in new_members])
        merges.append(Merge(new_members, disc, f"{_names(members[i])} and {_names(members[j])}: {why}"))
        for k in (j, i):
            del discs[k]
            del members[k]
        discs.append(disc)
        members.append(new_members)


def _bounds(g, discs, m):
    lo = np.array([min(ob.radius + m, ob.sensing_radius) for ob in discs])
    hi = np.array([ob.sensing_radius if _distance(g, ob.center) > ob.sensing_radius
                   else _distance(g, ob.center) - m for ob in discs])
    return lo, hi


def _pairs(discs):
    return [(i, j, _distance(discs[i].center, discs[j].center))
            for i in range(len(discs)) for j in range(i + 1, len(discs))
            if discs[i].sensing_radius + discs[j].sensing_radius > _distance(discs[i].center, discs[j].center)]


def _repair_radii(g, discs, m) -> list[float]:
    """The sensing radii s of the module docstring's QP, exactly feasible."""
    user = np.array([ob.sensing_radius for ob in discs])
    lo, hi = _bounds(g, discs, m)
    s = np.minimum(user, hi)
    pairs = _pairs(discs)
    if pairs:
        n = len(discs)
        C = np.vstack([np.zeros((len(pairs), n)), np.eye(n)])
        lower = np.concatenate([np.full(len(pairs), -_NO_BOUND), lo])
        upper = np.concatenate([np.zeros(len(pairs)), hi])
        for row, (i, j, d) in enumerate(pairs):
            C[row, i] = C[row, j] = 1.0
            upper[row] = d
        result = ProxQP(n, 0, len(pairs) + n, warm_start=False, eps_abs=1e-12, eps_rel=0.0,
                        max_iter=10_000).solve(2.0 * np.eye(n), -2.0 * user, None, None, C, lower, upper)
        if not result.ok:   # cannot happen: s = lo is feasible
            s = lo.copy()
        else:
            s = np.clip(result.x, lo, hi)
            # a radius the solver left where it was (to its tolerance) is the user's, exactly
            keep = np.abs(s - np.minimum(user, hi)) <= 1e-9
            s[keep] = np.minimum(user, hi)[keep]
    out = [float(v) for v in s]
    # round down until every pair holds exactly in floating point
    for _ in range(100):
        bad = False
        for i, j, d in pairs:
            excess = out[i] + out[j] - d
            if excess > 0.0:
                bad = True
                for k, other in ((i, j), (j, i)):
                    room = out[k] - lo[k]
                    cut = min(room, excess)
                    out[k] = max(lo[k], math.nextafter(out[k] - cut, -math.inf))
                    excess = out[k] + out[other] - d
                    if excess <= 0.0:
                        break
        if not bad:
            break
    return out


def _why(k, g, discs, members) -> str:
    """Why planning obstacle k's sensing radius had to change."""
    ob = discs[k]
    reasons = []
    d = _distance(g, ob.center)
    if d <= ob.sensing_radius:
        reasons.append(f"the goal is {d:.3f} m from its centre, inside its sensing region")
    for j, other in enumerate(discs):
        if j != k:
            dc = _distance(ob.center, other.center)
            if ob.sensing_radius + other.sensing_radius > dc:
                reasons.append(f"its sensing region overlapped that of {_names(members[j])} "
                               f"(centres {dc:.3f} m apart)")
    return "; ".join(reasons) if reasons else "a neighbour's repair"
