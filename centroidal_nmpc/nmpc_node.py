"""centroidal_nmpc_node: gait schedule + centroidal NMPC, publishing contact forces.

Subscribes /odom, /joint_states, /foot_contacts (joined by stamp), /body_reference
(the body planner's base trajectory, in force while fresh), /cmd_vel (teleoperation
when there is no body reference) and /gait_command (std_msgs/String). Every ``dt`` of
sim time it solves the NMPC from the measured state and publishes /mpc/solution
(forces, contact schedule, swing plans, predicted motion; layout in ros_codec),
/mpc/predicted_path and /mpc/status. No mathematics lives here.
"""

from __future__ import annotations

import sys
import time

import math

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, Twist
from nav_msgs.msg import Path
from rclpy.node import Node
from std_msgs.msg import String
from trajectory_msgs.msg import JointTrajectory, MultiDOFJointTrajectory

from centroidal_nmpc.controller import LocomotionController, LocomotionSettings
from centroidal_nmpc.gait import make_gait
from centroidal_nmpc.mpc import MpcSettings
from centroidal_nmpc.reference import TwistIntegrator
from legged_density_planner.ros import params, codec as ros_codec, topics
from legged_density_planner.ros.spin import run_node
from legged_density_planner.common.timing import UpdateTimer
from legged_density_planner.ros.qos import LATCHED, LATEST, RELIABLE

GAITS = ("stand", "trot", "pace", "walk")

SPECS = [
    params.Spec("gait", "stand", "gait to walk with", choices=GAITS),
    params.Spec("period", 0.48, "gait cycle, s", 0.2, 2.0, read_only=True),
    params.Spec("duty", 0.5, "stance fraction of the cycle", 0.2, 0.9, read_only=True),
    params.Spec("swing_height", 0.08, "swing apex above the ground, m", 0.0, 0.25, read_only=True),
    params.Spec("raibert_gain", 0.03, "foothold velocity feedback gain, s", 0.0, 0.5, read_only=True),
    params.Spec("nodes", 17, "MPC horizon nodes", 2, 60, read_only=True),
    params.Spec("dt", 0.03, "MPC node duration and update period, s", 0.005, 0.1, read_only=True),
    params.Spec("mu", 0.5, "friction pyramid coefficient", 0.05, 1.5, read_only=True),
    params.Spec("fz_max", 160.0, "max normal force per foot, N", 10.0, 500.0, read_only=True),
    params.Spec("sqp_iterations", 1, "SQP iterations per update", 1, 10, read_only=True),
    params.Spec("qp_form", "sparse", "QP of each SQP iteration", choices=("sparse", "condensed"),
                read_only=True),
    params.Spec("qp_max_iter", 200, "ProxSuite iteration limit per QP", 5, 10000, read_only=True),
    params.Spec("max_vx", 1.0, "forward speed limit, m/s", 0.0, 3.0),
    params.Spec("max_vy", 0.5, "lateral speed limit, m/s", 0.0, 2.0),
    params.Spec("max_wz", 1.5, "yaw rate limit, rad/s", 0.0, 4.0),
    params.Spec("cmd_vel_timeout", 0.5, "sim s without /cmd_vel before stopping", 0.01, 10.0),
    params.Spec("reference_timeout", 1.0, "sim s a /body_reference stays in force without a new one",
                0.01, 60.0),
    params.Spec("status_rate", 2.0, "status messages per sim second", 0.1, 50.0),
]


