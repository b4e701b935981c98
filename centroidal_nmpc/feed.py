"""The NMPC fed by the control loop at its own rate (no rclpy): two :class:`MpcFeed` s.

:class:`InlineMpcFeed` solves in the loop's thread at the tick the update is due, so a
lockstep run is repeatable. :class:`ThreadedMpcFeed` solves in a worker thread: the loop
hands over the state and goes on at its rate with the newest output, as legged_control
and quadruped_ros2_control run their MPC beside the ros2_control update.
"""

from __future__ import annotations

import threading
from typing import Callable

from legged_density_planner.common.interfaces import MpcOutput, RobotState

Due = Callable[[float], bool]
Solve = Callable[[RobotState], MpcOutput]


class InlineMpcFeed:
    """The update solved at once, in the caller's thread."""

    def __init__(self, due: Due, solve: Solve):
        self._due, self._solve = due, solve
        self._latest: MpcOutput | None = None

    def due(self, t: float) -> bool:
        return self._due(t)

    def submit(self, state: RobotState) -> None:
        self._latest = self._solve(state)

    def ready(self, t: float) -> bool:
        return self._latest is not None and not self._due(t)

    def latest(self) -> MpcOutput | None:
        return self._latest


class ThreadedMpcFeed:
    """The update solved by a worker thread; the newest submitted state wins.

    While an update is being solved no other is due, so the MPC runs at most at its
    rate and never queues up. ``on_output`` (publishing, say) runs in the worker thread.
    """

    def __init__(self, due: Due, solve: Solve, on_output: Callable[[MpcOutput], None] | None = None,
                 name: str = "nmpc"):
        self._due, self._solve, self._on_output = due, solve, on_output
        self._latest: MpcOutput | None = None
        self._pending: RobotState | None = None
        self._busy = False
        self._stop = False
        self.error: BaseException | None = None
        self._cv = threading.Condition()
        self._thread = threading.Thread(target=self._work, name=name, daemon=True)
        self._thread.start()

    def due(self, t: float) -> bool:
        self._raise_error()
        with self._cv:
            return not self._busy and self._pending is None and self._due(t)

    def _raise_error(self) -> None:
        """A solve that raised is the loop's error, as it is with the inline feed (an NMPC
        whose worker died had left the robot in the WBC's safe stand without a word)."""
        if self.error is not None:
            raise RuntimeError(f"the NMPC worker thread failed: {self.error!r}") from self.error

    def submit(self, state: RobotState) -> None:
        with self._cv:
            self._pending = state
            self._cv.notify()

    def ready(self, t: float) -> bool:
        return self._latest is not None

    def latest(self) -> MpcOutput | None:
        self._raise_error()
        return self._latest

    def wait_idle(self, timeout: float | None = None) -> bool:
        """Block until no update is pending or being solved (tests, shutdown)."""
        with self._cv:
            return self._cv.wait_for(lambda: not self._busy and self._pending is None, timeout)

    def close(self) -> None:
        with self._cv:
            self._stop = True
            self._cv.notify_all()
        self._thread.join(timeout=5.0)

    def _work(self) -> None:
        while True:
            with self._cv:
                self._cv.wait_for(lambda: self._stop or self._pending is not None)
                if self._stop:
                    return
                state, self._pending, self._busy = self._pending, None, True
            try:
                out = self._solve(state)
                self._latest = out
                if self._on_output is not None:
                    self._on_output(out)
            except BaseException as exc:   # raised in the loop's thread at its next due() or latest()
                self.error = exc
                return
            finally:
                with self._cv:
                    self._busy = False
                    self._cv.notify_all()
