"""Zenoh against the unicast gossip path, on this machine's loopback: ``python -m tests.deploy.measure_zenoh``.

    python -m tests.deploy.measure_zenoh --rovers 8 16 --rounds 2 --seconds 20 --targets 20

Optional: it needs ``eclipse-zenoh`` (from the package registry, ``pip install eclipse-zenoh``)
in the environment the project runs in. Zenoh is not a dependency of the project; this script
is how the question "would a routed transport do better where there is no multicast and no
DNS?" was answered, and how to answer it again.

Every rover is the reference gossip host (``rover_agent.comms.testing``: a real ``Gossip``
around a ``MemoryHost``) in a process of its own, so each path carries the same sealed STATE
(551 bytes at K = 10 in wire protocol 3, when this was measured; 2 Hz with jitter) and every datagram that arrives goes through the
same open, seal check, replay guard and dispatch as in the daemon. Only what carries the bytes
differs:

- ``udp``: the project's unicast path, every rover listing every other (``--peer``);
- ``zenoh-peer``: Zenoh peer mode over TCP, each rover listening on its own port and given
  every other's as connect endpoints, multicast scouting off (a VPN with fixed addresses);
- ``zenoh-client``: Zenoh client mode, every rover connected to one router process (a base
  station), multicast scouting off. The router is zenoh-python's own session in ``router``
  mode.

Under Zenoh, ``Gossip`` runs unchanged over a small transport (``ZenohTransport``) that
stands where its UDP socket stands: each ``sendto`` of a datagram for everyone is one put on
one key expression per team, and each sample that arrives is handed to
``Gossip.handle_datagram``, the project's seal kept end to end.

For each transport and swarm size (runs interleaved, order reversed every round) it starts N
rovers, waits until each lists every other, lets them run ``--seconds`` and then sends
``--targets`` one-off targets from rovers in turn, and prints one JSON object with, per run:

- ``cpu_us_per_msg``: CPU of a rover process (every thread: Zenoh's own included; sending,
  timers and keep-alives included) over the STATE datagrams it received, median over rovers;
  ``cpu_percent``: the same CPU as a share of one core;
- ``rss_mb``: resident memory per rover process at the end, median;
- ``wire``: bytes a second a rover sends and receives on the wire, median over rovers: for
  UDP from the gossip counters plus 28 bytes of IPv4 and UDP header per datagram; for Zenoh
  from the kernel's counters of each TCP connection of the process (``ss -tinp``: payload,
  retransmissions and pure ACKs included) plus 52 bytes of IPv4 and TCP header per segment;
- ``propagation_ms``: time from a target's origin to its adoption by every other rover,
  median and max over every (target, rover) pair;
- for ``zenoh-client``, the router's CPU share of a core, RSS and wire bytes;
- ``load``: the load average at the start and at the end of the run.

Before the runs, ``zenoh_rss_mb`` says what Zenoh alone adds to a process that already holds
the gossip: resident MB after importing it, and after opening a peer session.

The figures depend on what else runs here; they are for people, not assertions. Not
collected by pytest (no ``test_`` prefix).
"""

from __future__ import annotations

import argparse
import asyncio
import functools
import json
import os
import random
import re
import socket
import statistics
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from rover_agent.comms import testing
from rover_agent.comms.gossip import Gossip
from rover_agent.comms.testing import KEY_HEX, Child, free_port, host_argv, unique_group

ROOT = Path(__file__).resolve().parents[2]
TRANSPORTS = ("udp", "zenoh-peer", "zenoh-client")
UDP_HEADER = 28  # IPv4 20 + UDP 8
TCP_HEADER = 52  # IPv4 20 + TCP 20 + the timestamps option 12 (Linux's default)


# ----------------------------------------------------------------------------- the rover's side


