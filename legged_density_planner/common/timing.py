"""Wall-time statistics of a node's update loop, as the summaries and statuses report them."""

from __future__ import annotations

from collections import deque

import numpy as np


class UpdateTimer:
    """The last ``window`` update durations (ms): median, p95 and max."""

    def __init__(self, window: int = 5000):
        self.samples_ms: deque = deque(maxlen=window)

    def add(self, ms: float) -> None:
        self.samples_ms.append(float(ms))

    def summary(self) -> dict:
        if not self.samples_ms:
            return {"median": None, "p95": None, "max": None}
        a = np.asarray(self.samples_ms)
        return {"median": float(np.median(a)), "p95": float(np.percentile(a, 95)), "max": float(a.max())}

    def status_values(self, prefix: str = "update_ms_") -> dict:
        """{update_ms_median: '1.234', ...} for a DiagnosticStatus ('' before the first update)."""
        return {f"{prefix}{k}": ("" if v is None else f"{v:.3f}") for k, v in self.summary().items()}
