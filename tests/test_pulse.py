"""The wakeup grid a rover's control tick, gossip reads and background tasks share (``pulse``)."""

from __future__ import annotations

import asyncio
import random

import numpy as np
import pytest

from rover_agent.pulse import jittered_on_grid, next_on_grid, sleep_on_grid, sleep_until


def test_two_grids_of_one_phase_meet_exactly_where_their_intervals_do() -> None:
    """A rover's 40 Hz ticks and its 0.1 s gossip reads: every fourth tick is a read's time to
    the bit, far from the clock's origin too, so the event loop runs both in one turn."""
    phase = 0.0173
    for start in (0.0, 12_345.678, 9.9e5):
        ticks, reads = [start], [start]
        for _ in range(400):
            ticks.append(next_on_grid(ticks[-1], phase, 0.025))
        for _ in range(100):
            reads.append(next_on_grid(reads[-1], phase, 0.1))
        assert all(t2 > t1 for t1, t2 in zip(ticks, ticks[1:]))
        tick_times = np.array(ticks[1:])
        for r in reads[1:]:  # every read falls on a tick
            assert np.min(np.abs(tick_times - r)) < 1e-9, r
        assert next_on_grid(reads[5] - 1e-9, phase, 0.1) == reads[6]  # a timer run a hair early


@pytest.mark.asyncio
async def test_a_sleep_on_the_grid_wakes_at_a_grid_time_not_a_delay_from_now() -> None:
    """Two tasks of one phase, intervals 0.05 and 0.1 s: each sleeps until a time of its grid
    (the next one after it woke), never before it, so where the grids meet their timers fall
    at the same instant (what lets the event loop run them in one turn)."""
    loop = asyncio.get_running_loop()
    phase = 0.0311

    async def task(interval: float) -> None:
        for _ in range(round(0.4 / interval)):
            now = loop.time()
            when = next_on_grid(now, phase, interval)
            k = (when - phase) / interval
            assert abs(k - round(k)) < 1e-6 and now < when <= now + interval + 1e-9
            await sleep_on_grid(interval, phase)
            assert loop.time() >= when - 1e-9

    await asyncio.gather(task(0.05), task(0.1))
    await sleep_until(loop.time() - 1.0)  # a time gone by: returns at once


def test_a_jittered_heartbeat_falls_on_the_tick_grid_and_keeps_its_rate_and_spread() -> None:
    """A 2 Hz heartbeat (jitter 0.2) on a 10 Hz rover's grid: every time is one of the ticks'
    to the bit (so it goes out in a tick's wakeup), every gap within 0.5 s (1 +- 0.2), the
    mean rate 2 Hz, and the gaps still spread over every grid time the jitter reaches."""
    phase, tick, period, jitter = 0.0437, 0.1, 0.5, 0.2
    rng = random.Random(7)
    last, gaps = 9_876.5, []
    for _ in range(4000):
        t = jittered_on_grid(last, period, rng.uniform(-1, 1), jitter, phase, tick)
        assert next_on_grid(t - tick, phase, tick) == t  # a tick's own time
        assert period * (1 - jitter) - 1e-9 <= t - last <= period * (1 + jitter) + 1e-9
        gaps.append(t - last)
        last = t
    assert abs(sum(gaps) / len(gaps) - period) < 0.01
    assert {round(g, 1) for g in gaps} == {0.4, 0.5, 0.6}
    # Off the grid: no grid given, or one too coarse for the jitter to round onto.
    assert jittered_on_grid(10.0, period, 0.5, jitter, phase, 0.0) == 10.0 + period * 1.1
    assert jittered_on_grid(10.0, period, 0.5, jitter, phase, 0.25) == 10.0 + period * 1.1
