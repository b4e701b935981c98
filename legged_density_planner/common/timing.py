"""Wall-time statistics of a node's update loop, as the summaries and statuses report them."""

from __future__ import annotations

from collections import deque

import numpy as np


class UpdateTimer:
    """The last ``window`` update durations (ms): median, p95, p99 and max; the total over all
    updates (``total_s``, ``count``: a stage's computation per simulated second); and, given
    the stage's ``period_ms``, the overruns (updates that took longer than the period)."""

    def __init__(self, window: int = 5000, period_ms: float | None = None):
        self.samples_ms: deque = deque(maxlen=window)
        self.total_s = 0.0
        self.count = 0
        self.period_ms = period_ms
        self.overruns = 0

    def add(self, ms: float) -> None:
        self.samples_ms.append(float(ms))
        self.total_s += ms * 1e-3
        self.count += 1
        if self.period_ms is not None and ms > self.period_ms:
            self.overruns += 1

    def summary(self) -> dict:
        if not self.samples_ms:
            return {"median": None, "p95": None, "p99": None, "max": None}
        a = np.asarray(self.samples_ms)
        p95, p99 = np.percentile(a, (95, 99))
        return {"median": float(np.median(a)), "p95": float(p95), "p99": float(p99), "max": float(a.max())}

    def status_values(self, prefix: str = "update_ms_") -> dict:
        """{update_ms_median: '1.234', ...} for a DiagnosticStatus ('' before the first update)."""
        values = {f"{prefix}{k}": ("" if v is None else f"{v:.3f}") for k, v in self.summary().items()}
        values[f"{prefix}total"] = f"{self.total_s * 1e3:.1f}"
        if self.period_ms is not None:
            values[f"{prefix}period"] = f"{self.period_ms:g}"
            values["update_overruns"] = self.overruns
        return values
