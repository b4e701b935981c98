"""body_planner core: smoothing, timing within the Go1's limits, continuity, supervision."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from body_planner.core import (BodyPlanner, BodyPlannerSettings, CarrotState, Mode,
                               first_order_filter, head_on_speed, join, moving_average, ring_array,
                               robot_state, room_to_turn, smooth_path, zero_phase_filter)
from legged_density_planner.common import scenario
from legged_density_planner.planning.planner import FeedbackPlanner

HEIGHT = 0.274
S = BodyPlannerSettings(height=HEIGHT)
REST = CarrotState(np.zeros(2), np.zeros(2), 0.0, 0.0)


def line(a, b, step=0.1):
    a, b = np.asarray(a, float), np.asarray(b, float)
    n = max(1, int(math.ceil(np.linalg.norm(b - a) / step)))
    return a + np.linspace(0.0, 1.0, n + 1)[:, None] * (b - a)


def density_planner(name="paper_two_obstacles"):
    world = scenario.load_scenario(name)
    planner = FeedbackPlanner()
    planner.set_obstacles(world.obstacles)
    planner.set_goal(world.goal)
    return planner


def density_path(start=(0.0, 0.0)):
    planner = density_planner()
    planner.set_pose(start)
    plan = planner.replan().full_plan
    assert plan.reached_goal
    return plan.points, planner.field.obstacles


def distance_to_polyline(points, poly):
    a, b = poly[:-1], poly[1:]
    d = b - a
    u = np.clip(np.sum((points[:, None, :] - a) * d, axis=2) / np.maximum(np.sum(d * d, axis=1), 1e-300),
                0.0, 1.0)
    return np.min(np.linalg.norm(a + u[..., None] * d - points[:, None, :], axis=2), axis=1)


def clearance(points, obstacles):
    return min(float(np.min(np.linalg.norm(points - np.asarray(o.center), axis=1))) - o.radius
               for o in obstacles)


def sampled(trajectory, dt=0.01, extra=1.0):
    t = np.arange(trajectory.t0, trajectory.end_time + extra, dt)
    return (t, *trajectory.evaluate(t))


def odometry_args(pos, yaw, vel_world=(0.0, 0.0), yaw_rate=0.0):
    c, s = math.cos(yaw), math.sin(yaw)
    v_body = [c * vel_world[0] + s * vel_world[1], -s * vel_world[0] + c * vel_world[1], 0.0]
    return [pos[0], pos[1], HEIGHT], [0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)], v_body, [0, 0, yaw_rate]


class ClosedLoop:
    """A robot that tracks the published reference (velocity feed-forward + position feedback),
    a planner that replans from the robot at 10 Hz, the body planner updated at 20 Hz."""

    def __init__(self, planner_fn, settings=S, pos=(0.0, 0.0), yaw=0.0, gain=2.0, dt=0.01):
        self.bp = BodyPlanner(settings)
        self.planner_fn = planner_fn
        self.pos, self.yaw = np.array(pos, float), float(yaw)
        self.vel, self.yaw_rate = np.zeros(2), 0.0
        self.gain, self.dt, self.k = gain, dt, 0
        self.reference = None
        self.log = []                 # (t, update, reference at t (pos, yaw, vel, yaw_rate), robot pos)
        self.jumps = []               # (t, |dpos|, |dvel|, |dyaw|) between consecutive references at t
        self.planning = True

    @property
    def t(self):
        return self.k * self.dt

    def step(self):
        t = self.t
        self.bp.set_robot(t, *odometry_args(self.pos, self.yaw, self.vel, self.yaw_rate))
        if self.planning and self.k % 10 == 0:
            self.bp.set_path(t, self.planner_fn(self.pos.copy()))
        if self.k % 5 == 0:
            update = self.bp.update(t)
            if update.reference is not None:
                if self.reference is not None:
                    p0, y0, v0, _ = self.reference.sample(t)
                    r = update.reference
                    self.jumps.append((t, np.linalg.norm(r.pos[0] - p0), np.linalg.norm(r.vel[0] - v0),
                                       abs(r.yaw[0] - y0)))
                assert update.reference.times[0] == pytest.approx(t)
            self.reference = update.reference
            self.log.append((t, update, self.reference.sample(t) if self.reference else None, self.pos.copy()))
        if self.reference is not None:
            p, y, v, w = self.reference.sample(t)
            self.vel = v[:2] + self.gain * (p[:2] - self.pos)
            self.yaw_rate = w + self.gain * (y - self.yaw)
        else:
            self.vel, self.yaw_rate = np.zeros(2), 0.0
        self.pos = self.pos + self.dt * self.vel
        self.yaw += self.dt * self.yaw_rate
        self.k += 1

    def run_until(self, predicate, t_max):
        while not predicate(self):
            assert self.t < t_max, f"not reached by t = {t_max} (mode {self.bp.mode}, robot {self.pos})"
            self.step()

    def references(self):
        """(t, pos (2,), vel (2,), yaw, yaw_rate) of the reference the robot saw, 20 Hz."""
        rows = [(t, r[0][:2], r[2][:2], r[1], r[3]) for t, _, r, _ in self.log if r is not None]
        return (np.array([r[0] for r in rows]), np.array([r[1] for r in rows]),
                np.array([r[2] for r in rows]), np.array([r[3] for r in rows]), np.array([r[4] for r in rows]))


def straight_to(goal):
    return lambda robot: line(robot, goal)


# ---------------------------------------------------------------------------- settings and filters
def test_settings_are_validated_naming_the_field_and_value():
    for kwargs, words in [({"max_speed": 0.0}, ["max_speed", "0.0"]),
                          ({"max_yaw_rate": float("nan")}, ["max_yaw_rate", "nan"]),
                          ({"smoothing_window": 20}, ["smoothing_window", "odd", "20"]),
                          ({"resume_distance": 0.1, "goal_tolerance": 0.2}, ["resume_distance", "goal_tolerance"]),
                          ({"release_timeout": 0.5}, ["release_timeout", "plan_timeout"]),
                          ({"yaw_filter_length": -1.0}, ["yaw_filter_length", "-1.0"]),
                          ({"max_speed": 1.2}, ["max_speed", "1.2 m/s", "trot supports", "at most 1 m/s"]),
                          ({"max_yaw_rate": 2.0}, ["max_yaw_rate", "2 rad/s", "at most 1.5 rad/s"])]:
        with pytest.raises(ValueError) as info:
            BodyPlannerSettings(height=HEIGHT, **kwargs)
        for word in words:
            assert word in str(info.value)


def test_the_trots_bounds_are_accepted():
    settings = BodyPlannerSettings(height=HEIGHT, max_speed=1.0, max_yaw_rate=1.5)
    assert (settings.max_speed, settings.max_yaw_rate) == (1.0, 1.5)


def test_filters_keep_the_ends_and_do_not_lag():
    x = np.linspace(0.0, 3.0, 31)
    ramp = np.column_stack([x, 2 * x])
    assert np.allclose(moving_average(ramp, 21), ramp)           # a line is kept exactly, ends too
    noisy = ramp + 0.05 * np.sin(37 * x)[:, None]
    smooth = moving_average(noisy, 21)
    assert np.allclose(smooth[[0, -1]], noisy[[0, -1]])
    assert np.abs(smooth - ramp)[5:-5].max() < 0.5 * np.abs(noisy - ramp)[5:-5].max()
    # the recursive first-order filter y_k = y_(k-1) + c (x_k - y_(k-1)) ...
    y = first_order_filter(np.array([0.0, 1.0, 1.0, 1.0]), 0.5)
    assert np.allclose(y, [0.0, 0.5, 0.75, 0.875])
    # ... lags a ramp by (1 - c) / c samples; forwards and backwards it does not
    ramp1 = np.arange(200.0)
    assert first_order_filter(ramp1, 0.2)[100] == pytest.approx(96.0)
    assert np.abs(zero_phase_filter(ramp1, 0.2) - ramp1).max() < 1e-3   # up to the ends


def test_smoothing_stays_within_a_few_centimetres_of_the_density_path():
    raw, obstacles = density_path()
    geometry = smooth_path(raw, S)
    deviation = distance_to_polyline(geometry.points, raw)
    assert deviation.max() < 0.06
    assert np.allclose(geometry.points[[0, -1]], raw[[0, -1]])   # starts at the robot, ends at the goal
    assert clearance(geometry.points, obstacles) > 0.0
    assert clearance(geometry.points, obstacles) > clearance(raw, obstacles) - 0.06
    # the kinks of the flow (entering a sensing region) are rounded: heading changes per cm
    def turn_per_metre(p):
        heading = np.unwrap(np.arctan2(*np.diff(p, axis=0).T[::-1]))
        return np.abs(np.diff(heading)) / np.linalg.norm(np.diff(p, axis=0), axis=1)[1:]
    assert turn_per_metre(geometry.points).max() < 0.5 * turn_per_metre(raw).max()
    # the yaw is the filtered, unwrapped tangent: close to it, without lag
    heading = np.unwrap(np.arctan2(*np.gradient(geometry.points, axis=0).T[::-1]))
    error = np.abs(geometry.yaw - heading)
    assert error.max() < 0.2 and np.median(error) < 0.01


# ---------------------------------------------------------------------------- timing
def check_limits(t, vel, yaw_rate, settings, tol=1.0):
    speed = np.linalg.norm(vel, axis=1)
    dt = np.diff(t)
    assert speed.max() <= settings.max_speed * tol + 1e-9
    assert np.abs(np.diff(speed) / dt).max() <= settings.max_accel * tol + 1e-6
    assert np.abs(yaw_rate).max() <= settings.max_yaw_rate * tol + 1e-9
    assert np.abs(np.diff(yaw_rate) / dt).max() <= settings.max_yaw_accel * tol * 1.02


@pytest.mark.parametrize("settings", [S, BodyPlannerSettings(height=HEIGHT, max_speed=0.3, max_yaw_rate=0.5,
                                                               max_accel=0.3, max_yaw_accel=0.8)])
def test_timing_respects_the_limits_and_stops_at_the_goal(settings):
    raw, _ = density_path()
    trajectory = join(smooth_path(raw, settings), 0.0, REST, settings)
    t, pos, vel, yaw, yaw_rate = sampled(trajectory)
    check_limits(t, vel, yaw_rate, settings)
    speed = np.linalg.norm(vel, axis=1)
    assert speed.max() == pytest.approx(settings.max_speed, rel=1e-6)      # and uses them
    assert np.abs(yaw_rate).max() == pytest.approx(settings.max_yaw_rate, rel=0.02)
    # stops exactly at the goal, decelerating within max_accel: v <= sqrt(2 a d)
    assert np.allclose(pos[-1], raw[-1]) and speed[-1] == 0.0
    left = trajectory.geometry.length - np.array([trajectory.arc_length_at(x) for x in t])
    assert np.all(speed <= np.sqrt(2 * settings.max_accel * np.maximum(left, 0.0)) + 1e-6)
    assert trajectory.walked(trajectory.end_time) and not trajectory.walked(trajectory.end_time - 1.0)
    # the NMPC's view: the published samples hold the goal pose beyond the end
    reference = trajectory.reference(trajectory.end_time - 0.5, settings.horizon, settings.sample_dt, HEIGHT)
    p, _, v, w = reference.sample(reference.times[-1] + 1.0)
    assert np.allclose(p[:2], raw[-1]) and np.allclose(v, 0.0) and w == 0.0


def _quarter_turn(settings, straight: float, radius: float, points: int, after: float):
    """A path: ``straight`` m along x, a left quarter circle of ``radius`` (``points`` points),
    ``after`` m along y; timed from rest: (t, pos, vel, yaw_rate, speed) of its samples."""
    arc = np.array([[straight + radius * math.sin(a), radius * (1 - math.cos(a))]
                    for a in np.linspace(0, math.pi / 2, points)])
    raw = np.vstack([line((0, 0), (straight, 0))[:-1], arc, line(arc[-1], arc[-1] + (0, after))[1:]])
    t, pos, vel, _, yaw_rate = sampled(join(smooth_path(raw, settings), 0.0, REST, settings))
    return t, pos, vel, yaw_rate, np.linalg.norm(vel, axis=1)


def test_at_the_trots_top_speed_a_curve_is_taken_within_the_lateral_acceleration():
    """At max_speed 1 m/s and max_yaw_rate 1.5 rad/s a 1 m radius would be taken at 1 m/s with
    1 m/s^2 of centripetal acceleration (the trot fell there); the profile takes it at
    sqrt(max_lateral_accel / kappa), 0.77 m/s, and the straights at full speed."""
    fast = BodyPlannerSettings(height=HEIGHT, max_speed=1.0, max_yaw_rate=1.5, smoothing_window=1,
                               yaw_filter_length=0.0)
    radius = 1.0
    t, pos, vel, yaw_rate, speed = _quarter_turn(fast, 4.0, radius, 80, 5.0)
    mid_arc = np.hypot(pos[:, 0] - 4.0, pos[:, 1] - 1.0) < 1.02
    mid_arc &= (pos[:, 0] > 4.2) & (pos[:, 1] < 0.8)
    bound = math.sqrt(fast.max_lateral_accel / radius)
    assert speed[mid_arc].max() <= bound * 1.02 and speed[mid_arc].max() > 0.95 * bound
    assert speed[pos[:, 1] > 3.0].max() == pytest.approx(1.0)
    check_limits(t, vel, yaw_rate, fast)


def test_slows_down_where_the_path_curves():
    t, pos, vel, yaw_rate, speed = _quarter_turn(S, 2.0, 0.4, 40, 3.0)
    on_arc = (pos[:, 0] > 2.1) & (pos[:, 1] < 0.3)
    assert speed[on_arc].max() < 0.8 * S.max_speed             # yaw rate = v kappa <= max_yaw_rate ...
    assert np.abs(yaw_rate).max() == pytest.approx(S.max_yaw_rate, rel=0.01)   # ... is what binds
    assert speed[pos[:, 1] > 1.5].max() == pytest.approx(S.max_speed)
    check_limits(t, vel, yaw_rate, S)


def test_yaw_follows_the_tangent_and_is_unwrapped_beyond_pi():
    # one and a half turns on a circle of radius 1: the yaw runs from 0 to 3 pi
    a = np.linspace(0.0, 3 * math.pi, 300)
    raw = np.column_stack([np.sin(a), 1 - np.cos(a)])
    trajectory = join(smooth_path(raw, S), 0.0, REST, S)
    reference = trajectory.reference(0.0, trajectory.end_time + 1.0, S.sample_dt, HEIGHT)
    yaw = reference.yaw
    assert np.abs(np.diff(yaw)).max() < 0.05                          # no wrap-around jump
    assert yaw[-1] - yaw[0] == pytest.approx(3 * math.pi, abs=0.15)
    vel = reference.vel[:, :2]
    moving = np.linalg.norm(vel, axis=1) > 0.05
    heading = np.arctan2(vel[moving, 1], vel[moving, 0])
    assert np.abs(np.vectorize(lambda x: (x + math.pi) % (2 * math.pi) - math.pi)(yaw[moving] - heading)).max() < 0.08
    check_limits(reference.times, vel, reference.yaw_rate, S, tol=1.02)
    # height constant, roll and pitch zero (a yaw-only quaternion in the message)
    from legged_density_planner.ros import codec as ros_codec
    assert np.all(reference.pos[:, 2] == HEIGHT) and np.all(reference.vel[:, 2] == 0.0)
    msg = ros_codec.base_reference_msg(reference)
    assert all(p.transforms[0].rotation.x == 0.0 and p.transforms[0].rotation.y == 0.0 for p in msg.points)
    assert np.allclose(ros_codec.base_reference(msg).yaw, reference.yaw)


def test_velocities_are_consistent_with_positions():
    raw, _ = density_path()
    trajectory = join(smooth_path(raw, S), 0.0, CarrotState(np.array([0.05, -0.03]), np.array([0.1, 0.05]),
                                                             0.2, 0.1), S)
    t, pos, vel, yaw, yaw_rate = sampled(trajectory, dt=0.005)
    integral = pos[0] + np.concatenate([[np.zeros(2)], np.cumsum(0.5 * (vel[1:] + vel[:-1]) * 0.005, axis=0)])
    assert np.abs(integral - pos).max() < 0.005                       # over the whole 12 m walk
    yaw_integral = yaw[0] + np.concatenate([[0.0], np.cumsum(0.5 * (yaw_rate[1:] + yaw_rate[:-1]) * 0.005)])
    assert np.abs(yaw_integral - yaw).max() < 0.005
    # and what the NMPC receives: differences of the samples match the mean sampled velocity
    reference = trajectory.reference(3.0, 2.0, S.sample_dt, HEIGHT)
    diff = np.diff(reference.pos, axis=0) / S.sample_dt
    mean = 0.5 * (reference.vel[1:] + reference.vel[:-1])
    assert np.abs(diff - mean).max() < 0.01


# ---------------------------------------------------------------------------- continuity
def test_reference_is_continuous_across_replans_of_the_density_planner():
    planner = density_planner()

    def plan(robot):
        planner.set_pose(tuple(robot))
        return planner.replan().full_plan.points

    loop = ClosedLoop(plan)
    loop.run_until(lambda lp: lp.bp.mode is Mode.HOLDING, t_max=40.0)
    jumps = np.array(loop.jumps)
    assert len(jumps) > 400
    assert jumps[:, 1].max() < 1e-3 and jumps[:, 2].max() < 0.03 and jumps[:, 3].max() < 1e-3
    t, pos, vel, yaw, yaw_rate = loop.references()
    # limits hold up to what the corrections onto the replanned paths add
    check_limits(t, vel, yaw_rate, S, tol=1.2)
    # the robot got to the goal around the obstacles, standing
    assert loop.bp.counters["goals_reached"] == 1 and loop.log[-1][1].gait == "stand"
    assert np.linalg.norm(loop.pos - planner.goal) < S.goal_tolerance + 0.05
    assert clearance(pos, planner.field.obstacles) > 0.0
    assert loop.bp.counters["reanchors"] == 0 and loop.bp.counters["stops"] == 0


def test_a_shifted_path_is_joined_without_a_jump():
    planner = BodyPlanner(S)
    planner.set_robot(0.0, *odometry_args((0.0, 0.0), 0.0))
    planner.set_path(0.0, line((0, 0), (5, 0)))
    t = 3.0
    before = planner.trajectory.state(t)
    assert np.linalg.norm(before.vel) == pytest.approx(S.max_speed)
    planner.set_robot(t, *odometry_args(before.pos - (0.1, 0.0), 0.0, before.vel))
    planner.set_path(t, line(before.pos - (0.1, -0.08), (5, 0.08)))      # 8 cm to the left
    after = planner.trajectory.state(t)
    assert np.linalg.norm(after.pos - before.pos) < 1e-9 and np.linalg.norm(after.vel - before.vel) < 1e-9
    assert after.yaw == pytest.approx(before.yaw, abs=1e-9) and after.yaw_rate == pytest.approx(before.yaw_rate)
    # after the blend it runs on the new path, at full speed
    later = planner.trajectory.state(t + S.blend_time + 0.5)
    assert later.pos[1] == pytest.approx(0.08, abs=0.005)
    assert np.linalg.norm(later.vel) == pytest.approx(S.max_speed, abs=0.01)
    times = np.arange(t - 1.0, t + 3.0, 0.01)
    pos, vel, _, _ = planner.trajectory.evaluate(times[times >= t])
    assert np.abs(np.diff(np.linalg.norm(vel, axis=1)) / 0.01).max() < 2 * S.max_accel


def test_a_new_goal_redirects_the_robot_from_its_current_state():
    goal = {"xy": (6.0, 0.0)}
    loop = ClosedLoop(lambda robot: line(robot, goal["xy"]))
    loop.run_until(lambda lp: lp.t >= 4.0, t_max=5.0)
    assert np.linalg.norm(loop.bp.trajectory.state(loop.t).vel) == pytest.approx(S.max_speed, abs=0.01)
    goal["xy"] = (loop.pos[0], 2.5)                       # a quarter turn to the left
    n = len(loop.jumps)
    loop.run_until(lambda lp: lp.bp.mode is Mode.HOLDING, t_max=25.0)
    assert np.array(loop.jumps)[n:, 1].max() < 1e-3 and np.array(loop.jumps)[n:, 2].max() < 0.03
    assert np.linalg.norm(loop.pos - goal["xy"]) < S.goal_tolerance
    goal["xy"] = (0.0, 2.5)                                # then a goal behind the robot
    loop.run_until(lambda lp: lp.bp.mode is Mode.TRACKING, t_max=loop.t + 1.0)
    assert loop.log[-1][1].gait == "trot"
    loop.run_until(lambda lp: lp.bp.mode is Mode.HOLDING, t_max=loop.t + 30.0)
    assert np.linalg.norm(loop.pos - goal["xy"]) < S.goal_tolerance
    assert math.cos(loop.yaw - math.pi) > 0.95                        # it turned round and walked forwards
    t, pos, vel, yaw, yaw_rate = loop.references()
    check_limits(t, vel, yaw_rate, S, tol=1.2)


def test_a_goal_behind_is_turned_to_on_the_spot_first():
    planner = BodyPlanner(S)
    planner.set_robot(0.0, *odometry_args((1.0, 0.0), 0.0))
    planner.set_path(0.0, line((1.0, 0.0), (-2.0, 0.0)))
    trajectory = planner.trajectory
    assert trajectory.hold > 0.0
    t, pos, vel, yaw, yaw_rate = sampled(trajectory)
    turning = t < trajectory.t0 + trajectory.hold
    assert np.abs(pos[turning] - (1.0, 0.0)).max() < 1e-9 and np.abs(vel[turning]).max() < 1e-9
    assert abs(abs(yaw[turning][-1]) - math.pi) < 1e-6 and abs(abs(yaw[-1]) - math.pi) < 1e-6
    check_limits(t, vel, yaw_rate, S)
    assert np.allclose(pos[-1], (-2.0, 0.0))
    # a goal just behind (shorter than min_turn_length) is walked to backwards, yaw kept
    planner = BodyPlanner(S)
    planner.set_robot(0.0, *odometry_args((1.0, 0.0), 0.0))
    planner.set_path(0.0, line((1.0, 0.0), (0.7, 0.0)))
    t, pos, vel, yaw, yaw_rate = sampled(planner.trajectory)
    assert planner.trajectory.hold == 0.0 and np.abs(yaw).max() < 1e-12 and np.allclose(pos[-1], (0.7, 0.0))


# ---------------------------------------------------------------------------- supervision
def test_bad_paths_are_refused_naming_the_field_and_the_last_reference_is_kept():
    planner = BodyPlanner(S)
    with pytest.raises(ValueError, match="no odometry yet"):
        planner.set_path(0.0, line((0, 0), (1, 0)))
    planner.set_robot(0.0, *odometry_args((0.0, 0.0), 0.0))
    planner.set_path(0.0, line((0, 0), (3, 0)))
    kept = planner.trajectory
    planner.set_robot(1.0, *odometry_args(kept.state(1.0).pos, 0.0, kept.state(1.0).vel))
    for bad, words in [([], ["/plan poses", "empty"]),
                       ([(0.0, 0.0), (float("nan"), 0.0)], ["/plan poses[1]", "nan"]),
                       ([(0.1, 0.0), (0.2, float("inf"))], ["/plan poses[1]", "inf"]),
                       ([(0.0, 0.0, 0.0)], ["/plan poses", "shape"]),
                       (line((2.5, 0.5), (4, 0)), ["/plan poses[0]", "2.500", "max_start_offset"])]:
        with pytest.raises(ValueError) as info:
            planner.set_path(1.0, bad, name="/plan poses")
        for word in words:
            assert word in str(info.value)
        assert planner.trajectory is kept and planner.mode is Mode.TRACKING
        update = planner.update(1.0)
        assert update.level == "ERROR" and words[0] in update.message
        assert update.reference is not None and update.gait == "trot"
    assert planner.counters["paths_refused"] == 6
    with pytest.raises(ValueError, match="twist.linear"):
        planner.set_robot(1.0, [0, 0, 0.27], [0, 0, 0, 1], [float("nan"), 0, 0], [0, 0, 0])
    assert planner.counters["odometry_refused"] == 1
    # the refusal is reported for plan_timeout, then the status is back to OK
    assert planner.update(1.0 + S.plan_timeout * 0.5).level == "ERROR"
    planner.set_path(2.5, line(planner.robot.pos, (3, 0)))
    assert planner.update(2.6).level == "OK"


def test_a_stale_plan_stops_safely_on_the_path_then_stands_and_releases():
    loop = ClosedLoop(straight_to((8.0, 0.0)))
    loop.run_until(lambda lp: lp.t >= 3.0, t_max=4.0)
    loop.planning = False                          # the planner stops publishing
    t_last = loop.log[-1][0]                        # the last update (and plan) before
    v_before = np.linalg.norm(loop.bp.trajectory.state(loop.t).vel)
    assert v_before == pytest.approx(S.max_speed, abs=0.01)
    loop.run_until(lambda lp: lp.bp.mode is Mode.STOPPING, t_max=t_last + S.plan_timeout + 0.2)
    update = loop.log[-1][1]
    assert update.level == "WARN" and "plan stale" in update.message and update.gait == "trot"
    t_stop, x_stop = loop.t, loop.bp.trajectory.state(loop.t).pos[0]
    loop.run_until(lambda lp: lp.bp.mode is Mode.HOLDING, t_max=t_stop + 5.0)
    assert loop.log[-1][1].gait == "stand" and loop.log[-1][1].level == "WARN"
    t, pos, vel, yaw, yaw_rate = loop.references()
    after = t >= t_stop
    speed = np.linalg.norm(vel[after], axis=1)
    assert np.all(np.diff(speed) <= 1e-9)                            # decelerates ...
    assert np.abs(np.diff(speed) / 0.05).max() <= S.max_accel * 1.05  # ... within the limit
    assert np.abs(pos[after, 1]).max() < 1e-6                        # on the path
    assert pos[-1, 0] - x_stop == pytest.approx(S.max_speed ** 2 / (2 * S.max_accel), abs=0.05)
    hold = loop.log[-1][1].reference                  # to the robot's pose, where it stopped
    assert np.abs(hold.vel).max() < S.stop_speed and np.allclose(hold.vel[-1], 0.0)
    assert np.linalg.norm(hold.pos[-1, :2] - loop.log[-1][3]) < 1e-9
    loop.run_until(lambda lp: lp.bp.mode is Mode.IDLE, t_max=t_last + S.release_timeout + 0.2)
    update = loop.log[-1][1]
    assert update.reference is None and update.gait is None and "released" in update.message
    assert loop.bp.counters["stops"] == 1 and loop.bp.counters["releases"] == 1
    # a plan again: walks on from the robot
    loop.planning = True
    loop.run_until(lambda lp: lp.bp.mode is Mode.TRACKING, t_max=loop.t + 0.2)
    trajectory = loop.bp.trajectory
    assert trajectory.t0 == loop.log[-1][0]
    assert np.linalg.norm(trajectory.state(trajectory.t0).pos - loop.log[-1][3]) < 1e-9


def test_the_goal_is_held_standing_and_a_new_goal_restarts():
    goal = {"xy": (2.0, 0.0)}
    loop = ClosedLoop(lambda robot: line(robot, goal["xy"]))
    loop.run_until(lambda lp: lp.bp.mode is Mode.HOLDING, t_max=10.0)
    gaits = [u.gait for _, u, _, _ in loop.log]
    assert gaits[0] == "trot" and gaits[-1] == "stand"
    update = loop.log[-1][1]
    assert update.level == "OK" and "goal reached" in update.message
    assert np.linalg.norm(loop.pos - goal["xy"]) < S.goal_tolerance
    # plans to the same goal keep it standing; the reference holds the pose with zero velocity
    t_reached = loop.t
    loop.run_until(lambda lp: lp.t >= t_reached + 3.0, t_max=20.0)
    update = loop.log[-1][1]
    assert update.mode is Mode.HOLDING and update.gait == "stand"
    assert np.abs(update.reference.vel).max() < 1e-9 and np.abs(update.reference.yaw_rate).max() < 1e-9
    assert np.linalg.norm(update.reference.pos[0, :2] - loop.pos) < 0.01
    # a new goal: trot again
    goal["xy"] = (4.0, 1.0)
    loop.run_until(lambda lp: lp.bp.mode is Mode.TRACKING, t_max=loop.t + 0.2)
    loop.run_until(lambda lp: lp.bp.mode is Mode.HOLDING, t_max=loop.t + 20.0)
    assert np.linalg.norm(loop.pos - goal["xy"]) < S.goal_tolerance
    assert loop.bp.counters["goals_reached"] == 2


def test_the_planners_hold_after_a_stop_is_not_a_goal_reached():
    """The density planner stops (a trap, no progress, a refused start) and sends one-point
    plans that hold the robot: the body planner stands there and says the planner stopped,
    counting no goal, whichever of the hold plan and the planner's status comes first."""
    # the hold plan first (a standing robot takes it as "at the goal"), the status after it
    planner = BodyPlanner(S)
    planner.set_robot(0.0, *odometry_args((1.0, 0.0), 0.0))
    planner.set_path(0.0, [[1.0, 0.0]])
    planner.set_planner_stop("local_maximum")
    update = planner.update(0.1)
    assert update.mode is Mode.HOLDING and update.gait == "stand"
    assert update.level == "WARN" and "goal reached" not in update.message
    assert "because the planner stopped (local_maximum)" in update.message
    assert planner.counters["goals_reached"] == 0
    planner.set_path(0.2, [[1.0, 0.0]])                       # further holds: still not a goal
    assert "planner stopped" in planner.update(0.3).message and planner.counters["goals_reached"] == 0
    planner.set_planner_stop("")                              # the planner plans again
    planner.set_path(0.4, line((1.0, 0.0), (3.0, 0.0)))
    assert planner.update(0.5).mode is Mode.TRACKING
    # walking: the status first, then the hold plans; the robot stops where it is
    stopped = {"at": None}

    def planner_fn(robot):
        if loop.t < 1.5:
            return line(robot, (4.0, 0.0))
        if stopped["at"] is None:
            stopped["at"] = robot.copy()
            loop.bp.set_planner_stop("no_progress")
        return np.array([stopped["at"]])

    loop = ClosedLoop(planner_fn)
    loop.run_until(lambda lp: lp.bp.mode is Mode.HOLDING, t_max=10.0)
    update = loop.log[-1][1]
    assert update.level == "WARN" and "because the planner stopped (no_progress)" in update.message
    assert loop.bp.counters["goals_reached"] == 0 and np.linalg.norm(loop.pos - (4.0, 0.0)) > 1.0


