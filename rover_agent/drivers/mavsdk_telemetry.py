"""The vehicle's telemetry as MavsdkDriver reads it: the latest values, written by MAVSDK's own thread.

``subscribe`` hands the plain ``Telemetry`` plugin one callback per stream (position, velocity,
heading, battery, armed, mode). MAVSDK calls them on its own thread as messages arrive, and
each writes its part of one ``Latest``, from which the driver answers ``telemetry()`` and
judges the link (a position older than its timeout means the link is down). Nothing wakes the
event loop: the asyncio plugin's streams hand every message over with
``call_soon_threadsafe``, and with three streams fed by each GLOBAL_POSITION_INT at the
control rate that was 30 wakeups a second, three times the control loop's own. Each value is
written as one object (the position and its arrival time as one ``Fix``, the velocity as one
pair), so the loop never reads half of one update and half of another.

``request_rates`` asks the vehicle to send what the driver reads at the rate it reads it. An
autopilot's API link streams for every use at once: PX4's onboard profile sends ATTITUDE at
100 Hz, GLOBAL_POSITION_INT at 50 Hz and LOCAL_POSITION_NED at 30 Hz. Every one of them is
parsed by MAVSDK, and each position update calls the three callbacks fed by
GLOBAL_POSITION_INT (position, velocity, heading). A rover's control loop reads one position
per tick, so the rest is CPU spent on both ends of the link for nothing.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, NamedTuple

from rover_agent.drivers.mavsdk_threads import on_mavsdk_thread

if TYPE_CHECKING:
    from rover_agent.drivers.mavsdk_session import Session

log = logging.getLogger("rover_agent.drivers.mavsdk")


class Fix(NamedTuple):
    """A position as it arrived: degrees, and this host's ``time.monotonic()`` then."""

    lat: float
    lon: float
    stamp: float


@dataclass
class Latest:
    """Telemetry values as they arrive; each callback replaces its own part whole."""

    fix: Fix | None = None
    velocity: tuple[float, float] = (0.0, 0.0)  # (north, east) m/s
    heading_deg: float = 0.0
    battery: float = math.nan
    armed: bool = False
    mode: str = "unknown"

    @property
    def position_stamp(self) -> float:
        """When the last position arrived (-inf before the first)."""
        fix = self.fix
        return -math.inf if fix is None else fix.stamp


def subscribe(feed: Any, latest: Latest) -> None:
    """Have MAVSDK write every stream the driver reads into ``latest``, from its own thread.

    ``feed`` is the session's plain ``Telemetry`` plugin; destroying it (with the session's
    instance) ends the subscriptions. Each callback goes through
    ``mavsdk_threads.on_mavsdk_thread``, so that MAVSDK's thread keeps its Python state. A
    position of exactly (0, 0) or not finite is what an autopilot reports before its first fix,
    and is not taken for one."""

    def position(p: Any, _user: Any) -> None:
        lat, lon = p.latitude_deg, p.longitude_deg
        if math.isfinite(lat) and math.isfinite(lon) and (lat, lon) != (0.0, 0.0):
            latest.fix = Fix(lat, lon, time.monotonic())

    def velocity(v: Any, _user: Any) -> None:
        latest.velocity = (v.north_m_s, v.east_m_s)

    def heading(h: Any, _user: Any) -> None:
        if math.isfinite(h.heading_deg):
            latest.heading_deg = h.heading_deg % 360.0

    def battery(b: Any, _user: Any) -> None:
        if math.isfinite(b.remaining_percent):
            latest.battery = min(1.0, max(0.0, b.remaining_percent / 100.0))

    def armed(value: Any, _user: Any) -> None:
        latest.armed = bool(value)

    def mode(value: Any, _user: Any) -> None:
        latest.mode = mode_name(value)

    feed.subscribe_position(on_mavsdk_thread(position))
    feed.subscribe_velocity_ned(on_mavsdk_thread(velocity))
    feed.subscribe_heading(on_mavsdk_thread(heading))
    feed.subscribe_battery(on_mavsdk_thread(battery))
    feed.subscribe_armed(on_mavsdk_thread(armed))
    feed.subscribe_flight_mode(on_mavsdk_thread(mode))


# Streams the driver does not read, slowed rather than stopped: a ground station or a log on
# the same link still sees them, and stopping a message the autopilot's own health checks
# count on is a risk a rate of 1 Hz does not take.
UNREAD_HZ = 1.0


async def request_rates(s: Session, position_hz: float) -> None:
    """Ask for GLOBAL_POSITION_INT (position, velocity and heading) at ``position_hz`` and
    the streams the driver does not read at ``UNREAD_HZ`` (BATTERY_STATUS, which it reads,
    already comes at 0.5 Hz, and HEARTBEAT at 1). A refusal is logged and changes
    nothing else: the vehicle keeps its own rate for that stream, which the link watch copes
    with. Each request is a blocking call into MAVSDK (it waits for the vehicle's answer),
    made through ``Session.call``."""
    t = s.feed
    asked = [
        ("GLOBAL_POSITION_INT", t.set_rate_position, position_hz),
        ("ATTITUDE", t.set_rate_attitude_euler, UNREAD_HZ),
        ("LOCAL_POSITION_NED", t.set_rate_position_velocity_ned, UNREAD_HZ),
        ("VFR_HUD", t.set_rate_fixedwing_metrics, UNREAD_HZ),
        # PX4 sends these at 5 Hz on the onboard link: 15 of the 30 messages a second left.
        ("SYS_STATUS", t.set_rate_health, UNREAD_HZ),
        ("GPS_RAW_INT", t.set_rate_gps_info, UNREAD_HZ),
        ("EXTENDED_SYS_STATE", t.set_rate_landed_state, UNREAD_HZ),
    ]
    refused = 0
    for message, set_rate, hz in asked:
        try:
            await s.call(set_rate, hz)
        except Exception as exc:  # noqa: BLE001 - MAVSDK raises a TelemetryError per plugin result
            refused += 1
            log.warning("the vehicle refused %s at %.1f Hz: %s", message, hz, exc)
    if not refused:
        log.info("telemetry rates set: position %.1f Hz, unread streams %.1f Hz", position_hz, UNREAD_HZ)


def mode_name(mode: Any) -> str:
    """The daemon's name for an autopilot flight mode (``offboard``, ``hold``, ``return``,
    ``manual``; any other in lower case), so status and safety speak one vocabulary whatever
    the autopilot calls it."""
    names = {"OFFBOARD": "offboard", "HOLD": "hold", "RETURN_TO_LAUNCH": "return", "MANUAL": "manual"}
    name = getattr(mode, "name", str(mode))
    return names.get(name, name.lower())
