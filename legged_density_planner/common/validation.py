"""Checks of plain values shared by every stage: a ValueError names the field and the value."""

from __future__ import annotations

import math

import numpy as np

MAX_ABS_COORDINATE = 1e100   # m: the largest |coordinate| or length any stage accepts


def finite_number(name: str, value, *, allow_int: bool = True) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{name} must be a real number, got {value!r}")
    x = float(value)
    if not math.isfinite(x):
        raise ValueError(f"{name} must be finite, got {value!r}")
    if abs(x) > MAX_ABS_COORDINATE:
        raise ValueError(f"{name} must satisfy |{name}| <= {MAX_ABS_COORDINATE:g}, got {value!r}")
    return x


def point2(name: str, value) -> tuple[float, float]:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a pair of numbers (x, y), got {value!r}") from exc
    if arr.shape != (2,):
        raise ValueError(f"{name} must have shape (2,), got shape {arr.shape} ({value!r})")
    return (finite_number(f"{name}[0]", arr[0]), finite_number(f"{name}[1]", arr[1]))