def test_without_a_plan_nothing_is_published():
    planner = BodyPlanner(S)
    planner.set_robot(0.0, *odometry_args((0.0, 0.0), 0.0))
    update = planner.update(1.0)
    assert update.reference is None and update.gait is None and update.mode is Mode.IDLE
    assert update.level == "OK" and "/cmd_vel" in update.message


def test_a_runaway_reference_is_re_anchored_on_the_robot():
    planner = BodyPlanner(S)
    planner.set_robot(0.0, *odometry_args((0.0, 0.0), 0.0))
    planner.set_path(0.0, line((0, 0), (5, 0)))
    planner.set_robot(3.0, *odometry_args((0.1, 0.0), 0.0))          # the robot did not follow
    message = planner.set_path(3.0, line((0.1, 0.0), (5, 0)))
    assert "re-anchored" in message and planner.counters["reanchors"] == 1
    state = planner.trajectory.state(3.0)
    assert np.allclose(state.pos, (0.1, 0.0)) and np.allclose(state.vel, 0.0)


def test_a_reference_does_not_run_ahead_of_a_robot_that_still_stands():
    """A late gait switch: the robot stands while plans come in. Each new plan restarts the
    reference from it once it is max_standing_lead ahead (it would otherwise reach
    max_lead = 0.5 m at full speed and the first trot step would chase it)."""
    planner = BodyPlanner(S)
    planner.set_robot(0.0, *odometry_args((0.0, 0.0), 0.0))
    planner.set_path(0.0, line((0, 0), (5, 0)))
    for k in range(1, 11):                      # 1 s of 10 Hz plans, the robot standing at the start
        t = 0.1 * k
        planner.set_robot(t, *odometry_args((0.0, 0.0), 0.0))
        planner.set_path(t, line((0, 0), (5, 0)))
        state = planner.trajectory.state(t)
        assert np.linalg.norm(state.pos) <= S.max_standing_lead + 1e-9
        assert np.linalg.norm(state.vel) < 0.25
    assert planner.counters["reanchors"] >= 1
    # a walking robot the same distance behind its reference keeps it (no re-anchor)
    walking = BodyPlanner(S)
    walking.set_robot(0.0, *odometry_args((0.0, 0.0), 0.0))
    walking.set_path(0.0, line((0, 0), (5, 0)))
    ahead = walking.trajectory.state(3.0)
    walking.set_robot(3.0, *odometry_args(ahead.pos - (0.2, 0.0), 0.0, ahead.vel))
    assert "re-anchored" not in walking.set_path(3.0, line(ahead.pos - (0.2, 0.0), (5, 0)))


