"""The whole stack end to end: the paper's experiments, repeatability, the process layouts,
realtime, a new goal."""

import json
import math
import os

import numpy as np
import pytest

from body_planner import core as body_core
from legged_density_planner.ros import topics
from legged_density_planner.stack import report
from legged_density_planner.stack.bag import bag_topics, read_bag, typestore as bag_typestore
from legged_density_planner.stack.bringup import RunOptions, run_scenario
from stack_helpers import SHORT_WALK

pytestmark = pytest.mark.slow



@pytest.fixture
def short_walk(tmp_path):
    path = tmp_path / "short_walk.yaml"
    path.write_text(SHORT_WALK)
    return str(path)


def _check_safe_arrival(summary):
    assert summary["reached_goal"], summary
    assert summary["final_distance_m"] <= 0.25
    assert not summary["fell"]
    assert summary["obstacle_contacts"] == 0
    assert summary["clipped_steps"] == 0
    assert summary["command_timeouts"] == 0


def _check_estimate(summary, bag_dir):
    """The state estimate the run walked on, against the truth (the live summary and the bag agree)."""
    est = summary["estimation"]
    # the supervisor polls the newest /odom and /ground_truth/odom: pairs at about its 50 Hz
    assert summary["state"] == "estimated" and est["samples"] > 0.4 * summary["sim_time_s"] * 100
    assert est["position_error_m"]["final"] < 0.10, est
    assert est["velocity_error_m_s"]["rms"] < 0.05, est
    assert est["height_error_m"]["rms"] < 0.01, est
    assert est["tilt_error_deg"]["rms"] < 0.5, est
    assert est["faults"] == 0
    from_bag = report.bag_estimation(read_bag(bag_dir, [topics.ODOM, topics.GROUND_TRUTH_ODOM]))
    assert from_bag["samples"] >= est["samples"]           # the bag has every message, the live run polls
    assert abs(from_bag["position_error_m"]["final"] - est["position_error_m"]["final"]) < 0.01
    assert abs(from_bag["velocity_error_m_s"]["rms"] - est["velocity_error_m_s"]["rms"]) < 0.01


# One lockstep run of each of the paper's two worlds and the cluttered one, on the state
# estimate (the default), at the trot's top speed (max_speed 1 m/s; the default is 0.5: the
# short walks and the fault runs walk at it), made once (conftest.closed_loop) and looked at by
# the tests below; its xdist_group keeps them on one worker. Sim time: to the goal (the
# scenario's max_sim_time bounds it), since reaching it safely is what is asserted.
PAPER_WORLDS = [pytest.param(name, marks=pytest.mark.xdist_group(f"run:{name}"))
                for name in ("paper_single_obstacle", "paper_two_obstacles", "cluttered")]
PAPER_RUN = {"plots": True, "max_speed": 1.0}


@pytest.fixture(scope="module", params=PAPER_WORLDS)
def paper_run(request, closed_loop):
    return closed_loop(request.param, **PAPER_RUN)


def test_a_paper_world_is_reached_safely(paper_run):
    """Reached (judged on the truth), no fall, no contact, no clipped torque, clear of the discs."""
    summary = paper_run.summary
    _check_safe_arrival(summary)
    assert summary["layout"] == "composed"
    assert summary["min_clearance_m"] > 0.2
    assert summary["tracking_rms_m"] < 0.15
    assert summary["max_speed_m_s"] == 1.0 and 0.6 < summary["max_base_speed_m_s"] < 1.1, summary["max_base_speed_m_s"]


