"""Hostile messages made from a good one, field by field (for test_hostile_inputs).

:func:`variants` walks a ROS message's fields by their rosidl types and returns
``(case, message)`` pairs, each the good message with one thing broken: a number set to
NaN, inf or 1e300; a sequence one element short, one long or empty (in every dimension of a
table: the rows of a trajectory and each row's values); a joint name unknown or repeated;
a frame id wrong; the stamp far in the past or the future; the whole message empty; a
sequence blown up to ``oversize`` elements. :func:`bad_numbers` finds what must never be
published downstream: a number that is not finite or larger than ``limit`` in magnitude.
"""

from __future__ import annotations

import functools
import math
import re

import numpy as np
from rclpy.serialization import deserialize_message, serialize_message

FLOAT_TYPES = ("double", "float")
BAD_FLOATS = (("nan", math.nan), ("inf", math.inf), ("1e300", 1e300))
NAME_FIELDS = ("name", "joint_names")
OVERSIZE = 100_000
PAST_S, FUTURE_S = 100.0, 1e6      # s before / after the rig's sim time
STAMP_OFFSETS = {"stamp far in the past": -PAST_S, "stamp far in the future": FUTURE_S,
                 "stamped 0.5 s ago (past command_timeout)": -0.5, "stamped 1.2 s ago": -1.2}   # case -> stamp minus now at injection


def copy(msg):
    return deserialize_message(serialize_message(msg), type(msg))


def _get(msg, path):
    for step in path:
        msg = msg[step] if isinstance(step, int) else getattr(msg, step)
    return msg


def _set(msg, path, value):
    parent = _get(msg, path[:-1])
    step = path[-1]
    if isinstance(step, int):
        parent[step] = value
    else:
        setattr(parent, step, value)


def _label(path) -> str:
    return "".join(f"[{s}]" if isinstance(s, int) else f".{s}" for s in path).lstrip(".")


@functools.lru_cache(maxsize=None)
def _element_type(type_str: str) -> str:
    m = re.match(r"sequence<([^,>]+)(,\s*\d+)?>$", type_str) or re.match(r"([^\[]+)\[\d+\]$", type_str)
    return m.group(1) if m else type_str


def _is_sequence(type_str: str) -> bool:
    return type_str.startswith("sequence<")


def _is_array(type_str: str) -> bool:
    return type_str.endswith("]") and not _is_sequence(type_str)


def _walk(msg, path=()):
    """(path, type string, value) of every field below ``msg``; sequences of messages are
    entered at their middle element."""
    for name, type_str in msg.get_fields_and_field_types().items():
        value = getattr(msg, name)
        p = path + (name,)
        yield p, type_str, value
        elem = _element_type(type_str)
        if "/" in elem:
            if _is_sequence(type_str) or _is_array(type_str):
                if len(value):
                    i = len(value) // 2
                    yield from _walk(value[i], p + (i,))
            else:
                yield from _walk(value, p)


