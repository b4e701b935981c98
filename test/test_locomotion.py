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


# Sim 11 s: 2 s to get up to speed, then 8 s for the mean speed to within 10 %.
def test_trots_forward_at_half_a_metre_per_second(executor):
    w = Walker(executor)
    w.start_trotting()
    w.command(vx=0.5)
    w.run_until(11.0)
    assert not w.bridge.sim.fallen
    a = w.array(t_from=3.0)                       # after the 2 s it takes to get up to speed
    duration = a[-1, 0] - a[0, 0]
    mean_speed = (a[-1, 1] - a[0, 1]) / duration
    assert mean_speed == pytest.approx(0.5, rel=0.10)
    assert abs(w.array(t_from=1.0)[:, 2]).max() < 0.3              # lateral drift
    assert w.nmpc.counters["failures"] == 0


# Sim 7 s: from 2 s on the turn rate is steady; 5 s of it is 2.5 rad, enough for 15 %.
def test_turns_in_place(executor):
    w = Walker(executor)
    w.start_trotting()
    w.command(wz=0.5)
    w.run_until(7.0)
    assert not w.bridge.sim.fallen
    a = w.array(t_from=2.0)
    turned = np.unwrap(a[:, 6])
    rate = (turned[-1] - turned[0]) / (a[-1, 0] - a[0, 0])
    assert rate == pytest.approx(0.5, rel=0.15)
    assert np.hypot(a[-1, 1] - a[0, 1], a[-1, 2] - a[0, 2]) < 0.3


# Sim 12 s: 6 s on the 1 m circle (2.4 rad), then 1 s to stop and 2 s to stand.
def test_walks_a_circle_then_stops_and_stands(executor):
    w = Walker(executor)
    w.start_trotting()
    w.command(vx=0.4, wz=0.4)        # radius 1 m
    w.run_until(9.0)
    assert not w.bridge.sim.fallen
    a = w.array(t_from=3.0)
    turned = np.unwrap(a[:, 6])
    assert turned[-1] - turned[0] > 0.4 * 6.0 * 0.85
    center = np.array([a[0, 1] - math.sin(a[0, 6]), a[0, 2] + math.cos(a[0, 6])])
    radius = np.hypot(a[:, 1] - center[0], a[:, 2] - center[1])
    assert np.abs(radius - 1.0).max() < 0.35
    # back to stand: stop, then switch the gait
    w.command(0.0, 0.0, 0.0)
    w.run_until(10.0)
    w.set_gait("stand")
    w.run_until(12.0)
    assert not w.bridge.sim.fallen and w.nmpc.ctl.gait == "stand"
    st = w.bridge.sim.state()
    assert st.foot_contact.all()
    b = w.array(t_from=11.5)
    assert np.abs(np.diff(b[:, 1:3], axis=0)).max() < 0.005        # standing still
