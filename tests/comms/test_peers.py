"""Unicast peers by name: a name means every address it gives, followed as it changes.

The resolver is injected here (a dict standing for DNS) so each case says exactly what the
name gives; the endpoints are real gossip sockets on loopback, one loopback address per
"pod" and one port for all, as behind a headless Service. ``test_peers_netns`` takes the
system resolver's path through a hosts file in network namespaces.
"""

from __future__ import annotations

import asyncio
import socket
import threading
from collections.abc import Sequence
from typing import Any

import pytest

from rover_agent.comms import peers as peers_mod
from rover_agent.comms.gossip import Gossip, GossipConfig
from rover_agent.comms.peers import PeerResolver, system_resolve
from rover_agent.comms.testing import MemoryHost
from tests.conftest import until

from .conftest import KEY, free_port


class FakeDNS:
    """Names to addresses, changed by the test; a name missing raises like glibc does."""

    def __init__(self, table: dict[str, list[str]] | None = None) -> None:
        self.table: dict[str, list[str]] = dict(table or {})
        self.calls: list[str] = []

    async def __call__(self, host: str) -> Sequence[str]:
        self.calls.append(host)
        await asyncio.sleep(0)
        if host not in self.table:
            raise socket.gaierror(socket.EAI_NONAME, "Name or service not known")
        return list(self.table[host])


# ----------------------------------------------------------------------------- the resolver alone


@pytest.mark.asyncio
@pytest.mark.timeout(20)
async def test_literals_need_no_lookup_and_names_give_all_their_addresses() -> None:
    dns = FakeDNS({"rovers": ["10.0.0.3", "10.0.0.1", "10.0.0.2", "10.0.0.1"]})
    r = PeerResolver([("192.0.2.9", 7), ("rovers", 47474), ("rovers", 47474)], resolve=dns)
    assert r.addresses == (("192.0.2.9", 7),) and r.dynamic
    seen: list[tuple[Any, ...]] = []
    r.on_change = seen.append
    await r.refresh()
    assert r.addresses == (("192.0.2.9", 7), ("10.0.0.1", 47474), ("10.0.0.2", 47474), ("10.0.0.3", 47474))
    assert dns.calls == ["rovers"] and len(seen) == 1
    dns.table["rovers"] = ["10.0.0.2", "10.0.0.4"]  # a pod went, another came
    await r.refresh()
    assert set(r.addresses) == {("192.0.2.9", 7), ("10.0.0.2", 47474), ("10.0.0.4", 47474)}
    await r.refresh()
    assert len(seen) == 2  # an unchanged answer is no change
    snap = r.snapshot()
    assert snap["addresses"] == 3 and snap["unresolved"] == []
    assert snap["names"][0]["addresses"] == ["10.0.0.2", "10.0.0.4"] and snap["names"][0]["ok"]



def test_literal_only_list_is_static() -> None:
    r = PeerResolver([("127.0.0.1", 1), ("127.0.0.1", 2)])
    assert not r.dynamic and r.addresses == (("127.0.0.1", 1), ("127.0.0.1", 2))


@pytest.mark.asyncio
@pytest.mark.timeout(20)
async def test_a_name_that_fails_is_reported_retried_and_keeps_its_last_addresses() -> None:
    dns = FakeDNS()
    r = PeerResolver([("rovers", 9)], interval_s=5.0, resolve=dns)
    await r.refresh()
    snap = r.snapshot()
    assert r.addresses == () and snap["unresolved"] == ["rovers:9"]
    assert snap["names"][0]["error"] == "Name or service not known" and snap["names"][0]["failures"] == 1
    # Never resolved: retried sooner than the interval, backing off towards it.
    first = r.next_delay()
    await r.refresh()
    assert first < r.next_delay() <= 5.0
    dns.table["rovers"] = ["10.1.1.1"]
    await r.refresh()
    assert r.addresses == (("10.1.1.1", 9),) and r.next_delay() == 5.0
    del dns.table["rovers"]  # a DNS blip: the swarm is still there
    await r.refresh()
    assert r.addresses == (("10.1.1.1", 9),)
    assert r.snapshot()["unresolved"] == ["rovers:9"] and r.next_delay() == 5.0



@pytest.mark.asyncio
@pytest.mark.timeout(20)
async def test_a_resolver_answering_garbage_is_a_failure_not_an_address() -> None:
    async def odd(host: str) -> Sequence[str]:
        return ["fe80::1", "not-an-address"]

    async def broken(host: str) -> Sequence[str]:
        raise RuntimeError("resolver bug")

    for fn, why in ((odd, "no IPv4 address"), (broken, "resolver bug")):
        r = PeerResolver([("rovers", 9)], resolve=fn)
        await r.refresh()
        assert r.addresses == () and r.snapshot()["names"][0]["error"] == why



