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
Pinocchio gives M, h, the Jacobians and their drift terms; ProxSuite solves the dense
QP (common.qp.ProxQP), one warm-started solver per contact configuration. A failed
solve is reported to the caller (:meth:`WholeBodyQP.command` raises LegControlError,
:meth:`WholeBodyQP.solve` returns ok = False), which falls back to the baseline
mapping for that tick.
"""

from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import pinocchio as pin

from legged_density_planner.common import robot
from legged_density_planner.common.contact import EARLY_TOUCHDOWN_FRACTION
from legged_density_planner.common.interfaces import LegCommand, MpcOutput, RobotState
from legged_density_planner.common.kinematics import Go1Kinematics
from legged_density_planner.common.qp import ProxQP
from legged_density_planner.common.rotations import cross, rot_z, rpy_to_matrix
from wbc_qp.leg_control import LegControlError, stance_at, swing_target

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
    feet_vel: np.ndarray    # (4, 3) foot velocities


def _log3(R) -> np.ndarray:
    return np.asarray(pin.log3(R))


class WholeBodyQP:
    """A LegController (wbc_qp.leg_control). Constant: settings, limits, nominal posture.
    Mutable: one warm-started QP per contact set."""

    def __init__(self, settings: WbcSettings | None = None, kin: Go1Kinematics | None = None):
        self.settings = settings or WbcSettings()
        self.kin = kin or Go1Kinematics()
        limits = robot.urdf_joint_limits()
        self.effort, self.friction, self.damping = limits.effort, limits.friction, limits.damping
        _, self.q_nominal = robot.nominal_stand()
        self.base_frame = self.kin.model.getFrameId(robot.BASE_LINK)
        self.solvers: dict = {}
        self.failures = 0

    def reset(self) -> None:
        self.solvers = {}

    # ---- tasks ----------------------------------------------------------------------
    def _base_task(self, state: RobotState, mpc: MpcOutput, feet: np.ndarray):
        """(J (6, 18), drift (6,), desired classical acceleration (6,)), world-aligned."""
        s, kin = self.settings, self.kin
        J = pin.getFrameJacobian(kin.model, kin.data, self.base_frame, pin.LOCAL_WORLD_ALIGNED)
        drift = pin.getFrameClassicalAcceleration(kin.model, kin.data, self.base_frame,
                                                  pin.LOCAL_WORLD_ALIGNED).vector
        # MPC prediction, interpolated to t: the reference for the CoM and the trunk orientation
        a = min(max((state.t - mpc.t0) / mpc.dt, 0.0), len(mpc.states) - 1.0)
        k = min(int(a), len(mpc.states) - 2)
        x_ref = (1 - (a - k)) * mpc.states[k] + (a - k) * mpc.states[k + 1]
        mass = kin.data.mass[0]
        forces = mpc.forces_at(state.t)
        a_ff = forces.sum(axis=0) / mass + np.array([0.0, 0.0, -9.81])
        com = kin.com()
        v_com = kin.centroidal_momentum()[0:3] / mass
        a_lin = a_ff + s.base_kp_lin * (x_ref[0:3] - com) + s.base_kd_lin * (x_ref[6:9] / mass - v_com)
        R = state.rotation
        R_ref = rot_z(x_ref[5]) if s.level_attitude else rpy_to_matrix(x_ref[3:6])
        Ig = kin.data.Ig.inertia                  # centroidal inertia, world-aligned
        omega = R @ state.base_ang_vel
        torque = cross(feet - com, forces).sum(axis=0)
        # one solve, two right-hand sides: omega_ref = Ig^-1 L_ref and a_ang_ff = Ig^-1 (tau - omega x Ig omega)
        omega_ref, a_ang_ff = np.linalg.solve(Ig, np.column_stack([x_ref[9:12], torque - cross(omega, Ig @ omega)])).T
        a_ang = a_ang_ff + s.base_kp_ang * _log3(R_ref @ R.T) + s.base_kd_ang * (omega_ref - omega)
        # the base origin is not the CoM: its linear acceleration differs by the rotation terms
        r = com - state.base_pos
        a_base_lin = a_lin - cross(a_ang, r) - cross(omega, cross(omega, r))
        return J, drift, np.concatenate([a_base_lin, a_ang])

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
        stance = stance_at(mpc, state.t, state.foot_contact, s.early_touchdown_fraction)
        legs = np.flatnonzero(stance)
        Jc = terms.Jf[legs].reshape(3 * len(legs), NV)           # stance foot Jacobians, stacked
        H, g = self._cost(state, mpc, terms, base_task, stance, legs)
        A, b = self._equalities(terms, Jc, legs)
        C, lo, hi = self._inequalities(state, terms, Jc, len(legs))
        t2 = time.perf_counter()
        x, ok, status = self._qp(tuple(stance), H, g, A, b, C, lo, hi)
        t3 = time.perf_counter()
        timings = {"pinocchio": (t1 - t0) * 1e3, "build": (t2 - t1) * 1e3, "solve": (t3 - t2) * 1e3}
        if not ok:
            self.failures += 1
            return WbcResult(command=None, ok=False, status=status, forces=np.zeros((4, 3)), dv=np.zeros(NV),
                             timings_ms=timings)
        return self._torque_recovery(state, terms, Jc, stance, legs, x, timings)

    def _rigid_body_terms(self) -> _Terms:
        kin = self.kin
        M, h = kin.mass_matrix(), kin.nle()
        Jf = kin.foot_jacobians()
        return _Terms(M=M, h=h, Jf=Jf, drift_f=kin.foot_jacobian_dot_times_v(), feet=kin.foot_positions(),
                      feet_vel=Jf @ kin.v)

    def _cost(self, state, mpc, terms: _Terms, base_task, stance, legs):
        """(H, g) of 0.5 x^T H x + g^T x: the weighted tasks sum_i w_i |A_i x - b_i|^2 and w_reg |x|^2.

        Base: J_b dv = a_base - dJ_b v. Swing feet: J_i dv = a_i - dJ_i v with
        a_i = a_des + Kp (p_des - p_i) + Kd (v_des - v_i). Posture: dv_j = Kp (q_nom - q) - Kd dq.
        Forces: f = f_mpc.
        """
        s = self.settings
        nc = len(legs)
        n = NV + 3 * nc
        H = np.zeros((n, n))
        g = np.zeros(n)
        J_base, drift_base, a_base = base_task
        _add_task(H, g, J_base, a_base - drift_base, s.w_base)
        for i in range(4):
            if stance[i] or mpc.swing[i] is None:
                continue
            p_des, v_des, a_des = swing_target(mpc.swing[i], state.t, s.late_speed)
            a_i = a_des + s.swing_kp * (p_des - terms.feet[i]) + s.swing_kd * (v_des - terms.feet_vel[i])
            _add_task(H, g, terms.Jf[i], a_i - terms.drift_f[i], s.w_swing)
        # the posture task's A is the joint selection [0 I]: w I on the joint block of H
        diagonal = H.reshape(-1)[::n + 1]          # a view of H's diagonal
        diagonal[6:NV] += s.w_posture
        g[6:NV] -= s.w_posture * (s.posture_kp * (self.q_nominal - state.q) - s.posture_kd * state.dq)
        if nc:
            f_mpc = mpc.forces_at(state.t)[legs].ravel()
            diagonal[NV:] += s.w_force
            g[NV:] -= s.w_force * f_mpc
        diagonal += s.w_reg
        return H, g

    def _equalities(self, terms: _Terms, Jc, legs):
        """(A, b): the floating-base dynamics rows, then the stance contact rows."""
        A_dyn, b_dyn = floating_base_rows(terms.M, terms.h, Jc)
        A_c, b_c = stance_contact_rows(Jc, terms.drift_f[legs].ravel())
        return np.vstack([A_dyn, A_c]), np.concatenate([b_dyn, b_c])

    def _inequalities(self, state, terms: _Terms, Jc, nc: int):
        """(C, lo, hi): the torque limit rows, then the friction pyramid and normal force rows."""
        s = self.settings
        limit = s.torque_margin * self.effort
        if s.compensate_joint_friction:       # keep room for the friction feed-forward added afterwards
            limit = limit - self.friction - self.damping * (np.abs(state.dq) + 1.0)
        C_tau, lo_tau, hi_tau = torque_limit_rows(terms.M, terms.h, Jc, limit)
        C_f, lo_f, hi_f = friction_rows(nc, s.mu, s.fz_min, s.fz_max)
        return np.vstack([C_tau, C_f]), np.concatenate([lo_tau, lo_f]), np.concatenate([hi_tau, hi_f])

    def _torque_recovery(self, state, terms: _Terms, Jc, stance, legs, x, timings) -> WbcResult:
        """tau = M_j dv + h_j - J_cj^T f (+ the URDF joint friction), and the (q*, qd*) of the tick.

        The bridge holds (q*, qd*) over the tick while the joints accelerate: a qd* of the
        tick's end would make its Kd term add Kd dt dv (as much as the leg's own inertia
        needs); the tick's mean velocity qd* = dq + dv dt / 2 keeps that term about zero on
        average, and q* = q + dq dt / 2 + dv dt^2 / 8 is the position at the tick's middle.
        """
        s = self.settings
        nc = len(legs)
        dv, f = x[:NV], x[NV:]
        forces = np.zeros((4, 3))
        forces[legs] = f.reshape(nc, 3)
        dt = s.control_dt
        dq = state.dq
        qd_des = dq + dv[6:] * (dt / 2)
        tau = terms.M[6:] @ dv + terms.h[6:] - Jc[:, 6:].T @ f
        if s.compensate_joint_friction:      # the URDF's Coulomb friction and viscous damping (MuJoCo has both)
            tau = tau + self.friction * np.tanh(qd_des / s.friction_velocity) + self.damping * qd_des
        q_des = state.q + dq * (dt / 2) + dv[6:] * (dt * dt / 8)
        cmd = LegCommand(q=q_des, qd=qd_des, tau=tau, stance=stance, kp=np.full(12, s.joint_kp),
                         kd=np.full(12, s.joint_kd))
        return WbcResult(command=cmd, ok=True, status="solved", forces=forces, dv=dv, timings_ms=timings)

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


# ---- the rows of the QP in x = (dv, f) -------------------------------------------------
def _add_task(H, g, A_dv, b, w):
    """Add w |A_dv dv - b|^2 (a task on the accelerations) to 0.5 x^T H x + g^T x (up to a constant)."""
    cols = slice(0, NV)
    H[cols, cols] += w * A_dv.T @ A_dv
    g[cols] -= w * A_dv.T @ b


def floating_base_rows(M, h, Jc):
    """(A, b) of M_b dv - J_cb^T f = -h_b: the 6 unactuated rows of M dv + h = S^T tau + J_c^T f."""
    return np.hstack([M[0:6], -Jc[:, 0:6].T]), -h[0:6]


def stance_contact_rows(Jc, drift_c):
    """(A, b) of J_c dv = -dJ_c v: the stance feet do not accelerate (f has no part in them)."""
    A = np.zeros((Jc.shape[0], NV + Jc.shape[0]))
    A[:, :NV] = Jc
    return A, -drift_c


def torque_limit_rows(M, h, Jc, limit):
    """(C, lo, hi) of -limit <= M_j dv + h_j - J_cj^T f <= limit, written on (dv, f)."""
    return np.hstack([M[6:], -Jc[:, 6:].T]), -limit - h[6:], limit - h[6:]


@functools.lru_cache(maxsize=64)
def friction_rows(nc: int, mu: float, fz_min: float, fz_max: float):
    """(C, lo, hi) on (dv, f) of the friction pyramid |fx|, |fy| <= mu fz and fz_min <= fz <= fz_max
    (read-only arrays, built once per set of arguments)."""
    C = np.zeros((5 * nc, NV + 3 * nc))
    lo = np.full(5 * nc, -1e20)
    hi = np.zeros(5 * nc)
    pyramid = [[1, 0, -mu], [-1, 0, -mu], [0, 1, -mu], [0, -1, -mu]]
    for j in range(nc):
        r, c = 5 * j, NV + 3 * j
        C[r:r + 4, c:c + 3] = pyramid
        C[r + 4, c + 2] = 1.0
        lo[r + 4], hi[r + 4] = fz_min, fz_max
    for a in (C, lo, hi):
        a.setflags(write=False)
    return C, lo, hi
