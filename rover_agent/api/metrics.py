"""``GET /metrics``: the rover's health as Prometheus text, read from the rover at scrape time.

Counters the daemon and gossip already keep (ticks, missed ticks, packets, rejections) are
exported as they are by a custom collector, so nothing is counted twice and the control
loop pays nothing per tick. The one exception is the tick-duration histogram: Prometheus
wants cumulative buckets, while the rover keeps a sliding window, so ``TickSampler`` folds
the window's new entries into a real histogram whenever it is called (by the API's
background sampler and on every scrape).

Each app gets its own registry: several apps in one process (tests, a local swarm) never
collide, and the process-wide default registry stays untouched.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any

from prometheus_client import CollectorRegistry, Histogram, generate_latest
from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily, Metric
from prometheus_client.registry import Collector

from .adapter import RoverView

CONTENT_TYPE = "text/plain; version=0.0.4; charset=utf-8"
# Ten buckets a decade (steps of about 1.26x) from 0.1 ms to 0.1 s, where a tick's work lies:
# a p99 taken from the histogram (histogram_quantile over an interval) can then tell a tick
# that got twice as slow from one that did not, which doubling buckets cannot.
TICK_BUCKETS = (*(round(m * 10.0 ** d, 7) for d in (-4, -3, -2)
                  for m in (1.0, 1.25, 1.6, 2.0, 2.5, 3.15, 4.0, 5.0, 6.3, 8.0)), 0.1, 0.25, 1.0)


class TickSampler:
    """Moves new tick durations from the rover's sliding window into a histogram."""

    def __init__(self, view: RoverView, histogram: Histogram) -> None:
        self.view = view
        self.histogram = histogram
        self._ticks = 0

    def __call__(self) -> None:
        ls = self.view.rover.loop_stats
        ticks = int(ls.ticks)
        new = ticks - self._ticks
        self._ticks = ticks
        if new <= 0:
            return
        durations = list(ls.durations)
        for d in durations[-min(new, len(durations)):]:
            self.histogram.observe(float(d))


