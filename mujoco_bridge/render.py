"""Videos and pictures of a run, rendered offscreen from its recorded motion (no rclpy).

A run is rendered after it ends, from arrays (:class:`RunTrack`: the base pose and the
joint positions at their stamps, the plans and goals at theirs), so that drawing it costs
the control loop nothing; :mod:`legged_density_planner.stack.video` makes the arrays of a
bag. At each frame time (``fps``, 25 by default) the newest base pose and joint positions
at or before it set MuJoCo's ``qpos`` of a render-only model, and MuJoCo's offscreen
``Renderer`` (``MUJOCO_GL=osmesa`` where there is no GPU) draws it:

* **The robot** in the Go1's own meshes (:mod:`legged_density_planner.common.meshes`,
  the URDF's visuals converted to STL), as visual geoms (no contact, no mass) added to
  the simulator's model (:func:`mujoco_bridge.model.build_spec`) at the URDF's visual
  origins; its collision primitives are moved to a hidden geom group. Where the meshes
  cannot be made, the primitives are drawn instead and the result says so.
* **The world**: the floor and the scenario's obstacles (the simulator's cylinders), and
  on the floor each obstacle's unsafe disc (inflated by the robot radius, translucent).
* **Added to the scene each frame** (``mjv_initGeom`` into
  ``renderer.scene`` after ``update_scene``): the goal (a disc of the goal tolerance and a
  pole), the newest plan at the frame time (a ribbon of flat boxes, magenta) and the robot's
  trail so far (cyan).

**The camera** is fixed and framed from the run's extent: start, goals, obstacles (their
unsafe discs), every plan and the walked path, all in view, seen from the side of the
start-to-goal line (azimuth perpendicular to it, :data:`OVERVIEW_ELEVATION`). An inset in
a corner follows the robot close up (a second camera, :data:`INSET_DISTANCE` from the base),
where the meshes can be seen. The sim time is written in the top-left corner.

Written (:func:`render_run`): ``<stem>.mp4`` (H.264 through the ffmpeg that the
imageio-ffmpeg wheel ships, every frame), ``<stem>.gif`` (a preview: half the size,
every few frames, at twice the speed, one 64-colour palette) and ``<stem>.png`` (the frame
half-way through the walk).
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np

from legged_density_planner.common import meshes as go1_meshes
from mujoco_bridge import model as mjmodel

FPS = 25.0
SIZE = (1024, 576)                 # width, height (multiples of 16: H.264's blocks)
INSET = (320, 208)                 # the close-up's width, height
INSET_DISTANCE = 1.5               # m from the base
INSET_ELEVATION = -20.0            # deg
OVERVIEW_ELEVATION = -45.0         # deg
GIF_SCALE = 0.5                    # of SIZE
GIF_SPEED = 2.0                    # times real time
GIF_MAX_FRAMES = 150
GIF_MIN_FRAME_S = 0.05             # shorter GIF frames are shown slower by some viewers
GIF_COLOURS = 64
MESH_GROUP = 0                     # geom groups: the meshes drawn, the robot's primitives hidden
HIDDEN_GROUP = 3
GOAL_RGBA = (1.0, 0.85, 0.0, 1.0)          # gold
PLAN_RGBA = (1.0, 0.0, 1.0, 1.0)           # magenta
TRAIL_RGBA = (0.0, 0.9, 1.0, 1.0)          # cyan
UNSAFE_RGBA = (1.0, 0.2, 0.1, 0.22)        # the inflated disc of an obstacle, on the floor
PLAN_WIDTH, TRAIL_WIDTH = 0.03, 0.022      # m, half the width of the ribbons
FOVY = 30.0                        # deg: narrower than MuJoCo's 45, so that the overview stands farther off
OFFSAMPLES = 0                     # multisampling: none (in software, 2 samples took twice the time a frame)
ROBOT_REACH = 0.4                  # m around the base that the robot may cover (the overview keeps it in view)
MAX_SEGMENTS = 120                 # boxes per path (a longer one is resampled)
LINE_Z = 0.03                      # m above the floor


@dataclass
class RunTrack:
    """What a video shows, as arrays. The base pose and the joints at their own stamps;
    ``plans``: [(t, points (M, 2))] (a plan of fewer than two points draws none from its
    time on); ``goals``: [(t, (x, y))]."""

    base_t: np.ndarray             # (N,) s
    base_pos: np.ndarray           # (N, 3) world
    base_quat: np.ndarray          # (N, 4) x, y, z, w
    joint_t: np.ndarray            # (L,) s
    joint_names: tuple
    joint_pos: np.ndarray          # (L, J) rad
    plans: list = field(default_factory=list)
    goals: list = field(default_factory=list)

    def __post_init__(self):
        self.base_t = np.asarray(self.base_t, float).reshape(-1)
        self.base_pos = np.asarray(self.base_pos, float).reshape(-1, 3)
        self.base_quat = np.asarray(self.base_quat, float).reshape(-1, 4)
        self.joint_t = np.asarray(self.joint_t, float).reshape(-1)
        self.joint_names = tuple(self.joint_names)
        self.joint_pos = np.asarray(self.joint_pos, float).reshape(len(self.joint_t), len(self.joint_names))
        if not len(self.base_t):
            raise ValueError("a video needs at least one base pose")
        if len(self.base_pos) != len(self.base_t) or len(self.base_quat) != len(self.base_t):
            raise ValueError("base_t, base_pos and base_quat must be of one length")

    def frame_times(self, fps: float = FPS) -> np.ndarray:
        """t0, t0 + 1/fps, ... up to the last base pose: floor(duration x fps) + 1 frames."""
        t0, t1 = self.base_t[0], self.base_t[-1]
        return t0 + np.arange(int(math.floor((t1 - t0) * fps + 1e-6)) + 1) / fps


@dataclass
class Scenery:
    """The world of a video: obstacles (objects with .center and .physical_radius, or
    (x, y, r)), the robot radius that inflates them into unsafe discs, and the goal tolerance."""

    obstacles: tuple = ()
    robot_radius: float = 0.0
    goal_tolerance: float = 0.25
    start: tuple | None = None     # (x, y); default: the first base position


@dataclass
class RenderResult:
    files: list
    frames: int
    fps: float
    wall_s: float
    robot: str                     # "meshes" | "primitives"
    note: str = ""                 # why primitives, if they are


def _newest(stamps: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Index of the newest stamp at or before each t (the first one before any)."""
    return np.clip(np.searchsorted(stamps, t, side="right") - 1, 0, max(len(stamps) - 1, 0))


