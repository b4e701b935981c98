"""The MPC of another process as the control loop's :class:`MpcFeed`, over two topics.

At an update time the loop's state goes out on /odom, /joint_states and /foot_contacts
(the NMPC node joins them by stamp); the NMPC's /mpc/solution comes back with the time
of its next update. Only the update ticks need these messages: the feed says when.
"""

from __future__ import annotations

from typing import Callable

from trajectory_msgs.msg import JointTrajectory

from legged_density_planner.common.interfaces import MpcOutput, RobotState
from legged_density_planner.ros import codec as ros_codec, topics
from legged_density_planner.ros.qos import LATEST

EPS = 1e-9
MAX_RETRY_PERIOD = 0.1   # s of sim time: a solution's update period longer than this is not waited for


class TopicMpcFeed:
    """Submit = publish the tick's state; ready = a solution whose next update lies ahead."""

    def __init__(self, node, publish_state: Callable[[], None], retry_after: float, refusals,
                 robot_state: Callable[[], RobotState | None], now: Callable[[], float]):
        self._publish_state = publish_state
        self._retry_after = retry_after     # s of sim time, at least: re-send the state if no solution came
        self._latest: MpcOutput | None = None
        self._next_update: float | None = None
        self._sent_at: float | None = None
        self._refusals, self._robot_state, self._now = refusals, robot_state, now
        node.create_subscription(JointTrajectory, topics.MPC_SOLUTION, self._on_solution, LATEST, raw=True)

    def _on_solution(self, msg: bytes) -> None:
        """A solution, checked as the WBC node checks one (numbers, frame, layout and ranges,
        stamp, distance from the robot) straight from its CDR bytes (ros.cdr); a refused one is
        counted and the last good one kept."""
        try:
            out, next_update = ros_codec.checked_mpc_solution(msg, self._now(), ros_codec.STATE_MAX_AGE,
                                                              self._robot_state())
        except ValueError as exc:
            self._refusals.refuse(topics.MPC_SOLUTION, str(exc))
            return
        self._latest, self._next_update = out, next_update

    def due(self, t: float) -> bool:
        if self._next_update is not None and t < self._next_update - EPS:
            return False                      # the newest solution covers t
        sent_for_this_update = self._sent_at is not None and (
            self._next_update is None or self._sent_at >= self._next_update - EPS)
        if sent_for_this_update:              # waiting for its solution: send again only after a while
            return t >= self._sent_at + self.retry_period() - EPS
        return True

    def retry_period(self) -> float:
        """How long an unanswered state waits before it is sent again: the NMPC's update period
        (as its last solution gives it: the time from its state to its next update), at least
        ``retry_after``. In realtime the loop's clock runs on while the NMPC solves; re-sending
        at every control tick sent each update's state several times over, to an NMPC that skips
        them (not due) once it has solved. A state lost, or an NMPC restarted, waits one period
        (``MAX_RETRY_PERIOD`` at most)."""
        if self._latest is None or self._next_update is None:
            return self._retry_after
        return min(max(self._retry_after, self._next_update - self._latest.t0), MAX_RETRY_PERIOD)

    def submit(self, state: RobotState) -> None:
        self._sent_at = state.t
        self._publish_state()

    def ready(self, t: float) -> bool:
        return self._latest is not None and self._next_update is not None and t < self._next_update - EPS

    def latest(self) -> MpcOutput | None:
        return self._latest
