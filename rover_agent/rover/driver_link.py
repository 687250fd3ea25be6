"""The ``driver`` task: connect the vehicle (retrying with backoff), then watch its link."""

from __future__ import annotations

import asyncio
import logging
import time
from collections import Counter

from ..drivers.base import Driver, DriverError
from ..missionlog import MissionLog
from ..pulse import sleep_on_grid

logger = logging.getLogger("rover_agent.rover")

# How often the link's state is looked at for the log. Safety does not wait on it: the control
# loop checks the telemetry's age itself on every tick and holds on stale telemetry.
LINK_CHECK_S = 0.5


class DriverLink:
    """Whether the vehicle is connected and its telemetry fresh; logs every change."""

    def __init__(self, driver: Driver, kind: str, telemetry_timeout_s: float, log: MissionLog,
                 faults: Counter[str], *, phase: float = 0.0) -> None:
        self.driver = driver
        self.phase = phase  # of the rover's wakeup grid (``pulse``): the link is watched in a tick's wakeup
        driver.wake_on_grid(phase)  # and so is whatever the driver runs by itself
        self.kind = kind
        self.telemetry_timeout_s = telemetry_timeout_s
        self._log = log
        self._faults = faults
        self.up = False

    async def run(self) -> None:
        backoff = 0.5
        while True:
            try:
                await self.driver.connect()
                break
            except DriverError as exc:
                self._faults["driver_connect"] += 1
                logger.warning("vehicle connect failed: %s; retrying in %.1f s", exc, backoff)
                await asyncio.sleep(backoff)
                backoff = min(backoff * 2.0, 10.0)
        logger.info("vehicle connected (%s driver)", self.kind)
        while True:
            tel = self.driver.telemetry()
            up = tel is not None and tel.link == "up" and time.monotonic() - tel.stamp <= self.telemetry_timeout_s
            if up != self.up:
                self.up = up
                msg = "vehicle link up" if up else "vehicle link down"
                (logger.info if up else logger.warning)(msg)
                self._log.record_event("info" if up else "warning", "link", msg)
            await sleep_on_grid(LINK_CHECK_S, self.phase)
