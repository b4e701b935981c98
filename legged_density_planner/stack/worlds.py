"""Random worlds for ``legged-nav sweep``: a documented generator of disc worlds (no rclpy).

World ``i`` of seed ``S`` is drawn from its own stream, ``numpy.random.default_rng(
SeedSequence([S, i]))``, so it is the same whatever the number of worlds, their order,
or the number of jobs. The start is the origin. With ``U(a, b)`` uniform on [a, b] and
``p`` a :class:`GeneratorParams`:

* number of discs n ~ uniform integer in ``p.discs`` (default 1-5);
* goal distance d ~ U(``p.goal_distance``) m (default 3-6 m), direction theta ~
  U(``p.goal_direction_deg``) (default all directions), goal = d (cos theta, sin theta);
* start yaw = theta + U(``p.yaw_offset_deg``) (default +-90 deg: the robot starts facing
  anywhere in the half plane of the goal, so it turns while it walks);
* each disc: physical radius r ~ U(``p.radius``) m, sensing radius r + w with the ring
  w ~ U(``p.ring``) m, centre at a ~ U(0, d) along the start-goal line and b ~
  U(-``p.lateral``, ``p.lateral``) m across it (so discs stand in the way or beside it);
* the run's limit max_sim_time = ``p.sim_time_base`` + ``p.sim_time_per_metre`` d s.

Values are rounded to the millimetre (the scenario file holds exactly the checked world).

**Acceptance.** The paper's assumptions are asked of the planning world, each disc and
its sensing disc inflated by ``p.robot_radius`` (as the planner does):
:func:`legged_density_planner.planning.assumptions.violations` with the start and the
goal, i.e. (B) the sensing regions pairwise disjoint and (A) the goal, and the start,
outside every sensing region. A world that breaks them is drawn again: the number of
discs n is kept, everything else (d, theta, yaw, the discs) is redrawn, so the
distribution of n is exactly the one above while d and the layout are those of the
accepted worlds (conditioned on acceptance: crowded worlds need longer goal distances).
Every rejection is counted by its reasons (``sensing_overlap``, ``start_in_sensing``,
``goal_in_sensing``; one world can break several). After ``p.max_tries`` rejections of one
world the parameters are refused with :class:`GeneratorError`, naming the world, the
parameters and the rejection counts.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections import Counter
from dataclasses import asdict, dataclass, field
from typing import NamedTuple

import numpy as np

from legged_density_planner.common.scenario import Scenario, parse_scenario
from legged_density_planner.planning.assumptions import violations
from legged_density_planner.planning.escape import segment_clearance

DECIMALS = 3                    # mm: what the scenario file holds


class GeneratorError(ValueError):
    """Generator parameters that are invalid, or make worlds that cannot satisfy the assumptions."""


def _range(name: str, value, *, low: float = -math.inf, integer: bool = False) -> tuple:
    try:
        a, b = value
    except (TypeError, ValueError):
        raise GeneratorError(f"{name} must be a pair [low, high], got {value!r}") from None
    for v in (a, b):
        ok = isinstance(v, int) if integer else isinstance(v, (int, float))
        if isinstance(v, bool) or not ok or not math.isfinite(v):
            raise GeneratorError(f"{name} must be a pair of finite {'integers' if integer else 'numbers'}, "
                                 f"got {value!r}")
    if a > b:
        raise GeneratorError(f"{name} must have low <= high, got {value!r}")
    if a < low:
        raise GeneratorError(f"{name} must be >= {low:g}, got {value!r}")
    return (int(a), int(b)) if integer else (float(a), float(b))


@dataclass(frozen=True)
class GeneratorParams:
    """The generator's distributions (module docstring); lengths in m, angles in degrees."""

    discs: tuple[int, int] = (1, 5)
    radius: tuple[float, float] = (0.1, 0.35)           # physical disc radius
    ring: tuple[float, float] = (0.25, 0.5)             # physical sensing radius - radius
    goal_distance: tuple[float, float] = (3.0, 6.0)
    goal_direction_deg: tuple[float, float] = (-180.0, 180.0)
    yaw_offset_deg: tuple[float, float] = (-90.0, 90.0)  # start yaw - goal direction
    lateral: float = 2.0                                # |offset| of disc centres across the line
    robot_radius: float = 0.35                          # inflation of radius and sensing radius
    sim_time_base: float = 8.0                          # s; max_sim_time = base + per_metre * d
    sim_time_per_metre: float = 3.0                     # s per m of goal distance
    max_tries: int = 10000                              # rejections of one world before refusing

    def __post_init__(self):
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731
        set_("discs", _range("discs", self.discs, low=0, integer=True))
        set_("radius", _range("radius", self.radius, low=0.0))
        set_("ring", _range("ring", self.ring, low=0.0))
        set_("goal_distance", _range("goal_distance", self.goal_distance, low=0.0))
        set_("goal_direction_deg", _range("goal_direction_deg", self.goal_direction_deg))
        set_("yaw_offset_deg", _range("yaw_offset_deg", self.yaw_offset_deg))
        for name, lo in (("radius", self.radius[0]), ("ring", self.ring[0]), ("goal_distance", self.goal_distance[0])):
            if not lo > 0.0:
                raise GeneratorError(f"{name} must be > 0, got {getattr(self, name)!r}")
        for name in ("lateral", "robot_radius", "sim_time_base", "sim_time_per_metre"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise GeneratorError(f"{name} must be a finite number >= 0, got {v!r}")
            set_(name, float(v))
        if self.sim_time_base + self.sim_time_per_metre * self.goal_distance[0] <= 0.0:
            raise GeneratorError(f"sim_time_base + sim_time_per_metre * goal_distance must be > 0, got "
                                 f"{self.sim_time_base!r} + {self.sim_time_per_metre!r} * {self.goal_distance[0]!r}")
        if isinstance(self.max_tries, bool) or not isinstance(self.max_tries, int) or self.max_tries < 1:
            raise GeneratorError(f"max_tries must be an integer >= 1, got {self.max_tries!r}")

    def as_dict(self) -> dict:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, values: dict) -> "GeneratorParams":
        known = {f for f in cls.__dataclass_fields__}
        unknown = sorted(set(values) - known)
        if unknown:
            raise GeneratorError(f"unknown generator parameters {unknown} (known: {sorted(known)})")
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in values.items()})

    def key(self) -> str:
        """A short digest of the parameters (the resume key of a sweep's rows)."""
        text = json.dumps(self.as_dict(), sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:12]


