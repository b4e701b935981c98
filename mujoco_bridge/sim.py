"""The simulated Go1 "motor driver": MuJoCo physics and the joint PD law (no rclpy).

At every physics step the driver applies, per joint,

    tau = tau_ff + Kp (q* - q) + Kd (qd* - qd)

clipped to the URDF effort limit (each clipped step is counted). The law runs inside
MuJoCo, as one general actuator per joint (mujoco_bridge.model): gain 1 on
ctrl = tau_ff + Kp q* + Kd qd*, bias -Kp q - Kd qd, force range the URDF effort; a
command sets ctrl, the gains set the bias. Like a real driver it falls back to damping
mode (tau = -Kd_damp qd: ctrl 0, bias -Kd_damp qd) when no command has arrived for
longer than a timeout, and it detects falls and obstacle contacts.
All vectors are in the canonical joint order of ``legged_density_planner.common.robot``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import mujoco
import numpy as np

from legged_density_planner.common import robot
from legged_density_planner.common.interfaces import JointCommand, SensorReadings
from legged_density_planner.common.rotations import quat_to_matrix, yaw_quat_xyzw
from legged_density_planner.common.validation import check_positive_fields, nonnegative_number
from mujoco_bridge import kernels
from mujoco_bridge import model as mjmodel
from mujoco_bridge.sensors import SensorModel, SensorNoise


COMMAND_POSITION_MARGIN = 0.1   # rad a q* may lie beyond the URDF position limits
COMMAND_SPEED_FACTOR = 3.0      # x the URDF velocity limit a qd* may reach
MAX_KP, MAX_KD = 1_000.0, 100.0  # N m / rad, N m s / rad: the largest gains the driver takes


class CommandError(ValueError):
    """A joint command that the driver refuses (the reason is the message)."""


@dataclass(frozen=True)
class DriverSettings:
    physics_dt: float = 0.001
    control_dt: float = 0.002
    kp: np.ndarray = field(default_factory=lambda: np.full(robot.NUM_JOINTS, 40.0))
    kd: np.ndarray = field(default_factory=lambda: np.full(robot.NUM_JOINTS, 1.0))
    damping_kd: float = 2.0
    command_timeout: float = 0.1        # s of sim time without a command -> damping mode
    fall_height: float = 0.12           # m, base below this is a fall
    fall_tilt: float = math.radians(60)  # rad, trunk tilt past this is a fall

    def __post_init__(self):
        check_positive_fields(self, ("physics_dt", "control_dt", "command_timeout", "fall_height", "fall_tilt"))
        nonnegative_number("damping_kd", self.damping_kd)
        ratio = self.control_dt / self.physics_dt
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ValueError(f"control_dt {self.control_dt} must be a whole multiple of "
                             f"physics_dt {self.physics_dt}")
        object.__setattr__(self, "kp", per_joint("kp", self.kp))
        object.__setattr__(self, "kd", per_joint("kd", self.kd))

    @property
    def substeps(self) -> int:
        return int(round(self.control_dt / self.physics_dt))


def geom_kinds(model: mujoco.MjModel, ix: mjmodel.Indices) -> np.ndarray:
    """Each geom's kind for the driver's contact checks (``kernels.BODY``, ``FOOT``, ``OBSTACLE``,
    ``FLOOR`` or ``OTHER``), int8 (ngeom,)."""
    kind = np.full(model.ngeom, kernels.OTHER, dtype=np.int8)
    kind[np.asarray(ix.robot_geoms, dtype=int)] = kernels.BODY
    kind[np.asarray(ix.foot_geom, dtype=int)] = kernels.FOOT
    kind[np.asarray(ix.obstacle_geoms, dtype=int)] = kernels.OBSTACLE
    kind[ix.floor_geom] = kernels.FLOOR
    return kind


def per_joint(name: str, values) -> np.ndarray:
    """A per-joint gain from 1 value (all), 3 (hip, thigh, calf) or 12 (canonical order)."""
    arr = np.atleast_1d(np.asarray(values, dtype=float)).ravel()
    if arr.size == 1:
        arr = np.full(robot.NUM_JOINTS, arr[0])
    elif arr.size == len(robot.JOINT_KINDS):
        arr = np.tile(arr, len(robot.LEGS))
    elif arr.size != robot.NUM_JOINTS:
        raise ValueError(f"{name} needs 1, 3 or {robot.NUM_JOINTS} values, got {arr.size}")
    if not np.all(np.isfinite(arr)) or np.any(arr < 0):
        raise ValueError(f"{name} must be finite and >= 0, got {arr.tolist()}")
    return arr


def command_from_named(names, q, qd, tau, stamp: float = 0.0) -> JointCommand:
    """Validate a named command and reorder it to the canonical order (raises CommandError)."""
    names = list(names)
    n = len(names)
    for label, values in (("position (q*)", q), ("velocity (qd*)", qd), ("effort (tau_ff)", tau)):
        if len(values) != n:
            raise CommandError(f"{label} has {len(values)} values for {n} joint names")
    unknown = [x for x in names if x not in robot.JOINT_NAMES]
    if unknown:
        raise CommandError(f"unknown joint names {unknown}")
    if len(set(names)) != n:
        raise CommandError(f"duplicate joint names in {names}")
    if n != robot.NUM_JOINTS:
        missing = [x for x in robot.JOINT_NAMES if x not in names]
        raise CommandError(f"command must name all {robot.NUM_JOINTS} joints, missing {missing}")
    arrays = [np.asarray(v, dtype=float) for v in (q, qd, tau)]
    for label, arr in zip(("position (q*)", "velocity (qd*)", "effort (tau_ff)"), arrays):
        bad = ~np.isfinite(arr)
        if bad.any():
            first = int(np.flatnonzero(bad)[0])
            raise CommandError(f"{label} of {names[first]} is {arr[first]!r} (not finite)")
    perm = robot.permutation(names, robot.JOINT_NAMES)
    q, qd, tau = (a[perm] for a in arrays)
    lim = robot.urdf_joint_limits()
    for label, values, low, high in (
            ("position (q*)", q, lim.lower - COMMAND_POSITION_MARGIN, lim.upper + COMMAND_POSITION_MARGIN),
            ("velocity (qd*)", qd, -COMMAND_SPEED_FACTOR * lim.velocity, COMMAND_SPEED_FACTOR * lim.velocity),
            ("effort (tau_ff)", tau, -lim.effort - 1e-9, lim.effort + 1e-9)):
        bad = np.flatnonzero((values < low) | (values > high))
        if bad.size:
            i = int(bad[0])
            raise CommandError(f"{label} of {robot.JOINT_NAMES[i]} is {values[i]!r}, outside the URDF limits "
                               f"[{low[i]:.4g}, {high[i]:.4g}]")
    return JointCommand(q, qd, tau, float(stamp))


@dataclass(frozen=True)
class SimState:
    """What the driver reports after a control tick."""

    time: float
    base_pos: np.ndarray        # world, m
    base_quat: np.ndarray       # (x, y, z, w), base -> world
    base_lin_vel: np.ndarray    # world frame, m/s
    base_ang_vel: np.ndarray    # base frame, rad/s
    q: np.ndarray               # canonical order
    dq: np.ndarray
    tau: np.ndarray             # torque applied at the last physics step
    foot_contact: np.ndarray    # (4,) bool, FL FR RL RR
    foot_force: np.ndarray      # (4, 3) force of the floor on each foot, world frame, N
    foot_pos: np.ndarray        # (4, 3) foot sphere centres, world frame
    damping_mode: bool
    fallen: bool
    sensors: SensorReadings     # what the robot's own sensors measure (IMU, encoders, foot forces)

    @property
    def base_lin_vel_body(self) -> np.ndarray:
        return quat_to_matrix(self.base_quat).T @ self.base_lin_vel


COUNTERS = ("physics_steps", "falls", "obstacle_contact_steps", "command_timeouts",
            "rejected_commands", "clipped_steps", "damped_down")


class Go1Sim:
    """A MuJoCo Go1 with the driver's PD law, safety logic and counters."""

    def __init__(self, obstacles=(), settings: DriverSettings | None = None,
                 mujoco_settings: dict | None = None, sensor_noise: SensorNoise | None = None):
        self.settings = settings or DriverSettings()
        spec = mjmodel.build_spec(obstacles, mujoco_settings)
        spec.option.timestep = self.settings.physics_dt
        self.model = spec.compile()
        self.data = mujoco.MjData(self.model)
        self.ix = mjmodel.indices(self.model)
        self.obstacles = tuple(mjmodel.as_cylinder(o) for o in obstacles)
        limits = robot.urdf_joint_limits()
        self.effort_limit = limits.effort.copy()
        self._mass = float(self.model.body_mass.sum())
        self._geom_kind = geom_kinds(self.model, self.ix)
        self._foot_leg = np.full(self.model.ngeom, -1, dtype=np.int64)
        self._foot_leg[np.asarray(self.ix.foot_geom, dtype=int)] = np.arange(len(self.ix.foot_geom))
        self._pyramidal = int(self.model.opt.cone == mujoco.mjtCone.mjCONE_PYRAMIDAL)
        acts = np.asarray(self.ix.actuator, dtype=int)
        if not np.array_equal(acts, np.arange(acts[0], acts[0] + len(acts))):
            raise robot.RobotDescriptionError(f"the joint actuators must be consecutive, got ids {acts.tolist()}")
        self._actuators = slice(int(acts[0]), int(acts[0]) + len(acts))   # canonical joint order
        self._first_actuator = int(acts[0])
        r = self.ix.root_qpos
        self._quat_xyzw = np.array([r + 4, r + 5, r + 6, r + 3])   # the base quaternion (x, y, z, w) in qpos
        self._cos_fall_tilt = math.cos(self.settings.fall_tilt)
        self._pd_mode = None              # what the actuators hold: "pd", "damping" (None: not set yet)
        self._gains_in_model = None       # the (kp, kd) arrays the actuators' bias holds in "pd"
        self.counters = dict.fromkeys(COUNTERS, 0)
        self.kp = self.settings.kp.copy()
        self.kd = self.settings.kd.copy()
        self.command: JointCommand | None = None
        self._last_command_time = -math.inf
        self.damping_mode = True          # no command yet: the motors only damp
        self.fallen = False
        self.lowered = False              # the damping mode laid the robot down (upright; not a fall)
        self.last_clipped = False
        self.sensors = SensorModel(self.model, self.settings.control_dt, sensor_noise)
        self.reset()

    # ---- set-up ---------------------------------------------------------------------
    def reset(self, base_pos=None, yaw: float = 0.0, joints=None) -> None:
        """Put the robot at rest at a pose (default: the SRDF stance on the floor)."""
        height, stand = robot.nominal_stand()
        base_pos = np.array([0.0, 0.0, height] if base_pos is None else base_pos, dtype=float)
        joints = stand if joints is None else np.asarray(joints, dtype=float)
        mujoco.mj_resetData(self.model, self.data)
        r = self.ix.root_qpos
        self.data.qpos[r:r + 3] = base_pos
        qx, qy, qz, qw = yaw_quat_xyzw(yaw)
        self.data.qpos[r + 3:r + 7] = [qw, qx, qy, qz]  # MuJoCo stores w first
        self.data.qpos[self.ix.qpos] = joints
        self._pd_mode = None
        self._set_damping()
        mujoco.mj_forward(self.model, self.data)
        self.command = None
        self._last_command_time = -math.inf
        self.damping_mode = True
        self.fallen = False
        self.lowered = False
        self.counters = dict.fromkeys(COUNTERS, 0)
        self.sensors.reset()
        self._read_sensors()

    def _read_sensors(self) -> None:
        """Sample the sensors once per physics time read (so that the noise sequence, and a
        lockstep run, does not depend on how often the state is read)."""
        contact, force = self.foot_contacts()
        self._contacts, self._sensed_at = (contact, force), float(self.data.time)
        self._readings = self.sensors.readings(self.data, self.data.qpos[self.ix.qpos],   # (copies)
                                               self.data.qvel[self.ix.qvel], force)

    def set_gains(self, kp, kd) -> None:
        """Per-joint PD gains (1, 3 or 12 values each, at most MAX_KP and MAX_KD); refused whole if invalid."""
        kp, kd = per_joint("kp", kp), per_joint("kd", kd)
        for name, gains, bound in (("kp", kp, MAX_KP), ("kd", kd, MAX_KD)):
            if np.max(gains) > bound:
                raise ValueError(f"{name} must be at most {bound:g}, got {np.max(gains)!r}")
        self.kp, self.kd = kp, kd
        if self._pd_mode == "pd":
            self._set_pd()

    def set_command(self, command: JointCommand) -> None:
        self.command = command
        self._last_command_time = self.data.time
        if self._pd_mode == "pd":
            self._set_pd()

    # ---- the driver's law in the actuators ---------------------------------------------
    def _set_pd(self) -> None:
        """The actuators apply tau_ff + Kp (q* - q) + Kd (qd* - qd) of the command."""
        c, a = self.command, self._actuators
        self.data.ctrl[a] = c.tau + self.kp * c.q + self.kd * c.qd
        if self._pd_mode != "pd" or self._gains_in_model is not (self.kp, self.kd):
            self.model.actuator_biasprm[a, 1] = -self.kp
            self.model.actuator_biasprm[a, 2] = -self.kd
            self._gains_in_model = (self.kp, self.kd)
        self._pd_mode = "pd"

    def _set_damping(self) -> None:
        """The actuators apply -Kd_damp qd."""
        a = self._actuators
        self.data.ctrl[a] = 0.0
        self.model.actuator_biasprm[a, 1] = 0.0
        self.model.actuator_biasprm[a, 2] = -self.settings.damping_kd
        self._pd_mode, self._gains_in_model = "damping", None

    def reject_command(self) -> None:
        self.counters["rejected_commands"] += 1

    def apply_base_wrench(self, force, torque=(0.0, 0.0, 0.0)) -> None:
        """A world-frame force (N) and torque (N m) on the trunk at its CoM, held until the
        next call (zeros end it); refused whole unless finite and at most 1e4 in size."""
        w = np.concatenate([np.asarray(force, dtype=float).reshape(3), np.asarray(torque, dtype=float).reshape(3)])
        if not np.all(np.isfinite(w)) or np.any(np.abs(w) > 1e4):
            raise ValueError(f"base wrench must be 6 finite values of at most 1e4, got {w.tolist()}")
        self.data.xfrc_applied[self.ix.base_body, :] = w

    @property
    def base_wrench(self) -> np.ndarray:
        """The world-frame (force, torque) applied on the trunk now."""
        return self.data.xfrc_applied[self.ix.base_body].copy()

    @property
    def time(self) -> float:
        return float(self.data.time)

    @property
    def mass(self) -> float:
        return self._mass

    # ---- stepping -------------------------------------------------------------------
    def _update_mode(self) -> None:
        """Command or damping mode for the next physics step (a stale command times out)."""
        stale = self.data.time - self._last_command_time > self.settings.command_timeout + 1e-12
        if self.command is None or stale:
            if not self.damping_mode and self.command is not None:
                self.counters["command_timeouts"] += 1
            self.damping_mode = True
            if self._pd_mode != "damping":
                self._set_damping()
            return
        self.damping_mode = False
        if self._pd_mode != "pd":
            self._set_pd()

    def step_physics(self) -> None:
        self._update_mode()
        d = self.data
        mujoco.mj_step(self.model, d)
        # the force MuJoCo applied, after its force range: at the limit exactly when clipped
        flags = kernels.step_flags(d.actuator_force, self._first_actuator, self.effort_limit, d.contact.geom,
                                   self._geom_kind, d.qpos, self.ix.root_qpos, self.settings.fall_height,
                                   self._cos_fall_tilt)
        self.counters["physics_steps"] += 1
        self.last_clipped = bool(flags & kernels.CLIPPED)
        if flags:
            self._count(flags)

    def step_control(self) -> SimState:
        """Advance one control period (``substeps`` physics steps) and return the state."""
        for _ in range(self.settings.substeps):
            self.step_physics()
        return self.state()

    def _count(self, flags: int) -> None:
        """The counters and the fall of a physics step whose ``kernels.step_flags`` are ``flags``."""
        if flags & kernels.CLIPPED:
            self.counters["clipped_steps"] += 1
        if flags & kernels.TOUCHING_OBSTACLE:
            self.counters["obstacle_contact_steps"] += 1
        tipped = bool(flags & kernels.TIPPED)
        down = bool(flags & (kernels.OFF_FEET | kernels.LOW))
        if down and not tipped and self.damping_mode and self.command is not None and not self.fallen:
            # the commands stopped and the damping lowered the trunk to the floor, upright: lying, not a fall
            if not self.lowered:
                self.counters["damped_down"] += 1
            self.lowered = True
            down = False
        fell = down or tipped
        if fell and not self.fallen:
            self.counters["falls"] += 1
        self.fallen = self.fallen or fell

    # ---- state ----------------------------------------------------------------------
    def foot_contacts(self) -> tuple[np.ndarray, np.ndarray]:
        """(contact flags (4,), floor-on-foot forces (4, 3) in the world frame)."""
        contact = np.empty(len(robot.LEGS), dtype=bool)
        force = np.empty((len(robot.LEGS), 3))
        d = self.data
        c = d.contact
        kernels.foot_forces(c.geom, c.frame, c.efc_address, c.dim, c.friction, d.efc_force, self._pyramidal,
                            self._foot_leg, contact, force)
        return contact, force

    def state(self) -> SimState:
        d, ix = self.data, self.ix
        r, v = ix.root_qpos, ix.root_qvel
        if self._sensed_at != d.time:
            self._read_sensors()
        contact, force = self._contacts
        return SimState(           # (an index array's read is a copy)
            time=float(d.time),
            base_pos=d.qpos[r:r + 3].copy(),
            base_quat=d.qpos[self._quat_xyzw],        # MuJoCo stores w first
            base_lin_vel=d.qvel[v:v + 3].copy(),      # free joint: world-frame linear velocity
            base_ang_vel=d.qvel[v + 3:v + 6].copy(),  # free joint: body-frame angular velocity
            q=d.qpos[ix.qpos],
            dq=d.qvel[ix.qvel],
            tau=d.actuator_force[ix.actuator],
            foot_contact=contact,
            foot_force=force,
            foot_pos=d.site_xpos[ix.foot_site],
            damping_mode=self.damping_mode,
            fallen=self.fallen,
            sensors=self._readings,
        )
