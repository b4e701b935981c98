"""The locomotion problem around the NMPC: gait, contact FSM, footholds, swing, reference.

Each update takes the measured robot state and a base reference, and returns an
:class:`MpcOutput`: forces over the horizon, the contact schedule, the swing
trajectory of every leg that is (or will soon be) in the air, and the predicted
base motion. The whole-body controller interpolates it until the next update.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from centroidal_nmpc import gait as gaits
from centroidal_nmpc.model import CentroidalModel, centroidal_state, from_pinocchio
from centroidal_nmpc.mpc import CentroidalNMPC, MpcProblem, MpcSettings, MpcSolution
from legged_density_planner.common.interfaces import BaseReference
from legged_density_planner.common.rotations import wrap_angle
from centroidal_nmpc.reference import from_twist
from centroidal_nmpc.swing import raibert_foothold, swing_apex
from legged_density_planner.common.interfaces import SwingTrajectory
from legged_density_planner.common import robot
from legged_density_planner.common.kinematics import Go1Kinematics
from legged_density_planner.common.interfaces import RobotState
from legged_density_planner.common.interfaces import MpcOutput


@dataclass(frozen=True)
class LocomotionSettings:
    gait: str = "trot"
    period: float = 0.48
    duty: float = 0.5
    swing_height: float = 0.08
    swing_height_per_speed: float = 0.0  # s: apex added per m/s of the reference at touchdown (swing_apex)
    max_swing_height: float = 0.15       # m: the speed-raised apex at most this
    raibert_gain: float = 0.03          # k in k (v - v_ref)
    base_height: float | None = None    # None: the SRDF stance height
    touchdown_depth: float = 0.01       # m: swings aim this far below the ground (sure contact)
    early_touchdown_fraction: float = 0.6
    mpc: MpcSettings = field(default_factory=MpcSettings)


STANDING_REFERENCE_TRAVEL = 0.02   # m a reference may move away from the robot over a standing horizon


def standing_reference(reference: BaseReference, state: RobotState, height: float, t0: float, n: int,
                       dt: float) -> BaseReference | None:
    """A reference standing at the robot's base (its position and yaw, at ``height``) for a
    horizon in which every foot stands, when ``reference`` moves more than
    STANDING_REFERENCE_TRAVEL further from the robot over it; None otherwise (kept as it is).
    Four planted feet cannot follow a moving reference: the MPC leant the trunk after it. A
    restarted NMPC held in the stand (runner: repeated failures) under the body planner's
    trotting reference leant it 0.5 m forward over the feet until the robot fell; a /cmd_vel in
    the stand gait did the same up to the teleoperation's lead."""
    pos = reference.sample_many(t0 + dt * np.arange(n + 1))[0][:, :2]
    offset = np.linalg.norm(pos - np.asarray(state.base_pos[:2]), axis=1)
    if float(offset.max()) <= float(offset[0]) + STANDING_REFERENCE_TRAVEL:
        return None
    return from_twist(t0, state.base_pos[:2], state.yaw, (0.0, 0.0), 0.0, height, (n + 2) * dt, dt)


