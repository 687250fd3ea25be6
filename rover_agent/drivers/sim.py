"""The embedded simulated rover: a ``RoverModel`` brought up to the present whenever it is
looked at or commanded.

It is the default driver, so a rover daemon runs end to end with no vehicle at all, and the
same kinematics drive the MAVLink vehicle simulator. Positions leave it as GPS through the
field geometry, exactly as a real vehicle's would.

The physics has no clock task of its own: a command holds until the next one, so stepping
the model over the time since it was last brought up to date, just before it is read or a
new command replaces the old, gives the same motion as stepping it on a timer (in sub-steps
of at most ``MAX_SUBSTEP_S`` either way), without waking the daemon twenty times a second
for it. On a node running dozens of rovers to a core, each wakeup costs more than the step.

``time_scale`` > 1 runs the physics faster than the wall clock (tests and demos cover a
minute of driving in a few seconds); the daemon scales its control period to match.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

from ..control import Field
from .approach import approach
from .base import Driver, DriverError, Telemetry
from .rover_model import RoverModel, RoverParams

# Physics sub-step in simulated seconds: small enough for the heading loop to stay smooth.
MAX_SUBSTEP_S = 0.05
# The most wall time one catch-up replays. The daemon reads its vehicle every control tick, so
# a longer gap is a stalled event loop (a loaded host, SIGSTOP, a debugger), and a vehicle
# whose companion computer went quiet that long would be stopped by its autopilot's failsafe,
# not driving on blind under the last setpoint.
MAX_CATCHUP_S = 0.5


class SimDriver(Driver):
    """An in-process rover that tracks velocity setpoints under its speed and turn limits."""

    commands_never_wait = True  # set_velocity and hold are plain code on the model

    def __init__(
        self,
        field: Field,
        start: tuple[float, float],
        *,
        params: RoverParams | None = None,
        time_scale: float = 1.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.field = field
        self._geo = field.projector
        x, y = self._geo.to_local(*start)
        self.model = RoverModel(east=x, north=y, heading=math.pi / 2, params=params or RoverParams())
        self.time_scale = time_scale
        self._clock = clock  # the daemon's monotonic clock; a test may step its own
        self._command = (0.0, 0.0)
        self._mode = "hold"
        self._home: tuple[float, float] | None = None
        self._connected = False
        self._synced_at = 0.0  # monotonic time the model was last stepped to
        self._telemetry: Telemetry | None = None
        self.sim_time = 0.0

    async def connect(self) -> None:
        if not self._connected:
            self._connected = True
            self._synced_at = self._clock()
            self._publish(self._synced_at)

    async def close(self) -> None:
        if self._connected:
            self._sync()
        self._command, self._mode = (0.0, 0.0), "hold"
        self._connected = False

    def fall_silent(self) -> None:
        """Stop, and stop reporting, as a vehicle whose link has gone does, until the next
        ``connect()``: the last telemetry stays as it was and grows stale (fault drills)."""
        self._connected = False

    def telemetry(self) -> Telemetry | None:
        if self._connected:
            self._sync()
        return self._telemetry

    async def set_velocity(self, v_east: float, v_north: float) -> None:
        self._require_running()
        if not (math.isfinite(v_east) and math.isfinite(v_north)):
            raise DriverError(f"velocity setpoint not finite: ({v_east}, {v_north})")
        self._sync()
        self._command, self._mode = (float(v_east), float(v_north)), "offboard"

    async def hold(self) -> None:
        self._require_running()
        self._sync()
        self._command, self._mode = (0.0, 0.0), "hold"

    async def return_home(self, lat: float, lon: float) -> None:
        self._require_running()
        self._sync()
        self._home, self._mode = self._geo.to_local(lat, lon), "return"

    def _require_running(self) -> None:
        if not self._connected:
            raise DriverError("simulated rover is not connected")

    def _sync(self) -> None:
        """Step the model over the wall time since it was last stepped, under the command
        that held all that time, and publish where that leaves it."""
        now = self._clock()
        if now > self._synced_at:
            self._advance(min(now - self._synced_at, MAX_CATCHUP_S) * self.time_scale)
            self._synced_at = now
            self._publish(now)

    def _velocity_now(self) -> tuple[float, float]:
        if self._mode == "return" and self._home is not None:
            dx, dy = self._home[0] - self.model.east, self._home[1] - self.model.north
            if math.hypot(dx, dy) < 0.5:
                self._mode, self._command = "hold", (0.0, 0.0)
                return 0.0, 0.0
            return approach(dx, dy, self.model.params.max_speed)
        return self._command

    def _advance(self, sim_seconds: float) -> None:
        """Step the physics by ``sim_seconds`` in sub-steps."""
        self.model.drive(sim_seconds, MAX_SUBSTEP_S, lambda _t: self._velocity_now())
        self.sim_time += sim_seconds

    def _publish(self, now: float) -> None:
        m = self.model
        lat, lon = self._geo.to_geodetic(m.east, m.north)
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
            stamp=now,
        )
