"""One MAVSDK instance as MavsdkDriver holds it: the system, its plugins, its tasks, its teardown.

The driver opens a ``Session`` when it connects and rebuilds it whole after a long outage
(``rebuild_after_s``); ``route_mavsdk_logs`` sends the library's own log lines to Python
logging once per process.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import queue
import threading
from collections.abc import Callable
from concurrent.futures import Future
from typing import Any, TypeVar

log = logging.getLogger("rover_agent.drivers.mavsdk")

T = TypeVar("T")
# How long a session's close waits for its blocking calls to end before it destroys the
# instance anyway: MAVSDK gives up on an unanswered command after a few retries of about a
# second each.
CALLS_END_S = 5.0

_mavsdk_logs_routed = False


def route_mavsdk_logs() -> None:
    """Send MAVSDK's own log lines to Python logging instead of stdout.

    MAVSDK prints to stdout by default, which would mix with anything a program writes there
    (the vehicle simulator's status lines). Idempotent.
    """
    global _mavsdk_logs_routed
    if _mavsdk_logs_routed:
        return
    from mavsdk.logging import LogLevel, log_subscribe

    mlog = logging.getLogger("mavsdk")
    levels = {
        LogLevel.DEBUG: logging.DEBUG,
        LogLevel.INFO: logging.INFO,
        LogLevel.WARN: logging.WARNING,
        LogLevel.ERROR: logging.ERROR,
    }

    def forward(level: LogLevel, message: str, file: str | None, line: int) -> bool:
        mlog.log(levels.get(level, logging.INFO), "%s", message)
        return True

    log_subscribe(forward)
    _mavsdk_logs_routed = True


class Workers:
    """``threads`` daemon threads running blocking calls in the order they were submitted.

    Not ``concurrent.futures.ThreadPoolExecutor``, whose threads the interpreter joins at exit:
    a MAVSDK call whose instance was destroyed under it (a daemon stopping while the vehicle
    does not answer) never returns, and a joined thread stuck in it kept a stopped daemon from
    exiting at all. A daemon thread is left behind instead."""

    def __init__(self, threads: int, name: str) -> None:
        self._jobs: queue.SimpleQueue[tuple[Future[Any], Callable[..., Any], tuple[Any, ...]] | None] = queue.SimpleQueue()
        self._threads = [threading.Thread(target=self._work, name=f"{name}_{i}", daemon=True) for i in range(threads)]
        for thread in self._threads:
            thread.start()

    def submit(self, fn: Callable[..., T], *args: Any) -> Future[T]:
        done: Future[T] = Future()
        self._jobs.put((done, fn, args))
        return done

    def shutdown(self) -> None:
        """Let each thread end once the calls already submitted are done."""
        for _ in self._threads:
            self._jobs.put(None)

    def _work(self) -> None:
        while (job := self._jobs.get()) is not None:
            done, fn, args = job
            if not done.set_running_or_notify_cancel():
                continue
            try:
                done.set_result(fn(*args))
            except BaseException as exc:  # noqa: BLE001 - the caller gets it from the future
                done.set_exception(exc)


class Session:
    """One MAVSDK instance with its system and plugins; rebuilt whole after a long outage.

    The instance is MAVSDK's plain (blocking) ``Mavsdk``, so that the session holds its
    ``System`` itself. The telemetry is read through the plain ``Telemetry`` plugin, whose
    callbacks run on MAVSDK's own thread and write the latest values without waking the
    event loop (``mavsdk_telemetry.subscribe``); its rate requests are blocking calls made
    through ``call``. Setpoints go out through the plain ``MavlinkDirect`` from the driver's
    setpoint thread, and mode changes through the same plugin. One instance of each plugin:
    each instance handles the vehicle's messages itself, so an asyncio twin beside it would
    have MAVSDK parse the telemetry twice. The telemetry callbacks go through
    ``mavsdk_threads.on_mavsdk_thread``, so that MAVSDK's threads keep their Python thread
    states between calls.

    Every blocking call into MAVSDK goes through the session, on threads of its own: those
    that wait for the vehicle (arming, a mode change, a rate request) through ``call``, the
    setpoints through ``queue`` (one thread, so they go out in the order handed). ``close``
    lets those still running end (MAVSDK answers each within its command timeout; a setpoint
    takes well under a millisecond) before it destroys the instance: a call still waiting
    inside a plugin while the instance is destroyed under it never returns. The threads are
    daemon threads (``Workers``), so such a call cannot keep a stopping daemon from exiting.
    """

    def __init__(self) -> None:
        self.mavsdk: Any = None
        self.feed: Any = None  # the plain Telemetry plugin: the streams, on MAVSDK's thread
        self.action: Any = None  # the plain Action plugin: arming, through ``call``
        self.direct: Any = None  # the plain MavlinkDirect: setpoints, and mode changes through ``call``
        self._pool = Workers(2, "mavsdk-calls")
        self._ordered = Workers(1, "mavsdk-setpoints")
        self._calls: set[Future[Any]] = set()
        self.target_system: int = 1
        self.autopilot: str = "px4"
        self.tasks: list[asyncio.Task[None]] = []

    async def open(self, url: str) -> None:
        """Listen on ``url`` and wait (as long as it takes) for an autopilot to appear on it.

        The instance is kept while waiting: tearing it down would close the port the
        vehicle is about to talk to. Only a failed connection raises, and the driver then
        rebuilds with backoff."""
        from mavsdk import Autopilot, ComponentType, Configuration, Mavsdk
        from mavsdk.plugins.action import Action
        from mavsdk.plugins.mavlink_direct import MavlinkDirect
        from mavsdk.plugins.telemetry import Telemetry

        # Building an instance takes tens of milliseconds (it starts MAVSDK's threads and loads
        # its message definitions), and its plugins a few more: on the session's threads, so a
        # rebuild never stalls the control loop. The library releases the GIL meanwhile.
        self.mavsdk = await self.call(Mavsdk, Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        await self.call(self.mavsdk.add_any_connection_with_handle, url)
        log.info("waiting for an autopilot on %s", url)
        raw = None
        while raw is None:
            raw = await self._first_autopilot(5.0)
        self.autopilot = "ardupilot" if raw.autopilot_type() == Autopilot.ARDUPILOT else "px4"
        self.target_system = raw.get_system_id()
        self.action, self.feed, self.direct = await self.call(lambda: (Action(raw), Telemetry(raw), MavlinkDirect(raw)))

    async def _first_autopilot(self, timeout_s: float) -> Any:
        """The first autopilot heard within ``timeout_s`` (a plain ``System``), or None.

        MAVSDK calls back from its own thread, once; the wait is released whether it
        ended, timed out or was cancelled."""
        loop = asyncio.get_running_loop()
        found: asyncio.Future[Any] = loop.create_future()

        def settle(raw: Any) -> None:
            if not found.done():
                found.set_result(raw)

        handle = self.mavsdk.first_autopilot_async(timeout_s, lambda raw: loop.call_soon_threadsafe(settle, raw))
        try:
            return await found
        finally:
            self.mavsdk.cancel_first_autopilot(handle)

    async def call(self, fn: Callable[..., T], *args: Any) -> T:
        """``fn(*args)``, a blocking MAVSDK call, on the session's threads, kept track of until
        it returns, whoever stops waiting for it (a timeout, a cancellation)."""
        return await asyncio.wrap_future(self._track(self._pool.submit(fn, *args)))

    def queue(self, fn: Callable[..., T], *args: Any) -> Future[T]:
        """``fn(*args)`` on the session's one ordered thread (the setpoints), not waited for
        here, kept track of as ``call``'s are."""
        return self._track(self._ordered.submit(fn, *args))

    def _track(self, done: Future[T]) -> Future[T]:
        self._calls.add(done)
        done.add_done_callback(self._calls.discard)
        return done

    async def close(self) -> None:
        """Stop the session's tasks, let its blocking calls end (at most ``CALLS_END_S``),
        and destroy its MAVSDK instance."""
        try:
            for task in self.tasks:
                task.cancel()
            await asyncio.gather(*self.tasks, return_exceptions=True)
            self.tasks = []
            running = [asyncio.wrap_future(c) for c in list(self._calls)]
            if running:
                _, late = await asyncio.wait(running, timeout=CALLS_END_S)
                if late:
                    log.warning("%d MAVSDK call(s) still waiting after %.0f s; destroying the instance anyway",
                                len(late), CALLS_END_S)
        finally:
            # Even a close cut short (the daemon stopping) lets the threads end once idle.
            self._pool.shutdown()
            self._ordered.shutdown()
        if self.mavsdk is not None:
            mavsdk, self.mavsdk = self.mavsdk, None
            # destroy() joins MAVSDK's threads; keep that off the event loop.
            with contextlib.suppress(Exception):
                await asyncio.get_running_loop().run_in_executor(None, mavsdk.destroy)
