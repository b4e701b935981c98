"""The Go1 stands, trots, turns and stops in MuJoCo through the ROS nodes (lockstep, in process)."""

import math

import numpy as np
import pytest

from legged_density_planner.common import robot
from stack_helpers import Walker

pytestmark = pytest.mark.slow


# Sim 5 s: the stand is judged from 1 s on, after the start's settling, over 4 s.
def test_stands_for_five_seconds(executor):
    w = Walker(executor)
    w.run_until(5.0)
    a = w.array(t_from=1.0)
    nominal, _ = robot.nominal_stand()
    assert not w.bridge.sim.fallen
    assert np.abs(a[:, 3] - nominal).max() < 0.02
    assert np.degrees(np.abs(a[:, 4:6])).max() < 3.0
    assert w.nmpc.counters["failures"] == 0 and w.wbc.counters["safe_stand_ticks"] == 0


# Sim 6.5 s: 0.5 s of stand, then 12 trot cycles (0.48 s each) for the drift bound.
def test_trots_in_place_for_six_seconds(executor):
    w = Walker(executor)
    w.run_until(0.5)
    w.set_gait("trot")
    w.run_until(6.5)
    a = w.array(t_from=1.0)
    assert not w.bridge.sim.fallen
    assert np.hypot(a[-1, 1] - a[0, 1], a[-1, 2] - a[0, 2]) < 0.3     # stays in place
    assert np.degrees(np.abs(a[:, 4:6])).max() < 10.0
    assert w.bridge.sim.counters["clipped_steps"] == 0


# Sim 10.5 s: a step of /cmd_vel to 1 m/s at 0.5 s while standing, the trot asked for at 0.7 s
# (followed at cmd_accel 0.5 m/s^2: full speed from about 3 s), 4 s at it, a step back to 0 at
# 7 s (standing still from 9 s), the stand gait at 9.5 s.
def test_speed_steps_to_one_metre_per_second_and_back(executor):
    w = Walker(executor)
    w.run_until(0.5)
    w.command(vx=1.0)                       # the stand holds its reference at the robot
    w.run_until(0.7)
    assert np.hypot(*w.array(t_from=0.5)[:, 1:3].T).max() < 0.02
    w.set_gait("trot")                      # stand to trot under a command
    w.run_until(7.0)
    assert not w.bridge.sim.fallen
    a = w.array(t_from=3.5)
    mean_speed = (a[-1, 1] - a[0, 1]) / (a[-1, 0] - a[0, 0])
    assert mean_speed == pytest.approx(1.0, rel=0.05)
    ramp = w.array(t_from=1.0)
    ramp = ramp[ramp[:, 0] < 2.0]
    assert ramp[:, 7].max() < 0.8                                   # the step is followed, not jumped
    w.command(0.0, 0.0, 0.0)
    w.run_until(9.5)
    w.set_gait("stand")
    w.run_until(10.5)
    assert not w.bridge.sim.fallen and w.nmpc.ctl.gait == "stand"
    b = w.array(t_from=10.0)
    assert np.abs(np.diff(b[:, 1:3], axis=0)).max() < 0.005        # standing still
    walked = w.array(t_from=1.0)
    assert abs(walked[:, 2]).max() < 0.15                           # lateral drift over 6 m
    assert np.degrees(np.abs(walked[:, 4:6])).max() < 10.0
    assert w.nmpc.counters["failures"] == 0 and w.bridge.sim.counters["clipped_steps"] == 0


# Sim 6 s: the NMPC updated at 100 Hz (update_period 0.01) over a 1 s horizon, 34 nodes of 0.03 s
# (multiple shooting: over 1 s the single-shooting linearisation about a rollout fell); 1 m/s from
# 1 s, judged from 3.5 s (full speed), 2.5 s of it.
def test_trots_at_one_metre_per_second_with_the_nmpc_at_100_hz_over_one_second(executor):
    w = Walker(executor, nmpc={"update_period": 0.01, "nodes": 34})
    w.start_trotting()
    w.command(vx=1.0)
    w.run_until(6.0)
    assert not w.bridge.sim.fallen
    a = w.array(t_from=3.5)
    assert (a[-1, 1] - a[0, 1]) / (a[-1, 0] - a[0, 0]) == pytest.approx(1.0, rel=0.05)
    assert abs(w.array(t_from=1.0)[:, 2]).max() < 0.1
    assert w.nmpc.counters["updates"] == pytest.approx(6.0 / 0.01, abs=3)
    assert w.nmpc.counters["failures"] == 0 and w.bridge.sim.counters["clipped_steps"] == 0


# Sim 8.5 s: 1 rad/s on a zero linear /cmd_vel from 1 s (reached at 1.7 s); from 2 s on, 6.5 s
# of it: more than a full turn, over which the drift is judged.
def test_turns_in_place_at_one_radian_per_second(executor):
    w = Walker(executor)
    w.start_trotting()
    w.command(wz=1.0)
    w.run_until(8.5)
    assert not w.bridge.sim.fallen
    a = w.array(t_from=2.0)
    turned = np.unwrap(a[:, 6])
    assert turned[-1] - turned[0] > 2 * math.pi
    rate = (turned[-1] - turned[0]) / (a[-1, 0] - a[0, 0])
    assert rate == pytest.approx(1.0, rel=0.05)
    assert np.hypot(a[:, 1] - a[0, 1], a[:, 2] - a[0, 2]).max() < 0.05     # drift within 5 cm
    assert w.nmpc.counters["failures"] == 0 and w.bridge.sim.counters["clipped_steps"] == 0


# Sim 13 s: /cmd_vel 1 m/s and 0.6 rad/s (a 1.67 m radius, 0.6 m/s^2 of centripetal acceleration:
# max_lateral_accel) from 1 s, steady from 3 s; 5.5 s of it from 3.5 s (3.3 rad),
# then the stand asked for at 1 m/s, the command still on: about 2 s to slow down, then the stand.
def test_walks_a_circle_at_one_metre_per_second_then_stops_and_stands(executor):
    w = Walker(executor)
    w.start_trotting()
    w.command(vx=1.0, wz=0.6)
    w.run_until(9.0)
    assert not w.bridge.sim.fallen
    a = w.array(t_from=3.5)
    turned = np.unwrap(a[:, 6])
    assert turned[-1] - turned[0] == pytest.approx(0.6 * (a[-1, 0] - a[0, 0]), rel=0.05)
    x, y = a[:, 1], a[:, 2]                   # the circle walked (a least-squares fit): round and 1.67 m
    cx, cy, c = np.linalg.lstsq(np.column_stack([2 * x, 2 * y, np.ones_like(x)]), x ** 2 + y ** 2, rcond=None)[0]
    radius = math.sqrt(c + cx ** 2 + cy ** 2)
    assert radius == pytest.approx(1.0 / 0.6, rel=0.08)
    assert np.abs(np.hypot(x - cx, y - cy) - radius).max() < 0.05
    assert np.degrees(np.abs(a[:, 4:6])).max() < 10.0
    # the stand asked for while walking at 1 m/s: held (the command set aside) until the robot is slow
    w.set_gait("stand")
    w.run_until(13.0)
    assert not w.bridge.sim.fallen and w.nmpc.ctl.gait == "stand" and w.nmpc.counters["held_stands"] == 1
    st = w.bridge.sim.state()
    assert st.foot_contact.all()
    b = w.array(t_from=12.5)
    assert np.abs(np.diff(b[:, 1:3], axis=0)).max() < 0.005        # standing still
    assert w.nmpc.counters["failures"] == 0 and w.bridge.sim.counters["clipped_steps"] == 0