def test_robot_state_from_odometry():
    yaw = 2.5
    state = robot_state(1.0, *odometry_args((1.0, 2.0), yaw, (0.3, -0.1), 0.4))
    assert state.yaw == pytest.approx(yaw) and np.allclose(state.vel, (0.3, -0.1))
    assert state.yaw_rate == pytest.approx(0.4) and np.allclose(state.pos, (1.0, 2.0))
    with pytest.raises(ValueError, match="pose.orientation"):
        robot_state(1.0, [0, 0, 0], [0, 0, 0, 0], [0, 0, 0], [0, 0, 0])


def test_a_long_path_costs_no_more_than_its_lookahead():
    """A 10 km path is cut at path_lookahead: the trajectory covers only that much, far
    beyond the stopping distance, and the robot does not stop at the cut."""
    from body_planner.core import BodyPlanner, BodyPlannerSettings, truncated
    from legged_density_planner.common import robot

    x = np.linspace(0.0, 10_000.0, 10_000)
    points = np.column_stack([x, np.zeros_like(x)])
    cut = truncated(points, 50.0)
    assert 50.0 <= cut[-1, 0] <= 51.1 and len(cut) == 51
    bp = BodyPlanner(BodyPlannerSettings(height=robot.nominal_stand()[0]))
    bp.set_robot(0.0, [0.0, 0.0, 0.27], [0, 0, 0, 1.0], [0, 0, 0], [0, 0, 0])
    bp.set_path(0.0, points)
    update = bp.update(0.05)
    assert update.gait == "trot" and update.reference is not None
    assert bp.trajectory.geometry.length <= 51.1


