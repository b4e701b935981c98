"""Scenario files (``config/scenarios/*.yaml``): loaded and validated in one place.

Every error names the file and the field, for example
``ScenarioError: paper.yaml: obstacles[1].radius must be > 0, got -0.5``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import yaml
from legged_density_planner.common import faults as fault_specs, robot
from legged_density_planner.common.interfaces import CircularObstacle

KNOWN_KEYS = {"name", "description", "start", "goal", "obstacles", "robot_radius", "max_sim_time", "faults",
              "perception", "max_speed"}
PERCEPTIONS = ("map", "lidar")   # map: the obstacles are given (the paper); lidar: found by the trunk lidar


class ScenarioError(ValueError):
    """A scenario file that cannot be used; the message names the file and the field."""


@dataclass(frozen=True)
class Pose2D:
    x: float
    y: float
    yaw: float = 0.0


@dataclass(frozen=True)
class Scenario:
    name: str
    start: Pose2D
    goal: tuple[float, float]
    obstacles: tuple            # CircularObstacle (physical radius), world frame
    robot_radius: float
    max_sim_time: float
    source: str = "<dict>"
    description: str = ""
    faults: tuple = ()          # faults.Fault, injected by the bringup
    perception: str = "map"     # PERCEPTIONS: how the robot learns the obstacles
    max_speed: float | None = None   # m/s along the path (the body planner's max_speed); None: its default

    def planning_obstacles(self) -> tuple:
        """The unsafe sets the planner uses: each disc inflated by the robot radius."""
        return tuple(o.inflated(self.robot_radius) for o in self.obstacles)


def scenarios_dir() -> Path:
    """config/scenarios in the source tree, or in the installed share folder."""
    here = Path(__file__).resolve().parents[2] / "config" / "scenarios"
    if here.is_dir():
        return here
    from ament_index_python.packages import get_package_share_directory

    return Path(get_package_share_directory("legged_density_planner")) / "config" / "scenarios"


def resolve(name_or_path: str | Path) -> Path:
    """A path, or the name of a shipped scenario (``paper_two_obstacles``)."""
    path = Path(name_or_path)
    if path.is_file():
        return path
    shipped = scenarios_dir() / f"{name_or_path}.yaml"
    if shipped.is_file():
        return shipped
    names = sorted(p.stem for p in scenarios_dir().glob("*.yaml"))
    raise ScenarioError(f"{name_or_path}: no such file and no shipped scenario of that name "
                        f"(shipped: {', '.join(names)})")


def load_scenario(name_or_path: str | Path) -> Scenario:
    path = resolve(name_or_path)
    try:
        with open(path, encoding="utf-8") as f:
            raw = yaml.safe_load(f)
    except yaml.YAMLError as exc:
        raise ScenarioError(f"{path.name}: not valid YAML: {exc}") from exc
    return parse_scenario(raw, source=path.name)


def _number(source, field, value, *, positive=False, nonnegative=False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ScenarioError(f"{source}: {field} must be a number, got {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise ScenarioError(f"{source}: {field} must be finite, got {value!r}")
    if positive and value <= 0:
        raise ScenarioError(f"{source}: {field} must be > 0, got {value!r}")
    if nonnegative and value < 0:
        raise ScenarioError(f"{source}: {field} must be >= 0, got {value!r}")
    return value


def _mapping(source, field, value, required):
    if not isinstance(value, dict):
        raise ScenarioError(f"{source}: {field} must be a mapping with keys {required}, got {value!r}")
    missing = [k for k in required if k not in value]
    if missing:
        raise ScenarioError(f"{source}: {field} is missing {missing}")
    return value


def parse_scenario(raw, source: str = "<dict>") -> Scenario:

    if not isinstance(raw, dict):
        raise ScenarioError(f"{source}: the file must hold a mapping, got {type(raw).__name__}")
    unknown = sorted(set(raw) - KNOWN_KEYS)
    if unknown:
        raise ScenarioError(f"{source}: unknown keys {unknown} (known: {sorted(KNOWN_KEYS)})")
    for key in ("name", "start", "goal"):
        if key not in raw:
            raise ScenarioError(f"{source}: {key} is required")
    name = raw["name"]
    if not isinstance(name, str) or not name:
        raise ScenarioError(f"{source}: name must be a non-empty string, got {name!r}")
    start = _mapping(source, "start", raw["start"], ["x", "y"])
    start = Pose2D(_number(source, "start.x", start["x"]), _number(source, "start.y", start["y"]),
                   _number(source, "start.yaw", start.get("yaw", 0.0)))
    goal = _mapping(source, "goal", raw["goal"], ["x", "y"])
    goal = (_number(source, "goal.x", goal["x"]), _number(source, "goal.y", goal["y"]))
    robot_radius = _number(source, "robot_radius", raw.get("robot_radius", 0.35), nonnegative=True)
    max_sim_time = _number(source, "max_sim_time", raw.get("max_sim_time", 60.0), positive=True)

    entries = raw.get("obstacles") or []
    if not isinstance(entries, list):
        raise ScenarioError(f"{source}: obstacles must be a list, got {entries!r}")
    obstacles = []
    for k, entry in enumerate(entries):
        field = f"obstacles[{k}]"
        entry = _mapping(source, field, entry, ["center", "radius", "sensing_radius"])
        center = entry["center"]
        if not isinstance(center, (list, tuple)) or len(center) != 2:
            raise ScenarioError(f"{source}: {field}.center must be [x, y], got {center!r}")
        cx = _number(source, f"{field}.center[0]", center[0])
        cy = _number(source, f"{field}.center[1]", center[1])
        radius = _number(source, f"{field}.radius", entry["radius"], positive=True)
        sensing = _number(source, f"{field}.sensing_radius", entry["sensing_radius"], positive=True)
        if sensing <= radius:
            raise ScenarioError(f"{source}: {field}.sensing_radius must be larger than radius "
                                f"{radius}, got {sensing}")
        obstacles.append(CircularObstacle(center=(cx, cy), radius=radius, sensing_radius=sensing))

    for k, o in enumerate(obstacles):
        for label, (px, py) in (("start", (start.x, start.y)), ("goal", goal)):
            if math.hypot(px - o.center[0], py - o.center[1]) <= o.radius + robot_radius:
                raise ScenarioError(f"{source}: {label} ({px}, {py}) lies inside obstacles[{k}] "
                                    f"inflated by robot_radius {robot_radius}")
    try:
        faults = fault_specs.parse_faults(raw.get("faults"))
    except ValueError as exc:
        raise ScenarioError(f"{source}: {exc}") from exc
    max_speed = raw.get("max_speed")
    if max_speed is not None:
        try:
            max_speed = robot.check_trot_speed("max_speed", max_speed)
        except ValueError as exc:
            raise ScenarioError(f"{source}: {exc}") from None
    perception = raw.get("perception", "map")
    if perception not in PERCEPTIONS:
        raise ScenarioError(f"{source}: perception must be one of {list(PERCEPTIONS)}, got {perception!r}")
    return Scenario(name=name, start=start, goal=goal, obstacles=tuple(obstacles),
                    robot_radius=robot_radius, max_sim_time=max_sim_time, source=source,
                    description=str(raw.get("description", "")), faults=faults, perception=perception,
                    max_speed=max_speed)


def scenario_problem(value: str) -> str | None:
    """Why a parameter naming a scenario (name or path; "" = none) cannot be used, or None."""
    if not value:
        return None
    try:
        load_scenario(value)
    except (ScenarioError, OSError) as exc:
        return str(exc)
    return None
