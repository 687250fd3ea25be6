"""The simulated rover's rules, with no MAVLink in them: what it drives at, in which mode, and why.

The model is the same ``RoverModel`` the in-process SimDriver drives. Offboard follows the
latest velocity setpoint and falls back to hold when none arrives for the failsafe time;
return drives home and holds there; hold, or disarmed, stands still. A station's requests
(arm, a mode, a setpoint) arrive here already decoded, and each answers the MAV_RESULT the
MAVLink layers send back.
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import math
import time
from dataclasses import dataclass
from typing import Any

from rover_agent.control.field import GeoProjector
from rover_agent.drivers.approach import approach
from rover_agent.drivers.rover_model import RoverModel, RoverParams
from rover_agent.vehicle_link import Link
from rover_agent.vehicle_sim.px4 import MAV_FRAME_LOCAL_NED, MAV_RESULT_ACCEPTED, MAV_RESULT_DENIED

log = logging.getLogger("rover_agent.vehicle_sim")

# The most simulated in one go: after a stall, the rover takes up where it was.
MAX_GAP_S = 0.25
# SET_POSITION_TARGET_LOCAL_NED type_mask bits 3..5 set mean "ignore vx, vy, vz".
_IGNORE_VELOCITY = 0b111 << 3


@dataclass
class Setpoint:
    """The last velocity setpoint, kept with its arrival time for the offboard-loss failsafe."""

    v_north: float
    v_east: float
    stamp: float  # time.monotonic() at reception


class RoverBehaviour:
    """One simulated rover's state, its model and its mode logic (the base of ``VehicleSim``)."""

    def __init__(self, args: argparse.Namespace) -> None:
        self.url: str = args.mavlink_url
        self.gcs_url: str | None = getattr(args, "gcs_url", None)
        self.home = (float(args.home_lat), float(args.home_lon), float(args.home_alt))
        # The tangent plane at home, in plain floats: the position is converted for every
        # GLOBAL_POSITION_INT and GPS_RAW_INT sent, where pymap3d's per-call numpy set-up was
        # a quarter of the simulator's CPU.
        self._plane = GeoProjector(self.home[0], self.home[1])
        self.rate_hz = max(1.0, float(args.rate_hz))
        self.failsafe_s = float(args.failsafe_s)
        self.system_id = int(args.system_id)
        self.status_hz = float(args.status_hz)
        self.model = RoverModel(params=RoverParams(max_speed=float(args.max_speed)))
        self.armed = False
        self.mode = "hold"
        self.setpoint: Setpoint | None = None
        self.setpoints_received = 0
        self.failsafes = 0
        self.boot = time.monotonic()
        self._advanced_to: float | None = None  # the time the model has been simulated up to
        self.yaw_rate = 0.0  # rad/s, clockwise positive (NED)
        self.links: list[Link] = []
        self._stop = asyncio.Event()

    # -- behaviour (no MAVLink here, so it reads as the vehicle's rules) ----------------------

    def commanded_velocity(self, now: float) -> tuple[float, float]:
        """(east, north) the rover should drive at now, applying the offboard-loss failsafe."""
        if not self.armed:
            return 0.0, 0.0
        if self.mode == "offboard":
            sp = self.setpoint
            if sp is None or now - sp.stamp > self.failsafe_s:
                self.failsafes += 1
                age = "never" if sp is None else f"{now - sp.stamp:.2f} s ago"
                log.warning("failsafe: no setpoint for %.2f s (last %s): stop, hold", self.failsafe_s, age)
                self._set_mode("hold")
                return 0.0, 0.0
            return sp.v_east, sp.v_north
        if self.mode == "return":
            east, north = self.model.east, self.model.north
            if math.hypot(east, north) < 0.5:
                log.info("return: home reached, hold")
                self._set_mode("hold")
                return 0.0, 0.0
            return approach(-east, -north, self.model.params.max_speed)
        return 0.0, 0.0

    def _set_mode(self, mode: str) -> None:
        if mode != self.mode:
            log.info("mode %s -> %s", self.mode, mode)
            self.mode = mode

    def request_mode(self, mode: str | None, now: float) -> int:
        """A station asks for a mode; the MAV_RESULT to answer."""
        if mode is None:
            return MAV_RESULT_DENIED
        if mode == "offboard":
            sp = self.setpoint
            if sp is None or now - sp.stamp > self.failsafe_s:
                log.info("offboard refused: no setpoint stream")
                return MAV_RESULT_DENIED
        self._set_mode(mode)
        return MAV_RESULT_ACCEPTED

    def request_arm(self, arm: bool) -> int:
        if arm != self.armed:
            log.info("%s", "armed" if arm else "disarmed")
        self.armed = arm
        if not arm:
            self._set_mode("hold")
        return MAV_RESULT_ACCEPTED

    def on_setpoint(self, fields: dict[str, Any], now: float) -> None:
        """Take a SET_POSITION_TARGET_LOCAL_NED addressed to us that carries a velocity.

        Anything else (another system, another frame, position-only) is dropped rather than
        half-understood: a rover driving on a misread setpoint is worse than one that stops.
        """
        target = int(fields.get("target_system", 0) or 0)
        if target not in (0, self.system_id):
            return
        if int(fields.get("coordinate_frame", MAV_FRAME_LOCAL_NED) or 0) != MAV_FRAME_LOCAL_NED:
            log.debug("setpoint in frame %s ignored", fields.get("coordinate_frame"))
            return
        if int(fields.get("type_mask", 0) or 0) & _IGNORE_VELOCITY:
            log.debug("setpoint without velocity ignored")
            return
        vn = float(fields.get("vx") or 0.0)
        ve = float(fields.get("vy") or 0.0)
        if not (math.isfinite(vn) and math.isfinite(ve)):
            return
        self.setpoint = Setpoint(vn, ve, now)
        self.setpoints_received += 1

    def advance(self, now: float) -> None:
        """Bring the model up to ``now``, in steps of at most one simulation period.

        Called whenever something happens (a stream is due, a message arrives, the failsafe
        time passes), not on a timer of its own: the model's motion is the same as stepping
        at the simulation rate, the failsafe fires at the step it is due in, and a setpoint
        or mode change takes effect from the moment it arrives, without a wakeup between
        events. After a stall (the process stopped), at most ``MAX_GAP_S`` is simulated, so
        the rover does not jump across the field."""
        last = self._advanced_to
        self._advanced_to = now
        if last is None or now <= last:
            return
        span = min(now - last, MAX_GAP_S)
        before = self.model.heading
        self.model.drive(span, 1.0 / self.rate_hz, lambda t: self.commanded_velocity(now - span + t))
        turned = (self.model.heading - before + math.pi) % (2 * math.pi) - math.pi
        self.yaw_rate = -turned / span

    def next_event(self) -> float:
        """When the rules change what the rover does by themselves: the offboard-loss failsafe
        (``inf`` when it cannot fire)."""
        sp = self.setpoint
        if not self.armed or self.mode != "offboard" or sp is None:
            return math.inf
        return sp.stamp + self.failsafe_s

    def position(self) -> tuple[float, float]:
        return self._plane.to_geodetic(self.model.east, self.model.north)

    def status(self, now: float) -> dict[str, object]:
        lat, lon = self.position()
        sp = self.setpoint
        return {
            "t": round(now, 4),
            "east": round(self.model.east, 4),
            "north": round(self.model.north, 4),
            "speed": round(self.model.speed, 4),
            "heading_deg": round(self.model.heading_deg_compass, 2),
            "lat": lat,
            "lon": lon,
            "battery": round(self.model.battery, 5),
            "armed": self.armed,
            "mode": self.mode,
            "setpoints": self.setpoints_received,
            "setpoint_age": None if sp is None else round(now - sp.stamp, 3),
            "failsafes": self.failsafes,
        }