def _rpy_quat(rpy) -> np.ndarray:
    """URDF roll-pitch-yaw (fixed axes x, y, z) as MuJoCo's w, x, y, z."""
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = math.cos(r / 2), math.sin(r / 2), math.cos(p / 2), math.sin(p / 2), \
        math.cos(y / 2), math.sin(y / 2)
    return np.array([cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
                     cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy])


def add_mesh_visuals(spec: mujoco.MjSpec, infos: dict) -> int:
    """The URDF's mesh visuals as geoms of ``spec`` (``infos``: meshes.mesh_infos("stl")),
    the robot's other geoms hidden; returns the number added."""
    robot_geoms = [g for g in spec.geoms if g.parent is not None and g.parent.name != "world"]
    for geom in robot_geoms:
        geom.group = HIDDEN_GROUP
    for stem, info in infos.items():
        spec.add_mesh(name=f"go1_{stem}", file=str(info.path))
    added = 0
    for visual in go1_meshes.urdf_visuals():
        body = spec.body(visual.link)
        if body is None:
            raise go1_meshes.MeshError(f"the URDF's link {visual.link} is not a body of the MuJoCo model")
        info = infos[visual.stem]
        body.add_geom(name=f"{visual.link}_visual_{added}", type=mujoco.mjtGeom.mjGEOM_MESH,
                      meshname=f"go1_{visual.stem}", pos=np.array(visual.xyz), quat=_rpy_quat(visual.rpy),
                      rgba=np.array(info.rgba, float), contype=0, conaffinity=0, group=MESH_GROUP,
                      density=0.0, mass=0.0)
        added += 1
    return added


