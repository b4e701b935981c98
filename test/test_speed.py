"""The walk's speed as a user asks for it: the trot's bounds, the scenario key ``max_speed``,
``legged-nav run --max-speed`` and the speed a run reached (``max_base_speed_m_s``)."""

import math

import numpy as np
import pytest

from legged_density_planner.common import robot
from legged_density_planner.common.scenario import ScenarioError, parse_scenario
from legged_density_planner.stack import cli, report
from legged_density_planner.stack.bringup import RunOptions, node_parameters

WORLD = {"name": "w", "start": {"x": 0.0, "y": 0.0}, "goal": {"x": 3.0, "y": 0.0}}


def test_the_trots_bounds_name_the_field_the_value_and_the_bound():
    assert robot.check_trot_speed("max_speed", 1.0) == 1.0
    with pytest.raises(ValueError, match=r"max_speed 1\.3 m/s is above what the trot supports: at most 1 m/s"):
        robot.check_trot_speed("max_speed", 1.3)
    for bad in (0.0, -0.5, float("nan"), float("inf"), True, "1"):
        with pytest.raises(ValueError, match=r"max_speed must be a finite number > 0"):
            robot.check_trot_speed("max_speed", bad)


def test_a_scenarios_max_speed_is_read_checked_and_given_to_the_body_planner(tmp_path):
    world = parse_scenario(dict(WORLD, max_speed=0.8), "w.yaml")
    assert world.max_speed == 0.8 and parse_scenario(WORLD, "w.yaml").max_speed is None
    with pytest.raises(ScenarioError, match=r"w\.yaml: max_speed 2 m/s is above what the trot supports"):
        parse_scenario(dict(WORLD, max_speed=2.0), "w.yaml")
    with pytest.raises(ScenarioError, match=r"w\.yaml: max_speed must be a finite number > 0, got 'fast'"):
        parse_scenario(dict(WORLD, max_speed="fast"), "w.yaml")
    # the run's --max-speed over the scenario's, the scenario's over the body planner's default
    assert node_parameters(RunOptions("w", tmp_path), world, "")["body_planner"]["max_speed"] == 0.8
    assert node_parameters(RunOptions("w", tmp_path, max_speed=1.0), world, "")["body_planner"]["max_speed"] == 1.0
    assert "max_speed" not in node_parameters(RunOptions("w", tmp_path), parse_scenario(WORLD), "")["body_planner"]
    # and it goes into the bag's world (a report of the bag reads it back)
    assert parse_scenario(report.scenario_to_dict(world)).max_speed == 0.8


def test_a_run_refuses_a_speed_the_trot_cannot_walk(tmp_path, capsys):
    with pytest.raises(ValueError, match=r"max_speed 1\.5 m/s is above what the trot supports: at most 1 m/s"):
        RunOptions("open_field", tmp_path, max_speed=1.5)
    assert cli.main(["run", "open_field", "--out", str(tmp_path), "--max-speed", "1.5"]) == 2
    err = capsys.readouterr().err
    assert "max_speed 1.5 m/s is above what the trot supports: at most 1 m/s" in err and "Traceback" not in err


def test_the_speed_reached_is_over_a_trot_cycle():
    """A base at 1 m/s whose speed swings +-0.3 m/s within each 0.48 s stride (a trot) reached
    1 m/s over a cycle, not its instantaneous 1.3; 0.4 s of samples is too short to say."""
    t = np.arange(0.0, 6.0, 0.002)
    x = t - 0.3 * 0.48 / (2 * math.pi) * np.cos(2 * math.pi * t / 0.48)      # dx/dt = 1 + 0.3 sin
    speed = report.max_window_speed(t, np.column_stack([x, np.zeros_like(t)]), window=0.48)
    assert speed == pytest.approx(1.0, abs=0.01)
    assert report.max_window_speed(t[:200], np.zeros((200, 2))) is None
    still = report.max_window_speed(t, np.column_stack([np.full_like(t, 2.0), np.ones_like(t)]))
    assert still == 0.0
    live = report.WindowSpeed(0.48)            # the live supervisor's: one window of samples kept
    for ti, xi in zip(t, x):
        live.add(float(ti), float(xi), 0.0)
        assert len(live.samples) <= 0.48 / 0.002 + 2
    assert live.max == speed


def test_a_nodes_parameter_is_set_for_a_run_and_checked(tmp_path, capsys):
    """`legged-nav run --param NODE.NAME=VALUE` (e.g. the NMPC at 100 Hz): read as YAML, typed
    and range-checked against the node's spec; every refusal names the node, the parameter and
    the value, and the CLI exits 2."""
    from legged_density_planner.stack.bringup import parse_parameter

    assert parse_parameter("nmpc.update_period=0.01") == ("nmpc", "update_period", 0.01)
    assert parse_parameter("body_planner.max_speed=1") == ("body_planner", "max_speed", 1.0)   # int -> float
    assert parse_parameter("nmpc.gait=trot") == ("nmpc", "gait", "trot")
    for text, words in [("nmpc.update_period", "needs NODE.NAME=VALUE"),
                        ("robot.x=1", "node must be one of"),
                        ("nmpc.bogus=1", "nmpc has no parameter 'bogus'"),
                        ("nmpc.nodes=1.5", "must be an integer (default 17), got '1.5'"),
                        ("nmpc.update_period=fast", "must be a number (default 0.0), got 'fast'"),
                        ("nmpc.update_period=0.5", "'update_period' must be in [0.0, 0.1], got 0.5"),
                        ("nmpc.gait=gallop", "'gait' must be one of")]:
        with pytest.raises(ValueError) as info:
            parse_parameter(text)
        assert words in str(info.value), (text, str(info.value))
    assert cli.main(["run", "open_field", "--out", str(tmp_path), "--param", "nmpc.nodes=1.5"]) == 2
    err = capsys.readouterr().err
    assert "--param nmpc.nodes: must be an integer" in err and "Traceback" not in err
    # in range but longer than a node: refused by the node, naming it
    assert cli.main(["run", "open_field", "--out", str(tmp_path / "b"), "--param", "nmpc.update_period=0.05",
                     "--no-bag"]) == 2
    err = capsys.readouterr().err
    assert "update_period must be 0 (dt) or in [0.001, dt = 0.03] s, got 0.05" in err and "Traceback" not in err
