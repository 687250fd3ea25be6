"""What MavsdkDriver's caller wants the vehicle to do, and the velocity that means at a moment.

The driver streams a setpoint whether or not its caller commands anything; this decides which.
A velocity the caller stops renewing turns into zero after ``command_timeout_s``, so a stalled
caller does not leave the rover driving. ``goto`` drives to a point without the autopilot
(``approach``, the project's one law for it). ``rtl`` hands the vehicle to the
autopilot's own return, and then nothing is streamed. Whether the link is fresh is the driver's
judgement, so it is passed in; with a stale link every wish means zero.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from rover_agent.control.field import GeoProjector
from rover_agent.drivers.approach import approach
from rover_agent.drivers.mavsdk_telemetry import Fix

Wish = Literal["velocity", "hold", "goto", "rtl"]


@dataclass
class Intent:
    """The caller's last wish, with what it needs to become a velocity."""

    command_timeout_s: float
    return_speed: float  # m/s when driving to a point itself
    arrive_radius_m: float
    wish: Wish = "hold"
    command: tuple[float, float] = (0.0, 0.0)  # (east, north) m/s of a "velocity" wish
    stamp: float = -math.inf  # when that velocity was given (monotonic)
    goal: tuple[float, float] | None = None  # (lat, lon) of a "goto" wish

    @property
    def returning(self) -> bool:
        """The autopilot is driving home by itself (its RTL mode)."""
        return self.wish == "rtl"

    def velocity(self, v_east: float, v_north: float, now: float) -> None:
        self.wish, self.command, self.stamp = "velocity", (float(v_east), float(v_north)), now

    def hold(self) -> None:
        self.wish, self.command = "hold", (0.0, 0.0)

    def go_to(self, lat: float, lon: float) -> None:
        self.wish, self.goal = "goto", (float(lat), float(lon))

    def autopilot_return(self) -> None:
        self.wish = "rtl"

    def desired(self, now: float, link_fresh: bool, fix: Fix | None) -> tuple[float, float] | None:
        """(east, north) to stream at ``now``, or None to send nothing (the autopilot returns)."""
        if self.wish == "rtl":
            return None
        if not link_fresh:
            return 0.0, 0.0
        if self.wish == "velocity":
            return (0.0, 0.0) if now - self.stamp > self.command_timeout_s else self.command
        if self.wish == "goto" and self.goal is not None and fix is not None:
            east, north = GeoProjector(fix.lat, fix.lon).to_local(*self.goal)
            if math.hypot(east, north) < self.arrive_radius_m:
                return 0.0, 0.0
            return approach(east, north, self.return_speed)
        return 0.0, 0.0
