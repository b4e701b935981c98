"""wbc_node: turns the latest MPC solution into joint commands for the bridge.

Runs once per control tick (every /joint_states + /odom + /foot_contacts of one
stamp, 500 Hz of sim time by default), uses the latest /mpc/solution interpolated
to the tick, and publishes /joint_command (q*, qd*, tau_ff per named joint) and
/joint_gains (Kp, Kd). An MPC solution older than ``mpc_timeout`` switches to a
safe stand and says so. In lockstep (``wait_for_mpc``) a tick whose MPC update is
due is answered only once that update has arrived, so runs are repeatable.
"""

from __future__ import annotations

import time
from collections import deque

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Odometry
from rclpy.clock import Clock, ClockType
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

from legged_density_planner import params, robot, ros_codec, topics
from legged_density_planner.kinematics import Go1Kinematics
from legged_density_planner.qos import LATCHED, RELIABLE
from wbc_qp.baseline import BaselineController, BaselineSettings

MODES = ("baseline",)

SPECS = [
    params.Spec("mode", "", "leg controller", choices=MODES),
    params.Spec("swing_kp", 0.0, "swing foot Cartesian stiffness, N/m", 0.0, 5000.0),
    params.Spec("swing_kd", 0.0, "swing foot Cartesian damping, N s/m", 0.0, 500.0),
    params.Spec("joint_kp", 0.0, "bridge PD stiffness sent with the commands", 0.0, 200.0),
    params.Spec("joint_kd", 0.0, "bridge PD damping sent with the commands", 0.0, 20.0),
    params.Spec("mpc_timeout", 0.0, "sim s before a stale MPC solution means a safe stand", 0.01, 5.0),
    params.Spec("wait_for_mpc", True, "lockstep: wait for each due MPC update"),
    params.Spec("mpc_wait_timeout", 0.0, "wall s to wait for a due MPC update", 0.01, 600.0),
    params.Spec("stand_kp", 0.0, "safe stand joint stiffness", 0.0, 200.0),
    params.Spec("stand_kd", 0.0, "safe stand joint damping", 0.0, 20.0),
    params.Spec("status_rate", 0.0, "status messages per sim second", 0.1, 50.0),
]


