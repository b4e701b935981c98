"""The whole-body controller of one control tick (no rclpy): the WBC's policies around its leg controllers.

Per tick, from the robot state and the latest MPC output:

- MPC output missing, or older than ``mpc_timeout`` (state.t - mpc.t0): a safe stand,
  the SRDF stance joints q_stand held by the bridge's PD (stand gains) with the static
  stand torques as feed-forward, tau = tau_stand + Kp (q_stand - q) - Kd dq;
- else the leg controller of ``mode`` (the whole-body QP or the baseline J^T f
  mapping); a failed QP gives the baseline's command for that tick (counted), and a
  leg controller without a command (LegControlError) gives the safe stand for that tick;
- the QP integrates its accelerations over the real tick: its ``control_dt`` follows
  the time between two tracking ticks (when that is below 0.05 s).

:meth:`WbcController.update` is called every control tick (500 Hz of sim time), by a
node or directly by the simulation loop; it reports what it did (:class:`WbcOutput`)
and keeps counters, the last QP status, the last stance and its update times.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from typing import NamedTuple

import numpy as np

from legged_density_planner.common import robot
from legged_density_planner.common.interfaces import LegCommand, MpcOutput, RobotState
from legged_density_planner.common.kinematics import Go1Kinematics
from legged_density_planner.common.timing import UpdateTimer
from wbc_qp.baseline import BaselineController, BaselineSettings
from wbc_qp.leg_control import LegControlError, LegController
from wbc_qp.wbc import WbcSettings, WholeBodyQP

MODES = ("qp", "baseline")
TRACKING, SAFE_STAND, BASELINE_FALLBACK = "tracking", "safe_stand", "baseline_fallback"
ADAPT_BELOW = 0.05      # s: a longer gap between tracking ticks is a pause, not the control period


@dataclass(frozen=True)
class WbcControllerSettings:
    qp: WbcSettings = field(default_factory=WbcSettings)
    baseline: BaselineSettings = field(default_factory=BaselineSettings)
    mode: str = "qp"                 # qp | baseline
    mpc_timeout: float = 0.45        # s of sim time: an older MPC output means a safe stand
    stand_kp: float = 40.0           # safe stand joint PD gains for the bridge
    stand_kd: float = 3.0

    def __post_init__(self):
        if self.mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {self.mode!r}")
        if not (math.isfinite(self.mpc_timeout) and self.mpc_timeout > 0):
            raise ValueError(f"mpc_timeout must be a positive finite number, got {self.mpc_timeout!r}")
        for name in ("stand_kp", "stand_kd"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")


class LogMessage(NamedTuple):
    level: str              # "info" | "warn" | "error"
    text: str
    repeats: bool = False   # may come every tick (a failing QP): a logger may rate-limit it


class WbcOutput(NamedTuple):
    command: LegCommand
    mode: str                          # tracking | safe_stand | baseline_fallback
    log: tuple = ()                    # LogMessages of the transitions of this tick (usually none)


class WbcController:
    """Constant: the Go1 stand, the two leg controllers (sharing one Go1Kinematics).
    Mutable: the QP's warm starts, the tick time, safe-stand flag, counters, timings."""

    def __init__(self, settings: WbcControllerSettings | None = None, kin: Go1Kinematics | None = None):
        settings = settings or WbcControllerSettings()
        self.kin = kin or Go1Kinematics()
        self.qp = WholeBodyQP(settings.qp, kin=self.kin)
        self.baseline = BaselineController(settings.baseline, kin=self.kin)
        _, q_stand = robot.nominal_stand()
        self._q_stand = _frozen(q_stand)
        self._tau_stand = _frozen(robot.static_stand_torques())
        self._zeros = _frozen(np.zeros(robot.NUM_JOINTS))
        self._all_stance = _frozen(np.ones(len(robot.LEGS), dtype=bool))
        self._tick_dt: float | None = None     # the measured control period, once adapted
        self.last_t: float | None = None       # time of the last tracking tick
        self.safe_stand = False
        self.counters = {"commands": 0, "safe_stand_ticks": 0, "qp_failures": 0, "clamped_commands": 0,
                         "nonfinite_commands": 0}
        limits = robot.urdf_joint_limits()
        # the limits of (q*, qd*, tau_ff) as one vector each: a tick's command is checked in one pass
        self._lower = np.concatenate([limits.lower, -limits.velocity, -limits.effort]).astype(float)
        self._upper = np.concatenate([limits.upper, limits.velocity, limits.effort]).astype(float)
        self.last_qp_status = ""
        self.last_stance = np.ones(len(robot.LEGS), dtype=bool)   # legs the last leg command treated as stance
        self.timer = UpdateTimer(period_ms=settings.qp.control_dt * 1e3)   # a tick longer than the control period
        self.replace_settings(settings)

    def replace_settings(self, settings: WbcControllerSettings) -> None:
        """New settings from the next tick on (run-time parameter changes).

        Warm starts, counters and the measured control period are kept: the QP keeps
        integrating over the real tick whatever ``settings.qp.control_dt`` says once
        a tick has been measured.
        """
        self.settings = settings
        qp = settings.qp if self._tick_dt is None else replace(settings.qp, control_dt=self._tick_dt)
        self.qp.settings = qp
        self.baseline.settings = settings.baseline
        self.leg_controller: LegController = self.qp if settings.mode == "qp" else self.baseline
        n = robot.NUM_JOINTS
        self._stand = LegCommand(q=self._q_stand, qd=self._zeros, tau=self._tau_stand, stance=self._all_stance,
                                 kp=_frozen(np.full(n, settings.stand_kp)),
                                 kd=_frozen(np.full(n, settings.stand_kd)))

    @property
    def stand_command(self) -> LegCommand:
        """The safe stand (read-only arrays)."""
        return self._stand

    def update(self, state: RobotState, mpc: MpcOutput | None) -> WbcOutput:
        """The command of the tick at ``state.t`` from the latest MPC output (None before the first)."""
        t0 = time.perf_counter()
        if mpc is None or state.t - mpc.t0 > self.settings.mpc_timeout:
            out = self._enter_safe_stand(state)
        else:
            out = self._bounded(state, self._track(state, mpc))
        self.counters["commands"] += 1
        self.timer.add((time.perf_counter() - t0) * 1e3)
        return out

    # ---- policies -------------------------------------------------------------------
    def _enter_safe_stand(self, state: RobotState) -> WbcOutput:
        log = ()
        if not self.safe_stand:
            log = (LogMessage("error", f"MPC solution missing or older than {self.settings.mpc_timeout} s "
                                       f"at t = {state.t:.3f}: safe stand"),)
        self.safe_stand = True
        self.counters["safe_stand_ticks"] += 1
        return WbcOutput(self._stand, SAFE_STAND, log)

    def _track(self, state: RobotState, mpc: MpcOutput) -> WbcOutput:
        log = ()
        if self.safe_stand:
            log = (LogMessage("info", f"MPC solutions are back at t = {state.t:.3f}"),)
        self.safe_stand = False
        self._adapt_control_dt(state.t)
        mode = TRACKING
        try:
            cmd = self.leg_controller.command(state, mpc)
        except LegControlError as exc:
            if self.leg_controller is not self.qp:
                return WbcOutput(self._stand, SAFE_STAND, log + (self._no_command(state, "baseline", exc),))
            self.counters["qp_failures"] += 1
            self.last_qp_status = str(exc)
            log += (LogMessage("error", f"whole-body QP failed at t = {state.t:.3f} ({exc}): baseline "
                                        "mapping for this tick", repeats=True),)
            mode = BASELINE_FALLBACK
            try:
                cmd = self.baseline.command(state, mpc, update_kinematics=False)   # kinematics of this tick
            except LegControlError as exc2:
                return WbcOutput(self._stand, SAFE_STAND, log + (self._no_command(state, "baseline", exc2),))
        self.last_stance = cmd.stance
        return WbcOutput(cmd, mode, log)

    def _bounded(self, state: RobotState, out: WbcOutput) -> WbcOutput:
        """The command within the URDF limits: q*, qd* and tau_ff clamped to the joint's
        position, velocity and effort limits (counted); a command that is not finite is
        replaced by the safe stand (counted and logged)."""
        cmd = out.command
        values = np.concatenate((cmd.q, cmd.qd, cmd.tau, cmd.kp, cmd.kd))
        if not np.isfinite(values).all():
            self.counters["nonfinite_commands"] += 1
            return WbcOutput(self._stand, SAFE_STAND, out.log + (LogMessage(
                "error", f"leg command at t = {state.t:.3f} is not finite: safe stand for this tick", repeats=True),))
        n = robot.NUM_JOINTS
        clamped = np.clip(values[:3 * n], self._lower, self._upper)
        if (clamped != values[:3 * n]).any():
            self.counters["clamped_commands"] += 1
            cmd = replace(cmd, q=clamped[:n], qd=clamped[n:2 * n], tau=clamped[2 * n:])
            return WbcOutput(cmd, out.mode, out.log)
        return out

    def _adapt_control_dt(self, t: float) -> None:
        """Integrate over the real tick: the QP's control_dt becomes the time since the last tracking tick."""
        last = self.last_t
        if last is not None and 0.0 < t - last < ADAPT_BELOW and abs(t - last - self.qp.settings.control_dt) > 1e-9:
            self._tick_dt = t - last
            self.qp.settings = replace(self.qp.settings, control_dt=self._tick_dt)
        self.last_t = t

    @staticmethod
    def _no_command(state: RobotState, name: str, exc: Exception) -> LogMessage:
        return LogMessage("error", f"{name} leg controller has no command at t = {state.t:.3f} ({exc}): "
                                   "safe stand for this tick", repeats=True)


def _frozen(a: np.ndarray) -> np.ndarray:
    a = np.array(a)
    a.setflags(write=False)
    return a
