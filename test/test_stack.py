"""The whole stack end to end: the paper's quadruped experiments, separate processes, a new goal."""

import json
import os
import subprocess
import sys

import pytest

from legged_density_planner.bag import bag_topics, read_bag
from legged_density_planner.bringup import RunOptions, run_scenario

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


def _fifo_permitted() -> bool:
    probe = "import os; os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))"
    return subprocess.run([sys.executable, "-c", probe], capture_output=True).returncode == 0


def test_realtime_processes_walk_the_paper_scenario_to_the_goal(tmp_path, monkeypatch):
    """Issue 6's goal: one process per node against the wall clock (250 Hz loop, the
    bridge, WBC and NMPC SCHED_FIFO) and a stable walk to the goal."""
    if not _fifo_permitted():
        pytest.skip("SCHED_FIFO is not permitted here (needs root, CAP_SYS_NICE or RLIMIT_RTPRIO); "
                    "at normal priority a realtime run on 2 cores falls (benchmarks/bench_stack.py)")
    monkeypatch.setenv("ROS_DOMAIN_ID", str(170 + os.getpid() % 50))
    summary = run_scenario(RunOptions(scenario="paper_two_obstacles", out=tmp_path, mode="realtime",
                                      processes=True, quiet=True))
    assert summary["scheduling"]["bridge"] == "fifo 30" and summary["scheduling"]["nmpc"] == "fifo 20"
    assert summary["scheduling"]["planner"] == "nice 10"
    _check_safe_arrival(summary)
    assert summary["min_clearance_m"] > 0.2
    assert summary["command_timeouts"] == 0          # the WBC never left the bridge without a command
    assert summary["tracking_rms_m"] < 0.15


def test_a_new_goal_redirects_the_robot(tmp_path):
    summary = run_scenario(RunOptions(scenario="open_field", out=tmp_path, quiet=True,
                                      goal_changes=[(4.0, (1.5, 2.0))]))
    assert summary["goal"] == [1.5, 2.0]
    _check_safe_arrival(summary)
