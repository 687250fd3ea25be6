"""Control ticks of a live daemon, read from its own Prometheus metrics.

The daemon's tick histogram (``rover_control_tick_duration_seconds``) and its missed-tick
counter in ``/metrics`` are cumulative, so the difference of two scrapes is exactly the ticks
between them. ``Phases`` scrapes at the edges of each block and adds the block to its phase
("idle", "load", an attack), so phases alternated on one daemon share one stretch of time
and other work on the machine falls on all of them alike. The daemon's own status summary
cannot say this: it is a 60 s sliding window, not a 3 s block.
"""

from __future__ import annotations

import time
from collections import Counter, defaultdict
from collections.abc import Callable
from dataclasses import dataclass, field


@dataclass
class TickWindow:
    """Control ticks between two scrapes of ``/metrics``: histogram buckets (upper bound in
    seconds -> cumulative count), tick count, summed duration and missed ticks."""

    buckets: Counter[float] = field(default_factory=Counter)
    count: int = 0
    total_s: float = 0.0
    missed: int = 0

    def __add__(self, other: TickWindow) -> TickWindow:
        return TickWindow(self.buckets + other.buckets, self.count + other.count, self.total_s + other.total_s,
                          self.missed + other.missed)

    def __sub__(self, other: TickWindow) -> TickWindow:
        b = Counter({le: n - other.buckets.get(le, 0) for le, n in self.buckets.items()})
        return TickWindow(b, self.count - other.count, self.total_s - other.total_s, self.missed - other.missed)

    def quantile_ms(self, q: float) -> float:
        """The q-quantile in ms, interpolated inside its bucket as Prometheus'
        ``histogram_quantile`` does."""
        if self.count <= 0:
            raise ValueError("no ticks in this window")
        rank = q * self.count
        lower, below = 0.0, 0
        for le in sorted(self.buckets):
            n = self.buckets[le]
            if n >= rank:
                if le == float("inf"):
                    return lower * 1e3
                inside = n - below
                frac = (rank - below) / inside if inside > 0 else 1.0
                return (lower + (le - lower) * frac) * 1e3
            lower, below = le, n
        return lower * 1e3

    @property
    def mean_ms(self) -> float:
        return self.total_s / self.count * 1e3 if self.count else float("nan")

    def figures(self) -> dict[str, float]:
        return {"ticks": self.count, "p50_ms": round(self.quantile_ms(0.5), 3),
                "p99_ms": round(self.quantile_ms(0.99), 3), "mean_ms": round(self.mean_ms, 3), "missed": self.missed}


def parse_ticks(metrics_text: str) -> TickWindow:
    """The tick histogram and the missed-tick counter in a ``/metrics`` page."""
    from prometheus_client.parser import text_string_to_metric_families

    w = TickWindow()
    for fam in text_string_to_metric_families(metrics_text):
        for s in fam.samples:
            if s.name == "rover_control_tick_duration_seconds_bucket":
                w.buckets[float(s.labels["le"])] += int(s.value)
            elif s.name == "rover_control_tick_duration_seconds_count":
                w.count += int(s.value)
            elif s.name == "rover_control_tick_duration_seconds_sum":
                w.total_s += float(s.value)
            elif s.name in ("rover_control_missed_ticks", "rover_control_missed_ticks_total"):
                w.missed += int(s.value)
    return w


def scrape_ticks(url: str) -> TickWindow:
    import httpx

    r = httpx.get(url.rstrip("/") + "/metrics", timeout=10)
    r.raise_for_status()
    return parse_ticks(r.text)


class Phases:
    """Blocks of named phases on one daemon; each block's ticks are added to its phase, and,
    given ``cpu`` (the daemon's CPU seconds so far), the CPU it used."""

    def __init__(self, url: str, cpu: Callable[[], float] | None = None) -> None:
        self.url = url
        self.cpu = cpu
        self.windows: dict[str, TickWindow] = {}
        self.seconds: defaultdict[str, float] = defaultdict(float)
        self.cpu_s: defaultdict[str, float] = defaultdict(float)
        self.restart()

    def restart(self) -> None:
        """Start the next block now; what ran since the last mark belongs to no phase."""
        self._last = scrape_ticks(self.url)
        self._t = time.monotonic()
        self._cpu = self.cpu() if self.cpu else 0.0

    def mark(self, phase: str) -> TickWindow:
        now, t = scrape_ticks(self.url), time.monotonic()
        block = now - self._last
        self.windows[phase] = self.windows.get(phase, TickWindow()) + block
        self.seconds[phase] += t - self._t
        if self.cpu is not None:
            c = self.cpu()
            self.cpu_s[phase] += c - self._cpu
            self._cpu = c
        self._last, self._t = now, t
        return block

    def idle(self, seconds: float) -> None:
        time.sleep(seconds)
        self.mark("idle")

    def summary(self) -> dict[str, dict[str, float]]:
        out: dict[str, dict[str, float]] = {}
        for p, w in self.windows.items():
            out[p] = {**w.figures(), "seconds": round(self.seconds[p], 1)}
            if self.cpu is not None and self.seconds[p] > 0:
                out[p]["cpu_cores"] = round(self.cpu_s[p] / self.seconds[p], 3)
        return out
