"""The UDP sockets gossip runs on, multicast or unicast, and the datagram protocol that hands
what arrives to the receive pipeline."""

from __future__ import annotations

import asyncio
import ipaddress
import socket
import struct
from collections.abc import Callable
from typing import Any

from ..vocabulary import MAX_DATAGRAM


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


# Datagrams read per wakeup at most: the event loop hands over one, the rest that queued
# meanwhile (a swarm's heartbeats while the control tick ran) are read at once, each saving
# a turn of the loop; bounded so a flood cannot hold the loop from the control task.
MAX_BATCH = 64
_RECV_BYTES = MAX_DATAGRAM + 1  # one byte more than a datagram may hold, so a longer one is seen as oversize


class Endpoint(asyncio.DatagramProtocol):
    """Hands each datagram to ``on_datagram`` (which must not raise) and each socket error to
    ``on_error``. ``sock`` is the endpoint's own non-blocking socket, drained after each
    datagram the loop reports."""

    def __init__(self, sock: socket.socket, on_datagram: Callable[[bytes, Any], None],
                 on_error: Callable[[Exception], None]) -> None:
        self.sock = sock
        self.on_datagram = on_datagram
        self.on_error = on_error

    def datagram_received(self, data: bytes, addr: Any) -> None:
        self.on_datagram(data, addr)
        recv = self.sock.recvfrom
        for _ in range(MAX_BATCH - 1):
            try:
                data, addr = recv(_RECV_BYTES)
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:
                self.on_error(exc)
                return
            self.on_datagram(data, addr)

    def error_received(self, exc: Exception) -> None:
        # Sending on a link that is down lands here (ENETUNREACH, ENETDOWN): count, carry on.
        self.on_error(exc)