def test_a_paper_worlds_reference_keeps_room_to_turn_in_every_ring(paper_run):
    """The paper's rings (1 m wide once inflated) leave room for 1 m/s; cluttered's 0.6 m rings for
    0.74-0.78 m/s: the published reference stays within that while in them (+0.02 m/s: the cap is
    kept at the path's points, 2 cm apart)."""
    summary = paper_run.summary
    turn = summary["room_to_turn"]
    rows = read_bag(paper_run.bag, ["/planner/rings", "/body_reference"])
    rings = np.array(rows["/planner/rings"][-1][1].data).reshape(-1, 4)
    assert turn["rings"] == len(rings) > 0
    head_on = body_core.head_on_speed(rings, 0.6, 0.5)
    assert [r["ring"] for r in turn["tight_rings"]] == [k for k, v in enumerate(head_on) if v < 1.0 - 1e-6]
    if summary["scenario"] == "cluttered":
        assert len(turn["tight_rings"]) == 5 and turn["ring_limited_paths"] > 0
    else:
        assert turn["tight_rings"] == []
    pos = np.array([[m.points[0].transforms[0].translation.x, m.points[0].transforms[0].translation.y]
                    for _, m in rows["/body_reference"]])
    speed = np.array([math.hypot(m.points[0].velocities[0].linear.x, m.points[0].velocities[0].linear.y)
                      for _, m in rows["/body_reference"]])
    entered = 0
    for (cx, cy, r, s), v in zip(rings, head_on):
        d = np.hypot(pos[:, 0] - cx, pos[:, 1] - cy)
        inside = (d <= s) & (d > r)
        entered += int(inside.any())
        assert np.all(speed[inside] <= v + 0.02), (speed[inside].max(), v)
    assert entered > 0


def test_a_paper_world_is_walked_on_an_estimate_within_its_bounds(paper_run):
    _check_estimate(paper_run.summary, paper_run.bag)


def test_a_paper_run_reports_its_timings_and_cpu(paper_run):
    summary = paper_run.summary
    for key in ("planner_ms", "mpc_ms", "wbc_ms", "estimator_ms"):
        assert set(summary["timings"][key]) == {"median", "p95", "p99", "max"}
        t = summary["timings"][key]
        assert t["median"] <= t["p95"] <= t["p99"] <= t["max"]
    assert set(summary["compute_s_per_sim_s"]) == {"planner", "body_planner", "mpc", "wbc", "estimator", "physics"}
    assert summary["cpu_over_compute"] > 1.0      # the process did at least its stages' work
    nmpc = summary["nmpc"]                         # lockstep: no time budget (repeatable), nothing cut
    assert nmpc == {"rate_hz": pytest.approx(33.333), "horizon_s": pytest.approx(0.51), "nodes": 17,
                    "time_budget_s": 0.0, "updates": nmpc["updates"], "budget_exhausted": 0}
    assert nmpc["updates"] >= summary["sim_time_s"] / 0.03 - 2


def test_a_paper_run_writes_its_summary_bag_and_plots(paper_run):
    """The outputs: summary, a rosbag2 readable with rosbags' AnyReader, the plots."""
    summary, out = paper_run.summary, paper_run.out
    assert json.loads((out / "summary.json").read_text())["reached_goal"]
    recorded = bag_topics(paper_run.bag)
    for topic in ("/odom", "/joint_states", "/foot_contacts", "/joint_command", "/mpc/solution", "/plan",
                  "/body_reference", "/clock"):
        assert recorded[topic][1] > 0, topic
    # the state for the outside at publish_rate (100 Hz of sim time), from t = 0 on
    odom_times = [t for t, _ in read_bag(paper_run.bag, ["/odom"], decode="raw")["/odom"]]
    assert odom_times[0] == 0 and len(odom_times) >= 0.99 * summary["sim_time_s"] * 100
    for name in ("density_path.png", "trajectory.png", "grf.png"):
        assert (out / name).stat().st_size > 10_000
    assert summary["skipped_messages"] == []            # every message of the bag decoded for the plots