class RoverCollector(Collector):
    """Gauges and counters read from the rover, its gossip endpoint and the websocket hub."""

    def __init__(self, view: RoverView, ws_clients: Callable[[], int], ws_dropped: Callable[[], int]) -> None:
        self.view = view
        self.ws_clients = ws_clients
        self.ws_dropped = ws_dropped

    def collect(self) -> Iterator[Metric]:
        view = self.view
        labels = ["rover"]
        me = [view.id]
        ls = view.rover.loop_stats
        yield _counter("rover_control_ticks", "control ticks run", labels, me, ls.ticks)
        yield _counter("rover_control_missed_ticks", "control ticks skipped because the loop woke late", labels, me,
                       ls.missed)
        yield _counter("rover_control_tick_errors", "control ticks that raised (the rover held)", labels, me,
                       ls.errors)
        status = view.rover.status()
        metric = status.get("metric") or {}
        for name, key, doc in (("rover_ergodic_metric", "value", "ergodic metric E of the team's coverage"),
                               ("rover_ergodic_metric_normalized", "normalized", "E over its maximum since the target")):
            v = metric.get(key)
            yield _gauge(name, doc + " (NaN while unknown)", labels, me, float("nan") if v is None else float(v))
        yield _gauge("rover_target_version", "counter of the target version in force", labels, me,
                     float(view.target_version()[0]))
        yield _gauge("rover_link_up", "1 while the vehicle link is up", labels, me,
                     1.0 if status.get("link") == "up" else 0.0)
        yield _gauge("rover_team_size", "rovers fused into the team coverage", labels, me,
                     float(status.get("team_size") or 1))
        peers = status.get("peers") or []
        lost = sum(1 for p in peers if p.get("lost"))
        g = GaugeMetricFamily("rover_peers", "peers known, by state", labels=["rover", "state"])
        g.add_metric([view.id, "alive"], float(len(peers) - lost))
        g.add_metric([view.id, "lost"], float(lost))
        yield g
        faults = status.get("faults") or {}
        f = CounterMetricFamily("rover_faults", "faults counted by the daemon, by kind", labels=["rover", "kind"])
        for kind, n in sorted(faults.items()):
            f.add_metric([view.id, str(kind)], float(n))
        yield f
        planner = status.get("planner") or {}
        if planner:
            yield _counter("rover_planner_ticks", "control ticks the local planner ran (buildings or rovers near)",
                           labels, me, int(planner.get("ticks") or 0))
            pg = GaugeMetricFamily("rover_planner_state", "1 for what the local planner does now",
                                   labels=["rover", "state"])
            for st in ("idle", "clear", "detouring", "blocked", "inside"):
                pg.add_metric([view.id, st], 1.0 if planner.get("state") == st else 0.0)
            yield pg
        yield _gauge("rover_obstacles", "buildings in the team's obstacle set", labels, me,
                     float(len(status.get("obstacles") or [])))
        yield from self._gossip(status)
        yield _gauge("rover_ws_clients", "operator websocket clients connected", labels, me, float(self.ws_clients()))
        yield _counter("rover_ws_dropped", "websocket clients dropped for being too slow", labels, me,
                       self.ws_dropped())

    def _gossip(self, status: dict[str, Any]) -> Iterator[Metric]:
        snap = self.view.gossip_stats()
        if snap is None:
            return
        me = [self.view.id]
        yield _counter("rover_gossip_packets_in", "datagrams received", ["rover"], me, snap.get("packets_in", 0))
        yield _counter("rover_gossip_packets_out", "datagrams sent", ["rover"], me, snap.get("packets_out", 0))
        yield _counter("rover_gossip_bytes_in", "bytes received", ["rover"], me, snap.get("bytes_in", 0))
        yield _counter("rover_gossip_bytes_out", "bytes sent", ["rover"], me, snap.get("bytes_out", 0))
        yield _counter("rover_gossip_send_errors", "datagrams that failed to send", ["rover"], me,
                       snap.get("send_errors", 0))
        yield _counter("rover_gossip_receive_errors", "failed reads of the gossip socket", ["rover"], me,
                       snap.get("receive_errors", 0))
        if "kernel_drops" in snap:
            yield _counter("rover_gossip_kernel_drops", "datagrams the kernel dropped, the socket's queue full", ["rover"],
                           me, snap["kernel_drops"])
        rej = CounterMetricFamily("rover_gossip_packets_rejected", "datagrams refused, by reason",
                                  labels=["rover", "reason"])
        for reason, n in sorted((snap.get("rejected") or {}).items()):
            rej.add_metric([self.view.id, str(reason)], float(n))
        for extra in ("stale", "own"):
            if snap.get(extra):
                rej.add_metric([self.view.id, extra], float(snap[extra]))
        yield rej
        acc = CounterMetricFamily("rover_gossip_messages_accepted", "messages accepted, by kind",
                                  labels=["rover", "kind"])
        for kind, n in sorted((snap.get("accepted") or {}).items()):
            acc.add_metric([self.view.id, str(kind)], float(n))
        yield acc


def _counter(name: str, doc: str, labels: list[str], values: list[str], v: float) -> CounterMetricFamily:
    c = CounterMetricFamily(name, doc, labels=labels)
    c.add_metric(values, float(v))
    return c


def _gauge(name: str, doc: str, labels: list[str], values: list[str], v: float) -> GaugeMetricFamily:
    g = GaugeMetricFamily(name, doc, labels=labels)
    g.add_metric(values, v)
    return g


class Metrics:
    """The app's registry: the rover collector plus the tick histogram."""

    def __init__(self, view: RoverView, ws_clients: Callable[[], int], ws_dropped: Callable[[], int]) -> None:
        self.registry = CollectorRegistry(auto_describe=False)
        self.tick_duration = Histogram(
            "rover_control_tick_duration_seconds", "time one control tick took", ["rover"],
            buckets=TICK_BUCKETS, registry=self.registry,
        )
        self.sample_ticks = TickSampler(view, self.tick_duration.labels(view.id))
        self.registry.register(RoverCollector(view, ws_clients, ws_dropped))

    def render(self) -> bytes:
        self.sample_ticks()
        return generate_latest(self.registry)
