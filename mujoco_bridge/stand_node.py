"""stand_node: a joint-space stand controller for the bridge (lockstep echo of /joint_states).

Answers every /joint_states with the SRDF stance, the static gravity-compensation
torques from Pinocchio as tau_ff, and latched PD gains on /joint_gains. It is the
simplest controller that closes the loop, used by the stand demo and the tests.
"""

from __future__ import annotations

import sys

from sensor_msgs.msg import JointState

from legged_density_planner.common import robot
from legged_density_planner.ros import codec as ros_codec, params, topics
from legged_density_planner.ros.inputs import InputRefusals, check_frame, check_numbers, check_stamp
from legged_density_planner.ros.node import StackNode
from legged_density_planner.ros.spin import run_node
from legged_density_planner.ros.qos import LATCHED, RELIABLE
from mujoco_bridge.stand import StandController


class StandNode(StackNode):
    """``corrupt(t)`` may return an extra (bad) message to send before the good one at tick t;
    ``silent_after`` stops answering from that sim time on (both for fault-injection tests)."""

    def __init__(self, kp=40.0, kd=1.0, feedforward=True, corrupt=None, silent_after=None, **kwargs):
        kwargs.setdefault("node_name", "stand_controller")
        super().__init__(**params.sim_time_by_default(kwargs))
        self.stand = StandController(kp, kd, feedforward).command
        self.corrupt = corrupt
        self.silent_after = silent_after
        self.sent = 0
        self.last_stamp = -1.0
        self.refusals = InputRefusals(self)
        self.pub = self.create_publisher(JointState, topics.JOINT_COMMAND, RELIABLE)
        self.pub_gains = self.create_publisher(JointState, topics.JOINT_GAINS, LATCHED)
        self.pub_gains.publish(ros_codec.joint_gains(self.stand.kp, self.stand.kd))
        self.create_subscription(JointState, topics.JOINT_STATES, self._on_state, RELIABLE)

    def _on_state(self, msg: JointState) -> None:
        """Answer a joint state with the stand, stamped like it; a state that is not one of
        the Go1's (names, lengths, numbers, ranges, frame), is stamped outside the state window
        of the (sim) clock, or is not newer than the last one answered is refused (counted and logged: this node has no status topic)."""
        t = ros_codec.from_time(msg.header.stamp)
        try:
            check_numbers(msg, max_sequence=robot.NUM_JOINTS)
            check_frame("header.frame_id", msg.header.frame_id, ros_codec.STATE_FRAMES[topics.JOINT_STATES][0])
            q, dq, _ = ros_codec.joint_arrays(msg)
            ros_codec.check_joint_ranges(q, dq)
            check_stamp("header.stamp", t, self.get_clock().now().nanoseconds * 1e-9, ros_codec.STATE_MAX_AGE,
                        ros_codec.STATE_MAX_AHEAD)
            if t <= self.last_stamp:
                raise ValueError(f"header.stamp {t:.6f} s is not after the last state answered ({self.last_stamp:.6f} s)")
        except ValueError as exc:
            self.refusals.refuse(topics.JOINT_STATES, str(exc))
            return
        if self.silent_after is not None and t >= self.silent_after:
            return
        self.last_stamp = t
        extra = self.corrupt(t) if self.corrupt is not None else None
        if extra is not None:
            self.pub.publish(extra)
        self.pub.publish(ros_codec.joint_command(t, self.stand.q, self.stand.qd, self.stand.tau))
        self.sent += 1


def main(args=None) -> int:
    return run_node(StandNode, "stand_node", args)


if __name__ == "__main__":
    sys.exit(main())
