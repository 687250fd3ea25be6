"""One MAVSDK instance as MavsdkDriver holds it: the system, its plugins, its tasks, its teardown.

The driver opens a ``Session`` when it connects and rebuilds it whole after a long outage
(``rebuild_after_s``); ``route_mavsdk_logs`` sends the library's own log lines to Python
logging once per process.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from typing import Any

log = logging.getLogger("rover_agent.drivers.mavsdk")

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


class Session:
    """One MAVSDK instance with its system and plugins; rebuilt whole after a long outage.

    The instance is MAVSDK's plain (blocking) ``Mavsdk``, so that the session holds its
    ``System`` itself. The telemetry is read through the plain ``Telemetry`` plugin, whose
    callbacks run on MAVSDK's own thread and write the latest values without waking the
    event loop (``mavsdk_telemetry.subscribe``); its rate requests are blocking calls made
    in an executor. Setpoints go out through the plain ``MavlinkDirect`` from the driver's
    sender thread, and mode changes through the same plugin in an executor. One instance of
    each plugin: each instance handles the vehicle's messages itself, so an asyncio twin
    beside it would have MAVSDK parse the telemetry twice. Arming goes through the asyncio
    ``Action`` plugin on the same system.
    """

    def __init__(self) -> None:
        self.mavsdk: Any = None
        self.system: Any = None  # mavsdk.asyncio.System, for the asyncio Action plugin
        self.feed: Any = None  # the plain Telemetry plugin: the streams, on MAVSDK's thread
        self.action: Any = None  # ActionAsync: arming
        self.direct: Any = None  # the plain MavlinkDirect: setpoints and mode changes
        self.target_system: int = 1
        self.autopilot: str = "px4"
        self.tasks: list[asyncio.Task[None]] = []

    async def open(self, url: str) -> None:
        """Listen on ``url`` and wait (as long as it takes) for an autopilot to appear on it.

        The instance is kept while waiting: tearing it down would close the port the
        vehicle is about to talk to. Only a failed connection raises, and the driver then
        rebuilds with backoff."""
        from mavsdk import Autopilot, ComponentType, Configuration, Mavsdk
        from mavsdk.asyncio import System
        from mavsdk.asyncio.plugins.action import ActionAsync
        from mavsdk.plugins.mavlink_direct import MavlinkDirect
        from mavsdk.plugins.telemetry import Telemetry

        loop = asyncio.get_running_loop()
        self.mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        await loop.run_in_executor(None, self.mavsdk.add_any_connection_with_handle, url)
        log.info("waiting for an autopilot on %s", url)
        raw = None
        while raw is None:
            raw = await self._first_autopilot(5.0)
        self.system = System(raw)
        self.autopilot = "ardupilot" if raw.autopilot_type() == Autopilot.ARDUPILOT else "px4"
        self.target_system = raw.get_system_id()
        self.action = ActionAsync(self.system)
        self.feed = Telemetry(raw)
        self.direct = MavlinkDirect(raw)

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

    async def close(self) -> None:
        """Stop the session's tasks and destroy its MAVSDK instance."""
        for task in self.tasks:
            task.cancel()
        await asyncio.gather(*self.tasks, return_exceptions=True)
        self.tasks = []
        if self.mavsdk is not None:
            mavsdk, self.mavsdk = self.mavsdk, None
            # destroy() joins MAVSDK's threads; keep that off the event loop.
            with contextlib.suppress(Exception):
                await asyncio.get_running_loop().run_in_executor(None, mavsdk.destroy)
