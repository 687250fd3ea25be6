"""The receive pipeline: what gossip does with each datagram that arrives.

Open and check it (the codec: the seal, every field), refuse a replay (the guard), then by
kind: a STATE updates the peer table, goes to the host, and shows whether that teammate lags
(then what it lacks is re-sent, rate-limited); a TARGET, COMMAND, MARKER, DETECTION or
OBSTACLES set newer than what is in force or in flight is offered to the host, and spread
again once adopted. Nothing that arrives can raise out of it: each datagram ends as exactly
one accepted message, one counted rejection, or one counted host error.

``Receiving`` is the part of ``Gossip`` that does this; the sending side (``_send``,
``_burst``) and the state it shares live in ``gossip``.
"""

from __future__ import annotations

import inspect
import logging
import random
import time
from collections.abc import Awaitable, Callable, Coroutine, Sequence
from typing import TYPE_CHECKING, Any, TypeVar

from .errors import Reason, Rejected
from .host import GossipHost
from .messages import AnyMessage, CommandMsg, DetectionMsg, MarkerMsg, ObstaclesMsg, StateMsg, TargetMsg
from .peer_table import Address, PeerTable
from .replay import ReplayGuard
from .settings import GossipConfig
from .stats import GossipStats
from .wire import Codec

if TYPE_CHECKING:
    import asyncio

    from ..vocabulary import Version

log = logging.getLogger(__name__)
M = TypeVar("M", bound=AnyMessage)


class Receiving:
    """The receive half of ``Gossip`` (see the module's docstring)."""

    MAX_SET_RESEND = 32  # markers (or detections) re-sent per catch-up

    config: GossipConfig
    host: GossipHost
    codec: Codec
    boot_id: int
    guard: ReplayGuard
    peers: PeerTable
    stats: GossipStats
    _inflight: dict[Any, Any]
    _known: dict[Any, Version]
    _last_resend: dict[Any, float]
    _rng: random.Random
    _self_addresses: set[Address]

    if TYPE_CHECKING:  # the sending side, in ``Gossip``
        def _send(self, msg: AnyMessage, to: Sequence[Address] | None = None, **fields: Any) -> bool: ...
        def _burst(self, key: Any, make: Callable[[], AnyMessage | None], *, first_delay: float = 0.0) -> None: ...
        def _safe(self, fn: Callable[[], M | None]) -> Callable[[], M | None]: ...
        def _spawn(self, coro: Coroutine[Any, Any, Any], name: str) -> asyncio.Task[Any]: ...
        def _current_obstacles(self) -> ObstaclesMsg | None: ...
        def _markers_digest(self, markers: Sequence[MarkerMsg] | None = None) -> int: ...
        def _detections_digest(self, detections: Sequence[DetectionMsg] | None = None) -> int: ...
        def announce_target(self) -> None: ...
        def announce_command(self) -> None: ...
        def announce_obstacles(self) -> None: ...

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
