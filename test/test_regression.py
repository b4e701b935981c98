"""Regression from the committed reference run (test/data/reference_run, ``make reference-bag``
re-records it): each stage's node, fed the run's recorded inputs in lockstep with its
/clock (stack.regression.feed_node), publishes what the run recorded.

Against the bag, within what another CPU's floating point changes (REFERENCE_CPU below):
the body planner's /body_reference to 1e-9, the density planner's /plan to 0.1 m as a
path; exact agreement is asserted where it holds, between two replays on this machine. The NMPC and the WBC reproduce /mpc/solution and
/joint_command to ten times the eps_abs their ProxSuite QPs are solved to (NMPC 1e-5,
WBC 1e-6): in the run their state came from the loop as objects (base velocity in the
world frame), here from messages (velocity in the base frame, rotated back), which
changes the last bits, and ProxSuite's solutions differ in the last bit with the
addresses of its buffers (README, "Repeatability"); such a difference can change the
iteration at which the solver stops, so two solves agree to its tolerance, not further.
Nothing feeds back in a replay, so the differences do not grow."""

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from rclpy.parameter import Parameter

from body_planner.body_planner_node import BodyPlannerNode
from centroidal_nmpc.nmpc_node import CentroidalNmpcNode
from legged_density_planner.planning.planner_node import DensityPlannerNode
from ros_helpers import fully_qualified_topics
from legged_density_planner.stack import bag, regression
from wbc_qp.wbc_node import WbcNode

topics = fully_qualified_topics()    # the bag's names of the stack's topics (root namespace)

DATA = Path(__file__).resolve().parent / "data"
REFERENCE = DATA / "reference_run"
SCENARIO = DATA / "reference_scenario.yaml"
NMPC_TOLERANCE = 1e-4      # N, m, rad: 10 x the NMPC QP's eps_abs
WBC_TOLERANCE = 1e-5       # N m, rad, rad/s: 10 x the WBC QP's eps_abs
STATE = [topics.ODOM, topics.JOINT_STATES, topics.FOOT_CONTACTS]
# REFERENCE_CPU: the bag was recorded on an Intel Xeon. Replayed on an AMD EPYC (AVX2, no
# AVX-512: numpy's SIMD maths takes other paths) /body_reference differs by 3.7e-14 and /plan
# not at all; with glibc's FMA variants of libm switched off as well
# (GLIBC_TUNABLES=glibc.cpu.hwcaps=-AVX2,-FMA,-AVX,-FMA4, an older CPU's libm),
# /body_reference still by 3.7e-14, but /plan's gradient flow, which heads almost straight at
# the disc (the flow's saddle in front of it amplifies a 1e-9 step difference), ends as a
# path up to 0.046 m from the recorded one (README, "Repeatability").
BODY_TOLERANCE = 1e-9      # m, m/s, rad/s: 2.7e4 x the measured spread
PLAN_TOLERANCE = 0.1       # m: the largest distance between the recorded and the replayed path


def _recorded(topic):
    return [raw for _, raw in bag.read_bag(REFERENCE, [topic], decode="raw")[topic]]


def _check(topic, outputs, tolerance=0.0, skip=(), until=None, recorded=None):
    """``outputs`` against the bag's messages on ``topic`` (or against ``recorded``)."""
    recorded = _recorded(topic) if recorded is None else recorded
    if until is not None:       # the recorded messages of the part fed
        recorded = [r for r in recorded if regression.header_stamp(r) <= until + 1e-9]
    replayed = [raw for _, raw in outputs[topic]]
    worst = regression.compare(topic, bag.bag_info(REFERENCE).topics[topic].msgtype, recorded, replayed, skip)
    assert worst.compared == len(recorded) > 10, worst
    assert worst.value <= tolerance, f"the replay differs from the recorded run: {worst}"
    return worst


def test_the_reference_run_is_small_and_what_its_summary_says():
    size = sum(f.stat().st_size for f in REFERENCE.iterdir())
    assert size <= 5e6
    info = bag.bag_info(REFERENCE)
    summary = json.loads((DATA / "reference_run_summary.json").read_text())
    assert summary["layout"] == "composed" and not summary["fell"] and summary["obstacle_contacts"] == 0
    assert (info.end_ns - info.start_ns) * 1e-9 == pytest.approx(summary["sim_time_s"], abs=0.01)
    assert info.topics[topics.JOINT_COMMAND].count == 2500          # every control tick of 5 s at 500 Hz


def _planner(context):
    return DensityPlannerNode(context=context, parameter_overrides=[
        Parameter("scenario_file", value=str(SCENARIO)), Parameter("use_scenario_goal", value=False)])


def _paths(raws):
    """stamp -> (n, 2) positions of /plan messages."""
    out = {}
    for raw in raws:
        msg = bag.deserialize(raw, "nav_msgs/msg/Path")
        out[regression.header_stamp(raw)] = np.array([[p.pose.position.x, p.pose.position.y] for p in msg.poses])
    return out


def _path_distance(a: np.ndarray, b: np.ndarray) -> float:
    """The largest distance of a pose of either path to the other path's polyline (m)."""
    def one_way(points, line):
        if len(line) == 1:
            return float(np.max(np.hypot(*(points - line[0]).T)))
        p0, d = line[:-1], np.diff(line, axis=0)
        u = np.clip(np.einsum("mk,nk->mn", points, d) - np.einsum("nk,nk->n", p0, d), 0, None)
        u = np.clip(u / np.maximum(np.einsum("nk,nk->n", d, d), 1e-18), 0.0, 1.0)
        nearest = p0[None] + u[..., None] * d[None]
        return float(np.max(np.min(np.linalg.norm(points[:, None] - nearest, axis=2), axis=1)))
    if len(a) == 0 or len(b) == 0:
        return 0.0 if len(a) == len(b) else float("inf")
    return max(one_way(a, b), one_way(b, a))


