"""The control loop the ros2_control way, and its clocks (no rclpy).

Every control tick the loop reads the driver's state (the hardware interface's
``read``), makes the controllers' state from it (with a state estimator from the
sensors; without one, the simulator's ground truth), hands it to the MPC feed when an MPC update is due, calls the controller
with the state and the newest MPC output (a controller's ``update``), and writes the
command to the driver, which steps the physics one control period (``write``). No
message passes between them: state and command are objects.

Pacing: in lockstep the caller steps the loop as fast as the work allows; in
realtime :class:`RealtimePacer` says how many ticks the wall clock asks for and drops
a backlog beyond ``max_catch_up`` ticks, so that simulated time slows (the real-time
factor drops, as in Gazebo) instead of the physics running ahead.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from legged_density_planner.common.interfaces import (Estimate, JointCommand, LegCommand, MpcFeed, MpcOutput,
                                                      RobotState, TickController, TickEstimator)
from legged_density_planner.common.timing import UpdateTimer
from legged_density_planner.common.validation import integer_at_least, positive_number
from legged_density_planner.ros.cdr import stamped_seconds
from mujoco_bridge.sim import Go1Sim, SimState


def robot_state(st: SimState) -> RobotState:
    """What the controllers see of the driver's state (here the simulator's ground truth), at
    the time its messages are stamped with (the simulator's sum of physics steps rounded to ns)."""
    return RobotState(t=stamped_seconds(st.time), base_pos=st.base_pos, base_quat=st.base_quat,
                      base_lin_vel=st.base_lin_vel, base_ang_vel=st.base_ang_vel, q=st.q, dq=st.dq, foot_contact=st.foot_contact)


def planned_stance(mpc: MpcOutput | None, t: float):
    """The stance (4,) the MPC's schedule has at ``t``, or None without an MPC output."""
    return None if mpc is None else mpc.contacts_at(t)


class ControlLoop:
    """One Go1 driver, one controller called every tick, one MPC feed at its own rate."""

    def __init__(self, sim: Go1Sim, controller: TickController, mpc: MpcFeed | None = None,
                 estimator: TickEstimator | None = None):
        self.sim, self.controller, self.mpc, self.estimator = sim, controller, mpc, estimator
        self.state: SimState = sim.state()
        self.estimate: Estimate | None = None     # the estimator's output of the current tick
        self.fault = ""    # the first estimator fault: it latches the safe stand (a safety checker's way)
        if estimator is not None:
            self.controller_state()                 # the estimate of the first state, for its topics
        self.mpc_lost = ""   # lockstep: why the MPC was given up on ("" while it answers); see mpc_lost_at
        self.mpc_back_within = 0.1   # s of sim time: a new output this fresh ends mpc_lost
        self._lost_t0 = -math.inf
        self.command: LegCommand | None = None
        self.command_time: float | None = None   # the state time the command answers
        self._submitted_at: float | None = None
        self._gains = None
        self.physics_timer = UpdateTimer()   # the driver's physics steps of each tick

    def refresh(self) -> SimState:
        """Re-read the driver's state (after a reset or a change outside the loop)."""
        self.state = self.sim.state()
        self._submitted_at = None
        return self.state

    def _feed_mpc(self, rs: RobotState) -> None:
        if self.mpc is not None and self._submitted_at != rs.t and self.mpc.due(rs.t):
            self._submitted_at = rs.t
            self.mpc.submit(rs)

    def controller_state(self) -> tuple[RobotState, str]:
        """The state the controllers get this tick and the estimator's fault ("" if none): the
        estimate from the sensors (with the latest MPC output's planned stance), or the ground
        truth without an estimator."""
        if self.estimator is None:
            return robot_state(self.state), ""
        latest = self.mpc.latest() if self.mpc is not None else None
        est = self.estimator.update(self.state.sensors,
                                    planned_stance(latest, stamped_seconds(self.state.time)))
        self.estimate = est
        if est is None:
            return robot_state(self.state), "no estimate yet: the first sensor readings were bad"
        return est.state, est.fault

    def tick(self, wait_for_mpc: bool) -> bool:
        """One control tick. Returns False without stepping when it has to wait: for the MPC
        update due now (``wait_for_mpc``, lockstep), or for the first MPC output, or when the
        controller has no command yet. Once the estimator has reported a fault the MPC is not
        fed and the controller is called without an MPC output (its safe stand), for the rest
        of the run: a robot whose state was lost does not walk on by itself."""
        rs, fault = self.controller_state()
        if fault and not self.fault:
            self.fault = f"t = {rs.t:.3f} s: {fault}"
        if self.fault:
            cmd = self.controller.update(rs, None)
            if cmd is None:
                return False
            self._apply_and_step(cmd, rs.t)
            return True
        self._feed_mpc(rs)
        if self.mpc_lost:
            latest = self.mpc.latest()
            if latest is not None and latest.t0 > self._lost_t0 and rs.t - latest.t0 <= self.mpc_back_within + 1e-9:
                self.mpc_lost = ""          # it answers again: the walk resumes (and lockstep waits again)
            else:
                cmd = self.controller.update(rs, None)     # the controller's safe stand
                if cmd is None:
                    return False
                self._apply_and_step(cmd, rs.t)
                return True
        if self.mpc is not None:
            if wait_for_mpc and not self.mpc.ready(rs.t):
                return False
            mpc_out = self.mpc.latest()
            if mpc_out is None:
                return False
        else:
            mpc_out = None
        cmd = self.controller.update(rs, mpc_out)
        if cmd is None:
            return False
        self._apply_and_step(cmd, rs.t)
        return True

    def mpc_lost_at(self, reason: str) -> None:
        """Give up waiting for the MPC (lockstep: it did not answer): from this tick the loop steps
        with the controller's safe stand, feeding the MPC at its due ticks, until an output at
        most ``mpc_back_within`` old and newer than the last before the loss comes."""
        if self.mpc is not None and not self.mpc_lost:
            self.mpc_lost = f"t = {self.state.time:.3f} s: {reason}"
            latest = self.mpc.latest()
            self._lost_t0 = -math.inf if latest is None else latest.t0

    def _apply_and_step(self, cmd: LegCommand, t: float) -> None:
        self.apply(cmd, t)
        t0 = time.perf_counter()
        self.state = self.sim.step_control()
        self.physics_timer.add((time.perf_counter() - t0) * 1e3)
        if self.estimator is not None:
            self.controller_state()       # the estimate goes with the state (its topics); the next tick reuses it

    def apply(self, cmd: LegCommand, t: float) -> None:
        """Write a command (and its gains, when they changed) to the driver."""
        gains = (cmd.kp, cmd.kd)
        if self._gains is None or not (np.array_equal(gains[0], self._gains[0])
                                       and np.array_equal(gains[1], self._gains[1])):
            self.sim.set_gains(cmd.kp, cmd.kd)
            self._gains = (np.array(cmd.kp, float), np.array(cmd.kd, float))
        self.sim.set_command(JointCommand(cmd.q, cmd.qd, cmd.tau, t))
        self.command, self.command_time = cmd, t


START_S = 1.0       # sim s: the pacer's start-up (RealtimePacer.dropped_after_start counts after it)


@dataclass
class RealtimePacer:
    """How many control ticks the wall clock asks for now.

    Tick k is due at wall time ``wall0 + (k - k0) dt``. When more than ``max_catch_up``
    ticks are due at once, the backlog beyond one tick is dropped (the reference point is
    moved): simulated time slows instead of the physics stepping ahead in a burst.
    ``dropped_after_start`` counts those given up from sim time ``START_S`` on (issue 23's
    target: none after the first second, whose start-up work the stages do only once).
    """

    control_dt: float
    max_catch_up: int = 5
    wall0: float = math.nan
    sim0: float = 0.0
    overruns: int = 0            # calls that found more than one tick due
    max_catch_up_ticks: int = 0  # the most ticks due at one call
    dropped_ticks: int = 0       # ticks given up (simulated time slowed by dropped_ticks * dt)
    dropped_after_start: int = 0  # of those, the ticks given up at sim time START_S or later

    def __post_init__(self):
        positive_number("control_dt", self.control_dt)
        integer_at_least("max_catch_up", self.max_catch_up, 1)

    def start(self, wall: float, sim_time: float) -> None:
        """Tick at ``sim_time`` is due at ``wall`` (the clock starts, or restarts after a wait)."""
        self.wall0, self.sim0 = wall, sim_time

    @property
    def started(self) -> bool:
        return not math.isnan(self.wall0)

    def ticks_due(self, wall: float, sim_time: float) -> int:
        """Ticks to step now for the simulation at ``sim_time`` to catch up with ``wall``."""
        target = self.sim0 + (wall - self.wall0)
        due = int(math.floor((target - sim_time) / self.control_dt + 1e-9))
        if due <= 0:
            return 0
        if due > 1:
            self.overruns += 1
            self.max_catch_up_ticks = max(self.max_catch_up_ticks, due)
        if due > self.max_catch_up:
            self.dropped_ticks += due - 1
            if sim_time >= START_S - 1e-9:
                self.dropped_after_start += due - 1
            self.start(wall, sim_time + self.control_dt)   # one tick now, the rest is given up
            return 1
        return due

    def counters(self) -> dict:
        """The counters as ``/bridge/status`` and ``summary.json`` name them."""
        return {"overruns": self.overruns, "max_catch_up_ticks": self.max_catch_up_ticks,
                "dropped_ticks": self.dropped_ticks, "dropped_ticks_after_1s": self.dropped_after_start}

    def next_due(self, sim_time: float) -> float:
        """Wall time at which the tick after ``sim_time`` is due."""
        return self.wall0 + (sim_time + self.control_dt - self.sim0)


@dataclass
class CommandWatchdog:
    """Lockstep with an external controller: how long (wall) the driver has waited for the
    command of the current tick. Never silent: ``expired`` says when to free-run."""

    timeout: float
    last_progress: float = 0.0
    expirations: int = 0

    def progress(self, wall: float) -> None:
        self.last_progress = wall

    def expired(self, wall: float) -> bool:
        return wall - self.last_progress > self.timeout
