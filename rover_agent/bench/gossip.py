"""Gossip figures on this host, behind ``rover-agent bench --gossip`` (one JSON object).

Every rover is the reference gossip host (``rover_agent.comms.testing``) in a process of its
own, on loopback multicast with a group and port of this run's own:

- target propagation to N local rovers (median, max over repeated targets), for 5 and 20;
- bytes/s sent per rover at the default rates (STATE at the rovers' K, 16);
- CPU of one rover receiving the STATE of 50 peers (simulated from one sender process).

It takes about two minutes; its numbers are for people, not assertions.
"""

from __future__ import annotations

import functools
import os
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from typing import Any

from ..comms.testing import KEY_HEX, Child, free_port, host_argv, unique_group
from ..control.basis import ROVER_K


def _start(n: int, *extra: str) -> list[Child]:
    group, port = unique_group(), free_port()
    args = ("--key", KEY_HEX, "--group", group, "--port", str(port), "--interface", "127.0.0.1", *extra)
    kids = [Child(f"r{i}", host_argv(f"r{i}", *args)) for i in range(n)]
    try:
        for k in kids:
            _expect(k, lambda e: e["ev"] == "ready", 60, "ready")
        for k in kids:
            _expect(k, lambda e: e["ev"] == "peers" and len(e["peers"]) >= n - 1, 20, f"listing {n - 1} peers")
    except BaseException:
        for k in kids:
            k.stop()
        raise
    return kids


def _originated(origin: Child, after: int, e: dict[str, Any]) -> bool:
    return bool(e["ev"] == "originated" and origin.events.index(e) >= after)


def _adopted(version: Any, e: dict[str, Any]) -> bool:
    return bool(e["ev"] == "target" and e["version"] == version)


def _expect(kid: Child, pred: Callable[[dict[str, Any]], bool], timeout: float, what: str) -> dict[str, Any]:
    ev = kid.wait_for(pred, timeout)
    if ev is None:
        raise RuntimeError(f"{kid.name} not {what} within {timeout} s: {''.join(kid.stderr_tail)}")
    return ev


def propagation(n: int, repeats: int = 10) -> dict[str, Any]:
    kids = _start(n)
    try:
        delays: list[float] = []
        for rep in range(repeats):
            origin = kids[rep % n]
            m = len(origin.events)
            origin.send(op="target")
            ev = _expect(origin, functools.partial(_originated, origin, m), 5, "originating a target")
            version, t0 = ev["version"], ev["t"]
            for k in kids:
                if k is not origin:
                    got = _expect(k, functools.partial(_adopted, version), 5, f"adopting {version}")
                    delays.append(got["t"] - t0)
            time.sleep(0.3)
        return {"rovers": n, "samples": len(delays), "median_ms": round(statistics.median(delays) * 1e3, 2),
                "max_ms": round(max(delays) * 1e3, 2)}
    finally:
        for k in kids:
            k.stop()


def bytes_per_second(n: int = 5, seconds: float = 20.0) -> dict[str, Any]:
    kids = _start(n)
    try:
        s0 = [k.stats()["stats"]["bytes_out"] for k in kids]
        t0 = time.monotonic()
        time.sleep(seconds)
        s1 = [k.stats()["stats"]["bytes_out"] for k in kids]
        dt = time.monotonic() - t0
        rates = [(b - a) / dt for a, b in zip(s0, s1, strict=True)]
        return {"rovers": n, "udp_payload_bytes_per_s": round(statistics.mean(rates), 1),
                "with_ip_udp_headers": round(statistics.mean(rates) * (1 + 28 / 542), 1)}
    finally:
        for k in kids:
            k.stop()


_SENDERS = r"""
import socket, sys, time, random
from rover_agent.comms.wire import Codec, StateMsg, new_boot_id
group, port, n, seconds = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), float(sys.argv[4])
codec = Codec(bytes.fromhex(sys.argv[5]))
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
s.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton("127.0.0.1"))
boots = [new_boot_id() for _ in range(n)]
K = int(sys.argv[6])
ck = tuple(random.random() for _ in range(K * K))
seq = 0
t_end = time.monotonic() + seconds
next_t = time.monotonic()
while time.monotonic() < t_end:
    seq += 1
    for i in range(n):
        m = StateMsg(sender=f"sim{i:02d}", team="a", boot_id=boots[i], seq=seq, K=K, ck=ck, x=float(i), y=1.0)
        s.sendto(codec.encode(m), (group, port))
    next_t += 0.5
    time.sleep(max(0.0, next_t - time.monotonic()))
"""


def _cpu_seconds(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def cpu_receiving(peers: int = 50, seconds: float = 20.0) -> dict[str, Any]:
    group, port = unique_group(), free_port()
    rx = Child("rx", host_argv("rx", "--key", KEY_HEX, "--group", group, "--port", str(port),
                               "--interface", "127.0.0.1"))
    try:
        _expect(rx, lambda e: e["ev"] == "ready", 30, "ready")
        idle0, t0 = _cpu_seconds(rx.proc.pid), time.monotonic()
        time.sleep(5)
        idle = (_cpu_seconds(rx.proc.pid) - idle0) / (time.monotonic() - t0)
        tx = subprocess.Popen([sys.executable, "-c", _SENDERS, group, str(port), str(peers), str(seconds + 2), KEY_HEX,
                               str(ROVER_K)])
        time.sleep(2)
        c0, t0 = _cpu_seconds(rx.proc.pid), time.monotonic()
        n0 = rx.stats()["stats"]["packets_in"]
        time.sleep(seconds)
        c1, t1 = _cpu_seconds(rx.proc.pid), time.monotonic()
        st = rx.stats()
        tx.wait(timeout=30)
        rate = (st["stats"]["packets_in"] - n0) / (t1 - t0)
        return {"peers": peers, "packets_in_per_s": round(rate, 1),
                "cpu_percent_of_one_core": round(100 * (c1 - c0) / (t1 - t0), 2),
                "idle_cpu_percent": round(100 * idle, 2), "peers_listed": len(st["peers"]),
                "rejected": st["stats"]["rejected"]}
    finally:
        rx.stop()


def figures() -> dict[str, Any]:
    """Every figure above, one after the other (never two swarms at once)."""
    return {
        "propagation_5": propagation(5),
        "propagation_20": propagation(20),
        "bytes_per_rover": bytes_per_second(),
        "cpu_50_peers": cpu_receiving(),
    }
