"""wbc_node: turns the latest MPC solution into joint commands for the bridge.

The policies are those of the core wbc_qp.controller.WbcController. Mode ``qp``
(default): the whole-body QP of wbc_qp.wbc; a failed solve falls back to the baseline
mapping for that tick (counted, logged). Mode ``baseline``: the J^T f mapping of
wbc_qp.baseline, kept to measure the QP against.

Runs once per control tick (every /joint_states + /odom + /foot_contacts of one
stamp, 500 Hz of sim time by default), uses the latest /mpc/solution interpolated
to the tick, and publishes /joint_command (q*, qd*, tau_ff per named joint) and
/joint_gains (Kp, Kd). An MPC solution older than ``mpc_timeout`` switches to a
safe stand and says so. In lockstep (``wait_for_mpc``) a tick whose MPC update is
due is answered only once that update has arrived, so runs are repeatable.
"""

from __future__ import annotations

import sys

import time
from types import SimpleNamespace

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.clock import Clock, ClockType
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

from legged_density_planner.ros import params, codec as ros_codec, topics
from legged_density_planner.ros.inputs import InputRefusals
from legged_density_planner.ros.node import StackNode
from legged_density_planner.ros.spin import run_node
from legged_density_planner.ros.qos import LATCHED, LATEST, RELIABLE
from wbc_qp.baseline import BaselineSettings
from wbc_qp.controller import MODES, WbcController, WbcControllerSettings
from wbc_qp.wbc import WbcSettings

QP_FIELDS = ("w_base", "w_swing", "w_force", "w_posture", "base_kp_lin", "base_kd_lin", "base_kp_ang",
             "base_kd_ang", "swing_kp", "swing_kd", "mu", "fz_max", "torque_margin", "joint_kp", "joint_kd")

SPECS = [
    params.Spec("mode", "qp", "leg controller", choices=MODES),
    params.Spec("w_base", 1.0, "QP: base acceleration task weight", 1e-6, 1e6),
    params.Spec("w_swing", 100.0, "QP: swing foot task weight", 1e-6, 1e6),
    params.Spec("w_force", 0.01, "QP: MPC force tracking weight", 1e-9, 1e6),
    params.Spec("w_posture", 0.0001, "QP: posture regularisation weight", 1e-12, 1e3),
    params.Spec("base_kp_lin", 40.0, "QP: CoM PD stiffness, 1/s^2", 0.0, 1e4),
    params.Spec("base_kd_lin", 8.0, "QP: CoM PD damping, 1/s", 0.0, 1e3),
    params.Spec("base_kp_ang", 300.0, "QP: attitude PD stiffness, 1/s^2", 0.0, 1e4),
    params.Spec("base_kd_ang", 25.0, "QP: attitude PD damping, 1/s", 0.0, 1e3),
    params.Spec("swing_kp", 350.0, "QP: swing foot PD stiffness, 1/s^2", 0.0, 1e5),
    params.Spec("swing_kd", 37.0, "QP: swing foot PD damping, 1/s", 0.0, 1e3),
    params.Spec("mu", 0.5, "QP: friction pyramid coefficient", 0.05, 1.5),
    params.Spec("fz_max", 160.0, "QP: max normal force per foot, N", 10.0, 500.0),
    params.Spec("torque_margin", 0.9, "QP: fraction of the URDF torque limit it may use", 0.1, 1.0),
    params.Spec("joint_kp", 0.0, "QP mode: bridge PD stiffness", 0.0, 200.0),
    params.Spec("joint_kd", 5.0, "QP mode: bridge PD damping", 0.0, 20.0),
    params.Spec("baseline_swing_kp", 500.0, "baseline: swing foot Cartesian stiffness, N/m", 0.0, 5000.0),
    params.Spec("baseline_swing_kd", 10.0, "baseline: swing foot Cartesian damping, N s/m", 0.0, 500.0),
    params.Spec("baseline_joint_kp", 0.0, "baseline mode: bridge PD stiffness", 0.0, 200.0),
    params.Spec("baseline_joint_kd", 1.0, "baseline mode: bridge PD damping", 0.0, 20.0),
    params.Spec("mpc_timeout", 0.45, "sim s before a stale MPC solution means a safe stand", 0.01, 5.0),
    params.Spec("wait_for_mpc", True, "lockstep: wait for each due MPC update"),
    params.Spec("mpc_wait_timeout", 5.0, "wall s to wait for a due MPC update", 0.01, 600.0),
    params.Spec("stand_kp", 40.0, "safe stand joint stiffness", 0.0, 200.0),
    params.Spec("stand_kd", 3.0, "safe stand joint damping", 0.0, 20.0),
    params.Spec("status_rate", 2.0, "status messages per sim second", 0.1, 50.0),
]


