"""``rover-agent vehicle-sim``: a simulated ground rover that is a MAVLink autopilot.

It lets the MAVLink path (MavsdkDriver, the daemon with ``--driver mavsdk``) be exercised end to
end without PX4 or ArduPilot: one process, one MAVSDK instance configured as an autopilot
component, and the same ``RoverModel`` kinematics the in-process SimDriver uses, so a rover
drives alike whichever way it is simulated.

What it speaks (MAVSDK server plugins):

- TelemetryServer: position (lat/lon around ``--home-lat/--home-lon``), NED velocity and heading
  every tick, battery and home position once a second.
- ActionServer: arm/disarm and flight-mode changes (offboard, return; hold, see below). Its
  heartbeats carry the armed flag and the mode, which is how a station sees them.
- MavlinkDirectServer: SET_POSITION_TARGET_LOCAL_NED velocity setpoints (vx north, vy east).

Behaviour, kept close to a PX4 rover in offboard control:

- Offboard: it tracks the latest velocity setpoint. If no setpoint arrives for
  ``--failsafe-s`` (0.5 s, PX4's default offboard-loss timeout) it stops and switches to hold,
  the same failsafe PX4 applies. This is what makes a frozen ground station harmless, provided
  the station sends nothing while frozen (see MavsdkDriver).
- Return: drives to home at its top speed, slows on approach, then holds.
- Hold, or disarmed: stands still.

MAVSDK 4.1's action server answers a DO_SET_MODE to hold with COMMAND_DENIED even when hold is
allowed; the request still reaches the simulator, which honours it, so a station's ``hold()``
raises although the vehicle does hold. MavsdkDriver never relies on the autopilot's hold (it
streams zero velocity instead), so this only matters to other stations.

Also: MAVSDK 4.1's telemetry server takes the battery's ``remaining_percent`` as a fraction in
[0, 1] and sends it as percent, while the client side reports percent; the simulator publishes
the fraction.

``--status-hz N`` prints one JSON object per line on stdout (monotonic time, local east/north
metres, speed, mode, armed, ...) so tests and humans can watch the vehicle from outside the
MAVLink link. Logs go to stderr. SIGINT/SIGTERM stop it cleanly (exit 0).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import logging
import math
import signal
import sys
import time
from dataclasses import dataclass

import pymap3d

from rover_agent.drivers.rover_model import RoverModel, RoverParams

log = logging.getLogger("rover_agent.vehicle_sim")

# Centre of the daemon's default embedded field, so both defaults put the rover in the field.
DEFAULT_HOME_LAT = 40.0805404
DEFAULT_HOME_LON = -88.2188276
DEFAULT_URL = "udpout://127.0.0.1:14540"

MAV_FRAME_LOCAL_NED = 1
# SET_POSITION_TARGET_LOCAL_NED type_mask bits 3..5 set mean "ignore vx, vy, vz".
_IGNORE_VELOCITY = 0b111 << 3


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--mavlink-url",
        default=DEFAULT_URL,
        help=f"MAVSDK connection URL the vehicle talks on (default {DEFAULT_URL}; "
        "the station then listens on udpin://0.0.0.0:14540)",
    )
    parser.add_argument("--home-lat", type=float, default=DEFAULT_HOME_LAT, help="home latitude, degrees")
    parser.add_argument("--home-lon", type=float, default=DEFAULT_HOME_LON, help="home longitude, degrees")
    parser.add_argument("--home-alt", type=float, default=0.0, help="home altitude above MSL, metres")
    parser.add_argument("--rate-hz", type=float, default=20.0, help="simulation and telemetry rate (default 20)")
    parser.add_argument("--max-speed", type=float, default=RoverParams.max_speed, help=f"top speed, m/s (default {RoverParams.max_speed})")
    parser.add_argument(
        "--failsafe-s",
        type=float,
        default=0.5,
        help="offboard-loss timeout: no setpoint for this long stops the rover (default 0.5)",
    )
    parser.add_argument("--system-id", type=int, default=1, help="MAVLink system id (default 1)")
    parser.add_argument(
        "--status-hz",
        type=float,
        default=0.0,
        help="print a JSON status line on stdout this often (default 0: never)",
    )
    parser.add_argument("--log-level", default="INFO", help="logging level (default INFO)")


@dataclass
class Setpoint:
    """The last velocity setpoint, kept with its arrival time for the offboard-loss failsafe."""

    v_north: float
    v_east: float
    stamp: float  # time.monotonic() at reception


class VehicleSim:
    """One simulated rover: the model, its mode logic and its MAVLink face."""

    def __init__(self, args: argparse.Namespace) -> None:
        self.url: str = args.mavlink_url
        self.home = (float(args.home_lat), float(args.home_lon), float(args.home_alt))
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
        self._mode_dirty = True  # the autopilot's reported mode must be (re)published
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
            dist = math.hypot(east, north)
            if dist < 0.5:
                log.info("return: home reached, hold")
                self._set_mode("hold")
                return 0.0, 0.0
            # Slow down over the last few metres so it stops on the point instead of circling it.
            speed = min(self.model.params.max_speed, 0.5 * dist)
            return -east / dist * speed, -north / dist * speed
        return 0.0, 0.0

    def _set_mode(self, mode: str) -> None:
        if mode != self.mode:
            log.info("mode %s -> %s", self.mode, mode)
            self.mode = mode
            self._mode_dirty = True

    def on_setpoint(self, fields: dict[str, object], now: float) -> None:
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

    def position(self) -> tuple[float, float]:
        lat, lon, _ = pymap3d.enu2geodetic(self.model.east, self.model.north, 0.0, *self.home)
        return float(lat), float(lon)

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

    # -- MAVLink --------------------------------------------------------------------------------

    async def run(self) -> int:
        from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
        from mavsdk.asyncio.plugins.action_server import (
            ActionServerAsync,
            ActionServerResult,
            AllowableFlightModes,
            FlightMode,
        )
        from mavsdk.asyncio.plugins.mavlink_direct_server import MavlinkDirectServerAsync
        from mavsdk.asyncio.plugins.telemetry_server import (
            Battery,
            Heading,
            Position,
            TelemetryServerAsync,
            VelocityNed,
        )

        from rover_agent.drivers.mavsdk_driver import route_mavsdk_logs

        route_mavsdk_logs()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, self._stop.set)

        config = Configuration.create_with_component_type(ComponentType.AUTOPILOT)
        config.system_id = self.system_id
        mavsdk = Mavsdk(config)
        tasks: list[asyncio.Task[None]] = []
        try:
            server = await mavsdk.server_component()
            if server is None:
                log.error("MAVSDK gave no server component")
                return 1
            telemetry = TelemetryServerAsync(server)
            action = ActionServerAsync(server)
            direct = MavlinkDirectServerAsync(server)

            to_mavsdk = {
                "hold": FlightMode.HOLD,
                "offboard": FlightMode.OFFBOARD,
                "return": FlightMode.RETURN_TO_LAUNCH,
            }
            from_mavsdk = {v: k for k, v in to_mavsdk.items()}

            async def arm_requests() -> None:
                async for result, request in action.subscribe_arm_disarm():
                    if result == ActionServerResult.SUCCESS:
                        log.info("%s", "armed" if request.arm else "disarmed")
                        self.armed = bool(request.arm)
                        if not self.armed:
                            self._set_mode("hold")

            async def mode_requests() -> None:
                async for result, mode in action.subscribe_flight_mode_change():
                    name = from_mavsdk.get(mode)
                    if name is None:
                        log.info("mode %s requested: not supported", getattr(mode, "name", mode))
                        continue
                    # See the module docstring: hold arrives as DENIED but is honoured.
                    if result == ActionServerResult.SUCCESS or name == "hold":
                        self._set_mode(name)

            async def setpoints() -> None:
                async for msg in direct.subscribe_message("SET_POSITION_TARGET_LOCAL_NED"):
                    try:
                        fields = json.loads(msg.fields_json)
                    except ValueError:
                        continue
                    self.on_setpoint(fields, time.monotonic())

            tasks = [
                asyncio.create_task(arm_requests(), name="arm"),
                asyncio.create_task(mode_requests(), name="modes"),
                asyncio.create_task(setpoints(), name="setpoints"),
            ]
            # Subscribe (let the tasks reach their subscribe call) and only then allow arming and
            # open the link: a station that connects at once must not arm a vehicle whose
            # simulator never heard of it.
            await asyncio.sleep(0)
            await action.set_armable(True, True)
            await action.set_disarmable(True, True)
            await action.set_allowable_flight_modes(
                AllowableFlightModes(
                    can_auto_mode=True,
                    can_guided_mode=True,
                    can_stabilize_mode=True,
                    can_auto_rtl_mode=True,
                    can_auto_takeoff_mode=False,
                    can_auto_land_mode=False,
                    can_auto_loiter_mode=True,
                )
            )
            await mavsdk.add_any_connection(self.url)
            log.info(
                "vehicle-sim on %s, home %.7f, %.7f, %.0f Hz, failsafe %.2f s",
                self.url, self.home[0], self.home[1], self.rate_hz, self.failsafe_s,
            )

            period = 1.0 / self.rate_hz
            status_period = 1.0 / self.status_hz if self.status_hz > 0 else math.inf
            last = time.monotonic()
            next_tick = last
            next_slow = last
            next_status = last if self.status_hz > 0 else math.inf
            while not self._stop.is_set():
                now = time.monotonic()
                ve, vn = self.commanded_velocity(now)
                # Clamp dt: after a stall the model must not jump across the field in one step.
                self.model.step(ve, vn, min(now - last, 0.2))
                last = now
                if self._mode_dirty:
                    self._mode_dirty = False
                    # "internal": the change is the vehicle's own, not a request to act on.
                    await action.set_flight_mode_internal(to_mavsdk[self.mode])
                lat, lon = self.position()
                v_east, v_north = self.model.velocity
                await telemetry.publish_position(
                    Position(lat, lon, self.home[2], 0.0),
                    VelocityNed(v_north, v_east, 0.0),
                    Heading(self.model.heading_deg_compass),
                )
                if now >= next_slow:
                    next_slow = now + 1.0
                    await telemetry.publish_battery(Battery(12.6 * (0.8 + 0.2 * self.model.battery), self.model.battery))
                    await telemetry.publish_home(Position(*self.home[:2], self.home[2], 0.0))
                if now >= next_status:
                    next_status = now + status_period
                    sys.stdout.write(json.dumps(self.status(now)) + "\n")
                    sys.stdout.flush()
                next_tick += period
                delay = next_tick - time.monotonic()
                if delay < -period:
                    next_tick = time.monotonic()
                    delay = 0.0
                with contextlib.suppress(asyncio.TimeoutError):
                    await asyncio.wait_for(self._stop.wait(), max(0.0, delay))
            log.info("stopping")
            return 0
        finally:
            for task in tasks:
                task.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)
            mavsdk.destroy()


def main(args: argparse.Namespace) -> int:
    logging.basicConfig(
        level=getattr(logging, str(args.log_level).upper(), logging.INFO),
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
    )
    try:
        return asyncio.run(VehicleSim(args).run())
    except KeyboardInterrupt:
        return 0
