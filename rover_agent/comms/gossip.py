"""Gossip transport: every rover tells every teammate what it knows, with no central node.

One UDP socket per rover, on a multicast group (or, where a network has no multicast, a
list of unicast peers, where a name stands for every address it resolves to: see ``peers``).
Each rover

- sends its STATE at ``state_rate_hz`` with jitter, so rovers started together do not beat;
- adopts a TARGET / COMMAND for its team that is newer than the one in force, then
  re-broadcasts it a few times (one lost datagram must not leave a rover behind);
- re-sends what it has to any teammate whose STATE shows an older version, which is how a
  rover that was cut off or restarted catches up without asking;
- spreads markers and detections the same way, and the team's obstacle set (one version
  for the whole set, adopted and re-sent like a target) when the host offers one;
- marks a peer lost when it has been silent longer than ``dropout_s`` and back when heard.

It owns no rover state. The rover is a ``GossipHost``: gossip asks it for the local state and
the versions in force and tells it what arrived; the host decides what to adopt. Nothing that
arrives on the socket can raise out of the datagram handler: each datagram ends as exactly
one accepted message, one counted rejection, or one counted host error.
"""

from __future__ import annotations

import asyncio
import contextlib
import inspect
import ipaddress
import logging
import random
import socket
import struct
import time
from collections import Counter
from collections.abc import Awaitable, Callable, Coroutine, Iterator, Sequence
from dataclasses import dataclass, field, replace
from typing import Any, Protocol, TypeVar, runtime_checkable

from .peers import DEFAULT_INTERVAL_S, DEFAULT_TIMEOUT_S, PeerResolver, Resolve
from .wire import (
    AnyMessage,
    Codec,
    CommandMsg,
    DetectionMsg,
    MarkerMsg,
    ObstaclesMsg,
    Reason,
    Rejected,
    ReplayGuard,
    StateMsg,
    TargetMsg,
    Version,
    WireError,
    new_boot_id,
    set_digest,
)

log = logging.getLogger(__name__)

DEFAULT_GROUP = "239.255.42.99"
DEFAULT_PORT = 47474
Address = tuple[str, int]
M = TypeVar("M", bound=AnyMessage)


# ----------------------------------------------------------------------------- the host


@runtime_checkable
class GossipHost(Protocol):
    """What gossip needs from the rover. The daemon implements it; tests use small fakes.

    ``on_*`` methods may return a bool or an awaitable of one (the daemon saves to disk
    before it adopts); True means "adopted", and only then does gossip re-broadcast. They
    are called only for messages of this rover's team that are newer than what the host
    reports in force, but the host must still check versions itself: two may be in flight.
    """

    def local_state(self) -> StateMsg:
        """This rover's STATE; gossip fills sender, team, boot id and sequence."""
        ...

    def current_target(self) -> TargetMsg | None:
        """The target in force (a cleared one included), to re-send to lagging peers."""
        ...

    def current_command(self) -> CommandMsg | None: ...

    def current_markers(self) -> Sequence[MarkerMsg]:
        """Every marker known, removals (tombstones) included, each with its version."""
        ...

    def current_detections(self) -> Sequence[DetectionMsg]:
        """Every detection known, the latest version per (detector, tag id)."""
        ...

    def on_peer_state(self, msg: StateMsg, arrived: float) -> None:
        """A STATE from any rover, other teams included (list them; fuse only your team's)."""
        ...

    def on_peer_lost(self, peer_id: str) -> None: ...

    def on_target(self, msg: TargetMsg) -> bool | Awaitable[bool]: ...

    def on_command(self, msg: CommandMsg) -> bool | Awaitable[bool]: ...

    def on_marker(self, msg: MarkerMsg) -> bool | Awaitable[bool]: ...

    def on_detection(self, msg: DetectionMsg) -> bool | Awaitable[bool]: ...

    # Optional (a host without them neither sends nor adopts obstacle sets):
    #   current_obstacles() -> ObstaclesMsg | None   the set in force, once an operator edited it
    #   on_obstacles(msg) -> bool | Awaitable[bool]  adopt a newer set


