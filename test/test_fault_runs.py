"""Faults injected into whole runs (README "Faults"): what a user should expect of each, in lockstep."""

import os

import numpy as np
import pytest

from legged_density_planner.common import robot, scenario as scenarios
from legged_density_planner.ros import layout, topics
from legged_density_planner.stack import bag, report
from legged_density_planner.stack.bringup import RunOptions, run_scenario

pytestmark = pytest.mark.slow

WALK = """
name: fault_walk
description: A 3 m walk on an open floor, with faults (tests).
start: {x: 0.0, y: 0.0, yaw: 0.0}
goal: {x: 3.0, y: 0.0}
obstacles: []
robot_radius: 0.35
max_sim_time: 25.0
faults:
"""


def _world(tmp_path, faults: str, goal_x: float = 3.0, max_speed: float | None = None) -> str:
    path = tmp_path / "fault_walk.yaml"
    text = WALK.replace("goal: {x: 3.0,", f"goal: {{x: {goal_x},")
    if max_speed is not None:
        text = text.replace("faults:\n", f"max_speed: {max_speed}\nfaults:\n")
    path.write_text(text + faults)
    return str(path)


def _fault_times(summary) -> dict:
    """(action, node) -> the sim time each applied fault landed at (a thaw: its last one)."""
    return {(f["action"], f.get("node")): f["at_sim_time_s"] for f in summary["faults"]}


def _max_speed(truth, t0: float, t1: float, window: float = 0.2) -> float:
    """The largest planar speed of the base over ``window`` s steps between t0 and t1 (m/s)."""
    ts = np.arange(t0, t1 - window + 1e-9, 0.02)
    x, y = np.interp(ts, truth.t, truth.x), np.interp(ts, truth.t, truth.y)
    x1, y1 = np.interp(ts + window, truth.t, truth.x), np.interp(ts + window, truth.t, truth.y)
    return float(np.max(np.hypot(x1 - x, y1 - y)) / window)


def _arrived(summary):
    assert summary["reached_goal"], summary
    assert not summary["fell"] and summary["final_distance_m"] <= 0.25


# Sim: to the 4.5 m goal at max_speed 1 m/s (about 9 s; full speed from about 3 s to 5 s),
# since surviving the shove at 3.5 s means arriving.
def test_a_shove_at_one_metre_per_second_and_drops_on_odom_are_survived(tmp_path):
    """60 N sideways for 0.1 s at t = 3.5 s while trotting at 1 m/s, 5 % of /odom lost on its way
    to both planners (the state topic that crosses nodes in the composed loop): the goal is reached."""
    world = _world(tmp_path, "  - {type: shove, t: 3.5, duration: 0.1, force: [0, 60, 0]}\n"
                             "  - {type: drop, topic: /odom, fraction: 0.05, seed: 1}\n", goal_x=4.5, max_speed=1.0)
    summary = run_scenario(RunOptions(scenario=world, out=tmp_path / "run", quiet=True, plots=False))
    _arrived(summary)
    assert summary["max_speed_m_s"] == 1.0 and summary["max_base_speed_m_s"] > 0.9, summary["max_base_speed_m_s"]
    (on, t_on), (off, t_off) = [(f["action"], f["at_sim_time_s"]) for f in summary["faults"]]
    assert (on, off) == ("shove_on", "shove_off") and 3.5 <= t_on < 3.55 and t_off - t_on == pytest.approx(0.1, abs=0.03)
    drops = summary["topic_faults"]["/odom"]
    assert drops["readers_in_this_process"] == 2 and drops["dropped"] > 0
    assert drops["dropped"] / (drops["dropped"] + drops["passed"]) < 0.15     # about 5 % of a few hundred takes
    truth = bag.base_trajectory(tmp_path / "run" / "bag", topics.GROUND_TRUTH_ODOM)
    speed_at_shove = _max_speed(truth, 3.0, 3.5, window=0.48)
    assert speed_at_shove > 0.9, speed_at_shove                      # it was shoved at speed
    during = (truth.t >= 3.5) & (truth.t <= 4.5)
    pushed = np.max(np.abs(truth.y[during] - truth.y[np.searchsorted(truth.t, 3.5)]))
    assert pushed > 0.02, pushed         # the shove moved the robot
    assert summary["min_base_height_m"] > 0.2, summary["min_base_height_m"]
    print(f"shove at {speed_at_shove:.2f} m/s: lateral displacement {pushed:.3f} m; min base height "
          f"{summary['min_base_height_m']} m; final distance {summary['final_distance_m']} m; /odom drops {drops}")


