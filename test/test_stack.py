"""The whole stack end to end: the paper's quadruped experiments, separate processes, a new goal."""

import json
import os

import pytest

from legged_density_planner.stack.bag import bag_topics, read_bag
from legged_density_planner.stack.bringup import RunOptions, run_scenario
from ros_helpers import fifo_permitted

pytestmark = pytest.mark.slow


def _check_safe_arrival(summary):
    assert summary["reached_goal"], summary
    assert summary["final_distance_m"] <= 0.25
    assert not summary["fell"]
    assert summary["obstacle_contacts"] == 0
    assert summary["clipped_steps"] == 0


@pytest.mark.parametrize("scenario", ["paper_single_obstacle", "paper_two_obstacles"])
def test_paper_scenarios_in_lockstep(scenario, tmp_path):
    summary = run_scenario(RunOptions(scenario=scenario, out=tmp_path, quiet=True))
    _check_safe_arrival(summary)
    assert summary["min_clearance_m"] > 0.2
    assert summary["tracking_rms_m"] < 0.15
    for key in ("planner_ms", "mpc_ms", "wbc_ms"):
        assert set(summary["timings"][key]) == {"median", "p95", "max"}
    # the outputs: summary, a rosbag2 readable with rosbags' AnyReader, the plots
    assert json.loads((tmp_path / "summary.json").read_text())["reached_goal"]
    recorded = bag_topics(tmp_path / "bag")
    for topic in ("/odom", "/joint_command", "/mpc/solution", "/plan", "/body_reference", "/clock"):
        assert recorded[topic][1] > 0, topic
    for name in ("density_path.png", "trajectory.png", "grf.png"):
        assert (tmp_path / name).stat().st_size > 10_000


def test_separate_processes_reach_the_goal(tmp_path, monkeypatch):
    monkeypatch.setenv("ROS_DOMAIN_ID", str(120 + os.getpid() % 50))
    summary = run_scenario(RunOptions(scenario="open_field", out=tmp_path, processes=True, quiet=True))
    _check_safe_arrival(summary)
    for name in ("planner", "body_planner", "nmpc", "wbc", "bridge", "recorder"):
        assert (tmp_path / "logs" / f"{name}.log").exists()
    assert summary["timings"]["mpc_ms"]["median"] is not None        # read from /mpc/status
    # the bag, written by the recorder node process, holds the run (finished on its SIGINT)
    recorded = bag_topics(tmp_path / "bag")
    for topic in ("/odom", "/joint_command", "/mpc/solution", "/plan", "/clock"):
        assert recorded[topic][1] > 0, topic
    # lockstep: every tick, from t = 0 on (the bridge's clock waited until the recorder was matched)
    odom_times = [t for t, _ in read_bag(tmp_path / "bag", ["/odom"], decode="raw")["/odom"]]
    assert odom_times[0] == 0 and len(odom_times) >= 0.99 * summary["sim_time_s"] * 500
    assert set(summary["cpu_s_per_sim_s"]) == {"supervisor", "recorder", "planner", "body_planner", "nmpc",
                                               "wbc", "bridge"}


def test_realtime_processes_follow_the_wall_clock_with_the_control_loop_at_fifo(tmp_path, monkeypatch):
    """Realtime, one process per node (SCHED_FIFO by default): the bridge steps against the wall clock
    (never ahead of it), the control loop switches to SCHED_FIFO once its nodes are up and
    the planners stay niced, the Go1 gets commands and the run ends cleanly. Whether it
    then walks to the goal depends on what the shared VM's host leaves of 2 cores in that
    minute, so that is measured by benchmarks/bench_stack.py, not asserted here."""
    if not fifo_permitted():
        pytest.skip("SCHED_FIFO is not permitted here (needs root, CAP_SYS_NICE or RLIMIT_RTPRIO)")
    monkeypatch.setenv("ROS_DOMAIN_ID", str(170 + os.getpid() % 50))
    summary = run_scenario(RunOptions(scenario="paper_two_obstacles", out=tmp_path, mode="realtime",
                                      processes=True, max_sim_time=4.0, quiet=True))
    assert summary["stop_reason"] in ("max_sim_time", "fell"), summary["stop_reason"]
    assert summary["scheduling"] == {"recorder": "nice 10", "planner": "nice 10", "body_planner": "nice 10",
                                     "nmpc": "fifo 20", "wbc": "fifo 30", "bridge": "fifo 30"}
    assert 0.0 < summary["realtime_factor"] <= 1.05          # the bridge never runs ahead of the wall clock
    commands = read_bag(tmp_path / "bag", ["/joint_command"], decode="raw")["/joint_command"]
    assert len(commands) > 0.5 * summary["sim_time_s"] * 250      # the WBC answered (a best-effort bag)
    for name in ("bridge", "wbc", "nmpc"):
        assert "SCHED_FIFO" in (tmp_path / "logs" / f"{name}.log").read_text()


def test_a_new_goal_redirects_the_robot(tmp_path):
    summary = run_scenario(RunOptions(scenario="open_field", out=tmp_path, quiet=True,
                                      goal_changes=[(4.0, (1.5, 2.0))]))
    assert summary["goal"] == [1.5, 2.0]
    _check_safe_arrival(summary)
