"""Real processes: five rovers on loopback multicast, and four rovers on four network hosts."""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable, Sequence
from typing import Any

from tests.netns import Hosts

from .conftest import KEY_HEX, Child, free_port, unique_group

DROPOUT_S = 1.5


def lists(peers: Sequence[str], lost: Sequence[str] = ()) -> Callable[[dict[str, Any]], bool]:
    want, want_lost = set(peers), set(lost)

    def pred(ev: dict[str, Any]) -> bool:
        if ev["ev"] != "peers":
            return False
        fresh = set(ev["peers"]) - set(ev["lost"])
        return want <= fresh and want_lost <= set(ev["lost"])

    return pred


def adopted(version: Sequence[Any]) -> Callable[[dict[str, Any]], bool]:
    return lambda ev: ev["ev"] == "target" and ev["version"] == list(version)


def originate(child: Child, timeout: float = 3.0) -> tuple[list[Any], float]:
    n = len(child.events)
    child.send(op="target")
    ev = child.wait_for(lambda e: e["ev"] == "originated" and child.events.index(e) >= n, timeout)
    assert ev is not None, f"{child.name} did not originate a target: {''.join(child.stderr_tail)}"
    return ev["version"], ev["t"]


def propagation(children: Sequence[Child], origin: Child, timeout: float) -> list[float]:
    """Seconds from origination on ``origin`` to adoption on each other child."""
    version, t0 = originate(origin)
    out = []
    for c in children:
        if c is origin:
            continue
        ev = c.wait_for(adopted(version), timeout)
        assert ev is not None, f"{c.name} did not adopt {version} within {timeout} s"
        out.append(ev["t"] - t0)
    return out


def test_five_rovers_on_loopback(spawn: Callable[..., Child]) -> None:
    group, port = unique_group(), free_port()
    args = ("--key", KEY_HEX, "--group", group, "--port", str(port), "--interface", "127.0.0.1",
            "--dropout", str(DROPOUT_S))
    ids = [f"r{i}" for i in range(5)]
    rovers = [spawn(i, *args) for i in ids]
    for r in rovers:
        assert r.wait_for(lambda e: e["ev"] == "ready", 15) is not None, f"{r.name}: {''.join(r.stderr_tail)}"
    t_ready = time.time()
    for r in rovers:
        ev = r.wait_for(lists([i for i in ids if i != r.name]), 3.0)
        assert ev is not None, f"{r.name} does not list all its peers within 3 s"
    listed_s = max(r.wait_for(lists([i for i in ids if i != r.name]), 0)["t"] for r in rovers) - t_ready  # type: ignore[index]
    assert listed_s < 3.0

    delays = propagation(rovers, rovers[0], 1.0)
    assert max(delays) < 1.0, delays
    print(f"\n5 rovers: listed in {max(listed_s, 0):.2f} s; target propagation median "
          f"{statistics.median(delays) * 1e3:.1f} ms, max {max(delays) * 1e3:.1f} ms")

    # kill -9 two of them: the rest mark them lost after the dropout time and keep working.
    t_kill = time.time()
    for r in rovers[3:]:
        r.kill()
    for r in rovers[:3]:
        ev = r.wait_for(lists([i for i in ids[:3] if i != r.name], lost=ids[3:]), DROPOUT_S + 6.0)
        assert ev is not None, f"{r.name} did not mark r3, r4 lost"
        # Not before the dropout time from the last heartbeat, which went out up to 0.6 s before the
        # kill (2 Hz, +- 20 %), or later than due on a loaded machine: never at once.
        assert ev["t"] - t_kill >= DROPOUT_S - 1.0
    delays = propagation(rovers[:3], rovers[1], 1.0)
    assert max(delays) < 1.0
    for r in rovers[:3]:
        s = r.stats()["stats"]
        assert s["host_errors"] == 0 and s["rejected"].get("internal", 0) == 0
        assert r.proc.poll() is None

    # r3 restarts (a new process, a new boot id, no memory): it catches up by itself and the
    # others take it back.
    latest = rovers[1].wait_for(lambda e: e["ev"] == "originated", 0)
    assert latest is not None
    t_restart = time.time()
    again = spawn("r3", *args)
    assert again.wait_for(adopted(latest["version"]), 8.0) is not None, "a restarted rover did not catch up"
    for r in rovers[:3]:
        assert r.wait_for(lambda e: lists(["r3"])(e) and e["t"] > t_restart, 5.0) is not None


def test_wrong_key_rover_changes_nothing(spawn: Callable[..., Child]) -> None:
    group, port = unique_group(), free_port()
    common = ("--group", group, "--port", str(port), "--interface", "127.0.0.1")
    good = [spawn(f"g{i}", "--key", KEY_HEX, *common) for i in range(2)]
    evil = spawn("evil", "--key", "ee" * 32, *common)
    for r in (*good, evil):
        assert r.wait_for(lambda e: e["ev"] == "ready", 15) is not None
    assert good[0].wait_for(lists(["g1"]), 3.0) is not None
    originate(evil)
    time.sleep(1.0)
    for g in good:
        s = g.stats()
        assert "evil" not in s["peers"]
        assert s["stats"]["rejected"].get("auth_failed", 0) > 0
        assert not any(e["ev"] == "target" for e in g.events)


# ----------------------------------------------------------------------------- namespaces


def test_four_hosts_link_down_and_catch_up(make_hosts: Callable[[int], Hosts], spawn: Callable[..., Child]) -> None:
    hosts = make_hosts(4)
    group, port = unique_group(), free_port()
    ids = [f"h{i}" for i in range(4)]
    rovers = [
        spawn(ids[i], "--key", KEY_HEX, "--group", group, "--port", str(port), "--interface", hosts.addrs[i],
              "--dropout", str(DROPOUT_S), prefix=hosts.exec_prefix(i))
        for i in range(4)
    ]
    for r in rovers:
        assert r.wait_for(lambda e: e["ev"] == "ready", 15) is not None, f"{r.name}: {''.join(r.stderr_tail)}"
    for r in rovers:
        assert r.wait_for(lists([i for i in ids if i != r.name]), 3.0) is not None, \
            f"{r.name}: multicast did not cross the bridge; {''.join(r.stderr_tail)}"
    first = propagation(rovers, rovers[0], 1.0)
    assert max(first) < 1.0

    hosts.link(3, up=False)
    for r in rovers[:3]:
        assert r.wait_for(lists([i for i in ids[:3] if i != r.name], lost=["h3"]), DROPOUT_S + 6.0) is not None, \
            f"{r.name} did not mark h3 lost"
    version, _ = originate(rovers[1])
    for r in rovers[:3]:
        assert r.wait_for(adopted(version), 1.0) is not None
    time.sleep(0.5)
    assert rovers[3].wait_for(adopted(version), 0) is None  # really cut off
    assert rovers[3].proc.poll() is None  # and still running

    t_up = time.time()
    hosts.link(3, up=True)
    ev = rovers[3].wait_for(adopted(version), 5.0)
    assert ev is not None, "h3 did not adopt the target it missed within 5 s of its link coming back"
    print(f"\nnetns: h3 caught up {ev['t'] - t_up:.2f} s after link up")
    for r in rovers[:3]:
        assert r.wait_for(lambda e, n=r.name: lists(["h3"])(e) and e["t"] > t_up, 3.0) is not None
