"""Running the locomotion nodes together in process (lockstep, one executor) for tests: the
control loop composed as in the default bringup (bridge + WBC + NMPC inline)."""

from __future__ import annotations

import time

import numpy as np
import rclpy
from geometry_msgs.msg import Twist
from rclpy.parameter import Parameter

from legged_density_planner.common.rotations import quat_to_matrix, quat_xyzw_to_rpy
from legged_density_planner.ros import topics
from legged_density_planner.ros.qos import RELIABLE
from legged_density_planner.ros.spin import spin_until_idle
from legged_density_planner.stack.control_loop import compose


# A scenario file of a 1.5 m walk to (gx, gy) in an empty world (tests of concurrent runs).
WALK_TEMPLATE = """
name: {name}
description: A 1 m walk (tests of runs at the same time).
start: {{x: 0.0, y: 0.0, yaw: 0.0}}
goal: {{x: {gx}, y: {gy}}}
obstacles: []
robot_radius: 0.35
max_sim_time: 15.0
"""


# A 1.2 m walk past a post: the shortest walk that reaches a goal, for the tests of the
# layouts, repeatability and realtime (what they assert is a walk to a goal, not its length).
SHORT_WALK = """
name: short_walk
description: A 1.2 m walk past one post (tests).
start: {x: 0.0, y: 0.0, yaw: 0.0}
goal: {x: 1.2, y: 0.0}
obstacles:
  - {center: [0.6, 0.9], radius: 0.15, sensing_radius: 0.5}
robot_radius: 0.35
max_sim_time: 20.0
"""


class Walker:
    """The control loop (bridge + WBC + NMPC) + a teleop publisher on one executor; logs the
    base every tick."""

    def __init__(self, executor, bridge=None, nmpc=None, wbc=None, estimator=None):
        ctx = executor.context
        self.executor = executor
        self.loop = compose({"bridge": bridge or {}, "nmpc": nmpc or {}, "wbc": wbc or {},
                             "estimator": estimator or {}}, "inline", context=ctx)
        self.bridge, self.nmpc, self.wbc = self.loop.bridge, self.loop.nmpc, self.loop.wbc
        self.teleop = rclpy.create_node("teleop", context=ctx)
        self.pub_cmd = self.teleop.create_publisher(Twist, topics.CMD_VEL, RELIABLE)
        for node in (self.bridge, self.nmpc, self.wbc, self.teleop):
            executor.add_node(node)
        self.log = []          # (t, x, y, z, roll, pitch, yaw, v_body_x, v_body_y, vx_cmd, vy_cmd, wz_cmd)
        self.forces = []       # (t, (4, 3) measured floor-on-foot forces, (4,) contact, (4,) WBC stance)
        self.cmd = None
        self.push = None       # (force_world (3,), t_start, t_end)

    def set_gait(self, gait: str) -> None:
        assert self.nmpc.set_parameters([Parameter("gait", value=gait)])[0].successful

    def start_trotting(self) -> None:
        """Stand until 0.5 s, switch to the trot, and trot in place until 1 s of sim time."""
        self.run_until(0.5)
        self.set_gait("trot")
        self.run_until(1.0)

    def command(self, vx=0.0, vy=0.0, wz=0.0) -> None:
        self.cmd = (vx, vy, wz)

    def shove(self, force_world, t_start: float, duration: float) -> None:
        """Push the trunk with a world-frame force in MuJoCo for ``duration`` s of sim time."""
        self.push = (np.asarray(force_world, float), t_start, t_start + duration)

    def run_until(self, t_end: float, wall_timeout: float = 600.0, stop_on_fall: bool = True) -> None:
        sim = self.bridge.sim
        deadline = time.monotonic() + wall_timeout
        last_logged, last_cmd = -1.0, -1.0
        while sim.time < t_end - 1e-9:
            if time.monotonic() > deadline:
                raise TimeoutError(f"sim time {sim.time:.3f} < {t_end} after {wall_timeout} s wall")
            if self.cmd is not None and sim.time - last_cmd >= 0.05:
                msg = Twist()
                msg.linear.x, msg.linear.y, msg.angular.z = (float(v) for v in self.cmd)
                self.pub_cmd.publish(msg)
                last_cmd = sim.time
            if self.push is not None:
                force, t0, t1 = self.push
                sim.data.xfrc_applied[sim.ix.base_body, :3] = force if t0 <= sim.time < t1 else 0.0
            if not self.bridge.step_lockstep(max_ticks=1):
                self.executor.spin_once(timeout_sec=0.01)
            if self.bridge.at_clock_tick():
                spin_until_idle(self.executor)
            if sim.time > last_logged:
                last_logged = sim.time
                st = sim.state()
                rpy = quat_xyzw_to_rpy(st.base_quat)
                v_body = quat_to_matrix(st.base_quat).T @ st.base_lin_vel
                cmd = self.cmd or (0.0, 0.0, 0.0)
                self.log.append((st.time, *st.base_pos, *rpy, v_body[0], v_body[1], *cmd))
                self.forces.append((st.time, st.foot_force, st.foot_contact, self.wbc.last_stance.copy()))
            if stop_on_fall and sim.fallen:
                break

    def array(self, t_from: float = 0.0) -> np.ndarray:
        a = np.array(self.log)
        return a[a[:, 0] >= t_from]
