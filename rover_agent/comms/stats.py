"""Gossip's counters (``GossipStats``): what came in and went out, and why each refusal."""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any


@dataclass
class GossipStats:
    """Counters for /metrics and tests. ``rejected`` is keyed by ``Reason`` value; ``kernel_drops``
    in a snapshot is what never reached the pipeline (the socket's queue was full)."""

    packets_in: int = 0
    packets_out: int = 0
    bytes_in: int = 0
    bytes_out: int = 0
    own: int = 0  # our own datagrams looped back by the network
    stale: int = 0  # authentic, but not newer than what is in force
    send_errors: int = 0
    receive_errors: int = 0  # reading the socket failed (not a refused datagram: see ``rejected``)
    host_errors: int = 0
    accepted: Counter[str] = field(default_factory=Counter)
    adopted: Counter[str] = field(default_factory=Counter)
    rejected: Counter[str] = field(default_factory=Counter)
    discovery: dict[str, Any] | None = None  # unicast peers by name: PeerResolver.snapshot()
    fanout: dict[str, Any] | None = None  # unicast STATE fan-out: FanOut.snapshot()
    # The socket's kernel drop counter (``sockets.kernel_drops``), read when a snapshot is
    # taken; None before the socket is open or where the system does not report it.
    read_kernel_drops: Callable[[], int | None] | None = field(default=None, repr=False, compare=False)

    def snapshot(self) -> dict[str, Any]:
        drops = self.read_kernel_drops() if self.read_kernel_drops is not None else None
        extra = {k: v for k, v in (("discovery", self.discovery), ("fanout", self.fanout), ("kernel_drops", drops))
                 if v is not None}
        return {**extra,
            "packets_in": self.packets_in, "packets_out": self.packets_out,
            "bytes_in": self.bytes_in, "bytes_out": self.bytes_out, "own": self.own,
            "stale": self.stale, "send_errors": self.send_errors,
            "receive_errors": self.receive_errors, "host_errors": self.host_errors,
            "accepted": dict(self.accepted), "adopted": dict(self.adopted), "rejected": dict(self.rejected),
        }
