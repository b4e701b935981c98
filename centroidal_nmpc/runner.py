"""The NMPC stage's policy around the controller: inputs, reference choice, update schedule.

An :class:`NmpcRunner` takes the stage's inputs (body reference, /cmd_vel, gait
requests) from one thread and runs the updates from another. Each update tracks the
body planner's reference while it is at most ``reference_timeout`` old, else the
integrated teleoperation twist (zero once /cmd_vel is older than ``cmd_vel_timeout``).
Updates are due every MPC ``dt`` of sim time. A failed solve keeps the controller's
shifted previous solution; repeated failures request a stand.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from centroidal_nmpc.controller import LocomotionController, LocomotionSettings
from centroidal_nmpc.gait import make_gait
from centroidal_nmpc.model import CentroidalModel
from centroidal_nmpc.reference import TwistIntegrator
from legged_density_planner.common.interfaces import BaseReference, MpcOutput, RobotState
from legged_density_planner.common.timing import UpdateTimer
from legged_density_planner.common.validation import finite_number

GAITS = ("stand", "trot", "pace", "walk")
MAX_REFERENCE_OFFSET = 2.0   # m between a body reference at its receipt and the robot's last base
COUNTERS = ("updates", "failures", "clamped_cmd_vel", "rejected_inputs", "body_references", "held_gait_starts",
            "resumed_gaits", "held_stands")
# A stand asked for while the robot walks faster than this (m/s, or turns faster than
# STAND_YAW_RATE rad/s) waits: the /cmd_vel reference is brought to rest (at cmd_accel) and the
# stand starts once the robot is slower. Asked for at 1 m/s, the stand planted four feet under a
# trunk still moving at 1 m/s: six failed updates in a row, and the robot fell 0.9 s later.
# A safe stand after repeated failures is not held (the MPC is what is failing).
STAND_SPEED = 0.1
STAND_YAW_RATE = 0.3
# A walking gait starts from the stand only after this many updates in a row, each at most
# STEADY_GAP_NODES MPC dt after the one before: the loop is following the MPC. A restarted NMPC
# solved once while the control loop held its safe stand without it, then 0.21 s of sim later;
# its trot had begun at that first update, so the robot the loop handed back was standing
# while the schedule was mid-trot (predicted tilts of 30-40 rad and an infeasible QP; in CI a predicted
# roll of -2049.6 rad went out).
STEADY_UPDATES = 3
STEADY_GAP_NODES = 3
# After repeated failures asked for the safe stand, the gait asked for before is taken up again
# once this many updates in a row have solved. A restarted NMPC whose first five updates failed
# (ProxSuite's PRIMAL_INFEASIBLE) stood from then on while the body planner still asked for a
# trot, and, following its moving reference on four planted feet, leant the trunk 0.5 m
# forward over them until it fell (a fault-run test, one run in four).
RESUME_AFTER_SOLVED = 10


@dataclass(frozen=True)
class RunnerSettings:
    """Teleoperation limits (|vx|, |vy| in m/s, |wz| in rad/s; ``max_lateral_accel`` m/s^2 on
    |v| |wz|, the centripetal acceleration of the arc: at 1 m/s the trot held 0.7 m/s^2 for 25 s
    and fell at 0.75 and 0.8 within 25 s), how fast the teleoperation twist may change
    (``cmd_accel`` m/s^2, ``cmd_yaw_accel`` rad/s^2) and input timeouts (sim s)."""

    max_vx: float = 1.0
    max_vy: float = 0.5
    max_wz: float = 1.5
    cmd_vel_timeout: float = 0.5
    reference_timeout: float = 1.0
    cmd_accel: float = 0.5
    cmd_yaw_accel: float = 1.5
    max_lateral_accel: float = 0.6

    def __post_init__(self):
        for name in ("max_vx", "max_vy", "max_wz"):
            if finite_number(name, getattr(self, name)) < 0.0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)!r}")
        for name in ("cmd_vel_timeout", "reference_timeout", "cmd_accel", "cmd_yaw_accel", "max_lateral_accel"):
            if finite_number(name, getattr(self, name)) <= 0.0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")


class LogEvent(NamedTuple):
    """A line for the node to log: level 'info' | 'warning' | 'error'; throttle_s > 0: an error to
    rate-limit (at most one per throttle_s)."""

    level: str
    text: str
    throttle_s: float = 0.0


@dataclass(frozen=True)
class NmpcUpdate:
    output: MpcOutput
    next_update: float          # sim time the next update is due at
    reference_source: str       # "body_planner" | "cmd_vel"
    events: tuple[LogEvent, ...]


class NmpcRunner:
    """LocomotionController + TwistIntegrator + the stage's inputs, counters and schedule.

    Thread safety: the ``set_*``/``request_gait``/``configure`` inputs may come from one
    thread while ``update`` runs in another; the inputs are copied under a lock and the
    solve runs outside it. ``update`` itself is not reentrant (one worker)."""

    def __init__(self, settings: LocomotionSettings, limits: RunnerSettings | None = None,
                 model: CentroidalModel | None = None):
        if settings.gait not in GAITS:
            raise ValueError(f"gait must be one of {list(GAITS)}, got {settings.gait!r}")
        make_gait("trot", settings.period, settings.duty)      # validates period and duty
        self.ctl = LocomotionController(settings, model)
        self._limits = limits or RunnerSettings()
        self.teleop = TwistIntegrator()     # its accelerations: the limits', set at each update (configure)
        self.timer = UpdateTimer(period_ms=settings.mpc.period * 1e3)   # an update longer than its period: an overrun
        self.counters = {name: 0 for name in COUNTERS}
        self.next_update: float | None = None
        self.last_status = "no update yet"
        self.reference_source = "cmd_vel"
        self._lock = threading.Lock()
        self._gait = settings.gait                  # requested gait
        self._cmd = (np.zeros(2), 0.0)              # clamped (vx, vy), wz
        self._cmd_time = -math.inf
        self._body: tuple[BaseReference, float] | None = None     # (reference, sim time received)
        self._last_base: np.ndarray | None = None                 # base position of the last update
        self._last_update_t: float | None = None
        self.steady_updates = 0     # updates in a row at most STEADY_GAP_NODES dt apart
        self._held_gait: str | None = None                       # a walking gait held back (logged once)
        self._resume_gait: str | None = None     # the gait asked for before a failures' safe stand
        self._safe_stand = False                 # the stand asked for is the failures' safe stand
        self._stand_held = False                 # a stand held while the robot moves (logged once)
        self.solved_in_a_row = 0

    # ---- inputs (any thread) ------------------------------------------------------------
    @property
    def limits(self) -> RunnerSettings:
        return self._limits

    def configure(self, limits: RunnerSettings) -> None:
        """New speed limits and timeouts, from the next input / update on."""
        if not isinstance(limits, RunnerSettings):
            raise ValueError(f"limits must be RunnerSettings, got {type(limits).__name__}")
        with self._lock:
            self._limits = limits

    def count_rejected(self) -> None:
        """Count an input the caller refused (e.g. a message that did not decode)."""
        with self._lock:
            self.counters["rejected_inputs"] += 1

    def _refuse(self, reason: str):
        self.count_rejected()
        raise ValueError(reason)

    def _check_time(self, name: str, t) -> None:
        try:
            finite_number(name, t)
        except ValueError as exc:
            self._refuse(str(exc))

    def set_body_reference(self, reference: BaseReference, t: float) -> None:
        """The body planner's reference, received at sim time ``t``."""
        if not isinstance(reference, BaseReference):
            self._refuse(f"body reference must be a BaseReference, got {type(reference).__name__}")
        self._check_time("body reference time", t)
        timeout = self._limits.reference_timeout
        if reference.times[-1] < t - timeout or reference.times[0] > t + timeout:
            self._refuse(f"body reference spans [{reference.times[0]:.3f}, {reference.times[-1]:.3f}] s, not "
                         f"within reference_timeout = {timeout:g} s of now ({t:.3f} s)")
        base = self._last_base
        if base is not None:
            offset = float(np.linalg.norm(reference.sample(t)[0][:2] - base[:2]))
            if offset > MAX_REFERENCE_OFFSET:
                self._refuse(f"body reference is {offset:.3g} m from the robot at {t:.3f} s (at most "
                             f"{MAX_REFERENCE_OFFSET:g} m)")
        with self._lock:
            self._body = (reference, t)
            self.counters["body_references"] += 1

    def set_cmd_vel(self, vx: float, vy: float, wz: float, t: float) -> bool:
        """A body-frame twist at sim time ``t``, clamped to the limits (the yaw rate last, to
        ``max_lateral_accel / |v|``); True if it was clamped."""
        raw = np.array([vx, vy, wz], dtype=float)
        for name, value in zip(("vx", "vy", "wz"), raw):
            if not math.isfinite(value):
                self._refuse(f"cmd_vel {name} must be finite, got {float(value)!r}")
        self._check_time("cmd_vel time", t)
        with self._lock:
            lim = self._limits
            limit = np.array([lim.max_vx, lim.max_vy, lim.max_wz])
            clamped = np.clip(raw, -limit, limit)
            speed = math.hypot(clamped[0], clamped[1])
            if abs(clamped[2]) * speed > lim.max_lateral_accel:
                clamped[2] = math.copysign(lim.max_lateral_accel / speed, clamped[2])
            was_clamped = bool(np.any(clamped != raw))
            if was_clamped:
                self.counters["clamped_cmd_vel"] += 1
            self._cmd = (clamped[:2], float(clamped[2]))
            self._cmd_time = t
        return was_clamped

    @property
    def cmd_vel(self) -> tuple[float, float, float]:
        """The last accepted (clamped) twist."""
        with self._lock:
            v, wz = self._cmd
        return float(v[0]), float(v[1]), wz

    def request_gait(self, name: str) -> None:
        """Switch to gait ``name`` at the next update (at the schedule's next switch point)."""
        if name not in GAITS:
            self._refuse(f"gait must be one of {list(GAITS)}, got {name!r}")
        with self._lock:
            self._gait = name
            self._resume_gait = None            # what the outside asks for now wins
            self._safe_stand = False

    @property
    def requested_gait(self) -> str:
        return self._gait

    # ---- updates (one worker thread) ---------------------------------------------------
    def due(self, t: float) -> bool:
        """Whether an update is due at sim time ``t`` (the first one always is)."""
        next_update = self.next_update
        return next_update is None or t >= next_update - 1e-9

    def update(self, state: RobotState) -> NmpcUpdate:
        """Solve the NMPC from ``state``; the next update is due ``dt`` later."""
        events, held = [], False
        with self._lock:
            if self._resume_gait is not None and self.solved_in_a_row >= RESUME_AFTER_SOLVED:
                self._gait, self._resume_gait, self._safe_stand = self._resume_gait, None, False
                self.counters["resumed_gaits"] += 1
                events.append(LogEvent("info", f"gait {self._gait} asked for again after {self.solved_in_a_row} "
                                               "solved updates in the safe stand"))
            gait, body, limits = self._gait, self._body, self._limits
            cmd, cmd_time, safe_stand = self._cmd, self._cmd_time, self._safe_stand
        dt = self.ctl.settings.mpc.dt
        last = self._last_update_t
        steady = last is not None and state.t - last <= STEADY_GAP_NODES * dt + 1e-9
        self.steady_updates = self.steady_updates + 1 if steady else 0
        moving = (math.hypot(state.base_lin_vel[0], state.base_lin_vel[1]) > STAND_SPEED
                  or abs(state.base_ang_vel[2]) > STAND_YAW_RATE)
        hold_stand = gait == "stand" and self.ctl.gait != "stand" and moving and not safe_stand
        if hold_stand:
            cmd = (np.zeros(2), 0.0)                # slow down first (a body reference stops on its own)
            if not self._stand_held:
                self._stand_held = True
                self.counters["held_stands"] += 1
                events.append(LogEvent("info", f"gait stand held at t = {state.t:.3f} s while the robot moves "
                                               f"({math.hypot(*state.base_lin_vel[:2]):.2f} m/s): slowing down "
                                               "first"))
        else:
            self._stand_held = False
        if gait == self.ctl.gait or hold_stand:
            self._held_gait = None
        else:
            if self.ctl.gait == "stand" and self.steady_updates < STEADY_UPDATES:
                if self._held_gait != gait:
                    self._held_gait, held = gait, True
                    events.append(LogEvent("info", f"gait {gait} held at t = {state.t:.3f} s until {STEADY_UPDATES} "
                                                   f"updates in a row at most {STEADY_GAP_NODES} dt apart"))
            else:
                self._held_gait = None
                start = self.ctl.request_gait(gait, state.t)
                events.append(LogEvent("info", f"gait {gait} from t = {start:.3f} s"))
        t_start = time.perf_counter()
        reference, source = self._reference(state, body, cmd, cmd_time, limits, events)
        out = self.ctl.update(state, reference)
        next_update = state.t + self.ctl.settings.mpc.period
        if not out.ok:
            events.append(LogEvent("error", f"MPC update at t = {state.t:.3f} failed ({out.status}); "
                                            "shifted previous solution kept", throttle_s=1.0))
        if out.request_stand:
            events.append(LogEvent("error", "repeated MPC failures: switching to a safe stand"))
        with self._lock:
            if source == "cmd_vel" and body is not None and self._body is body:
                self._body = None                   # timed out (a newer one is kept)
            if out.request_stand:
                if self._gait != "stand":
                    self._resume_gait = self._gait
                self._gait, self._safe_stand = "stand", True
            self.counters["updates"] += 1
            self.counters["held_gait_starts"] += held
            if not out.ok:
                self.counters["failures"] += 1
        self.solved_in_a_row = self.solved_in_a_row + 1 if out.ok else 0
        self.next_update = next_update
        self._last_update_t = state.t
        self._last_base = np.array(state.base_pos, float)
        self.reference_source = source
        self.last_status = out.status
        self.timer.add((time.perf_counter() - t_start) * 1e3)
        return NmpcUpdate(out, next_update, source, tuple(events))

    def _reference(self, state, body, cmd, cmd_time, limits, events):
        """The body planner's reference while it is fresh, else the teleoperation reference."""
        ms, dt = self.ctl.settings.mpc, self.ctl.settings.mpc.dt
        if body is not None:
            reference, received = body
            if state.t - received <= limits.reference_timeout:
                self.teleop.reset()
                return reference, "body_planner"
            events.append(LogEvent("warning", "body reference timed out: back to /cmd_vel"))
        v, wz = cmd
        if state.t - cmd_time > limits.cmd_vel_timeout:
            v, wz = np.zeros(2), 0.0
        self.teleop.max_accel, self.teleop.max_yaw_accel = limits.cmd_accel, limits.cmd_yaw_accel
        if self.ctl.schedule.gait_at(state.t).is_stand:
            # standing, a /cmd_vel does not move the reference (the pose is held): it starts from
            # rest once a walking gait begins (integrated meanwhile, the reference ran 0.3 m ahead and
            # the robot reached 1.06 m/s catching up)
            v, wz = np.zeros(2), 0.0
        start = (0.0, 0.0, 0.0)
        if self.teleop.pose is None and body is not None:     # taking over: from the body reference's twist
            _, yaw, vel, yaw_rate = body[0].sample(state.t)
            cy, sy = math.cos(yaw), math.sin(yaw)
            start = (cy * vel[0] + sy * vel[1], -sy * vel[0] + cy * vel[1], float(yaw_rate))
        return self.teleop.reference(state.t, state.base_pos[:2], state.yaw, v, wz, self.ctl.base_height,
                                     ms.horizon + 2 * dt, dt, start_twist=start), "cmd_vel"

    # ---- status --------------------------------------------------------------------------
    @property
    def ok(self) -> bool:
        return self.last_status == "solved"

    def status_values(self) -> dict:
        """Counters, gait, last solver status, reference source, cold retries, the horizon and the
        time budget (set, and the last update's in wall ms), update times (ms)."""
        with self._lock:
            counters = dict(self.counters)
        ms = self.ctl.settings.mpc
        return dict(counters, gait=self.ctl.gait, last_status=self.last_status,
                    reference=self.reference_source, cold_retries=self.ctl.mpc.ws.cold_retries,
                    nodes=ms.nodes, dt=ms.dt, update_period=ms.period, time_budget_ms=ms.time_budget_ms,
                    standing_references=self.ctl.standing_references,
                    budget_exhausted=self.ctl.mpc.ws.budget_exhausted,
                    time_budget_wall_ms=round(self.ctl.mpc.budget_wall_ms, 3),
                    **self.timer.status_values())