def render_model(obstacles=(), settings: dict | None = None, use_meshes: bool = True,
                 size=SIZE) -> tuple[mujoco.MjModel, str, str]:
    """(model, "meshes" | "primitives", note): the simulator's scene with the Go1's meshes
    (:func:`add_mesh_visuals`), or its collision primitives where the meshes fail."""
    note = "" if use_meshes else "meshes not asked for"
    if use_meshes:
        try:
            spec = mjmodel.build_spec(obstacles, settings)
            add_mesh_visuals(spec, go1_meshes.mesh_infos("stl"))
            return _sized(spec, size).compile(), "meshes", ""
        except (go1_meshes.MeshError, ValueError, OSError, ImportError) as exc:
            note = f"the Go1's meshes could not be used ({exc}): drawn in its collision primitives"
    return _sized(mjmodel.build_spec(obstacles, settings), size).compile(), "primitives", note


def _sized(spec: mujoco.MjSpec, size) -> mujoco.MjSpec:
    """The offscreen buffer of ``size``, a brighter headlight than the simulator's, and
    OFFSAMPLES-fold multisampling."""
    spec.visual.global_.offwidth = max(int(spec.visual.global_.offwidth), int(size[0]))
    spec.visual.global_.offheight = max(int(spec.visual.global_.offheight), int(size[1]))
    spec.visual.quality.offsamples = OFFSAMPLES
    spec.visual.global_.fovy = FOVY
    spec.visual.headlight.ambient = np.array([0.35, 0.35, 0.35])
    spec.visual.headlight.diffuse = np.array([0.55, 0.55, 0.55])
    spec.visual.headlight.specular = np.array([0.1, 0.1, 0.1])
    return spec