def _planner_replay():
    return regression.feed_node(REFERENCE, _planner, inputs=[topics.GOAL_POSE], before_clock=[topics.ODOM],
                                outputs=[topics.PLAN])


def test_the_density_planner_republishes_the_runs_plan():
    out = _planner_replay()
    recorded, replayed = _paths(_recorded(topics.PLAN)), _paths([raw for _, raw in out[topics.PLAN]])
    assert set(replayed) == set(recorded) and len(recorded) > 10        # a plan at every recorded stamp
    worst = max(_path_distance(recorded[t], replayed[t]) for t in recorded)
    assert worst <= PLAN_TOLERANCE, f"a replayed /plan is {worst:.4f} m from the recorded one"
    # two replays on one machine: bit for bit
    again = _planner_replay()
    _check(topics.PLAN, again, 0.0, recorded=[raw for _, raw in out[topics.PLAN]])


def test_the_path_distance_is_the_largest_gap_between_two_polylines():
    line = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]])
    assert _path_distance(line, line) == 0.0
    assert _path_distance(line, line[::2]) == 0.0                     # the same polyline, fewer poses
    assert _path_distance(line, line + [0.0, 0.03]) == pytest.approx(0.03)
    assert _path_distance(line, line[:2]) == pytest.approx(1.0)        # one ends a metre short
    assert _path_distance(line, np.zeros((0, 2))) == float("inf")


def _body_replay():
    return regression.feed_node(REFERENCE, lambda ctx: BodyPlannerNode(context=ctx), inputs=[topics.PLAN],
                                before_clock=[topics.ODOM], outputs=[topics.BODY_REFERENCE, topics.GAIT_COMMAND])


def test_the_body_planner_reproduces_the_body_reference():
    out = _body_replay()
    _check(topics.BODY_REFERENCE, out, BODY_TOLERANCE)
    assert [bag.deserialize(raw, "std_msgs/msg/String").data for _, raw in out[topics.GAIT_COMMAND]] == ["trot"]
    # two replays on one machine: bit for bit
    _check(topics.BODY_REFERENCE, _body_replay(), 0.0, recorded=[raw for _, raw in out[topics.BODY_REFERENCE]])


def test_a_changed_node_fails_naming_the_topic_the_time_and_the_difference():
    slower = lambda ctx: BodyPlannerNode(context=ctx, parameter_overrides=[Parameter("max_speed", value=0.4)])
    out = regression.feed_node(REFERENCE, slower, inputs=[topics.PLAN], before_clock=[topics.ODOM],
                               outputs=[topics.BODY_REFERENCE], until=2.0)
    recorded = [raw for raw in _recorded(topics.BODY_REFERENCE)]
    worst = regression.compare(topics.BODY_REFERENCE, "trajectory_msgs/msg/MultiDOFJointTrajectory",
                               recorded, [raw for _, raw in out[topics.BODY_REFERENCE]])
    assert worst.value > 0.01
    text = str(worst)
    assert text.startswith("/body_reference at t = ") and "differs by" in text and worst.stamp is not None


@pytest.mark.slow
def test_the_nmpc_reproduces_the_mpc_solution():
    out = regression.feed_node(REFERENCE, lambda ctx: CentroidalNmpcNode(context=ctx),
                               inputs=[topics.BODY_REFERENCE, topics.GAIT_COMMAND] + STATE,
                               outputs=[topics.MPC_SOLUTION], until=3.0)
    _check(topics.MPC_SOLUTION, out, NMPC_TOLERANCE, until=3.0)


@pytest.mark.slow
def test_the_wbc_reproduces_the_joint_command():
    wbc = lambda ctx: WbcNode(context=ctx, parameter_overrides=[Parameter("wait_for_mpc", value=True)])
    out = regression.feed_node(REFERENCE, wbc, inputs=[topics.MPC_SOLUTION] + STATE, outputs=[topics.JOINT_COMMAND],
                               until=3.0)
    _check(topics.JOINT_COMMAND, out, WBC_TOLERANCE, until=3.0)


def test_compare_matches_by_stamp_and_reports_what_is_missing():
    recorded = _recorded(topics.PLAN)[:5]
    msgtype = "nav_msgs/msg/Path"
    same = regression.compare(topics.PLAN, msgtype, recorded, list(reversed(recorded)))
    assert same.value == 0.0 and same.compared == 5
    missing = regression.compare(topics.PLAN, msgtype, recorded, recorded[:4])
    assert missing.value == float("inf") and "missing" in missing.field
    store = bag.typestore()
    msg = bag.deserialize(recorded[2], msgtype)
    pose = msg.poses[3]
    moved = replace(pose, pose=replace(pose.pose, position=replace(pose.pose.position, x=pose.pose.position.x + 0.5)))
    msg = replace(msg, poses=msg.poses[:3] + [moved] + msg.poses[4:])
    changed = recorded[:2] + [bytes(store.serialize_cdr(msg, msgtype))] + recorded[3:]
    worst = regression.compare(topics.PLAN, msgtype, recorded, changed)
    assert worst.value == pytest.approx(0.5) and worst.field == "poses[3].pose.position.x"
