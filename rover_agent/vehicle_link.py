"""The vehicle simulator's MAVLink links: UDP endpoints and PX4's telemetry stream rates.

A PX4 autopilot runs one MAVLink instance per link, each with a mode that sets which messages it
streams and how often: its SITL sends an "onboard" stream to UDP 14540 (the API link MAVSDK and
offboard programs use) and a "normal" stream to UDP 14550 (the ground-station link QGroundControl
listens on). ``STREAM_RATES`` holds the rates PX4 configures for the messages this simulator
sends, in Hz; a station may change any of them with MAV_CMD_SET_MESSAGE_INTERVAL. Rates above
the simulation rate are capped at it, since nothing new exists between two ticks.

URLs are the ones MAVSDK and PX4 users know: ``udpout://HOST:PORT`` sends to a station listening
there (hostnames are resolved again every few seconds, so a station that appears later, or moves
to a new address, is found), ``udpin://ADDR:PORT`` listens and answers every station heard in the
last ``PEER_TIMEOUT_S`` seconds.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from rover_agent import mavlink_wire
from rover_agent.mavlink_wire import Message, ParseStats

log = logging.getLogger("rover_agent.vehicle_sim")

PEER_TIMEOUT_S = 10.0
RESOLVE_EVERY_S = 5.0
# A GPS receiver publishes a few fixes a second; PX4 streams GPS_RAW_INT at each one on an
# onboard link ("unlimited" rate there).
GPS_HZ = 5.0

STREAM_RATES: dict[str, dict[str, float]] = {
    # PX4 MAVLINK_MODE_ONBOARD (the 14540 API link).
    "onboard": {
        "HEARTBEAT": 1.0,
        "SYS_STATUS": 5.0,
        "EXTENDED_SYS_STATE": 5.0,
        "ATTITUDE": 100.0,
        "GPS_RAW_INT": GPS_HZ,
        "GLOBAL_POSITION_INT": 50.0,
        "LOCAL_POSITION_NED": 30.0,
        "VFR_HUD": 10.0,
        "BATTERY_STATUS": 0.5,
        "HOME_POSITION": 0.5,
    },
    # PX4 MAVLINK_MODE_NORMAL (the 14550 ground-station link).
    "normal": {
        "HEARTBEAT": 1.0,
        "SYS_STATUS": 1.0,
        "EXTENDED_SYS_STATE": 1.0,
        "ATTITUDE": 15.0,
        "GPS_RAW_INT": 5.0,
        "GLOBAL_POSITION_INT": 5.0,
        "LOCAL_POSITION_NED": 1.0,
        "VFR_HUD": 4.0,
        "BATTERY_STATUS": 0.5,
        "HOME_POSITION": 0.5,
    },
}


class LinkUrlError(ValueError):
    """A MAVLink URL this simulator cannot open; the message says which and why."""


@dataclass(frozen=True)
class LinkUrl:
    kind: str  # "udpout" or "udpin"
    host: str
    port: int

    @classmethod
    def parse(cls, url: str) -> LinkUrl:
        scheme, sep, rest = url.partition("://")
        if not sep or scheme not in ("udpout", "udpin"):
            raise LinkUrlError(f"MAVLink URL {url!r}: use udpout://HOST:PORT or udpin://ADDR:PORT")
        host, sep, port_s = rest.rpartition(":")
        if not sep or not port_s.isdigit() or not 0 < int(port_s) < 65536:
            raise LinkUrlError(f"MAVLink URL {url!r}: the port must be a number in 1..65535")
        host = host or ("0.0.0.0" if scheme == "udpin" else "127.0.0.1")
        return cls(scheme, host, int(port_s))


class Link(asyncio.DatagramProtocol):
    """One MAVLink link: its socket, its sequence numbers and its stream schedule."""

    def __init__(
        self,
        url: str,
        profile: str,
        *,
        system_id: int,
        component_id: int,
        max_rate_hz: float,
        on_message: Callable[[Message, Link], None],
    ) -> None:
        self.url = LinkUrl.parse(url)
        self.name = url
        self.profile = profile
        self.system_id = system_id
        self.component_id = component_id
        self.max_rate_hz = max_rate_hz
        self.on_message = on_message
        self.rates: dict[str, float] = dict(STREAM_RATES[profile])
        self._next_due: dict[str, float] = {}
        self.seq = 0
        self.sent = 0
        self.received = 0
        self.stats = ParseStats()
        self.peers: dict[tuple[str, int], float] = {}
        self._target: tuple[str, int] | None = None
        self._transport: asyncio.DatagramTransport | None = None
        self._resolver: asyncio.Task[None] | None = None

    # -- socket --------------------------------------------------------------------------------

    async def open(self) -> None:
        loop = asyncio.get_running_loop()
        local = (self.url.host, self.url.port) if self.url.kind == "udpin" else ("0.0.0.0", 0)
        try:
            transport, _ = await loop.create_datagram_endpoint(lambda: self, local_addr=local, family=socket.AF_INET)
        except OSError as exc:
            reason = exc.strerror or exc
            raise LinkUrlError(f"MAVLink URL {self.name!r}: cannot open UDP {local[0]}:{local[1]}: {reason}") from None
        self._transport = transport
        if self.url.kind == "udpout":
            self._resolver = asyncio.create_task(self._resolve_forever(), name=f"resolve {self.name}")

    def close(self) -> None:
        if self._resolver is not None:
            self._resolver.cancel()
        if self._transport is not None:
            self._transport.close()
            self._transport = None

    async def _resolve_forever(self) -> None:
        loop = asyncio.get_running_loop()
        while True:
            try:
                infos = await loop.getaddrinfo(self.url.host, self.url.port, family=socket.AF_INET, type=socket.SOCK_DGRAM)
                target = infos[0][4][:2]
                if target != self._target:
                    log.info("%s: sending to %s:%d", self.name, *target)
                self._target = (str(target[0]), int(target[1]))
            except OSError as exc:
                if self._target is None:
                    log.info("%s: %s not resolvable yet (%s)", self.name, self.url.host, exc)
            await asyncio.sleep(RESOLVE_EVERY_S)

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        now = time.monotonic()
        if self.url.kind == "udpin":
            self.peers[(addr[0], addr[1])] = now
        for msg in mavlink_wire.parse(data, self.stats):
            if msg.sysid == self.system_id and msg.compid == self.component_id:
                continue  # our own echo (a loop in the network): never act on it
            self.received += 1
            try:
                self.on_message(msg, self)
            except Exception:  # a malformed request must not stop the vehicle
                log.exception("%s: handling %s from %d/%d failed", self.name, msg.name, msg.sysid, msg.compid)

    def error_received(self, exc: Exception) -> None:
        log.debug("%s: %s", self.name, exc)

    def destinations(self, now: float) -> list[tuple[str, int]]:
        if self.url.kind == "udpout":
            return [self._target] if self._target is not None else []
        for addr, seen in list(self.peers.items()):
            if now - seen > PEER_TIMEOUT_S:
                del self.peers[addr]
        return list(self.peers)

    def send(self, name: str, fields: dict[str, Any], now: float | None = None) -> None:
        """Frame one message and send it to every station on this link (none: dropped)."""
        transport = self._transport
        if transport is None:
            return
        dests = self.destinations(time.monotonic() if now is None else now)
        if not dests:
            return
        frame = mavlink_wire.encode(name, fields, seq=self.seq, sysid=self.system_id, compid=self.component_id)
        self.seq = (self.seq + 1) & 0xFF
        for addr in dests:
            with contextlib.suppress(OSError):
                transport.sendto(frame, addr)
        self.sent += 1

    # -- stream schedule -----------------------------------------------------------------------

    def set_interval(self, name: str, interval_us: float) -> None:
        """MAV_CMD_SET_MESSAGE_INTERVAL: -1 stops a stream, 0 restores the profile's rate."""
        if interval_us < 0:
            self.rates[name] = 0.0
        elif interval_us == 0:
            self.rates[name] = STREAM_RATES[self.profile].get(name, 0.0)
        else:
            self.rates[name] = 1e6 / interval_us
        self._next_due.pop(name, None)

    def due(self, now: float) -> list[str]:
        """The streams to send now (each at most once, never in bursts).

        A stream goes out on the multiples of its period on the monotonic clock (a new one at
        once, then on that grid), so streams whose rates divide each other (10, 5, 1, 0.5 Hz)
        go out together, in one wakeup, and after a stall one resumes at the next multiple
        instead of catching up."""
        out = []
        slack = self._slack
        for name, hz in self.rates.items():
            if hz <= 0.0 or not math.isfinite(hz):
                continue
            at = self._next_due.get(name)
            if at is None or now + slack >= at:
                out.append(name)
                period = 1.0 / min(hz, self.max_rate_hz)
                # The multiple served now (a hair over, so that rounding cannot serve it twice), then the next.
                served = math.floor((now + slack) / period + 1e-6)
                self._next_due[name] = (served + 1.0) * period
        return out

    def next_due(self) -> float:
        """When the next stream is due (within the slack ``due`` allows); ``inf`` with none."""
        at = math.inf
        for name, hz in self.rates.items():
            if hz > 0.0 and math.isfinite(hz):
                at = min(at, self._next_due.get(name, -math.inf))
        return at - self._slack

    @property
    def _slack(self) -> float:
        # Half a simulation period: a stream at the simulation rate goes out at each of its due times.
        return 0.5 / self.max_rate_hz
