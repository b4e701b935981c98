"""Build the MuJoCo Go1 from the example-robot-data URDF with mujoco.MjSpec (no rclpy).

What is added to the URDF comes from ``urdf/go1_mujoco.yaml``: the free joint, a
floor, one PD actuator per joint limited to the URDF effort (the driver's law), foot contact
friction, and vertical cylinder obstacles placed from a scenario.

Geom groups: every geom of the robot's bodies is in :data:`ROBOT_GEOM_GROUP`, the world's
(floor, obstacles) in :data:`WORLD_GEOM_GROUP`. Groups change no physics (contacts follow
contype/conaffinity); the simulated lidar casts its rays against the world's group only
(mujoco_bridge.lidar), so it never sees the robot itself. MuJoCo's viewer draws groups 0-2
by default and the videos' renderer sets the robot's primitives' group itself
(mujoco_bridge.render): both still show what they showed.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np
import yaml

from legged_density_planner.common import robot
from mujoco_bridge import sensors

FLOOR = "floor"
ROOT_JOINT = "root"
ROBOT_COLLISION_BIT = 1     # robot geoms: contype 1, conaffinity 0 -> no self-collision
WORLD_COLLISION_BIT = 1     # floor and obstacles: contype 0, conaffinity 1
WORLD_GEOM_GROUP = 0        # floor and obstacles: what the lidar's rays see
ROBOT_GEOM_GROUP = 1        # every geom on the robot's bodies: never seen by the lidar


def default_settings_path() -> Path:
    """urdf/go1_mujoco.yaml, in the source tree or in the installed share folder."""
    here = Path(__file__).resolve().parent.parent / "urdf" / "go1_mujoco.yaml"
    if here.is_file():
        return here
    from ament_index_python.packages import get_package_share_directory  # installed layout

    return Path(get_package_share_directory("legged_density_planner")) / "urdf" / "go1_mujoco.yaml"


@functools.lru_cache(maxsize=8)
def load_settings(path: str | None = None) -> dict:
    with open(path or default_settings_path(), encoding="utf-8") as f:
        return yaml.safe_load(f)


@dataclass(frozen=True)
class Cylinder:
    """A vertical obstacle: centre (x, y) in the world frame and physical radius."""

    x: float
    y: float
    radius: float

    def __post_init__(self):
        for field in ("x", "y", "radius"):
            value = getattr(self, field)
            if not np.isfinite(value):
                raise ValueError(f"obstacle {field} must be finite, got {value!r}")
        if self.radius <= 0:
            raise ValueError(f"obstacle radius must be > 0, got {self.radius!r}")


def as_cylinder(obstacle) -> Cylinder:
    """Accept a Cylinder, an object with .center/.physical_radius (or .radius), or (x, y, r)."""
    if isinstance(obstacle, Cylinder):
        return obstacle
    if hasattr(obstacle, "center"):
        radius = getattr(obstacle, "physical_radius", None) or obstacle.radius
        return Cylinder(float(obstacle.center[0]), float(obstacle.center[1]), float(radius))
    x, y, r = (float(v) for v in obstacle[:3])
    return Cylinder(x, y, r)


def build_spec(obstacles=(), settings: dict | None = None) -> mujoco.MjSpec:
    """The Go1 scene as an MjSpec (compile it with ``spec.compile()``)."""
    settings = settings or load_settings()
    spec = mujoco.MjSpec.from_file(str(robot.go1_urdf_path()))
    spec.modelname = "go1_scene"
    # The URDF loader has dropped the Collada visuals already (spec.meshes is empty); keep
    # the rest at compile time (discardvisual would also drop the floor's material).
    spec.compiler.discardvisual = False
    phys = settings["physics"]
    spec.option.timestep = float(phys["timestep"])
    spec.option.integrator = getattr(mujoco.mjtIntegrator, f"mjINT_{phys['integrator'].upper()}")
    spec.option.cone = getattr(mujoco.mjtCone, f"mjCONE_{phys['cone'].upper()}")
    spec.option.iterations = int(phys["iterations"])

    # The URDF's dummy root link carries a 1e-6 inertia MuJoCo rejects: let the
    # trunk, fused into it, carry the mass. Visual meshes are Collada: discarded
    # by the URDF loader (compiler.discardvisual), collision geometry is primitives.
    base = spec.body("base")
    base.explicitinertial = False
    base.mass = 0.0
    base.inertia = np.zeros(3)
    base.fullinertia = np.full(6, np.nan)  # nan = unset in MjSpec
    base.add_freejoint(name=ROOT_JOINT)

    contact = settings["contacts"]
    solref = np.array(contact["solref"], float)
    solimp = np.array(contact["solimp"], float)
    for geom in spec.geoms:
        geom.contype, geom.conaffinity = ROBOT_COLLISION_BIT, 0
        geom.group = ROBOT_GEOM_GROUP
        geom.solref, geom.solimp = solref, solimp
    for foot in robot.FOOT_FRAMES:
        body = spec.body(foot)
        spheres = [g for g in body.geoms if g.type == mujoco.mjtGeom.mjGEOM_SPHERE]
        if len(spheres) != 1:
            raise robot.RobotDescriptionError(f"{foot}: expected one collision sphere, got {len(spheres)}")
        spheres[0].name = foot
        spheres[0].friction = np.array([contact["foot_friction"], 0.005, 0.0001])
        spheres[0].condim = 3
        body.add_site(name=foot, pos=[0, 0, 0], size=[0.005, 0, 0])
    sensors.add_imu(spec, robot.BASE_LINK)

    armature = float(settings["actuators"]["armature"])
    limits = robot.urdf_joint_limits()
    for name, effort in zip(robot.JOINT_NAMES, limits.effort):
        joint = spec.joint(name)
        joint.armature = armature
        act = spec.add_actuator()
        act.name = name
        act.target = name
        act.trntype = mujoco.mjtTrn.mjTRN_JOINT
        # the driver's PD law in MuJoCo (mujoco_bridge.sim): a general actuator of force
        # ctrl + biasprm[1] q + biasprm[2] qd, ctrl = tau_ff + Kp q* + Kd qd*, bias -Kp q - Kd qd,
        # limited to the URDF effort (Go1Sim sets the gains)
        act.gaintype = mujoco.mjtGain.mjGAIN_FIXED
        act.biastype = mujoco.mjtBias.mjBIAS_AFFINE
        act.gainprm = np.array([1.0] + [0.0] * 9)
        act.biasprm = np.zeros(10)
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_FALSE
        act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.forcerange = np.array([-effort, effort])

    scene = settings["scene"]
    world = spec.worldbody
    floor = world.add_geom(name=FLOOR, type=mujoco.mjtGeom.mjGEOM_PLANE,
                           size=np.array(scene["floor_size"], float),
                           rgba=np.array(scene["floor_rgba"], float))
    floor.friction = np.array([contact["floor_friction"], 0.005, 0.0001])
    # a 1 m checker on the floor, so that pictures and videos show the motion
    spec.add_texture(name="floor_checker", type=mujoco.mjtTexture.mjTEXTURE_2D,
                     builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER, width=64, height=64,
                     rgb1=np.array(scene["floor_rgba"][:3]), rgb2=0.8 * np.array(scene["floor_rgba"][:3]))
    material = spec.add_material(name="floor_checker")
    textures = list(material.textures)          # a copy: assign the whole list back
    textures[int(mujoco.mjtTextureRole.mjTEXROLE_RGB)] = "floor_checker"
    material.textures = textures
    material.texrepeat = np.array(scene["floor_size"][:2], float)  # half-lengths: 1 m squares
    floor.material = "floor_checker"
    floor.contype, floor.conaffinity = 0, WORLD_COLLISION_BIT
    floor.group = WORLD_GEOM_GROUP
    world.add_light(pos=[0, 0, 4.0], dir=[0, 0, -1], castshadow=0,
                    type=int(mujoco.mjtLightType.mjLIGHT_DIRECTIONAL))

    height = float(scene["obstacle_height"])
    for k, obstacle in enumerate(obstacles):
        cyl = as_cylinder(obstacle)
        geom = world.add_geom(name=f"obstacle_{k}", type=mujoco.mjtGeom.mjGEOM_CYLINDER,
                              size=np.array([cyl.radius, height / 2, 0.0]),
                              pos=np.array([cyl.x, cyl.y, height / 2]),
                              rgba=np.array(scene["obstacle_rgba"], float))
        geom.friction = np.array([contact["obstacle_friction"], 0.005, 0.0001])
        geom.contype, geom.conaffinity = 0, WORLD_COLLISION_BIT
        geom.group = WORLD_GEOM_GROUP
    return spec


@dataclass(frozen=True)
class Indices:
    """Addresses in the compiled model, all in canonical joint / foot order (by name)."""

    qpos: np.ndarray       # joint qpos addresses
    qvel: np.ndarray       # joint dof addresses
    actuator: np.ndarray   # actuator ids
    foot_geom: np.ndarray  # foot sphere geom ids (FL, FR, RL, RR)
    foot_site: np.ndarray
    floor_geom: int
    obstacle_geoms: np.ndarray
    robot_geoms: np.ndarray
    root_qpos: int
    root_qvel: int
    base_body: int


def indices(model: mujoco.MjModel) -> Indices:
    def jid(name):
        return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)

    def oid(kind, name):
        i = mujoco.mj_name2id(model, kind, name)
        if i < 0:
            raise KeyError(f"{name} not in the MuJoCo model")
        return i

    joints = [jid(n) for n in robot.JOINT_NAMES]
    obstacles = [i for i in range(model.ngeom)
                 if (mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, i) or "").startswith("obstacle_")]
    base = oid(mujoco.mjtObj.mjOBJ_BODY, "base")
    robot_geoms = [i for i in range(model.ngeom) if model.geom_bodyid[i] != 0]
    root = jid(ROOT_JOINT)
    return Indices(
        qpos=np.array([model.jnt_qposadr[j] for j in joints]),
        qvel=np.array([model.jnt_dofadr[j] for j in joints]),
        actuator=np.array([oid(mujoco.mjtObj.mjOBJ_ACTUATOR, n) for n in robot.JOINT_NAMES]),
        foot_geom=np.array([oid(mujoco.mjtObj.mjOBJ_GEOM, f) for f in robot.FOOT_FRAMES]),
        foot_site=np.array([oid(mujoco.mjtObj.mjOBJ_SITE, f) for f in robot.FOOT_FRAMES]),
        floor_geom=oid(mujoco.mjtObj.mjOBJ_GEOM, FLOOR),
        obstacle_geoms=np.array(obstacles, dtype=int),
        robot_geoms=np.array(robot_geoms, dtype=int),
        root_qpos=int(model.jnt_qposadr[root]),
        root_qvel=int(model.jnt_dofadr[root]),
        base_body=base,
    )
