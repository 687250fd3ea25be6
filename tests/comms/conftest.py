"""Fixtures of the gossip tests: endpoints in the test's loop, and real processes.

In one process: ``net`` is a multicast group and port of the test's own on which it makes
``Gossip`` endpoints (each with a ``MemoryHost`` unless given one), every one closed at
teardown; ``gossip_pair`` is two of them, "a1" and "b1", that have heard each other.

Real processes: each child runs the reference gossip host (``python -m rover_agent.comms.testing``)
and prints JSON events; ``rover_agent.comms.testing.Child`` collects them so a test can wait
for "r3 lists r1" or "r2 adopted v7". Every child is stopped, every namespace removed.
"""

from __future__ import annotations

from collections.abc import AsyncIterator, Callable, Iterator, Sequence
from pathlib import Path
from typing import Any, ClassVar

import pytest
import pytest_asyncio

from rover_agent.comms.gossip import Gossip, GossipConfig
from rover_agent.comms.testing import KEY_HEX, Child, MemoryHost, free_port, host_argv, unique_group
from tests.conftest import until
from tests.netns import Hosts, netns_unavailable

REPO = Path(__file__).resolve().parents[2]
KEY = bytes(range(32))  # the in-process endpoints' swarm key

__all__ = ["KEY", "KEY_HEX", "REPO", "Child", "Net", "free_port", "host_argv", "unique_group"]


# ----------------------------------------------------------------------------- in one process


class Net:
    """One multicast group and port of its own; endpoints made or started here are closed at the end.

    ``make`` uses quick test timings (10 Hz heartbeats, 5 s dropout, fast re-sends and sweeps),
    each overridable per endpoint; ``start`` takes a whole ``GossipConfig`` as given.
    """

    defaults: ClassVar[dict[str, Any]] = {"key": KEY, "interface": "127.0.0.1", "state_rate_hz": 10.0, "dropout_s": 5.0,
                                          "rebroadcast_interval_s": 0.05, "resend_interval_s": 0.2,
                                          "sweep_interval_s": 0.1}

    def __init__(self) -> None:
        self.group, self.port = unique_group(), free_port()
        self.made: list[Gossip] = []

    async def start(self, config: GossipConfig, host: Any) -> Gossip:
        g = Gossip(config, host)
        await g.start()
        self.made.append(g)
        return g

    async def make(self, rover_id: str, host: Any = None, *, team: str = "a", **cfg: Any) -> tuple[Gossip, Any]:
        host = host if host is not None else MemoryHost(rover_id, team)
        config = GossipConfig(id=rover_id, team=team, group=self.group, port=self.port, **{**self.defaults, **cfg})
        return await self.start(config, host), host

    async def close(self) -> None:
        for g in self.made:
            await g.close()


@pytest_asyncio.fixture
async def net() -> AsyncIterator[Net]:
    n = Net()
    try:
        yield n
    finally:
        await n.close()


GossipPair = tuple[tuple[Gossip, MemoryHost], tuple[Gossip, MemoryHost]]


@pytest_asyncio.fixture
async def gossip_pair(net: Net) -> GossipPair:
    """Endpoints "a1" and "b1" on ``net``, each listing the other (within 2 s)."""
    a, ha = await net.make("a1")
    b, hb = await net.make("b1")
    await until(lambda: "b1" in a.peers and "a1" in b.peers, 2.0, "a1 and b1 to hear each other")
    return (a, ha), (b, hb)


# ----------------------------------------------------------------------------- processes


@pytest.fixture
def spawn() -> Iterator[Callable[..., Child]]:
    """Start gossip host processes; every one is stopped (or killed) at teardown, pass or fail."""
    children: list[Child] = []

    def start(rover_id: str, *extra: str, prefix: Sequence[str] = ()) -> Child:
        c = Child(rover_id, host_argv(rover_id, *extra, prefix=prefix), cwd=REPO)
        children.append(c)
        return c

    yield start
    for c in children:
        c.stop()


# ----------------------------------------------------------------------------- namespaces


@pytest.fixture
def make_hosts() -> Iterator[Callable[[int], Hosts]]:
    reason = netns_unavailable()
    if reason is not None:
        pytest.skip(f"network-namespace test skipped: {reason}")
    made: list[Hosts] = []

    def make(n: int) -> Hosts:
        h = Hosts(n)
        made.append(h)
        return h

    yield make
    for h in made:
        h.destroy()
