"""Declaring node parameters with descriptors and ranges, and refusing bad values.

A parameter is described once (name, default, description, range or choices,
extra check) in its node's ``SPECS``; the default there is the real one (the node
needs no file), and ``config/<node>.yaml`` repeats the same values as a
``--params-file`` for ``ros2 run`` (test_params checks both agree).
:func:`declare` declares it with a ParameterDescriptor, and
:func:`install_validator` refuses run-time changes that break a rule with a
reason naming the parameter and the value. rclpy itself enforces the numeric
ranges (also for ``--ros-args -p`` overrides at start-up).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable

from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)

from legged_density_planner.common.lidar import LidarSpec
from legged_density_planner.common.validation import number_in_range


@dataclass(frozen=True)
class Spec:
    name: str
    default: Any
    description: str
    low: float | None = None
    high: float | None = None
    choices: tuple | None = None
    check: Callable[[Any], str | None] | None = None  # returns an error text or None
    read_only: bool = False

    def descriptor(self) -> ParameterDescriptor:
        text = self.description
        if self.choices:
            text += f" (one of: {', '.join(map(str, self.choices))})"
        d = ParameterDescriptor(description=text, read_only=self.read_only)
        if self.low is not None and isinstance(self.default, float):
            d.floating_point_range = [FloatingPointRange(from_value=float(self.low),
                                                         to_value=float(self.high), step=0.0)]
        elif self.low is not None and isinstance(self.default, int) and not isinstance(self.default, bool):
            d.integer_range = [IntegerRange(from_value=int(self.low), to_value=int(self.high), step=1)]
        return d

    def problem(self, value) -> str | None:
        """Why ``value`` is not acceptable, or None."""
        if self.choices is not None and value not in self.choices:
            return f"parameter '{self.name}' must be one of {list(self.choices)}, got {value!r}"
        if self.low is not None and isinstance(value, (int, float)):
            try:
                number_in_range(f"parameter '{self.name}'", value, self.low, self.high)
            except ValueError as exc:
                return str(exc)
        if self.check is not None:
            error = self.check(value)
            if error:
                return f"parameter '{self.name}': {error}, got {value!r}"
        return None


class ParameterError(ValueError):
    """A parameter value refused at start-up."""


def declare(node, specs) -> dict[str, Any]:
    """Declare every spec on ``node``; return {name: value}. Raises ParameterError on a bad value."""
    values = {}
    for spec in specs:
        value = node.declare_parameter(spec.name, spec.default, spec.descriptor()).value
        error = spec.problem(value)
        if error:
            raise ParameterError(error)
        values[spec.name] = value
    return values


def install_validator(node, specs, on_change: Callable[[dict], str | None] | None = None):
    """Refuse run-time changes that break a spec; ``on_change`` may refuse too (returns a reason)."""
    by_name = {s.name: s for s in specs}

    def callback(parameters) -> SetParametersResult:
        for p in parameters:
            spec = by_name.get(p.name)
            if spec is None:
                continue
            error = spec.problem(p.value)
            if error:
                node.get_logger().error(f"refused: {error}")
                return SetParametersResult(successful=False, reason=error)
        if on_change is not None:
            error = on_change({p.name: p.value for p in parameters})
            if error:
                node.get_logger().error(f"refused: {error}")
                return SetParametersResult(successful=False, reason=error)
        return SetParametersResult(successful=True)

    node.add_on_set_parameters_callback(callback)
    return callback


def config_dir():
    """config/ in the source tree, or in the installed share folder."""
    from pathlib import Path

    here = Path(__file__).resolve().parents[2] / "config"
    if (here / "bridge.yaml").is_file():
        return here
    from ament_index_python.packages import get_package_share_directory

    return Path(get_package_share_directory("legged_density_planner")) / "config"


def config_defaults(filename: str, node_name: str) -> dict[str, Any]:
    """The ``ros__parameters`` of ``node_name`` in ``config/<filename>`` (the ``--params-file``
    of ``ros2 run``; the same values as the node's spec defaults)."""
    import yaml

    path = config_dir() / filename
    with open(path, encoding="utf-8") as f:
        data = yaml.safe_load(f)
    try:
        return dict(data[node_name]["ros__parameters"])
    except (KeyError, TypeError) as exc:
        raise ParameterError(f"{path}: no {node_name}.ros__parameters section") from exc


def sim_time_by_default(node_kwargs: dict) -> dict:
    """Node kwargs with ``use_sim_time`` true unless the caller set it: every stage of the
    stack runs on the bridge's /clock (lockstep and realtime alike). Also without Jazzy's
    type-description service unless the caller's overrides ask for it
    (``start_type_description_service``; a params file cannot, since constructor overrides
    win): the stack's messages are standard ones every reader has, and in a lockstep process
    each service is in every executor pass's wait set (README "Status")."""
    from rclpy.parameter import Parameter

    overrides = list(node_kwargs.get("parameter_overrides") or [])
    for name, value in (("use_sim_time", True), ("start_type_description_service", False)):
        if not any(p.name == name for p in overrides):
            overrides.append(Parameter(name, value=value))
    return dict(node_kwargs, parameter_overrides=overrides)


def vector3_problem(value) -> str | None:
    """Why ``value`` is not 3 finite numbers of at most 100 in size, or None (a Spec check)."""
    if len(value) != 3 or not all(math.isfinite(v) and abs(v) <= 100.0 for v in value):
        return f"needs 3 finite values of at most 100 in size, got {list(value)}"
    return None


def angles3_problem(value) -> str | None:
    """Why ``value`` is not 3 finite angles of at most 2 pi in size, or None (a Spec check)."""
    if len(value) != 3 or not all(math.isfinite(v) and abs(v) <= 2 * math.pi for v in value):
        return f"needs 3 finite angles of at most 2 pi in size (roll, pitch, yaw), got {list(value)}"
    return None


def lidar_specs() -> list[Spec]:
    """The trunk lidar's parameters (read-only; defaults ``common.lidar.LidarSpec``'s, a Hokuyo
    UTM-30LX's), one list for the node that simulates it (the bridge) and the one that reads it
    (the obstacle mapper), so both describe the same sensor. ``LidarSpec.from_values`` reads them."""
    d = LidarSpec()
    return [
        Spec("lidar_rate", d.rate, "lidar scans per sim second (at most one per control tick)", 0.1, 1000.0,
             read_only=True),
        Spec("lidar_fov_deg", d.fov_deg, "lidar field of view, deg, centred on its x axis", 1.0, 360.0,
             read_only=True),
        Spec("lidar_beams", d.beams, "lidar beams per scan (evenly over the field of view, ends included)",
             2, 100000, read_only=True),
        Spec("lidar_range_min", d.range_min, "lidar minimum range, m (a closer hit reads -inf)", 0.001, 10.0,
             read_only=True),
        Spec("lidar_range_max", d.range_max, "lidar maximum range, m (no hit within it reads +inf); "
             "> lidar_range_min", 0.1, 1000.0, read_only=True),
        Spec("lidar_noise_near", d.noise_near, "lidar range white noise (1 sigma) up to lidar_noise_split, m",
             0.0, 1.0, read_only=True),
        Spec("lidar_noise_far", d.noise_far, "lidar range white noise (1 sigma) beyond lidar_noise_split, m",
             0.0, 1.0, read_only=True),
        Spec("lidar_noise_split", d.noise_split, "lidar range at which the noise goes from near to far, m",
             0.01, 1000.0, read_only=True),
        Spec("lidar_accuracy", d.accuracy, "lidar systematic accuracy bound, m (not drawn: the obstacle "
             "mapper inflates what it maps by it)", 0.0, 1.0, read_only=True),
        Spec("lidar_mount_xyz", [float(v) for v in d.mount_xyz], "lidar position on the base, m "
             "(x, y, z in the base frame; base -> lidar on /tf_static)", check=vector3_problem, read_only=True),
        Spec("lidar_mount_rpy", [float(v) for v in d.mount_rpy], "lidar orientation on the base, rad "
             "(roll, pitch, yaw)", check=angles3_problem, read_only=True),
    ]
