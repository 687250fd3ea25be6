"""The datagram endpoint on a real UDP socket: each datagram handed over once, in order,
whether read as it arrives or in batches while a stream keeps coming."""

from __future__ import annotations

import asyncio
import asyncio.selector_events
import socket
from typing import Any

import pytest

from rover_agent.comms.sockets import (
    MAX_BATCH,
    RECEIVE_BUFFER_BYTES,
    Endpoint,
    kernel_drops,
    multicast_socket,
    unicast_socket,
)
from rover_agent.pulse import next_on_grid

# Python 3.11.2 (Debian 12's) cannot pause a selector datagram transport: there the endpoint
# reads every datagram as it comes, and the tests of its batches do not apply.
batching = pytest.mark.skipif(
    asyncio.selector_events._SelectorDatagramTransport.pause_reading is asyncio.ReadTransport.pause_reading,
    reason="this Python's datagram transport cannot pause reading: no batches")


class Batches:
    """What the endpoint handed over, grouped by the turn of the event loop it came in."""

    def __init__(self) -> None:
        self.batches: list[list[bytes]] = []
        self.errors: list[Exception] = []
        self._open = False

    def on_datagram(self, data: bytes, addr: Any) -> None:
        if not self._open:
            self.batches.append([])
            self._open = True
            asyncio.get_running_loop().call_soon(self._close)
        self.batches[-1].append(data)

    def _close(self) -> None:
        self._open = False

    @property
    def datagrams(self) -> list[bytes]:
        return [d for b in self.batches for d in b]


async def endpoint(poll_interval_s: float, poll_phase_s: float = 0.0,
                   ) -> tuple[asyncio.DatagramTransport, Endpoint, Batches, tuple[str, int]]:
    sock = unicast_socket("127.0.0.1", 0)
    seen = Batches()
    transport, protocol = await asyncio.get_running_loop().create_datagram_endpoint(
        lambda: Endpoint(sock, seen.on_datagram, seen.errors.append, seen.errors.append, poll_interval_s=poll_interval_s,
                         poll_phase_s=poll_phase_s), sock=sock)
    return transport, protocol, seen, sock.getsockname()


async def just_after_a_look(interval: float, phase: float = 0.0) -> None:
    """Sleep until just after a point of the endpoint's grid: a datagram sent then makes a look
    an interval away, where one falling within the check's 10 ms poll would have run before it
    is looked at."""
    loop = asyncio.get_running_loop()
    await asyncio.sleep(next_on_grid(loop.time(), phase, interval) - loop.time() + 0.01)


def grid_just_passed(interval: float) -> float:
    """A phase whose grid point was 10 ms ago, for the same reason (without the wait)."""
    return (asyncio.get_running_loop().time() - 0.01) % interval


async def until(cond: Any, timeout: float) -> None:
    deadline = asyncio.get_running_loop().time() + timeout
    while not cond():
        assert asyncio.get_running_loop().time() < deadline, "timed out"
        await asyncio.sleep(0.01)


async def heartbeat_stream(out: socket.socket, addr: tuple[str, int], seen: Batches) -> None:
    """30 datagrams in threes 30 ms apart, as a few peers' heartbeats come: all handed over,
    once each and in order."""
    sent = [f"hb {i}".encode() for i in range(30)]
    for i, d in enumerate(sent):
        out.sendto(d, addr)
        if i % 3 == 2:
            await asyncio.sleep(0.03)
    await until(lambda: len(seen.datagrams) == len(sent), 5.0)
    assert seen.datagrams == sent and not seen.errors


@pytest.mark.asyncio
@pytest.mark.parametrize("interval", [0.0, 0.1])
async def test_a_heartbeat_stream_arrives_whole_and_in_order(interval: float) -> None:
    transport, protocol, seen, addr = await endpoint(interval)
    out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        await heartbeat_stream(out, addr, seen)
    finally:
        out.close()
        transport.close()