def variants(good, now: float, *, oversize: int = OVERSIZE, skip=()):
    """The hostile versions of ``good`` (see the module docstring); ``skip``: labels of fields
    left alone (e.g. a field the message carries only by its type)."""
    out = []

    def add(case, mutate):
        m = copy(good)
        mutate(m)
        out.append((case, m))

    for path, type_str, value in _walk(good):
        label = _label(path)
        if any(label.startswith(s) for s in skip) or label.endswith(("stamp.sec", "stamp.nanosec")):
            continue
        elem = _element_type(type_str)
        if elem in FLOAT_TYPES:
            seq = _is_sequence(type_str) or _is_array(type_str)
            if seq and not len(value):
                continue
            target = path + ((len(value) // 2,) if seq else ())
            for name, bad in BAD_FLOATS:
                add(f"{_label(target)} = {name}", lambda m, t=target, b=bad: _set(m, t, b))
        if _is_sequence(type_str) and len(value):
            add(f"{label}: one short", lambda m, p=path: _set(m, p, list(_get(m, p))[:-1]))
            add(f"{label}: one long", lambda m, p=path: _set(m, p, list(_get(m, p)) + [list(_get(m, p))[-1]]))
            add(f"{label}: empty", lambda m, p=path: _set(m, p, []))
            add(f"{label}: {oversize} elements",
                lambda m, p=path: _set(m, p, (list(_get(m, p)) * (oversize // len(_get(m, p)) + 1))[:oversize]))
        if path[-1] in NAME_FIELDS and elem == "string" and _is_sequence(type_str) and len(value):
            add(f"{label}: unknown name", lambda m, p=path: _set(m, p + (0,), "not_a_joint"))
            if len(value) >= 2:
                add(f"{label}: duplicated name", lambda m, p=path: _set(m, p + (1,), _get(m, p)[0]))
        if label == "header.frame_id" or label == "child_frame_id":
            add(f"{label} = 'elsewhere'", lambda m, p=path: _set(m, p, "elsewhere"))
        if label == "data" and type_str == "string":
            add("data = 'bogus'", lambda m: setattr(m, "data", "bogus"))
            add(f"data: {oversize} characters", lambda m: setattr(m, "data", "x" * oversize))
        if label == "header.stamp":
            past, future = max(now - PAST_S, 0.0), now + FUTURE_S
            add("stamp far in the past", lambda m, t=past: _stamp(m, t))
            add("stamp far in the future", lambda m, t=future: _stamp(m, t))
    out.append(("empty message", type(good)()))
    return out


def restamp(case: str, msg, now: float):
    """``msg`` stamped for injection at ``now`` (the stamp cases keep their offset from now)."""
    if hasattr(msg, "header"):
        offset = STAMP_OFFSETS.get(case, 0.0)
        _stamp(msg, max(now + offset, 0.0))
    return msg


def _stamp(msg, seconds: float) -> None:
    msg.header.stamp.sec = int(seconds)
    msg.header.stamp.nanosec = int(round((seconds - int(seconds)) * 1e9)) % 1_000_000_000


@functools.lru_cache(maxsize=None)
def _fields(msg_type) -> tuple:
    """(name, element type, is a sequence or array, is a message) of each field of a message type."""
    out = []
    for name, type_str in msg_type.get_fields_and_field_types().items():
        elem = _element_type(type_str)
        out.append((name, elem, _is_sequence(type_str) or _is_array(type_str), "/" in elem))
    return tuple(out)


def bad_numbers(msg, limit: float, prefix: str = "") -> list[str]:
    """Labels of the numbers in ``msg`` that are not finite or exceed ``limit`` in magnitude
    (a nav_msgs/Path's poses are read as one array)."""
    if type(msg).__name__ == "Path" and msg.poses:
        p = np.array([[q.pose.position.x, q.pose.position.y, q.pose.position.z, q.pose.orientation.x,
                       q.pose.orientation.y, q.pose.orientation.z, q.pose.orientation.w] for q in msg.poses])
        wrong = ~np.isfinite(p) | (np.abs(np.nan_to_num(p)) > limit)
        return [f"{prefix}poses = {p[wrong][:3].tolist()}"] if wrong.any() else []
    bad = []
    for name, elem, many, nested in _fields(type(msg)):
        value, label = getattr(msg, name), prefix + name
        if elem in FLOAT_TYPES:
            arr = np.asarray(value, dtype=float).ravel()
            wrong = ~np.isfinite(arr) | (np.abs(np.where(np.isfinite(arr), arr, 0.0)) > limit)
            if wrong.any():
                bad.append(f"{label} = {arr[wrong][:3].tolist()}")
        elif nested:
            for i, item in enumerate(value if many else [value]):
                bad += bad_numbers(item, limit, f"{label}[{i}]." if many else f"{label}.")
    return bad