@dataclass(frozen=True)
class GeneratedWorld:
    """World ``index`` of ``seed``: its scenario (the file's mapping and the parsed world),
    its drawn parameters, and the rejections before it was accepted, by reason."""

    index: int
    seed: int
    raw: dict                       # the scenario YAML's mapping
    scenario: Scenario
    goal_direction_deg: float
    yaw_offset_deg: float
    regenerated: int
    rejections: dict = field(default_factory=dict)     # {reason: count}

    @property
    def goal_distance(self) -> float:
        return math.hypot(*self.scenario.goal)

    def parameters(self) -> dict:
        """The world's columns in the sweep's results."""
        s = self.scenario
        return {"n_discs": len(s.obstacles), "goal_distance_m": round(self.goal_distance, DECIMALS),
                "goal_direction_deg": round(self.goal_direction_deg, 2),
                "start_yaw_deg": round(math.degrees(s.start.yaw), 2), "yaw_offset_deg": round(self.yaw_offset_deg, 2),
                "max_sim_time_s": s.max_sim_time, "discs_across_line": discs_across_line(s),
                "min_sensing_gap_m": min_sensing_gap(s), "regenerated": self.regenerated}


def discs_across_line(scenario: Scenario) -> int:
    """How many planning (inflated) discs the straight segment from the start to the goal
    enters: the discs a straight walk would hit, the ones the plan has to go round."""
    a = np.array([scenario.start.x, scenario.start.y])
    b = np.array(scenario.goal, float)
    return sum(1 for ob in scenario.planning_obstacles() if segment_clearance(a, b, [ob]) < 0.0)


def min_sensing_gap(scenario: Scenario) -> float | None:
    """The smallest margin of the assumptions in the planning world: min over pairs of
    |c_i - c_j| - s_i - s_j and over the start and the goal of |p - c_k| - s_k (inflated
    sensing radii s); None without discs."""
    obs = scenario.planning_obstacles()
    if not obs:
        return None
    points = [(scenario.start.x, scenario.start.y), scenario.goal]
    gaps = [math.dist(p, o.center) - o.sensing_radius for o in obs for p in points]
    gaps += [math.dist(a.center, b.center) - a.sensing_radius - b.sensing_radius
             for i, a in enumerate(obs) for b in obs[i + 1:]]
    return round(min(gaps), DECIMALS)


def world_rng(seed: int, index: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([seed, index]))


class _Disc(NamedTuple):
    """A candidate's planning disc as the assumption check reads it (centre, inflated sensing radius)."""

    center: tuple[float, float]
    sensing_radius: float