@pytest.mark.asyncio
@pytest.mark.timeout(20)
async def test_a_hanging_system_lookup_never_blocks_the_loop_nor_piles_up(monkeypatch: pytest.MonkeyPatch) -> None:
    """The real ``system_resolve`` path, with ``getaddrinfo`` stuck as on a dead DNS server."""
    release = threading.Event()
    calls: list[str] = []

    def stuck(host: str, *args: Any) -> list[Any]:
        calls.append(host)
        release.wait(10)
        return [(socket.AF_INET, socket.SOCK_DGRAM, 17, "", ("10.2.2.2", 0))]

    monkeypatch.setattr(peers_mod.socket, "getaddrinfo", stuck)

    ticks = 0

    async def ticker() -> None:
        nonlocal ticks
        while True:
            ticks += 1
            await asyncio.sleep(0.01)

    t = asyncio.ensure_future(ticker())
    r = PeerResolver([("rovers", 9)], timeout_s=0.3, resolve=system_resolve)
    try:
        await r.refresh()
        assert ticks > 5, "the event loop stood still during the lookup"
        assert r.snapshot()["names"][0]["error"] == "timed out after 0.3 s"
        await r.refresh()  # still stuck: waits on the same lookup, starts no other
        assert calls == ["rovers"]
        release.set()
        await r.refresh()
        assert r.addresses == (("10.2.2.2", 9),)
    finally:
        release.set()
        t.cancel()
        r.close()


@pytest.mark.asyncio
@pytest.mark.timeout(20)
async def test_system_resolve_reads_the_hosts_database() -> None:
    assert "127.0.0.1" in await system_resolve("localhost")



# ----------------------------------------------------------------------------- gossip by name


class Pods:
    """Gossip endpoints at 127.0.0.<i>, one port for all, peers = one name (a fake DNS)."""

    def __init__(self, **cfg: Any) -> None:
        self.port = free_port()
        self.dns = FakeDNS({"rovers": []})
        self.cfg = {"key": KEY, "state_rate_hz": 10.0, "dropout_s": 1.5, "rebroadcast_interval_s": 0.05,
                    "resend_interval_s": 0.2, "sweep_interval_s": 0.1, "resolve_interval_s": 0.2, **cfg}
        self.made: dict[int, tuple[Gossip, MemoryHost]] = {}

    def ip(self, i: int) -> str:
        return f"127.0.0.{10 + i}"

    async def add(self, i: int, *, listed: bool = True, **cfg: Any) -> tuple[Gossip, MemoryHost]:
        if listed:
            self.dns.table["rovers"].append(self.ip(i))
        h = MemoryHost(f"p{i}", "a")
        g = Gossip(GossipConfig(id=f"p{i}", team="a", port=self.port, peers=(("rovers", self.port),),
                                bind_host=self.ip(i), **{**self.cfg, **cfg}), h, resolve=self.dns)
        await g.start()
        self.made[i] = (g, h)
        return g, h

    async def remove(self, i: int) -> None:
        g, _ = self.made.pop(i)
        self.dns.table["rovers"].remove(self.ip(i))
        await g.close()

    async def close(self) -> None:
        for g, _ in self.made.values():
            await g.close()


def live(g: Gossip) -> set[str]:
    return {p.id for p in g.peers if not p.lost}


@pytest.mark.asyncio
@pytest.mark.timeout(20)
async def test_pods_behind_one_name_find_each_other_follow_joins_and_leaves() -> None:
    pods = Pods()
    try:
        for i in range(3):
            await pods.add(i)
        gs = {i: gh[0] for i, gh in pods.made.items()}
        await until(lambda: all(live(g) == {f"p{j}" for j in gs if j != i} for i, g in gs.items()))
        # Each learnt its own address from its own datagrams and stopped sending to it.
        for i, g in gs.items():
            assert (pods.ip(i), pods.port) not in g.destinations()
            assert len(g.destinations()) == 2
        own_before = {i: g.stats.own for i, g in gs.items()}
        await asyncio.sleep(0.5)
        assert all(g.stats.own == own_before[i] for i, g in gs.items())
        # A target given to one reaches all.
        pods.made[0][1].set_target()
        gs[0].announce_target()
        await until(lambda: all(h.target is not None for _, h in pods.made.values()), 2.0)
        # One added joins, and catches up on the target in force.
        g3, h3 = await pods.add(3)
        await until(lambda: live(g3) == {"p0", "p1", "p2"} and all("p3" in live(g) for g in gs.values()), 3.0)
        await until(lambda: h3.target is not None, 3.0)
        # One removed is marked lost, and is no longer sent to once the name drops it.
        await pods.remove(1)
        await until(lambda: all("p1" in {p.id for p in g.peers.lost()} for i, (g, _) in pods.made.items()), 8.0)
        await until(lambda: all((pods.ip(1), pods.port) not in g.destinations() for g, _ in pods.made.values()), 4.0)
    finally:
        await pods.close()