# ---------------------------------------------------------------------------- the sight limit
def _seen_up_to(x_seen: float):
    """A seen map where everything with x < x_seen has been seen (and nothing beyond)."""
    from legged_density_planner.common.seen_map import FREE, SeenMap

    seen = SeenMap.empty(0.0, 0.0, 30.0, 0.1)
    xs = seen.origin_x + (np.arange(seen.width) + 0.5) * seen.resolution
    seen.cells[:, xs < x_seen] = FREE
    return seen


def test_the_robot_stops_within_what_its_sensor_has_seen_and_walks_on_when_it_sees_more():
    loop = ClosedLoop(straight_to((8.0, 0.0)))
    loop.bp.set_seen_map(_seen_up_to(3.0))
    loop.run_until(lambda lp: lp.t >= 12.0, t_max=12.5)       # long enough to stop at the limit
    assert loop.bp.mode is Mode.TRACKING and loop.bp.counters["goals_reached"] == 0
    assert loop.bp.trajectory.sight_limited and "sight-limited" in loop.log[-1][1].message
    t, pos, vel, yaw, yaw_rate = loop.references()
    # each path is timed to rest where the disc of sight_radius round it would touch the unseen
    # (x >= 3); the reference rests there to within the continuity blend of the replans, which
    # starts each new path at the carrot (measured: 5.6 mm; the 5 cm between sight_radius and the
    # robot's 0.35 m cover it), never more than 1 cm into it
    assert pos[:, 0].max() + S.sight_radius <= 3.0 + 0.01
    assert pos[-1, 0] == pytest.approx(3.0 - S.sight_radius, abs=0.1)
    assert np.linalg.norm(vel[-1]) < 1e-6 and loop.pos[0] < 2.65
    speed = np.linalg.norm(vel, axis=1)
    assert speed.max() == pytest.approx(S.max_speed, abs=0.01)      # it walked at full speed before
    # the limit recedes as more is seen: the robot walks on to the goal
    loop.bp.set_seen_map(_seen_up_to(20.0))
    loop.run_until(lambda lp: lp.bp.mode is Mode.HOLDING and lp.bp.at_goal, t_max=loop.t + 20.0)
    assert np.linalg.norm(loop.pos - (8.0, 0.0)) < S.goal_tolerance
    assert loop.bp.counters["goals_reached"] == 1