@pytest.mark.xdist_group("run:paper_two_obstacles")
def test_a_paper_runs_bag_holds_the_transforms_and_the_robot_model(closed_loop):
    """/tf, /tf_static, /robot_description decode with rosbags; odom -> base equals /odom at the
    same stamps; the feet through the published links (on the ground truth's base) are where
    MuJoCo's kinematics of the same state puts them (1 mm), and on the floor when in contact.
    One world (the transforms do not depend on it): the run of paper_run's paper_two_obstacles."""
    paper_run = closed_loop("paper_two_obstacles", **PAPER_RUN)
    import mujoco
    import pinocchio as pin

    from legged_density_planner.common import robot, tf_tree
    from legged_density_planner.ros import cdr
    from legged_density_planner.stack import transforms as tf
    from mujoco_bridge import model as mjmodel

    names = [topics.resolve(t, topics.ROOT) for t in (tf.TF, tf.TF_STATIC, tf.ROBOT_DESCRIPTION, topics.ODOM,
                                                        topics.GROUND_TRUTH_ODOM, topics.JOINT_STATES,
                                                        topics.FOOT_CONTACTS)]
    raw = read_bag(paper_run.bag, names, decode="raw")
    tf_rows, static, description, odom, truth, joints, contacts = (raw[n] for n in names)
    assert len(static) == len(description) == 1 and static[0][0] == 0
    urdf = bag_typestore().deserialize_cdr(description[0][1], tf.STRING_TYPE).data
    assert set(robot.JOINT_NAMES) <= set(pin.buildModelFromXML(urdf).names)
    by_stamp: dict = {}
    for stamp, msg in tf_rows:
        for s, t in tf.decode_tf(msg):
            assert s == stamp
            by_stamp.setdefault(stamp, {})[t.child] = t
    # odom -> base: one per /odom message (composed loop: /odom at 100 Hz, tf_rate 100 Hz)
    odom_at = {stamp: cdr.decode_odometry(m) for stamp, m in odom}
    bases = {s: tree["base"] for s, tree in by_stamp.items() if "base" in tree}
    assert set(bases) == set(odom_at) and len(bases) >= 0.99 * paper_run.summary["sim_time_s"] * 100
    for s, t in bases.items():
        np.testing.assert_allclose(t.translation, odom_at[s].position, atol=1e-12)
        np.testing.assert_allclose(np.abs(t.rotation @ odom_at[s].orientation), 1.0, atol=1e-12)
    # the feet, every 50th joint state: the tf chain on the true base against MuJoCo on the same state
    fixed = {t.child: t for _, t in tf.decode_tf(static[0][1])}
    truth_at = {stamp: cdr.decode_odometry(m) for stamp, m in truth}
    from legged_density_planner.ros.layout import FOOT_CHANNELS
    contact_at = {}
    for stamp, m in contacts:
        fc = cdr.decode_joint_state(m)
        contact_at[stamp] = fc.position[robot.permutation(list(fc.name), FOOT_CHANNELS)]
    model = mjmodel.build_spec().compile()
    data = mujoco.MjData(model)
    ix = mjmodel.indices(model)
    checked = floor_checked = 0
    for stamp, m in joints[::50]:
        if stamp not in by_stamp or stamp not in truth_at:
            continue
        js = cdr.decode_joint_state(m)
        q = js.position[robot.permutation(list(js.name), robot.JOINT_NAMES)]
        tree = fixed | by_stamp[stamp] | {"base": by_stamp[stamp].get("base_ground_truth")}
        if tree["base"] is None:
            continue
        feet = np.array([tf_tree.lookup(tree, f, "odom").translation for f in robot.FOOT_FRAMES])
        gt = truth_at[stamp]
        data.qpos[ix.root_qpos:ix.root_qpos + 7] = [*gt.position, gt.orientation[3], *gt.orientation[:3]]
        data.qpos[ix.qpos] = q
        mujoco.mj_kinematics(model, data)
        np.testing.assert_allclose(feet, data.site_xpos[ix.foot_site], atol=1e-3)
        checked += 1
        if stamp in contact_at:          # FOOT_CHANNELS: per foot (contact, fx, fy, fz)
            flags = contact_at[stamp].reshape(4, 4)[:, 0] > 0.5
            assert np.all(np.abs(feet[flags, 2] - robot.FOOT_RADIUS) < 0.01), (stamp, feet[:, 2], flags)
            floor_checked += int(flags.any())
    assert checked >= 0.9 * len(joints[::50]) and floor_checked > 0.5 * checked


