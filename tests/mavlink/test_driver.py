"""MavsdkDriver against a `rover-agent vehicle-sim` child over UDP on loopback.

The driver runs on this process's event loop; the vehicle is watched twice, through the
driver's telemetry and through the simulator's own status lines.
"""

from __future__ import annotations

import asyncio
import ctypes
import faulthandler
import gc
import logging
import math
import sys
import threading
import time
from collections.abc import Awaitable, Callable
from typing import Any, TypeVar

import pymap3d
import pytest

from rover_agent.drivers import mavsdk_threads
from rover_agent.drivers.base import Telemetry
from rover_agent.drivers.mavsdk_driver import MavsdkDriver
from rover_agent.drivers.mavsdk_session import Session
from rover_agent.vehicle_sim import DEFAULT_HOME_LAT, DEFAULT_HOME_LON

from .conftest import VehicleProc, free_udp_port, median, record

T = TypeVar("T")


def local(t: Telemetry) -> tuple[float, float]:
    east, north, _ = pymap3d.geodetic2enu(t.lat, t.lon, 0.0, DEFAULT_HOME_LAT, DEFAULT_HOME_LON, 0.0)
    return float(east), float(north)


async def drive(driver: MavsdkDriver, v_east: float, v_north: float, seconds: float, hz: float = 10.0) -> None:
    """Command a velocity the way the daemon's control loop does: renewed every tick."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        await driver.set_velocity(v_east, v_north)
        await asyncio.sleep(1.0 / hz)


async def until(cond: Callable[[], bool], timeout: float, step: float = 0.01) -> float:
    """Wait (without blocking the loop) until cond() holds; returns the monotonic time it did."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return time.monotonic()
        await asyncio.sleep(step)
    dump_where_everything_stands()
    raise AssertionError("condition not met in time (every thread's and task's stack is in the captured stderr)")


def dump_where_everything_stands() -> None:
    """Every thread's stack and every asyncio task's, to stderr: a driver stuck in a MAVSDK
    call, or a supervisor that never reconnects, shows where."""
    faulthandler.dump_traceback(file=sys.stderr, all_threads=True)
    for task in asyncio.all_tasks():
        print(f"-- task {task.get_name()}:", file=sys.stderr)
        task.print_stack(file=sys.stderr)


async def vehicle_state(sim: VehicleProc, pred: Callable[[dict[str, Any]], bool], timeout: float) -> dict[str, Any]:
    """Like VehicleProc.wait_for, but yielding to the loop: a blocking wait would freeze the
    driver's setpoint stream and trip the vehicle's failsafe."""
    try:
        await until(lambda: (last := sim.latest()) is not None and pred(last), timeout)
    except AssertionError:
        raise AssertionError(f"vehicle never reached the state; last {sim.latest()}\n{sim.log_tail()}") from None
    return sim.latest()  # type: ignore[return-value]


class LoopLag:
    """Largest delay of a 20 ms ticker: proves the event loop stays responsive.

    It also keeps the longest garbage collection meanwhile. In the whole suite this process
    holds what hundreds of earlier tests left, and a full collection of that heap, run by
    whichever thread allocates, is a pause of the loop that no driver code caused; the objects
    already there are frozen out of the collector while the ticker runs.
    """

    def __init__(self) -> None:
        self.worst = 0.0
        self.worst_gc = 0.0
        self._gc_started = 0.0
        self._task: asyncio.Task[None] | None = None

    async def _run(self) -> None:
        while True:
            t = time.monotonic()
            await asyncio.sleep(0.02)
            self.worst = max(self.worst, time.monotonic() - t - 0.02)

    def _on_gc(self, phase: str, info: dict[str, int]) -> None:
        if phase == "start":
            self._gc_started = time.monotonic()
        else:
            self.worst_gc = max(self.worst_gc, time.monotonic() - self._gc_started)

    def __enter__(self) -> LoopLag:
        gc.collect()
        gc.freeze()
        gc.callbacks.append(self._on_gc)
        self._task = asyncio.create_task(self._run())
        return self

    def __exit__(self, *exc: Any) -> None:
        assert self._task is not None
        self._task.cancel()
        gc.callbacks.remove(self._on_gc)
        gc.unfreeze()


def run(coro: Awaitable[None]) -> None:
    asyncio.run(asyncio.wait_for(coro, 90))  # type: ignore[arg-type]


def run_for(coro: Awaitable[T]) -> T:
    return asyncio.run(asyncio.wait_for(coro, 90))  # type: ignore[arg-type]


