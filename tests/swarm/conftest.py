"""Real ``rover-agent run`` daemons (sim driver) talking over real UDP, and their files.

The harness (``Swarm``, ``Daemon``, ``wait_for``) is the public ``rover_agent.testing``: each
daemon logs JSON lines with millisecond wall-clock stamps, so a test on one host can time what
happened in several processes (a target given to one rover, adopted by another) more finely
than the once-a-second ``status.json``.
"""

from __future__ import annotations

import time
from collections.abc import Iterator, Sequence
from pathlib import Path

import pytest

from rover_agent.testing import ADOPTED, KEY_HEX, Daemon, Swarm, free_port, unique_group, wait_for
from tests.netns import Hosts, netns_unavailable

__all__ = ["ADOPTED", "KEY_HEX", "Daemon", "Recorder", "Swarm", "free_port", "unique_group", "wait_for"]

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture
def swarm(tmp_path: Path) -> Iterator[Swarm]:
    s = Swarm(tmp_path, cwd=REPO)
    try:
        yield s
    finally:
        s.close()


@pytest.fixture
def hosts4() -> Iterator[Hosts]:
    """Four network namespaces on one bridge (see ``tests.netns.Hosts``)."""
    reason = netns_unavailable()
    if reason is not None:
        pytest.skip(f"network-namespace test skipped: {reason}")
    h = Hosts(4)
    try:
        yield h
    finally:
        h.destroy()


class Recorder:
    """A socket in the swarm's multicast group that keeps every datagram it hears."""

    def __init__(self, group: str, port: int, interface: str = "127.0.0.1") -> None:
        from rover_agent.comms.gossip import multicast_socket

        self.group, self.port = group, port
        self.sock = multicast_socket(group, port, interface)
        self.sock.setblocking(False)
        self.packets: list[bytes] = []

    def drain(self) -> int:
        n = 0
        while True:
            try:
                data, _ = self.sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                return n
            self.packets.append(data)
            n += 1

    def record(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.drain()
            time.sleep(0.01)

    def replay(self, packets: Sequence[bytes]) -> None:
        for data in packets:
            self.sock.sendto(data, (self.group, self.port))
            time.sleep(0.0005)

    def close(self) -> None:
        self.sock.close()


@pytest.fixture
def recorder(swarm: Swarm) -> Iterator[Recorder]:
    r = Recorder(swarm.group, swarm.port)
    try:
        yield r
    finally:
        r.close()


