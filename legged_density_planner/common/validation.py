"""Checks of plain values shared by every stage: a ValueError names the field and the value.

Each check returns the value as a float (or int) when it passes and raises
``ValueError("<name> must ..., got <value!r>")`` when it does not. A number is a
real number: an int, a float or a numpy scalar, never a bool. "Finite" also
bounds the magnitude by :data:`MAX_ABS_COORDINATE` (squares stay finite).
"""

from __future__ import annotations

import math

import numpy as np

MAX_ABS_COORDINATE = 1e100   # m: the largest |coordinate| or length any stage accepts

_REAL_TYPES = (int, float, np.integer, np.floating)


def real_number(name: str, value) -> float:
    """``value`` as a float (nan and inf included); refuses bools and non-numbers."""
    if isinstance(value, bool) or not isinstance(value, _REAL_TYPES):
        raise ValueError(f"{name} must be a real number, got {value!r}")
    return float(value)


def finite_number(name: str, value) -> float:
    """A real number x with |x| <= MAX_ABS_COORDINATE."""
    x = real_number(name, value)
    if not math.isfinite(x):
        raise ValueError(f"{name} must be finite, got {value!r}")
    if abs(x) > MAX_ABS_COORDINATE:
        raise ValueError(f"{name} must satisfy |{name}| <= {MAX_ABS_COORDINATE:g}, got {value!r}")
    return x


def positive_number(name: str, value, *, allow_inf: bool = False) -> float:
    """A finite number x > 0 (``allow_inf``: +inf too, e.g. a limit that is switched off)."""
    x = real_number(name, value)
    if allow_inf and x == math.inf:
        return x
    if not x > 0.0:                       # also nan
        raise ValueError(f"{name} must be > 0, got {value!r}")
    return finite_number(name, value)


def nonnegative_number(name: str, value) -> float:
    """A finite number x >= 0."""
    x = real_number(name, value)
    if not x >= 0.0:                      # also nan
        raise ValueError(f"{name} must be >= 0, got {value!r}")
    return finite_number(name, value)


def number_in_range(name: str, value, low: float, high: float, *,
                    open_low: bool = False, open_high: bool = False) -> float:
    """A real number in [low, high]; ``open_low`` / ``open_high`` exclude that end."""
    x = real_number(name, value)
    above = low < x if open_low else low <= x
    below = x < high if open_high else x <= high
    if not (above and below):             # also nan
        interval = f"{'(' if open_low else '['}{low}, {high}{')' if open_high else ']'}"
        raise ValueError(f"{name} must be in {interval}, got {value!r}")
    return x


def finite_vector3(name: str, value) -> np.ndarray:
    """``value`` as a float array of 3 finite numbers (ValueError naming ``name`` otherwise)."""
    arr = np.asarray(value, dtype=float).ravel()
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be 3 finite numbers, got {np.asarray(value).tolist()}")
    return arr


def integer_at_least(name: str, value, minimum: int) -> int:
    """An integer (int or numpy integer, not bool) >= ``minimum``."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def check_positive_fields(obj, names, *, prefix: str = "", allow_inf=()) -> None:
    """Every attribute in ``names`` of ``obj`` is a finite number > 0 (those in ``allow_inf``
    may be +inf); the error names ``prefix + name``."""
    for name in names:
        positive_number(prefix + name, getattr(obj, name), allow_inf=name in allow_inf)


def check_nonnegative_fields(obj, names, *, prefix: str = "") -> None:
    """Every attribute in ``names`` of ``obj`` is a finite number >= 0."""
    for name in names:
        nonnegative_number(prefix + name, getattr(obj, name))


def point2(name: str, value) -> tuple[float, float]:
    """A pair of finite numbers (x, y)."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a pair of numbers (x, y), got {value!r}") from exc
    if arr.shape != (2,):
        raise ValueError(f"{name} must have shape (2,), got shape {arr.shape} ({value!r})")
    return (finite_number(f"{name}[0]", float(arr[0])), finite_number(f"{name}[1]", float(arr[1])))


def number_from_text(text: str):
    """``text`` as an int, else a float, else the text itself (command-line and CSV values)."""
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text