@pytest.mark.asyncio
@pytest.mark.timeout(20)
async def test_a_name_that_does_not_resolve_is_reported_and_joined_once_it_does() -> None:
    pods = Pods()
    try:
        pods.dns.table.clear()  # no record yet
        g0, _ = await pods.add(0, listed=False)
        g1, _ = await pods.add(1, listed=False)
        await until(lambda: g0.stats.discovery is not None and g0.stats.discovery["rounds"] >= 2)
        snap = g0.stats.snapshot()["discovery"]
        assert snap["unresolved"] == [f"rovers:{pods.port}"] and snap["addresses"] == 0
        assert snap["names"][0]["error"] == "Name or service not known"
        assert g0.stats.packets_out == 0 and len(g0.peers) == 0
        pods.dns.table["rovers"] = [pods.ip(0), pods.ip(1)]
        await until(lambda: live(g0) == {"p1"} and live(g1) == {"p0"}, 5.0)
        assert g0.stats.snapshot()["discovery"]["unresolved"] == []
    finally:
        await pods.close()



@pytest.mark.asyncio
@pytest.mark.timeout(20)
async def test_unicast_by_name_is_sealed_and_replay_guarded() -> None:
    """A listener listed under the name (it gets every datagram) replays one, and a sender
    with another key talks to the pods: both are refused, as on multicast."""
    pods = Pods()
    spy = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    spy.bind((pods.ip(9), pods.port))
    spy.setblocking(False)
    pods.dns.table["rovers"].append(pods.ip(9))
    try:
        g0, _ = await pods.add(0)
        g1, _ = await pods.add(1)
        await until(lambda: live(g1) == {"p0"})
        loop = asyncio.get_running_loop()
        while True:  # one of p0's datagrams (p1 would count its own as its own)
            data, src = await asyncio.wait_for(loop.sock_recvfrom(spy, 2048), 3.0)
            if src[0] == pods.ip(0):
                break
        before = g1.stats.rejected["replay"]
        spy.sendto(data, (pods.ip(1), pods.port))
        spy.sendto(data, (pods.ip(1), pods.port))
        await until(lambda: g1.stats.rejected["replay"] >= before + 2)
        rogue, _ = await pods.add(7, listed=False, key=bytes(32))
        rogue.send_state()
        rogue.send_state()
        await until(lambda: g1.stats.rejected["auth_failed"] >= 2)
        assert "p7" not in g1.peers and "p7" not in g0.peers
    finally:
        spy.close()
        await pods.close()


def test_config_refuses_bad_resolve_settings() -> None:
    host = MemoryHost("a", "a")
    with pytest.raises(ValueError, match="resolve"):
        Gossip(GossipConfig(id="a", team="a", key=KEY, peers=(("rovers", 1),), resolve_interval_s=0), host)


# ----------------------------------------------------------------------------- configuration


@pytest.mark.parametrize("peers", ["rover-peers:47474", "rovers.swarm.svc.cluster.local:47474",
                                   "10.0.0.1:47474,rover-peers:47474", "localhost:9"])
def test_gossip_peers_take_names(peers: str) -> None:
    from rover_agent.config_file import load_config

    cfg = load_config(overrides={"gossip_peers": peers, "swarm_key": "ab" * 32})
    assert ",".join(f"{h}:{p}" for h, p in cfg.gossip_peer_addresses) == peers


@pytest.mark.parametrize("peers", ["1.2.3:4", "under_score:1", "[::1]:4", "a..b:3", "-x:3", "rovers", "rovers:0"])
def test_gossip_peers_refuse_what_is_neither_address_nor_name(peers: str) -> None:
    from rover_agent.config import ConfigError
    from rover_agent.config_file import load_config

    with pytest.raises(ConfigError, match="gossip_peers"):
        load_config(overrides={"gossip_peers": peers, "swarm_key": "ab" * 32})


def test_a_peer_name_is_the_network_so_it_needs_a_key() -> None:
    from rover_agent.config import ConfigError
    from rover_agent.config_file import load_config

    with pytest.raises(ConfigError, match="swarm_key"):
        load_config(overrides={"gossip_peers": "rover-peers:47474", "gossip_interface": "127.0.0.1"})
    ok = load_config(overrides={"gossip_peers": "localhost:47474", "gossip_interface": "127.0.0.1"})
    assert ok.gossip_loopback_only