class ZenohTransport:
    """Where ``Gossip``'s datagram transport stands: ``sendto`` publishes the sealed bytes on
    the team's key expression (the address is ignored: every datagram gossip sends is for
    everyone or, in multicast mode, for the group), and every sample from another session is
    handed to ``on_datagram`` on the event loop's thread, as a socket's datagram would be."""

    def __init__(self, config: str, key_expr: str, on_datagram: Callable[[bytes, Any], None],
                 loop: asyncio.AbstractEventLoop) -> None:
        import zenoh

        self._session: Any = zenoh.open(zenoh.Config.from_json5(config))  # its stubs leave close() untyped
        self._publisher: Any = self._session.declare_publisher(key_expr)

        def arrived(sample: Any) -> None:
            loop.call_soon_threadsafe(on_datagram, sample.payload.to_bytes(), None)

        self._subscriber: Any = self._session.declare_subscriber(key_expr, arrived, allowed_origin=zenoh.Locality.REMOTE)

    def sendto(self, data: bytes, addr: Any = None) -> None:
        self._publisher.put(data)

    def get_extra_info(self, name: str, default: Any = None) -> Any:
        return default

    def close(self) -> None:
        self._subscriber.undeclare()
        self._publisher.undeclare()
        self._session.close()


class ZenohGossip(Gossip):
    """``Gossip`` with its socket replaced by a ``ZenohTransport`` (configured in multicast
    mode, so it sends each datagram once, to "the group", and Zenoh fans it out)."""

    zenoh_config = "{}"  # set by the child's entry point before the reference host starts

    async def start(self) -> None:
        loop = asyncio.get_running_loop()
        key_expr = f"rover-agent/gossip/{self.config.team}"
        self._transport = ZenohTransport(self.zenoh_config, key_expr, self.handle_datagram, loop)  # type: ignore[assignment]
        self._spawn(self._state_loop(), "state")
        self._spawn(self._sweep_loop(), "sweep")


def zenoh_config(mode: str, *, listen: Sequence[str] = (), connect: Sequence[str] = ()) -> str:
    """A Zenoh configuration (JSON5): ``mode``, endpoints, and no multicast scouting."""
    return json.dumps({"mode": mode, "listen": {"endpoints": list(listen)}, "connect": {"endpoints": list(connect)},
                       "scouting": {"multicast": {"enabled": False}}})


def run_rover(config: str, argv: Sequence[str]) -> None:
    """The reference gossip host program over Zenoh: the same host, the same requests and events."""
    ZenohGossip.zenoh_config = config
    testing.Gossip = ZenohGossip  # type: ignore[attr-defined]
    testing.main(argv)


def run_router(endpoint: str) -> None:
    """A Zenoh router (a base station's) in this process until stdin closes or says quit."""
    import zenoh

    session: Any = zenoh.open(zenoh.Config.from_json5(zenoh_config("router", listen=[endpoint])))
    print(json.dumps({"ev": "ready", "t": time.time()}), flush=True)
    for line in sys.stdin:
        if '"quit"' in line:
            break
    session.close()


_FOOTPRINT = r"""
import json, time
from pathlib import Path
def rss():
    return int(Path("/proc/self/status").read_text().split("VmRSS:")[1].split()[0]) / 1024
import rover_agent.comms.testing
base = rss()
import zenoh
imported = rss()
s = zenoh.open(zenoh.Config.from_json5(
    '{mode: "peer", listen: {endpoints: ["tcp/127.0.0.1:0"]}, scouting: {multicast: {enabled: false}}}'))
time.sleep(2)
print(json.dumps({"gossip_process": round(base, 1), "import": round(imported - base, 1),
                  "session": round(rss() - base, 1)}))
s.close()
"""


def zenoh_footprint() -> dict[str, float]:
    """Resident MB of a process holding the gossip, and what importing Zenoh and opening a session add."""
    out = subprocess.run([sys.executable, "-c", _FOOTPRINT], capture_output=True, text=True, check=True, cwd=ROOT,
                         timeout=60)
    return dict(json.loads(out.stdout))


# ----------------------------------------------------------------------------- the parent's side


def free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def own_argv(*args: str) -> list[str]:
    return [sys.executable, "-m", "tests.deploy.measure_zenoh", *args]


def tcp_counters() -> dict[int, dict[str, int]]:
    """Per process id: the sum over its established TCP connections of the kernel's byte and
    segment counters (``ss -tinp``)."""
    out = subprocess.run(["ss", "-tinpH", "state", "established"], capture_output=True, text=True, check=True).stdout
    totals: dict[int, dict[str, int]] = {}
    pid: int | None = None
    for line in out.splitlines():
        m = re.search(r"pid=(\d+)", line)
        if m:
            pid = int(m.group(1))
        if pid is None or ("bytes_" not in line and "segs_" not in line):
            continue
        row = totals.setdefault(pid, {"bytes_sent": 0, "bytes_received": 0, "segs_out": 0, "segs_in": 0})
        for key in row:
            c = re.search(rf"\b{key}:(\d+)", line)
            if c:
                row[key] += int(c.group(1))
        pid = None
    return totals