# Sim: to the 2.2 m goal (about 9 s); the kill at 2 s and the restart at 4 s leave 1 s to settle
# and 1 s standing still, then the walk on (1.4 m).
def test_nmpc_killed_stands_and_restarted_walks_on_to_the_goal(tmp_path, monkeypatch):
    """--processes, lockstep. A 200 ms freeze of each process on the way (no fall: the clock waits
    for a frozen node). The NMPC process killed at t = 2 s while trotting: the control loop gives
    its update up (mpc_lost_after lockstep timeouts) and the WBC holds the safe stand: on four
    feet at once and at the stand height, the trunk rocking back a few cm before it is still;
    restarted at t = 4 s, it answers again and the walk goes on to the goal."""
    monkeypatch.setenv("ROS_DOMAIN_ID", str(170 + os.getpid() % 50))
    world = _world(tmp_path, "\n".join("  - " + f for f in (
        "{type: freeze, node: nmpc, t: 0.8, duration: 0.2}", "{type: freeze, node: planner, t: 1.1, duration: 0.2}",
        "{type: freeze, node: body_planner, t: 1.4, duration: 0.2}",
        "{type: kill, node: nmpc, t: 2.0}", "{type: restart, node: nmpc, t: 4.0}",
        "{type: freeze, node: control_loop, t: 5.5, duration: 0.2}")) + "\n", goal_x=2.2)
    summary = run_scenario(RunOptions(scenario=world, out=tmp_path / "run", processes=True, quiet=True,
                                      max_sim_time=40.0, plots=False))
    _arrived(summary)
    assert summary["min_base_height_m"] > 0.2
    applied = [(f["action"], f.get("node"), f["at_sim_time_s"]) for f in summary["faults"]]
    assert [a[:2] for a in applied if a[0] != "thaw"] == [
        ("freeze", "nmpc"), ("freeze", "planner"), ("freeze", "body_planner"), ("kill", "nmpc"),
        ("restart", "nmpc"), ("freeze", "control_loop")]
    assert sum(a[0] == "thaw" for a in applied) == 4
    at = _fault_times(summary)
    t_kill, t_restart = at[("kill", "nmpc")], at[("restart", "nmpc")]
    assert 2.0 <= t_kill < 2.1 and 4.0 <= t_restart < 4.1
    bag_dir = tmp_path / "run" / "bag"
    truth = bag.base_trajectory(bag_dir, topics.GROUND_TRUTH_ODOM)
    feet = bag.foot_forces(bag_dir)
    nominal, _ = robot.nominal_stand()
    stood = (truth.t >= t_kill + 0.3) & (truth.t < t_restart)
    assert np.all(np.abs(truth.z[stood] - nominal) < 0.05)          # at the stand height from 0.3 s after the kill
    i_stood = np.searchsorted(truth.t, t_kill + 0.3)
    drift = np.max(np.hypot(truth.x[stood] - truth.x[i_stood], truth.y[stood] - truth.y[i_stood]))
    assert drift < 0.15                                             # where it stopped (the trunk rocks a few cm)
    # on four feet (a foot unloads for a tick or two) from 0.5 s after the kill: the loop steps on
    # the last MPC output until mpc_lost_after (2) due updates have timed out, up to about 0.09 s
    # of sim time, so a swing can lift off just before the safe stand; its joint PD then takes
    # about 0.3 s to put that foot down (a kill at a touchdown: all four down at +0.344 s); with
    # the safe stand's old damping (stand_kd 1) the rocking trunk lifted a foot now and then
    # up to +1 s, and CI once failed here (README "Faults")
    on_floor = (feet.t >= t_kill + 0.5) & (feet.t < t_restart)
    assert feet.contact[on_floor].all(axis=1).mean() > 0.97
    settled = (feet.t >= t_kill + 1.0) & (feet.t < t_restart)
    assert feet.contact[settled].all()
    speed = _max_speed(truth, t_kill + 1.0, t_restart)
    assert speed < 0.1                                              # and still once the rocking has settled
    rocking = _max_speed(truth, t_kill + 0.3, t_kill + 1.0)
    assert truth.x[-1] - truth.x[np.searchsorted(truth.t, t_restart)] > 1.0   # and walked on
    # the restarted NMPC stood until the loop followed it (runner.STEADY_UPDATES) before it trotted:
    # a trot begun at its first update had left the schedule mid-trot under a standing robot
    # (predicted tilts of 0.64 rad within six nodes, 40 rad over the horizon, a fall in CI)
    solutions = [layout.mpc_output(m)[0] for _, m in bag.read_bag(bag_dir, ["/" + topics.MPC_SOLUTION])
                 ["/" + topics.MPC_SOLUTION]]
    after = [out for out in solutions if out.t0 >= t_restart]
    assert after, (f"no /mpc/solution from the restart at {t_restart} s on in the bag (the last at "
                   f"{solutions[-1].t0 if solutions else None} s): the recorder did not hear the restarted NMPC")
    tilt = max(np.abs(out.states[:6, 3:5]).max() for out in after)
    assert tilt < 0.3, tilt
    print(f"NMPC kill at {t_kill} s: from +0.3 s height error {np.max(np.abs(truth.z[stood] - nominal)):.3f} m, "
          f"drift {drift:.3f} m, max speed {rocking:.3f} m/s until +1 s and {speed:.3f} m/s after; "
          f"four feet {feet.contact[on_floor].all(axis=1).mean():.3f} of the samples; restart at {t_restart} s; "
          f"final distance {summary['final_distance_m']} m; min base height {summary['min_base_height_m']} m; "
          f"predicted tilt within six nodes after the restart at most {tilt:.3f} rad")