def command_newer(msg: CommandMsg, current: CommandMsg | None) -> bool:
    """Whether ``msg`` supersedes ``current``: see ``CommandMsg.order`` for why STOP wins ties."""
    return current is None or msg.order > current.order


# ----------------------------------------------------------------------------- peers


@dataclass
class PeerInfo:
    """The latest STATE heard from one peer; ``arrived`` is this rover's time.monotonic()."""

    id: str
    team: str
    state: StateMsg
    arrived: float
    first_seen: float
    address: Address | None = None
    lost: bool = False
    heard: int = 1

    def age(self, now: float | None = None) -> float:
        return (time.monotonic() if now is None else now) - self.arrived


class PeerTable:
    """Latest state per peer. A peer silent longer than ``dropout_s`` is lost: it leaves
    team fusion (``fresh``) but stays listed, and rejoins as soon as it is heard again."""

    def __init__(self, dropout_s: float = 60.0, *, max_peers: int = 4096) -> None:
        self.dropout_s = dropout_s
        self.max_peers = max_peers
        self._peers: dict[str, PeerInfo] = {}

    def update(self, msg: StateMsg, arrived: float, address: Address | None = None) -> PeerInfo | None:
        """Record a STATE; None when the table is full of other, fresher peers."""
        p = self._peers.get(msg.sender)
        if p is None:
            if len(self._peers) >= self.max_peers and not self._evict(arrived):
                return None
            p = PeerInfo(msg.sender, msg.team, msg, arrived, arrived, address)
            self._peers[msg.sender] = p
            return p
        p.state, p.team, p.arrived, p.address, p.lost = msg, msg.team, arrived, address, False
        p.heard += 1
        return p

    def _evict(self, now: float) -> bool:
        oldest = min(self._peers.values(), key=lambda q: q.arrived)
        if now - oldest.arrived <= self.dropout_s:
            return False
        del self._peers[oldest.id]
        return True

    def sweep(self, now: float | None = None) -> list[str]:
        """Mark peers silent for longer than the dropout time lost; returns the newly lost."""
        t = time.monotonic() if now is None else now
        out = []
        for p in self._peers.values():
            if not p.lost and t - p.arrived > self.dropout_s:
                p.lost = True
                out.append(p.id)
        return out

    def fresh(self, dropout_s: float | None = None, *, now: float | None = None, team: str | None = None) -> list[PeerInfo]:
        """Peers heard within ``dropout_s`` (default the table's), optionally of one team."""
        t = time.monotonic() if now is None else now
        limit = self.dropout_s if dropout_s is None else dropout_s
        return [p for p in self._peers.values() if t - p.arrived <= limit and (team is None or p.team == team)]

    def lost(self) -> list[PeerInfo]:
        return [p for p in self._peers.values() if p.lost]

    def get(self, peer_id: str) -> PeerInfo | None:
        return self._peers.get(peer_id)

    def __iter__(self) -> Iterator[PeerInfo]:
        return iter(list(self._peers.values()))

    def __len__(self) -> int:
        return len(self._peers)

    def __contains__(self, peer_id: object) -> bool:
        return peer_id in self._peers


# ----------------------------------------------------------------------------- config, stats


