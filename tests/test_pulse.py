"""The wakeup grid a rover's control tick, gossip reads and background tasks share (``pulse``)."""

from __future__ import annotations

import asyncio
import random

import numpy as np
import pytest

from rover_agent.pulse import jittered_on_grid, next_on_grid, reached, resumed, sleep_on_grid, sleep_until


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


def _heartbeats(period: float, jitter: float, phase: float, tick: float, n: int, seed: int = 7) -> list[float]:
    """n due times of a jittered task on a grid, as the gossip's heartbeat loop reckons them."""
    rng = random.Random(seed)
    aim = due = 9_876.5
    times = []
    for _ in range(n):
        aim += period * (1.0 + jitter * rng.uniform(-1, 1))
        due = jittered_on_grid(aim, due, period, jitter, phase=phase, interval=tick)
        times.append(due)
    return times


@pytest.mark.parametrize(("period", "tick"), [(0.5, 0.1), (1 / 7, 1 / 40), (1 / 1.5, 0.1)])
def test_a_jittered_heartbeat_falls_on_the_tick_grid_and_keeps_its_rate_and_spread(period: float, tick: float) -> None:
    """A heartbeat (jitter 0.2) on a rover's tick grid: every time is one of the ticks' to the
    bit (so it goes out in a tick's wakeup), every gap within period (1 +- 0.2), the mean rate
    the configured one, also where the period is no whole number of ticks (7 Hz on 40 Hz,
    1.5 Hz on 10 Hz), and the gaps still spread over the grid times the jitter reaches."""
    phase, jitter = 0.0437, 0.2
    times = _heartbeats(period, jitter, phase, tick, 4000)
    gaps = [b - a for a, b in zip(times, times[1:])]
    for t in times:
        assert next_on_grid(t - tick, phase, tick) == t  # a tick's own time
    assert all(period * (1 - jitter) - 1e-9 <= g <= period * (1 + jitter) + 1e-9 for g in gaps)
    assert abs(sum(gaps) / len(gaps) / period - 1.0) < 0.01  # about five standard errors of 4,000 draws
    reach = {k for k in range(0, 100) if period * (1 - jitter) - 1e-9 <= k * tick <= period * (1 + jitter) + 1e-9}
    assert {round(g / tick) for g in gaps} == reach


def test_off_the_grid_a_heartbeat_keeps_its_own_times_and_a_stall_restarts_it() -> None:
    """No grid given, or one too coarse for the jitter to round onto: the time as drawn. After
    a stall the task starts again from when it woke instead of catching up back to back."""
    period, jitter, phase = 0.5, 0.2, 0.0437
    assert jittered_on_grid(10.55, 10.0, period, jitter, phase=phase, interval=0.0) == 10.55
    assert jittered_on_grid(10.55, 10.0, period, jitter, phase=phase, interval=0.25) == 10.55
    assert resumed(10.0, 10.004, period, jitter, 0.1)  # a little late: stays on its times
    assert not resumed(10.0, 10.3, period, jitter, 0.1)  # a stalled loop: from now
    assert not resumed(10.0, 10.004, 0.02, jitter, 0.0)  # off the grid: always from now when late
    # 50 Hz on a 1 Hz grid (off it): a 0.9 s stall must not leave the next ones already due.
    assert not resumed(10.0, 10.9, 0.02, jitter, 1.0)


@pytest.mark.parametrize(("period", "look"), [(0.1, 0.1), (1.0, 0.1), (2.0, 1.0), (1.0, 1.0)])
def test_a_task_looking_on_the_grid_runs_at_its_rate_however_late_each_look_is(period: float, look: float) -> None:
    """Looks run 0-20 ms after their grid times, at random. The task, next due a period after
    the look that ran it, runs every ``period / look`` looks: never a look later because this
    look ran earlier in its slot than the last (the mission log's trajectory rows, at one look a
    period, came at about two thirds of their rate that way)."""
    rng = random.Random(7)
    due, ran = 0.0, []
    for k in range(2000):
        now = k * look + rng.uniform(0.0, 0.02)
        if reached(now, due, look):
            ran.append(k)
            due = now + period
    assert set(np.diff(ran).tolist()) == {round(period / look)}
    assert not [k for k in range(2000) if reached(k * look + 0.02, (k + 1) * look, look)]  # never a look early