def test_connect_arm_offboard_and_move(vehicle_sims: Callable[..., VehicleProc]) -> None:
    port = free_udp_port()
    sim = vehicle_sims(port)

    async def scenario() -> None:
        driver = MavsdkDriver(f"udpin://0.0.0.0:{port}", connect_timeout_s=20)
        try:
            await driver.connect()
            first = driver.telemetry()
            assert first is not None and first.link == "up"
            await vehicle_state(sim, lambda s: s["armed"] and s["mode"] == "offboard", 3)
            e0, n0 = local(first)

            await drive(driver, 0.0, 1.0, 3.0)  # north
            t = driver.telemetry()
            assert t is not None and t.armed and t.mode == "offboard"
            e1, n1 = local(t)
            assert n1 - n0 > 1.2, (n0, n1)
            assert abs(e1 - e0) < 0.5 * (n1 - n0)
            assert t.v_north > 0.5
            assert 0.0 < t.battery <= 1.0
            # The driver asked for positions at its rate and slowed what it does not read.
            streams = (await vehicle_state(sim, lambda s: s["streams"]["EXTENDED_SYS_STATE"] == 1.0, 3))["streams"]
            assert streams["GLOBAL_POSITION_INT"] == 10.0
            unread = ("ATTITUDE", "LOCAL_POSITION_NED", "VFR_HUD", "SYS_STATUS", "GPS_RAW_INT", "EXTENDED_SYS_STATE")
            assert all(streams[name] == 1.0 for name in unread), streams
            # The simulator agrees about where the vehicle is (it is 20 Hz fresh; allow 0.3 m).
            s = sim.latest()
            assert s is not None
            assert abs(s["north"] - n1) < 0.3 + 2.0 * 0.1 and abs(s["east"] - e1) < 0.3

            await drive(driver, 1.0, 0.0, 2.5)  # east
            e2, n2 = local(driver.telemetry())  # type: ignore[arg-type]
            assert e2 - e1 > 0.8, (e1, e2)

            # The caller stops renewing the command while the loop is fine: the driver itself
            # streams zero after command_timeout_s, the vehicle stays in offboard and stops.
            stopped_at = time.monotonic()
            await vehicle_state(sim, lambda s: s["speed"] < 0.02, 3)
            assert time.monotonic() - stopped_at < 0.5 + 1.0 + 0.5  # timeout + braking + slack
            assert sim.latest()["mode"] == "offboard", sim.log_tail()  # type: ignore[index]

            # Return home by driving to the point.
            await driver.return_home(DEFAULT_HOME_LAT, DEFAULT_HOME_LON)
            await until(lambda: math.hypot(*local(driver.telemetry())) < 1.5, 15)  # type: ignore[arg-type]

            # Telemetry is written by MAVSDK's own thread, not by the event loop: it goes on
            # arriving while the loop is busy (here blocked for a second, as by a stuck call;
            # the vehicle's failsafe then holds, which is what close() asks for next anyway).
            blocked_at = time.monotonic()
            time.sleep(1.0)
            t = driver.telemetry()
            assert t is not None and t.stamp > blocked_at + 0.1, (t, blocked_at)
        finally:
            await driver.close()
        assert driver.telemetry() is not None and driver.telemetry().link == "down"  # type: ignore[union-attr]
        await vehicle_state(sim, lambda s: s["mode"] == "hold", 2)

    run(scenario())
    assert sim.stop() == 0


def test_link_loss_and_reconnect(vehicle_sims: Callable[..., VehicleProc], caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.INFO, logger="rover_agent.drivers.mavsdk")  # a failure shows each reconnect step
    port = free_udp_port()
    sim = vehicle_sims(port)
    downs: list[float] = []
    reconnects: list[float] = []
    rebuild_reconnect: list[float] = []
    process_start: list[float] = []

    async def scenario() -> None:
        driver = MavsdkDriver(f"udpin://0.0.0.0:{port}", connect_timeout_s=20, rebuild_after_s=3.0)
        current = sim
        try:
            await driver.connect()
            with LoopLag() as lag:
                for cycle in range(4):
                    await drive(driver, 0.5, 0.0, 0.6)
                    # Killing and starting the vehicle wait on processes: off the loop being watched.
                    killed = await asyncio.to_thread(current.kill)
                    async def keep_commanding() -> None:
                        while True:
                            await driver.set_velocity(0.5, 0.0)
                            await asyncio.sleep(0.1)
                    cmd = asyncio.create_task(keep_commanding())
                    try:
                        down = await until(lambda: driver.telemetry().link == "down", 4.0)  # type: ignore[union-attr]
                        downs.append(down - killed)
                        assert down - killed < 1.0 + 2.0  # the link timeout, and two seconds of a loaded machine
                        # The last cycle stays away past rebuild_after_s: a fresh MAVSDK instance.
                        long_outage = cycle == 3
                        sessions = driver.sessions_opened
                        await asyncio.sleep(3.5 if long_outage else 0.3)
                        current = await asyncio.to_thread(vehicle_sims, port)
                        started = time.monotonic()
                        await until(lambda: driver.telemetry().link == "up", 15)  # type: ignore[union-attr]
                        await until(lambda: (current.latest() or {}).get("mode") == "offboard", 15)
                        now = time.monotonic()
                        first_status = current.snapshot()[0]["t"]
                        (rebuild_reconnect if long_outage else reconnects).append(now - first_status)
                        process_start.append(now - started)
                        if long_outage:
                            assert driver.sessions_opened > sessions
                        # It resumes: the command still being renewed moves the new vehicle east.
                        await vehicle_state(current, lambda s: s["east"] > 0.2, 5)
                    finally:
                        cmd.cancel()
            record("link loss and reconnect: worst loop delay / longest collection, s",
                   (round(lag.worst, 3), round(lag.worst_gc, 3)))
            # A MAVSDK call made on the loop would block it for as long as the vehicle takes to
            # answer, a command timeout of a second or more when it is gone; a loaded machine
            # delays the ticker by a few hundred milliseconds at most (the worst is printed).
            assert lag.worst < 1.0, f"event loop stalled {lag.worst:.3f} s (longest collection {lag.worst_gc:.3f} s)"
        finally:
            await driver.close()

    run(scenario())
    record("kill -> link down, s (median of %d)" % len(downs), round(median(downs), 3))
    record("vehicle up again -> driver up and vehicle in offboard, s (median of %d)" % len(reconnects), round(median(reconnects), 3))
    record("same after a rebuild of the MAVSDK instance, s", [round(x, 3) for x in rebuild_reconnect])
    record("vehicle-sim process start -> offboard, s", [round(x, 3) for x in process_start])


