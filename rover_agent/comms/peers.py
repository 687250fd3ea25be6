"""Unicast peers that follow the network: a ``HOST:PORT`` whose name gives several addresses.

Where a network carries no multicast (most Kubernetes networks, VPNs, LTE), gossip sends
each datagram to every peer in ``--gossip-peers``. An IPv4 literal there is one peer. A name
is every IPv4 address it resolves to, re-resolved every ``interval_s``: a headless Service's
name answers with the address of every pod behind it, so rovers that come and go are
followed without a restart and without anyone editing a list.

Resolution never runs on the event loop (the control loop shares it): lookups go to a small
thread pool of this module's own, so a resolver that hangs holds one of those threads, never
the loop nor the pool the daemon saves its state with. At most one lookup per name is in
flight; one that takes longer than ``timeout_s`` is reported as timed out and tried again at
the next round. A name that does not resolve (yet) is retried, sooner at first, and reported
in ``snapshot()``; never fatal, since a pod's DNS record often appears after the pod. The
addresses a name gave last stay in use while it fails: a DNS blip must not cut a rover off
from a swarm that is still there, and datagrams to a departed pod cost nothing but bytes.
"""

from __future__ import annotations

import asyncio
import ipaddress
import logging
import socket
import time
from collections.abc import Awaitable, Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

log = logging.getLogger(__name__)

Address = tuple[str, int]
Resolve = Callable[[str], Awaitable[Sequence[str]]]
"""host name -> its IPv4 addresses; raises OSError (e.g. ``socket.gaierror``) when it has none."""

DEFAULT_INTERVAL_S = 5.0
DEFAULT_TIMEOUT_S = 3.0
FIRST_RETRY_S = 0.5  # a name that has never resolved is retried at 0.5, 1, 2, ... s up to the interval
MAX_ADDRESSES_PER_NAME = 1024

_pool: ThreadPoolExecutor | None = None


def _lookup_pool() -> ThreadPoolExecutor:
    global _pool
    if _pool is None:
        _pool = ThreadPoolExecutor(max_workers=2, thread_name_prefix="gossip-resolve")
    return _pool


async def system_resolve(host: str) -> list[str]:
    """The IPv4 addresses the system resolver (``/etc/hosts``, DNS) gives ``host``."""
    loop = asyncio.get_running_loop()
    infos = await loop.run_in_executor(
        _lookup_pool(), socket.getaddrinfo, host, None, socket.AF_INET, socket.SOCK_DGRAM)
    return [str(info[4][0]) for info in infos]


def is_ipv4(host: str) -> bool:
    try:
        ipaddress.IPv4Address(host)
    except ValueError:
        return False
    return True


@dataclass
class NameState:
    """What one name gave, and how its lookups went. Times are ``time.time()`` (wall clock,
    so a status document read later still says when)."""

    host: str
    port: int
    addresses: tuple[str, ...] = ()
    ok: bool = False
    error: str | None = None
    lookups: int = 0
    failures: int = 0
    consecutive_failures: int = 0
    resolved_at: float | None = None  # last success
    changed_at: float | None = None  # last time the address set changed
    pending: asyncio.Future[Any] | None = field(default=None, repr=False)

    def snapshot(self) -> dict[str, Any]:
        return {
            "name": f"{self.host}:{self.port}", "ok": self.ok, "addresses": list(self.addresses),
            "error": self.error, "lookups": self.lookups, "failures": self.failures,
            "resolved_at": self.resolved_at, "changed_at": self.changed_at,
        }


