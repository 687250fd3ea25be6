"""The peers gossip has heard: the latest STATE of each, and which fell silent.

Gossip's own view, for catching lagging teammates up and telling the host who was lost; the
rover keeps its richer table (positions in its field, c_k for fusion) from ``on_peer_state``.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from dataclasses import dataclass

from .messages import StateMsg
from .peers import Address

__all__ = ["Address", "PeerInfo", "PeerTable"]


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
