"""The driver's per-step checks, the feet's contact forces and the IMU's sample as numba
kernels (no rclpy).

MuJoCo steps the physics and computes every contact force and sensor; these kernels read
its arrays once per physics step (:func:`step_flags`: the torque clipping, the obstacle and
floor contacts, the fall's height and tilt) and once per state read (:func:`foot_forces`:
each foot's floor forces in the world frame; :func:`imu_sample`: the IMU's values with
their bias and noise), where a Python loop over the contacts and chains of numpy calls on
3-vectors were the cost of the driver. ``test/test_bridge_kernels.py`` checks them against
``mujoco.mj_contactForce`` and the Python they replaced.
"""

from __future__ import annotations

import math

import numpy as np

from legged_density_planner.common.jit import B1, F1, F1C, F2, boolean, float64, int64, kernel, types

# what a geom is, for the contact checks (Go1Sim.geom_kinds)
OTHER, BODY, FOOT, OBSTACLE, FLOOR = 0, 1, 2, 3, 4
# step_flags' bits
CLIPPED, TOUCHING_OBSTACLE, OFF_FEET, LOW, TIPPED = 1, 2, 4, 8, 16

I32_1 = types.int32[:]
I32_2 = types.int32[:, :]
I8_1 = types.int8[:]
I64_1 = types.int64[:]


@kernel(int64(F1, int64, F1, I32_2, I8_1, F1, int64, float64, float64))
def step_flags(actuator_force, first_actuator, effort, contact_geom, geom_kind, qpos, root, fall_height, cos_fall_tilt):
    """The bits of what one physics step left: ``CLIPPED`` (an actuator's force at its effort
    limit: MuJoCo's force range clipped it), ``TOUCHING_OBSTACLE`` (a robot geom on an
    obstacle), ``OFF_FEET`` (a robot geom other than a foot on the floor), ``LOW`` (the base
    below ``fall_height``), ``TIPPED`` (the trunk's z-axis tilted past the angle whose cosine is
    ``cos_fall_tilt``). ``contact_geom`` (ncon, 2) holds the contacts' geom pairs, ``geom_kind``
    each geom's kind (``BODY``, ``FOOT``, ``OBSTACLE``, ``FLOOR`` or ``OTHER``), ``qpos`` the free
    joint's position and (w, x, y, z) quaternion from index ``root``."""
    flags = 0
    for i in range(effort.shape[0]):
        if abs(actuator_force[first_actuator + i]) >= effort[i]:
            flags |= CLIPPED
            break
    for k in range(contact_geom.shape[0]):
        ka, kb = geom_kind[contact_geom[k, 0]], geom_kind[contact_geom[k, 1]]
        if ka == BODY or ka == FOOT:
            mine, other = ka, kb
        elif kb == BODY or kb == FOOT:
            mine, other = kb, ka
        else:
            continue
        if other == OBSTACLE:
            flags |= TOUCHING_OBSTACLE
        elif other == FLOOR and mine != FOOT:
            flags |= OFF_FEET
    if qpos[root + 2] < fall_height:
        flags |= LOW
    x, y = qpos[root + 4], qpos[root + 5]
    if 1.0 - 2.0 * (x * x + y * y) < cos_fall_tilt:   # the trunk's z-axis against the world's
        flags |= TIPPED
    return flags


@kernel(types.void(I32_2, F2, I32_1, I32_1, F2, F1, int64, I64_1, B1, F2))
def foot_forces(contact_geom, frame, efc_address, dim, friction, efc_force, pyramidal, foot_leg, contact, force):
    """Fill ``contact`` (4,) and ``force`` (4, 3) with which feet touch something and the sum of
    the forces on each, in the world frame: per contact with a foot geom (``foot_leg``: a geom's
    leg, or -1), MuJoCo's constraint force of the contact (what ``mj_contactForce`` returns: the
    elliptic cone's ``efc_force`` entries as they are, the pyramidal cone's decoded) rotated out
    of the contact ``frame`` (rows: normal, tangents). The force of geom 1 on geom 2; a foot
    that is geom 1 takes its opposite. An excluded contact (no ``efc_address``) touches with
    no force."""
    contact[:] = False
    force[:, :] = 0.0
    for k in range(contact_geom.shape[0]):
        leg1, leg2 = foot_leg[contact_geom[k, 0]], foot_leg[contact_geom[k, 1]]
        if leg1 < 0 and leg2 < 0:
            continue
        f0 = f1 = f2 = 0.0                    # in the contact frame: normal, tangents
        adr, n = efc_address[k], dim[k]
        if adr >= 0 and (n == 1 or not pyramidal):
            f0 = efc_force[adr]
            if n >= 3:
                f1, f2 = efc_force[adr + 1], efc_force[adr + 2]
        elif adr >= 0:                        # MuJoCo's mju_decodePyramid, its first three entries
            for j in range(2 * (n - 1)):
                f0 += efc_force[adr + j]
            f1 = (efc_force[adr] - efc_force[adr + 1]) * friction[k, 0]
            f2 = (efc_force[adr + 2] - efc_force[adr + 3]) * friction[k, 1]
        for leg, sign in ((leg1, -1.0), (leg2, 1.0)):
            if leg >= 0:
                contact[leg] = True
                for r in range(3):            # frame^T f: the frame's rows are the contact's axes
                    force[leg, r] += sign * (frame[k, r] * f0 + frame[k, 3 + r] * f1 + frame[k, 6 + r] * f2)


@kernel(F1C(F1, int64, int64, int64, F1, F1, F1, boolean))
def imu_sample(sensordata, quat_adr, gyro_adr, accel_adr, gyro_bias, accel_bias, noise, rotate):
    """The IMU's (quaternion x, y, z, w (4), angular velocity (3), specific force (3)) from
    MuJoCo's ``framequat`` (w first), ``gyro`` and ``accelerometer`` at those addresses of
    ``sensordata``: the gyro and accelerometer plus their bias plus ``noise[3:6]`` and
    ``noise[6:9]`` (white noise, drawn by the caller); with ``rotate``, the orientation turned
    by the small rotation whose vector (axis times angle) is ``noise[0:3]``."""
    out = np.empty(10)
    w, x, y, z = (sensordata[quat_adr], sensordata[quat_adr + 1], sensordata[quat_adr + 2],
                  sensordata[quat_adr + 3])
    if rotate:
        rx, ry, rz = noise[0], noise[1], noise[2]
        angle = math.sqrt(rx * rx + ry * ry + rz * rz)
        if angle < 1e-12:
            bx, by, bz, bw = 0.0, 0.0, 0.0, 1.0
        else:
            half = math.sin(angle / 2)
            bx, by, bz, bw = rx / angle * half, ry / angle * half, rz / angle * half, math.cos(angle / 2)
        # the Hamilton product (x, y, z, w) * (bx, by, bz, bw)
        x, y, z, w = (w * bx + x * bw + y * bz - z * by,
                      w * by - x * bz + y * bw + z * bx,
                      w * bz + x * by - y * bx + z * bw,
                      w * bw - x * bx - y * by - z * bz)
    out[0], out[1], out[2], out[3] = x, y, z, w
    for i in range(3):
        out[4 + i] = sensordata[gyro_adr + i] + gyro_bias[i] + noise[3 + i]
        out[7 + i] = sensordata[accel_adr + i] + accel_bias[i] + noise[6 + i]
    return out


KERNELS = (step_flags, foot_forces, imu_sample)
