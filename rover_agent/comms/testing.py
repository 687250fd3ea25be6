"""The reference gossip host, for tests and benchmarks of the gossip: public and stable.

``MemoryHost`` is the reference ``GossipHost``: everything the daemon must do for the gossip
(keep target, command, markers, detections and peers; adopt only what is newer), in memory and
without disk, so a test of ``Gossip`` needs no daemon. In one process::

    from rover_agent.comms.gossip import Gossip, GossipConfig
    from rover_agent.comms.testing import MemoryHost, free_port, unique_group

    host = MemoryHost("r1", "a")
    gossip = Gossip(GossipConfig(id="r1", team="a", key=bytes(32), group=unique_group(),
                                 port=free_port(), interface="127.0.0.1"), host)
    await gossip.start()
    host.set_target()          # what an operator's PUT does: next version, adopted
    gossip.announce_target()   # ...and told to the team; a second host's ``target`` follows

Across real processes (and network namespaces), this module is also a program:
``python -m rover_agent.comms.testing --id r1 --team a --interface 127.0.0.1 ...`` runs one
gossip endpoint around a ``MemoryHost`` and speaks JSON lines: events on stdout (``ready``,
``peers``, ``target``, ``originated``, ``command``, ``stats``), requests on stdin
(``{"op": "target"}``, ``{"op": "command", "action": "stop"}``, ``{"op": "stats"}``,
``{"op": "quit"}``). Wall-clock stamps in events let a parent on the same host measure
propagation times. ``Child`` is the parent's side: it starts one such process (``host_argv``
builds its command line, optionally behind a prefix such as ``ip netns exec NS``), collects its
events on a thread, and waits for the one a test expects::

    kid = Child("r1", host_argv("r1", "--key", KEY_HEX, "--group", group, "--port", str(port)))
    try:
        assert kid.wait_for(lambda e: e["ev"] == "ready", 30) is not None
        kid.send(op="target")
    finally:
        kid.stop()

``free_port`` and ``unique_group`` give each test a port and multicast group of its own, so
tests running at the same time on one machine never hear each other.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import random
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from ..control.basis import ROVER_K
from ..vocabulary import next_version
from .gossip import Gossip, GossipConfig, command_newer
from .settings import DEFAULT_GROUP, DEFAULT_PORT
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

    def __init__(self, rover_id: str, team: str, *, K: int = ROVER_K,
                 on_event: Callable[[dict[str, Any]], None] | None = None) -> None:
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
    ap = argparse.ArgumentParser(prog="python -m rover_agent.comms.testing",
                                 description="One gossip endpoint around a MemoryHost, speaking JSON lines.")
    ap.add_argument("--id", required=True)
    ap.add_argument("--team", default="a")
    ap.add_argument("--key", default=None, help="64 hex digits")
    ap.add_argument("--group", default=DEFAULT_GROUP)
    ap.add_argument("--port", type=int, default=DEFAULT_PORT)
    ap.add_argument("--interface", default="127.0.0.1")
    ap.add_argument("--ttl", type=int, default=1)
    ap.add_argument("--peer", action="append", default=[], help="HOST:PORT (unicast mode; a name = all its addresses)")
    ap.add_argument("--resolve-interval", type=float, default=5.0, help="seconds between lookups of peer names")
    ap.add_argument("--bind", default="0.0.0.0")
    ap.add_argument("--insecure", action="store_true")
    ap.add_argument("--rate", type=float, default=2.0)
    ap.add_argument("--dropout", type=float, default=60.0)
    ap.add_argument("--K", type=int, default=ROVER_K)
    asyncio.run(run(ap.parse_args(argv)))



# ----------------------------------------------------------------------------- the parent's side

KEY_HEX = "5a" * 32  # a swarm key for tests: 64 hex digits, never a field's


def free_port() -> int:
    """A UDP port unlikely to collide with a parallel run (random, checked bindable)."""
    for _ in range(100):
        port = random.randint(20000, 60000)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            try:
                s.bind(("0.0.0.0", port))
            except OSError:
                continue
        return port
    raise RuntimeError("no free UDP port")


def unique_group() -> str:
    """A multicast group of its own per test, so concurrent runs never hear each other."""
    return f"239.{random.randint(100, 250)}.{random.randint(0, 255)}.{random.randint(1, 254)}"


def host_argv(rover_id: str, *extra: str, prefix: Sequence[str] = ()) -> list[str]:
    """The command line of one gossip host process (this module as a program)."""
    return [*prefix, sys.executable, "-m", "rover_agent.comms.testing", "--id", rover_id, *extra]


class Child:
    """One gossip host process and the events it printed (read on a thread as they come)."""

    def __init__(self, name: str, argv: Sequence[str], cwd: Path | None = None) -> None:
        self.name = name
        self.proc = subprocess.Popen(
            list(argv), stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
            cwd=cwd, start_new_session=True,
        )
        self.events: list[dict[str, Any]] = []
        self._cv = threading.Condition()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        self.stderr_tail: list[str] = []
        threading.Thread(target=self._read_err, daemon=True).start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            try:
                ev = json.loads(line)
            except ValueError:
                continue
            with self._cv:
                self.events.append(ev)
                self._cv.notify_all()

    def _read_err(self) -> None:
        assert self.proc.stderr is not None
        for line in self.proc.stderr:
            self.stderr_tail = [*self.stderr_tail[-20:], line.decode(errors="replace")]

    def send(self, **req: Any) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.write((json.dumps(req) + "\n").encode())
        self.proc.stdin.flush()

    def wait_for(self, pred: Callable[[dict[str, Any]], bool], timeout: float) -> dict[str, Any] | None:
        """The first event (already seen or to come) matching ``pred``, or None on timeout."""
        deadline = time.monotonic() + timeout
        with self._cv:
            i = 0
            while True:
                while i < len(self.events):
                    if pred(self.events[i]):
                        return self.events[i]
                    i += 1
                left = deadline - time.monotonic()
                if left <= 0 or (self.proc.poll() is not None and i >= len(self.events)):
                    return None
                self._cv.wait(min(left, 0.05))

    def stats(self, timeout: float = 3.0) -> dict[str, Any]:
        """The process's gossip counters and peer table, asked for now."""
        n = len(self.events)
        self.send(op="stats")
        ev = self.wait_for(lambda e: e["ev"] == "stats" and self.events.index(e) >= n, timeout)
        if ev is None:
            raise RuntimeError(f"{self.name} gave no stats; stderr: {''.join(self.stderr_tail)}")
        return ev

    def kill(self) -> None:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGKILL)
        self.proc.wait(timeout=5)

    def stop(self) -> None:
        """Ask the process to quit; kill it (and its process group) if it does not."""
        if self.proc.poll() is None:
            try:
                self.send(op="quit")
                self.proc.wait(timeout=2)
            except (OSError, subprocess.TimeoutExpired):
                pass
        if self.proc.poll() is None:
            self.kill()
        for f in (self.proc.stdin, self.proc.stdout, self.proc.stderr):
            if f is not None:
                try:
                    f.close()
                except OSError:
                    pass


if __name__ == "__main__":
    main()