def _expect(kid: Child, pred: Callable[[dict[str, Any]], bool], timeout: float, what: str) -> dict[str, Any]:
    ev = kid.wait_for(pred, timeout)
    if ev is None:
        raise RuntimeError(f"{kid.name} not {what} within {timeout} s: {''.join(kid.stderr_tail)}")
    return ev


def _newer(kid: Child, after: int, kind: str, e: dict[str, Any]) -> bool:
    return bool(e["ev"] == kind and kid.events.index(e) >= after)


def _adopted(version: Any, e: dict[str, Any]) -> bool:
    return bool(e["ev"] == "target" and e["version"] == version)


def _rover_argvs(transport: str, n: int, router: str) -> list[list[str]]:
    common = ("--key", KEY_HEX, "--interface", "127.0.0.1")
    if transport == "udp":
        ports = [free_port() for _ in range(n)]
        return [host_argv(f"r{i:02d}", *common, "--bind", "127.0.0.1", "--port", str(ports[i]),
                          *[a for j in range(n) if j != i for a in ("--peer", f"127.0.0.1:{ports[j]}")])
                for i in range(n)]
    # Zenoh: gossip in multicast mode (one send per datagram); group and port are never used.
    gossip = (*common, "--group", unique_group(), "--port", str(free_port()))
    if transport == "zenoh-peer":
        eps = [f"tcp/127.0.0.1:{free_tcp_port()}" for _ in range(n)]
        configs = [zenoh_config("peer", listen=[eps[i]], connect=[e for j, e in enumerate(eps) if j != i])
                   for i in range(n)]
    else:
        configs = [zenoh_config("client", connect=[router])] * n
    return [own_argv("rover", configs[i], "--id", f"r{i:02d}", *gossip) for i in range(n)]


def measure(transport: str, n: int, seconds: float, targets: int) -> dict[str, Any]:
    """One run (see the module's docstring)."""
    from .measure_footprint import cpu_s, memory_kb  # the parent's only: a rover process must not load it

    load0 = os.getloadavg()
    router: Child | None = None
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    if transport == "zenoh-client":
        router = Child("router", own_argv("router", endpoint), cwd=ROOT)
        _expect(router, lambda e: e["ev"] == "ready", 30, "ready")
    kids = [Child(argv[argv.index("--id") + 1], argv, cwd=ROOT) for argv in _rover_argvs(transport, n, endpoint)]
    try:
        for k in kids:
            _expect(k, lambda e: e["ev"] == "ready", 60, "ready")
        t_up = time.monotonic()
        for k in kids:
            _expect(k, lambda e: e["ev"] == "peers" and len(e["peers"]) >= n - 1, 60, f"listing {n - 1} peers")
        listing_s = time.monotonic() - t_up
        time.sleep(3.0)  # past the first bursts of connections and resends

        pids = [k.proc.pid for k in kids] + ([router.proc.pid] if router else [])
        c0, s0, w0, t0 = [cpu_s(p) for p in pids], [k.stats()["stats"] for k in kids], tcp_counters(), time.monotonic()
        time.sleep(seconds)
        c1, s1, w1, t1 = [cpu_s(p) for p in pids], [k.stats()["stats"] for k in kids], tcp_counters(), time.monotonic()
        dt = t1 - t0
        rss = [memory_kb(p)["rss"] / 1024 for p in pids]

        per_msg, cpu_pct, up, down = [], [], [], []
        for i, (a, b) in enumerate(zip(s0, s1, strict=True)):
            received = b["packets_in"] - a["packets_in"]
            per_msg.append((c1[i] - c0[i]) / max(1, received) * 1e6)
            cpu_pct.append(100 * (c1[i] - c0[i]) / dt)
            if transport == "udp":
                up.append((b["bytes_out"] - a["bytes_out"] + UDP_HEADER * (b["packets_out"] - a["packets_out"])) / dt)
                down.append((b["bytes_in"] - a["bytes_in"] + UDP_HEADER * received) / dt)
            else:
                tx, rx = _tcp_rates(w0, w1, pids[i], dt)
                up.append(tx)
                down.append(rx)
        received_per_s = statistics.median((b["packets_in"] - a["packets_in"]) / dt for a, b in zip(s0, s1, strict=True))

        delays: list[float] = []
        for rep in range(targets):
            origin = kids[rep % n]
            m = len(origin.events)
            origin.send(op="target")
            ev = _expect(origin, functools.partial(_newer, origin, m, "originated"), 5, "originating a target")
            for k in kids:
                if k is not origin:
                    got = _expect(k, functools.partial(_adopted, ev["version"]), 10, f"adopting {ev['version']}")
                    delays.append(got["t"] - ev["t"])
            time.sleep(0.3 + random.uniform(0, 0.2))
        result: dict[str, Any] = {
            "transport": transport, "rovers": n, "listing_each_other_s": round(listing_s, 1),
            "received_per_s": round(received_per_s, 1),
            "cpu_us_per_msg": round(statistics.median(per_msg), 1),
            "cpu_percent": round(statistics.median(cpu_pct), 2),
            "rss_mb": round(statistics.median(rss[:n]), 1),
            "wire": {"sent_bytes_per_s": round(statistics.median(up)), "received_bytes_per_s": round(statistics.median(down))},
            "propagation_ms": {"samples": len(delays), "median": round(statistics.median(delays) * 1e3, 1),
                               "max": round(max(delays) * 1e3, 1)},
        }
        if router is not None:
            tx, rx = _tcp_rates(w0, w1, router.proc.pid, dt)
            result["router"] = {"cpu_percent": round(100 * (c1[-1] - c0[-1]) / dt, 2), "rss_mb": round(rss[-1], 1),
                                "sent_bytes_per_s": round(tx), "received_bytes_per_s": round(rx)}
        result["load"] = [round(x, 2) for x in (*load0[:1], os.getloadavg()[0])]
        return result
    finally:
        for k in kids:
            k.stop()
        if router is not None:
            router.stop()


