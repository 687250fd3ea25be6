"""Gossip by name across network hosts with no multicast: the system resolver's real path.

Four hosts on a bridge that drops multicast; each rover is given one name, ``swarm``, that
its host's hosts file maps to the addresses of the rovers running (as a headless Service's
name does). The file changes while they run: a rover added is joined, one removed is lost.
One rover also lists a name nothing resolves, which it reports and survives.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator

import pytest

from tests.deploy.podnet import PodNetwork
from tests.netns import netns_unavailable

from .conftest import KEY_HEX, Child, free_port
from .test_swarm import adopted, lists, propagation

DROPOUT_S = 1.5


@pytest.fixture
def podnet() -> Iterator[PodNetwork]:
    reason = netns_unavailable()
    if reason is not None:
        pytest.skip(f"network-namespace test skipped: {reason}")
    net = PodNetwork(4)
    try:
        yield net
    finally:
        net.destroy()


def test_rovers_found_by_name_without_multicast(podnet: PodNetwork, spawn: Callable[..., Child]) -> None:
    port = free_port()
    ids = [f"n{i}" for i in range(4)]
    podnet.set_names({"swarm": podnet.addrs[:3]})

    def start(i: int, *extra: str) -> Child:
        return spawn(ids[i], "--key", KEY_HEX, "--peer", f"swarm:{port}", *extra, "--port", str(port),
                     "--interface", podnet.addrs[i], "--dropout", str(DROPOUT_S), "--rate", "4",
                     "--resolve-interval", "0.5", prefix=podnet.exec_prefix(i))

    rovers = [start(0, "--peer", f"nowhere.invalid:{port}"), start(1), start(2)]
    for r in rovers:
        assert r.wait_for(lambda e: e["ev"] == "ready", 15) is not None, f"{r.name}: {''.join(r.stderr_tail)}"
    for r in rovers:
        assert r.wait_for(lists([i for i in ids[:3] if i != r.name]), 5.0) is not None, \
            f"{r.name} did not find the others by name; {''.join(r.stderr_tail)}"
    delays = propagation(rovers, rovers[0], 1.0)
    print(f"\nby name, no multicast: target reached the others in {', '.join(f'{d * 1000:.0f}' for d in delays)} ms")

    # The name that never resolves: reported with the resolver's reason, and nothing broke.
    disc = rovers[0].stats()["stats"]["discovery"]
    assert disc["unresolved"] == [f"nowhere.invalid:{port}"]
    bad = next(n for n in disc["names"] if n["name"].startswith("nowhere"))
    assert bad["error"] and bad["failures"] >= 1 and not bad["ok"]
    good = next(n for n in disc["names"] if n["name"].startswith("swarm"))
    assert good["ok"] and good["addresses"] == podnet.addrs[:3]

    # A rover added: listed under the name, found by all, and catches up on the target.
    last_target = rovers[0].wait_for(lambda e: e["ev"] == "originated", 0)
    assert last_target is not None
    podnet.set_names({"swarm": podnet.addrs})
    rovers.append(start(3))
    for r in rovers:
        assert r.wait_for(lists([i for i in ids if i != r.name]), 10.0) is not None, f"{r.name} did not list n3"
    assert rovers[3].wait_for(adopted(last_target["version"]), 5.0) is not None

    # A rover removed (its process gone, its address off the name): lost on every other.
    rovers[1].kill()
    podnet.set_names({"swarm": [a for i, a in enumerate(podnet.addrs) if i != 1]})
    t_gone = time.time()
    for r in (rovers[0], rovers[2], rovers[3]):
        ev = r.wait_for(lambda e: lists([], lost=["n1"])(e) and e["t"] > t_gone, DROPOUT_S + 6.0)
        assert ev is not None, f"{r.name} did not mark n1 lost"
    disc = rovers[2].stats()["stats"]["discovery"]
    assert next(n for n in disc["names"] if n["name"].startswith("swarm"))["addresses"] == \
        [a for i, a in enumerate(podnet.addrs) if i != 1]
    assert podnet.multicast_dropped() == 0, "something still sent multicast"


def test_the_bridge_really_drops_multicast(podnet: PodNetwork) -> None:
    """The rule this file's claim rests on: a multicast datagram sent on a host is dropped."""
    before = podnet.multicast_dropped()
    send = ("import socket; s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM); "
            f"s.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton('{podnet.addrs[0]}')); "
            "[s.sendto(b'x', ('239.255.42.99', 47474)) for _ in range(3)]")
    podnet.hosts.host_exec(0, "python3", "-c", send)
    assert podnet.multicast_dropped() >= before + 3
