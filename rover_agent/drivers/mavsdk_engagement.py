"""Whether MavsdkDriver has the vehicle (armed and in offboard), and how it gets it back.

The link watch asks ``due`` at each look while the link is fresh. The vehicle is engaged once
at the start and again when it left offboard by itself (its failsafe after a stall, a pilot's
mode change) and ``reengage`` allows it, after ``reengage_grace_s``: heartbeats report the mode
at 1 Hz, and chasing a stale one would fight a change that is already undone. A vehicle that
refuses (pre-arm checks, an RC override) is asked again less and less often, so the log shows
the reason without repeating it ten times a second. While the autopilot returns home on its
own (``return_mode="rtl"``) nothing is engaged; a new velocity command ``release``s the
vehicle, so that the next look takes it back into offboard at once.
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections.abc import Callable
from typing import TYPE_CHECKING

from rover_agent.drivers.mavsdk_messages import SetpointSender, set_mode
from rover_agent.drivers.mavsdk_telemetry import Latest

if TYPE_CHECKING:
    from rover_agent.drivers.mavsdk_session import Session

log = logging.getLogger("rover_agent.drivers.mavsdk")

RETRY_FIRST_S = 1.0  # after a refusal; doubled at each one after, up to RETRY_MAX_S
RETRY_MAX_S = 8.0
PRIMING_SETPOINTS = 3  # offboard is refused without a setpoint stream already running
PRIMING_GAP_S = 0.02


class Engagement:
    """The engaged state of one driver's vehicle and the retry schedule of engaging it."""

    def __init__(self, sender: SetpointSender, *, reengage: bool, grace_s: float, ack_timeout_s: float) -> None:
        self._sender = sender
        self.reengage = reengage
        self.grace_s = grace_s
        self.ack_timeout_s = ack_timeout_s
        self.ready = asyncio.Event()  # set the first time the vehicle is armed and in offboard
        self.engaged = False
        self._engaged_at = -math.inf
        self._retry_at = -math.inf
        self._failures = 0

    def release(self) -> None:
        """The driver no longer holds the vehicle: the link went down, or the caller takes it
        back from the autopilot's return. The next look engages it again."""
        self.engaged = False

    def forget_refusals(self) -> None:
        """The link came up: maybe another vehicle, which is asked at once."""
        self._failures, self._retry_at = 0, -math.inf

    def due(self, now: float, latest: Latest, returning: bool) -> bool:
        """Whether to engage now: not yet engaged, or engaged and the vehicle left offboard by
        itself longer than the grace ago (and ``reengage`` allows it)."""
        if now < self._retry_at or returning:
            return False
        left = self.engaged and (not latest.armed or latest.mode != "offboard")
        if self.engaged and not (left and self.reengage and now - self._engaged_at > self.grace_s):
            return False
        if left:
            log.warning("vehicle left offboard (armed=%s, mode=%s): re-engaging", latest.armed, latest.mode)
        return True

    async def attempt(self, s: Session, velocity: Callable[[], tuple[float, float]]) -> None:
        """Engage, or schedule the next try after a refusal (the link is still up: no rebuild)."""
        try:
            await self.engage(s, velocity)
            self._failures = 0
        except Exception as exc:  # noqa: BLE001 - retried later
            self._failures += 1
            delay = min(RETRY_FIRST_S * 2 ** (self._failures - 1), RETRY_MAX_S)
            log.warning("could not engage the vehicle (%d): %s; again in %.0f s", self._failures, exc, delay)
            self._retry_at = time.monotonic() + delay

    async def engage(self, s: Session, velocity: Callable[[], tuple[float, float]]) -> None:
        """Arm, prime the setpoint stream with the velocity wanted once armed, switch to offboard."""
        timeout = self.ack_timeout_s
        # Arm even if telemetry says armed: after an outage that may be the old vehicle's state,
        # and arming an armed vehicle is accepted as a no-op.
        async with asyncio.timeout(timeout):
            await s.call(s.action.arm)
        v = velocity()
        for _ in range(PRIMING_SETPOINTS):
            async with asyncio.timeout(timeout):
                await self._sender.send(s, *v)
            await asyncio.sleep(PRIMING_GAP_S)
        async with asyncio.timeout(timeout):
            await set_mode(s, "offboard")
        self.engaged = True
        self._engaged_at = time.monotonic()
        if not self.ready.is_set():
            log.info("vehicle armed and in offboard")
            self.ready.set()
        else:
            log.info("vehicle re-engaged: armed and in offboard")