def _distance_to_path(x, y, points) -> float:
    p = np.asarray(points, float)
    a, b = p[:-1], p[1:]
    ab = b - a
    u = np.clip(np.einsum("ij,ij->i", np.array([x, y]) - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-12),
                0.0, 1.0)
    return float(np.min(np.hypot(*(a + u[:, None] * ab - np.array([x, y])).T)))


# Sim 4.6 s: the planner killed at 2 s while walking, stopped by 4.5 s.
def test_planner_killed_stops_on_its_last_plan(tmp_path, monkeypatch):
    """--processes, lockstep. The planner killed at t = 2 s while walking: its plan goes stale
    and the body planner stops the robot on the last plan (plan_timeout, then a deceleration)."""
    monkeypatch.setenv("ROS_DOMAIN_ID", str(220 + os.getpid() % 30))
    world = _world(tmp_path, "  - {type: kill, node: planner, t: 2.0}\n")
    summary = run_scenario(RunOptions(scenario=world, out=tmp_path / "run", processes=True,
                                      quiet=True, max_sim_time=4.6, plots=False))
    assert not summary["fell"], summary
    t_planner = _fault_times(summary)[("kill", "planner")]
    bag_dir = tmp_path / "run" / "bag"
    truth = bag.base_trajectory(bag_dir, topics.GROUND_TRUTH_ODOM)
    assert np.min(truth.z) > 0.2                                    # on its feet throughout
    plans = bag.planned_paths(bag_dir)
    assert summary["goals_sent"] >= 1 and summary["first_goal_sent_s"] < 0.5, summary
    # (once, in a loaded suite, the planner heard no goal before its kill: the bag then holds no
    # plan; the line says when the supervisor sent what)
    assert plans, (f"no plan in the bag: {summary['goals_sent']} goals sent from t = {summary['first_goal_sent_s']} s, "
                   f"the planner killed at {t_planner} s")
    t_plan, last_plan = plans[-1]
    assert t_plan <= t_planner + 0.05                               # no plan after the planner's kill
    i_stop = np.searchsorted(truth.t, t_planner + 2.5)
    speed = _max_speed(truth, t_planner + 2.5, truth.t[-1])
    assert speed < 0.1                                              # stopped ...
    off_path = _distance_to_path(truth.x[i_stop], truth.y[i_stop], last_plan)
    assert off_path < 0.1                                           # ... on its last plan
    assert truth.x[i_stop] > truth.x[np.searchsorted(truth.t, t_planner)]   # after walking some of it
    print(f"planner kill at {t_planner} s: max speed {speed:.3f} m/s from {t_planner + 2.5:.2f} s, {off_path:.3f} m "
          f"off its last plan at x = {truth.x[i_stop]:.2f} m (plan end {np.asarray(last_plan)[-1]})")