class CentroidalNmpcNode(Node):
    def __init__(self, **kwargs):
        super().__init__("centroidal_nmpc", **params.sim_time_by_default(kwargs))
        self.specs = SPECS
        p = params.declare(self, self.specs)
        params.install_validator(self, self.specs, self._on_parameters)
        self.p = p
        mpc = MpcSettings(nodes=p["nodes"], dt=p["dt"], mu=p["mu"], fz_max=p["fz_max"],
                          sqp_iterations=p["sqp_iterations"], qp_form=p["qp_form"], qp_max_iter=p["qp_max_iter"])
        settings = LocomotionSettings(gait=p["gait"], period=p["period"], duty=p["duty"],
                                      swing_height=p["swing_height"], raibert_gain=p["raibert_gain"], mpc=mpc)
        make_gait("trot", settings.period, settings.duty)      # validates period and duty
        self.ctl = LocomotionController(settings)
        self.teleop = TwistIntegrator()
        self.requested_gait = p["gait"]
        self.cmd = (np.zeros(2), 0.0)
        self.cmd_time = -math.inf
        self.next_update = None
        self.counters = {"updates": 0, "failures": 0, "clamped_cmd_vel": 0, "rejected_inputs": 0,
                         "body_references": 0}
        self.timer_stats = UpdateTimer()
        self.last_status = "no update yet"
        self.reference_source = "cmd_vel"
        self._next_status = 0.0

        self.pub_solution = self.create_publisher(JointTrajectory, topics.MPC_SOLUTION, RELIABLE)
        self.pub_path = self.create_publisher(Path, topics.MPC_PREDICTED_PATH, RELIABLE)
        self.pub_status = self.create_publisher(DiagnosticArray, topics.MPC_STATUS, RELIABLE)
        # only the ticks an update is due at are deserialized (one in dt x control rate)
        self.assembler = ros_codec.subscribe_robot_state(self, self._on_state, self.counters, LATEST,
                                                         wanted=self._update_due)
        self.create_subscription(Twist, topics.CMD_VEL, self._on_cmd_vel, RELIABLE)
        self.create_subscription(String, topics.GAIT_COMMAND, self._on_gait_command, LATCHED)  # late joiners too
        self.create_subscription(MultiDOFJointTrajectory, topics.BODY_REFERENCE, self._on_body_reference,
                                 LATEST)
        self.body_reference = None      # (BaseReference, sim time received)
        self.get_logger().info(
            f"NMPC: {mpc.nodes} nodes x {mpc.dt} s, gait {p['gait']} (period {p['period']} s), "
            f"mass {self.ctl.model.mass:.3f} kg from Pinocchio")

    # ---- inputs ---------------------------------------------------------------------

    def _on_parameters(self, changes: dict) -> str | None:
        if "gait" in changes:
            self.requested_gait = changes["gait"]
        for key in ("max_vx", "max_vy", "max_wz", "cmd_vel_timeout", "status_rate", "reference_timeout"):
            if key in changes:
                self.p[key] = changes[key]
        return None

    def _on_gait_command(self, msg: String) -> None:
        if msg.data not in GAITS:
            self.counters["rejected_inputs"] += 1
            self.get_logger().error(f"gait command {msg.data!r} refused: not one of {list(GAITS)}")
            return
        self.requested_gait = msg.data

    def _on_body_reference(self, msg: MultiDOFJointTrajectory) -> None:
        try:
            reference = ros_codec.base_reference(msg)
        except ValueError as exc:
            self.counters["rejected_inputs"] += 1
            self.get_logger().error(f"/body_reference refused, previous kept: {exc}")
            return
        self.body_reference = (reference, self.get_clock().now().nanoseconds * 1e-9)
        self.counters["body_references"] += 1

    def _reference(self, state):
        """The body planner's reference while it is fresh, else the teleoperation reference."""
        ms, dt = self.ctl.settings.mpc, self.ctl.settings.mpc.dt
        if self.body_reference is not None:
            reference, received = self.body_reference
            if state.t - received <= self.p["reference_timeout"]:
                self.teleop.reset()
                return reference, "body_planner"
            self.body_reference = None
            self.get_logger().warning("body reference timed out: back to /cmd_vel")
        v, wz = self.cmd
        if state.t - self.cmd_time > self.p["cmd_vel_timeout"]:
            v, wz = np.zeros(2), 0.0
        return self.teleop.reference(state.t, state.base_pos[:2], state.yaw, v, wz, self.ctl.base_height,
                                     ms.horizon + 2 * dt, dt), "cmd_vel"

    def _on_cmd_vel(self, msg: Twist) -> None:
        raw = np.array([msg.linear.x, msg.linear.y, msg.angular.z])
        if not np.all(np.isfinite(raw)):
            self.counters["rejected_inputs"] += 1
            self.get_logger().error(f"/cmd_vel refused, previous kept: not finite {raw.tolist()}")
            return
        limit = np.array([self.p["max_vx"], self.p["max_vy"], self.p["max_wz"]])
        clamped = np.clip(raw, -limit, limit)
        if np.any(clamped != raw):
            self.counters["clamped_cmd_vel"] += 1
            self.get_logger().warning(f"/cmd_vel {raw.tolist()} clamped to {clamped.tolist()}",
                                      throttle_duration_sec=1.0)
        self.cmd = (clamped[:2], float(clamped[2]))
        self.cmd_time = self.get_clock().now().nanoseconds * 1e-9

    # ---- the update -----------------------------------------------------------------
    def _update_due(self, t: float) -> bool:
        return self.next_update is None or t >= self.next_update - 1e-9

    def _on_state(self, state) -> None:
        dt = self.ctl.settings.mpc.dt
        if not self._update_due(state.t):
            return
        if self.requested_gait != self.ctl.gait:
            start = self.ctl.request_gait(self.requested_gait, state.t)
            self.get_logger().info(f"gait {self.requested_gait} from t = {start:.3f} s")
        t_start = time.perf_counter()
        reference, self.reference_source = self._reference(state)
        out = self.ctl.update(state, reference)
        self.next_update = state.t + dt
        self.counters["updates"] += 1
        if not out.ok:
            self.counters["failures"] += 1
            self.get_logger().error(f"MPC update at t = {state.t:.3f} failed ({out.status}); "
                                    "shifted previous solution kept", throttle_duration_sec=1.0)
        if out.request_stand:
            self.requested_gait = "stand"
            self.get_logger().error("repeated MPC failures: switching to a safe stand")
        self.last_status = out.status
        self.timer_stats.add((time.perf_counter() - t_start) * 1e3)
        self.pub_solution.publish(ros_codec.mpc_solution(out, self.next_update))
        self._publish_path(out)
        if state.t >= self._next_status:
            self._next_status = state.t + 1.0 / self.p["status_rate"]
            self.publish_status(state.t)

    def _publish_path(self, out) -> None:
        path = Path(header=ros_codec.header(out.t0))
        for k, x in enumerate(out.states):
            pose = PoseStamped(header=ros_codec.header(out.t0 + k * out.dt))
            pose.pose.position.x, pose.pose.position.y, pose.pose.position.z = (float(v) for v in x[0:3])
            yaw = float(x[5])
            pose.pose.orientation.z, pose.pose.orientation.w = math.sin(yaw / 2), math.cos(yaw / 2)
            path.poses.append(pose)
        self.pub_path.publish(path)

    def publish_status(self, t: float) -> None:
        values = dict(self.counters, gait=self.ctl.gait, last_status=self.last_status,
                      reference=self.reference_source, cold_retries=self.ctl.mpc.ws.cold_retries,
                      **self.timer_stats.status_values())
        ok = self.last_status == "solved"
        self.pub_status.publish(ros_codec.status(t, "centroidal_nmpc", "OK" if ok else "WARN",
                                                 self.last_status, values))


def main(args=None) -> int:
    return run_node(CentroidalNmpcNode, "centroidal_nmpc_node", args)


if __name__ == "__main__":
    sys.exit(main())
