"""The shared value checks: accept what the rule says, refuse the rest naming the field and the value."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest

from legged_density_planner.common.validation import (MAX_ABS_COORDINATE, check_nonnegative_fields,
                                                      check_positive_fields, finite_number,
                                                      integer_at_least, nonnegative_number,
                                                      number_in_range, point2, positive_number,
                                                      real_number)

NAN, INF = float("nan"), float("inf")


def _refused(check, value, *args, **kwargs) -> str:
    with pytest.raises(ValueError) as err:
        check("speed", value, *args, **kwargs)
    text = str(err.value)
    assert text.startswith("speed ") and text.endswith(f"got {value!r}"), text
    return text


def test_real_number_takes_ints_floats_and_numpy_scalars_only():
    for value in (3, 2.5, np.float32(1.5), np.int64(4), NAN, INF):
        x = real_number("speed", value)
        assert type(x) is float and (x == float(value) or math.isnan(x))
    for value in (True, "1", None, [1.0], np.array([1.0])):
        assert "real number" in _refused(real_number, value)


def test_finite_number():
    assert finite_number("speed", -MAX_ABS_COORDINATE) == -MAX_ABS_COORDINATE
    for value in (NAN, INF, -INF):
        assert "finite" in _refused(finite_number, value)
    assert "<=" in _refused(finite_number, 2 * MAX_ABS_COORDINATE)


def test_positive_and_nonnegative_numbers():
    assert positive_number("speed", 1e-300) == 1e-300 and positive_number("speed", 2) == 2.0
    for value in (0.0, -0.0, -1.0, NAN, -INF):
        _refused(positive_number, value)
    assert "finite" in _refused(positive_number, INF)
    assert positive_number("speed", INF, allow_inf=True) == INF
    _refused(positive_number, -INF, allow_inf=True)
    assert nonnegative_number("speed", 0.0) == 0.0 and nonnegative_number("speed", 3) == 3.0
    for value in (-1e-300, NAN, INF, True):
        _refused(nonnegative_number, value)


def test_number_in_range_with_closed_and_open_ends():
    assert number_in_range("speed", 0.0, 0.0, 1.0) == 0.0 and number_in_range("speed", 1, 0.0, 1.0) == 1.0
    assert _refused(number_in_range, 1.5, 0.0, 1.0) == "speed must be in [0.0, 1.0], got 1.5"
    assert _refused(number_in_range, 0.0, 0.0, 1.0, open_low=True) == "speed must be in (0.0, 1.0], got 0.0"
    assert _refused(number_in_range, 1.0, 0.0, 1.0, open_high=True) == "speed must be in [0.0, 1.0), got 1.0"
    assert number_in_range("speed", 0.5, 0.0, 1.0, open_low=True, open_high=True) == 0.5
    _refused(number_in_range, NAN, 0.0, 1.0)


def test_integer_at_least():
    assert integer_at_least("speed", 3, 1) == 3 and integer_at_least("speed", np.int32(1), 1) == 1
    for value in (0, 2.0, True, "3"):
        assert "integer >= 1" in _refused(integer_at_least, value, 1)


def test_field_checks_name_the_field_with_its_prefix():
    @dataclass
    class Limits:
        a: float = 1.0
        b: float = 0.0
        c: float = INF

    check_positive_fields(Limits(), ("a", "c"), allow_inf=("c",))
    check_nonnegative_fields(Limits(), ("a", "b"))
    with pytest.raises(ValueError, match=r"^limit b must be > 0, got 0\.0$"):
        check_positive_fields(Limits(), ("a", "b"), prefix="limit ")
    with pytest.raises(ValueError, match=r"^c must be finite, got inf$"):
        check_positive_fields(Limits(), ("c",))
    with pytest.raises(ValueError, match=r"^a must be >= 0, got -2\.0$"):
        check_nonnegative_fields(Limits(a=-2.0), ("a", "b"))


def test_point2():
    assert point2("goal", [1, 2.5]) == (1.0, 2.5)
    with pytest.raises(ValueError, match=r"goal\[1\] must be finite, got nan"):
        point2("goal", (0.0, NAN))
    with pytest.raises(ValueError, match=r"goal must have shape \(2,\)"):
        point2("goal", (0.0, 1.0, 2.0))