@pytest.mark.asyncio
async def test_where_the_datagram_transport_cannot_pause_every_datagram_is_read_as_it_comes(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """Python 3.11.2 (Debian 12's) declares but does not implement pausing a selector datagram
    transport (its pause_reading is the base class's, which raises NotImplementedError). There
    the endpoint must not try to batch: every datagram handed over, nothing raised into the
    event loop (which would log a traceback at every wakeup)."""
    cls = asyncio.selector_events._SelectorDatagramTransport
    monkeypatch.setattr(cls, "pause_reading", asyncio.ReadTransport.pause_reading)
    monkeypatch.setattr(cls, "resume_reading", asyncio.ReadTransport.resume_reading)
    loop = asyncio.get_running_loop()
    raised: list[dict[str, Any]] = []
    loop.set_exception_handler(lambda _loop, context: raised.append(context))
    transport, protocol, seen, addr = await endpoint(0.1)
    out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        await heartbeat_stream(out, addr, seen)
        assert raised == []
    finally:
        loop.set_exception_handler(None)
        out.close()
        transport.close()


@batching
@pytest.mark.asyncio
async def test_light_traffic_waits_for_the_next_look_then_listening_resumes() -> None:
    """After a wakeup for one datagram the endpoint stops listening; what queues meanwhile is
    read in one look, and once a look finds nothing it listens again."""
    transport, protocol, seen, addr = await endpoint(1.0, grid_just_passed(1.0))
    out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        out.sendto(b"first", addr)
        await until(lambda: seen.datagrams == [b"first"], 2.0)
        assert not transport.is_reading()  # type: ignore[attr-defined]
        queued = [f"q {i}".encode() for i in range(5)]
        for d in queued:
            out.sendto(d, addr)
        await until(lambda: len(seen.datagrams) == 6, 3.0)
        assert seen.batches[-1] == queued  # all five in one look
        await until(lambda: transport.is_reading(), 3.0)  # type: ignore[attr-defined]
        out.sendto(b"late", addr)
        await until(lambda: seen.datagrams[-1:] == [b"late"], 2.0)
        assert not seen.errors
    finally:
        out.close()
        transport.close()


@batching
@pytest.mark.asyncio
async def test_the_looks_fall_on_the_grid_the_endpoint_was_given() -> None:
    """Each look is scheduled for phase + k * interval, the next such time: where a rover's
    control tick runs on the same grid, reading gossip takes no wakeup of its own."""
    interval, phase = 0.2, 0.0731
    transport, protocol, seen, addr = await endpoint(interval, phase)
    out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    loop = asyncio.get_running_loop()
    try:
        whens = []
        for i in range(4):
            await just_after_a_look(interval, phase)
            out.sendto(f"hb {i}".encode(), addr)
            await until(lambda: len(seen.datagrams) == i + 1, 3.0)
            handle = protocol._poll
            assert handle is not None  # light traffic: the endpoint now waits for its next look
            now = loop.time()
            k = (handle.when() - phase) / interval
            assert abs(k - round(k)) < 1e-6 and now < handle.when() <= now + interval + 1e-6, (now, handle.when())
            whens.append(handle.when())
            await until(lambda: protocol._poll is None and transport.is_reading(), 3.0)  # type: ignore[attr-defined]
        assert len(set(whens)) == len(whens)
        assert protocol._next_look(phase + 3 * interval - 1e-9) == pytest.approx(phase + 4 * interval)  # run a hair early
        assert protocol._next_look(phase + 3.5 * interval) == pytest.approx(phase + 4 * interval)
    finally:
        out.close()
        transport.close()


@batching
@pytest.mark.asyncio
async def test_heavy_traffic_is_read_as_it_comes() -> None:
    """A look that finds a flood or a backlog listens again at once, and goes on listening while
    an interval brings that much: the backlog drains a batch a turn, and the kernel's buffer
    never has to hold an interval of heavy traffic."""
    transport, protocol, seen, addr = await endpoint(5.0, grid_just_passed(5.0))
    out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        out.sendto(b"first", addr)
        await until(lambda: seen.datagrams == [b"first"], 2.0)  # now paused, next look in 5 s
        assert protocol._poll is not None
        protocol._poll.cancel()
        sent = [f"q {i}".encode() for i in range(2 * MAX_BATCH + 5)]
        for d in sent:
            out.sendto(d, addr)
        protocol._look()  # the look falls due with the backlog queued
        assert transport.is_reading()  # type: ignore[attr-defined]
        await until(lambda: len(seen.datagrams) == 1 + len(sent), 2.0)
        assert seen.datagrams[1:] == sent
        assert [len(b) for b in seen.batches[1:]] == [MAX_BATCH, MAX_BATCH, 5]
        assert transport.is_reading()  # type: ignore[attr-defined]  # heavy: listening for an interval at least
    finally:
        out.close()
        transport.close()


@batching
@pytest.mark.asyncio
async def test_a_handler_that_raises_in_a_look_leaves_the_endpoint_listening() -> None:
    sock = unicast_socket("127.0.0.1", 0)
    got: list[bytes] = []

    def on_datagram(data: bytes, addr: Any) -> None:
        got.append(data)
        if data == b"boom":
            raise RuntimeError("a handler bug")

    transport, protocol = await asyncio.get_running_loop().create_datagram_endpoint(
        lambda: Endpoint(sock, on_datagram, lambda e: None, lambda e: None, poll_interval_s=5.0), sock=sock)
    out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        out.sendto(b"first", sock.getsockname())
        await until(lambda: got == [b"first"], 2.0)
        assert protocol._poll is not None
        protocol._poll.cancel()
        out.sendto(b"boom", sock.getsockname())
        with pytest.raises(RuntimeError):
            protocol._look()
        assert transport.is_reading()  # type: ignore[attr-defined]
        out.sendto(b"after", sock.getsockname())
        await until(lambda: got[-1:] == [b"after"], 2.0)
    finally:
        out.close()
        transport.close()


@batching
@pytest.mark.asyncio
async def test_closing_while_paused_stops_the_looks() -> None:
    transport, protocol, seen, addr = await endpoint(0.05)
    out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        out.sendto(b"one", addr)
        await until(lambda: seen.datagrams == [b"one"], 2.0)
        transport.close()
        await asyncio.sleep(0.2)  # a look that fell due after closing would read a closed socket
        assert protocol._poll is None and not seen.errors
    finally:
        out.close()


@pytest.mark.asyncio
async def test_a_failed_read_is_a_receive_error_and_reading_goes_on() -> None:
    """An error reading the socket is handed to the receive side, never the send side."""
    sock = unicast_socket("127.0.0.1", 0)
    got: list[bytes] = []
    send_errors: list[Exception] = []
    receive_errors: list[OSError] = []

    class Failing:
        """The socket, whose next read fails once (as a read can with ENOBUFS)."""

        def __init__(self) -> None:
            self.fail = True

        def recvfrom(self, n: int) -> tuple[bytes, Any]:
            if self.fail:
                self.fail = False
                raise OSError(105, "No buffer space available")
            return sock.recvfrom(n)

    failing = Failing()
    transport, protocol = await asyncio.get_running_loop().create_datagram_endpoint(
        lambda: Endpoint(failing, lambda d, a: got.append(d), send_errors.append, receive_errors.append),  # type: ignore[arg-type]
        sock=sock)
    out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        for d in (b"a", b"b"):
            out.sendto(d, sock.getsockname())
        await until(lambda: len(got) == 2, 2.0)
        assert got == [b"a", b"b"] and [e.errno for e in receive_errors] == [105] and not send_errors
    finally:
        out.close()
        transport.close()


def test_the_gossip_sockets_ask_for_a_queue_a_flood_s_first_interval_fits_in() -> None:
    """The kernel grants up to its rmem_max (and reports twice what it granted)."""
    cap = int(open("/proc/sys/net/core/rmem_max").read())
    for sock in (unicast_socket("127.0.0.1", 0), multicast_socket("239.255.77.13", 0, "127.0.0.1")):
        with sock:
            assert sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF) >= 2 * min(RECEIVE_BUFFER_BYTES, cap)


def test_kernel_drops_count_what_a_full_queue_refused() -> None:
    """Every datagram sent to an unread socket is either queued (read afterwards) or counted
    as dropped by the kernel, exactly; a closed socket reports nothing rather than raising."""
    sent = 5000
    with unicast_socket("127.0.0.1", 0) as rx, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
        assert kernel_drops(rx) == 0
        for i in range(sent):
            tx.sendto(i.to_bytes(4, "big") * 100, rx.getsockname())
        queued = 0
        while True:
            try:
                rx.recv(2048)
            except BlockingIOError:
                break
            queued += 1
        drops = kernel_drops(rx)
        print(f"queued {queued}, dropped {drops} of {sent}")
        assert drops is not None and drops > 0 and queued + drops == sent
    assert kernel_drops(rx) is None