@dataclass(frozen=True)
class GossipConfig:
    """How one rover talks to the swarm. ``interface`` is the IPv4 address of the interface
    to send on and join the group on (127.0.0.1 for a swarm on one host); ``peers`` switches
    from multicast to unicast to each listed address, a host name meaning every IPv4
    address it resolves to, re-resolved every ``resolve_interval_s``."""

    id: str
    team: str
    key: bytes | None = None
    group: str = DEFAULT_GROUP
    port: int = DEFAULT_PORT
    interface: str = "0.0.0.0"
    ttl: int = 1
    loop: bool = True  # receive multicast sent from this host: several rovers per host
    peers: tuple[Address, ...] = ()
    bind_host: str = "0.0.0.0"  # unicast mode only
    insecure: bool = False  # allow no key on a non-loopback network
    state_rate_hz: float = 2.0
    jitter: float = 0.2  # +- fraction of the state period
    dropout_s: float = 60.0
    rebroadcasts: int = 3
    rebroadcast_interval_s: float = 0.3
    resend_interval_s: float = 1.0  # at most this often per kind (and peer, when unicast)
    sweep_interval_s: float = 0.5
    resolve_interval_s: float = DEFAULT_INTERVAL_S
    resolve_timeout_s: float = DEFAULT_TIMEOUT_S

    def check(self) -> None:
        """ValueError for a configuration that must not run (e.g. no key on a real network)."""
        ip = ipaddress.IPv4Address(self.group)
        if not self.peers and not ip.is_multicast:
            raise ValueError(f"gossip group {self.group} is not an IPv4 multicast address")
        if not 1 <= self.port <= 65535:
            raise ValueError(f"gossip port {self.port} outside 1..65535")
        if self.state_rate_hz <= 0 or self.dropout_s <= 0 or not 0 <= self.jitter < 1:
            raise ValueError("state rate and dropout must be positive, jitter in [0, 1)")
        if self.resolve_interval_s <= 0 or self.resolve_timeout_s <= 0:
            raise ValueError("peer resolve interval and timeout must be positive")
        if self.key is None and not self.insecure and not self.loopback_only:
            raise ValueError("a swarm key is required on a non-loopback network (or run insecure)")

    @property
    def loopback_only(self) -> bool:
        if self.peers:
            return all(_is_loopback(h) for h, _ in self.peers) and _is_loopback(self.bind_host)
        return _is_loopback(self.interface)


def _is_loopback(host: str) -> bool:
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return host in ("localhost", "lo")


@dataclass
class GossipStats:
    """Counters for /metrics and tests. ``rejected`` is keyed by ``Reason`` value."""

    packets_in: int = 0
    packets_out: int = 0
    bytes_in: int = 0
    bytes_out: int = 0
    own: int = 0  # our own datagrams looped back by the network
    stale: int = 0  # authentic, but not newer than what is in force
    send_errors: int = 0
    host_errors: int = 0
    accepted: Counter[str] = field(default_factory=Counter)
    adopted: Counter[str] = field(default_factory=Counter)
    rejected: Counter[str] = field(default_factory=Counter)
    discovery: dict[str, Any] | None = None  # unicast peers by name: PeerResolver.snapshot()

    def snapshot(self) -> dict[str, Any]:
        extra = {} if self.discovery is None else {"discovery": self.discovery}
        return {**extra,
            "packets_in": self.packets_in, "packets_out": self.packets_out,
            "bytes_in": self.bytes_in, "bytes_out": self.bytes_out, "own": self.own,
            "stale": self.stale, "send_errors": self.send_errors, "host_errors": self.host_errors,
            "accepted": dict(self.accepted), "adopted": dict(self.adopted), "rejected": dict(self.rejected),
        }


# ----------------------------------------------------------------------------- sockets


def multicast_socket(group: str, port: int, interface: str = "0.0.0.0", *, ttl: int = 1, loop: bool = True) -> socket.socket:
    """A UDP socket bound to ``port``, joined to ``group`` on ``interface``, sending there too.

    ``interface`` is an IPv4 address of the interface or its name (``eth0``, ``lo``).
    SO_REUSEADDR lets several rovers on one host bind the same port; for multicast the kernel
    gives each of them a copy. Binding the group address (not 0.0.0.0) keeps unicast
    datagrams to that port from other programs out.
    """
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind((group, port))
        iface = _interface_request(interface)
        sock.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, socket.inet_aton(group) + iface)
        sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, iface if len(iface) == 4 else bytes(4) + iface)
        sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, ttl)
        sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1 if loop else 0)
        sock.setblocking(False)
    except BaseException:
        sock.close()
        raise
    return sock


def _interface_request(interface: str) -> bytes:
    """The interface part of the kernel's membership request: an address (``struct
    ip_mreq``) or, for a name, address 0.0.0.0 plus the interface index (``struct ip_mreqn``)."""
    try:
        return socket.inet_aton(str(ipaddress.IPv4Address(interface)))
    except ValueError:
        return socket.inet_aton("0.0.0.0") + struct.pack("@i", socket.if_nametoindex(interface))


def unicast_socket(host: str, port: int) -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
    try:
        sock.bind((host, port))
        sock.setblocking(False)
    except BaseException:
        sock.close()
        raise
    return sock


