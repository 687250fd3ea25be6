"""Real ``rover-agent run`` daemons in a swarm: loopback multicast, network namespaces, attacks.

Every daemon runs the embedded simulated rover and the real gossip over real UDP, each on a
multicast group and port of its own test. Times are read from the daemons' JSON logs (wall
clock, millisecond stamps, one host) and from their ``status.json``.
"""

from __future__ import annotations

import signal
import statistics
import time
from typing import Any

from rover_agent.testing import drawing, give_target, lists_all, propagation
from tests.netns import Hosts

from .conftest import Daemon, Recorder, Swarm, wait_for

DROPOUT_S = 3.0


def heard_all_at(d: Daemon, others: list[str]) -> float | None:
    """Wall-clock time at which ``d`` had heard every one of ``others`` (from its log)."""
    seen: dict[str, float] = {}
    for doc in d.log():
        msg = doc["msg"]
        if msg.startswith("peer ") and (" heard" in msg or " back" in msg):
            seen.setdefault(msg.split()[1], doc["t"])
    if not all(o in seen for o in others):
        return None
    return max(seen[o] for o in others)


def test_five_daemons_on_loopback(swarm: Swarm) -> None:
    ids = [f"r{i}" for i in range(5)]
    rovers = [swarm.start(i, dropout_s=DROPOUT_S) for i in ids]
    swarm.wait_up(rovers)
    t_up = time.time()  # every daemon has written its first status.json by now

    # All list each other within 3 s of the last one coming up.
    for d in rovers:
        others = [i for i in ids if i != d.id]
        wait_for(lambda d=d, o=others: heard_all_at(d, o), 3.0 + 1.0, f"{d.id} hearing all its peers\n{d.tail()}")
    listed = max(heard_all_at(d, [i for i in ids if i != d.id]) or 0.0 for d in rovers) - t_up  # type: ignore[operator]
    assert listed < 3.0, f"peers listed after {listed:.2f} s"
    for d in rovers:
        wait_for(lambda d=d: lists_all(d, [i for i in ids if i != d.id]), 2.0, f"{d.id} status listing its peers")

    # A target given to one is active on all within 1 s; three rounds, from three rovers.
    delays: list[float] = []
    for n, (origin, corner) in enumerate(((0, "ne"), (2, "sw"), (4, "nw"))):
        version = give_target(rovers[origin], f"t{n}", corner)
        delays += propagation(version, rovers[origin], [d for d in rovers if d is not rovers[origin]], 5.0)
    print(f"\n5 daemons: peers listed {max(listed, 0.0):.2f} s after start; target propagation over "
          f"{len(delays)} adoptions: median {statistics.median(delays) * 1e3:.0f} ms, max {max(delays) * 1e3:.0f} ms")
    assert max(delays) < 1.0, delays
    for d in rovers:
        wait_for(lambda d=d: d.target() == version and d.status()["target"]["active"], 2.0, f"{d.id} status target")

    # Team fusion: every rover steers with its four teammates' coverage.
    wait_for(lambda: all(d.status()["team_size"] == 5 for d in rovers), 5.0, "team of five fused")

    # kill -9 two: the rest mark them lost after the dropout time and keep running.
    t_kill = time.time()
    for d in rovers[3:]:
        d.kill()
    survivors = rovers[:3]
    uptimes = {d.id: d.status()["uptime_s"] for d in survivors}  # type: ignore[index]
    for d in survivors:
        wait_for(lambda d=d: all(d.peers()[i]["lost"] for i in ("r3", "r4")), DROPOUT_S + 8.0,
                 f"{d.id} marking r3, r4 lost\n{d.tail()}")
    t_lost = time.time()
    assert t_lost - t_kill >= DROPOUT_S - 0.5, "peers were marked lost before the dropout time"
    for d in survivors:
        s = d.status()
        assert d.alive() and s is not None
        assert s["uptime_s"] > uptimes[d.id], f"{d.id} status.json stopped updating"
        fresh = [p["id"] for p in s["peers"] if not p["lost"]]
        assert sorted(fresh) == sorted(i for i in ("r0", "r1", "r2") if i != d.id)
        assert s["gossip"]["host_errors"] == 0 and s["gossip"]["rejected"].get("internal", 0) == 0
    wait_for(lambda: all(d.status()["team_size"] == 3 for d in survivors), 3.0, "fusion without the lost")
    # ... and the three that remain still work as a swarm.
    version2 = give_target(rovers[1], "t2", "sw")
    assert max(propagation(version2, rovers[1], [rovers[0], rovers[2]], 5.0)) < 1.0


