"""A minimal rover for exercising gossip across real processes and hosts.

``python -m rover_agent.comms._selftest --id r1 --team a --interface 127.0.0.1 ...`` runs one
gossip endpoint with an in-memory host and speaks JSON lines: events on stdout (``ready``,
``peers``, ``target``, ``command``, ``stats``), requests on stdin (``{"op": "target"}``,
``{"op": "command", "action": "stop"}``, ``{"op": "stats"}``, ``{"op": "quit"}``). Wall-clock
stamps in events let a parent on the same host measure propagation times.

``MemoryHost`` is also the reference ``GossipHost``: what the daemon must do, without disk.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import sys
import time
from collections.abc import Callable, Sequence
from typing import Any

from .gossip import Gossip, GossipConfig, command_newer, next_version
from .wire import (
    CommandAction,
    CommandMsg,
    DetectionMsg,
    MarkerMsg,
    StateMsg,
    TargetMsg,
    Version,
    parse_key,
)


class MemoryHost:
    """Keeps target, command, markers, detections and peers in memory; adopts only newer."""

    def __init__(self, rover_id: str, team: str, *, K: int = 10, on_event: Callable[[dict[str, Any]], None] | None = None) -> None:
        self.id = rover_id
        self.team = team
        self.K = K
        self.target: TargetMsg | None = None
        self.command: CommandMsg | None = None
        self.markers: dict[str, MarkerMsg] = {}
        self.detections: dict[tuple[str, int], DetectionMsg] = {}
        self.peer_states: dict[str, StateMsg] = {}
        self.lost: set[str] = set()
        self.changes = 0  # how many times any adopted state changed
        self.emit = on_event or (lambda ev: None)
        self.ck = tuple(0.01 * i for i in range(K * K))
        self._listed: set[str] = set()

    # -------------------------------------------------------------- GossipHost

    def local_state(self) -> StateMsg:
        return StateMsg(
            sender=self.id, team=self.team, send_time=time.monotonic(), x=10.0, y=20.0, lat=40.0, lon=-80.0,
            battery=0.9, mode=self.command.action.name.lower() if self.command else "run",
            target_version=self.target.version if self.target else Version(),
            command_version=self.command.version if self.command else Version(),
            coverage_s=1.0, K=self.K, ck=self.ck,
        )

    def current_target(self) -> TargetMsg | None:
        return self.target

    def current_command(self) -> CommandMsg | None:
        return self.command

    def current_markers(self) -> Sequence[MarkerMsg]:
        return list(self.markers.values())

    def current_detections(self) -> Sequence[DetectionMsg]:
        return list(self.detections.values())

    def on_peer_state(self, msg: StateMsg, arrived: float) -> None:
        self.peer_states[msg.sender] = msg
        if msg.sender in self.lost or msg.sender not in self._listed:
            self.lost.discard(msg.sender)
            self._peers_event()

    def on_peer_lost(self, peer_id: str) -> None:
        self.lost.add(peer_id)
        self._peers_event()

    def on_target(self, msg: TargetMsg) -> bool:
        if msg.team != self.team or (self.target is not None and msg.version <= self.target.version):
            return False
        self.target = msg
        self.changes += 1
        self.emit({"ev": "target", "version": [msg.version.counter, msg.version.origin], "t": time.time()})
        return True

    def on_command(self, msg: CommandMsg) -> bool:
        if msg.team != self.team or not command_newer(msg, self.command):
            return False
        self.command = msg
        self.changes += 1
        self.emit({"ev": "command", "action": msg.action.name.lower(),
                   "version": [msg.version.counter, msg.version.origin], "t": time.time()})
        return True

    def on_marker(self, msg: MarkerMsg) -> bool:
        old = self.markers.get(msg.id)
        if msg.team != self.team or (old is not None and msg.version <= old.version):
            return False
        self.markers[msg.id] = msg
        self.changes += 1
        return True

    def on_detection(self, msg: DetectionMsg) -> bool:
        key = (msg.detector, msg.tag_id)
        old = self.detections.get(key)
        if msg.team != self.team or (old is not None and msg.version <= old.version):
            return False
        self.detections[key] = msg
        self.changes += 1
        return True

    # -------------------------------------------------------------- local operator actions

    def set_target(self, phik: Sequence[float] | None = None) -> TargetMsg:
        """What an operator PUT on this rover does: next version, adopt."""
        v = next_version(self.target.version if self.target else None, self.id)
        k2 = self.K * self.K
        phik = tuple(phik) if phik is not None else tuple(1.0 / (1 + ((i * v.counter) % 7)) for i in range(k2))
        msg = TargetMsg(sender=self.id, team=self.team, version=v, K=self.K, lengths=(100.0, 50.0), phik=phik)
        self.on_target(msg)
        return msg

    def set_command(self, action: CommandAction) -> CommandMsg:
        v = next_version(self.command.version if self.command else None, self.id)
        msg = CommandMsg(sender=self.id, team=self.team, version=v, action=action)
        self.on_command(msg)
        return msg

    def _peers_event(self) -> None:
        self._listed = set(self.peer_states)
        self.emit({"ev": "peers", "peers": sorted(self.peer_states), "lost": sorted(self.lost), "t": time.time()})

    def snapshot(self) -> tuple[Any, ...]:
        """Everything adoption could change; equal snapshots mean nothing changed."""
        return (self.target, self.command, tuple(sorted(self.markers.items())),
                tuple(sorted(self.detections.items())), self.changes)


def _print(ev: dict[str, Any]) -> None:
    sys.stdout.write(json.dumps(ev) + "\n")
    sys.stdout.flush()


async def run(args: argparse.Namespace) -> None:
    host = MemoryHost(args.id, args.team, K=args.K, on_event=_print)
    peers = tuple((h, int(p)) for h, p in (s.rsplit(":", 1) for s in args.peer))
    cfg = GossipConfig(
        id=args.id, team=args.team, key=parse_key(args.key), group=args.group, port=args.port,
        interface=args.interface, ttl=args.ttl, peers=peers, bind_host=args.bind, insecure=args.insecure,
        state_rate_hz=args.rate, dropout_s=args.dropout, resolve_interval_s=args.resolve_interval,
    )
    gossip = Gossip(cfg, host)
    await gossip.start()
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    buf = b""

    def on_stdin() -> None:
        nonlocal buf
        try:
            chunk = os.read(sys.stdin.fileno(), 65536)
        except BlockingIOError:
            return
        if not chunk:
            loop.remove_reader(sys.stdin.fileno())
            stop.set()
            return
        buf += chunk
        while b"\n" in buf:
            line, buf = buf.split(b"\n", 1)
            if line.strip():
                handle(json.loads(line))

    def handle(req: dict[str, Any]) -> None:
        op = req.get("op")
        if op == "target":
            msg = host.set_target()
            _print({"ev": "originated", "version": [msg.version.counter, msg.version.origin], "t": time.time()})
            gossip.announce_target()
        elif op == "command":
            host.set_command(CommandAction[str(req["action"]).upper()])
            gossip.announce_command()
        elif op == "stats":
            _print({"ev": "stats", "stats": gossip.stats.snapshot(),
                    "peers": {p.id: {"lost": p.lost, "age": p.age()} for p in gossip.peers}, "t": time.time()})
        elif op == "quit":
            stop.set()

    os.set_blocking(sys.stdin.fileno(), False)
    loop.add_reader(sys.stdin.fileno(), on_stdin)
    _print({"ev": "ready", "id": args.id, "addr": list(gossip.local_address or ()), "t": time.time()})
    try:
        await stop.wait()
    finally:
        await gossip.close()


def main(argv: Sequence[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    ap.add_argument("--id", required=True)
    ap.add_argument("--team", default="a")
    ap.add_argument("--key", default=None, help="64 hex digits")
    ap.add_argument("--group", default="239.255.42.99")
    ap.add_argument("--port", type=int, default=47474)
    ap.add_argument("--interface", default="127.0.0.1")
    ap.add_argument("--ttl", type=int, default=1)
    ap.add_argument("--peer", action="append", default=[], help="HOST:PORT (unicast mode; a name = all its addresses)")
    ap.add_argument("--resolve-interval", type=float, default=5.0, help="seconds between lookups of peer names")
    ap.add_argument("--bind", default="0.0.0.0")
    ap.add_argument("--insecure", action="store_true")
    ap.add_argument("--rate", type=float, default=2.0)
    ap.add_argument("--dropout", type=float, default=60.0)
    ap.add_argument("--K", type=int, default=10)
    asyncio.run(run(ap.parse_args(argv)))


if __name__ == "__main__":
    main()
