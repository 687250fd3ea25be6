"""The vehicle's telemetry as MavsdkDriver reads it: the latest fields, each copied from its own MAVSDK stream.

A session runs one ``follow`` task per stream (position, velocity, heading, battery, armed,
mode); each writes its part of one ``Latest``, from which the driver answers ``telemetry()``
and judges the link (a position older than its timeout means the link is down).

``request_rates`` asks the vehicle to send what the driver reads at the rate it reads it. An
autopilot's API link streams for every use at once: PX4's onboard profile sends ATTITUDE at
100 Hz, GLOBAL_POSITION_INT at 50 Hz and LOCAL_POSITION_NED at 30 Hz. Every one of them is
parsed by MAVSDK, and each position update wakes the three Python streams fed by
GLOBAL_POSITION_INT (position, velocity, heading). A rover's control loop reads one position
per tick, so the rest is CPU spent on both ends of the link for nothing.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from rover_agent.drivers.mavsdk_session import Session

log = logging.getLogger("rover_agent.drivers.mavsdk")


@dataclass
class Latest:
    """Telemetry fields as they arrive; each MAVSDK stream updates its own part."""

    lat: float = math.nan
    lon: float = math.nan
    position_stamp: float = -math.inf
    heading_deg: float = 0.0
    v_north: float = 0.0
    v_east: float = 0.0
    battery: float = math.nan
    armed: bool = False
    mode: str = "unknown"


# Streams the driver does not read, slowed rather than stopped: a ground station or a log on
# the same link still sees them, and stopping a message the autopilot's own health checks
# count on is a risk a rate of 1 Hz does not take.
UNREAD_HZ = 1.0


async def request_rates(s: Session, position_hz: float) -> None:
    """Ask for GLOBAL_POSITION_INT (position, velocity and heading) at ``position_hz`` and
    the streams the driver does not read at ``UNREAD_HZ``. A refusal is logged and changes
    nothing else: the vehicle keeps its own rate for that stream, which the link watch copes
    with."""
    t = s.telemetry
    asked = [
        ("GLOBAL_POSITION_INT", t.set_rate_position, position_hz),
        ("ATTITUDE", t.set_rate_attitude_euler, UNREAD_HZ),
        ("LOCAL_POSITION_NED", t.set_rate_position_velocity_ned, UNREAD_HZ),
        ("VFR_HUD", t.set_rate_fixedwing_metrics, UNREAD_HZ),
    ]
    refused = 0
    for message, set_rate, hz in asked:
        try:
            await set_rate(hz)
        except Exception as exc:  # noqa: BLE001 - MAVSDK raises a TelemetryError per plugin result
            refused += 1
            log.warning("the vehicle refused %s at %.1f Hz: %s", message, hz, exc)
    if not refused:
        log.info("telemetry rates set: position %.1f Hz, unread streams %.1f Hz", position_hz, UNREAD_HZ)


async def follow(s: Session, name: str, latest: Latest) -> None:
    """Copy one telemetry stream into ``latest``."""
    t = s.telemetry
    if name == "position":
        async for p in t.subscribe_position():
            fixed = (p.latitude_deg, p.longitude_deg) != (0.0, 0.0)
            if math.isfinite(p.latitude_deg) and math.isfinite(p.longitude_deg) and fixed:
                latest.lat, latest.lon = p.latitude_deg, p.longitude_deg
                latest.position_stamp = time.monotonic()
    elif name == "velocity":
        async for v in t.subscribe_velocity_ned():
            latest.v_north, latest.v_east = v.north_m_s, v.east_m_s
    elif name == "heading":
        async for h in t.subscribe_heading():
            if math.isfinite(h.heading_deg):
                latest.heading_deg = h.heading_deg % 360.0
    elif name == "battery":
        async for b in t.subscribe_battery():
            if math.isfinite(b.remaining_percent):
                latest.battery = min(1.0, max(0.0, b.remaining_percent / 100.0))
    elif name == "armed":
        async for armed in t.subscribe_armed():
            latest.armed = bool(armed)
    elif name == "mode":
        async for mode in t.subscribe_flight_mode():
            latest.mode = mode_name(mode)


def mode_name(mode: Any) -> str:
    """The daemon's name for an autopilot flight mode (``offboard``, ``hold``, ``return``,
    ``manual``; any other in lower case), so status and safety speak one vocabulary whatever
    the autopilot calls it."""
    names = {"OFFBOARD": "offboard", "HOLD": "hold", "RETURN_TO_LAUNCH": "return", "MANUAL": "manual"}
    name = getattr(mode, "name", str(mode))
    return names.get(name, name.lower())