class LocomotionController:
    """Constant model (Pinocchio centroidal model, settings) + mutable workspace."""

    def __init__(self, settings: LocomotionSettings | None = None, model: CentroidalModel | None = None):
        self.settings = settings or LocomotionSettings()
        self.model = model or from_pinocchio()
        self.mpc = CentroidalNMPC(self.model, self.settings.mpc)
        self.kin = Go1Kinematics()
        height, stand = robot.nominal_stand()
        self.base_height = self.settings.base_height or height
        # neutral footholds: the feet of the SRDF stance, in the base frame
        self.kin.update(RobotState(0.0, np.array([0, 0, height]), np.array([0, 0, 0, 1.0]), np.zeros(3),
                                   np.zeros(3), stand, np.zeros(12), np.ones(4, bool)))
        self.neutral_feet = self.kin.foot_positions() - np.array([0, 0, height])
        self.reset()

    def reset(self) -> None:
        self.schedule = gaits.GaitSchedule()
        self.fsm = gaits.ContactFSM(early_fraction=self.settings.early_touchdown_fraction)
        self.mpc.reset()
        self.liftoff = [None] * 4       # (time, position) of each leg's current swing
        self.last_swing = [None] * 4
        self.last_output: MpcOutput | None = None
        self.updates = 0
        self.standing_references = 0    # updates whose moving reference was held (standing_reference)

    # ---- gait ----------------------------------------------------------------------
    def request_gait(self, name: str, t: float) -> float:
        s = self.settings
        gait = gaits.make_gait(name, s.period, s.duty)
        return self.schedule.switch_to(gait, t)

    @property
    def gait(self) -> str:
        return self.schedule.current.name

    # ---- update --------------------------------------------------------------------
    def update(self, state: RobotState, reference: BaseReference) -> MpcOutput:
        ms = self.settings.mpc
        t0, n, dt = state.t, ms.nodes, ms.dt
        self.kin.update(state)
        feet_now = self.kin.foot_positions()
        self.fsm.update(self.schedule, t0, state.foot_contact)
        stance_now = self.fsm.in_stance()
        contacts = self.schedule.contact_table(t0, dt, n)
        contacts[0] = stance_now            # the FSM's view: early and late touchdowns
        if contacts.all():
            held = standing_reference(reference, state, self.base_height, t0, n, dt)
            if held is not None:
                reference = held
                self.standing_references += 1
        x0 = centroidal_state(self.kin)
        x_ref = self._reference_states(reference, t0, n, dt)
        x0[5] = x_ref[0, 5] + wrap_angle(x0[5] - x_ref[0, 5])   # measured yaw next to the unwrapped ref
        feet = self._feet_over_horizon(t0, feet_now, contacts, reference, state)
        problem = MpcProblem(x0=x0, x_ref=x_ref, feet=feet, contacts=contacts)
        sol: MpcSolution = self.mpc.solve(problem, stamp=t0)
        swing = []
        for i in range(4):
            if self.fsm.state[i] == gaits.LATE:
                swing.append(self.last_swing[i])        # keep reaching down along the old swing
            else:
                swing.append(self._swing_trajectory(i, t0, feet_now, state, reference))
                self.last_swing[i] = swing[-1] or self.last_swing[i]
        swing = tuple(swing)
        out = MpcOutput(t0=t0, dt=dt, forces=sol.forces, contacts=contacts, states=sol.states,
                        swing=swing, stance_now=stance_now, gait=self.gait, ok=sol.ok,
                        status=sol.status, timings_ms=sol.timings_ms, request_stand=sol.request_stand)
        if sol.request_stand and not self.schedule.gait_at(t0).is_stand:
            self.request_gait("stand", t0)
        self.schedule.prune(t0 - 1.0)
        self.last_output = out
        self.updates += 1
        return out

    def _reference_states(self, reference: BaseReference, t0, n, dt):
        """(n + 1, 12) reference states at the nodes: the CoM of the base reference's pose (level,
        at its yaw), zero roll and pitch, its momentum, the angular momentum of its yaw rate."""
        pos, yaw, vel, yaw_rate = reference.sample_many(t0 + np.arange(n + 1) * dt)
        c, s = np.cos(yaw), np.sin(yaw)
        off = self.model.com_offset_body
        x_ref = np.zeros((n + 1, 12))
        x_ref[:, 0] = pos[:, 0] + c * off[0] - s * off[1]
        x_ref[:, 1] = pos[:, 1] + s * off[0] + c * off[1]
        x_ref[:, 2] = pos[:, 2] + off[2]
        x_ref[:, 5] = yaw
        x_ref[:, 6:9] = self.model.mass * vel
        x_ref[:, 9:12] = yaw_rate[:, None] * self.model.inertia_body[:, 2]
        return x_ref

    def _hip_ground(self, leg, pos, yaw) -> np.ndarray:
        """The leg's neutral foothold under the base pose (``pos``, ``yaw``), xy."""
        c, s = math.cos(yaw), math.sin(yaw)
        x, y = self.neutral_feet[leg, 0], self.neutral_feet[leg, 1]
        return np.array([pos[0] + c * x - s * y, pos[1] + s * x + c * y])

    def _foothold(self, leg: int, t_touchdown: float, reference: BaseReference, v_measured) -> np.ndarray:
        """Raibert foothold for a touchdown at ``t_touchdown`` (measured velocity for the next one)."""
        s = self.settings
        gait = self.schedule.gait_at(t_touchdown + 1e-6)
        stance_time = 0.0 if gait.is_stand else gait.stance_time
        pos, yaw, vel, yaw_rate = reference.sample(t_touchdown)
        v = vel[:2] if v_measured is None else v_measured
        return raibert_foothold(self._hip_ground(leg, pos, yaw), v, vel[:2], stance_time, s.raibert_gain,
                                yaw_rate, height=self.base_height)

    def _feet_over_horizon(self, t0, feet_now, contacts, reference, state):
        """Foot position at each node: the current foot while its stance lasts, then footholds."""
        n, dt = self.settings.mpc.nodes, self.settings.mpc.dt
        feet = np.repeat(feet_now[None], n, axis=0)
        touchdowns = contacts[1:] & ~contacts[:-1]              # [k - 1, leg]: a touchdown at node k
        for i in range(4):
            for j, k in enumerate(np.flatnonzero(touchdowns[:, i]) + 1):
                v_meas = state.base_lin_vel[:2] if j == 0 else None
                feet[k:, i] = self._foothold(i, t0 + k * dt, reference, v_meas)    # until the next one
        return feet

    def _swing_trajectory(self, leg: int, t0: float, feet_now, state, reference) -> SwingTrajectory | None:
        """The swing containing t0, or the next one if it starts within the horizon, for ``leg``."""
        s = self.settings
        if self.fsm.early[leg]:
            return None
        window = self.schedule.swing_window(leg, t0)
        if window is None:
            t_lift = self.schedule.next_liftoff(leg, t0, horizon=s.mpc.horizon)
            if not math.isfinite(t_lift):
                self.liftoff[leg] = None
                return None
            window = (t_lift, t_lift + self.schedule.gait_at(t_lift + 1e-6).swing_time)
            self.liftoff[leg] = (t_lift, feet_now[leg].copy())
        elif self.liftoff[leg] is None or abs(self.liftoff[leg][0] - window[0]) > 1e-6:
            self.liftoff[leg] = (window[0], feet_now[leg].copy())   # first update after liftoff
        end = self._foothold(leg, window[1], reference, state.base_lin_vel[:2])
        end[2] -= s.touchdown_depth
        start = self.liftoff[leg][1]
        height = s.swing_height
        if s.swing_height_per_speed > 0.0:
            speed = float(np.hypot(*reference.sample(window[1])[2][:2]))
            height = swing_apex(s.swing_height, s.swing_height_per_speed, speed, s.max_swing_height)
        return SwingTrajectory(start=start, end=end, t0=window[0], t1=window[1], height=height)
