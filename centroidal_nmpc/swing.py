"""Footholds (Raibert heuristic) and swing-foot trajectories (no rclpy).

Foothold: the hip's ground projection at touchdown, plus v T_stance / 2 (the foot
is centred under the hip in the middle of stance), plus k (v - v_ref) to catch
velocity errors, plus the centripetal term of a turning base.

Swing: x and y follow a quintic (min-jerk) with zero velocity and acceleration at
both ends, over the middle of the swing only (XY_WINDOW): the foot first lifts,
and has stopped moving sideways before it can reach the ground, so it touches
down without sliding even when it lands early. z follows the degree-6 polynomial
with the same end conditions over the whole swing and an apex of ``height`` above
the higher end at mid swing (:func:`swing_apex`: optionally raised with the speed).
Position, velocity and acceleration are continuous.
"""

from __future__ import annotations

import math

import numpy as np


def raibert_foothold(hip_xy_at_touchdown, v_world_xy, v_ref_world_xy, stance_time: float,
                     k_feedback: float, yaw_rate: float = 0.0, height: float = 0.27,
                     gravity: float = 9.81, ground_z: float = 0.0, foot_radius: float = 0.02,
                     max_offset: float = 0.15) -> np.ndarray:
    """Touchdown point (x, y, z of the foot centre) for one leg."""
    hip = np.asarray(hip_xy_at_touchdown, float)
    v = np.asarray(v_world_xy, float)
    v_ref = np.asarray(v_ref_world_xy, float)
    offset = v * stance_time / 2.0 + k_feedback * (v - v_ref)
    # centripetal: 0.5 sqrt(h/g) (v x omega_z)
    offset += 0.5 * math.sqrt(height / gravity) * np.array([v[1] * yaw_rate, -v[0] * yaw_rate])
    norm = np.linalg.norm(offset)
    if norm > max_offset:
        offset *= max_offset / norm
    xy = hip + offset
    return np.array([xy[0], xy[1], ground_z + foot_radius])


def swing_apex(base_height: float, per_speed: float, speed: float, max_height: float) -> float:
    """The swing's apex above its higher end for a touchdown at reference ``speed`` (m/s):
    ``base_height + per_speed * speed``, at most ``max_height`` and never below ``base_height``.
    The stride grows with the speed (v x period), so a foot lifted to a fixed apex travels
    further near the ground; on rough ground a higher apex at speed keeps its clearance."""
    return max(base_height, min(base_height + per_speed * abs(speed), max_height))
