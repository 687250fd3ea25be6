"""Gossip transport: every rover tells every teammate what it knows, with no central node.

One UDP socket per rover, on a multicast group (or, where a network has no multicast, a
list of unicast peers, where a name stands for every address it resolves to: see ``peers``).
Each rover

- sends its STATE at ``state_rate_hz`` with jitter, so rovers started together do not beat,
  to every peer or, with a unicast ``fanout``, to the near ones and a few more in turn;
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

One concept per module: ``host`` (what gossip asks of the rover), ``settings`` (the
configuration), ``stats`` (the counters), ``sockets`` (the UDP endpoints), ``peer_table``
(who was heard), ``peers`` (unicast peers by name), ``fanout`` (where a unicast STATE goes),
``receive`` (what happens to each datagram); this module holds the endpoint's lifecycle and
the sending side, and keeps every name the rest of the project imports from it.
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import logging
import random
import time
from collections.abc import Callable, Coroutine, Sequence
from dataclasses import replace
from typing import Any

from ..pulse import jittered_on_grid, resumed, sleep_on_grid, sleep_until
from ..vocabulary import NO_FIX
from .fanout import FanOut, max_periods
from .host import GossipHost, command_newer
from .messages import AnyMessage, DetectionMsg, MarkerMsg, ObstaclesMsg, StateMsg
from .peer_table import Address, PeerInfo, PeerTable
from .peers import PeerResolver, Resolve
from .receive import M, Receiving
from .replay import ReplayGuard
from .settings import DEFAULT_GROUP, DEFAULT_PORT, GossipConfig
from .sockets import Endpoint, kernel_drops, multicast_socket, unicast_socket
from .stats import GossipStats
from .wire import Codec, Version, WireError, new_boot_id, set_digest

log = logging.getLogger(__name__)


class Gossip(Receiving):
    """One rover's gossip endpoint. ``await start()``, later ``await close()``; or ``async with``."""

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
        self._digests: dict[str, tuple[Any, int]] = {}  # "markers"/"detections" -> (the host's tuple, its digest)
        self.fanout = FanOut(config.fanout, config.fanout_near_m, config.fanout_speed_mps, rng=self._rng,
                             periods=max_periods(config.dropout_s, config.state_rate_hz, config.jitter))

    # ------------------------------------------------------------------ lifecycle

    async def start(self) -> None:
        loop = asyncio.get_running_loop()
        c = self.config
        if c.peers:
            sock = unicast_socket(c.bind_host, c.port)
        else:
            sock = multicast_socket(c.group, c.port, c.interface, ttl=c.ttl, loop=c.loop)
        transport, _ = await loop.create_datagram_endpoint(
            lambda: Endpoint(sock, self.handle_datagram, self._send_error, self._receive_error,
                             poll_interval_s=c.receive_interval_s, poll_phase_s=c.wake_phase_s),
            sock=sock)
        self._transport = transport
        self.stats.read_kernel_drops = functools.partial(kernel_drops, sock)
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

    def _send_error(self, exc: Exception) -> None:
        # Sending on a link that is down lands here (ENETUNREACH, ENETDOWN): count, carry on.
        self.stats.send_errors += 1

    def _receive_error(self, exc: OSError) -> None:
        self.stats.receive_errors += 1
        if self.stats.receive_errors % 1000 == 1:  # the first, then one in a thousand: counted, not spammed
            log.warning("reading the gossip socket failed (%d so far): %s", self.stats.receive_errors, exc)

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

    def _send(self, msg: AnyMessage, to: Sequence[Address] | None = None, **fields: Any) -> bool:
        """Encode with the next sequence number and send; False when nothing went out.

        ``fields`` replace more of the message's fields in the same copy (a STATE's set
        fingerprints): copying a message is a good part of what sending it costs."""
        if self._transport is None or self._closed:
            return False
        self._seq += 1
        msg = replace(msg, sender=self.config.id, team=self.config.team, boot_id=self.boot_id, seq=self._seq, **fields)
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

    def state_destinations(self, own: StateMsg) -> list[Address] | None:
        """Where this STATE goes: None (``destinations()``), or with a unicast fan-out the
        peers that may be near and the next ones in turn (``fanout.FanOut``)."""
        c, fan = self.config, self.fanout
        if not c.peers or not c.fanout:
            return None
        now = time.monotonic()
        heard = ((p.address, (p.state.lat, p.state.lon), now - p.arrived) for p in self.peers
                 if p.address is not None and not p.lost and p.state.mode != NO_FIX)
        out = fan.choose(self.destinations(), fan.near(None if own.mode == NO_FIX else (own.lat, own.lon), heard))
        snap = fan.snapshot(c.state_rate_hz, c.jitter)
        if snap["effective"] > c.fanout and (self.stats.fanout or {}).get("effective") != snap["effective"]:
            log.warning("gossip fanout %d raised to %d: each of %d peers must hear this rover within a third of "
                        "the dropout time (%g s)", c.fanout, snap["effective"], snap["addresses"], c.dropout_s)
        self.stats.fanout = snap
        return out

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

    # A set's fingerprint is wanted for every teammate STATE heard; a host that hands back the
    # same (immutable) tuple while nothing changed has it computed once.

    def _markers_digest(self, markers: Sequence[MarkerMsg] | None = None) -> int:
        ms = self.host.current_markers() if markers is None else markers
        if isinstance(ms, tuple) and ms is self._digests.get("markers", (None,))[0]:
            return self._digests["markers"][1]
        digest = set_digest((m.id, m.version) for m in ms)
        if isinstance(ms, tuple):
            self._digests["markers"] = (ms, digest)
        return digest

    def _detections_digest(self, detections: Sequence[DetectionMsg] | None = None) -> int:
        ds = self.host.current_detections() if detections is None else detections
        if isinstance(ds, tuple) and ds is self._digests.get("detections", (None,))[0]:
            return self._digests["detections"][1]
        digest = set_digest((f"{d.detector}/{d.tag_id}", d.version) for d in ds)
        if isinstance(ds, tuple):
            self._digests["detections"] = (ds, digest)
        return digest

    def send_state(self) -> bool:
        try:
            state = self.host.local_state()
            digests = {"markers_digest": self._markers_digest(), "detections_digest": self._detections_digest()}
        except Exception as exc:  # noqa: BLE001 - a host bug must not stop the heartbeat loop
            self.stats.host_errors += 1
            log.error("host.local_state failed: %r", exc)
            return False
        return self._send(state, self.state_destinations(state), **digests)

    async def _state_loop(self) -> None:
        c = self.config
        period = 1.0 / c.state_rate_hz
        loop = asyncio.get_running_loop()
        aim = due = loop.time()  # the heartbeat's time as drawn, and as sent (on the grid)
        while True:
            try:
                self.send_state()
            except Exception as exc:  # noqa: BLE001 - the heartbeat must outlive any one failure
                self.stats.send_errors += 1
                log.error("sending STATE failed: %r", exc)
            aim += period * (1.0 + c.jitter * self._rng.uniform(-1.0, 1.0))
            due = jittered_on_grid(aim, due, period, c.jitter, phase=c.wake_phase_s, interval=c.wake_interval_s)
            await sleep_until(due)
            now = loop.time()
            if not resumed(due, now, period, c.jitter, c.wake_interval_s):
                aim = due = now

    async def _sweep_loop(self) -> None:
        while True:
            await sleep_on_grid(min(self.config.sweep_interval_s, self.config.dropout_s / 4), self.config.wake_phase_s)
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


__all__ = [
    "DEFAULT_GROUP", "DEFAULT_PORT", "Address", "Gossip", "GossipConfig", "GossipHost", "GossipStats", "PeerInfo",
    "PeerTable", "command_newer", "multicast_socket", "unicast_socket",
]