def _tcp_rates(w0: dict[int, dict[str, int]], w1: dict[int, dict[str, int]], pid: int, dt: float) -> tuple[float, float]:
    """Bytes a second one process sent and received on the wire over its TCP connections."""
    zero = {"bytes_sent": 0, "bytes_received": 0, "segs_out": 0, "segs_in": 0}
    a, b = w0.get(pid, zero), w1.get(pid, zero)
    tx = b["bytes_sent"] - a["bytes_sent"] + TCP_HEADER * (b["segs_out"] - a["segs_out"])
    rx = b["bytes_received"] - a["bytes_received"] + TCP_HEADER * (b["segs_in"] - a["segs_in"])
    return tx / dt, rx / dt


def main(argv: Sequence[str] | None = None) -> None:
    args = list(sys.argv[1:] if argv is None else argv)
    if args[:1] == ["rover"]:
        run_rover(args[1], args[2:])
        return
    if args[:1] == ["router"]:
        run_router(args[1])
        return
    ap = argparse.ArgumentParser(prog="python -m tests.deploy.measure_zenoh", description=__doc__.splitlines()[0])
    ap.add_argument("--rovers", type=int, nargs="+", default=[8, 16])
    ap.add_argument("--rounds", type=int, default=2, help="runs of each transport and size, interleaved")
    ap.add_argument("--seconds", type=float, default=20.0, help="the steady window measured for CPU and bytes")
    ap.add_argument("--targets", type=int, default=20, help="one-off targets sent per run, for propagation")
    ap.add_argument("--transports", nargs="+", choices=TRANSPORTS, default=list(TRANSPORTS))
    opts = ap.parse_args(args)
    footprint = zenoh_footprint()
    print(json.dumps({"zenoh_rss_mb": footprint}), file=sys.stderr, flush=True)
    runs = []
    for r in range(opts.rounds):
        for n in opts.rovers:
            for transport in opts.transports if r % 2 == 0 else reversed(opts.transports):
                run = measure(transport, n, opts.seconds, opts.targets)
                print(json.dumps(run), file=sys.stderr, flush=True)
                runs.append(run)
    print(json.dumps({"zenoh_rss_mb": footprint, "runs": runs}, indent=1))


if __name__ == "__main__":
    main()
