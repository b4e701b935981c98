"""The replanning loop stops, in bounded time and with its reason, where the robot will not
reach the goal (planning.watch, FeedbackPlanner.replan(now))."""

from __future__ import annotations

import math

import numpy as np
import pytest

from legged_density_planner.common.interfaces import CircularObstacle
from legged_density_planner.planning.planner import FeedbackPlanner, PlannedPath
from legged_density_planner.planning.watch import ProgressWatch, WatchSettings

GOAL = (10.0, 0.0)


# ------------------------------------------------------------------ the watch alone


def test_critical_point_stop_needs_the_dwell_near_the_end_point():
    w = ProgressWatch(WatchSettings(critical_point_radius=0.3, critical_point_dwell=1.0))
    end = (5.0, 0.0)
    assert w.update(0.0, (4.5, 0.0), GOAL, "local_maximum", end) is None     # 0.5 m away
    assert w.update(0.5, (4.8, 0.0), GOAL, "local_maximum", end) is None     # near since 0.5
    assert w.update(1.4, (4.9, 0.0), GOAL, "local_maximum", end) is None
    stop = w.update(1.5, (4.9, 0.0), GOAL, "local_maximum", end, "flow vanished")
    assert stop.reason == "local_maximum" and "1.00 s" in stop.message and "flow vanished" in stop.message
    # passing near a saddle for less than the dwell, then moving on: no stop
    w.reset()
    assert w.update(0.0, (4.9, 0.0), GOAL, "saddle", end) is None
    assert w.update(0.9, (4.9, 0.1), GOAL, "saddle", end) is None
    assert w.update(1.0, (4.9, 0.6), GOAL, "goal_reached", GOAL) is None
    assert w.update(2.5, (5.0, 0.7), GOAL, "saddle", end) is None           # 0.7 m: not near
    # a path that reaches the goal never stops for a critical point
    w.reset()
    for k in range(50):
        assert w.update(0.1 * k, (9.9, 0.0), GOAL, "goal_reached", GOAL) is None


def test_no_progress_stop_and_its_exceptions():
    s = WatchSettings(progress_timeout=5.0, progress_distance=0.2, arrival_radius=0.3)
    w = ProgressWatch(s)
    assert w.update(0.0, (0.0, 0.0), GOAL, "goal_reached", GOAL) is None
    assert w.update(4.9, (0.1, 0.0), GOAL, "goal_reached", GOAL) is None     # 0.1 m: not progress
    stop = w.update(5.0, (0.15, 0.0), GOAL, "goal_reached", GOAL)
    assert stop.reason == "no_progress" and "5.00 s" in stop.message
    # steady progress: never
    w.reset()
    for k in range(200):
        assert w.update(0.1 * k, (0.04 * k, 0.0), GOAL, "goal_reached", GOAL) is None
    # holding at the goal: never
    w.reset()
    for k in range(200):
        assert w.update(0.1 * k, (9.8, 0.0), GOAL, "goal_reached", GOAL) is None
    # the clock went back (a new run): both watches start again
    w.reset()
    w.update(10.0, (0.0, 0.0), GOAL, "goal_reached", GOAL)
    assert w.update(1.0, (0.0, 0.0), GOAL, "goal_reached", GOAL) is None
    assert w.update(5.9, (0.0, 0.0), GOAL, "goal_reached", GOAL) is None
    assert w.update(6.0, (0.0, 0.0), GOAL, "goal_reached", GOAL).reason == "no_progress"
    # a plan that first leads away from the goal (an escape): progress along its length
    # counts, though the straight distance grows
    w.reset()
    for k in range(200):
        pose, left = (-0.04 * k, 0.0), 30.0 - 0.04 * k
        assert w.update(0.1 * k, pose, GOAL, "goal_reached", GOAL, distance=left) is None
    w.reset()
    assert all(w.update(0.1 * k, (-0.04 * k, 0.0), GOAL, "goal_reached", GOAL) is None for k in range(50))
    assert w.update(5.0, (-2.0, 0.0), GOAL, "goal_reached", GOAL).reason == "no_progress"
    # progress_timeout 0: off
    w = ProgressWatch(WatchSettings(progress_timeout=0.0))
    assert all(w.update(float(k), (0.0, 0.0), GOAL, "goal_reached", GOAL) is None for k in range(100))


@pytest.mark.parametrize("field,value", [("critical_point_radius", 0.0), ("critical_point_dwell", -1.0),
                                         ("progress_timeout", float("nan")), ("arrival_radius", -0.1)])
def test_bad_watch_settings_name_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        WatchSettings(**{field: value})


# ------------------------------------------------------------------ the loop with a kinematic robot


