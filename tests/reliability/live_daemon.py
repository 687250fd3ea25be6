"""A live ``rover-agent run`` to attack and load: its API, its counters and its tick timings.

The daemon is the real process (sim driver, a swarm key, a token, its own state directory,
a multicast group and port of its own, its API on a free loopback port), started by the
swarm tests' ``Swarm`` harness and always killed at teardown. This module adds what the
hostile-input and load tests read from it over real sockets:

- ``Phases`` (``rover_agent.bench.ticks``): control-tick durations *per phase*, from the
  cumulative Prometheus histogram in ``/metrics`` (a scrape at each block's edges; the
  difference of two scrapes is exactly the ticks between them). The daemon's own status
  summary is a 60 s sliding window, so it cannot say what the ticks were in a 3 s block.
  Idle and attack (or load) blocks are *alternated* on the same daemon: other work on a
  shared 2-core machine then falls on both phases alike instead of on whichever ran
  second, so the printed ratio of the two p99s is a figure about the attack. What is
  asserted (``check_p99``) is behaviour: both phases well sampled, and the loaded ticks
  still inside their period at the 99th percentile.
- ``udp_drops``: the kernel's drop counter of the daemon's gossip socket, so that every
  datagram sent is accounted for: counted by the daemon, or dropped by the kernel before it.
"""

from __future__ import annotations

import json
import socket
import struct
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import httpx
from prometheus_client.parser import text_string_to_metric_families

from rover_agent.bench.ticks import Phases, TickWindow
from tests.live_rover import free_port as free_tcp_port
from tests.swarm.conftest import KEY_HEX, Daemon, Swarm, wait_for

TOKEN = "hostile-and-load-token-0123"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
KEY = bytes.fromhex(KEY_HEX)
TEAM = "blue"
# Four times the product's default rate: a tick's work does not depend on the rate, and four
# times the ticks per second give each phase of a bounded run its 250 ticks in about 6 s.
CONTROL_RATE_HZ = 40
HALF_DRAWING: dict[str, Any] = {
    "drawing": {"width": 20, "height": 12, "attract": [1 if i % 20 < 10 else 0 for i in range(240)]}}

__all__ = ["AUTH", "CONTROL_RATE_HZ", "HALF_DRAWING", "KEY", "TEAM", "TOKEN", "LiveDaemon", "Phases", "TickWindow", "check_p99",
           "live_daemon", "print_table", "udp_drops"]


class LiveDaemon:
    """One real daemon of the blue team, with its API, started through ``Swarm``."""

    def __init__(self, swarm: Swarm, rover_id: str = "v1", *extra: str) -> None:
        self.swarm = swarm
        self.http_port = free_tcp_port()
        self.url = f"http://127.0.0.1:{self.http_port}"
        self.ws_url = f"ws://127.0.0.1:{self.http_port}/ws"
        self.daemon: Daemon = swarm.start(
            rover_id, "--team", TEAM, "--http-port", str(self.http_port), "--token", TOKEN,
            "--control-rate-hz", str(CONTROL_RATE_HZ), "--driver", "sim", *extra)
        self.http = httpx.Client(base_url=self.url, timeout=10)

    @property
    def id(self) -> str:
        return self.daemon.id

    def wait_up(self, timeout: float = 40.0) -> LiveDaemon:
        def up() -> bool:
            if not self.alive():
                return True
            try:
                return self.http.get("/healthz").status_code == 200
            except httpx.TransportError:
                return False

        wait_for(up, timeout, f"{self.id}'s API")
        assert self.alive(), f"{self.id} exited:\n{self.daemon.tail()}"
        return self

    def alive(self) -> bool:
        return self.daemon.alive()

    def healthy(self) -> bool:
        """The process runs and its event loop answers."""
        try:
            return self.alive() and self.http.get("/healthz", timeout=5).status_code == 200
        except httpx.TransportError:
            return False

    def status(self) -> dict[str, Any]:
        r = self.http.get("/api/status")
        r.raise_for_status()
        return r.json()  # type: ignore[no-any-return]

    def gossip(self) -> dict[str, Any]:
        return self.status()["gossip"]  # type: ignore[no-any-return]

    def put_target(self, body: dict[str, Any]) -> dict[str, Any]:
        r = self.http.put("/api/target", json=body, headers=AUTH)
        assert r.status_code == 200, r.text
        return r.json()  # type: ignore[no-any-return]

    def target_key(self, status: dict[str, Any] | None = None) -> tuple[Any, ...]:
        """What no hostile input may change: the target's version, origin and digest."""
        t = (status or self.status())["target"]
        return t["version"], t["origin"], t["digest"], t["active"]

    def metric_families(self) -> dict[str, Any]:
        r = self.http.get("/metrics")
        r.raise_for_status()
        return {f.name: f for f in text_string_to_metric_families(r.text)}

    def phases(self) -> Phases:
        """Idle and attack (or load) blocks on this daemon, ticks counted per phase."""
        return Phases(self.url)

    def rejected_in_metrics(self) -> dict[str, int]:
        """``rover_gossip_packets_rejected`` by reason, as Prometheus sees it."""
        fam = self.metric_families()["rover_gossip_packets_rejected"]
        return {s.labels["reason"]: int(s.value) for s in fam.samples if s.name.endswith("_total") or s.name ==
                "rover_gossip_packets_rejected"}

    def close(self) -> None:
        self.http.close()


@contextmanager
def live_daemon(root: Path, rover_id: str = "v1", *extra: str) -> Iterator[tuple[LiveDaemon, Swarm]]:
    """A started daemon (and its swarm, for peers and recorders); every process killed after."""
    swarm = Swarm(root)
    d: LiveDaemon | None = None
    try:
        d = LiveDaemon(swarm, rover_id, *extra).wait_up()
        yield d, swarm
    finally:
        if d is not None:
            d.close()
        swarm.close()


def check_p99(phases: Phases, loaded: str, *, min_ticks: int) -> dict[str, dict[str, float]]:
    """Assert the loop kept ticking through ``loaded`` and its p99 tick stayed inside the period.

    Both phases must be well sampled (a loop stalled by the load would tick too few times), and
    ``loaded``'s 99th-percentile tick must fit in one control period: the daemon kept its rate.
    How much slower than idle the loaded ticks were depends on what else the machine runs, so
    that ratio is returned for printing, not asserted.
    """
    s = phases.summary()
    idle, hot = s["idle"], s[loaded]
    assert idle["ticks"] >= min_ticks and hot["ticks"] >= min_ticks, s
    period_ms = 1000.0 / CONTROL_RATE_HZ
    assert hot["p99_ms"] < period_ms, f"tick p99 {loaded} past the {period_ms:g} ms period: {json.dumps(s)}"
    return s


def udp_drops(group: str, port: int) -> int:
    """Datagrams the kernel dropped on sockets bound to ``group:port`` (``/proc/net/udp``)."""
    local = "%08X:%04X" % (struct.unpack("<I", socket.inet_aton(group))[0], port)
    total = 0
    with open("/proc/net/udp") as f:
        next(f)
        for line in f:
            cols = line.split()
            if cols[1] == local:
                total += int(cols[-1])
    return total


def print_table(title: str, rows: dict[str, Any]) -> None:
    """The figures of a run, printed for ``pytest -s`` (and the reliability notes)."""
    print(f"\n{title}")
    for k, v in rows.items():
        print(f"  {k:<34} {v}")