def test_four_hosts_link_down_and_catch_up(swarm: Swarm, hosts4: Hosts) -> None:
    ids = [f"h{i}" for i in range(4)]
    rovers = [swarm.start(ids[i], interface=hosts4.addrs[i], dropout_s=DROPOUT_S, prefix=hosts4.exec_prefix(i))
              for i in range(4)]
    swarm.wait_up(rovers)
    for d in rovers:
        wait_for(lambda d=d: lists_all(d, [i for i in ids if i != d.id]), 6.0,
                 f"{d.id}: multicast crossing the bridge\n{d.tail()}")
    first = give_target(rovers[0], "t1", "ne")
    assert max(propagation(first, rovers[0], rovers[1:], 5.0)) < 1.0

    hosts4.link(3, up=False)
    for d in rovers[:3]:
        wait_for(lambda d=d: d.peers()["h3"]["lost"], DROPOUT_S + 8.0, f"{d.id} marking h3 lost")
    second = give_target(rovers[1], "t2", "sw")
    propagation(second, rovers[1], [rovers[0], rovers[2]], 3.0)
    time.sleep(1.0)
    assert rovers[3].target() == first and rovers[3].adopted_at(second) is None  # really cut off
    assert rovers[3].alive()

    t_up = time.time()
    hosts4.link(3, up=True)
    t = wait_for(lambda: rovers[3].adopted_at(second), 5.0,
                 f"h3 adopting {second} within 5 s of link up\n{rovers[3].tail()}")
    print(f"\nnetns: h3 adopted the target it missed {t - t_up:.2f} s after its link came back")
    assert t - t_up < 5.0
    for d in rovers[:3]:
        wait_for(lambda d=d: not d.peers()["h3"]["lost"], 5.0, f"{d.id} taking h3 back")


def test_wrong_key_and_replayed_packets_change_nothing(swarm: Swarm, recorder: Recorder) -> None:
    good = [swarm.start(f"g{i}") for i in range(3)]
    evil = swarm.start("evil", key="ee" * 32)
    swarm.wait_up([*good, evil])
    for d in good:
        wait_for(lambda d=d: lists_all(d, [g.id for g in good if g is not d]), 6.0, f"{d.id} listing its team")

    # Record the good swarm adopting a first target, then move on to a second.
    recorder.drain()
    old = give_target(good[0], "t1", "ne")
    recorder.record(2.0)
    recorded = list(recorder.packets)
    assert len(recorded) > 20
    new = give_target(good[1], "t2", "sw")
    propagation(new, good[1], [good[0], good[2]], 5.0)
    assert old != new

    # The rover with the wrong key gives a target of its own; replay every recorded packet.
    evil.drop("evil", drawing("nw"))
    wait_for(lambda: evil.target() is not None, 5.0, "evil taking its own target")
    for d in good:  # status.json is written once a second: let it show the settled state first
        wait_for(lambda d=d: d.target() == new, 3.0, f"{d.id} status showing {new}")
    before = {d.id: _fingerprint(d) for d in good}
    recorder.replay(recorded)
    time.sleep(2.5)

    for d in good:
        s = d.status()
        assert s is not None and _fingerprint(d) == before[d.id], f"{d.id} changed: {before[d.id]} -> {_fingerprint(d)}"
        assert d.target() == new
        assert "evil" not in d.peers()
        rejected = s["gossip"]["rejected"]
        assert rejected.get("auth_failed", 0) > 0, rejected
        assert rejected.get("replay", 0) > 0, rejected
        assert s["gossip"]["host_errors"] == 0
    print(f"\nrejections on g0: {good[0].status()['gossip']['rejected']}")  # type: ignore[index]

    # Leaving the swarm is part of a clean stop: SIGTERM still exits 0 within 2 s.
    t0 = time.monotonic()
    good[2].proc.send_signal(signal.SIGTERM)
    assert good[2].proc.wait(timeout=5) == 0 and time.monotonic() - t0 < 2.0


def _fingerprint(d: Daemon) -> tuple[Any, ...]:
    s = d.status()
    assert s is not None
    return (s["target"]["version"], s["target"]["origin"], s["target"]["digest"], s["command"], s["command_version"],
            tuple((m["id"], m["version"]) for m in s["markers"]))