class _Endpoint(asyncio.DatagramProtocol):
    def __init__(self, owner: Gossip) -> None:
        self.owner = owner

    def datagram_received(self, data: bytes, addr: Any) -> None:
        self.owner.handle_datagram(data, addr)

    def error_received(self, exc: Exception) -> None:
        # Sending on a link that is down lands here (ENETUNREACH, ENETDOWN): count, carry on.
        self.owner.stats.send_errors += 1


# ----------------------------------------------------------------------------- gossip


class Gossip:
    """One rover's gossip endpoint. ``await start()``, later ``await close()``; or ``async with``."""

    MAX_SET_RESEND = 32  # markers (or detections) re-sent per catch-up

    def __init__(self, config: GossipConfig, host: GossipHost, *, boot_id: int | None = None,
                 resolve: Resolve | None = None) -> None:
        """``resolve`` replaces the system resolver for the names in ``config.peers`` (tests)."""
        config.check()
        self.config = config
        self.host = host
        self.codec = Codec(config.key)
        self.boot_id = boot_id if boot_id is not None else new_boot_id()
        self.guard = ReplayGuard()
        self.peers = PeerTable(config.dropout_s)
        self.stats = GossipStats()
        self._seq = 0
        self._transport: asyncio.DatagramTransport | None = None
        self._tasks: set[asyncio.Task[Any]] = set()
        self._bursts: dict[Any, asyncio.Task[None]] = {}
        self._last_resend: dict[Any, float] = {}
        self._inflight: dict[Any, Any] = {}  # key -> version/order being adopted by the host
        self._known: dict[Any, Version] = {}  # marker/detection key -> newest version adopted
        self._rng = random.Random()
        self._closed = False
        self.resolver = PeerResolver(config.peers, interval_s=config.resolve_interval_s,
                                     timeout_s=config.resolve_timeout_s, resolve=resolve)
        # Our own address as the peers see it, learnt from our own datagrams coming back (a
        # name for every pod includes this one): never sent to again.
        self._self_addresses: set[Address] = set()

    # ------------------------------------------------------------------ lifecycle

    async def start(self) -> None:
        loop = asyncio.get_running_loop()
        c = self.config
        if c.peers:
            sock = unicast_socket(c.bind_host, c.port)
        else:
            sock = multicast_socket(c.group, c.port, c.interface, ttl=c.ttl, loop=c.loop)
        transport, _ = await loop.create_datagram_endpoint(lambda: _Endpoint(self), sock=sock)
        self._transport = transport
        self._spawn(self._state_loop(), "state")
        self._spawn(self._sweep_loop(), "sweep")
        if self.resolver.dynamic:
            self._spawn(self._resolve_loop(), "resolve")

    async def close(self) -> None:
        self._closed = True
        tasks = [*self._tasks, *self._bursts.values()]
        for t in tasks:
            t.cancel()
        for t in tasks:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await t
        self.resolver.close()
        if self._transport is not None:
            self._transport.close()
            self._transport = None

    async def __aenter__(self) -> Gossip:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    @property
    def local_address(self) -> Address | None:
        if self._transport is None:
            return None
        return self._transport.get_extra_info("sockname")  # type: ignore[no-any-return]

    def _spawn(self, coro: Coroutine[Any, Any, Any], name: str) -> asyncio.Task[Any]:
        task = asyncio.get_running_loop().create_task(coro, name=f"gossip-{self.config.id}-{name}")
        self._tasks.add(task)
        task.add_done_callback(self._task_done)
        return task

    def _task_done(self, task: asyncio.Task[Any]) -> None:
        self._tasks.discard(task)
        if not task.cancelled() and task.exception() is not None:
            self.stats.host_errors += 1
            log.error("gossip task failed: %r", task.exception())

    # ------------------------------------------------------------------ sending

    def _send(self, msg: AnyMessage, to: Sequence[Address] | None = None) -> bool:
        """Encode with the next sequence number and send; False when nothing went out."""
        if self._transport is None or self._closed:
            return False
        self._seq += 1
        msg = replace(msg, sender=self.config.id, team=self.config.team, boot_id=self.boot_id, seq=self._seq)
        try:
            data = self.codec.encode(msg)
        except WireError as exc:
            self.stats.send_errors += 1
            log.error("cannot send %s: %s", type(msg).__name__, exc)
            return False
        targets = list(to) if to is not None else self.destinations()
        for addr in targets:
            try:
                self._transport.sendto(data, addr)
            except OSError:
                self.stats.send_errors += 1
                continue
            self.stats.packets_out += 1
            self.stats.bytes_out += len(data)
        return True

    def destinations(self) -> list[Address]:
        """Where a datagram for everyone goes: the group, or every unicast peer known now."""
        if not self.config.peers:
            return [(self.config.group, self.config.port)]
        return [a for a in self.resolver.addresses if a not in self._self_addresses]

    async def _resolve_loop(self) -> None:
        r = self.resolver
        while True:
            try:
                await r.refresh()
                self.stats.discovery = r.snapshot()
            except Exception as exc:  # noqa: BLE001 - discovery must outlive any one failure
                self.stats.host_errors += 1
                log.error("resolving gossip peers failed: %r", exc)
            await asyncio.sleep(r.next_delay())

    def _markers_digest(self, markers: Sequence[MarkerMsg] | None = None) -> int:
        ms = self.host.current_markers() if markers is None else markers
        return set_digest((m.id, m.version) for m in ms)

    def _detections_digest(self, detections: Sequence[DetectionMsg] | None = None) -> int:
        ds = self.host.current_detections() if detections is None else detections
        return set_digest((f"{d.detector}/{d.tag_id}", d.version) for d in ds)

    def send_state(self) -> bool:
        try:
            state = self.host.local_state()
            state = replace(state, markers_digest=self._markers_digest(), detections_digest=self._detections_digest())
        except Exception as exc:  # noqa: BLE001 - a host bug must not stop the heartbeat loop
            self.stats.host_errors += 1
            log.error("host.local_state failed: %r", exc)
            return False
        return self._send(state)

    async def _state_loop(self) -> None:
        period = 1.0 / self.config.state_rate_hz
        while True:
            try:
                self.send_state()
            except Exception as exc:  # noqa: BLE001 - the heartbeat must outlive any one failure
                self.stats.send_errors += 1
                log.error("sending STATE failed: %r", exc)
            j = self.config.jitter
            await asyncio.sleep(period * (1.0 + self._rng.uniform(-j, j)))

    async def _sweep_loop(self) -> None:
        while True:
            await asyncio.sleep(min(self.config.sweep_interval_s, self.config.dropout_s / 4))
            for pid in self.peers.sweep():
                log.info("peer %s lost (silent > %.1f s)", pid, self.config.dropout_s)
                self._call_host(self.host.on_peer_lost, pid)  # never raises

    def _burst(self, key: Any, make: Callable[[], AnyMessage | None], *, first_delay: float = 0.0) -> None:
        """Send ``make()`` now (or after ``first_delay``) and ``rebroadcasts - 1`` more times.
        ``make`` is called at each send so a burst always carries what is in force *then*."""
        old = self._bursts.pop(key, None)
        if old is not None:
            old.cancel()
        if self._transport is None or self._closed:
            return

        async def run() -> None:
            try:
                if first_delay > 0:
                    await asyncio.sleep(first_delay)
                for i in range(max(1, self.config.rebroadcasts)):
                    if i:
                        await asyncio.sleep(self.config.rebroadcast_interval_s * (1.0 + self._rng.uniform(-0.3, 0.3)))
                    msg = make()
                    if msg is None:
                        return
                    self._send(msg)
            finally:
                if self._bursts.get(key) is task:
                    del self._bursts[key]

        task = asyncio.ensure_future(run())
        self._bursts[key] = task

    # The public "I changed something" calls: the host has already applied the change.

    def announce_target(self) -> None:
        """Spread the host's current target (after an operator set it on this rover)."""
        self._burst("target", self._safe(self.host.current_target))

    def announce_command(self) -> None:
        self._burst("command", self._safe(self.host.current_command))

    def announce_obstacles(self) -> None:
        """Spread the host's obstacle set (after an operator edited it on this rover)."""
        self._burst("obstacles", self._safe(self._current_obstacles))

    def _current_obstacles(self) -> ObstaclesMsg | None:
        fn = getattr(self.host, "current_obstacles", None)
        return fn() if callable(fn) else None

    def announce_marker(self, msg: MarkerMsg) -> None:
        self._burst(("marker", msg.id), lambda: msg)

    def announce_detection(self, msg: DetectionMsg) -> None:
        self._burst(("detection", msg.detector or self.config.id, msg.tag_id), lambda: msg)

    def _safe(self, fn: Callable[[], M | None]) -> Callable[[], M | None]:
        def call() -> M | None:
            try:
                return fn()
            except Exception as exc:  # noqa: BLE001
                self.stats.host_errors += 1
                log.error("host call failed: %r", exc)
                return None

        return call

    # ------------------------------------------------------------------ receiving

    def handle_datagram(self, data: bytes, addr: Any = None) -> None:
        """The whole receive path. Never raises: every datagram is accepted, counted as a
        rejection by reason, or (a bug in the host) counted as a host error."""
        st = self.stats
        st.packets_in += 1
        try:
            st.bytes_in += len(data)
            msg = self.codec.decode(data)
            if msg.sender == self.config.id:
                if msg.boot_id == self.boot_id:
                    st.own += 1
                    if self.config.peers and isinstance(addr, tuple) and len(self._self_addresses) < 16:
                        self._self_addresses.add((str(addr[0]), int(addr[1])))
                    return
                raise Rejected(Reason.ID_CONFLICT, msg.sender)
            self.guard.accept(msg.sender, msg.boot_id, msg.seq)
            if msg.team != self.config.team and not isinstance(msg, StateMsg):
                raise Rejected(Reason.WRONG_TEAM, msg.team)
        except Rejected as rej:
            st.rejected[rej.reason.value] += 1
            return
        except Exception as exc:  # the last line of defence of the daemon
            st.rejected[Reason.INTERNAL.value] += 1
            log.exception("unexpected error decoding a datagram: %r", exc)
            return
        st.accepted[type(msg).__name__] += 1
        try:
            self._dispatch(msg, addr)
        except Exception as exc:
            st.host_errors += 1
            log.exception("error handling %s from %s: %r", type(msg).__name__, msg.sender, exc)

    def _dispatch(self, msg: AnyMessage, addr: Any) -> None:
        if isinstance(msg, StateMsg):
            self._on_state(msg, addr)
        elif isinstance(msg, TargetMsg):
            self._offer("target", msg, msg.version, self._target_version(), self.host.on_target, self.announce_target)
        elif isinstance(msg, CommandMsg):
            current = self.host.current_command()
            cur_order = current.order if current is not None else None
            self._offer("command", msg, msg.order, cur_order, self.host.on_command, self.announce_command)
        elif isinstance(msg, MarkerMsg):
            mkey = ("marker", msg.id)
            self._offer(mkey, msg, msg.version, self._known.get(mkey), self.host.on_marker,
                        lambda: self._relay(mkey, msg))
        elif isinstance(msg, ObstaclesMsg):
            adopt = getattr(self.host, "on_obstacles", None)
            if callable(adopt):
                cur = self._current_obstacles()
                self._offer("obstacles", msg, msg.version, None if cur is None else cur.version, adopt,
                            self.announce_obstacles)
        elif isinstance(msg, DetectionMsg):
            dkey = ("detection", msg.detector, msg.tag_id)
            self._offer(dkey, msg, msg.version, self._known.get(dkey), self.host.on_detection,
                        lambda: self._relay(dkey, msg))

    def _relay(self, key: Any, msg: AnyMessage) -> None:
        self._burst(key, lambda: msg, first_delay=self._rng.uniform(0, self.config.rebroadcast_interval_s))

    def _target_version(self) -> Version | None:
        t = self.host.current_target()
        return None if t is None else t.version

    def _offer(self, key: Any, msg: AnyMessage, order: Any, current: Any,
               adopt: Callable[[Any], bool | Awaitable[bool]], spread: Callable[[], None]) -> None:
        """Hand a versioned message to the host if newer than what is in force or in flight;
        on adoption, spread it (relays wait a random moment so a whole swarm does not
        re-broadcast in the same millisecond)."""
        inflight = self._inflight.get(key)
        if (current is not None and order <= current) or (inflight is not None and order <= inflight):
            self.stats.stale += 1
            return
        self._inflight[key] = order
        kind = key if isinstance(key, str) else key[0]

        def done(adopted: bool) -> None:
            if self._inflight.get(key) == order:
                del self._inflight[key]
            if adopted:
                self.stats.adopted[kind] += 1
                if kind in ("target", "command", "obstacles"):
                    current = {"target": self.host.current_target, "command": self.host.current_command,
                               "obstacles": self._current_obstacles}[kind]
                    self._burst(kind, self._safe(current),
                                first_delay=self._rng.uniform(0, self.config.rebroadcast_interval_s))
                else:
                    if len(self._known) > 65536:
                        self._known.clear()
                    self._known[key] = order
                    spread()

        self._call_host(adopt, msg, done)

    def _call_host(self, fn: Callable[..., Any], arg: Any, done: Callable[[bool], None] | None = None) -> None:
        """Call a host method that may be sync or async; errors are counted, never raised."""
        try:
            result = fn(arg)
        except Exception as exc:  # noqa: BLE001
            self.stats.host_errors += 1
            log.error("host.%s failed: %r", getattr(fn, "__name__", fn), exc)
            if done:
                done(False)
            return
        if inspect.isawaitable(result):
            async def wait() -> None:
                ok = False
                try:
                    ok = bool(await result)
                except Exception as exc:  # noqa: BLE001
                    self.stats.host_errors += 1
                    log.error("host.%s failed: %r", getattr(fn, "__name__", fn), exc)
                if done:
                    done(ok)

            self._spawn(wait(), "host")
        elif done:
            done(bool(result))

    def _on_state(self, msg: StateMsg, addr: Any) -> None:
        now = time.monotonic()
        address = addr if isinstance(addr, tuple) and len(addr) >= 2 else None
        was = self.peers.get(msg.sender)
        if self.peers.update(msg, now, address) is None:
            return
        if was is not None and was.lost:
            log.info("peer %s back", msg.sender)
        self._call_host(lambda m: self.host.on_peer_state(m, now), msg)
        if msg.team == self.config.team:
            self._catch_up(msg, address)

    def _catch_up(self, peer: StateMsg, address: Address | None) -> None:
        """Re-send what a teammate's STATE shows it lacks (rate-limited)."""
        target = self.host.current_target()
        if target is not None and peer.target_version < target.version:
            self._resend("target", peer, address, target)
        # Commands: "differs", not "older". A peer holding a concurrent command we out-rank
        # (our STOP against its RESUME of the same counter) shows a version that compares
        # higher, yet must be told; a peer truly ahead re-sends to us in turn.
        command = self.host.current_command()
        if command is not None and peer.command_version != command.version:
            self._resend("command", peer, address, command)
        obstacles = self._current_obstacles()
        if obstacles is not None and peer.obstacles_version < obstacles.version:
            self._resend("obstacles", peer, address, obstacles)
        # Sets: when fingerprints differ, send ours (a random subset when large, so every item
        # goes out sooner or later); the peer sends its own when it hears our STATE, so both
        # converge on the union.
        markers = self.host.current_markers()
        if markers and peer.markers_digest != self._markers_digest(markers):
            for m in self._some(markers):
                self._resend(("marker", m.id), peer, address, m)
        detections = self.host.current_detections()
        if detections and peer.detections_digest != self._detections_digest(detections):
            for d in self._some(detections):
                self._resend(("detection", d.detector, d.tag_id), peer, address, d)

    def _some(self, items: Sequence[M]) -> Sequence[M]:
        n = self.MAX_SET_RESEND
        return items if len(items) <= n else self._rng.sample(list(items), n)

    def _resend(self, key: Any, peer: StateMsg, address: Address | None, msg: AnyMessage) -> None:
        unicast = bool(self.config.peers) and address is not None
        rate_key = (key, peer.sender) if unicast else key
        now = time.monotonic()
        if now - self._last_resend.get(rate_key, -1e9) < self.config.resend_interval_s:
            return
        self._last_resend[rate_key] = now
        if len(self._last_resend) > 8192:
            self._last_resend.clear()
        self._send(msg, [address] if unicast and address is not None else None)