# Sim 3.4 s: freezes from 0.6 to 1.4 s while trotting, the WBC killed at 2 s, laid down by about 2.5 s.
def test_frozen_processes_are_survived_and_wbc_killed_is_damped_down(tmp_path, monkeypatch):
    """--processes --separate-wbc, lockstep: a 200 ms freeze of the bridge, the WBC and the
    estimator while trotting (no fall: the clock waits for a frozen node). The WBC process
    killed at t = 2 s: the bridge waits for its command (lockstep_timeout), free-runs, and
    after command_timeout its damping mode lowers the robot to the floor, upright: lying, not
    fallen."""
    monkeypatch.setenv("ROS_DOMAIN_ID", str(190 + os.getpid() % 30))
    world = _world(tmp_path, "\n".join("  - " + f for f in (
        "{type: freeze, node: bridge, t: 0.6, duration: 0.2}", "{type: freeze, node: wbc, t: 0.9, duration: 0.2}",
        "{type: freeze, node: estimator, t: 1.2, duration: 0.2}", "{type: kill, node: wbc, t: 2.0}")) + "\n")
    summary = run_scenario(RunOptions(scenario=world, out=tmp_path / "run", processes=True, separate_wbc=True,
                                      quiet=True, max_sim_time=3.4, plots=False))
    assert not summary["fell"], summary
    assert summary["damped_down"] and summary["command_timeouts"] >= 1
    rep = report.bag_metrics(tmp_path / "run" / "bag", scenarios.load_scenario(world))
    assert rep["fell"] is False and rep["command_timeouts"] >= 1   # the report from the bag rules the same
    applied = [(f["action"], f.get("node")) for f in summary["faults"]]
    assert [a for a in applied if a[0] != "thaw"] == [("freeze", "bridge"), ("freeze", "wbc"), ("freeze", "estimator"),
                                                     ("kill", "wbc")]
    assert sum(a[0] == "thaw" for a in applied) == 3
    t_wbc = _fault_times(summary)[("kill", "wbc")]
    truth = bag.base_trajectory(tmp_path / "run" / "bag", topics.GROUND_TRUTH_ODOM)
    assert np.min(truth.z[truth.t < t_wbc]) > 0.2                   # on its feet until the WBC's kill
    assert truth.x[np.searchsorted(truth.t, t_wbc)] > 0.1           # trotting through the freezes
    print(f"WBC kill at {t_wbc} s: base height {truth.z[-1]:.3f} m at {truth.t[-1]:.2f} s (lowest "
          f"{summary['min_base_height_m']} m), command timeouts {summary['command_timeouts']}")
