"""Tick counters and sliding windows of tick durations and wake-up lateness."""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np


def percentiles_ms(q: deque[float]) -> dict[str, float | None]:
    """p50, p99 and max of a window of seconds, in milliseconds (None while empty)."""
    if not q:
        return {"p50": None, "p99": None, "max": None}
    a = np.fromiter(q, dtype=np.float64) * 1e3
    return {"p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)), "max": float(a.max())}


@dataclass
class LoopStats:
    """Counters and a sliding window of tick durations and wake-up lateness, in seconds."""

    window: int = 600
    ticks: int = 0
    missed: int = 0
    errors: int = 0
    durations: deque[float] = field(default_factory=deque)
    jitters: deque[float] = field(default_factory=deque)

    def add(self, duration: float, jitter: float) -> None:
        self.ticks += 1
        for q, v in ((self.durations, duration), (self.jitters, jitter)):
            q.append(v)
            if len(q) > self.window:
                q.popleft()

    def summary(self) -> dict[str, Any]:
        return {
            "ticks": self.ticks,
            "missed": self.missed,
            "errors": self.errors,
            "duration_ms": percentiles_ms(self.durations),
            "jitter_ms": percentiles_ms(self.jitters),
        }
