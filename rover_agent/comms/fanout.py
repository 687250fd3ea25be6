"""Bounded fan-out of the STATE heartbeat over unicast peers (``FanOut``).

All-to-all, every rover's STATE reaches every peer each period: N - 1 datagrams received a
period per rover, growing with the swarm. With a fan-out F a rover sends each STATE to

- every peer that may be near (the local planner needs fresh positions of rovers that could
  come within its reach), every period: a peer is near when its last reported position,
  less the distance it could have driven since (``speed_mps`` times the age of that
  report), is within ``near_m`` of this rover;
- F more addresses, the next F of a cycle over all known addresses in a random order of this
  rover's own (addresses just resolved and never heard from included), taking up where the
  last period stopped. So every address hears from this rover at least once in any
  ``ceil(N / F)`` consecutive periods: a bound, not an expectation. The order is drawn once
  and kept; drawing a new one per pass would let an address sent to first in one pass and
  last in the next wait ``2 ceil(N / F) - 1`` periods. Orders of different rovers differ,
  so no address gets everyone's heartbeat in the same period.

An address that appears between periods is put next in the cycle (a new rover hears from
everyone within a period or two); one that disappears leaves it at once and is never sent
to again. Only the heartbeat goes this way: targets, commands and markers still go to every
address, and a teammate whose STATE shows it lags is still caught up by whoever hears it.

A peer is heard only every ``ceil(N / F)`` periods, so the dropout time must cover that with
room for lost datagrams: ``effective()`` raises F as far as ``needed()`` says, and
``problem()`` is the refusal of a configuration whose peer list already makes F too small.
Pure: no sockets, no clock; the caller gives the addresses, the positions and the ages.
"""

from __future__ import annotations

import math
import random
from collections.abc import Iterable, Sequence
from typing import Any

from ..control.field import GeoProjector
from .peers import Address, is_ipv4

DROPOUT_MARGIN = 3.0  # the rotation fits a third of the dropout time: two lost heartbeats in a row are not a loss

Place = tuple[float, float]  # (lat, lon) degrees


def period_s(rate_hz: float, jitter: float) -> float:
    """The longest time between two heartbeats (the jitter lengthens some periods)."""
    return (1.0 + jitter) / rate_hz


def max_periods(dropout_s: float, rate_hz: float, jitter: float) -> int:
    """The most heartbeat periods a rotation may take: those that fit ``dropout_s / DROPOUT_MARGIN``."""
    return max(1, math.floor(dropout_s / DROPOUT_MARGIN / period_s(rate_hz, jitter)))


def needed(n: int, periods: int) -> int:
    """The smallest fan-out that sends to each of ``n`` addresses within ``periods`` periods."""
    return max(1, math.ceil(n / periods)) if n else 0


def problem(fanout: int, n: int, dropout_s: float, rate_hz: float, jitter: float) -> str | None:
    """Why a fan-out cannot be used with ``n`` known peer addresses, or None."""
    if fanout < 0:
        return f"gossip fanout must be 0 (every peer) or positive, got {fanout}"
    if fanout == 0 or n <= fanout:
        return None
    least = needed(n, max_periods(dropout_s, rate_hz, jitter))
    if fanout >= least:
        return None
    every = math.ceil(n / fanout) * period_s(rate_hz, jitter)
    return (f"gossip fanout {fanout} over {n} peers: a peer would hear this rover only every {every:.1f} s, more than "
            f"a third of the dropout time {dropout_s:g} s, and take it for lost; use a fanout of at least {least} "
            f"or a longer dropout")


def config_problem(fanout: int, peers: Sequence[Address], dropout_s: float, rate_hz: float, jitter: float) -> str | None:
    """Why a fan-out cannot run over the configured ``peers``, or None: it needs unicast peers,
    and the literal addresses among them (known before any name resolves) must already fit
    the dropout time. Names are counted as they resolve, and ``FanOut.effective`` raises the
    fan-out for them with a warning instead: a name's pod count is not known at start."""
    if fanout and not peers:
        return "a gossip fanout applies to unicast peers only (multicast reaches every rover in one send)"
    return problem(fanout, len({(h, p) for h, p in peers if is_ipv4(h)}), dropout_s, rate_hz, jitter)


