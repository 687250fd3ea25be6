"""The UDP sockets gossip runs on, multicast or unicast, and the datagram protocol that hands
what arrives to the receive pipeline."""

from __future__ import annotations

import asyncio
import errno
import ipaddress
import math
import socket
import struct
from collections.abc import Callable
from typing import Any, Protocol, runtime_checkable

from ..pulse import next_on_grid
from ..vocabulary import MAX_DATAGRAM

# Bytes asked of the kernel for a gossip socket's receive queue. The default (about 200 kB)
# holds 150-300 datagrams once the kernel's bookkeeping is counted, fewer than the first
# interval of a flood brings while the endpoint reads light traffic in batches (500 at 5,000 a
# second); 1 MiB holds several times that. The kernel caps the request at net.core.rmem_max,
# and the memory is taken only while datagrams wait.
RECEIVE_BUFFER_BYTES = 1 << 20
# getsockopt(SO_MEMINFO) (Linux): nine counters of the socket's memory, the last of them the
# datagrams dropped because its receive queue was full.
_SO_MEMINFO = getattr(socket, "SO_MEMINFO", 55)
_MEMINFO = struct.Struct("9I")


def kernel_drops(sock: socket.socket) -> int | None:
    """Datagrams the kernel dropped on ``sock`` before the daemon could read them (its receive
    queue was full), or None where the system does not report it: refused datagrams are
    counted by the receive pipeline, these never reach it."""
    try:
        raw = sock.getsockopt(socket.SOL_SOCKET, _SO_MEMINFO, _MEMINFO.size)
    except OSError:
        return None
    return _MEMINFO.unpack(raw)[-1] if len(raw) == _MEMINFO.size else None


def _ask_receive_buffer(sock: socket.socket) -> None:
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECEIVE_BUFFER_BYTES)
    except OSError:  # a kernel that refuses keeps its default: gossip works, a flood loses more
        pass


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
        _ask_receive_buffer(sock)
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
        _ask_receive_buffer(sock)
        sock.bind((host, port))
        sock.setblocking(False)
    except BaseException:
        sock.close()
        raise
    return sock


# Datagrams read per wakeup at most: the event loop hands over one, the rest that queued
# meanwhile (a swarm's heartbeats while the control tick ran) are read at once, each saving
# a turn of the loop; bounded so a flood cannot hold the loop from the control task.
MAX_BATCH = 64
_RECV_BYTES = MAX_DATAGRAM + 1  # one byte more than a datagram may hold, so a longer one is seen as oversize


@runtime_checkable
class Pausable(Protocol):
    """A transport whose reading can be switched off and on (asyncio's selector transports)."""

    def pause_reading(self) -> None: ...

    def resume_reading(self) -> None: ...


def can_pause(transport: Pausable) -> bool:
    """Whether pausing ``transport``'s reading works, tried once (paused, then resumed).

    Every asyncio transport declares ``pause_reading``, but the selector loop's datagram
    transport only implements it from a later 3.11 bug-fix release on: on 3.11.2 (Debian 12's
    and Raspberry Pi OS's Python) it raises NotImplementedError, which would surface from
    every wakeup that tries to batch. There the endpoint reads each datagram as it comes."""
    try:
        transport.pause_reading()
    except NotImplementedError:
        return False
    transport.resume_reading()
    return True


# Datagrams an interval below which traffic counts as light, so batching pays: a swarm's
# heartbeats, tens a second. Above it (a flood, a backlog) every wakeup has plenty to read
# anyway, and the endpoint reads as they come so the kernel's buffer (a few hundred datagrams)
# never has to hold an interval's worth.
LIGHT = MAX_BATCH // 4

# Errors a send reports through the transport (asyncio hands both its sends' and its own
# first read's errors to ``error_received``).
_SEND_ERRNOS = frozenset({errno.ENETUNREACH, errno.ENETDOWN, errno.EHOSTUNREACH, errno.EHOSTDOWN, errno.EMSGSIZE,
                          errno.EPERM, errno.EACCES, errno.ECONNREFUSED, errno.EADDRNOTAVAIL})


