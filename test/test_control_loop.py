"""The control loop core (no rclpy): ticks, MPC feeds, the realtime pacer."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from centroidal_nmpc.controller import LocomotionController, LocomotionSettings
from centroidal_nmpc.feed import InlineMpcFeed, ThreadedMpcFeed
from centroidal_nmpc.reference import from_twist
from centroidal_nmpc.runner import NmpcRunner
from legged_density_planner.common import robot
from legged_density_planner.common.interfaces import RobotState
from legged_density_planner.ros import codec as ros_codec
from mujoco_bridge.loop import CommandWatchdog, ControlLoop, RealtimePacer, robot_state
from mujoco_bridge.mpc_client import MAX_RETRY_PERIOD, TopicMpcFeed
from mujoco_bridge.sim import Go1Sim
from mujoco_bridge.stand import StandController
from wbc_qp.controller import WbcController


class Recording:
    """A controller that records what it was called with and returns the stand command."""

    def __init__(self):
        self.stand = StandController()
        self.calls = []

    def update(self, state, mpc):
        self.calls.append((state.t, None if mpc is None else mpc))
        return self.stand.update(state, mpc)


class Schedule:
    """An MPC stand-in: due every ``period``; the 'output' is the time it was solved for."""

    def __init__(self, period=0.03):
        self.period, self.next_update, self.solved = period, None, []

    def due(self, t):
        return self.next_update is None or t >= self.next_update - 1e-9

    def solve(self, state):
        self.solved.append(state.t)
        self.next_update = state.t + self.period
        return state.t


def test_the_stand_controller_in_the_loop_holds_the_stance():
    sim = Go1Sim()
    loop = ControlLoop(sim, StandController())
    while sim.time < 2.0:
        assert loop.tick(wait_for_mpc=True)
    nominal, stance = robot.nominal_stand()
    assert abs(loop.state.base_pos[2] - nominal) < 0.02
    assert np.max(np.abs(loop.state.q - stance)) < 0.05
    assert not sim.fallen and sim.counters["clipped_steps"] == 0
    assert np.allclose(sim.kp, 40.0) and np.allclose(sim.kd, 1.0)   # the controller's gains reached the driver


def test_inline_mpc_is_solved_at_its_ticks_and_reaches_the_controller_the_same_tick():
    sim = Go1Sim()
    controller, schedule = Recording(), Schedule(period=0.03)
    loop = ControlLoop(sim, controller, InlineMpcFeed(schedule.due, schedule.solve))
    for _ in range(50):
        assert loop.tick(wait_for_mpc=True)
    assert schedule.solved[:4] == pytest.approx([0.0, 0.03, 0.06, 0.09])
    # every tick saw the update due at or before it, never an older one
    for t, solved_for in controller.calls:
        assert solved_for <= t + 1e-9 and t - solved_for < 0.03 - 1e-9


def test_robot_state_is_the_drivers_state():
    sim = Go1Sim()
    st = sim.state()
    rs = robot_state(st)
    assert rs.t == st.time and np.array_equal(rs.q, st.q) and np.array_equal(rs.base_lin_vel, st.base_lin_vel)
    assert np.array_equal(rs.foot_contact, st.foot_contact)


def test_loop_waits_for_a_remote_mpc_in_lockstep_and_not_in_realtime():
    class Remote:
        def __init__(self):
            self.out, self.sent = None, []

        def due(self, t):
            return self.out is None or t >= self.out + 0.03 - 1e-9

        def submit(self, state):
            self.sent.append(state.t)

        def ready(self, t):
            return self.out is not None and t < self.out + 0.03 - 1e-9

        def latest(self):
            return self.out

    sim = Go1Sim()
    remote = Remote()
    loop = ControlLoop(sim, Recording(), remote)
    assert not loop.tick(wait_for_mpc=True) and not loop.tick(wait_for_mpc=True)
    assert remote.sent == [0.0]            # submitted once for the tick, not again while waiting
    remote.out = 0.0                       # the solution for t = 0 comes back
    assert loop.tick(wait_for_mpc=True)
    assert sim.time == pytest.approx(0.002)
    for _ in range(20):                    # realtime: goes on with the newest output
        assert loop.tick(wait_for_mpc=False)
    assert remote.sent[1] == pytest.approx(0.03)


def test_threaded_mpc_runs_beside_the_loop_and_never_queues():
    gate = threading.Event()
    schedule = Schedule(period=0.03)

    def slow_solve(state):
        gate.wait(5.0)
        return schedule.solve(state)

    feed = ThreadedMpcFeed(schedule.due, slow_solve)
    sim = Go1Sim()
    loop = ControlLoop(sim, Recording(), feed)
    try:
        assert not loop.tick(wait_for_mpc=False)      # no output yet: the loop does not start
        assert not feed.due(0.0)                      # being solved: no second update is due
        gate.set()
        assert feed.wait_idle(5.0)
        assert feed.latest() == 0.0
        for _ in range(40):
            assert loop.tick(wait_for_mpc=False)
        assert feed.wait_idle(5.0)
        assert schedule.solved[0] == 0.0 and len(schedule.solved) >= 2
        assert np.all(np.diff(schedule.solved) >= 0.03 - 1e-9)
    finally:
        feed.close()


def test_a_failing_threaded_solve_is_raised_in_the_loops_thread():
    calls = []

    def solve(state):
        calls.append(state.t)
        if len(calls) > 1:
            raise RuntimeError("solver exploded")
        return state.t

    feed = ThreadedMpcFeed(lambda t: True, solve)
    try:
        feed.submit(robot_state(Go1Sim().state()))
        assert feed.wait_idle(5.0)
        feed.submit(robot_state(Go1Sim().state()))
        assert feed.wait_idle(5.0)
        assert isinstance(feed.error, RuntimeError)
        # the loop hears of it at once (a realtime run had stood in the safe stand without a word)
        for ask in (feed.latest, lambda: feed.due(0.0)):
            with pytest.raises(RuntimeError, match="the NMPC worker thread failed: RuntimeError..solver exploded"):
                ask()
    finally:
        feed.close()


def test_pacer_steps_with_the_wall_clock_and_drops_a_backlog():
    pacer = RealtimePacer(control_dt=0.002, max_catch_up=5)
    pacer.start(100.0, 0.0)
    assert pacer.ticks_due(100.0, 0.0) == 0
    assert pacer.ticks_due(100.0021, 0.0) == 1
    assert pacer.ticks_due(100.0061, 0.0) == 3 and pacer.overruns == 1
    assert pacer.next_due(0.004) == pytest.approx(100.006)
    # 50 ticks late: one tick now, the rest given up; simulated time slows instead of bursting
    assert pacer.ticks_due(100.1, 0.0) == 1
    assert pacer.dropped_ticks == 49 and pacer.max_catch_up_ticks == 50
    assert pacer.dropped_after_start == 0               # in the first second of sim time
    assert pacer.ticks_due(100.1, 0.002) == 0          # caught up from the new reference
    assert pacer.ticks_due(100.1021, 0.002) == 1
    # after the first second: counted apart too
    pacer.start(200.0, 1.0)
    assert pacer.ticks_due(200.02, 1.0) == 1 and pacer.dropped_ticks == 58 and pacer.dropped_after_start == 9
    assert pacer.counters() == {"overruns": 3, "max_catch_up_ticks": 50, "dropped_ticks": 58,
                                "dropped_ticks_after_1s": 9}


def test_pacer_and_watchdog_refuse_bad_settings_and_expire():
    with pytest.raises(ValueError, match="control_dt"):
        RealtimePacer(control_dt=0.0)
    with pytest.raises(ValueError, match="max_catch_up"):
        RealtimePacer(control_dt=0.002, max_catch_up=0)
    dog = CommandWatchdog(timeout=2.0, last_progress=10.0)
    assert not dog.expired(11.9) and dog.expired(12.1)
    dog.progress(12.1)
    assert not dog.expired(13.0)


def test_spin_until_idle_drains_every_queued_message(ros_context):
    """rclpy's zero-timeout wait yields one message per subscription per wait set: a
    lockstep batch that published several must still see all of them before the next."""
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from std_msgs.msg import Int32

    from legged_density_planner.ros.qos import RELIABLE
    from legged_density_planner.ros.spin import spin_until_idle

    executor = SingleThreadedExecutor(context=ros_context)
    a, b = Node("a", context=ros_context), Node("b", context=ros_context)
    got = []
    pub = a.create_publisher(Int32, "/n", RELIABLE)
    b.create_subscription(Int32, "/n", lambda m: got.append(m.data), RELIABLE)
    for node in (a, b):
        executor.add_node(node)
    try:
        while pub.get_subscription_count() == 0:
            executor.spin_once(timeout_sec=0.01)
        for batch in range(3):
            for i in range(5):
                pub.publish(Int32(data=10 * batch + i))
            assert spin_until_idle(executor) >= 5
            assert got[-5:] == [10 * batch + i for i in range(5)]
    finally:
        executor.shutdown()
        a.destroy_node()
        b.destroy_node()


class SilentFeed:
    """A remote MPC feed that answers only while ``alive``: its outputs carry t0 (``answer``)."""

    def __init__(self):
        self.alive, self.out, self.submitted = True, None, []

    def due(self, t):
        return True

    def submit(self, state):
        self.submitted.append(state.t)
        if self.alive:
            self.out = type("Out", (), {"t0": state.t})()

    def ready(self, t):
        return self.alive and self.out is not None

    def latest(self):
        return self.out


def test_a_lost_mpc_means_the_safe_stand_until_it_answers_again():
    sim = Go1Sim()
    controller, feed = Recording(), SilentFeed()
    loop = ControlLoop(sim, controller, feed)
    for _ in range(10):
        assert loop.tick(wait_for_mpc=True)
    feed.alive = False                                  # killed: lockstep would wait for ever
    assert not loop.tick(wait_for_mpc=True)
    loop.mpc_lost_at("no MPC update")
    assert loop.mpc_lost.startswith(f"t = {sim.time:.3f} s: no MPC update")
    n = len(controller.calls)
    for _ in range(100):                                # 0.2 s: the loop goes on, the controller without MPC
        assert loop.tick(wait_for_mpc=True)
    assert all(mpc is None for _, mpc in controller.calls[n:])
    assert len(feed.submitted) >= 100                   # still fed: a restarted MPC hears the state
    feed.alive = True                                   # restarted: its next answer is fresh
    assert loop.tick(wait_for_mpc=True) and loop.mpc_lost == ""
    assert controller.calls[-1][1] is feed.out


class _Wbc:
    """The WBC core as the loop's controller (the node's adapter does the same)."""

    def __init__(self):
        self.core = WbcController()

    def update(self, state, mpc):
        return self.core.update(state, mpc).command


@pytest.mark.slow
@pytest.mark.parametrize("speed, phase, settle", [(0.5, 0.0, 0.6), (0.5, 0.08, 0.6), (0.5, 0.16, 0.6),
                                                  (1.0, 0.0, 1.3), (1.0, 0.12, 1.3)])
def test_the_safe_stand_after_an_mpc_loss_while_trotting_stands_still(speed, phase, settle):
    """Issue 23: the NMPC stops answering (its feed is dead) while the robot trots toward
    ``speed`` (0.5 m/s: the default; 1 m/s: still accelerating, about 0.85 m/s), at points of
    the trot's half period (0.24 s); the loop steps on the last output for 0.08 s (the lockstep
    timeouts of a killed NMPC process) before it gives the MPC up. The WBC's safe stand (its
    default gains) then stands: no fall, all four feet down and the trunk still (no 0.2 s window
    faster than 0.1 m/s, the fault run's measure) from ``settle`` s after the loss on, at the
    stand height from +0.3 s. With the old damping (stand_kd 1) the robot fell after a loss at
    1 m/s, and at 0.5 m/s a foot still lifted and the trunk still moved well after +0.6 s
    (README "Faults", the safe stand's damping)."""
    sim, runner = Go1Sim(), NmpcRunner(LocomotionSettings())
    dead = False

    def solve(state):
        runner.set_cmd_vel(speed if state.t > 0.3 else 0.0, 0.0, 0.0, state.t)
        return runner.update(state).output

    loop = ControlLoop(sim, _Wbc(), InlineMpcFeed(lambda t: not dead and runner.due(t), solve))
    t_kill = 2.0 + phase
    t, feet, xy, z = [], [], [], []
    while sim.time < t_kill + settle + 0.6:
        dead = sim.time >= t_kill
        if sim.time >= t_kill + 0.08 and not loop.mpc_lost:
            loop.mpc_lost_at("no MPC update")
        assert loop.tick(wait_for_mpc=True)
        t.append(loop.state.time)
        feet.append(loop.state.foot_contact.copy())
        xy.append(loop.state.base_pos[:2].copy())
        z.append(loop.state.base_pos[2])
    t, feet, xy, z = np.array(t), np.array(feet), np.array(xy), np.array(z)
    assert loop.mpc_lost and not sim.fallen
    assert np.hypot(*(xy[np.searchsorted(t, t_kill)] - xy[0])) > 0.5       # it was trotting
    settled = t >= t_kill + settle
    assert feet[settled].all(), t[settled][~feet[settled].all(axis=1)] - t_kill
    w = 100                                                               # ticks in 0.2 s
    v = np.hypot(*(xy[w:] - xy[:-w]).T) / (t[w:] - t[:-w])
    assert np.all(v[t[:-w] >= t_kill + settle] < 0.1)
    nominal, _ = robot.nominal_stand()
    assert np.all(np.abs(z[t >= t_kill + 0.3] - nominal) < 0.03)


@pytest.mark.parametrize("mode, mpc, budget_ms", [("lockstep", None, 0.0), ("realtime", None, 30.0),
                                                 ("realtime", "inline", 30.0)])
def test_the_composed_nmpcs_budget_follows_the_loops_clock(ros_context, mode, mpc, budget_ms):
    """Issue 27 #3 by default: the NMPC composed into a realtime loop (a worker thread, or inline)
    has the update period (dt) as its budget; in lockstep none, so the run stays repeatable."""
    from legged_density_planner.stack.control_loop import compose

    loop = compose({"bridge": {"mode": mode, "state_source": "ground_truth"}}, mpc, context=ros_context)
    try:
        assert loop.nmpc.p["mode"] == mode
        assert loop.nmpc.runner.ctl.settings.mpc.time_budget_ms == pytest.approx(budget_ms)
    finally:
        loop.close()
        for node in loop.nodes:
            node.destroy_node()


def test_the_topic_feed_sends_a_state_again_after_one_update_period_not_every_tick():
    """The feed of ``--processes`` (its NMPC in another process): an update's state goes out
    once; unanswered, it goes out again after one update period of the last solution (a lost
    state, a restarted NMPC), not at every control tick while the NMPC solves. Before the
    first solution it is sent again every ``retry_after``."""
    class Node:
        def create_subscription(self, msg_type, topic, callback, qos, raw=False):
            assert raw             # the solution is read from its CDR bytes
            self.on_solution = callback

    class Refusals:
        def __init__(self):
            self.reasons = []

        def refuse(self, topic, reason):
            self.reasons.append(reason)

    height, stand = robot.nominal_stand()
    clock = {"t": 0.0}

    def state(t):
        return RobotState(t, np.array([0.0, 0.0, height]), np.array([0, 0, 0, 1.0]), np.zeros(3), np.zeros(3),
                          stand, np.zeros(12), np.ones(4, bool))

    ctl, node, refusals, sent = LocomotionController(), Node(), Refusals(), []
    feed = TopicMpcFeed(node, lambda: sent.append(clock["t"]), retry_after=0.002, refusals=refusals,
                        robot_state=lambda: state(clock["t"]), now=lambda: clock["t"])

    def solve(t0, period):
        ref = from_twist(t0, (0.0, 0.0), 0.0, (0.0, 0.0), 0.0, ctl.base_height, 1.0, 0.03)
        node.on_solution(ros_codec.mpc_solution_bytes(ctl.update(state(t0), ref), t0 + period))

    def run_to(t_end):
        """Tick at 500 Hz to ``t_end``, submitting what the feed says is due."""
        while clock["t"] < t_end - 1e-9:
            clock["t"] = round(clock["t"] + 0.002, 9)
            if feed.due(clock["t"]):
                feed.submit(state(clock["t"]))

    assert feed.due(0.0)
    feed.submit(state(0.0))
    run_to(0.006)                                   # no solution yet: again every retry_after
    assert sent == pytest.approx([0.0, 0.002, 0.004, 0.006])
    solve(0.006, 0.03)                              # the answer to the last one: next update at 0.036
    assert feed.ready(0.006) and feed.retry_period() == pytest.approx(0.03)
    del sent[:]
    run_to(0.1)                                     # submitted at 0.036, unanswered: again at 0.066, 0.096
    assert sent == pytest.approx([0.036, 0.066, 0.096])
    solve(0.096, 0.01)                              # 100 Hz: its period is the wait
    del sent[:]
    run_to(0.13)
    assert sent == pytest.approx([0.106, 0.116, 0.126])
    solve(0.126, 5.0)                               # an absurd period is not waited for
    assert feed.retry_period() == MAX_RETRY_PERIOD
    assert refusals.reasons == []