class WbcNode(StackNode):
    """``composed=True``: the controller of a control loop in this process, which calls
    ``loop_controller.update(state, mpc)`` every tick instead of the state topics."""

    def __init__(self, composed: bool = False, **kwargs):
        super().__init__("wbc", **params.sim_time_by_default(kwargs))
        self.specs = SPECS
        self.p = params.declare(self, self.specs)
        params.install_validator(self, self.specs, self._on_parameters)
        self.controller = WbcController(self._controller_settings())
        self.mpc = None            # (MpcOutput, next_update)
        self.pending = None        # the state of the tick not answered yet
        self.pending_since = 0.0
        self.gains = None
        # one dict: the controller's counters (commands, safe_stand_ticks, qp_failures) and the node's
        self.counters = self.controller.counters
        self.counters.update(mpc_wait_timeouts=0)
        self._next_status = 0.0
        self.refusals = InputRefusals(self, lambda: self.publish_status(self._now()))

        self.pub_status = self.create_publisher(DiagnosticArray, topics.WBC_STATUS, RELIABLE)
        self.loop_controller = SimpleNamespace(update=self.loop_update)   # a TickController
        if composed:       # the loop publishes /joint_command for the outside
            self.get_logger().info(f"WBC in {self.p['mode']} mode, in the control loop")
            return
        self.pub_cmd = self.create_publisher(JointState, topics.JOINT_COMMAND, RELIABLE)
        self.pub_gains = self.create_publisher(JointState, topics.JOINT_GAINS, LATCHED)
        self.assembler = ros_codec.subscribe_robot_state(self, self._on_state, self.refusals, LATEST)
        # CDR bytes read straight into arrays (ros.cdr.decode_mpc_solution), no message objects
        self.create_subscription(JointTrajectory, topics.MPC_SOLUTION, self._on_solution, LATEST, raw=True)
        self.create_timer(0.02, self._watchdog, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.get_logger().info(f"WBC in {self.p['mode']} mode, waiting for MPC: {self.p['wait_for_mpc']}")

    def _baseline_settings(self) -> BaselineSettings:
        p = self.p
        return BaselineSettings(swing_kp=p["baseline_swing_kp"], swing_kd=p["baseline_swing_kd"],
                                joint_kp=p["baseline_joint_kp"], joint_kd=p["baseline_joint_kd"])

    def _qp_settings(self) -> WbcSettings:
        return WbcSettings(**{k: self.p[k] for k in QP_FIELDS})

    def _controller_settings(self) -> WbcControllerSettings:
        p = self.p
        return WbcControllerSettings(qp=self._qp_settings(), baseline=self._baseline_settings(), mode=p["mode"],
                                     mpc_timeout=p["mpc_timeout"], stand_kp=p["stand_kp"], stand_kd=p["stand_kd"])

    def _on_parameters(self, changes: dict) -> str | None:
        self.p.update(changes)
        self.controller.replace_settings(self._controller_settings())
        return None

    @property
    def timer_stats(self):
        """The UpdateTimer of the controller's updates."""
        return self.controller.timer

    @property
    def last_stance(self):
        """Legs the last leg command treated as stance."""
        return self.controller.last_stance

    # ---- inputs ---------------------------------------------------------------------
    def _on_state(self, state) -> None:
        # the wait for the MPC starts with a tick's first state: the bridge re-announces a
        # state it waits on (at t = 0 every 0.05 s), which must not restart the wait for ever
        if self.pending is None or state.t != self.pending.t:
            self.pending_since = time.monotonic()
        self.pending = state
        self._try_answer()

    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _on_solution(self, msg: bytes) -> None:
        try:
            mpc = ros_codec.checked_mpc_solution(msg, self._now(), self.p["mpc_timeout"], self.assembler.last)
        except ValueError as exc:
            self.refusals.refuse(topics.MPC_SOLUTION, str(exc))
            return
        self.mpc = mpc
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
        if self.mpc is None or (self.p["wait_for_mpc"] and self._mpc_due(state.t)):
            return          # no first MPC solution yet: the bridge holds (or damps) meanwhile
        self._answer(state)

    def loop_update(self, state, mpc):
        """The control loop's call: the command of this tick (LegCommand), logged and reported."""
        out = self.controller.update(state, mpc)
        for message in out.log:
            self._log(message)
        if state.t >= self._next_status:
            self._next_status = state.t + 1.0 / self.p["status_rate"]
            self.publish_status(state.t)
        return out.command

    def _answer(self, state) -> None:
        self.pending = None
        out = self.controller.update(state, None if self.mpc is None else self.mpc[0])
        for message in out.log:
            self._log(message)
        cmd = out.command
        gains = (tuple(cmd.kp), tuple(cmd.kd))
        if gains != self.gains:
            self.gains = gains
            self.pub_gains.publish(ros_codec.joint_gains(cmd.kp, cmd.kd))
        self.pub_cmd.publish(ros_codec.joint_state_bytes(state.t, cmd.q, cmd.qd, cmd.tau))   # as CDR bytes
        if state.t >= self._next_status:
            self._next_status = state.t + 1.0 / self.p["status_rate"]
            self.publish_status(state.t)

    def _log(self, message) -> None:
        """One call site per kind: rclpy fixes a site's severity and filters at its first call
        (a second severity from one line raises ValueError)."""
        log, text = self.get_logger(), message.text
        if message.level == "info":
            log.info(text)
        elif message.level == "warn":
            log.warning(text)
        elif message.repeats:
            log.error(text, throttle_duration_sec=1.0)
        else:
            log.error(text)

    def publish_status(self, t: float) -> None:
        c = self.controller
        values = dict(self.counters, **self.refusals.status_values(), mode=self.p["mode"], safe_stand=c.safe_stand,
                      last_qp_status=c.last_qp_status, **self.timer_stats.status_values())
        level, text = ("WARN", "safe stand: no fresh MPC solution") if c.safe_stand else ("OK", "tracking")
        self.pub_status.publish(ros_codec.status(t, "wbc", level, text, values))


def main(args=None) -> int:
    return run_node(WbcNode, "wbc_node", args)


if __name__ == "__main__":
    sys.exit(main())
