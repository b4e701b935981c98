"""The whole-body QP (no rclpy): MPC forces -> torques the Go1 can produce.

Decision variables x = (dv, f): the generalised accelerations (18) and the forces
of the stance feet (3 each). Torques are recovered from the joint rows of the
dynamics, tau = M_j dv + h_j - J_cj^T f.

Hard constraints
  floating-base dynamics   M_b dv + h_b = J_cb^T f            (6 rows)
  stance feet do not move  J_c dv + dJ_c v = 0                 (3 per stance foot)
  torque limits            |M_j dv + h_j - J_cj^T f| <= tau_max (12 rows)
  friction pyramid         |fx|, |fy| <= mu fz, fz_min <= fz <= fz_max
Weighted tasks (least squares)
  base acceleration        J_b dv + dJ_b v = a_base: MPC feed-forward + PD on the CoM
                           toward the MPC prediction and on the attitude (roll and
                           pitch level, yaw from the MPC)
  swing feet               J_i dv + dJ_i v = a_i: swing feed-forward + PD
  contact forces           f = f_mpc
  posture                  dv_j = Kp (q_nom - q) - Kd dq (small)
Pinocchio gives M, h, the Jacobians and their drift terms; numba kernels
(:mod:`wbc_qp.kernels`) build the base task, the cost and the constraints from them and
recover the torques from the solution; ProxSuite solves the dense
QP (common.qp.ProxQP), one warm-started solver per contact configuration. A failed
solve is reported to the caller (:meth:`WholeBodyQP.command` raises LegControlError,
:meth:`WholeBodyQP.solve` returns ok = False), which falls back to the baseline
mapping for that tick.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import pinocchio as pin

from legged_density_planner.common import robot
from legged_density_planner.common.contact import EARLY_TOUCHDOWN_FRACTION
from legged_density_planner.common.interfaces import XY_WINDOW, LegCommand, MpcOutput, RobotState
from legged_density_planner.common.kinematics import Go1Kinematics
from legged_density_planner.common.qp import ProxQP
from legged_density_planner.common.rotations import rot_z, rpy_to_matrix
from wbc_qp import kernels
from wbc_qp.leg_control import LegControlError, stance_at

NV = 18


@dataclass(frozen=True)
class WbcSettings:
    w_base: float = 1.0
    w_swing: float = 100.0
    w_force: float = 0.01
    w_posture: float = 1e-4
    w_reg: float = 1e-6
    base_kp_lin: float = 40.0
    base_kd_lin: float = 8.0
    base_kp_ang: float = 300.0
    base_kd_ang: float = 25.0
    swing_kp: float = 350.0
    swing_kd: float = 37.0
    posture_kp: float = 20.0
    posture_kd: float = 4.0
    mu: float = 0.5
    fz_min: float = 0.0
    fz_max: float = 160.0
    compensate_joint_friction: bool = True
    friction_velocity: float = 0.05   # rad/s: width of the smoothed sign() of the friction model
    level_attitude: bool = True     # roll and pitch references 0 (the base reference), not the MPC's
    torque_margin: float = 0.9      # the QP keeps |tau| <= margin * limit (the bridge's PD adds a little)
    joint_kp: float = 0.0           # bridge PD gains sent with the command
    joint_kd: float = 5.0
    control_dt: float = 0.002       # integrates dv into q*, qd*
    late_speed: float = 0.3
    early_touchdown_fraction: float = EARLY_TOUCHDOWN_FRACTION   # of a swing, see common.contact
    qp_eps_abs: float = 1e-6
    qp_max_iter: int = 200

    def __post_init__(self):
        for name in ("w_base", "w_swing", "w_force", "w_posture", "w_reg", "mu", "fz_max", "control_dt"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive finite number, got {value!r}")
        if not (0.0 < self.torque_margin <= 1.0):
            raise ValueError(f"torque_margin must be in (0, 1], got {self.torque_margin}")
        if not (0.0 <= self.early_touchdown_fraction <= 1.0):
            raise ValueError(f"early_touchdown_fraction must be in [0, 1], got {self.early_touchdown_fraction!r}")


@dataclass(frozen=True)
class WbcResult:
    command: LegCommand | None   # None unless ok
    ok: bool
    status: str
    forces: np.ndarray        # (4, 3) contact forces of the QP (zero for swing feet)
    dv: np.ndarray            # (18,)
    timings_ms: dict          # pinocchio, build, solve


class _Terms(NamedTuple):
    """Pinocchio's quantities at the tick's state (world-aligned)."""
    M: np.ndarray           # (18, 18) mass matrix
    h: np.ndarray           # (18,) nonlinear effects (Coriolis, centrifugal, gravity)
    Jf: np.ndarray          # (4, 3, 18) foot Jacobians
    drift_f: np.ndarray     # (4, 3) dJ_f v
    feet: np.ndarray        # (4, 3) foot positions
    v: np.ndarray           # (18,) generalised velocity (Pinocchio's order)


def _log3(R) -> np.ndarray:
    return np.asarray(pin.log3(R))


class WholeBodyQP:
    """A LegController (wbc_qp.leg_control). Constant: settings, limits, nominal posture.
    Mutable: one warm-started QP per contact set."""

    def __init__(self, settings: WbcSettings | None = None, kin: Go1Kinematics | None = None):
        self.settings = settings or WbcSettings()
        self.kin = kin or Go1Kinematics()
        limits = robot.urdf_joint_limits()
        # writable float copies: the kernels' signatures take mutable arrays
        self.effort, self.friction, self.damping = (np.array(a, float) for a in
                                                    (limits.effort, limits.friction, limits.damping))
        _, q_nominal = robot.nominal_stand()
        self.q_nominal = np.array(q_nominal, float)
        self._gains_of = None    # the settings whose gains and weights _gains() holds
        self._swings_of = None   # the MPC output whose swings _swings() holds
        self.base_frame = self.kin.model.getFrameId(robot.BASE_LINK)
        self.solvers: dict = {}
        self.failures = 0

    def reset(self) -> None:
        self.solvers = {}

    def _gains(self):
        """(base gains (4,), cost weights (9,)) as the kernels take them, of the current settings
        (which the controller may replace between ticks)."""
        s = self.settings
        if self._gains_of is not s:
            self._base_gains = np.array([s.base_kp_lin, s.base_kd_lin, s.base_kp_ang, s.base_kd_ang], float)
            self._cost_weights = np.array([s.w_base, s.w_swing, s.w_force, s.w_posture, s.w_reg, s.swing_kp,
                                           s.swing_kd, s.posture_kp, s.posture_kd], float)
            self._gains_of = s
        return self._base_gains, self._cost_weights

    # ---- tasks ----------------------------------------------------------------------
    def _base_task(self, state: RobotState, mpc: MpcOutput, feet: np.ndarray):
        """(J (6, 18), drift (6,), desired classical acceleration (6,)), world-aligned
        (:func:`wbc_qp.kernels.base_acceleration`)."""
        s, kin = self.settings, self.kin
        J = pin.getFrameJacobian(kin.model, kin.data, self.base_frame, pin.LOCAL_WORLD_ALIGNED)
        drift = pin.getFrameClassicalAcceleration(kin.model, kin.data, self.base_frame,
                                                  pin.LOCAL_WORLD_ALIGNED).vector
        # MPC prediction, interpolated to t: the reference for the CoM and the trunk orientation
        a = min(max((state.t - mpc.t0) / mpc.dt, 0.0), len(mpc.states) - 1.0)
        k = min(int(a), len(mpc.states) - 2)
        x_ref = (1 - (a - k)) * mpc.states[k] + (a - k) * mpc.states[k + 1]
        mass = kin.data.mass[0]
        R = state.rotation
        R_ref = rot_z(x_ref[5]) if s.level_attitude else rpy_to_matrix(x_ref[3:6])
        a_base = kernels.base_acceleration(
            x_ref, kin.com(), kin.centroidal_momentum()[0:3] / mass, mpc.forces_at(state.t), feet, mass, R,
            np.asarray(state.base_ang_vel, float), kin.data.Ig.inertia, _log3(R_ref @ R.T),
            np.asarray(state.base_pos, float), self._gains()[0])
        return J, drift, a_base

    # ---- the QP ---------------------------------------------------------------------
    def command(self, state: RobotState, mpc: MpcOutput, update_kinematics: bool = True) -> LegCommand:
        """The leg command of :meth:`solve`; LegControlError with the status if the QP failed."""
        result = self.solve(state, mpc, update_kinematics)
        if not result.ok:
            raise LegControlError(result.status)
        return result.command

    def solve(self, state: RobotState, mpc: MpcOutput, update_kinematics: bool = True) -> WbcResult:
        """The whole QP of one tick: terms, stance, cost, constraints, solve, torques (with timings)."""
        s = self.settings
        t0 = time.perf_counter()
        if update_kinematics:
            self.kin.update(state)
        terms = self._rigid_body_terms()
        base_task = self._base_task(state, mpc, terms.feet)
        t1 = time.perf_counter()
        stance = np.asarray(stance_at(mpc, state.t, state.foot_contact, s.early_touchdown_fraction), bool)
        H, g = self._cost(state, mpc, terms, base_task, stance)
        A, b, C, lo, hi = kernels.qp_constraints(
            terms.M, terms.h, terms.Jf, terms.drift_f, stance, np.asarray(state.dq, float), self.effort,
            self.friction, self.damping, s.torque_margin, s.compensate_joint_friction, s.mu, s.fz_min, s.fz_max)
        t2 = time.perf_counter()
        x, ok, status = self._qp(tuple(stance.tolist()), H, g, A, b, C, lo, hi)
        t3 = time.perf_counter()
        timings = {"pinocchio": (t1 - t0) * 1e3, "build": (t2 - t1) * 1e3, "solve": (t3 - t2) * 1e3}
        if not ok:
            self.failures += 1
            return WbcResult(command=None, ok=False, status=status, forces=np.zeros((4, 3)), dv=np.zeros(NV),
                             timings_ms=timings)
        return self._torque_recovery(state, terms, stance, x, timings)

    def _rigid_body_terms(self) -> _Terms:
        kin = self.kin
        M, h = kin.mass_matrix(), kin.nle()
        Jf = kin.foot_jacobians()
        return _Terms(M=M, h=h, Jf=Jf, drift_f=kin.foot_jacobian_dot_times_v(), feet=kin.foot_positions(),
                      v=np.asarray(kin.v, float))

    def _cost(self, state, mpc, terms: _Terms, base_task, stance):
        """(H, g) of 0.5 x^T H x + g^T x (:func:`wbc_qp.kernels.qp_cost`): base, swing feet (their
        targets on the swing trajectories, late ones moving on at ``late_speed``:
        :func:`wbc_qp.kernels.swing_targets`), posture, forces."""
        s = self.settings
        J_base, drift_base, a_base = base_task
        start, end, t0, t1, height, planned = self._swings(mpc)
        swing_active = planned & ~stance
        targets = kernels.swing_targets(swing_active, start, end, t0, t1, height, float(state.t), s.late_speed,
                                        *XY_WINDOW)
        return kernels.qp_cost(J_base, a_base - drift_base, terms.Jf, terms.drift_f, terms.feet, terms.v, stance,
                               swing_active, targets, np.asarray(state.q, float), np.asarray(state.dq, float),
                               self.q_nominal, mpc.forces_at(state.t), self._gains()[1])

    def _swings(self, mpc: MpcOutput):
        """The MPC output's swing trajectories as arrays (start (4, 3), end (4, 3), t0, t1, height
        (4,), planned (4,) bool), made once per output (the ticks between two updates reuse them)."""
        if self._swings_of is not mpc:
            swings = [(tr.start, tr.end, tr.t0, tr.t1, tr.height) if tr is not None else
                      (np.zeros(3), np.zeros(3), 0.0, 0.0, 0.0) for tr in mpc.swing]
            start, end, t0, t1, height = (np.array(column, float) for column in zip(*swings))
            self._swing_arrays = (start, end, t0, t1, height, np.array([tr is not None for tr in mpc.swing]))
            self._swings_of = mpc
        return self._swing_arrays

    def _torque_recovery(self, state, terms: _Terms, stance, x, timings) -> WbcResult:
        """tau = M_j dv + h_j - J_cj^T f (+ the URDF joint friction), and the (q*, qd*) of the tick
        (:func:`wbc_qp.kernels.torque_recovery`).

        The bridge holds (q*, qd*) over the tick while the joints accelerate: a qd* of the
        tick's end would make its Kd term add Kd dt dv (as much as the leg's own inertia
        needs); the tick's mean velocity qd* = dq + dv dt / 2 keeps that term about zero on
        average, and q* = q + dq dt / 2 + dv dt^2 / 8 is the position at the tick's middle.
        """
        s = self.settings
        tau, q_des, qd_des, forces = kernels.torque_recovery(
            terms.M, terms.h, terms.Jf, stance, x, np.asarray(state.q, float), np.asarray(state.dq, float),
            s.control_dt, self.friction, self.damping, s.friction_velocity, s.compensate_joint_friction)
        cmd = LegCommand(q=q_des, qd=qd_des, tau=tau, stance=stance, kp=np.full(12, s.joint_kp),
                         kd=np.full(12, s.joint_kd))
        return WbcResult(command=cmd, ok=True, status="solved", forces=forces, dv=x[:NV], timings_ms=timings)

    def _qp(self, key, H, g, A, b, C, lo, hi):
        """(x, ok, status) of the QP on the warm-started ProxSuite solver of this contact set."""
        solver = self.solvers.get(key)
        if solver is None:
            solver = self.solvers[key] = ProxQP(H.shape[0], A.shape[0], C.shape[0],
                                                eps_abs=self.settings.qp_eps_abs,
                                                max_iter=self.settings.qp_max_iter)
        result = solver.solve(H, g, A, b, C, lo, hi)
        if not result.ok:
            self.solvers.pop(key, None)
        return result.x, result.ok, result.status