class Endpoint(asyncio.DatagramProtocol):
    """Hands each datagram to ``on_datagram``, each error of a send to ``on_send_error`` and
    each error reading the socket to ``on_receive_error``. ``sock`` is the endpoint's own
    non-blocking socket, drained after each datagram the loop reports.

    With ``poll_interval_s`` > 0 the endpoint reads light traffic in batches: when fewer than
    ``LIGHT`` datagrams came in the last interval it stops listening after a wakeup and reads
    what has queued every ``poll_interval_s``, and it listens again once a look finds nothing,
    or finds ``LIGHT`` or more. A swarm's heartbeats then wake the daemon about once an
    interval, not once a datagram, at the cost of up to one interval of delay; on a node
    running dozens of rovers to a core each wakeup costs more than reading a datagram. Heavy
    traffic is read as it comes, as without the interval, for as long as it stays heavy (it is
    judged by what an interval brings, not by what one wakeup finds), so the kernel's buffer
    holds at most one interval of light traffic.

    The looks fall at ``poll_phase_s`` + k ``poll_interval_s`` on the event loop's clock, the
    next such time after each wakeup: a process whose other periodic work runs on the same
    grid (a rover's control tick) then reads its traffic in the wakeup it has anyway, instead
    of being woken once more with cold caches.
    """

    def __init__(self, sock: socket.socket, on_datagram: Callable[[bytes, Any], None],
                 on_send_error: Callable[[Exception], None], on_receive_error: Callable[[OSError], None], *,
                 poll_interval_s: float = 0.0, poll_phase_s: float = 0.0) -> None:
        self.sock = sock
        self.on_datagram = on_datagram
        self.on_send_error = on_send_error
        self.on_receive_error = on_receive_error
        self.poll_interval_s = poll_interval_s
        self.poll_phase_s = poll_phase_s
        self._reading: Pausable | None = None
        self._poll: asyncio.Handle | None = None
        # While listening: datagrams read since ``_window_t`` (the event loop's clock).
        self._window_t = -math.inf
        self._window_n = 0

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        if self.poll_interval_s > 0 and isinstance(transport, Pausable) and can_pause(transport):
            self._reading = transport

    def connection_lost(self, exc: Exception | None) -> None:
        self._reading = None
        if self._poll is not None:
            self._poll.cancel()
            self._poll = None

    def datagram_received(self, data: bytes, addr: Any) -> None:
        self.on_datagram(data, addr)
        read = 1 + self._drain(MAX_BATCH - 1)
        if self._reading is None:
            return
        loop = asyncio.get_running_loop()
        now = loop.time()
        if now - self._window_t < self.poll_interval_s:
            self._window_n += read
            return
        if self._window_n + read >= LIGHT:  # the last interval was heavy: keep listening
            self._window_t, self._window_n = now, 0
            return
        self._reading.pause_reading()
        self._poll = loop.call_at(self._next_look(loop.time()), self._look)

    def _next_look(self, now: float) -> float:
        return next_on_grid(now, self.poll_phase_s, self.poll_interval_s)

    def _look(self) -> None:
        self._poll = None
        reading = self._reading
        if reading is None:
            return
        read = 0
        try:
            read = self._drain(MAX_BATCH)
        finally:
            # Whatever a handler did, the endpoint either looks again or listens again: it
            # never stays deaf.
            loop = asyncio.get_running_loop()
            if 0 < read < LIGHT:
                self._poll = loop.call_at(self._next_look(loop.time()), self._look)
            else:
                # Idle (read nothing: the next datagram decides afresh) or heavy (listen
                # for at least an interval).
                self._window_t, self._window_n = (-math.inf, 0) if read == 0 else (loop.time(), 0)
                reading.resume_reading()

    def _drain(self, limit: int) -> int:
        """Read and hand over up to ``limit`` queued datagrams; how many there were."""
        recv = self.sock.recvfrom
        for n in range(limit):
            try:
                data, addr = recv(_RECV_BYTES)
            except (BlockingIOError, InterruptedError):
                return n
            except OSError as exc:
                self.on_receive_error(exc)
                return n
            self.on_datagram(data, addr)
        return limit

    def error_received(self, exc: Exception) -> None:
        # A send on a link that is down lands here (ENETUNREACH, ENETDOWN), and so does an error
        # of the transport's own read: count each where it belongs, carry on.
        if isinstance(exc, OSError) and exc.errno not in _SEND_ERRNOS:
            self.on_receive_error(exc)
        else:
            self.on_send_error(exc)
