"""Each node's parameter specs carry the real defaults: config/<node>.yaml (the --params-file of
``ros2 run``) lists exactly the same parameters with the same values and types, every default
passes its own range, choices and check, and a node built without any config file declares them."""

from __future__ import annotations

import importlib
import math

import pytest
import yaml

rclpy = pytest.importorskip("rclpy")

from rclpy.node import Node  # noqa: E402

from legged_density_planner.ros import params  # noqa: E402

# (node module, its node class, config file, node name in that file)
NODES = {
    "planner": ("legged_density_planner.planning.planner_node", "DensityPlannerNode", "planner.yaml",
                "density_planner_node"),
    "body_planner": ("body_planner.body_planner_node", "BodyPlannerNode", "body_planner.yaml",
                     "body_planner"),
    "nmpc": ("centroidal_nmpc.nmpc_node", "CentroidalNmpcNode", "nmpc.yaml", "centroidal_nmpc"),
    "wbc": ("wbc_qp.wbc_node", "WbcNode", "wbc.yaml", "wbc"),
    "bridge": ("mujoco_bridge.bridge_node", "MujocoBridgeNode", "bridge.yaml", "mujoco_bridge"),
    "estimator": ("state_estimator.estimator_node", "StateEstimatorNode", "estimator.yaml", "state_estimator"),
    "mapper": ("obstacle_mapper.mapper_node", "ObstacleMapperNode", "obstacle_mapper.yaml", "obstacle_mapper"),
}


def _specs(node: str) -> list:
    return list(importlib.import_module(NODES[node][0]).SPECS)


def _yaml(node: str) -> dict:
    """The node's ros__parameters, read straight from the file (not through params)."""
    _, _, filename, name = NODES[node]
    with open(params.config_dir() / filename, encoding="utf-8") as f:
        return yaml.safe_load(f)[name]["ros__parameters"]


def _same(a, b) -> bool:
    """Equal in value and in type, element by element for lists (0 is not 0.0, 1 not True)."""
    if isinstance(a, list) or isinstance(b, list):
        return (isinstance(a, list) and isinstance(b, list) and len(a) == len(b)
                and all(_same(x, y) for x, y in zip(a, b)))
    return type(a) is type(b) and a == b


def test_same_compares_types():
    assert _same(0.5, 0.5) and _same([1.0, 2.0], [1.0, 2.0]) and _same("qp", "qp")
    assert not _same(1, 1.0) and not _same(1, True) and not _same([0.0], 0.0) and not _same([0.0], [0])


@pytest.mark.parametrize("node", NODES)
def test_yaml_lists_every_spec_with_its_default(node):
    specs = {s.name: s for s in _specs(node)}
    values = _yaml(node)
    assert len(specs) == len(_specs(node)), f"{node}: a parameter is specified twice"
    assert sorted(set(specs) - set(values)) == [], f"{node}: specs without a YAML entry"
    assert sorted(set(values) - set(specs)) == [], f"{node}: YAML entries without a spec"
    wrong = {name: (values[name], specs[name].default) for name in specs
             if not _same(values[name], specs[name].default)}
    assert wrong == {}, f"{node}: YAML value != spec default (yaml, spec): {wrong}"


@pytest.mark.parametrize("node", NODES)
def test_every_default_passes_its_own_rules(node):
    for spec in _specs(node):
        assert spec.problem(spec.default) is None, (node, spec.name, spec.default)
        if spec.low is not None:
            assert isinstance(spec.default, (int, float)) and not isinstance(spec.default, bool), spec.name
            assert type(spec.low) is type(spec.high), spec.name
        if spec.choices is not None:
            assert spec.default in spec.choices, spec.name


def test_problem_names_the_parameter_and_the_value():
    spec = params.Spec("rate", 2.0, "a rate", 0.1, 50.0)
    assert spec.problem(2.0) is None and spec.problem(0.1) is None and spec.problem(50.0) is None
    assert spec.problem(60.0) == "parameter 'rate' must be in [0.1, 50.0], got 60.0"
    assert "'rate'" in spec.problem(float("nan")) and "nan" in spec.problem(float("nan"))
    gait = params.Spec("gait", "stand", "gait", choices=("stand", "trot"))
    assert gait.problem("gallop") == "parameter 'gait' must be one of ['stand', 'trot'], got 'gallop'"


@pytest.mark.parametrize("node", NODES)
def test_a_node_built_without_config_files_declares_the_spec_defaults(node, ros_context, monkeypatch):
    def no_file(*args, **kwargs):
        raise AssertionError("a node read config/ at construction")

    monkeypatch.setattr(params, "config_defaults", no_file)
    monkeypatch.setattr(params, "config_dir", no_file)
    module, cls, _, _ = NODES[node]
    instance = getattr(importlib.import_module(module), cls)(context=ros_context)
    try:
        for spec in _specs(node):
            assert _same(instance.get_parameter(spec.name).value, spec.default), spec.name
    finally:
        instance.destroy_node()


@pytest.mark.parametrize("node", NODES)
def test_defaults_are_declarable_within_their_descriptors(node, ros_context):
    """rclpy accepts every default with its descriptor (type and range) on a bare node."""
    bare = Node(f"test_params_{node}", context=ros_context)
    try:
        values = params.declare(bare, _specs(node))
        assert all(_same(values[s.name], s.default) for s in _specs(node))
    finally:
        bare.destroy_node()


def _hostile_values(spec) -> list:
    """Values a run-time change of ``spec`` must refuse: the wrong type, and for a number NaN,
    +-inf, 1e300 and just past each end of its range; for choices an unknown one."""
    d = spec.default
    if isinstance(d, bool):
        return ["yes", 1.5]
    if isinstance(d, (int, float)):
        values = ["fast", [1.0, 2.0]]
        if isinstance(d, float):
            values += [math.nan, math.inf, -math.inf, 1e300]
        if spec.low is not None:
            step = 1 if isinstance(d, int) else max(abs(spec.high - spec.low) * 1e-3, 1e-9)
            values += [type(d)(spec.low - step), type(d)(spec.high + step)]
        return values
    if isinstance(d, str):
        return [3.0] + (["not_a_choice"] if spec.choices else [])
    if isinstance(d, list):
        return ["not a list"] + ([[math.nan] * max(len(d), 1)] if d and isinstance(d[0], float) else [])
    return []


@pytest.mark.parametrize("node", sorted(NODES))
def test_bad_parameter_values_at_run_time_are_refused_with_the_reason(node, ros_context):
    """Every parameter of every node, set at run time to a hostile value: refused, with a
    reason naming the parameter (or rclpy's type error), and the node keeps its value."""
    from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
    from rclpy.parameter import Parameter

    module, cls, _, _ = NODES[node]
    instance = getattr(importlib.import_module(module), cls)(context=ros_context)
    try:
        tried = refused = 0
        for spec in _specs(node):
            before = instance.get_parameter(spec.name).value
            for value in _hostile_values(spec):
                tried += 1
                try:
                    result = instance.set_parameters([Parameter(spec.name, value=value)])[0]
                except (InvalidParameterTypeException, InvalidParameterValueException, TypeError) as exc:
                    refused += 1
                    assert spec.name in str(exc) or "type" in str(exc).lower(), exc
                    continue
                assert not result.successful, f"{node}: {spec.name} = {value!r} was taken"
                assert result.reason, f"{node}: {spec.name} = {value!r} refused without a reason"
                refused += 1
                after = instance.get_parameter(spec.name).value
                assert after == before or (after != after and before != before), f"{spec.name} changed to {after!r}"
        assert refused == tried and tried > 0
    finally:
        instance.destroy_node()