def test_the_report_of_a_paper_run_agrees_with_its_live_summary(paper_run, tmp_path):
    """`legged-nav report` of the run's bag alone (the world from its custom data) against the
    live summary: the same verdicts, and the metrics within what polling the newest /odom
    (live) against every /odom (bag) can change."""
    live = paper_run.summary
    rep = report.write_report(paper_run.bag, tmp_path, plots=False)     # its plots: test_report
    assert rep["world_from"] == "bag custom_data" and rep["scenario"] == live["scenario"]
    for key in ("reached_goal", "fell", "obstacle_contacts"):
        assert rep[key] == live[key], key
    assert rep["final_distance_m"] == pytest.approx(live["final_distance_m"], abs=0.01)
    assert rep["min_clearance_m"] <= live["min_clearance_m"] + 1e-4
    assert rep["min_clearance_m"] == pytest.approx(live["min_clearance_m"], abs=5e-3)
    assert rep["tracking_rms_m"] == pytest.approx(live["tracking_rms_m"], abs=3e-3)
    assert rep["sim_time_s"] == pytest.approx(live["sim_time_s"], abs=0.01)


EXACT = ("stop_reason", "reached_goal", "obstacle_contacts", "clipped_steps", "command_timeouts")
# ProxSuite 0.8's solutions differ in the last bit with the addresses of its own buffers
# (the same QP solved twice in one process: 2.2e-16); a walking robot amplifies that to
# about a millimetre within seconds. Everything else in a lockstep run is fixed by the
# tick order, so two runs agree to that round-off and no more.
CLOSE = {"final_distance_m": 0.01, "min_clearance_m": 0.01, "tracking_rms_m": 0.003, "sim_time_s": 0.1}


# Sim: the 1.2 m short walk to its goal, twice: the comparison is of a whole walk.
def test_lockstep_runs_agree(short_walk, tmp_path):
    first = run_scenario(RunOptions(scenario=short_walk, out=tmp_path / "a", quiet=True, record=False))
    second = run_scenario(RunOptions(scenario=short_walk, out=tmp_path / "b", quiet=True, record=False))
    _check_safe_arrival(first)
    assert {k: first[k] for k in EXACT} == {k: second[k] for k in EXACT}
    for key, tolerance in CLOSE.items():
        assert abs(first[key] - second[key]) <= tolerance, (key, first[key], second[key])


# Sim: the 1.2 m short walk to its goal.
def test_control_loop_process_with_nmpc_and_planner_processes_reaches_the_goal(short_walk, tmp_path, monkeypatch):
    """--processes: the control loop (bridge + WBC) one process, NMPC, planners, recorder each
    their own; the MPC is fed over DDS at its update ticks only, in lockstep."""
    monkeypatch.setenv("ROS_DOMAIN_ID", str(120 + os.getpid() % 50))
    summary = run_scenario(RunOptions(scenario=short_walk, out=tmp_path, processes=True, quiet=True, plots=False))
    _check_safe_arrival(summary)
    assert set(summary["cpu_s_per_sim_s"]) == {"supervisor", "recorder", "planner", "body_planner", "nmpc",
                                               "control_loop"}
    assert summary["timings"]["mpc_ms"]["median"] is not None        # read from /mpc/status
    assert (summary["nmpc"]["nodes"], summary["nmpc"]["time_budget_s"]) == (17, 0.0)   # and this
    recorded = bag_topics(tmp_path / "bag")
    for topic in ("/odom", "/joint_command", "/mpc/solution", "/plan", "/clock"):
        assert recorded[topic][1] > 0, topic
    # the recorder matched each stage process's output before the clock left t = 0 (a discovery
    # race once had the bag miss the first 0.9 s of /mpc/solution on a loaded machine) ...
    recorder_log = (tmp_path / "logs" / "recorder.log").read_text()
    assert "every topic subscribed (after plan, body_reference, mpc/solution)" in recorder_log, recorder_log
    assert "no match within" not in recorder_log
    # ... and every MPC update had its state: one /mpc/solution per 0.03 s of sim time
    assert recorded["/mpc/solution"][1] >= 0.95 * summary["sim_time_s"] / 0.03


