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
QP, one warm-started solver per contact configuration. A failed solve is reported
to the caller, which falls back to the baseline mapping for that tick.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import pinocchio as pin
import proxsuite

from legged_density_planner.common.interfaces import MpcOutput
from legged_density_planner.common.rotations import rpy_to_matrix
from legged_density_planner.common import robot
from legged_density_planner.common.kinematics import Go1Kinematics
from legged_density_planner.common.interfaces import RobotState
from wbc_qp.baseline import stance_at, swing_target
from legged_density_planner.common.interfaces import LegCommand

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
    qp_eps_abs: float = 1e-6
    qp_max_iter: int = 200

    def __post_init__(self):
        for name in ("w_base", "w_swing", "w_force", "w_posture", "w_reg", "mu", "fz_max", "control_dt"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive finite number, got {value!r}")
        if not (0.0 < self.torque_margin <= 1.0):
            raise ValueError(f"torque_margin must be in (0, 1], got {self.torque_margin}")


@dataclass(frozen=True)
class WbcResult:
    command: LegCommand
    ok: bool
    status: str
    forces: np.ndarray        # (4, 3) contact forces of the QP (zero for swing feet)
    dv: np.ndarray            # (18,)
    timings_ms: dict          # pinocchio, build, solve


def _log3(R) -> np.ndarray:
    return np.asarray(pin.log3(R))


class WholeBodyQP:
    """Constant: settings, limits, nominal posture. Mutable: one warm-started QP per contact set."""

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
        R_ref = rpy_to_matrix([0.0, 0.0, x_ref[5]] if s.level_attitude else x_ref[3:6])
        Ig = kin.data.Ig.inertia                  # centroidal inertia, world-aligned
        omega = R @ state.base_ang_vel
        omega_ref = np.linalg.solve(Ig, x_ref[9:12])
        torque = np.cross(feet - com, forces).sum(axis=0)
        a_ang_ff = np.linalg.solve(Ig, torque - np.cross(omega, Ig @ omega))
        a_ang = a_ang_ff + s.base_kp_ang * _log3(R_ref @ R.T) + s.base_kd_ang * (omega_ref - omega)
        # the base origin is not the CoM: its linear acceleration differs by the rotation terms
        r = com - state.base_pos
        a_base_lin = a_lin - np.cross(a_ang, r) - np.cross(omega, np.cross(omega, r))
        return J, drift, np.concatenate([a_base_lin, a_ang])

    def solve(self, state: RobotState, mpc: MpcOutput, update_kinematics: bool = True) -> WbcResult:
        s, kin = self.settings, self.kin
        t0 = time.perf_counter()
        if update_kinematics:
            kin.update(state)
        M = kin.mass_matrix()
        h = kin.nle()
        Jf = kin.foot_jacobians()                   # (4, 3, 18)
        drift_f = kin.foot_jacobian_dot_times_v()  # (4, 3)
        feet = kin.foot_positions()
        feet_vel = Jf @ kin.v
        J_base, drift_base, a_base = self._base_task(state, mpc, feet)
        t1 = time.perf_counter()

        stance = stance_at(mpc, state.t, state.foot_contact)
        legs = np.flatnonzero(stance)
        nc = len(legs)
        n = NV + 3 * nc
        Jc = Jf[legs].reshape(3 * nc, NV)
        f_mpc = mpc.forces_at(state.t)[legs].ravel()

        # cost 0.5 x^T H x + g^T x as a sum of weighted least-squares tasks |A x - b|^2
        H = np.zeros((n, n))
        g = np.zeros(n)

        def task(A_dv, b, w, cols=slice(0, NV)):
            H[cols, cols] += w * A_dv.T @ A_dv
            g[cols] -= w * A_dv.T @ b

        task(J_base, a_base - drift_base, s.w_base)
        for i in range(4):
            if stance[i] or mpc.swing[i] is None:
                continue
            p_des, v_des, a_des = swing_target(mpc.swing[i], state.t, s.late_speed)
            a_i = a_des + s.swing_kp * (p_des - feet[i]) + s.swing_kd * (v_des - feet_vel[i])
            task(Jf[i], a_i - drift_f[i], s.w_swing)
        sel = np.zeros((12, NV))
        sel[:, 6:] = np.eye(12)
        dq = state.dq
        task(sel, s.posture_kp * (self.q_nominal - state.q) - s.posture_kd * dq, s.w_posture)
        if nc:
            fs = slice(NV, n)
            H[fs, fs] += s.w_force * np.eye(3 * nc)
            g[fs] -= s.w_force * f_mpc
        H += s.w_reg * np.eye(n)

        # equalities: floating base dynamics, stance feet fixed
        A = np.zeros((6 + 3 * nc, n))
        b = np.zeros(6 + 3 * nc)
        A[0:6, :NV] = M[0:6]
        A[0:6, NV:] = -Jc[:, 0:6].T
        b[0:6] = -h[0:6]
        A[6:, :NV] = Jc
        b[6:] = -drift_f[legs].ravel()
        # inequalities: torque limits, friction pyramid, normal force bounds
        n_in = 12 + 5 * nc
        C = np.zeros((n_in, n))
        lo = np.full(n_in, -1e20)
        hi = np.zeros(n_in)
        C[0:12, :NV] = M[6:]
        C[0:12, NV:] = -Jc[:, 6:].T
        limit = s.torque_margin * self.effort
        if s.compensate_joint_friction:       # keep room for the friction feed-forward added below
            limit = limit - self.friction - self.damping * (np.abs(dq) + 1.0)
        lo[0:12] = -limit - h[6:]
        hi[0:12] = limit - h[6:]
        for j in range(nc):
            r = 12 + 5 * j
            c = NV + 3 * j
            C[r:r + 4, c:c + 3] = [[1, 0, -s.mu], [-1, 0, -s.mu], [0, 1, -s.mu], [0, -1, -s.mu]]
            C[r + 4, c + 2] = 1.0
            lo[r + 4], hi[r + 4] = s.fz_min, s.fz_max
        t2 = time.perf_counter()
        x, ok, status = self._qp(tuple(stance), H, g, A, b, C, lo, hi)
        t3 = time.perf_counter()
        timings = {"pinocchio": (t1 - t0) * 1e3, "build": (t2 - t1) * 1e3, "solve": (t3 - t2) * 1e3}
        forces = np.zeros((4, 3))
        if not ok:
            self.failures += 1
            return WbcResult(command=None, ok=False, status=status, forces=forces, dv=np.zeros(NV),
                             timings_ms=timings)
        dv, f = x[:NV], x[NV:]
        forces[legs] = f.reshape(nc, 3)
        dt = s.control_dt
        # The bridge holds (q*, qd*) over the tick while the joints accelerate: a qd* of the
        # tick's end would make its Kd term add Kd dt dv (as much as the leg's own inertia
        # needs); the tick's mean velocity keeps that term about zero on average.
        qd_des = dq + dv[6:] * (dt / 2)
        # the URDF's joint Coulomb friction and viscous damping (MuJoCo simulates both)
        tau = M[6:] @ dv + h[6:] - Jc[:, 6:].T @ f
        if s.compensate_joint_friction:
            tau = tau + self.friction * np.tanh(qd_des / s.friction_velocity) + self.damping * qd_des
        q_des = state.q + dq * (dt / 2) + dv[6:] * (dt * dt / 8)
        cmd = LegCommand(q=q_des, qd=qd_des, tau=tau, stance=stance, kp=np.full(12, s.joint_kp),
                         kd=np.full(12, s.joint_kd))
        return WbcResult(command=cmd, ok=True, status="solved", forces=forces, dv=dv, timings_ms=timings)

    def _qp(self, key, H, g, A, b, C, lo, hi):
        n, n_eq, n_in = H.shape[0], A.shape[0], C.shape[0]
        qp = self.solvers.get(key)
        if qp is not None:
            qp.update(H=H, g=g, A=A, b=b, C=C, l=lo, u=hi)
            qp.solve()
        if qp is None or qp.results.info.status != proxsuite.proxqp.QPSolverOutput.PROXQP_SOLVED:
            qp = proxsuite.proxqp.dense.QP(n, n_eq, n_in)
            qp.settings.eps_abs = self.settings.qp_eps_abs
            qp.settings.max_iter = self.settings.qp_max_iter
            qp.init(H, g, A, b, C, lo, hi)
            qp.solve()
            # ProxSuite 0.8 crashes warm-starting a QP that has no previous result
            qp.settings.initial_guess = proxsuite.proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
            self.solvers[key] = qp
        info = qp.results.info
        if info.status != proxsuite.proxqp.QPSolverOutput.PROXQP_SOLVED:
            self.solvers.pop(key, None)
            return None, False, f"QP not solved: {info.status.name}"
        x = qp.results.x
        if not np.all(np.isfinite(x)):
            self.solvers.pop(key, None)
            return None, False, "QP solution not finite"
        return x.copy(), True, "solved"
