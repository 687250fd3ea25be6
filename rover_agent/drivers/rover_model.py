"""Kinematics of a simulated ground rover: a unicycle with speed, acceleration and turn-rate
limits and a battery that drains with distance. Shared by the in-process SimDriver and the
MAVLink-speaking vehicle simulator so both drive alike.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field


@dataclass
class RoverParams:
    max_speed: float = 2.0  # m/s
    max_accel: float = 1.0  # m/s^2, speeding up
    max_brake: float = 4.0  # m/s^2, slowing down: a failsafe stop from 2 m/s takes 0.5 s
    max_turn_rate: float = 1.5  # rad/s
    battery_m: float = 20_000.0  # distance a full battery lasts, metres
    heading_gain: float = 2.5  # 1/s: turn rate per radian of heading error


@dataclass
class RoverModel:
    """State in local east/north metres; heading in radians, 0 = east, counter-clockwise."""

    east: float = 0.0
    north: float = 0.0
    heading: float = 0.0
    speed: float = 0.0
    battery: float = 1.0
    params: RoverParams = field(default_factory=RoverParams)

    def step(self, v_east: float, v_north: float, dt: float) -> None:
        """Track a commanded ground velocity for dt seconds under the rover's limits."""
        p = self.params
        want = math.hypot(v_east, v_north)
        want = min(want, p.max_speed)
        if want > 1e-6:
            err = math.atan2(v_north, v_east) - self.heading
            err = (err + math.pi) % (2 * math.pi) - math.pi
            turn = max(-p.max_turn_rate, min(p.max_turn_rate, p.heading_gain * err))
            self.heading = (self.heading + turn * dt + math.pi) % (2 * math.pi) - math.pi
            # Slow down while pointing away from where it should go; never drive backwards.
            want *= max(0.0, math.cos(err))
        if self.battery <= 0.0:
            want = 0.0
        dv = max(-p.max_brake * dt, min(p.max_accel * dt, want - self.speed))
        self.speed = max(0.0, self.speed + dv)
        dist = self.speed * dt
        self.east += dist * math.cos(self.heading)
        self.north += dist * math.sin(self.heading)
        self.battery = max(0.0, self.battery - dist / p.battery_m)

    def drive(self, seconds: float, max_step_s: float, velocity_at: Callable[[float], tuple[float, float]]) -> None:
        """Drive for ``seconds`` in equal steps of at most ``max_step_s``, each at the commanded
        (east, north) ``velocity_at(t)``, t the seconds into the span at the step's end.

        How the in-process SimDriver and the vehicle simulator both catch up with the time
        since they last looked: the motion does not depend on how often they look."""
        n = max(1, math.ceil(seconds / max_step_s - 1e-9))
        dt = seconds / n
        for i in range(1, n + 1):
            self.step(*velocity_at(i * dt), dt)

    @property
    def velocity(self) -> tuple[float, float]:
        return self.speed * math.cos(self.heading), self.speed * math.sin(self.heading)

    @property
    def heading_deg_compass(self) -> float:
        """Heading as a compass bearing: 0 = north, clockwise, in [0, 360)."""
        return (90.0 - math.degrees(self.heading)) % 360.0
