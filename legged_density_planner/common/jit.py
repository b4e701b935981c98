"""numba for the stack's hot mathematics (no rclpy): one decorator and its bookkeeping.

A kernel is a plain Python function over numpy arrays and floats, compiled by numba with
an explicit signature. The signature makes the compilation eager: it happens (or the
machine code is loaded from numba's on-disk cache, ``cache=True``) when the module that
defines the kernel is imported, that is when a node or the loop is built, never in a tick;
and a call with other types raises TypeError instead of compiling again. ``nogil``: a
kernel releases the GIL, so it runs beside another thread. ``error_model="numpy"``: a
division by zero gives inf or nan as numpy's does (the callers check finiteness), not an
exception.

Arrays are declared with layout "A" (any strides): Pinocchio hands out column-major
arrays, numpy row-major ones, and a kernel takes both without a copy.
"""

from __future__ import annotations

import numba
from numba import boolean, float64, int64, types  # noqa: F401  (re-exported for the kernels' signatures)

F1 = float64[:]
F2 = float64[:, :]
F3 = float64[:, :, :]
B1 = boolean[:]
# results are made inside a kernel, so they are row-major
F1C = float64[::1]
F2C = float64[:, ::1]


def kernel(signature):
    """The decorator of a hot kernel: eager (explicit signature), cached on disk, GIL released."""
    return numba.njit(signature, cache=True, nogil=True, error_model="numpy")


def helper(function):
    """A small function called from kernels (compiled with the kernel that calls it, inlined)."""
    return numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")(function)


def cache_counts(*kernels) -> tuple[int, int]:
    """(hits, misses) of numba's on-disk cache for these kernels in this process: a miss is a
    compilation, a hit machine code loaded from the cache."""
    hits = sum(sum(k.stats.cache_hits.values()) for k in kernels)
    misses = sum(sum(k.stats.cache_misses.values()) for k in kernels)
    return hits, misses
