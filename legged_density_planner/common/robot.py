"""The Go1 description shared by every stage (no rclpy).

The URDF of example-robot-data is the single source of truth. It is found from
the installed distribution (never a hard-coded path); mass, inertias and joint
limits come from it through Pinocchio. Joint and leg order is resolved by name:
the canonical order of this project is Pinocchio's (FL, FR, RL, RR; hip, thigh,
calf), and every other ordering (MuJoCo's FR, FL, RR, RL) is mapped by name.
"""

from __future__ import annotations

import functools
import math
import importlib.metadata
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

LEGS: tuple[str, ...] = ("FL", "FR", "RL", "RR")
JOINT_KINDS: tuple[str, ...] = ("hip", "thigh", "calf")
JOINT_NAMES: tuple[str, ...] = tuple(f"{leg}_{kind}_joint" for leg in LEGS for kind in JOINT_KINDS)
FOOT_FRAMES: tuple[str, ...] = tuple(f"{leg}_foot" for leg in LEGS)
BASE_LINK = "trunk"
NUM_JOINTS = len(JOINT_NAMES)

_EXAMPLE_ROBOT_DATA_GO1 = "cmeel.prefix/share/example-robot-data/robots/go1_description"


class RobotDescriptionError(RuntimeError):
    """The Go1 description could not be found or is not what we expect."""


@functools.lru_cache(maxsize=1)
def go1_description_dir() -> Path:
    """Folder of the Go1 description inside the installed example-robot-data."""
    try:
        dist = importlib.metadata.distribution("example-robot-data")
    except importlib.metadata.PackageNotFoundError as exc:  # pragma: no cover - install error
        raise RobotDescriptionError(
            "example-robot-data is not installed: `pip install example-robot-data`") from exc
    folder = Path(dist.locate_file(_EXAMPLE_ROBOT_DATA_GO1))
    if not (folder / "urdf" / "go1.urdf").is_file():
        raise RobotDescriptionError(f"go1.urdf not found under {folder}")
    return folder


def go1_urdf_path() -> Path:
    return go1_description_dir() / "urdf" / "go1.urdf"


def go1_srdf_path() -> Path:
    return go1_description_dir() / "srdf" / "go1.srdf"


def permutation(from_names, to_names) -> np.ndarray:
    """Index array p with to[i] == from[p[i]]: reorder a vector by name.

    ``x_to = x_from[permutation(from_names, to_names)]``.
    """
    index = {name: i for i, name in enumerate(from_names)}
    missing = [n for n in to_names if n not in index]
    if missing:
        raise KeyError(f"names not present in source order: {missing}")
    return np.array([index[n] for n in to_names], dtype=int)


@dataclass(frozen=True)
class JointLimits:
    """Per joint, in canonical order (JOINT_NAMES)."""

    effort: np.ndarray
    velocity: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    damping: np.ndarray
    friction: np.ndarray


@functools.lru_cache(maxsize=1)
def urdf_joint_limits() -> JointLimits:
    """Effort, velocity and position limits, damping and friction read from the URDF."""
    root = ET.parse(go1_urdf_path()).getroot()
    rows = {}
    for joint in root.findall("joint"):  # not the <transmission> children
        name = joint.get("name")
        if name not in JOINT_NAMES:
            continue
        limit = joint.find("limit")
        dyn = joint.find("dynamics")
        rows[name] = (
            float(limit.get("effort")), float(limit.get("velocity")),
            float(limit.get("lower")), float(limit.get("upper")),
            float(dyn.get("damping", 0.0)) if dyn is not None else 0.0,
            float(dyn.get("friction", 0.0)) if dyn is not None else 0.0,
        )
    missing = [n for n in JOINT_NAMES if n not in rows]
    if missing:
        raise RobotDescriptionError(f"URDF lacks joints {missing}")
    table = np.array([rows[n] for n in JOINT_NAMES])
    return JointLimits(*(table[:, i].copy() for i in range(6)))


@functools.lru_cache(maxsize=1)
def srdf_standing_pose() -> tuple[np.ndarray, np.ndarray]:
    """(base pose xyz+quat xyzw, joint angles in canonical order) of the SRDF 'standing' state."""
    root = ET.parse(go1_srdf_path()).getroot()
    for state in root.iter("group_state"):
        if state.get("name") != "standing":
            continue
        values = {j.get("name"): [float(v) for v in j.get("value").split()] for j in state.iter("joint")}
        base = np.array(values["root_joint"])
        q = np.array([values[n][0] for n in JOINT_NAMES])
        return base, q
    raise RobotDescriptionError("SRDF has no 'standing' group_state")


