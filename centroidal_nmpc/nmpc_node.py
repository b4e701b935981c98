"""centroidal_nmpc_node: gait schedule + centroidal NMPC, publishing contact forces (a thin shell).

Subscribes /odom, /joint_states, /foot_contacts (joined by stamp), /body_reference
(the body planner's base trajectory, in force while fresh), /cmd_vel (teleoperation
when there is no body reference) and /gait_command (std_msgs/String). Every ``dt`` of
sim time it solves the NMPC from the measured state and publishes /mpc/solution
(forces, contact schedule, swing plans, predicted motion; layout in ros_codec),
/mpc/predicted_path and /mpc/status. The policy is centroidal_nmpc.runner's.
"""

from __future__ import annotations

import sys
from dataclasses import replace

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import Twist
from nav_msgs.msg import Path
from std_msgs.msg import String
from trajectory_msgs.msg import JointTrajectory, MultiDOFJointTrajectory

from centroidal_nmpc.controller import LocomotionSettings
from centroidal_nmpc.mpc import MpcSettings
from centroidal_nmpc.runner import GAITS, NmpcRunner, RunnerSettings
from legged_density_planner.ros import cdr, params, codec as ros_codec, topics
from legged_density_planner.ros.inputs import InputRefusals, check_numbers
from legged_density_planner.ros.node import StackNode
from legged_density_planner.ros.spin import run_node
from legged_density_planner.ros.qos import LATCHED, LATEST, RELIABLE

LIMITS = ("max_vx", "max_vy", "max_wz", "max_lateral_accel", "cmd_accel", "cmd_yaw_accel", "cmd_vel_timeout",
          "reference_timeout")

SPECS = [
    params.Spec("gait", "stand", "gait to walk with", choices=GAITS),
    params.Spec("period", 0.48, "gait cycle, s", 0.2, 2.0, read_only=True),
    params.Spec("duty", 0.5, "stance fraction of the cycle", 0.2, 0.9, read_only=True),
    params.Spec("swing_height", 0.08, "swing apex above the ground, m", 0.0, 0.25, read_only=True),
    params.Spec("swing_height_per_speed", 0.0, "apex added per m/s of the reference speed at touchdown, s "
                "(0: a fixed apex)", 0.0, 0.2, read_only=True),
    params.Spec("max_swing_height", 0.15, "the speed-raised apex at most this, m", 0.0, 0.25, read_only=True),
    params.Spec("raibert_gain", 0.03, "foothold velocity feedback gain, s", 0.0, 0.5, read_only=True),
    params.Spec("nodes", 17, "MPC horizon nodes", 2, 60, read_only=True),
    params.Spec("dt", 0.03, "MPC node duration (and the update period unless update_period is set), s", 0.005, 0.1,
                read_only=True),
    params.Spec("update_period", 0.0, "s between MPC updates, at most dt (0: dt, an update per node; 0.01: 100 Hz)",
                0.0, 0.1, read_only=True),
    params.Spec("mu", 0.5, "friction pyramid coefficient", 0.05, 1.5, read_only=True),
    params.Spec("fz_max", 160.0, "max normal force per foot, N", 10.0, 500.0, read_only=True),
    params.Spec("sqp_iterations", 1, "SQP iterations per update", 1, 10, read_only=True),
    params.Spec("qp_form", "sparse", "QP of each SQP iteration", choices=("sparse", "condensed"),
                read_only=True),
    params.Spec("qp_max_iter", 200, "ProxSuite iteration limit per QP", 5, 10000, read_only=True),
    params.Spec("mode", "lockstep", "the run's clock: lockstep (it waits for the NMPC; repeatable) or realtime",
                choices=("lockstep", "realtime"), read_only=True),
    params.Spec("time_budget", -1.0, "s of the run's clock an update may take (the SQP stops at it, counted "
                "as budget_exhausted); -1: one node (dt) in realtime, none in lockstep; 0: none (the "
                "iteration bounds only)", -1.0, 10.0, read_only=True),
    params.Spec("max_vx", 1.0, "forward speed limit, m/s", 0.0, 3.0),
    params.Spec("max_vy", 0.5, "lateral speed limit, m/s", 0.0, 2.0),
    params.Spec("max_wz", 1.5, "yaw rate limit, rad/s", 0.0, 4.0),
    params.Spec("max_lateral_accel", 0.6, "centripetal acceleration limit |v| |wz| of /cmd_vel (its yaw rate is "
                "clamped), m/s^2", 0.01, 10.0),
    params.Spec("cmd_accel", 0.5, "how fast the /cmd_vel velocity is followed, m/s^2", 0.01, 20.0),
    params.Spec("cmd_yaw_accel", 1.5, "how fast the /cmd_vel yaw rate is followed, rad/s^2", 0.01, 50.0),
    params.Spec("cmd_vel_timeout", 0.5, "sim s without /cmd_vel before stopping", 0.01, 10.0),
    params.Spec("reference_timeout", 1.0, "sim s a /body_reference stays in force without a new one",
                0.01, 60.0),
    params.Spec("status_rate", 2.0, "status messages per sim second", 0.1, 50.0),
]


