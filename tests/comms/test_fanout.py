"""The STATE fan-out: who gets each heartbeat, period after period (the module alone), and
real endpoints on loopback unicast with a fan-out (every one heard, a target reaching all)."""

from __future__ import annotations

import math
import random
from dataclasses import replace

import pytest

from rover_agent.comms.fanout import FanOut, max_periods, needed, problem
from rover_agent.comms.gossip import Gossip
from rover_agent.comms.settings import GossipConfig
from rover_agent.comms.testing import MemoryHost
from rover_agent.comms.wire import StateMsg
from rover_agent.control.field import GeoProjector
from tests.conftest import until

from .conftest import KEY, free_port

Address = tuple[str, int]


def addrs(n: int, start: int = 0) -> list[Address]:
    return [(f"10.0.0.{i}", 47474) for i in range(start, start + n)]


def windows_cover(sent: list[list[Address]], everyone: list[Address], width: int) -> bool:
    """Whether every address is in some list of every ``width`` consecutive periods."""
    for start in range(len(sent) - width + 1):
        seen = {a for period in sent[start:start + width] for a in period}
        if not set(everyone) <= seen:
            return False
    return True


@pytest.mark.parametrize(("n", "f"), [(24, 4), (23, 4), (7, 2), (10, 3), (5, 1), (100, 7)])
def test_every_address_is_sent_to_within_ceil_n_over_f_periods(n: int, f: int) -> None:
    fan = FanOut(f, 10.0, 2.0, rng=random.Random(n * 31 + f))
    everyone = addrs(n)
    sent = [fan.choose(everyone) for _ in range(6 * math.ceil(n / f))]
    assert all(len(p) == f and len(set(p)) == f for p in sent)  # F a period, none twice
    assert windows_cover(sent, everyone, math.ceil(n / f))
    assert fan.rotation_periods() == math.ceil(n / f)


def test_two_rovers_do_not_share_an_order() -> None:
    everyone = addrs(24)
    a, b = FanOut(4, 10.0, 2.0, rng=random.Random(1)), FanOut(4, 10.0, 2.0, rng=random.Random(2))
    firsts = [(a.choose(everyone), b.choose(everyone)) for _ in range(6)]
    assert any(set(x) != set(y) for x, y in firsts)


def test_zero_means_every_address_every_period_and_f_at_least_n_too() -> None:
    everyone = addrs(9)
    for fan in (FanOut(0, 10.0, 2.0), FanOut(9, 10.0, 2.0), FanOut(50, 10.0, 2.0)):
        for _ in range(3):
            assert sorted(fan.choose(everyone)) == sorted(everyone)
        assert fan.rotation_periods() == 1


def test_near_peers_get_every_period_and_count_once() -> None:
    everyone = addrs(20)
    fan = FanOut(2, 20.0, 2.0, rng=random.Random(3))
    here = (40.0, -88.0)
    east_10m = (40.0, -88.0 + 10.0 / (111_320.0 * math.cos(math.radians(40.0))))
    north_1km = (40.0 + 1000.0 / 111_195.0, -88.0)
    peers = [(everyone[0], east_10m, 0.1), (everyone[1], north_1km, 0.1), (("192.0.2.1", 1), east_10m, 0.1)]
    for _ in range(30):
        near = fan.near(here, peers)
        assert near == [everyone[0], ("192.0.2.1", 1)]
        out = fan.choose(everyone, near)
        assert everyone[0] in out and len(out) == len(set(out))
        assert ("192.0.2.1", 1) not in out  # not a known address: never sent to
        assert (fan.last_near, fan.last_near_unlisted) == (1, 1)
    assert fan.near(None, peers) == []  # no fix of our own: nobody is known to be near


def test_an_old_position_counts_as_near_when_the_peer_could_have_driven_that_far() -> None:
    fan = FanOut(1, 20.0, 2.0)
    here = (40.0, -88.0)
    away_50m = (40.0 + 50.0 / 111_195.0, -88.0)
    assert abs(math.hypot(*GeoProjector(*here).to_local(*away_50m)) - 50.0) < 0.5
    assert fan.near(here, [(("10.0.0.1", 1), away_50m, 1.0)]) == []  # 50 - 2 > 20
    assert fan.near(here, [(("10.0.0.1", 1), away_50m, 16.0)]) == [("10.0.0.1", 1)]  # 50 - 32 <= 20


def test_addresses_coming_and_going_between_periods() -> None:
    fan = FanOut(3, 10.0, 2.0, rng=random.Random(5))
    current = addrs(12)
    sent: list[list[Address]] = []
    for _ in range(5):
        sent.append(fan.choose(current))
    gone = [current[2], current[7]]
    current = [a for a in current if a not in gone]
    newcomers = addrs(3, start=100)
    current = current + newcomers
    after = [fan.choose(current) for _ in range(20)]
    assert not any(a in p for p in after for a in gone)  # a removed address is never sent to
    assert set(newcomers) <= set(after[0]) | set(after[1])  # new ones go next
    assert windows_cover(after, current, math.ceil(len(current) / 3))
    # Everything gone, then a fresh set: the cycle is rebuilt from it.
    assert fan.choose([]) == []
    fresh = addrs(4, start=200)
    assert set(fan.choose(fresh)) | set(fan.choose(fresh)) == set(fresh)


