"""Gossip endpoints in one process on loopback: discovery, adoption, races, rejections."""

from __future__ import annotations

import asyncio
import socket
import time

import pytest

from rover_agent.comms.fields import COEF_STEPS
from rover_agent.comms.gossip import Gossip, GossipConfig, PeerTable
from rover_agent.comms.testing import MemoryHost
from rover_agent.comms.wire import (
    Codec,
    CommandAction,
    CommandMsg,
    DetectionMsg,
    MarkerAction,
    MarkerMsg,
    StateMsg,
    TargetMsg,
)
from rover_agent.vocabulary import Version
from tests.conftest import until

from .conftest import KEY, GossipPair, Net, free_port

# Each test, its endpoints' start and close included, is bounded: a hang fails it, never the run.
pytestmark = pytest.mark.timeout(20)


class Recorder:
    """A bare socket on the group that records every datagram (an eavesdropper's view)."""

    def __init__(self, group: str, port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.sock.bind((group, port))
        self.sock.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP,
                             socket.inet_aton(group) + socket.inet_aton("127.0.0.1"))
        self.sock.setblocking(False)

    def drain(self) -> list[bytes]:
        out = []
        while True:
            try:
                out.append(self.sock.recv(2048))
            except BlockingIOError:
                return out

    def close(self) -> None:
        self.sock.close()


def sender_socket() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton("127.0.0.1"))
    return s


@pytest.mark.asyncio
async def test_discovery_target_spread_and_catch_up(net: Net, gossip_pair: GossipPair) -> None:
    (a, ha), (b, hb) = gossip_pair  # discovered within 2 s
    # Coefficients travel as 16-bit steps of their largest magnitude (fields.COEF_STEPS).
    assert a.peers.get("b1").state.ck == pytest.approx(hb.ck, abs=max(map(abs, hb.ck)) / COEF_STEPS)  # type: ignore[union-attr]
    ha.set_target()
    a.announce_target()
    dt = await until(lambda: hb.target is not None and hb.target.version == ha.target.version, 1.0)
    assert dt < 0.5
    assert hb.target.phik == pytest.approx(ha.target.phik, abs=max(map(abs, ha.target.phik)) / COEF_STEPS)
    # A late joiner has never heard the announcement: it catches up from STATE.
    c, hc = await net.make("c1")
    await until(lambda: hc.target is not None and hc.target.version == ha.target.version, 2.0)
    assert b.stats.adopted["target"] == 1 and c.stats.adopted["target"] == 1
    assert a.stats.own > 0 and not a.stats.rejected
    assert a.stats.bytes_out > 0 and a.stats.packets_out > 0


@pytest.mark.asyncio
async def test_stop_wins_a_race_with_a_concurrent_resume_and_an_older_one(net: Net) -> None:
    a, ha = await net.make("a")
    z, hz = await net.make("z")
    await until(lambda: "z" in a.peers and "a" in z.peers)
    # Concurrent: both know nothing, both issue counter 1; "z" > "a" would win a plain
    # Lamport tie-break, but STOP out-ranks RESUME at the same counter.
    ha.set_command(CommandAction.STOP)
    hz.set_command(CommandAction.RESUME)
    a.announce_command()
    z.announce_command()
    await until(lambda: ha.command.action is CommandAction.STOP and hz.command.action is CommandAction.STOP)
    # An older RESUME, replayed by a confused relay, changes nothing.
    old = CommandMsg(sender="q", team="a", version=Version(0 + 1, "a"), action=CommandAction.RESUME)
    assert not hz.on_command(old) and hz.command.action is CommandAction.STOP
    # A RESUME issued after seeing the STOP does win.
    hz.set_command(CommandAction.RESUME)
    z.announce_command()
    await until(lambda: ha.command.action is CommandAction.RESUME)
    assert ha.command.version == Version(2, "z")


