"""The one interface every vehicle driver offers the daemon.

A driver speaks to one vehicle. Positions cross this boundary as GPS; the daemon maps them
into the field's local metres. Velocity setpoints are east/north metres per second; the
driver (or the vehicle's own autopilot) turns them into wheel commands.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass
from typing import ClassVar, Literal

LinkState = Literal["up", "down"]


@dataclass(frozen=True)
class Telemetry:
    """A snapshot of the vehicle, stamped with the monotonic time it was received."""

    lat: float
    lon: float
    heading_deg: float  # 0 = north, clockwise
    v_east: float
    v_north: float
    battery: float  # remaining fraction in [0, 1]
    armed: bool
    mode: str  # e.g. "offboard", "hold", "return", "manual"
    link: LinkState
    stamp: float  # time.monotonic() at reception


class DriverError(RuntimeError):
    """The vehicle could not do what was asked (not connected, refused, timed out)."""


class Driver(abc.ABC):
    """Async access to one vehicle; every method may raise DriverError."""

    # True for a driver whose ``set_velocity`` and ``hold`` run to completion without awaiting
    # anything (the embedded simulator: its vehicle is a model in this process). The control
    # loop then sends them without arming its command timeout, which could never fire there:
    # a timeout only interrupts at an await. A subclass whose commands await must leave it False.
    commands_never_wait: ClassVar[bool] = False

    @abc.abstractmethod
    async def connect(self) -> None:
        """Reach the vehicle and make it ready to take velocity setpoints."""

    @abc.abstractmethod
    async def close(self) -> None:
        """Stop the vehicle (hold) and release the link. Safe to call twice."""

    @abc.abstractmethod
    def telemetry(self) -> Telemetry | None:
        """The latest telemetry, or None before the first; never blocks."""

    @abc.abstractmethod
    async def set_velocity(self, v_east: float, v_north: float) -> None:
        """Command a ground velocity in m/s (east, north)."""

    @abc.abstractmethod
    async def hold(self) -> None:
        """Stop and stay (zero velocity / the autopilot's hold)."""

    @abc.abstractmethod
    async def return_home(self, lat: float, lon: float) -> None:
        """Drive to the given home/rally point and hold there."""

    def wake_on_grid(self, phase: float) -> None:
        """The phase of the rover's wakeup grid (``rover_agent.pulse``), given before ``connect``.

        A driver with periodic work of its own (a setpoint stream, a link watch) runs it at
        phase + k * its period, so that where the control period divides that period it
        shares the control tick's wakeups instead of adding its own. The default has no such
        work and ignores it."""
        del phase