def _draw(rng: np.random.Generator, n: int, p: GeneratorParams) -> tuple[dict, float, float, list]:
    """One candidate world with n discs: (scenario mapping, direction, yaw offset, planning discs)."""
    r = lambda v: round(float(v), DECIMALS)  # noqa: E731
    d, theta, offset = rng.uniform((p.goal_distance[0], p.goal_direction_deg[0], p.yaw_offset_deg[0]),
                                   (p.goal_distance[1], p.goal_direction_deg[1], p.yaw_offset_deg[1]))
    u = rng.uniform((p.radius[0], p.ring[0], 0.0, -p.lateral), (p.radius[1], p.ring[1], d, p.lateral), size=(n, 4))
    ux, uy = math.cos(math.radians(theta)), math.sin(math.radians(theta))
    goal = (r(d * ux), r(d * uy))
    yaw = math.remainder(math.radians(theta + offset), math.tau)
    obstacles, discs = [], []
    for radius, ring, a, b in u.tolist():
        center = (r(a * ux - b * uy), r(a * uy + b * ux))
        radius, sensing = r(radius), r(radius + ring)
        if not sensing > radius:        # a ring below the rounding: keep it one step wide
            sensing = r(radius + 10.0 ** -DECIMALS)
        obstacles.append({"center": list(center), "radius": radius, "sensing_radius": sensing})
        discs.append(_Disc(center, sensing + p.robot_radius))    # as CircularObstacle.inflated computes it
    raw = {"start": {"x": 0.0, "y": 0.0, "yaw": round(yaw, 4)}, "goal": {"x": goal[0], "y": goal[1]},
           "obstacles": obstacles, "robot_radius": p.robot_radius,
           "max_sim_time": r(p.sim_time_base + p.sim_time_per_metre * math.hypot(*goal))}
    return raw, float(theta), float(offset), discs


def generate_world(seed: int, index: int, params: GeneratorParams | None = None) -> GeneratedWorld:
    """World ``index`` of ``seed`` (module docstring); raises GeneratorError when
    ``params.max_tries`` candidates in a row break the assumptions."""
    p = params or GeneratorParams()
    for name, v in (("seed", seed), ("index", index)):
        if isinstance(v, bool) or not isinstance(v, int) or v < 0:
            raise GeneratorError(f"{name} must be an integer >= 0, got {v!r}")
    rng = world_rng(seed, index)
    n = int(rng.integers(p.discs[0], p.discs[1] + 1))
    rejections: Counter = Counter()
    for tries in range(p.max_tries + 1):
        raw, theta, offset, discs = _draw(rng, n, p)
        start = (raw["start"]["x"], raw["start"]["y"])
        goal = (raw["goal"]["x"], raw["goal"]["y"])
        broken = violations(discs, {"start": start, "goal": goal})
        if not broken:
            name = f"sweep_s{seed}_w{index:03d}"
            raw = {"name": name, "description": f"legged-nav sweep world {index} of seed {seed} ({n} discs; "
                                                f"regenerated {tries} times)", **raw}
            scenario = parse_scenario(raw, source=f"{name}.yaml")
            # the world the planner will build, checked once more (the loop checks the same numbers)
            assert not violations(scenario.planning_obstacles(), {"start": start, "goal": goal}), raw
            return GeneratedWorld(index, seed, raw, scenario, theta, offset, tries, dict(sorted(rejections.items())))
        rejections.update({v.kind for v in broken})
    counts = ", ".join(f"{k} {v}" for k, v in sorted(rejections.items()))
    raise GeneratorError(f"world {index} of seed {seed}: no world of {n} discs satisfies the paper's assumptions "
                         f"in {p.max_tries} tries (rejections: {counts}); parameters {p.as_dict()}: fewer or "
                         f"smaller discs (discs, radius, ring), a longer goal_distance or a wider lateral")


def generate_worlds(n: int, seed: int, params: GeneratorParams | None = None) -> list[GeneratedWorld]:
    """Worlds 0..n-1 of ``seed``."""
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise GeneratorError(f"the number of worlds must be an integer >= 1, got {n!r}")
    return [generate_world(seed, i, params) for i in range(n)]


def regeneration_summary(worlds: list[GeneratedWorld]) -> dict:
    """How many worlds were drawn again and why: {worlds, regenerated_worlds, regenerations,
    by_reason {reason: count}, per_world {index: count} (only those redrawn)}."""
    by_reason: Counter = Counter()
    for w in worlds:
        by_reason.update(w.rejections)
    return {"worlds": len(worlds), "regenerated_worlds": sum(1 for w in worlds if w.regenerated),
            "regenerations": sum(w.regenerated for w in worlds), "by_reason": dict(sorted(by_reason.items())),
            "per_world": {str(w.index): w.regenerated for w in worlds if w.regenerated}}
