"""The embedded simulated rover: a ``RoverModel`` stepped in an asyncio task.

It is the default driver, so a rover daemon runs end to end with no vehicle at all, and the
same kinematics drive the MAVLink vehicle simulator. Positions leave it as GPS through the
field geometry, exactly as a real vehicle's would.

``time_scale`` > 1 runs the physics faster than the wall clock (tests and demos cover a
minute of driving in a few seconds); the daemon scales its control period to match.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time

from ..control import Field
from .base import Driver, DriverError, Telemetry
from .rover_model import RoverModel, RoverParams

# Physics sub-step in simulated seconds: small enough for the heading loop to stay smooth.
MAX_SUBSTEP_S = 0.05


class SimDriver(Driver):
    """An in-process rover that tracks velocity setpoints under its speed and turn limits."""

    def __init__(
        self,
        field: Field,
        start: tuple[float, float],
        *,
        params: RoverParams | None = None,
        rate_hz: float = 20.0,
        time_scale: float = 1.0,
    ) -> None:
        self.field = field
        x, y = (float(v) for v in field.to_local(*start))
        self.model = RoverModel(east=x, north=y, heading=math.pi / 2, params=params or RoverParams())
        self.rate_hz = rate_hz
        self.time_scale = time_scale
        self._command = (0.0, 0.0)
        self._mode = "hold"
        self._home: tuple[float, float] | None = None
        self._task: asyncio.Task[None] | None = None
        self._telemetry: Telemetry | None = None
        self.sim_time = 0.0

    async def connect(self) -> None:
        if self._task is None or self._task.done():
            self._publish()
            self._task = asyncio.get_running_loop().create_task(self._physics(), name="sim-physics")

    async def close(self) -> None:
        self._command, self._mode = (0.0, 0.0), "hold"
        task, self._task = self._task, None
        if task is not None:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task

    def telemetry(self) -> Telemetry | None:
        return self._telemetry

    async def set_velocity(self, v_east: float, v_north: float) -> None:
        self._require_running()
        if not (math.isfinite(v_east) and math.isfinite(v_north)):
            raise DriverError(f"velocity setpoint not finite: ({v_east}, {v_north})")
        self._command, self._mode = (float(v_east), float(v_north)), "offboard"

    async def hold(self) -> None:
        self._require_running()
        self._command, self._mode = (0.0, 0.0), "hold"

    async def return_home(self, lat: float, lon: float) -> None:
        self._require_running()
        x, y = (float(v) for v in self.field.to_local(lat, lon))
        self._home, self._mode = (x, y), "return"

    def _require_running(self) -> None:
        if self._task is None or self._task.done():
            raise DriverError("simulated rover is not connected")

    def _velocity_now(self) -> tuple[float, float]:
        if self._mode == "return" and self._home is not None:
            dx, dy = self._home[0] - self.model.east, self._home[1] - self.model.north
            dist = math.hypot(dx, dy)
            if dist < 0.5:
                self._mode, self._command = "hold", (0.0, 0.0)
                return 0.0, 0.0
            speed = self.model.params.max_speed * min(1.0, dist / 5.0)
            return dx / dist * speed, dy / dist * speed
        return self._command

    def advance(self, sim_seconds: float) -> None:
        """Step the physics by ``sim_seconds`` in sub-steps (public so tests can step by hand)."""
        n = max(1, math.ceil(sim_seconds / MAX_SUBSTEP_S))
        dt = sim_seconds / n
        for _ in range(n):
            self.model.step(*self._velocity_now(), dt)
        self.sim_time += sim_seconds

    async def _physics(self) -> None:
        period = 1.0 / self.rate_hz
        last = time.monotonic()
        while True:
            await asyncio.sleep(period)
            now = time.monotonic()
            # A stalled event loop must not teleport the rover: cap one step at 0.5 s of wall time.
            self.advance(min(now - last, 0.5) * self.time_scale)
            last = now
            self._publish(now)

    def _publish(self, now: float | None = None) -> None:
        m = self.model
        lat, lon = (float(v) for v in self.field.to_geodetic([m.east, m.north]))
        ve, vn = m.velocity
        self._telemetry = Telemetry(
            lat=lat,
            lon=lon,
            heading_deg=m.heading_deg_compass,
            v_east=ve,
            v_north=vn,
            battery=m.battery,
            armed=True,
            mode=self._mode,
            link="up",
            stamp=time.monotonic() if now is None else now,
        )
