"""What every node does with an input message it refuses, and the checks all inputs share.

A node keeps one :class:`InputRefusals`: ``refuse(topic, reason)`` counts the message
(per topic and in all), keeps the reason, logs it (at most once a second) and asks the
node for a status message (at most ``status_interval`` wall seconds apart, so a flood of
bad messages cannot flood the status topic). The node puts :meth:`status_values` into its
status: ``refused_inputs`` (all), ``refused_<topic>`` (per topic) and ``last_refused``
("<topic>: <reason>").

The checks raise ValueError naming the field and the value: :func:`check_numbers` (every
number of a message finite and within a bound, sequences no longer than a bound: one
walk of the message by its rosidl field types, arrays checked by numpy) and
:func:`check_stamp` (a stamp neither older than ``max_age`` nor ahead of ``now`` by more
than ``max_ahead``).
"""

from __future__ import annotations

import functools
import math
import time
from typing import Callable

import numpy as np

from legged_density_planner.common.validation import MAX_ABS_COORDINATE

MAX_SEQUENCE = 10_000      # elements of any one sequence of an input message (a path is refused above)
_FLOATS = ("double", "float")


class InputRefusals:
    """Counts and reasons of the input messages a node refused (see the module docstring)."""

    def __init__(self, node, publish_status: Callable[[], None] | None = None, status_interval: float = 0.2):
        self._node = node
        self._publish = publish_status
        self._interval = float(status_interval)
        self._last_publish = -math.inf
        self.by_topic: dict[str, int] = {}
        self.total = 0
        self.last = ""

    def count(self, topic: str) -> int:
        return self.by_topic.get(topic, 0)

    def refuse(self, topic: str, reason: str) -> None:
        """Count a refused message on ``topic``, log it and report it on the status topic."""
        self.total += 1
        self.by_topic[topic] = self.by_topic.get(topic, 0) + 1
        self.last = f"{self._full_name(topic)}: {reason}"
        self._node.get_logger().error(f"input refused, last good state kept: {self.last}",
                                      throttle_duration_sec=1.0)
        now = time.monotonic()
        if self._publish is not None and now - self._last_publish >= self._interval:
            self._last_publish = now
            self._publish()

    def _full_name(self, topic: str) -> str:
        """The topic as the node resolves it (its namespace applied), for the log and the status."""
        try:
            return self._node.resolve_topic_name(topic)
        except Exception:   # noqa: BLE001 - a name rclpy cannot resolve is reported as given
            return topic

    def status_values(self) -> dict:
        values = {"refused_inputs": self.total, "last_refused": self.last}
        values.update({f"refused_{t.strip('/').replace('/', '_')}": n for t, n in sorted(self.by_topic.items())})
        return values


@functools.lru_cache(maxsize=None)
def _fields(msg_type) -> tuple:
    """(name, is a float, is a sequence or array, is a message) of each field of a message type."""
    out = []
    for name, type_str in msg_type.get_fields_and_field_types().items():
        many = type_str.startswith("sequence<") or type_str.endswith("]")
        elem = type_str[len("sequence<"):].split(",")[0].rstrip(">") if type_str.startswith("sequence<") \
            else type_str.split("[")[0]
        out.append((name, elem in _FLOATS, many, "/" in elem))
    return tuple(out)


def first_out_of_range(values, limit: float = MAX_ABS_COORDINATE) -> int | None:
    """The flat index of the first element of ``values`` that is not finite or exceeds ``limit``
    in magnitude; None when all are fine."""
    arr = np.asarray(values, dtype=float).ravel()
    ok = np.isfinite(arr) & (np.abs(np.where(np.isfinite(arr), arr, 0.0)) <= limit)
    return None if ok.all() else int(np.flatnonzero(~ok)[0])


def check_numbers(msg, *, limit: float = MAX_ABS_COORDINATE, max_sequence: int = MAX_SEQUENCE,
                  prefix: str = "") -> None:
    """Every float of ``msg`` is finite with |x| <= ``limit`` and no sequence has more than
    ``max_sequence`` elements; ValueError names the first field that is not so."""
    for name, is_float, many, nested in _fields(type(msg)):
        value, label = getattr(msg, name), prefix + name
        if many and len(value) > max_sequence:
            raise ValueError(f"{label} has {len(value)} elements, more than {max_sequence}")
        if is_float and not many:
            if not (math.isfinite(value) and abs(value) <= limit):
                raise ValueError(f"{label} must be finite with |x| <= {limit:g}, got {float(value)!r}")
        elif is_float:
            i = first_out_of_range(value, limit)
            if i is not None:
                raise ValueError(f"{label}[{i}] must be finite with |x| <= {limit:g}, "
                                 f"got {float(np.asarray(value, dtype=float).ravel()[i])!r}")
        elif nested:
            for i, item in enumerate(value if many else (value,)):
                check_numbers(item, limit=limit, max_sequence=max_sequence,
                              prefix=f"{label}[{i}]." if many else f"{label}.")


def check_stamp(label: str, stamp: float, now: float, max_age: float, max_ahead: float) -> None:
    """``stamp`` (s) within [now - max_age, now + max_ahead]; ValueError names it otherwise."""
    if stamp < now - max_age:
        raise ValueError(f"{label} {stamp:.6f} s is {now - stamp:.3f} s old (now {now:.6f} s; at most {max_age:g} s)")
    if stamp > now + max_ahead:
        raise ValueError(f"{label} {stamp:.6f} s is {stamp - now:.3f} s ahead of now ({now:.6f} s; at most "
                         f"{max_ahead:g} s)")


MAX_MPC_OFFSET = 1.0    # m between an MPC solution's first CoM and the robot's base


def check_solution_near(mpc, state) -> None:
    """An MPC solution (MpcOutput) whose first predicted CoM lies within MAX_MPC_OFFSET of the
    base of ``state`` (RobotState; None: nothing to compare with yet); ValueError otherwise."""
    if state is None:
        return
    offset = float(np.linalg.norm(np.asarray(mpc.states[0][:3]) - np.asarray(state.base_pos)))
    if not offset <= MAX_MPC_OFFSET:
        raise ValueError(f"MPC solution starts {offset:.3g} m from the robot (at most {MAX_MPC_OFFSET:g} m): "
                         f"CoM {np.asarray(mpc.states[0][:3]).tolist()}, base {np.asarray(state.base_pos).tolist()}")


def check_frame(label: str, frame: str, allowed) -> None:
    """``frame`` is one of ``allowed`` (no TF lookups here: data in another frame is refused)."""
    if frame not in allowed:
        raise ValueError(f"{label} {frame!r} must be one of {list(allowed)} (no TF lookup here)")