class FanOut:
    """Where this rover's next heartbeat goes (see the module's docstring).

    ``fanout`` 0 means every address; ``near_m`` and ``speed_mps`` define "near". With
    ``periods`` (``max_periods`` of the dropout time) the fan-out used over N addresses is
    raised to ``needed(N, periods)`` when it is less (``effective``), so that no peer is ever
    taken for lost because of the rotation; the caller says so when it happens.
    """

    def __init__(self, fanout: int, near_m: float, speed_mps: float, *, periods: int | None = None,
                 rng: random.Random | None = None) -> None:
        if fanout < 0 or near_m < 0 or speed_mps < 0 or (periods is not None and periods < 1):
            raise ValueError("fanout, near radius and speed must not be negative, periods at least 1")
        self.fanout = fanout
        self.periods = periods
        self.near_m = near_m
        self.speed_mps = speed_mps
        self._rng = rng or random.Random()
        self._order: list[Address] = []
        self._cursor = 0
        self.last_near = 0  # near addresses in the last choice (for the status)
        # Near peers heard from an address that is not a known one (a host sending from
        # another address than the one listed): they get only their turn, so the status says.
        self.last_near_unlisted = 0

    def near(self, here: Place | None, peers: Iterable[tuple[Address, Place, float]]) -> list[Address]:
        """The addresses of peers ((address, (lat, lon), age s)) that may be within ``near_m``,
        measured on the tangent plane at ``here`` as the rover measures its field."""
        if here is None:
            return []
        plane = GeoProjector(*here)
        return [a for a, place, age in peers
                if math.hypot(*plane.to_local(*place)) - self.speed_mps * max(age, 0.0) <= self.near_m]

    def _follow(self, addresses: Sequence[Address]) -> None:
        """Keep the cycle equal to ``addresses``: the gone leave it, the new go next."""
        now = dict.fromkeys(addresses)
        if len(now) == len(self._order) and all(a in now for a in self._order):
            return
        kept = [a for a in self._order if a in now]
        self._cursor -= sum(1 for a in self._order[:self._cursor] if a not in now)
        have = set(kept)
        new = [a for a in now if a not in have]
        self._rng.shuffle(new)
        if not kept:
            self._order, self._cursor = new, 0
            return
        self._cursor %= len(kept)
        self._order = kept[:self._cursor] + new + kept[self._cursor:]

    def choose(self, addresses: Sequence[Address], near: Iterable[Address] = ()) -> list[Address]:
        """This period's destinations among ``addresses``: the next ``fanout`` of the cycle,
        and every one of ``near`` that is among ``addresses``; each once."""
        self._follow(addresses)
        n, f = len(self._order), self.effective()
        if f == 0 or f >= n:
            picked = list(self._order)
        else:
            picked = [self._order[(self._cursor + i) % n] for i in range(f)]
            self._cursor = (self._cursor + f) % n
        out = dict.fromkeys(picked)
        known = set(self._order)
        wanted = list(dict.fromkeys(near))
        close = [a for a in wanted if a in known]
        self.last_near, self.last_near_unlisted = len(close), len(wanted) - len(close)
        out.update(dict.fromkeys(close))
        return list(out)

    def effective(self, n: int | None = None) -> int:
        """The fan-out used over ``n`` addresses (default: the cycle's): 0 (every one), or
        ``fanout`` raised to what the dropout time needs."""
        n = len(self._order) if n is None else n
        if self.fanout == 0:
            return 0
        return self.fanout if self.periods is None else max(self.fanout, needed(n, self.periods))

    def rotation_periods(self, n: int | None = None) -> int:
        """Periods within which every one of ``n`` addresses (default: the cycle's) is sent to."""
        n = len(self._order) if n is None else n
        f = self.effective(n)
        return 1 if f == 0 or n <= f else math.ceil(n / f)

    def snapshot(self, rate_hz: float, jitter: float) -> dict[str, Any]:
        """For the status document: the fan-out asked and used, and how long a rotation takes."""
        periods = self.rotation_periods()
        return {"fanout": self.fanout, "effective": self.effective(), "addresses": len(self._order),
                "near": self.last_near, "near_unlisted": self.last_near_unlisted, "near_m": self.near_m,
                "rotation_periods": periods, "rotation_s": round(periods * period_s(rate_hz, jitter), 3)}