def test_without_a_seen_map_nothing_is_sight_limited():
    loop = ClosedLoop(straight_to((3.0, 0.0)))
    loop.run_until(lambda lp: lp.bp.mode is Mode.HOLDING, t_max=15.0)
    assert loop.bp.counters["sight_limited"] == 0 and loop.bp.at_goal
    with pytest.raises(ValueError, match="seen map must be a SeenMap"):
        loop.bp.set_seen_map(np.zeros((3, 3), np.int8))


# ---------------------------------------------------------------------------- room to turn
FAST = BodyPlannerSettings(height=HEIGHT, max_speed=1.0, max_yaw_rate=1.5)


def _escapes(p, u, v, centre, r, lateral_accel, accel):
    """Brute force: whether a robot at p heading u at speed v clears the disc (centre, r) by a
    turn away at lateral_accel (the whole circle sampled) or by a stop at accel (the stopping
    segment sampled)."""
    rel = p - centre
    m = np.array([-u[1], u[0]])
    if m @ rel < 0:
        m = -m
    radius = v * v / lateral_accel
    phi = np.linspace(0.0, 2 * math.pi, 20001)
    circle = p + radius * (np.outer(1 - np.cos(phi), m) + np.outer(np.sin(phi), u))
    turns = np.linalg.norm(circle - centre, axis=1).min() >= r
    along = np.linspace(0.0, v * v / (2 * accel), 20001)
    stops = np.linalg.norm(p + np.outer(along, u) - centre, axis=1).min() >= r
    return turns or stops


