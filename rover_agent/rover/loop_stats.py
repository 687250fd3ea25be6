"""Tick counters and sliding windows of tick durations and wake-up lateness."""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from typing import Any


def _quantile(ordered: list[float], q: float) -> float:
    """The q-quantile of sorted values, interpolated linearly between the two nearest
    (numpy's default ``percentile`` method)."""
    pos = q * (len(ordered) - 1)
    lo = int(pos)
    hi = min(lo + 1, len(ordered) - 1)
    return ordered[lo] + (ordered[hi] - ordered[lo]) * (pos - lo)


def percentiles_ms(q: deque[float]) -> dict[str, float | None]:
    """p50, p99 and max of a window of seconds, in milliseconds (None while empty).

    One sort of the window in plain Python: the status document asks for this on every
    build, and numpy's percentile on a 600-value window cost 20 times more."""
    if not q:
        return {"p50": None, "p99": None, "max": None}
    ordered = sorted(q)
    return {"p50": _quantile(ordered, 0.5) * 1e3, "p99": _quantile(ordered, 0.99) * 1e3, "max": ordered[-1] * 1e3}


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
