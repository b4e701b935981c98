"""The simulated planar lidar on the trunk: one MuJoCo ray cast per scan (no rclpy).

:class:`SimLidar` casts the beams of a :class:`~legged_density_planner.common.lidar.LidarSpec`
(a Hokuyo UTM-30LX's by default: 1081 beams over 270 deg, 0.1-30 m) from the sensor's
origin, the base's pose composed with the spec's mount, in ONE ``mujoco.mj_multiRay``
call, against the world's geoms only (the floor and the obstacle cylinders: the geom group
:data:`mujoco_bridge.model.WORLD_GEOM_GROUP`; every geom of the robot is in another group,
so the rays pass through the trunk and the legs as if they were not there).

The scan is instantaneous: every beam is cast from the one base pose of ``data.time`` (no
motion distortion; a real UTM-30LX sweeps its 270 deg in about 19 ms of its 25 ms period,
so the scan of a robot walking at 0.5 m/s would be smeared by about 1 cm, more when it
turns). The base pose is read from the free joint's ``qpos`` (the pose at ``data.time``;
``mj_step`` leaves ``xpos`` one step behind), so the scan belongs to the stamp ``data.time``.

Ranges, as REP 117 reads a ``sensor_msgs/LaserScan``:

* a beam that hits nothing, or whose hit lies beyond ``range_max``: ``+inf`` (no return);
* a hit closer than ``range_min``: ``-inf`` (too close);
* otherwise the true distance plus white Gaussian noise of ``spec.noise_sigma(r)`` (the
  repeated accuracy: 10 mm up to 10 m, 30 mm beyond), clipped into
  ``[range_min, range_max]`` (a return stays a return). The noise comes from the lidar's
  own ``numpy.random.Generator`` seeded with ``seed``: switching the lidar on does not
  change the IMU's noise sequence, and a lockstep run with it stays repeatable. Every scan
  draws one normal per beam, hit or not, so the sequence does not depend on the world.

A sensor origin inside an obstacle sees that obstacle's wall from inside (MuJoCo returns the
exit distance). The systematic ``accuracy`` of the spec is not drawn (the mapper bounds it).
The buffers are allocated once: a scan allocates no array (benchmarks/bench_lidar.py times it).
"""

from __future__ import annotations

import math
import time

import mujoco
import numpy as np

from legged_density_planner.common.lidar import LidarSpec
from legged_density_planner.common.timing import UpdateTimer
from legged_density_planner.common.validation import integer_at_least
from mujoco_bridge import model as mjmodel

NUM_GEOM_GROUPS = 6       # mjNGROUP