def advance(pose, plan: PlannedPath, distance: float):
    """The point ``distance`` metres along the plan from its start (a robot that follows it)."""
    pts = plan.points
    left = distance
    for a, b in zip(pts[:-1], pts[1:]):
        seg = float(np.hypot(*(b - a)))
        if seg >= left:
            return tuple(a + (b - a) * (left / seg)) if seg > 0 else tuple(a)
        left -= seg
    return tuple(pts[-1])


def walk(core: FeedbackPlanner, start, seconds=80.0, rate=10.0, speed=0.5):
    """Replan at ``rate`` Hz and move the robot along the horizon plan at ``speed``;
    returns (time, pose, result) of the last cycle (the first stopped one, if any)."""
    pose = start
    t = 0.0
    while t < seconds:
        core.set_pose(pose)
        result = core.replan(now=t)
        if result.stop_reason or (result.full_plan is not None and result.full_plan.reached_goal
                                  and math.dist(pose, core.goal) < 0.06):
            return t, pose, result
        pose = advance(pose, result.horizon_plan, speed / rate)
        t += 1.0 / rate
    return t, pose, result


def test_a_trap_stops_the_loop_in_bounded_time_and_holds():
    """The issue's goal behind a disc, repair switched off: the flow ends at a spurious
    maximum past the goal; the loop stops there with ``local_maximum`` (not at the time
    limit), holds the robot's pose, and stays stopped until the goal changes."""
    disc = CircularObstacle((5.0, 0.0), 0.5, 1.5)
    core = FeedbackPlanner(robot_radius=0.35, restore=False)
    core.set_obstacles([disc])
    core.set_goal((6.2, 0.0))
    t, pose, result = walk(core, (0.0, 0.3))
    assert result.stop_reason == "local_maximum", result.message
    assert result.level == "ERROR" and "local maximum" in result.message
    assert math.dist(pose, (6.2, 0.0)) > 0.3 and t < 40.0
    assert np.array_equal(result.full_plan.points, [pose]) and np.array_equal(result.horizon_plan.points, [pose])
    core.set_pose((pose[0] + 0.01, pose[1]))
    assert core.replan(now=t + 1.0) is result                  # stays stopped, same hold
    core.set_goal((6.2, 0.0))                                  # the same goal again (re-sent): no restart
    assert core.replan(now=t + 1.1).stop_reason == "local_maximum"
    core.set_goal((6.3, 0.0))                                  # a new goal: plans again
    assert core.replan(now=t + 1.2).stop_reason == ""
    # with the repair the same world is walked to the goal, never stopped
    core = FeedbackPlanner(robot_radius=0.35)
    core.set_obstacles([disc])
    core.set_goal((6.2, 0.0))
    t, pose, result = walk(core, (0.0, 0.3))
    assert result.stop_reason == "" and math.dist(pose, (6.2, 0.0)) < 0.06


def test_a_start_on_the_symmetry_line_stops_at_the_saddle():
    """Start, disc centre and goal collinear and a robot that follows the plan exactly: the
    saddle in front of the disc, reported; 1 cm off the line: the goal."""
    core = FeedbackPlanner(robot_radius=0.35)
    core.set_obstacles([CircularObstacle((5.0, 0.0), 0.5, 1.5)])
    core.set_goal(GOAL)
    _, pose, result = walk(core, (0.0, 0.0))
    assert result.stop_reason == "saddle" and pose[1] == 0.0 and 3.0 < pose[0] < 4.5
    core.set_obstacles([CircularObstacle((5.0, 0.0), 0.5, 1.5), CircularObstacle((0.0, 9.0), 0.5, 1.0)])
    _, pose, result = walk(core, (0.0, 0.01))
    assert result.stop_reason == "" and math.dist(pose, GOAL) < 0.06


def test_an_obstacle_update_that_makes_the_goal_impossible_stops_the_loop():
    core = FeedbackPlanner(robot_radius=0.35)
    core.set_obstacles([CircularObstacle((5.0, 0.0), 0.5, 1.5)])
    core.set_goal(GOAL)
    core.set_pose((0.0, 1.0))
    assert core.replan(now=0.0).ok and core.replan(now=0.1).stop_reason == ""
    core.set_obstacles([CircularObstacle((10.0, 0.8), 0.5, 1.5)])     # the goal inside its inflated disc
    result = core.replan(now=0.2)
    assert result.stop_reason == "refused_goal:inside_unsafe"
    assert "obstacles[0]" in result.message and "0.800 m from its centre" in result.message
    assert np.array_equal(result.full_plan.points, [(0.0, 1.0)])
    core.set_obstacles([CircularObstacle((10.0, 0.9), 0.5, 1.5)])     # 0.05 m outside it: approached, not refused
    result = core.replan(now=0.25)
    assert result.stop_reason == "" and core.approach is not None and result.full_plan.reached_goal
    core.set_obstacles([CircularObstacle((10.0, 3.0), 0.5, 1.5)])     # moved away again: plans
    assert core.replan(now=0.3).stop_reason == ""
