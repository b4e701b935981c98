"""The Go1's transform tree as robot_state_publisher computes it, with Pinocchio (no rclpy).

Every URDF joint is one transform from its parent link's frame to its child link's frame:
the fixed joints once (``/tf_static``), the 12 revolute joints from the joint angles
(``/tf``), and the base from the state estimate (``odom -> base``). The placements come
from one Pinocchio forward-kinematics pass with the base at the identity: for a joint
from link P to link C, ``T_PC = oMf[P]^-1 oMf[C]`` of the links' BODY frames, which is the
joint's origin times its motion, whatever fixed joints Pinocchio merged on the way.
"""

from __future__ import annotations

import functools
import xml.etree.ElementTree as ET
from typing import NamedTuple

import numpy as np
import pinocchio as pin

from legged_density_planner.common import robot
from legged_density_planner.common.lidar import LIDAR_FRAME, LidarSpec

LIDAR_PARENT = "base"       # the URDF's root link, which the lidar is mounted on (ros.topics.BASE_FRAME)


class Transform(NamedTuple):
    """The pose of ``child`` in ``parent``: translation (3,) and quaternion (4,) x, y, z, w."""

    parent: str
    child: str
    translation: np.ndarray
    rotation: np.ndarray


class UrdfJoint(NamedTuple):
    name: str
    kind: str        # fixed | revolute | continuous | prismatic
    parent: str
    child: str
    axis: tuple[float, float, float] = (1.0, 0.0, 0.0)     # in the child (joint) frame, URDF's default


@functools.lru_cache(maxsize=1)
def urdf_text() -> str:
    """The Go1 URDF as installed (``/robot_description``): its meshes are
    ``package://example-robot-data/robots/go1_description/meshes/*.dae``, which resolve
    wherever the ``share`` folder of example-robot-data is on the viewer's package path."""
    return robot.go1_urdf_path().read_text()


def urdf_joints(text: str | None = None) -> tuple[UrdfJoint, ...]:
    """The ``<joint>`` elements of the URDF (not those inside ``<transmission>``)."""
    root = ET.fromstring(text if text is not None else urdf_text())
    rows = []
    for j in root.findall("joint"):
        axis = j.find("axis")
        xyz = tuple(float(v) for v in axis.get("xyz").split()) if axis is not None else (1.0, 0.0, 0.0)
        rows.append(UrdfJoint(j.get("name"), j.get("type"), j.find("parent").get("link"), j.find("child").get("link"),
                              xyz))
    return tuple(rows)


def quat_xyzw(rotation: np.ndarray) -> np.ndarray:
    """A rotation matrix as a unit quaternion (x, y, z, w), w >= 0."""
    q = pin.Quaternion(np.asarray(rotation, float))
    q.normalize()
    xyzw = np.array([q.x, q.y, q.z, q.w])
    return -xyzw if xyzw[3] < 0 else xyzw


def _left_product(a) -> np.ndarray:
    """The 4x4 matrix L(a) with L(a) b = a (x) b, the Hamilton product of quaternions x, y, z, w."""
    x, y, z, w = (float(v) for v in a)
    return np.array([[w, -z, y, x], [z, w, -x, y], [-y, x, w, z], [-x, -y, -z, w]])