@pytest.mark.asyncio
async def test_wrong_key_replay_and_other_team_change_nothing_and_are_counted(net: Net,
                                                                             gossip_pair: GossipPair) -> None:
    rec = Recorder(net.group, net.port)
    try:
        (a, ha), (b, hb) = gossip_pair
        ha.set_target()
        a.announce_target()
        await until(lambda: hb.target is not None)
        await asyncio.sleep(0.2)
        captured = rec.drain()
        assert captured

        # A rover with the wrong key: heard, never believed.
        evil, he = await net.make("evil", key=bytes(32))
        he.set_target()
        he.target = TargetMsg(**{**he.target.__dict__, "version": Version(99, "evil")})
        evil.announce_target()
        await asyncio.sleep(0.5)
        assert "evil" not in b.peers and hb.target.version == ha.target.version
        assert b.stats.rejected["auth_failed"] > 0
        assert evil.stats.rejected["auth_failed"] > 0  # and it cannot read us either
        await evil.close()

        # Replays, through the real socket: everything b already saw is refused.
        before = hb.snapshot()
        rejected0 = b.stats.rejected["replay"]
        s = sender_socket()
        for d in captured:
            s.sendto(d, (net.group, net.port))
        s.close()
        await until(lambda: b.stats.rejected["replay"] - rejected0 >= sum(1 for _ in captured) // 2)
        assert hb.snapshot() == before

        # Another team: listed as a peer, its target refused as wrong_team.
        other, ho = await net.make("o1", team="beta")
        await until(lambda: "o1" in b.peers)
        assert b.peers.get("o1").team == "beta"  # type: ignore[union-attr]
        ho.set_target()
        other.announce_target()
        await until(lambda: b.stats.rejected["wrong_team"] > 0)
        assert hb.target.version == ha.target.version
        await until(lambda: "o1" in a.peers and "a1" in other.peers)
    finally:
        rec.close()


@pytest.mark.asyncio
async def test_lost_after_dropout_and_back_after_restart(net: Net) -> None:
    a, ha = await net.make("a1", dropout_s=0.6)
    b, _ = await net.make("b1", dropout_s=0.6)
    await until(lambda: "b1" in a.peers)
    assert [p.id for p in a.peers.fresh()] == ["b1"]
    await b.close()
    dt = await until(lambda: "b1" in ha.lost, 5.0)
    # Lost after the 0.6 s dropout from its last heartbeat, which (10 Hz, this same loop) a
    # stalled loop may have sent a few hundred milliseconds before the close; never at once.
    assert 0.2 < dt < 5.0, dt
    assert a.peers.get("b1").lost and not a.peers.fresh()  # type: ignore[union-attr]
    # Restarted: a new boot id, its sequence from 1 again. Accepted once the old boot
    # has been silent for the guard's quiet time.
    b2, _ = await net.make("b1", dropout_s=0.6)
    assert b2.boot_id != b.boot_id
    await until(lambda: "b1" not in ha.lost and not a.peers.get("b1").lost, 4.0)  # type: ignore[union-attr]
    assert a.guard.current_boot("b1") == b2.boot_id


@pytest.mark.asyncio
async def test_async_host_and_host_errors_do_not_break_gossip(net: Net) -> None:
    class SlowHost(MemoryHost):
        async def on_target(self, msg: TargetMsg) -> bool:  # type: ignore[override]
            await asyncio.sleep(0.05)  # as the daemon saves to disk first
            return super().on_target(msg)

        def on_peer_state(self, msg: StateMsg, arrived: float) -> None:
            super().on_peer_state(msg, arrived)
            raise RuntimeError("host bug")

    a, ha = await net.make("a1")
    b, hb = await net.make("b1", SlowHost("b1", "a"))
    await until(lambda: "a1" in b.peers)
    ha.set_target()
    a.announce_target()
    await until(lambda: hb.target is not None)
    assert b.stats.host_errors > 0 and b.stats.adopted["target"] == 1
    await asyncio.sleep(0.3)
    assert b.stats.adopted["target"] == 1  # rebroadcasts did not re-adopt


@pytest.mark.asyncio
async def test_unicast_peer_list(net: Net) -> None:
    ports = [free_port() for _ in range(3)]
    peers = tuple(("127.0.0.1", p) for p in ports)
    gs, hs = [], []
    for i, p in enumerate(ports):
        h = MemoryHost(f"u{i}", "a")
        g = await net.start(GossipConfig(id=f"u{i}", team="a", key=KEY, port=p, peers=peers, bind_host="127.0.0.1",
                                         state_rate_hz=10.0, rebroadcast_interval_s=0.05), h)
        gs.append(g)
        hs.append(h)
    await until(lambda: all(len(g.peers) == 2 for g in gs))
    hs[0].set_target()
    gs[0].announce_target()
    await until(lambda: all(h.target is not None for h in hs), 1.0)


def test_configuration_refuses_no_key_off_loopback() -> None:
    host = MemoryHost("a", "a")
    with pytest.raises(ValueError, match="swarm key is required"):
        Gossip(GossipConfig(id="a", team="a", interface="10.1.2.3"), host)
    Gossip(GossipConfig(id="a", team="a", interface="10.1.2.3", insecure=True), host)
    Gossip(GossipConfig(id="a", team="a", interface="127.0.0.1"), host)
    with pytest.raises(ValueError):
        Gossip(GossipConfig(id="a", team="a", key=KEY, group="10.0.0.1"), host)


def test_peer_table_fresh_lost_rejoin() -> None:
    t = PeerTable(dropout_s=1.0)
    t.update(StateMsg(sender="p", team="a"), 0.0)
    t.update(StateMsg(sender="q", team="b"), 0.5)
    assert {p.id for p in t.fresh(now=0.9)} == {"p", "q"}
    assert [p.id for p in t.fresh(now=0.9, team="a")] == ["p"]
    assert t.sweep(now=1.2) == ["p"] and t.sweep(now=1.3) == []
    assert [p.id for p in t.fresh(now=1.2)] == ["q"]
    t.update(StateMsg(sender="p", team="a"), 2.0)
    assert not t.get("p").lost  # type: ignore[union-attr]


@pytest.mark.asyncio
async def test_markers_and_detections_spread_and_catch_up(net: Net) -> None:
    a, ha = await net.make("a1", interface="lo")  # an interface named, not addressed
    b, hb = await net.make("b1")
    await until(lambda: "b1" in a.peers and "a1" in b.peers)
    egg = MarkerMsg(sender="a1", team="a", version=Version(1, "a1"), action=MarkerAction.ADD, id="egg-1",
                    kind="ee", x=3.0, y=4.0, weight=2.0)
    assert ha.on_marker(egg)
    a.announce_marker(egg)
    det = DetectionMsg(sender="a1", team="a", version=Version(1, "a1"), tag_id=42, kind="dd", x=5.0, y=6.0,
                       detector="a1")
    assert ha.on_detection(det)
    a.announce_detection(det)
    await until(lambda: "egg-1" in hb.markers and ("a1", 42) in hb.detections, 1.0)
    gone = MarkerMsg(sender="a1", team="a", version=Version(2, "a1"), action=MarkerAction.REMOVE, id="egg-1")
    assert ha.on_marker(gone)
    a.announce_marker(gone)
    await until(lambda: hb.markers["egg-1"].action is MarkerAction.REMOVE, 1.0)
    # A newcomer gets the marker set (the removal included) from STATE-driven re-sends.
    _, hc = await net.make("c1")
    await until(lambda: "egg-1" in hc.markers and hc.markers["egg-1"].action is MarkerAction.REMOVE, 2.0)


@pytest.mark.asyncio
async def test_a_second_process_with_my_id_is_refused(net: Net) -> None:
    a, ha = await net.make("twin")
    b, _ = await net.make("twin")
    await until(lambda: a.stats.rejected["id_conflict"] > 0 and b.stats.rejected["id_conflict"] > 0)
    assert "twin" not in a.peers and not ha.peer_states


@pytest.mark.asyncio
async def test_marker_sets_converge_on_the_union_even_with_a_newer_item_on_each_side(net: Net) -> None:
    """A rover that missed an old marker but holds a newer one is not "up to date"."""
    ha, hb = MemoryHost("a1", "a"), MemoryHost("b1", "a")
    ha.on_marker(MarkerMsg(sender="a1", team="a", version=Version(1, "a1"), action=MarkerAction.ADD, id="old",
                           kind="ee", x=1.0, y=1.0))
    hb.on_marker(MarkerMsg(sender="b1", team="a", version=Version(5, "b1"), action=MarkerAction.ADD, id="new",
                           kind="dd", x=2.0, y=2.0))
    hb.on_detection(DetectionMsg(sender="b1", team="a", version=Version(3, "b1"), tag_id=7, kind="ee", x=1.0,
                                 y=1.0, detector="b1"))
    a, _ = await net.make("a1", ha)
    await net.make("b1", hb)
    await until(lambda: set(ha.markers) == set(hb.markers) == {"old", "new"} and ("b1", 7) in ha.detections, 2.0)
    await until(lambda: a.peers.get("b1") is not None
                and a.peers.get("b1").state.markers_digest == a._markers_digest(), 1.0)  # type: ignore[union-attr]


@pytest.mark.asyncio
async def test_datagrams_queued_while_the_loop_was_busy_are_all_read_and_each_judged(net: Net) -> None:
    """The endpoint reads what queued at one wakeup (up to its batch), not one datagram per
    turn of the loop; each one is still opened, replay-checked and counted on its own."""
    g, _ = await net.make("rx", state_rate_hz=0.5)
    codec = Codec(KEY)
    boot = 42
    states = [codec.encode(StateMsg(sender=f"p{i % 5}", team="a", boot_id=boot + i % 5, seq=1 + i // 5)) for i in range(100)]
    burst = [*states, states[0], b"not a datagram"]  # 100 fresh, one replay, one garbage
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    tx.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton("127.0.0.1"))
    n0, own0 = g.stats.packets_in, g.stats.own
    try:
        for data in burst:  # the loop does not run meanwhile: everything queues on the socket
            tx.sendto(data, (net.group, net.port))
    finally:
        tx.close()
    await until(lambda: g.stats.packets_in - n0 - (g.stats.own - own0) >= len(burst), 5.0, "every datagram read")
    assert g.stats.accepted["StateMsg"] == 100
    assert g.stats.rejected["replay"] == 1 and g.stats.rejected["bad_magic"] == 1
    assert {p.id for p in g.peers} == {f"p{i}" for i in range(5)}
    assert all(p.state.seq == 20 for p in g.peers)


@pytest.mark.asyncio
@pytest.mark.parametrize(("rate_hz", "grid_s"), [(50.0, 1.0), (2.0, 0.1)])
async def test_a_stalled_loop_delays_the_heartbeat_and_never_bunches_it(net: Net, rate_hz: float, grid_s: float) -> None:
    """The heartbeat runs on its own jittered times or a rover's wakeup grid (``pulse``); after
    the event loop stalls for longer than several periods it goes on from when it woke, never
    sending the missed heartbeats back to back."""
    g, _ = await net.make("hb", state_rate_hz=rate_hz, wake_interval_s=grid_s, wake_phase_s=0.013)
    loop = asyncio.get_running_loop()
    sent: list[float] = []
    send = g.send_state

    def record() -> bool:
        sent.append(loop.time())
        return send()

    g.send_state = record  # type: ignore[method-assign]
    period = 1.0 / rate_hz
    await asyncio.sleep(3 * period)
    time.sleep(5 * period)  # the loop stalls: nothing runs
    stalled = loop.time()
    await asyncio.sleep(6 * period)
    after = [t for t in sent if t >= stalled]
    gaps = [b - a for a, b in zip(after, after[1:])]
    print(f"{rate_hz} Hz: {len(after)} heartbeats after the stall, gaps {[round(x * 1e3, 1) for x in gaps]} ms")
    assert len(after) >= 2
    assert min(gaps) >= 0.25 * period
