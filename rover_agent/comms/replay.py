"""The replay guard: every datagram is accepted at most once, in whatever order it arrives."""

from __future__ import annotations

import time
from dataclasses import dataclass, field

from .errors import Reason, Rejected


@dataclass
class _Boot:
    boot_id: int
    highest: int = 0
    bitmap: int = 0  # bit i set: sequence (highest - i) already seen
    last_heard: float = 0.0


@dataclass
class _Sender:
    current: _Boot
    retired: list[int] = field(default_factory=list)


class ReplayGuard:
    """Refuses a datagram seen before, whatever order datagrams arrive in.

    Per sender it keeps the current boot id with the highest sequence seen and a bitmap of
    the ``window`` sequences below it (as IPsec's anti-replay window): a reordered datagram
    inside the window passes once, a repeated one or one older than the window is refused.
    No clocks of other rovers are used; ``now`` is this rover's monotonic clock.

    Boot ids. A restarted rover draws a new random boot id and starts its sequence again, so
    a new boot id must be accepted. Only the AEAD makes that safe: the guard must be asked
    *after* authentication, and without the swarm key nobody can produce a packet with a new
    boot id (or any packet) that passes. What an insider-free attacker *can* do is record
    authentic traffic and replay it later. Defences, in order:

    - a boot id the sender has moved away from is remembered (``retired``) and refused
      forever (``stale_boot``), so a recording of an earlier run cannot be replayed to a
      rover that saw the sender restart;
    - a different boot id while the current one was heard within ``reboot_quiet_s`` is
      refused (``boot_conflict``): a real restart implies silence, so a replay injected
      while the real rover talks cannot take over its identity (nor can a second process
      misconfigured with the same id flap the table);
    - a recording of a run this rover never saw, replayed while the real rover is silent,
      is accepted once per packet. It can only show stale STATE: targets, commands and
      markers are Lamport-versioned, so replaying them never rolls anything back. The real
      rover's next run then retires the replayed boot.

    Memory is bounded: at most ``max_senders`` senders (least recently heard dropped first)
    and ``max_retired`` retired boot ids per sender.
    """

    def __init__(self, *, window: int = 256, reboot_quiet_s: float = 2.0, max_senders: int = 4096,
                 max_retired: int = 16) -> None:
        self.window = window
        self.reboot_quiet_s = reboot_quiet_s
        self.max_senders = max_senders
        self.max_retired = max_retired
        self._senders: dict[str, _Sender] = {}

    def check(self, sender: str, boot_id: int, seq: int, now: float | None = None) -> None:
        """Raise ``Rejected`` if (sender, boot_id, seq) must be refused; records nothing."""
        self._verdict(sender, boot_id, seq, self._now(now))

    def accept(self, sender: str, boot_id: int, seq: int, now: float | None = None) -> None:
        """``check`` and, when it passes, record the datagram as seen."""
        t = self._now(now)
        self._verdict(sender, boot_id, seq, t)
        entry = self._senders.get(sender)
        if entry is None:
            if len(self._senders) >= self.max_senders:
                oldest = min(self._senders, key=lambda s: self._senders[s].current.last_heard)
                del self._senders[oldest]
            entry = _Sender(_Boot(boot_id))
            self._senders[sender] = entry
        elif entry.current.boot_id != boot_id:
            entry.retired.append(entry.current.boot_id)
            del entry.retired[: -self.max_retired]
            entry.current = _Boot(boot_id)
        b = entry.current
        b.last_heard = t
        if seq > b.highest:
            shift = seq - b.highest
            b.bitmap = ((b.bitmap << shift) | 1) & ((1 << self.window) - 1) if shift < self.window else 1
            b.highest = seq
        else:
            b.bitmap |= 1 << (b.highest - seq)

    def current_boot(self, sender: str) -> int | None:
        entry = self._senders.get(sender)
        return None if entry is None else entry.current.boot_id

    def _verdict(self, sender: str, boot_id: int, seq: int, now: float) -> None:
        entry = self._senders.get(sender)
        if entry is None:
            return
        b = entry.current
        if boot_id != b.boot_id:
            if boot_id in entry.retired:
                raise Rejected(Reason.STALE_BOOT, sender)
            if now - b.last_heard < self.reboot_quiet_s:
                raise Rejected(Reason.BOOT_CONFLICT, sender)
            return
        if seq > b.highest:
            return
        age = b.highest - seq
        if age >= self.window or b.bitmap >> age & 1:
            raise Rejected(Reason.REPLAY, f"{sender} seq {seq}")

    @staticmethod
    def _now(now: float | None) -> float:
        return time.monotonic() if now is None else now