class RobotTransforms:
    """The link transforms of the Go1 from its joint angles (canonical order, ``robot.JOINT_NAMES``).

    :meth:`joint_transforms` is what a state message costs: each revolute joint's transform is
    its placement at zero (one Pinocchio pass, made once) times the rotation about its URDF
    axis, ``T_PC(q) = T_PC(0) R(axis, q)``, for the 12 joints at once in numpy;
    :meth:`joint_transforms_pinocchio` computes the same from a forward-kinematics pass (the
    tests hold the two to round-off)."""

    def __init__(self):
        self.model = robot.pinocchio_model()
        self.data = self.model.createData()
        joints = urdf_joints()
        self.fixed = tuple(j for j in joints if j.kind == "fixed")
        self.moving = tuple(j for j in joints if j.kind != "fixed")
        names = tuple(j.name for j in self.moving)
        if sorted(names) != sorted(robot.JOINT_NAMES):
            raise robot.RobotDescriptionError(f"URDF moving joints {names} are not {robot.JOINT_NAMES}")
        frame = {f.name: i for i, f in enumerate(self.model.frames) if f.type == pin.FrameType.BODY}
        missing = sorted({link for j in joints for link in (j.parent, j.child)} - set(frame))
        if missing:
            raise robot.RobotDescriptionError(f"URDF links without a Pinocchio body frame: {missing}")
        self._pairs = {j.name: (frame[j.parent], frame[j.child]) for j in joints}
        self._static = tuple(self._relative(j, self._placements(robot.nominal_stand()[1])) for j in self.fixed)
        zero = [self._relative(j, self._placements(np.zeros(len(robot.JOINT_NAMES)))) for j in self.moving]
        self._zero_t = np.array([t.translation for t in zero])
        self._zero_left = np.array([_left_product(t.rotation) for t in zero])     # q0 (x) . as (12, 4, 4)
        self._axes = np.array([j.axis for j in self.moving]) / np.linalg.norm([j.axis for j in self.moving], axis=1)[:, None]
        self._order = np.array([robot.JOINT_NAMES.index(j.name) for j in self.moving])
        self.pairs = tuple((j.parent, j.child) for j in self.moving)
        self._feet = [frame[f] for f in robot.FOOT_FRAMES]

    @property
    def links(self) -> tuple[str, ...]:
        return tuple(dict.fromkeys(link for j in self.fixed + self.moving for link in (j.parent, j.child)))

    def _placements(self, joints) -> list:
        q = robot.pin_q(np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0]), joints)
        pin.framesForwardKinematics(self.model, self.data, q)
        return self.data.oMf

    def _relative(self, joint: UrdfJoint, oMf) -> Transform:
        parent, child = self._pairs[joint.name]
        rel = oMf[parent].actInv(oMf[child])
        return Transform(joint.parent, joint.child, rel.translation.copy(), quat_xyzw(rel.rotation))

    def static(self) -> tuple[Transform, ...]:
        """The fixed joints' transforms (independent of the joint angles)."""
        return self._static

    @staticmethod
    def _checked(joints) -> np.ndarray:
        q = np.asarray(joints, float)
        if q.shape != (len(robot.JOINT_NAMES),) or not np.all(np.isfinite(q)):
            raise ValueError(f"joint angles must be {len(robot.JOINT_NAMES)} finite values, got {q!r}")
        return q

    def joint_arrays(self, joints) -> tuple[np.ndarray, np.ndarray]:
        """(translations (12, 3), rotations (12, 4) x, y, z, w) of the revolute joints, in the
        order of ``self.pairs`` (the URDF's), at the joint angles ``joints`` (canonical order)."""
        half = 0.5 * self._checked(joints)[self._order]
        turn = np.empty((len(half), 4))
        turn[:, :3] = self._axes * np.sin(half)[:, None]
        turn[:, 3] = np.cos(half)
        rot = np.matmul(self._zero_left, turn[:, :, None])[:, :, 0]
        rot[rot[:, 3] < 0] *= -1.0
        return self._zero_t, rot

    def joint_transforms(self, joints) -> list[Transform]:
        """The 12 revolute joints' transforms at the joint angles ``joints`` (12,), canonical order."""
        t, r = self.joint_arrays(joints)
        return [Transform(p, c, t[i], r[i]) for i, (p, c) in enumerate(self.pairs)]

    def joint_transforms_pinocchio(self, joints) -> list[Transform]:
        """:meth:`joint_transforms` from Pinocchio's forward kinematics at ``joints``."""
        oMf = self._placements(self._checked(joints))
        return [self._relative(j, oMf) for j in self.moving]

    def feet_in_base(self, joints) -> np.ndarray:
        """(4, 3) the feet (``robot.FOOT_FRAMES``) in the base frame at ``joints``."""
        q = robot.pin_q(np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0]), self._checked(joints))
        pin.forwardKinematics(self.model, self.data, q)
        return np.array([pin.updateFramePlacement(self.model, self.data, i).translation for i in self._feet])


def lidar_transform(spec: LidarSpec) -> Transform:
    """``base -> lidar``: the mount pose of the lidar ``spec`` (a fixed transform, /tf_static)."""
    return Transform(LIDAR_PARENT, LIDAR_FRAME, np.array(spec.mount_xyz, float), quat_xyzw(spec.mount_rotation()))


def as_se3(transform: Transform) -> pin.SE3:
    x, y, z, w = (float(v) for v in transform.rotation)
    return pin.SE3(pin.Quaternion(w, x, y, z).normalized().matrix(), np.asarray(transform.translation, float))


def lookup(tree: dict[str, Transform], frame: str, root: str) -> pin.SE3:
    """The pose of ``frame`` in ``root`` through ``tree`` ({child frame: its Transform}, one
    parent per frame, as in tf); KeyError naming the frame where the chain breaks."""
    pose = pin.SE3.Identity()
    seen = set()
    while frame != root:
        if frame in seen or frame not in tree:
            raise KeyError(f"no transform chain from {frame!r} up to {root!r}")
        seen.add(frame)
        pose = as_se3(tree[frame]) * pose
        frame = tree[frame].parent
    return pose