class WbcNode(Node):
    def __init__(self, **kwargs):
        super().__init__("wbc", **params.sim_time_by_default(kwargs))
        self.specs = params.with_defaults(SPECS, params.config_defaults("wbc.yaml", "wbc"))
        self.p = params.declare(self, self.specs)
        params.install_validator(self, self.specs, self._on_parameters)
        self.kin = Go1Kinematics()
        self.baseline = BaselineController(self._baseline_settings(), kin=self.kin)
        self.assembler = ros_codec.StateAssembler()
        _, self.q_stand = robot.nominal_stand()
        self.tau_stand = robot.static_stand_torques()
        self.mpc = None            # (MpcOutput, next_update)
        self.pending = None        # the state of the tick not answered yet
        self.pending_since = 0.0
        self.safe_stand = False
        self.gains = None
        self.counters = {"commands": 0, "safe_stand_ticks": 0, "mpc_wait_timeouts": 0,
                         "rejected_solutions": 0, "rejected_inputs": 0}
        self.update_ms = deque(maxlen=5000)
        self._next_status = 0.0

        self.pub_cmd = self.create_publisher(JointState, topics.JOINT_COMMAND, RELIABLE)
        self.pub_gains = self.create_publisher(JointState, topics.JOINT_GAINS, LATCHED)
        self.pub_status = self.create_publisher(DiagnosticArray, topics.WBC_STATUS, RELIABLE)
        self.create_subscription(Odometry, topics.ODOM, self._guard(self.assembler.add_odom), RELIABLE)
        self.create_subscription(JointState, topics.JOINT_STATES, self._guard(self.assembler.add_joints),
                                 RELIABLE)
        self.create_subscription(JointState, topics.FOOT_CONTACTS, self._guard(self.assembler.add_contacts),
                                 RELIABLE)
        self.create_subscription(JointTrajectory, topics.MPC_SOLUTION, self._on_solution, RELIABLE)
        self.create_timer(0.02, self._watchdog, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.get_logger().info(f"WBC in {self.p['mode']} mode, waiting for MPC: {self.p['wait_for_mpc']}")

    def _baseline_settings(self) -> BaselineSettings:
        p = self.p
        return BaselineSettings(swing_kp=p["swing_kp"], swing_kd=p["swing_kd"], joint_kp=p["joint_kp"],
                                joint_kd=p["joint_kd"])

    def _on_parameters(self, changes: dict) -> str | None:
        self.p.update(changes)
        self.baseline.settings = self._baseline_settings()
        return None

    # ---- inputs ---------------------------------------------------------------------
    def _guard(self, add):
        def callback(msg):
            try:
                state = add(msg)
            except ValueError as exc:
                self.counters["rejected_inputs"] += 1
                self.get_logger().error(f"state message rejected: {exc}", throttle_duration_sec=1.0)
                return
            if state is not None:
                self.pending, self.pending_since = state, time.monotonic()
                self._try_answer()
        return callback

    def _on_solution(self, msg: JointTrajectory) -> None:
        try:
            self.mpc = ros_codec.mpc_output(msg)
        except ValueError as exc:
            self.counters["rejected_solutions"] += 1
            self.get_logger().error(f"MPC solution rejected, previous kept: {exc}")
            return
        self._try_answer()

    def _mpc_due(self, t: float) -> bool:
        return self.mpc is None or t >= self.mpc[1] - 1e-9

    def _watchdog(self) -> None:
        if self.pending is not None and time.monotonic() - self.pending_since > self.p["mpc_wait_timeout"]:
            self.counters["mpc_wait_timeouts"] += 1
            self.get_logger().error(f"no MPC update for t = {self.pending.t:.3f} within "
                                    f"{self.p['mpc_wait_timeout']} s wall: answering without it")
            self._answer(self.pending)

    # ---- the command ----------------------------------------------------------------
    def _try_answer(self) -> None:
        state = self.pending
        if state is None:
            return
        if self.p["wait_for_mpc"] and self._mpc_due(state.t):
            return
        self._answer(state)

    def _answer(self, state) -> None:
        self.pending = None
        t0 = time.perf_counter()
        stale = self.mpc is None or state.t - self.mpc[0].t0 > self.p["mpc_timeout"]
        if stale:
            if not self.safe_stand:
                self.get_logger().error(f"MPC solution missing or older than {self.p['mpc_timeout']} s "
                                        f"at t = {state.t:.3f}: safe stand")
            self.safe_stand = True
            self.counters["safe_stand_ticks"] += 1
            q, qd, tau = self.q_stand, np.zeros(12), self.tau_stand
            kp, kd = np.full(12, self.p["stand_kp"]), np.full(12, self.p["stand_kd"])
        else:
            if self.safe_stand:
                self.get_logger().info(f"MPC solutions are back at t = {state.t:.3f}")
            self.safe_stand = False
            cmd = self.baseline.command(state, self.mpc[0])
            q, qd, tau, kp, kd = cmd.q, cmd.qd, cmd.tau, cmd.kp, cmd.kd
        gains = (tuple(kp), tuple(kd))
        if gains != self.gains:
            self.gains = gains
            self.pub_gains.publish(ros_codec.joint_gains(kp, kd))
        self.pub_cmd.publish(ros_codec.joint_command(state.t, q, qd, tau))
        self.update_ms.append((time.perf_counter() - t0) * 1e3)
        self.counters["commands"] += 1
        if state.t >= self._next_status:
            self._next_status = state.t + 1.0 / self.p["status_rate"]
            self.publish_status(state.t)

    def timing_summary(self) -> dict:
        if not self.update_ms:
            return {"median": None, "p95": None, "max": None}
        a = np.array(self.update_ms)
        return {"median": float(np.median(a)), "p95": float(np.percentile(a, 95)), "max": float(a.max())}

    def publish_status(self, t: float) -> None:
        values = dict(self.counters, mode=self.p["mode"], safe_stand=self.safe_stand,
                      **{f"update_ms_{k}": (f"{v:.3f}" if v is not None else "")
                         for k, v in self.timing_summary().items()})
        level, text = ("WARN", "safe stand: no fresh MPC solution") if self.safe_stand else ("OK", "tracking")
        self.pub_status.publish(ros_codec.status(t, "wbc", level, text, values))


def main(args=None):
    rclpy.init(args=args)
    node = None
    try:
        node = WbcNode()
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except params.ParameterError as exc:
        print(f"wbc_node: {exc}")
        raise SystemExit(2)
    finally:
        if node is not None:
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()


if __name__ == "__main__":
    main()