def test_room_to_turn_is_the_fastest_speed_from_which_a_turn_or_a_stop_clears_the_disc():
    rng = np.random.default_rng(3)
    centre, r, s = np.array([1.0, -2.0]), 0.7, 1.5
    rings = np.array([[*centre, r, s]])
    checked = 0
    for _ in range(400):
        d = rng.uniform(r + 0.02, s)
        a = rng.uniform(0, 2 * math.pi)
        p = centre + d * np.array([math.cos(a), math.sin(a)])
        h = rng.uniform(0, 2 * math.pi)
        u = np.array([math.cos(h), math.sin(h)])
        cap, per_ring = room_to_turn(p[None], u[None], rings, 0.6, 0.5)
        assert per_ring[0] == cap[0]
        if not np.isfinite(cap[0]):          # heading away from the disc, or past it
            assert u @ (p - centre) >= 0 or abs(u[0] * (p - centre)[1] - u[1] * (p - centre)[0]) >= r
            assert _escapes(p, u, 3.0, centre, r, 0.6, 0.5)
            continue
        assert _escapes(p, u, 0.999 * cap[0], centre, r, 0.6, 0.5)
        if cap[0] < 2.0:         # above the trot's speeds the sampled circle (R > 6.7 m) is too coarse
            checked += 1
            assert not _escapes(p, u, 1.001 * cap[0], centre, r, 0.6, 0.5)
    assert checked > 60
    # outside the ring no cap, whatever the heading: the density does not see the disc there
    cap, per_ring = room_to_turn(np.array([[1.0 - s - 0.01, -2.0]]), np.array([[1.0, 0.0]]), rings, 0.6, 0.5)
    assert cap[0] == math.inf and per_ring[0] == math.inf


