"""Deciding, in bounded time, that the robot will not reach the goal (no rclpy).

The replanning loop plans the whole path from the robot's pose every cycle. Two
watches turn "standing somewhere that is not the goal" into a stop with a reason:

* critical point: the full path ends at a point where the flow vanishes that is not
  the goal (:class:`~legged_density_planner.planning.planner.PlanStatus` SADDLE,
  LOCAL_MAXIMUM or STALLED) and the robot has been within ``critical_point_radius``
  of that end point for ``critical_point_dwell`` seconds. The dwell lets a robot that
  merely passes near a saddle (it is unstable: the robot's own motion takes it off
  the line into the saddle) go on; a robot held there for the dwell stops with the
  status' name (``saddle``, ``local_maximum``, ``stalled``);
* progress: the best distance to the goal has not improved by ``progress_distance``
  for ``progress_timeout`` seconds while the robot is farther than ``arrival_radius``
  from the goal: ``no_progress``. Along the paper's flow rho increases, so outside the
  rings the distance to the goal falls at the flow's speed; this watch bounds the time
  to a stop whatever else goes wrong (a robot that cannot follow its plan, say). Where
  the plan first leads away from the goal (an escape from a merged disc, see
  :mod:`~legged_density_planner.planning.escape`) the caller passes the plan's length
  as the distance instead.

Times are those of the caller's clock (sim time in the node). A clock that goes back
resets both watches.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from legged_density_planner.common.validation import check_nonnegative_fields, check_positive_fields

#: PlanStatus values (strings) that end a path at a critical point of rho other than the goal.
CRITICAL_ENDS = ("saddle", "local_maximum", "stalled")


@dataclass(frozen=True)
class WatchSettings:
    """When a replanning loop gives up (see the module docstring)."""

    critical_point_radius: float = 0.3   # m: the robot is "at" the path's critical end point
    critical_point_dwell: float = 1.0    # s at it before stopping
    progress_timeout: float = 20.0       # s without progress before stopping (0: off)
    progress_distance: float = 0.2       # m: what counts as progress towards the goal
    arrival_radius: float = 0.3          # m: nearer the goal than this, no progress is needed

    def __post_init__(self) -> None:
        check_positive_fields(self, ("critical_point_radius", "progress_distance", "arrival_radius"))
        check_nonnegative_fields(self, ("critical_point_dwell", "progress_timeout"))


@dataclass(frozen=True)
class Stop:
    """Why the loop stopped: ``reason`` (a stop_reason word) and a sentence."""

    reason: str
    message: str


class ProgressWatch:
    """The two watches' state; :meth:`update` once per replanning cycle."""

    def __init__(self, settings: WatchSettings | None = None):
        self.settings = WatchSettings() if settings is None else settings
        if not isinstance(self.settings, WatchSettings):
            raise ValueError(f"settings must be WatchSettings, got {self.settings!r}")
        self.reset()

    def reset(self) -> None:
        self._last_t = -math.inf
        self._near_since: float | None = None
        self._best: float | None = None
        self._best_t = 0.0

    def update(self, t: float, pose, goal, end_reason: str, end_point, end_message: str = "",
               distance: float | None = None) -> Stop | None:
        """One cycle at time ``t``: the robot at ``pose``, the full path from it ending at
        ``end_point`` for ``end_reason`` (a PlanStatus value). ``distance``: the progress
        measure if not the straight distance to the goal (the plan's length where the plan
        first leads away from the goal). Returns a :class:`Stop` or None."""
        s = self.settings
        if t < self._last_t:
            self.reset()
        self._last_t = t
        dist_goal = math.hypot(pose[0] - goal[0], pose[1] - goal[1])
        if distance is not None:
            dist_goal = max(dist_goal, float(distance))
        if end_reason in CRITICAL_ENDS:
            gap = math.hypot(pose[0] - end_point[0], pose[1] - end_point[1])
            if gap <= s.critical_point_radius:
                if self._near_since is None:
                    self._near_since = t
                if t - self._near_since >= s.critical_point_dwell:
                    return Stop(end_reason,
                                f"{end_reason.replace('_', ' ')}: the robot at ({pose[0]:.3f}, {pose[1]:.3f}) "
                                f"has been within {s.critical_point_radius:g} m of the end of its path "
                                f"for {t - self._near_since:.2f} s, {dist_goal:.3f} m from the goal "
                                f"({end_message})")
            else:
                self._near_since = None
        else:
            self._near_since = None
        if dist_goal <= s.arrival_radius or self._best is None or dist_goal < self._best - s.progress_distance:
            self._best, self._best_t = dist_goal, t
        elif s.progress_timeout > 0.0 and t - self._best_t >= s.progress_timeout:
            return Stop("no_progress",
                        f"no progress: the distance to the goal ({dist_goal:.3f} m) has not fallen by "
                        f"{s.progress_distance:g} m below {self._best:.3f} m in {t - self._best_t:.2f} s "
                        f"(progress_timeout {s.progress_timeout:g} s)")
        return None