# Sim: the 1.2 m short walk to its goal (the slowest layout).
def test_every_stage_its_own_process_wbc_over_dds(short_walk, tmp_path, monkeypatch):
    """The fully separated mode (what `ros2 run` of each node gives): the WBC answers the
    bridge's state over DDS, in lockstep."""
    monkeypatch.setenv("ROS_DOMAIN_ID", str(60 + os.getpid() % 50))
    summary = run_scenario(RunOptions(scenario=short_walk, out=tmp_path, processes=True, separate_wbc=True,
                                      quiet=True, plots=False))
    _check_safe_arrival(summary)
    for name in ("planner", "body_planner", "nmpc", "wbc", "bridge", "estimator", "recorder"):
        assert (tmp_path / "logs" / f"{name}.log").exists()
    assert summary["estimation"]["velocity_error_m_s"]["rms"] < 0.05      # state_estimator_node's /odom
    # lockstep with an external WBC: the state of every tick, from t = 0 on
    odom_times = [t for t, _ in read_bag(tmp_path / "bag", ["/odom"], decode="raw")["/odom"]]
    assert odom_times[0] == 0 and len(odom_times) >= 0.99 * summary["sim_time_s"] * 500


# Sim: the 1.2 m short walk to its goal, in wall time, in each realtime layout.
@pytest.mark.serial      # realtime: the machine to itself, after the parallel phase
@pytest.mark.parametrize("processes", [False, True], ids=["one_process", "processes"])
def test_realtime_at_normal_priority_walks_to_the_goal(short_walk, tmp_path, processes):
    """Realtime, 500 Hz, normal priority, in one process (the NMPC in a worker thread) and with
    node processes (what `legged-nav run --mode realtime` starts): the loop never steps ahead
    of the wall clock nor on a stale command; when the machine cannot keep up, simulated time
    slows (reported) and the robot still walks to the goal safely."""
    summary = run_scenario(RunOptions(scenario=short_walk, out=tmp_path, mode="realtime", quiet=True, plots=False,
                                      processes=processes))
    _check_safe_arrival(summary)
    if not processes:
        assert summary["scheduling"] == {}                     # one process, nothing changed
    else:
        assert {"control_loop", "nmpc"} <= set(summary["cpu_s_per_sim_s"])
    nmpc = summary["nmpc"]                                     # the update period its budget, by default
    assert (nmpc["rate_hz"], nmpc["nodes"], nmpc["time_budget_s"]) == (pytest.approx(33.333), 17, 0.03)
    assert nmpc["updates"] > 0 and 0 <= nmpc["budget_exhausted"] <= nmpc["updates"]
    assert 0.0 < summary["realtime_factor"] <= 1.02           # never ahead of the wall clock
    commands = read_bag(tmp_path / "bag", ["/joint_command"], decode="raw")["/joint_command"]
    assert len(commands) > 0.5 * summary["sim_time_s"] * 100   # the loop's commands, for the outside


# Sim: 4 s toward the first goal, then to the new one (the arrival is what is asserted).
def test_a_new_goal_redirects_the_robot(tmp_path):
    summary = run_scenario(RunOptions(scenario="open_field", out=tmp_path, quiet=True,
                                      goal_changes=[(4.0, (1.5, 2.0))], plots=False))
    assert summary["goal"] == [1.5, 2.0]
    _check_safe_arrival(summary)