def test_the_head_on_speed_is_the_room_at_the_rings_edge():
    rings = np.array([[0.0, 0.0, 0.85, 1.85], [4.0, 1.0, 0.6, 1.1], [9.0, 0.0, 0.5, 0.6]])
    edge = np.array([[-1.85, 0.0], [4.0, -0.1], [9.0, 0.6]])
    heading = np.array([[1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])
    for k in range(3):
        cap, _ = room_to_turn(edge[k:k + 1], heading[k:k + 1], rings[k:k + 1], 0.6, 0.5)
        assert head_on_speed(rings[k:k + 1], 0.6, 0.5)[0] == pytest.approx(cap[0], rel=1e-12)
    # the paper's rings (0.5 m discs, 1.5 m sensing, both inflated by 0.35 m) leave room for 1 m/s
    # (the stop: 2 x 0.5 m/s^2 x 1 m); the lidar mapper's 0.5 m rings for about 0.7 m/s
    speeds = head_on_speed(rings, 0.6, 0.5)
    assert speeds[0] == pytest.approx(1.0, abs=1e-9)
    assert speeds[1] == pytest.approx(math.sqrt(0.5), rel=1e-12) and speeds[2] < 0.35


def _narrow_ring_world():
    """A post beside the straight way to the goal with a 0.4 m sensing ring (inflated: r 0.85 m,
    s 1.25 m): the way passes 1.1 m from its centre, through the ring."""
    planner = FeedbackPlanner()
    planner.set_obstacles([scenario.CircularObstacle((3.0, 1.1), 0.5, 0.9)])
    planner.set_goal((8.0, 0.0))
    planner.set_pose((0.0, 0.0))
    plan = planner.replan().full_plan
    assert plan.reached_goal
    return plan.points, ring_array(planner.field.obstacles)


def test_a_ring_too_narrow_for_the_speed_asked_slows_the_walk_there_and_says_so():
    raw, rings = _narrow_ring_world()
    head_on = head_on_speed(rings, FAST.max_lateral_accel, FAST.max_accel)[0]
    assert head_on == pytest.approx(math.sqrt(0.4), rel=1e-9)           # the stop: 2 x 0.5 m/s^2 x 0.4 m
    trajectory = join(smooth_path(raw, FAST), 0.0, REST, FAST, rings=rings)
    t, pos, vel, yaw, yaw_rate = sampled(trajectory)
    check_limits(t, vel, yaw_rate, FAST)
    speed = np.linalg.norm(vel, axis=1)
    moving = speed > 1e-3
    cap, _ = room_to_turn(pos[moving], vel[moving] / speed[moving, None], rings,
                          FAST.max_lateral_accel, FAST.max_accel)
    assert np.all(speed[moving] <= cap)         # from its own heading the path always has room here
    # in the ring at most the room its edge leaves (+2 cm/s: the cap is kept at the path's points,
    # 2 cm apart, and the segment across the edge accelerates from its outer point)
    in_ring = np.linalg.norm(pos - rings[0, :2], axis=1) <= rings[0, 3]
    assert in_ring.sum() > 100 and speed[in_ring].max() <= head_on + 0.02
    assert speed[in_ring].max() >= head_on - 0.02                        # and uses it
    assert speed[~in_ring].max() == pytest.approx(FAST.max_speed, rel=1e-6)      # full speed elsewhere
    assert trajectory.ring_limits == ((0, pytest.approx(head_on, rel=1e-9)),)
    # without the rings only its curvature slows the same path there (to 0.79 m/s)
    free_trajectory = join(smooth_path(raw, FAST), 0.0, REST, FAST)
    free = sampled(free_trajectory)
    free_in_ring = np.linalg.norm(free[1] - rings[0, :2], axis=1) <= rings[0, 3]
    assert np.linalg.norm(free[2], axis=1)[free_in_ring].max() > head_on + 0.1
    assert trajectory.end_time > free_trajectory.end_time + 0.1     # it costs time (0.16 s)


def test_the_body_planner_names_the_rings_that_slow_it_and_keeps_its_rings_on_bad_input():
    raw, rings = _narrow_ring_world()
    bp = BodyPlanner(FAST)
    tight = bp.set_rings(rings)
    assert len(tight) == 1 and "ring 0 at (3.00, 1.10)" in tight[0] and "from 0.63 m/s only (max_speed 1 m/s)" in tight[0]
    bp.set_robot(0.0, *odometry_args((0.0, 0.0), 0.0))
    message = bp.set_path(0.0, raw)
    assert "room to turn: at most 0.63 m/s in ring 0 at (3.00, 1.10)" in message
    assert bp.counters["ring_limited"] == 1
    update = bp.update(0.05)
    assert update.level == "OK" and "room to turn" in update.message
    described = bp.describe(0.05)
    assert described["tight_rings"] == 1 and described["ring_speed_limits"] == "0:0.63"
    for bad, words in [([[3.0, 0.1, 0.85, 0.5]], "rings[0]"), ([[3.0, math.nan, 0.85, 1.2]], "rings[0]"),
                       ([[1.0, 2.0, 3.0]], "rows (cx, cy, r, s)")]:
        with pytest.raises(ValueError, match=re.escape(words)):
            bp.set_rings(bad)
        assert bp.rings is not None and np.array_equal(bp.rings, rings)
    # at the default 0.5 m/s the same ring leaves room: nothing is slowed or named
    slow = BodyPlanner(S)
    assert slow.set_rings(rings) == []
    slow.set_robot(0.0, *odometry_args((0.0, 0.0), 0.0))
    assert "room to turn" not in slow.set_path(0.0, raw) and slow.counters["ring_limited"] == 0
    # the paper's rings leave room for 1 m/s
    paper_raw, paper_rings = density_path()
    fast = BodyPlanner(FAST)
    assert fast.set_rings(paper_rings) == []
    fast.set_robot(0.0, *odometry_args((0.0, 0.0), 0.0))
    assert "room to turn" not in fast.set_path(0.0, paper_raw)


def test_the_body_planners_kernels_are_the_python_loops_they_replaced():
    """body_planner.kernels against the loops written out here, on random data (to 1e-12)."""
    from body_planner import kernels

    def filter_loop(x, c):
        y = np.empty_like(x)
        y[0] = acc = x[0]
        for k in range(1, len(x)):
            acc = acc + c * (x[k] - acc)
            y[k] = acc
        return y

    def speed_loop(v0_squared, lim2, reach):
        v2 = np.empty(len(lim2))
        v2[0] = v0_squared
        for i in range(len(lim2) - 1):
            v2[i + 1] = min(lim2[i + 1], v2[i] + reach[i])
        v2[-1] = 0.0
        for i in range(len(lim2) - 2, -1, -1):
            v2[i] = min(v2[i], v2[i + 1] + reach[i])
        return v2

    rng = np.random.default_rng(8)
    for n in (1, 2, 7, 300):
        x = np.cumsum(rng.normal(size=n))
        for c in (0.05, 0.5, 1.0):
            np.testing.assert_allclose(kernels.first_order_filter(x, c), filter_loop(x, c), rtol=0, atol=1e-12)
            np.testing.assert_allclose(kernels.first_order_filter(x[::-1], c), filter_loop(x[::-1].copy(), c),
                                       rtol=0, atol=1e-12)     # a reversed view, as zero_phase_filter passes
        lim2 = rng.uniform(0.0, 1.0, n) ** 2
        reach = rng.uniform(0.0, 0.05, max(n - 1, 0))
        for v0_squared in (0.0, 0.09, 4.0):
            np.testing.assert_allclose(kernels.speed_squared(v0_squared, lim2, reach),
                                       speed_loop(v0_squared, lim2, reach), rtol=0, atol=1e-12)
    assert len(kernels.first_order_filter(np.zeros(0), 0.5)) == 0