class PeerResolver:
    """The current unicast peer addresses of a ``--gossip-peers`` list: its IPv4 literals as
    given, and every address each name resolves to (re-resolved by ``run()``)."""

    def __init__(self, peers: Sequence[Address], *, interval_s: float = DEFAULT_INTERVAL_S,
                 timeout_s: float = DEFAULT_TIMEOUT_S, resolve: Resolve | None = None) -> None:
        if interval_s <= 0 or timeout_s <= 0:
            raise ValueError("resolve interval and timeout must be positive")
        self.interval_s = interval_s
        self.timeout_s = timeout_s
        self._resolve = resolve or system_resolve
        self.literals: tuple[Address, ...] = tuple(dict.fromkeys((h, p) for h, p in peers if is_ipv4(h)))
        self.names: dict[Address, NameState] = {
            (h, p): NameState(h, p) for h, p in dict.fromkeys(peers) if not is_ipv4(h)}
        self.rounds = 0
        self._addresses: tuple[Address, ...] = self.literals
        self.on_change: Callable[[tuple[Address, ...]], None] | None = None

    @property
    def addresses(self) -> tuple[Address, ...]:
        """Every peer address known now, each once, literals first."""
        return self._addresses

    @property
    def dynamic(self) -> bool:
        """Whether any entry is a name (and so ``run()`` has work to do)."""
        return bool(self.names)

    def _rebuild(self) -> None:
        out = dict.fromkeys(self.literals)
        for st in self.names.values():
            out.update(dict.fromkeys((a, st.port) for a in st.addresses))
        new = tuple(out)
        if new != self._addresses:
            self._addresses = new
            if self.on_change is not None:
                self.on_change(new)

    async def refresh(self) -> None:
        """Resolve every name once, concurrently; never raises (failures are recorded)."""
        if self.names:
            await asyncio.gather(*(self._refresh_one(st) for st in self.names.values()))
        self.rounds += 1
        self._rebuild()

    async def _refresh_one(self, st: NameState) -> None:
        if st.pending is None or st.pending.done():
            st.pending = asyncio.ensure_future(self._resolve(st.host))
        st.lookups += 1
        try:
            # shield: a lookup outliving its timeout keeps running; the next round waits on
            # it rather than starting another (no pile-up of stuck lookups).
            async with asyncio.timeout(self.timeout_s):
                got = await asyncio.shield(st.pending)
        except TimeoutError:
            self._failed(st, f"timed out after {self.timeout_s:g} s")
            return
        except Exception as exc:  # noqa: BLE001 - any resolver failure is reported, never raised
            st.pending = None
            self._failed(st, _describe(exc))
            return
        st.pending = None
        addresses = tuple(sorted({a for a in got if is_ipv4(a)}, key=ipaddress.IPv4Address))
        if not addresses:
            self._failed(st, "no IPv4 address")
            return
        addresses = addresses[:MAX_ADDRESSES_PER_NAME]
        now = time.time()
        if not st.ok and st.consecutive_failures:
            log.info("gossip peers %s:%d resolve again: %d addresses", st.host, st.port, len(addresses))
        if addresses != st.addresses:
            log.debug("gossip peers %s:%d -> %s", st.host, st.port, ", ".join(addresses))
            st.addresses, st.changed_at = addresses, now
        st.ok, st.error, st.resolved_at, st.consecutive_failures = True, None, now, 0

    def _failed(self, st: NameState, why: str) -> None:
        if st.consecutive_failures == 0:
            kept = f"; keeping its {len(st.addresses)} last addresses" if st.addresses else ""
            log.warning("gossip peers %s:%d do not resolve (%s); retrying%s", st.host, st.port, why, kept)
        st.ok, st.error = False, why
        st.failures += 1
        st.consecutive_failures += 1

    def next_delay(self) -> float:
        """Seconds until the next round: the interval, or sooner while a name has never
        resolved (a pod's own record may take a moment to appear)."""
        never = [st.consecutive_failures for st in self.names.values() if st.resolved_at is None]
        if not never:
            return self.interval_s
        return float(min(self.interval_s, FIRST_RETRY_S * 2.0 ** (max(1, min(never)) - 1)))

    async def run(self) -> None:
        """Refresh forever (until cancelled)."""
        while True:
            await self.refresh()
            await asyncio.sleep(self.next_delay())

    def close(self) -> None:
        """Drop lookups still in flight (their threads finish on their own, unheard)."""
        for st in self.names.values():
            if st.pending is not None and not st.pending.done():
                st.pending.cancel()
            st.pending = None

    def snapshot(self) -> dict[str, Any]:
        """For the status document: the addresses in use and how each name resolves."""
        return {
            "addresses": len(self._addresses),
            "interval_s": self.interval_s,
            "rounds": self.rounds,
            "names": [st.snapshot() for st in self.names.values()],
            "unresolved": [f"{st.host}:{st.port}" for st in self.names.values() if not st.ok],
        }


def _describe(exc: BaseException) -> str:
    if isinstance(exc, socket.gaierror) and exc.args:
        return str(exc.args[-1])
    return str(exc) or type(exc).__name__
