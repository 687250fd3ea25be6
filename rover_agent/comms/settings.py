"""How one rover talks to the swarm (``GossipConfig``): group or unicast peers, rates, timeouts,
and the check that refuses a configuration that must not run."""

from __future__ import annotations

import ipaddress
import math
from dataclasses import dataclass

from . import fanout
from .peer_table import Address
from .peers import DEFAULT_INTERVAL_S, DEFAULT_TIMEOUT_S

DEFAULT_GROUP = "239.255.42.99"
DEFAULT_PORT = 47474
DEFAULT_JITTER = 0.2
# While datagrams keep coming, read them in batches this often instead of one wakeup each
# (``sockets.Endpoint``): a target waits at most this long in the socket, and a crowded
# rover wakes 8 times a second instead of 17. 0 reads each datagram as it arrives.
DEFAULT_RECEIVE_INTERVAL_S = 0.1


@dataclass(frozen=True)
class GossipConfig:
    """How one rover talks to the swarm. ``interface`` is the IPv4 address of the interface
    to send on and join the group on (127.0.0.1 for a swarm on one host); ``peers`` switches
    from multicast to unicast to each listed address, a host name meaning every IPv4
    address it resolves to, re-resolved every ``resolve_interval_s``.

    ``fanout`` > 0 (unicast only) bounds where each STATE goes: the peers that may be within
    ``fanout_near_m`` (rovers moving at up to ``fanout_speed_mps``) and ``fanout`` more in
    turn (``fanout.FanOut``); 0 sends it to every peer."""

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
    jitter: float = DEFAULT_JITTER  # +- fraction of the state period
    dropout_s: float = 60.0
    rebroadcasts: int = 3
    rebroadcast_interval_s: float = 0.3
    resend_interval_s: float = 1.0  # at most this often per kind (and peer, when unicast)
    sweep_interval_s: float = 0.5
    receive_interval_s: float = DEFAULT_RECEIVE_INTERVAL_S
    # The phase of the wakeup grid (``pulse``) the looks at light traffic and the peer sweep
    # fall on: a rover gives its control tick's, so they share the tick's wakeups.
    wake_phase_s: float = 0.0
    # The grid's interval the heartbeat falls on (a rover gives its control period), so a
    # STATE goes out in a tick's wakeup instead of one of its own; 0: on its own times.
    wake_interval_s: float = 0.0
    resolve_interval_s: float = DEFAULT_INTERVAL_S
    resolve_timeout_s: float = DEFAULT_TIMEOUT_S
    fanout: int = 0
    fanout_near_m: float = 20.0
    fanout_speed_mps: float = 2.0

    def check(self) -> None:
        """ValueError for a configuration that must not run (e.g. no key on a real network)."""
        ip = ipaddress.IPv4Address(self.group)
        if not self.peers and not ip.is_multicast:
            raise ValueError(f"gossip group {self.group} is not an IPv4 multicast address")
        if not 1 <= self.port <= 65535:
            raise ValueError(f"gossip port {self.port} outside 1..65535")
        if self.state_rate_hz <= 0 or self.dropout_s <= 0 or not 0 <= self.jitter < 1:
            raise ValueError("state rate and dropout must be positive, jitter in [0, 1)")
        if not (math.isfinite(self.wake_phase_s) and 0.0 <= self.wake_interval_s <= 60.0):
            raise ValueError(f"wakeup grid phase {self.wake_phase_s} / interval {self.wake_interval_s} s not usable")
        if not 0.0 <= self.receive_interval_s <= 1.0:
            raise ValueError(f"gossip receive interval {self.receive_interval_s} s outside [0, 1]")
        if self.resolve_interval_s <= 0 or self.resolve_timeout_s <= 0:
            raise ValueError("peer resolve interval and timeout must be positive")
        if self.fanout_near_m < 0 or self.fanout_speed_mps < 0:
            raise ValueError("gossip fanout near radius and speed must not be negative")
        why = fanout.config_problem(self.fanout, self.peers, self.dropout_s, self.state_rate_hz, self.jitter)
        if why is not None:
            raise ValueError(why)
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