# ---- the camera -------------------------------------------------------------------------
def camera_axes(azimuth: float, elevation: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(forward, right, up) of a MuJoCo free camera of this azimuth and elevation (deg)."""
    a, e = math.radians(azimuth), math.radians(elevation)
    forward = np.array([math.cos(e) * math.cos(a), math.cos(e) * math.sin(a), math.sin(e)])
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    return forward, right, np.cross(right, forward)


def fit_camera(points, azimuth: float, elevation: float, fovy_deg: float, aspect: float,
               margin: float = 1.12) -> mujoco.MjvCamera:
    """A free camera of this azimuth and elevation whose view holds every point of ``points``
    (K, 3): looking at the middle of their box, from the nearest distance that fits them."""
    pts = np.asarray(points, float).reshape(-1, 3)
    lookat = 0.5 * (pts.min(axis=0) + pts.max(axis=0))
    forward, right, up = camera_axes(azimuth, elevation)
    rel = pts - lookat
    ty = math.tan(math.radians(fovy_deg) / 2) / margin
    tx = ty * aspect
    # a point is in view when |rel.right| <= tx (rel.forward + d) and |rel.up| <= ty (rel.forward + d)
    need = np.maximum(np.abs(rel @ right) / tx, np.abs(rel @ up) / ty) - rel @ forward
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.lookat[:] = lookat
    cam.distance = max(float(need.max()), 0.5)
    cam.azimuth, cam.elevation = azimuth, elevation
    return cam


def scene_points(track: RunTrack, scenery: Scenery, obstacle_height: float) -> np.ndarray:
    """The points the overview keeps in view: start, goals, the obstacles' unsafe discs (at
    floor and top), every plan, and the walked path with the robot around it (ROBOT_REACH)."""
    walked = track.base_pos[:, :2]
    pts = [walked + offset for offset in ((0, 0), (ROBOT_REACH, 0), (-ROBOT_REACH, 0), (0, ROBOT_REACH),
                                          (0, -ROBOT_REACH))]
    if scenery.start is not None:
        pts.append(np.asarray(scenery.start, float).reshape(1, 2))
    pts += [np.asarray(goal, float).reshape(1, 2) for _, goal in track.goals]
    pts += [np.asarray(p, float).reshape(-1, 2) for _, p in track.plans if len(p)]
    flat = np.vstack(pts)
    out = [np.column_stack([flat, np.zeros(len(flat))]), np.column_stack([flat, np.full(len(flat), 0.45)])]
    for ob in scenery.obstacles:
        cyl = mjmodel.as_cylinder(ob)
        r = cyl.radius + scenery.robot_radius
        ring = np.array([[cyl.x + r * math.cos(a), cyl.y + r * math.sin(a)] for a in np.linspace(0, 2 * math.pi, 13)])
        out += [np.column_stack([ring, np.zeros(len(ring))]), np.column_stack([ring, np.full(len(ring), obstacle_height)])]
    return np.vstack(out)


def project(camera: mujoco.MjvCamera, points, fovy_deg: float, size) -> np.ndarray:
    """Pixel (column, row) of each point (K, 3) in the view of a free camera; nan behind it."""
    forward, right, up = camera_axes(camera.azimuth, camera.elevation)
    eye = np.asarray(camera.lookat, float) - camera.distance * forward
    rel = np.asarray(points, float).reshape(-1, 3) - eye
    depth = rel @ forward
    ty = math.tan(math.radians(fovy_deg) / 2)
    w, h = size
    with np.errstate(divide="ignore", invalid="ignore"):
        col = 0.5 * w * (1 + (rel @ right) / (depth * ty * w / h))
        row = 0.5 * h * (1 - (rel @ up) / (depth * ty))
    out = np.column_stack([col, row])
    out[depth <= 0] = np.nan
    return out


def inset_corner(pixels, size, inset, weights=None, pad: int = 8) -> tuple[int, int]:
    """(column, row) of the inset's top-left corner: of the corners bottom-right, top-right and
    bottom-left (the time is written top-left), the one over the least weight of ``pixels``."""
    w, h = size
    iw, ih = inset
    corners = [(w - iw - pad, h - ih - pad), (w - iw - pad, pad), (pad, h - ih - pad)]
    px = np.asarray(pixels, float).reshape(-1, 2)
    weights = np.ones(len(px)) if weights is None else np.asarray(weights, float)

    def covered(corner):
        x0, y0 = corner
        inside = (px[:, 0] >= x0 - pad) & (px[:, 0] <= x0 + iw + pad) & (px[:, 1] >= y0 - pad) & \
            (px[:, 1] <= y0 + ih + pad)
        return float(weights[inside].sum())

    return min(corners, key=covered)       # the first of the least covered


def overview_azimuth(start, goal) -> float:
    """Looking across the start-to-goal line, the goal to the right (deg); 135 if they coincide."""
    d = np.asarray(goal, float) - np.asarray(start, float)
    if np.hypot(*d) < 0.3:
        return 135.0
    return math.degrees(math.atan2(d[1], d[0])) + 90.0


# ---- what is added to the scene every frame -------------------------------------------
class SceneDrawer:
    """Adds decorations to an ``MjvScene`` after ``update_scene`` (counts against its maxgeom)."""

    def __init__(self, scene: mujoco.MjvScene):
        self.scene = scene

    def _next(self, rgba):
        if self.scene.ngeom >= self.scene.maxgeom:
            return None
        geom = self.scene.geoms[self.scene.ngeom]
        mujoco.mjv_initGeom(geom, mujoco.mjtGeom.mjGEOM_SPHERE, np.zeros(3), np.zeros(3), np.eye(3).ravel(),
                            np.asarray(rgba, np.float32))
        geom.category = mujoco.mjtCatBit.mjCAT_DECOR
        geom.specular, geom.shininess, geom.reflectance = 0.0, 0.0, 0.0
        geom.emission = 0.6 if rgba[3] >= 1.0 else 0.0
        self.scene.ngeom += 1
        return geom

    def primitive(self, kind, size, pos, rgba) -> None:
        geom = self._next(rgba)
        if geom is not None:
            geom.type = kind
            geom.size[:] = size
            geom.pos[:] = pos

    def polyline(self, points_xy, z: float, half_width: float, rgba) -> None:
        pts = resample(points_xy, MAX_SEGMENTS)
        for a, b in zip(pts[:-1], pts[1:]):
            if np.hypot(*(b - a)) < 1e-6:
                continue
            geom = self._next(rgba)
            if geom is None:
                return
            d = b - a
            length = float(np.hypot(*d))
            c, s = d / length
            # a flat box along the segment: 12 triangles (a capsule has hundreds, and a path of them
            # was slow in the software renderer: README "The video of a run")
            geom.type = mujoco.mjtGeom.mjGEOM_BOX
            geom.size[:] = [0.5 * length + 0.6 * half_width, half_width, 0.006]
            geom.pos[:] = [0.5 * (a[0] + b[0]), 0.5 * (a[1] + b[1]), z]
            geom.mat[:] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]

    def goal(self, xy, tolerance: float) -> None:
        """A disc of the goal tolerance on the floor, and a pole with a ball (sizes are the
        scene's: a cylinder's radius twice and its half-height)."""
        x, y = xy
        self.primitive(mujoco.mjtGeom.mjGEOM_CYLINDER, [tolerance, tolerance, 0.004], [x, y, 0.004],
                       (*GOAL_RGBA[:3], 0.5))
        self.primitive(mujoco.mjtGeom.mjGEOM_CYLINDER, [0.02, 0.02, 0.25], [x, y, 0.25], GOAL_RGBA)
        self.primitive(mujoco.mjtGeom.mjGEOM_SPHERE, [0.07, 0.07, 0.07], [x, y, 0.55], GOAL_RGBA)

    def unsafe_disc(self, x: float, y: float, radius: float) -> None:
        self.primitive(mujoco.mjtGeom.mjGEOM_CYLINDER, [radius, radius, 0.002], [x, y, 0.002], UNSAFE_RGBA)


def resample(points_xy, segments: int) -> np.ndarray:
    """A polyline with at most ``segments`` segments, evenly along its length (ends kept)."""
    pts = np.asarray(points_xy, float).reshape(-1, 2)
    if len(pts) <= segments + 1:
        return pts
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(pts, axis=0).T))])
    if s[-1] <= 0:
        return pts[[0, -1]]
    u = np.linspace(0.0, s[-1], segments + 1)
    return np.column_stack([np.interp(u, s, pts[:, 0]), np.interp(u, s, pts[:, 1])])


# ---- the frames ---------------------------------------------------------------------------
class RunRenderer:
    """Draws the frames of a track: the overview and the close-up inset, with the time."""

    def __init__(self, track: RunTrack, scenery: Scenery, *, settings: dict | None = None,
                 use_meshes: bool = True, size=SIZE, inset=INSET):
        os.environ.setdefault("MUJOCO_GL", "osmesa")
        self.track, self.scenery = track, scenery
        self.settings = settings or mjmodel.load_settings()
        self.size = (int(size[0]), int(size[1]))
        self.model, self.robot, self.note = render_model(scenery.obstacles, self.settings, use_meshes, self.size)
        self.data = mujoco.MjData(self.model)
        self._root = mjmodel.indices(self.model).root_qpos
        self.option = mujoco.MjvOption()
        self.option.geomgroup[:] = 1
        self.option.geomgroup[HIDDEN_GROUP] = 0 if self.robot == "meshes" else 1
        self.renderer = mujoco.Renderer(self.model, height=self.size[1], width=self.size[0])
        self.inset_size = (int(inset[0]), int(inset[1])) if inset else None
        self.inset = mujoco.Renderer(self.model, height=self.inset_size[1], width=self.inset_size[0]) \
            if self.inset_size else None
        self._qpos_of_joint = self._joint_addresses(track.joint_names)
        start = scenery.start if scenery.start is not None else track.base_pos[0, :2]
        goal = track.goals[-1][1] if track.goals else start
        azimuth = overview_azimuth(start, goal)
        points = scene_points(track, scenery, float(self.settings["scene"]["obstacle_height"]))
        fovy = float(self.model.vis.global_.fovy)
        self.camera = fit_camera(points, azimuth, OVERVIEW_ELEVATION, fovy, self.size[0] / self.size[1])
        # the inset goes over the least of the scene, the goals and obstacles counting most
        walked = np.column_stack([track.base_pos[:, :2], np.full(len(track.base_pos), 0.3)])
        marks = [(x, y, z) for _, (x, y) in track.goals for z in (0.0, 0.3, 0.6)]
        marks += [(c.x + dx, c.y + dy, z) for c in (mjmodel.as_cylinder(o) for o in scenery.obstacles)
                  for dx, dy in ((0, 0), (c.radius, 0), (-c.radius, 0)) for z in (0.0, 0.8)]
        seen = np.vstack([points, walked] + ([np.array(marks, float)] if marks else []))
        weights = np.concatenate([np.ones(len(points) + len(walked)), np.full(len(marks), 50.0)])
        self.inset_at = inset_corner(project(self.camera, seen, fovy, self.size), self.size, self.inset_size,
                                     weights) if self.inset_size else None
        self.follow = mujoco.MjvCamera()
        self.follow.type = mujoco.mjtCamera.mjCAMERA_FREE
        self.follow.distance, self.follow.azimuth, self.follow.elevation = INSET_DISTANCE, azimuth - 30.0, \
            INSET_ELEVATION
        self._plan_t = np.array([t for t, _ in track.plans], float)
        self._goal_t = np.array([t for t, _ in track.goals], float)
        self._unsafe = [(c.x, c.y, c.radius + scenery.robot_radius)
                        for c in (mjmodel.as_cylinder(o) for o in scenery.obstacles)] if scenery.robot_radius > 0 \
            else []
        self._font = _font(max(14, self.size[1] // 32))

    def _joint_addresses(self, names) -> np.ndarray:
        out = []
        for name in names:
            j = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_JOINT, name)
            if j < 0:
                raise ValueError(f"joint {name!r} of the track is not in the Go1 model")
            out.append(self.model.jnt_qposadr[j])
        return np.array(out, int)

    def pose_at(self, t: float) -> None:
        """qpos of the newest base pose and joint positions at or before ``t``."""
        tr = self.track
        k = int(_newest(tr.base_t, np.array([t]))[0])
        root = self._root
        self.data.qpos[root:root + 3] = tr.base_pos[k]
        x, y, z, w = tr.base_quat[k]
        self.data.qpos[root + 3:root + 7] = [w, x, y, z]
        if len(tr.joint_t):
            j = int(_newest(tr.joint_t, np.array([t]))[0])
            self.data.qpos[self._qpos_of_joint] = tr.joint_pos[j]
        mujoco.mj_kinematics(self.model, self.data)

    def _plan_at(self, t: float):
        if not len(self._plan_t) or t < self._plan_t[0]:
            return None
        pts = np.asarray(self.track.plans[int(_newest(self._plan_t, np.array([t]))[0])][1], float)
        return pts if len(pts) >= 2 else None

    def _goal_at(self, t: float):
        if not len(self._goal_t):
            return None
        return self.track.goals[int(_newest(self._goal_t, np.array([t]))[0])][1]

    def _decorate(self, scene, t: float, trail) -> None:
        draw = SceneDrawer(scene)
        for x, y, r in self._unsafe:
            draw.unsafe_disc(x, y, r)
        goal = self._goal_at(t)
        if goal is not None:
            draw.goal(goal, self.scenery.goal_tolerance)
        plan = self._plan_at(t)
        if plan is not None:
            draw.polyline(plan, LINE_Z + 0.01, PLAN_WIDTH, PLAN_RGBA)
        if len(trail) >= 2:
            draw.polyline(trail, LINE_Z, TRAIL_WIDTH, TRAIL_RGBA)

    def frame(self, t: float, trail=()) -> np.ndarray:
        """The picture at sim time ``t`` (H, W, 3 uint8); ``trail``: the walked xy so far."""
        self.pose_at(t)
        self.renderer.update_scene(self.data, self.camera, self.option)
        self._decorate(self.renderer.scene, t, trail)
        image = self.renderer.render().copy()
        if self.inset is not None:
            self.follow.lookat[:] = self.data.qpos[self._root:self._root + 3]
            self.inset.update_scene(self.data, self.follow, self.option)
            self._decorate(self.inset.scene, t, trail)
            close = self.inset.render()
            h, w = close.shape[:2]
            x0, y0 = self.inset_at
            image[y0 - 2:y0 + h + 2, x0 - 2:x0 + w + 2] = 255
            image[y0:y0 + h, x0:x0 + w] = close
        return _label(image, f"t = {t:5.1f} s", self._font)

    def close(self) -> None:
        for r in (self.renderer, self.inset):
            if r is not None:
                r.close()
        self.renderer = self.inset = None


def _font(size: int):
    from PIL import ImageFont

    try:
        return ImageFont.load_default(size=size)
    except TypeError:        # an older Pillow: the bitmap font
        return ImageFont.load_default()


def _label(image: np.ndarray, text: str, font) -> np.ndarray:
    from PIL import Image, ImageDraw

    picture = Image.fromarray(image)
    draw = ImageDraw.Draw(picture)
    height = getattr(font, "size", 11)
    draw.rectangle([6, 6, 12 + draw.textlength(text, font=font), 12 + height], fill=(255, 255, 255))
    draw.text((9, 8), text, fill=(20, 20, 20), font=font)
    return np.asarray(picture)


# ---- the files ---------------------------------------------------------------------------
def gif_step(frames: int, fps: float, speed: float = GIF_SPEED, max_frames: int = GIF_MAX_FRAMES) -> int:
    """Every how many frames the GIF takes one: at most ``max_frames``, none shorter than GIF_MIN_FRAME_S."""
    return max(1, math.ceil(frames / max_frames), math.ceil(GIF_MIN_FRAME_S * fps * speed - 1e-9))


def _mp4_writer(path: Path, fps: float):
    import imageio.v2 as imageio

    return imageio.get_writer(str(path), format="FFMPEG", mode="I", fps=fps, codec="libx264",
                              pixelformat="yuv420p", macro_block_size=16, quality=None,
                              output_params=["-crf", "23", "-preset", "medium", "-movflags", "+faststart"],
                              ffmpeg_log_level="error")


def _write_gif(path: Path, images: list, palette_from, frame_s: float) -> None:
    from PIL import Image

    palette = Image.fromarray(palette_from).quantize(colors=GIF_COLOURS, method=Image.Quantize.MEDIANCUT,
                                                     dither=Image.Dither.NONE)
    frames = [Image.fromarray(im).quantize(palette=palette, dither=Image.Dither.NONE) for im in images]
    frames[0].save(path, save_all=True, append_images=frames[1:], duration=max(20, int(round(1000 * frame_s))),
                   loop=0, optimize=True, disposal=1)     # optimize: each frame only where it changed


def render_run(track: RunTrack, out_dir, scenery: Scenery | None = None, *, stem: str = "run", fps: float = FPS,
               settings: dict | None = None, use_meshes: bool = True, size=SIZE, inset=INSET,
               log=None) -> RenderResult:
    """Write ``<stem>.mp4``, ``<stem>.gif`` and ``<stem>.png`` of ``track`` to ``out_dir``."""
    from PIL import Image

    scenery = scenery or Scenery()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    wall0 = time.monotonic()
    times = track.frame_times(fps)
    drawer = RunRenderer(track, scenery, settings=settings, use_meshes=use_meshes, size=size, inset=inset)
    if drawer.note and log is not None:
        log(f"video: {drawer.note}")
    step = gif_step(len(times), fps)
    gif_size = (max(16, int(drawer.size[0] * GIF_SCALE)), max(16, int(drawer.size[1] * GIF_SCALE)))
    walked = track.base_pos[_newest(track.base_t, times), :2]
    png_at = _png_frame(track, times)
    mp4, gif, png = out / f"{stem}.mp4", out / f"{stem}.gif", out / f"{stem}.png"
    gif_frames, png_image = [], None
    writer = _mp4_writer(mp4, fps)
    try:
        for k, t in enumerate(times):
            image = drawer.frame(float(t), walked[:k + 1])
            writer.append_data(image)
            if k % step == 0:
                gif_frames.append(np.asarray(Image.fromarray(image).resize(gif_size, Image.Resampling.LANCZOS)))
            if k == png_at:
                png_image = image
    finally:
        writer.close()
        drawer.close()
    Image.fromarray(png_image).save(png, optimize=True)
    _write_gif(gif, gif_frames, np.asarray(Image.fromarray(png_image).resize(gif_size, Image.Resampling.LANCZOS)),
               step / fps / GIF_SPEED)
    wall = time.monotonic() - wall0
    return RenderResult([mp4, gif, png], len(times), fps, wall, drawer.robot, drawer.note)


def _png_frame(track: RunTrack, times: np.ndarray) -> int:
    """The frame half-way along the walked path (by distance; by time when it stands)."""
    pos = track.base_pos[_newest(track.base_t, times), :2]
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(pos, axis=0).T))]) if len(pos) > 1 else np.zeros(1)
    if s[-1] < 0.2:
        return len(times) // 2
    return int(np.searchsorted(s, 0.5 * s[-1]))


def track_from_qpos(model: mujoco.MjModel, times, qpos_rows) -> RunTrack:
    """A track from rows of the simulator's ``qpos`` (the stand's frames)."""
    idx = mjmodel.indices(model)
    q = np.asarray(qpos_rows, float).reshape(len(times), -1)
    root = idx.root_qpos
    names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j) for j in range(model.njnt)
             if model.jnt_type[j] != mujoco.mjtJoint.mjJNT_FREE]
    addr = [model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, n)] for n in names]
    return RunTrack(base_t=times, base_pos=q[:, root:root + 3], base_quat=q[:, [root + 4, root + 5, root + 6, root + 3]],
                    joint_t=times, joint_names=names, joint_pos=q[:, addr])
