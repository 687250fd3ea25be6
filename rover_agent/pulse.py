"""The wakeup grid a rover's periodic work shares: times phase + k * interval on the monotonic
clock (the event loop's).

A daemon among dozens on a core pays for every wakeup: the process starts it with cold caches,
so a wakeup that does little still costs tens of microseconds: a crowded daemon's look at three
or four heartbeats, in a wakeup of its own, took about 1 ms, where reading them warm takes 0.3-0.4
ms. So
the control tick, the gossip endpoint's looks and the rover's background tasks wake on one grid
of the rover's own phase (``ControlLoop.phase``, drawn from when it started, so the rovers of
one host do not all wake at once): wherever the tick's period divides a task's interval, the
task runs in a tick's wakeup, in the same turn of the event loop.
"""

from __future__ import annotations

import asyncio
import math


def next_on_grid(now: float, phase: float, interval: float) -> float:
    """The first time phase + k * interval after ``now``. Computed from k, never by adding
    intervals, so two grids of one phase meet exactly where their intervals do; a time a hair
    before a grid point (a timer run early by the clock's resolution) counts as at it."""
    return phase + (math.floor((now - phase) / interval + 1e-6) + 1) * interval


def jittered_on_grid(aim: float, last: float, period: float, jitter: float, *, phase: float,
                     interval: float) -> float:
    """When a task run every ``period`` +- ``jitter`` (a fraction of it) and last due at
    ``last`` is due next, ``aim`` being that time as drawn (the caller's running sum of its
    jittered periods): the grid time nearest ``aim``, kept within ``period (1 +- jitter)`` of
    ``last``. The jitter still spreads the rovers of a swarm apart, the longest gap stays what
    it was, and since ``aim`` runs on unrounded the mean rate stays the configured one whether
    or not the period is a whole number of grid intervals. Off the grid (``aim`` itself) where
    the jitter spans less than two grid intervals (or ``interval`` is 0): there rounding would
    squeeze out the spread."""
    if interval <= 0.0 or period * jitter < interval:
        return aim
    slack = 1e-6  # of an interval: a bound met but for rounding is met
    first = math.ceil((last + period * (1.0 - jitter) - phase) / interval - slack)
    final = math.floor((last + period * (1.0 + jitter) - phase) / interval + slack)
    return phase + min(max(round((aim - phase) / interval), first), final) * interval


def resumed(due: float, now: float, period: float, jitter: float, interval: float) -> bool:
    """Whether a jittered task (``jittered_on_grid``) due at ``due`` and run at ``now`` goes on
    from its own times: late by at most a grid interval and half its shortest gap. Else (a
    stalled event loop) it starts again from ``now``: going on from the missed times would make
    the next few due at once, and the task would run back to back."""
    keep = min(interval, 0.5 * period * (1.0 - jitter)) if interval > 0.0 else 0.0
    return now - due <= keep


def reached(now: float, due: float, look: float) -> bool:
    """Whether a task that looks every ``look`` seconds on the grid, next due at ``due``, is due
    at the look running at ``now``. A look runs a little after its grid time, by however late
    the loop was; with ``due`` set from the last look's ``now``, a task whose period is a whole
    number of looks would be found a hair short of due whenever this look ran earlier in its
    slot than the last, and wait a whole look more (at one look a period: about two thirds of
    its rate). Half a look of slack makes it due at the look nearest its time."""
    return now + 0.5 * look >= due


async def sleep_until(when: float) -> None:
    """Sleep until the event loop's clock reads ``when`` (a timer at exactly that time, which
    ``asyncio.sleep``'s delay from now cannot give)."""
    loop = asyncio.get_running_loop()
    if when <= loop.time():
        await asyncio.sleep(0)
        return
    woke = loop.create_future()
    timer = loop.call_at(when, _wake, woke)
    try:
        await woke
    finally:
        timer.cancel()


async def sleep_on_grid(interval: float, phase: float) -> None:
    """Sleep until the grid's next time after now (at most ``interval`` away)."""
    await sleep_until(next_on_grid(asyncio.get_running_loop().time(), phase, interval))


def _wake(future: asyncio.Future[None]) -> None:
    if not future.done():
        future.set_result(None)