def time_budget(p: dict) -> float:
    """The update's budget in s of the run's clock from the parameters: ``time_budget`` when
    given (>= 0), else (-1) one node, ``dt``, in realtime and none in lockstep, where the
    clock waits for the NMPC and a budget would make the run depend on the machine's speed.
    One node, not the update period: a plan is late once the robot has moved on by a node,
    and updates faster than one per node (``update_period`` < ``dt``) only refresh it; a
    budget of the update period cut 100 Hz updates into inexact ones that felled the robot
    (README "Bad input", the NMPC's time budget)."""
    if p["time_budget"] >= 0.0:
        return p["time_budget"]
    if p["time_budget"] != -1.0:
        raise params.ParameterError(f"time_budget must be -1 (the default: one node, dt, in realtime) or in "
                                    f"[0, 10] s, got {p['time_budget']}")
    return p["dt"] if p["mode"] == "realtime" else 0.0


class CentroidalNmpcNode(StackNode):
    """``composed=True``: part of a control loop in this process, which feeds the state at the
    update times (:meth:`loop_due`, :meth:`loop_solve`) instead of the state topics."""

    def __init__(self, composed: bool = False, **kwargs):
        super().__init__("centroidal_nmpc", **params.sim_time_by_default(kwargs))
        self.specs = SPECS
        p = params.declare(self, self.specs)
        params.install_validator(self, self.specs, self._on_parameters)
        self.p = p
        try:
            mpc = MpcSettings(nodes=p["nodes"], dt=p["dt"], mu=p["mu"], fz_max=p["fz_max"],
                              sqp_iterations=p["sqp_iterations"], qp_form=p["qp_form"],
                              qp_max_iter=p["qp_max_iter"], time_budget_ms=time_budget(p) * 1e3,
                              update_period=p["update_period"])
            settings = LocomotionSettings(gait=p["gait"], period=p["period"], duty=p["duty"],
                                          swing_height=p["swing_height"],
                                          swing_height_per_speed=p["swing_height_per_speed"],
                                          max_swing_height=p["max_swing_height"], raibert_gain=p["raibert_gain"],
                                          mpc=mpc)
            self.runner = NmpcRunner(settings, RunnerSettings(**{k: p[k] for k in LIMITS}))
        except ValueError as exc:
            raise params.ParameterError(str(exc)) from exc
        # the runner's, under the names the stack and the tests read
        self.ctl, self.counters, self.timer_stats = self.runner.ctl, self.runner.counters, self.runner.timer
        self._next_status = 0.0
        self._last_solution = None      # (t, CDR bytes) of the last update, sent again for a re-announced tick
        self._last_output = None        # the MpcOutput of that update (the composed loop's)
        self.withheld = 0               # updates out of the published ranges, not passed on
        self.withheld_reason = ""       # why the last update was withheld ("" once one is published)
        self.counters_resent = 0
        self.refusals = InputRefusals(self, lambda: self.publish_status(self._now()))

        self.pub_solution = self.create_publisher(JointTrajectory, topics.MPC_SOLUTION, RELIABLE)
        self.pub_path = self.create_publisher(Path, topics.MPC_PREDICTED_PATH, RELIABLE)
        self.pub_status = self.create_publisher(DiagnosticArray, topics.MPC_STATUS, RELIABLE)
        if not composed:   # only the ticks an update is due at are deserialized (one in dt x control rate)
            self.assembler = ros_codec.subscribe_robot_state(self, self._on_state, self.refusals, LATEST,
                                                             wanted=self._wanted)
        self.create_subscription(Twist, topics.CMD_VEL, self._on_cmd_vel, RELIABLE)
        self.create_subscription(String, topics.GAIT_COMMAND, self._on_gait_command, LATCHED)  # late joiners too
        self.create_subscription(MultiDOFJointTrajectory, topics.BODY_REFERENCE, self._on_body_reference,
                                 LATEST, raw=True)      # CDR bytes read straight into arrays (ros.cdr)
        self.get_logger().info(
            f"NMPC: {mpc.nodes} nodes x {mpc.dt} s, an update every {mpc.period} s, gait {p['gait']} "
            f"(period {p['period']} s), mass {self.ctl.model.mass:.3f} kg from Pinocchio")

    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    # ---- inputs ---------------------------------------------------------------------
    def _on_parameters(self, changes: dict) -> str | None:
        limits = {k: v for k, v in changes.items() if k in LIMITS}
        if limits:
            try:
                self.runner.configure(replace(self.runner.limits, **limits))
            except ValueError as exc:
                return f"parameter(s) {', '.join(sorted(limits))} refused: {exc}"
        if "gait" in changes:
            self.runner.request_gait(changes["gait"])
        self.p.update((k, v) for k, v in changes.items() if k in LIMITS + ("status_rate",))
        return None

    def _on_gait_command(self, msg: String) -> None:
        try:
            self.runner.request_gait(msg.data[:100])
        except ValueError as exc:
            self.refusals.refuse(topics.GAIT_COMMAND, str(exc))

    def _on_body_reference(self, raw: bytes) -> None:
        try:
            reference = cdr.decode_base_reference(raw)
        except ValueError as exc:
            self.runner.count_rejected()
            self.refusals.refuse(topics.BODY_REFERENCE, str(exc))
            return
        try:
            self.runner.set_body_reference(reference, self._now())
        except ValueError as exc:
            self.refusals.refuse(topics.BODY_REFERENCE, str(exc))

    def _on_cmd_vel(self, msg: Twist) -> None:
        raw = [msg.linear.x, msg.linear.y, msg.angular.z]
        try:
            check_numbers(msg)
            clamped = self.runner.set_cmd_vel(*raw, self._now())
        except ValueError as exc:
            self.refusals.refuse(topics.CMD_VEL, str(exc))
            return
        if clamped:
            self.get_logger().warning(f"/cmd_vel {raw} clamped to {list(self.runner.cmd_vel)}",
                                      throttle_duration_sec=1.0)

    # ---- the update -----------------------------------------------------------------
    def _on_state(self, state) -> None:
        if self.runner.due(state.t):
            self.loop_solve(state)
        elif self._is_last_tick(state.t):
            # the same tick again: the bridge re-announces its state while it waits (to start, or
            # for this update), so a node that matched /mpc/solution after it went out gets it now
            # (without it a WBC started later than the NMPC waited at t = 0 for ever)
            self.pub_solution.publish(self._last_solution[1])
            self.counters_resent += 1

    def _is_last_tick(self, t: float) -> bool:
        return self._last_solution is not None and t == self._last_solution[0]

    def _wanted(self, t: float) -> bool:
        """The ticks worth deserializing: a due update, or the last one's tick again (re-sent)."""
        return self.runner.due(t) or self._is_last_tick(t)

    def loop_due(self, t: float) -> bool:
        return self.runner.due(t)

    def loop_solve(self, state):
        """One update from the loop's state; published for the outside; returns the MpcOutput."""
        update = self.runner.update(state)
        for event in update.events:
            self._log(event)
        try:
            msg = ros_codec.mpc_solution_bytes(update.output, update.next_update)     # CDR, no message objects
        except ValueError as exc:
            # out of the ranges a reader takes (a rollout from a fallen robot's state, say): not
            # passed on; the consumers' last good output goes stale and their safe stand takes over
            self.withheld += 1
            self.withheld_reason = f"t = {state.t:.3f} s: {exc}"
            self.get_logger().error(f"MPC update withheld: {self.withheld_reason}", throttle_duration_sec=1.0)
            self.publish_status(state.t)
            return self._last_output
        self._last_solution = (state.t, msg)
        self._last_output, self.withheld_reason = update.output, ""
        self.pub_solution.publish(msg)
        self.pub_path.publish(ros_codec.predicted_path(update.output))
        if state.t >= self._next_status:
            self._next_status = state.t + 1.0 / self.p["status_rate"]
            self.publish_status(state.t)
        return update.output

    def _log(self, event) -> None:
        """One call site per kind: rclpy fixes a site's severity and filters at its first call."""
        log, text = self.get_logger(), event.text
        if event.level == "info":
            log.info(text)
        elif event.level == "warning":
            log.warning(text)
        elif event.throttle_s > 0.0:
            log.error(text, throttle_duration_sec=event.throttle_s)
        else:
            log.error(text)

    def publish_status(self, t: float) -> None:
        r = self.runner
        withheld = bool(self.withheld_reason)     # the last update was withheld
        message = f"last update withheld ({self.withheld_reason})" if withheld else r.last_status
        self.pub_status.publish(ros_codec.status(t, "centroidal_nmpc", "OK" if r.ok and not withheld else "WARN",
                                                 message, {**r.status_values(), "resent_solutions": self.counters_resent,
                                                           "withheld_updates": self.withheld,
                                                           **self.refusals.status_values()}))


def main(args=None) -> int:
    return run_node(CentroidalNmpcNode, "centroidal_nmpc_node", args)


if __name__ == "__main__":
    sys.exit(main())