class SimLidar:
    """The lidar on ``body`` (the Go1's ``base``) of a compiled model. ``scan(data)`` returns
    the ``spec.beams`` ranges of now (a view of an internal buffer, overwritten by the next
    scan: copy it to keep it); ``timer`` holds the wall time of each scan (ms)."""

    def __init__(self, model: mujoco.MjModel, spec: LidarSpec | None = None, seed: int = 0, *,
                 body: str = "base", geom_group: int = mjmodel.WORLD_GEOM_GROUP):
        self.model = model
        self.spec = spec or LidarSpec()
        self.seed = integer_at_least("lidar_seed", seed, 0)
        integer_at_least("geom_group", geom_group, 0)
        if geom_group >= NUM_GEOM_GROUPS:
            raise ValueError(f"geom_group must be < {NUM_GEOM_GROUPS}, got {geom_group!r}")
        self.body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, body)
        if self.body < 0:
            raise KeyError(f"body {body!r} is not in the MuJoCo model")
        # the pose at data.time: the body's free joint (its qpos), else its xpos/xquat
        self._qpos = None
        jnt = int(model.body_jntadr[self.body])
        if model.body_jntnum[self.body] >= 1 and model.jnt_type[jnt] == mujoco.mjtJoint.mjJNT_FREE:
            self._qpos = int(model.jnt_qposadr[jnt])
        # the rays see one geom group, which must hold no geom of a moving body (the robot's)
        seen_moving = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) or f"geom {g}"
                       for g in range(model.ngeom) if model.geom_group[g] == geom_group
                       and model.body_rootid[model.geom_bodyid[g]] != 0]
        if seen_moving:
            raise ValueError(f"geom group {geom_group} holds geoms of moving bodies, which the lidar would see: "
                             f"{seen_moving[:5]} (mujoco_bridge.model puts the robot's in ROBOT_GEOM_GROUP)")
        self.geomgroup = np.zeros(NUM_GEOM_GROUPS, np.uint8)
        self.geomgroup[geom_group] = 1
        s = self.spec
        n = s.beams
        self._dirs = np.ascontiguousarray(s.directions())      # (n, 3) in the sensor frame
        self._mount_R = s.mount_rotation()
        self._mount_p = np.array(s.mount_xyz, float)
        self._cutoff = float(s.range_max) * (1.0 + 1e-9)
        self._vec = np.empty((n, 3))              # the beams in the world frame
        self._vec_flat = self._vec.reshape(-1)
        self._dist = np.empty(n)
        self._geomid = np.empty(n, np.int32)
        self._sigma = np.empty(n)
        self._noise = np.empty(n)
        self._mask = np.empty(n, bool)
        self._mask2 = np.empty(n, bool)
        self._R = np.empty((3, 3))
        self._ranges = np.empty(n)
        self._origin = np.empty(3)
        self._R_base = np.empty(9)
        self._R_base33 = self._R_base.reshape(3, 3)     # a view
        self._quat = np.empty(4)
        self._noisy = s.noise_near > 0.0 or s.noise_far > 0.0
        self.timer = UpdateTimer(window=2000)
        self.scans = 0
        self.last_time = math.nan                 # data.time of the last scan
        self.reset()

    def reset(self) -> None:
        """The noise sequence from its start (the seed), the counters at zero."""
        self.rng = np.random.default_rng(self.seed)
        self.scans = 0
        self.last_time = math.nan

    def sensor_pose(self, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
        """(origin (3,), rotation (3, 3)) of the sensor frame in the world at ``data.time``
        (views of this object's buffers, overwritten by the next call)."""
        if self._qpos is not None:
            a = self._qpos
            pos = data.qpos[a:a + 3]
            self._quat[:] = data.qpos[a + 3:a + 7]             # w, x, y, z
            mujoco.mju_normalize4(self._quat)
            mujoco.mju_quat2Mat(self._R_base, self._quat)
        else:
            pos = data.xpos[self.body]
            self._R_base[:] = data.xmat[self.body]
        mujoco.mju_mulMatVec(self._origin, self._R_base33, self._mount_p)
        self._origin += pos
        np.matmul(self._R_base33, self._mount_R, out=self._R)
        return self._origin, self._R

    def true_ranges(self, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
        """(distance (n,), geom id (n,)) along each beam, -1 / -1 without a hit within range_max:
        the one ``mj_multiRay`` of a scan (buffers of this object, overwritten by the next call)."""
        origin, R = self.sensor_pose(data)
        np.matmul(self._dirs, R.T, out=self._vec)
        mujoco.mj_multiRay(self.model, data, origin, self._vec_flat, self.geomgroup, 1, -1,
                           self._geomid, self._dist, None, self.spec.beams, self._cutoff)
        return self._dist, self._geomid

    def scan(self, data: mujoco.MjData) -> np.ndarray:
        """The ranges of a scan taken now (see the module docstring), float64 (n,): a view of
        this object's buffer, overwritten by the next scan (copy it to keep it)."""
        t0 = time.perf_counter()
        s = self.spec
        dist, _ = self.true_ranges(data)          # -1 where nothing was hit
        out = self._ranges
        if self._noisy:
            self.rng.standard_normal(out=self._noise)          # one draw per beam, hit or not
            np.less_equal(dist, s.noise_split, out=self._mask)
            np.multiply(self._mask, s.noise_near - s.noise_far, out=self._sigma)
            self._sigma += s.noise_far                          # noise_sigma(dist)
            np.multiply(self._noise, self._sigma, out=out)
            out += dist
            np.clip(out, s.range_min, s.range_max, out=out)     # a return stays a return
        else:
            np.copyto(out, dist)
        np.less(dist, s.range_min, out=self._mask)
        np.putmask(out, self._mask, -math.inf)                  # too close (and no hit: next line)
        np.less(dist, 0.0, out=self._mask)
        np.logical_or(self._mask, np.greater(dist, s.range_max, out=self._mask2), out=self._mask)
        np.putmask(out, self._mask, math.inf)                   # no return
        self.scans += 1
        self.last_time = float(data.time)
        self.timer.add((time.perf_counter() - t0) * 1e3)
        return out