def test_return_through_the_autopilot_then_back_to_offboard(vehicle_sims: Callable[..., VehicleProc]) -> None:
    port = free_udp_port()
    sim = vehicle_sims(port)

    async def scenario() -> None:
        driver = MavsdkDriver(f"udpin://0.0.0.0:{port}", connect_timeout_s=20, return_mode="rtl")
        try:
            await driver.connect()
            await drive(driver, 1.0, 0.0, 2.5)
            away = sim.latest()
            assert away is not None and away["east"] > 1.0
            await driver.return_home(DEFAULT_HOME_LAT, DEFAULT_HOME_LON)
            await vehicle_state(sim, lambda s: s["mode"] == "return", 2)
            back = await vehicle_state(sim, lambda s: s["mode"] == "hold", 15)
            assert math.hypot(back["east"], back["north"]) < 1.0
            # While the autopilot returns the driver sent nothing and did not take it back.
            assert driver.telemetry().mode in ("return", "hold")  # type: ignore[union-attr]
            # A new velocity command takes the vehicle back into offboard at once.
            started = time.monotonic()
            moving = asyncio.create_task(drive(driver, 0.0, 1.0, 3.0))
            await vehicle_state(sim, lambda s: s["mode"] == "offboard" and s["speed"] > 0.3, 3)
            assert time.monotonic() - started < 3.0
            await moving
        finally:
            await driver.close()

    run(scenario())


def test_mavsdk_threads_keep_one_python_state_between_callbacks_and_a_process_keeps_few(
        vehicle_sims: Callable[..., VehicleProc], monkeypatch: pytest.MonkeyPatch) -> None:
    port = free_udp_port()
    vehicle_sims(port)
    this_state = ctypes.pythonapi["PyGILState_GetThisThreadState"]
    this_state.restype = ctypes.c_void_p
    state_id = ctypes.pythonapi["PyThreadState_GetID"]
    state_id.argtypes, state_id.restype = [ctypes.c_void_p], ctypes.c_uint64
    seen = threading.local()  # in the thread state: it survives a call only if the state does

    async def callbacks(n: int) -> tuple[list[int], list[tuple[int, int]]]:
        """``n`` position callbacks of a fresh instance: the threads new to Python at a call,
        and each call's (native thread id, thread state id)."""
        fresh: list[int] = []
        calls: list[tuple[int, int]] = []

        def probe(_position: Any, _user: Any) -> None:
            if len(calls) >= n:
                return
            if not getattr(seen, "here", False):
                seen.here = True
                fresh.append(threading.get_native_id())
            calls.append((threading.get_native_id(), state_id(this_state())))

        s = Session()
        try:
            await s.open(f"udpin://0.0.0.0:{port}")
            s.feed.subscribe_position(mavsdk_threads.on_mavsdk_thread(probe))
            await until(lambda: len(calls) >= n, 10)
        finally:
            await s.close()
        return fresh, calls

    kept_before = mavsdk_threads.kept()
    monkeypatch.setattr(mavsdk_threads, "KEEP_AT_MOST", kept_before + 8)  # room, however many threads call
    fresh, calls = run_for(callbacks(20))
    threads = {native for native, _ in calls}
    # Without the kept state each call would have found its thread new to Python, in a new state.
    assert len(fresh) == len(threads) == len({state for _, state in calls}) < len(calls), (fresh, calls)
    assert mavsdk_threads.kept() == kept_before + len(threads)
    # The next instance's threads find the process at its cap: a state a call, nothing kept.
    at_cap = mavsdk_threads.kept()
    monkeypatch.setattr(mavsdk_threads, "KEEP_AT_MOST", at_cap)
    fresh, calls = run_for(callbacks(5))
    assert len(fresh) == len(calls) == len({state for _, state in calls}) == 5, (fresh, calls)
    assert mavsdk_threads.kept() == at_cap