FOOT_RADIUS = 0.02  # collision sphere of <leg>_foot in the URDF; checked in the tests

#: The fastest walk the stack asks of the Go1's trot (period 0.48 s, duty 0.5): 1 m/s, a stride
#: of 0.24 m per stance (the foothold is v T_stance / 2 = 0.12 m ahead of the hip, within the
#: footholds' 0.15 m bound); the yaw rate 1.5 rad/s. The body planner refuses a max_speed or
#: max_yaw_rate above them (naming the bound); the NMPC clamps /cmd_vel there by default.
#: test/test_locomotion.py walks 1 m/s and turns at 1 rad/s in closed loop.
MAX_TROT_SPEED = 1.0        # m/s
MAX_TROT_YAW_RATE = 1.5     # rad/s


def check_trot_speed(field: str, value: float, bound: float = MAX_TROT_SPEED, unit: str = "m/s") -> float:
    """``value`` if the trot supports it (finite, > 0, at most ``bound``); a ValueError naming
    ``field``, the value and the bound otherwise."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
        raise ValueError(f"{field} must be a finite number > 0, got {value!r}")
    if value > bound:
        raise ValueError(f"{field} {value:g} {unit} is above what the trot supports: at most {bound:g} {unit}")
    return float(value)


@functools.lru_cache(maxsize=1)
def pinocchio_model():
    """Free-flyer Pinocchio model of the Go1 (model only; make data with model.createData())."""
    import pinocchio as pin

    model = pin.buildModelFromUrdf(str(go1_urdf_path()), pin.JointModelFreeFlyer())
    names = list(model.names)[2:]
    if tuple(names) != JOINT_NAMES:
        raise RobotDescriptionError(f"Pinocchio joint order {names} differs from {JOINT_NAMES}")
    return model


def pin_q(base_pos, base_quat_xyzw, joints) -> np.ndarray:
    """Pinocchio configuration from base position, quaternion (x, y, z, w) and canonical joints."""
    return np.concatenate([np.asarray(base_pos, float), np.asarray(base_quat_xyzw, float),
                           np.asarray(joints, float)])


@functools.lru_cache(maxsize=1)
def nominal_stand() -> tuple[float, np.ndarray]:
    """(base height with the four foot spheres on the floor, joint angles) for the SRDF stance."""
    import pinocchio as pin

    model = pinocchio_model()
    data = model.createData()
    _, joints = srdf_standing_pose()
    q = pin_q([0, 0, 0], [0, 0, 0, 1], joints)
    pin.framesForwardKinematics(model, data, q)
    feet_z = [data.oMf[model.getFrameId(f)].translation[2] for f in FOOT_FRAMES]
    return float(-np.mean(feet_z) + FOOT_RADIUS), joints.copy()


def total_mass() -> float:
    return float(sum(inertia.mass for inertia in pinocchio_model().inertias))


def static_stand_torques(base_height: float | None = None, joints=None) -> np.ndarray:
    """Joint torques (canonical order) that hold the robot still on four feet.

    Static equilibrium of the floating base: g(q) = S^T tau + sum_i J_i^T f_i.
    The six base rows fix the foot forces (minimum-norm solution), the joint rows
    then give tau = g_j(q) - sum_i J_ij^T f_i. Pinocchio computes g and J.
    """
    import pinocchio as pin

    height, stand = nominal_stand()
    height = height if base_height is None else base_height
    joints = stand if joints is None else np.asarray(joints, float)
    model = pinocchio_model()
    data = model.createData()
    q = pin_q([0, 0, height], [0, 0, 0, 1], joints)
    gravity = pin.computeGeneralizedGravity(model, data, q)
    pin.computeJointJacobians(model, data, q)
    pin.framesForwardKinematics(model, data, q)
    jac = np.vstack([
        pin.getFrameJacobian(model, data, model.getFrameId(f), pin.LOCAL_WORLD_ALIGNED)[:3]
        for f in FOOT_FRAMES])                     # (12, nv): stacked foot linear Jacobians
    forces = np.linalg.lstsq(jac[:, :6].T, gravity[:6], rcond=None)[0]
    return gravity[6:] - jac[:, 6:].T @ forces
