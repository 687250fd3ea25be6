"""Fixtures for gossip tests with real processes: unique ports and names, children always reaped.

Each child runs the reference gossip host (``python -m rover_agent.comms.testing``) and prints
JSON events; ``rover_agent.comms.testing.Child`` collects them so a test can wait for "r3 lists
r1" or "r2 adopted v7".
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

import pytest

from rover_agent.comms.testing import KEY_HEX, Child, free_port, host_argv, unique_group
from tests.netns import Hosts, netns_unavailable

REPO = Path(__file__).resolve().parents[2]

__all__ = ["KEY_HEX", "REPO", "Child", "free_port", "host_argv", "unique_group"]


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