def test_the_fanout_is_raised_so_a_rotation_fits_the_dropout_time() -> None:
    # 2 Hz with 20 % jitter: 0.6 s a period at most; a 6 s dropout allows 2 s, 3 periods.
    periods = max_periods(6.0, 2.0, 0.2)
    assert periods == 3 and needed(30, periods) == 10 and needed(0, periods) == 0
    fan = FanOut(4, 10.0, 2.0, periods=periods)
    everyone = addrs(30)
    assert len(fan.choose(everyone)) == 10 and fan.effective() == 10 and fan.rotation_periods() == 3
    snap = fan.snapshot(2.0, 0.2)
    assert (snap["fanout"], snap["effective"], snap["addresses"], snap["rotation_periods"]) == (4, 10, 30, 3)
    assert snap["rotation_s"] == pytest.approx(1.8)
    assert FanOut(12, 10.0, 2.0, periods=periods).effective(30) == 12  # never lowered


def test_problem_names_the_numbers_and_the_way_out() -> None:
    assert problem(0, 500, 1.0, 2.0, 0.2) is None
    assert problem(4, 4, 1.0, 2.0, 0.2) is None  # F >= N: everyone anyway
    assert problem(4, 40, 60.0, 2.0, 0.2) is None
    why = problem(2, 40, 6.0, 2.0, 0.2)
    assert why is not None and "every 12.0 s" in why and "at least 14" in why
    assert "positive" in (problem(-1, 3, 60.0, 2.0, 0.2) or "")


def test_gossip_config_refuses_a_fanout_that_cannot_work() -> None:
    peers = tuple(("127.0.0.1", 40000 + i) for i in range(40))
    with pytest.raises(ValueError, match="unicast peers only"):
        GossipConfig(id="a", team="t", fanout=2).check()
    with pytest.raises(ValueError, match="at least 14"):
        GossipConfig(id="a", team="t", peers=peers, fanout=2, dropout_s=6.0).check()
    with pytest.raises(ValueError, match="must not be negative"):
        GossipConfig(id="a", team="t", peers=peers, fanout=2, fanout_near_m=-1.0).check()
    GossipConfig(id="a", team="t", peers=peers, fanout=2, bind_host="127.0.0.1").check()  # 60 s dropout: fine
    # A name's addresses are not known before it resolves: not refused, raised at run time.
    GossipConfig(id="a", team="t", peers=(("rovers", 47474),), fanout=1, dropout_s=1.0, insecure=True).check()


# ----------------------------------------------------------------------------- real endpoints


class PlacedHost(MemoryHost):
    """A ``MemoryHost`` standing at its own place: ``north_m`` metres north of the others' origin."""

    def __init__(self, rover_id: str, north_m: float) -> None:
        super().__init__(rover_id, "a")
        self.north_m = north_m

    def local_state(self) -> StateMsg:
        s = super().local_state()
        return replace(s, lat=s.lat + self.north_m / 111_195.0, y=s.y + self.north_m)


@pytest.mark.asyncio
@pytest.mark.timeout(20)
async def test_eight_endpoints_on_unicast_with_fanout_two_see_all_and_spread_a_target() -> None:
    """Eight real endpoints at 127.0.0.10-17, each listing all eight addresses, fan-out 2:
    r0 and r1 stand together (near), the rest 1 km apart."""
    port = free_port()
    ips = [f"127.0.0.{10 + i}" for i in range(8)]
    peers = tuple((ip, port) for ip in ips)
    made: list[tuple[Gossip, PlacedHost]] = []
    try:
        for i, ip in enumerate(ips):
            h = PlacedHost(f"r{i}", 0.0 if i < 2 else 1000.0 * i)
            g = Gossip(GossipConfig(id=f"r{i}", team="a", key=KEY, port=port, peers=peers, bind_host=ip,
                                    state_rate_hz=10.0, dropout_s=5.0, rebroadcast_interval_s=0.05,
                                    resend_interval_s=0.2, sweep_interval_s=0.1, fanout=2, fanout_near_m=20.0), h)
            await g.start()
            made.append((g, h))
        ids = {h.id for _, h in made}
        await until(lambda: all({p.id for p in g.peers if not p.lost} == ids - {h.id} for g, h in made), 8.0,
                    "every endpoint to hear every other")
        # Each has learnt its own address and turns over the 7 others, 2 a period.
        await until(lambda: all(g.stats.fanout is not None and g.stats.fanout["addresses"] == 7 for g, _ in made), 5.0)
        for g, _ in made:
            snap = g.stats.snapshot()["fanout"]
            assert (snap["fanout"], snap["effective"], snap["rotation_periods"]) == (2, 2, 4)
        r0 = made[0][0]
        assert r0.stats.fanout is not None and r0.stats.fanout["near"] == 1  # r1, and only r1
        # The near pair hear each other every period, the far ones every fourth or so.
        r1 = r0.peers.get("r1")
        assert r1 is not None
        await until(lambda: r1.heard >= 30, 8.0, "r0 to hear r1 30 times")
        heard = {p.id: p.heard for p in r0.peers}
        assert heard["r1"] > 2 * max(heard[f"r{i}"] for i in range(2, 8)), heard
        # A target given to one reaches all at once (bursts go to every address).
        made[3][1].set_target()
        made[3][0].announce_target()
        want = made[3][1].target
        assert want is not None
        await until(lambda: all(h.target is not None and h.target.version == want.version for _, h in made), 2.0,
                    "every endpoint to adopt the target")
        assert all(not g.stats.rejected and g.stats.host_errors == 0 for g, _ in made)
    finally:
        for g, _ in made:
            await g.close()