GOAL_BEHIND_A_POST = """
name: goal_behind_a_post
description: The goal 1 m behind a post, inside its sensing region (unrepaired, the flow ends at a spurious maximum 0.4 m past the goal; tests).
start: {x: 0.0, y: 0.3, yaw: 0.0}
goal: {x: 3.5, y: 0.0}
obstacles:
  - {center: [2.5, 0.0], radius: 0.3, sensing_radius: 1.2}
robot_radius: 0.35
max_sim_time: 30.0
"""

GOAL_INSIDE_POSTS = """
name: goal_inside_posts
description: The goal inside a ring of eight posts whose gaps are narrower than the robot, so no safe path (tests).
start: {x: 0.0, y: 0.0, yaw: 0.0}
goal: {x: 4.0, y: 0.0}
obstacles:
""" + "".join(f"  - {{center: [{4.0 + 1.5 * math.cos(k * math.pi / 4):.4f}, {1.5 * math.sin(k * math.pi / 4):.4f}], "
              f"radius: 0.3, sensing_radius: 0.8}}\n" for k in range(8)) + """robot_radius: 0.35
max_sim_time: 30.0
"""


@pytest.mark.parametrize("text,reason", [(GOAL_BEHIND_A_POST, "goal_reached"),
                                         (GOAL_INSIDE_POSTS, "refused_goal:inside_merged")])
# Sim: to the goal, or the refusal within 5 s.
def test_where_the_paper_assumptions_break(text, reason, tmp_path):
    """The goal in a sensing region is reached (the radius repaired); a goal with no safe
    path ends the run at once with the planner's reason, the robot standing safely."""
    path = tmp_path / "world.yaml"
    path.write_text(text)
    summary = run_scenario(RunOptions(scenario=str(path), out=tmp_path, quiet=True, record=False))
    assert summary["stop_reason"] == reason, summary
    assert not summary["fell"] and summary["obstacle_contacts"] == 0
    if reason == "goal_reached":
        _check_safe_arrival(summary)
    else:
        assert not summary["reached_goal"] and summary["sim_time_s"] < 5.0


def _goal_next_to_a_post(name, goal_x, max_sim_time):
    return f"""
name: {name}
description: The goal {goal_x} m along x next to a post, closer to its inflated disc than a sensing ring needs (tests).
start: {{x: 0.0, y: 0.2, yaw: 0.0}}
goal: {{x: {goal_x}, y: 0.0}}
obstacles:
  - {{center: [1.4, 0.0], radius: 0.3, sensing_radius: 0.8}}
robot_radius: 0.35
max_sim_time: {max_sim_time}
"""


# the inflated post: radius 0.65 round (1.4, 0); in front 0.05 m outside it, behind 0.15 m
@pytest.mark.parametrize("name,goal_x,max_sim_time", [("goal_in_front_of_a_post", 0.70, 10.0),
                                                      ("goal_behind_a_post", 2.20, 16.0)])
# Sim: the walk to the goal (0.7 m straight in front; about 2.6 m round the post behind) and the slow final segment.
def test_a_goal_next_to_a_post_is_reached_through_the_near_goal_segment(name, goal_x, max_sim_time, tmp_path):
    """Goals 0.05 and 0.15 m outside the inflated disc (no 2 x margin for a ring), in front of
    and behind it: the planner plans to a via point where the assumptions hold and finishes
    along a straight segment exactly clear of the disc; the robot gets there without contact."""
    path = tmp_path / "world.yaml"
    path.write_text(_goal_next_to_a_post(name, goal_x, max_sim_time))
    summary = run_scenario(RunOptions(scenario=str(path), out=tmp_path, quiet=True, record=False))
    assert summary["stop_reason"] == "goal_reached", summary
    _check_safe_arrival(summary)
    # the robot's centre never closer to the post's surface than the robot radius less its tracking error
    assert summary["min_clearance_m"] > 0.35 - 0.05, summary
    print(f"{name}: reached in {summary['sim_time_s']} s, final distance {summary['final_distance_m']} m, "
          f"min clearance {summary['min_clearance_m']} m (goal {goal_x - 1.4:+.2f} m from the post's centre)")
