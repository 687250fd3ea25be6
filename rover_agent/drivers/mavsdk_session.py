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
    """One MAVSDK instance with its system and plugins; rebuilt whole after a long outage."""

    def __init__(self) -> None:
        self.mavsdk: Any = None
        self.system: Any = None
        self.telemetry: Any = None
        self.action: Any = None
        self.direct: Any = None
        self.autopilot: str = "px4"
        self.tasks: list[asyncio.Task[None]] = []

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
