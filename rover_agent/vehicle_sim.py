"""``rover-agent vehicle-sim``: a simulated ground rover that is a MAVLink autopilot, as PX4 is.

It lets the MAVLink path (MavsdkDriver, the daemon with ``--driver mavsdk``) be exercised end to
end without PX4 or ArduPilot, and shows up in a standard ground station (QGroundControl,
MAVProxy, pymavlink) as what it stands in for: a PX4 ground rover. It uses the same
``RoverModel`` kinematics as the in-process SimDriver, so a rover drives alike whichever way it
is simulated.

What a station sees (component 1 of ``--system-id``):

- HEARTBEAT: MAV_TYPE_GROUND_ROVER, MAV_AUTOPILOT_PX4, PX4's custom-mode encoding (main mode in
  bits 16-23, sub mode in bits 24-31: hold = AUTO/LOITER, offboard = OFFBOARD, return =
  AUTO/RTL), the armed flag and the mode class in the base mode, STANDBY/ACTIVE as the status.
- Telemetry at PX4's stream rates (see ``vehicle_link.STREAM_RATES``): SYS_STATUS,
  EXTENDED_SYS_STATE (on the ground while disarmed, "in air" while armed, as PX4's rover land
  detector reports), ATTITUDE, GPS_RAW_INT (3-D fix), GLOBAL_POSITION_INT, LOCAL_POSITION_NED
  (origin at home), VFR_HUD, BATTERY_STATUS, HOME_POSITION; AUTOPILOT_VERSION on request.
- Commands (COMMAND_LONG or COMMAND_INT, each answered with COMMAND_ACK): arm/disarm, DO_SET_MODE
  with PX4 modes, return to launch, request message, set message interval. SET_MODE too.
- SET_POSITION_TARGET_LOCAL_NED velocity setpoints (vx north, vy east) in MAV_FRAME_LOCAL_NED.
- A read-only parameter set (MAV_SYS_ID, COM_OF_LOSS_T) and an empty mission list, so a
  station's connection sequence completes.

Behaviour, kept close to a PX4 rover in offboard control:

- Offboard is entered only while setpoints arrive (PX4 refuses it without them). The rover
  tracks the latest velocity setpoint; if none arrives for ``--failsafe-s`` (0.5 s, PX4's
  default COM_OF_LOSS_T) it stops and switches to hold, the failsafe PX4 applies. This is what
  makes a frozen ground station harmless, provided the station sends nothing while frozen (see
  MavsdkDriver).
- Return: drives to home at its top speed, slows on approach, then holds.
- Hold, or disarmed: stands still. Disarming also selects hold.

Links: ``--mavlink-url`` carries PX4's onboard stream (the API link, UDP 14540 on a PX4 SITL);
``--gcs-url`` adds a ground-station link with PX4's normal stream (UDP 14550, where
QGroundControl listens). Both accept commands. ``--status-hz N`` prints one JSON object per line
on stdout (monotonic time, local east/north metres, speed, mode, armed, ...) so tests and humans
can watch the vehicle from outside the MAVLink link. Logs go to stderr. SIGINT/SIGTERM stop it
cleanly (exit 0); a URL that cannot be opened exits 2 with a one-line error.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import logging
import math
import signal
import struct
import sys
import time
from dataclasses import dataclass
from typing import Any

import pymap3d

from rover_agent.drivers.rover_model import RoverModel, RoverParams
from rover_agent.mavlink_wire import BY_ID, Message
from rover_agent.vehicle_link import Link, LinkUrl, LinkUrlError

log = logging.getLogger("rover_agent.vehicle_sim")

# Centre of the daemon's default embedded field, so both defaults put the rover in the field.
DEFAULT_HOME_LAT = 40.0805404
DEFAULT_HOME_LON = -88.2188276
DEFAULT_URL = "udpout://127.0.0.1:14540"
COMPONENT_ID = 1  # MAV_COMP_ID_AUTOPILOT1

MAV_TYPE_GROUND_ROVER = 10
MAV_AUTOPILOT_PX4 = 12
MAV_STATE_STANDBY, MAV_STATE_ACTIVE, MAV_STATE_CRITICAL = 3, 4, 5
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_MODE_FLAG_AUTO_GUIDED_STABILIZE = 4 | 8 | 16  # what PX4 sets for its auto and offboard modes
MAV_MODE_FLAG_SAFETY_ARMED = 128
MAV_FRAME_LOCAL_NED = 1
MAV_LANDED_STATE_ON_GROUND, MAV_LANDED_STATE_IN_AIR = 1, 2
MAV_RESULT_ACCEPTED, MAV_RESULT_DENIED, MAV_RESULT_UNSUPPORTED = 0, 2, 3
MAV_PARAM_TYPE_INT32, MAV_PARAM_TYPE_REAL32 = 6, 9
# SET_POSITION_TARGET_LOCAL_NED type_mask bits 3..5 set mean "ignore vx, vy, vz".
_IGNORE_VELOCITY = 0b111 << 3
_CMD_DO_SET_MODE, _CMD_RTL, _CMD_ARM = 176, 20, 400
_CMD_GET_HOME, _CMD_SET_INTERVAL, _CMD_REQUEST_MESSAGE, _CMD_CAPABILITIES = 410, 511, 512, 520
# Sensors reported present, enabled and healthy: gyro, accel, mag, GPS, AHRS, battery, pre-arm.
_SENSORS = 1 | 2 | 4 | 32 | 0x200000 | 0x2000000 | 0x10000000
_MOTOR_OUTPUTS = 0x8000
# MAVLink 2, COMMAND_INT, local-NED setpoints, float parameters sent bytewise (as PX4 does).
_CAPABILITIES = 8192 | 8 | 128 | 2 | 16

# PX4 (main mode, sub mode) of each simulated mode; PX4 rovers hold in AUTO/LOITER.
PX4_MODES: dict[str, tuple[int, int]] = {"hold": (4, 3), "offboard": (6, 0), "return": (4, 5)}


def px4_custom_mode(mode: str) -> int:
    main, sub = PX4_MODES[mode]
    return (main << 16) | (sub << 24)


def px4_mode_name(main: int, sub: int) -> str | None:
    if main == 6:
        return "offboard"
    for name, (m, s) in PX4_MODES.items():
        if (m, s) == (main, sub):
            return name
    return None


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--mavlink-url",
        default=DEFAULT_URL,
        help=f"API link, PX4's onboard stream (default {DEFAULT_URL}; "
        "the station then listens on udpin://0.0.0.0:14540). udpout://HOST:PORT or udpin://ADDR:PORT",
    )
    parser.add_argument(
        "--gcs-url",
        default=None,
        help="also a ground-station link with PX4's normal stream, e.g. udpout://127.0.0.1:14550 "
        "where QGroundControl listens (default: none)",
    )
    parser.add_argument("--home-lat", type=float, default=DEFAULT_HOME_LAT, help="home latitude, degrees")
    parser.add_argument("--home-lon", type=float, default=DEFAULT_HOME_LON, help="home longitude, degrees")
    parser.add_argument("--home-alt", type=float, default=0.0, help="home altitude above MSL, metres")
    parser.add_argument("--rate-hz", type=float, default=20.0, help="simulation rate; streams are capped at it (default 20)")
    parser.add_argument("--max-speed", type=float, default=RoverParams.max_speed,
                        help=f"top speed, m/s (default {RoverParams.max_speed})")
    parser.add_argument(
        "--failsafe-s",
        type=float,
        default=0.5,
        help="offboard-loss timeout: no setpoint for this long stops the rover (default 0.5)",
    )
    parser.add_argument("--system-id", type=int, default=1, help="MAVLink system id, 1..250 (default 1)")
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
        self.gcs_url: str | None = getattr(args, "gcs_url", None)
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
        self.boot = time.monotonic()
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

    def step(self, now: float, dt: float) -> None:
        ve, vn = self.commanded_velocity(now)
        before = self.model.heading
        self.model.step(ve, vn, dt)
        turned = (self.model.heading - before + math.pi) % (2 * math.pi) - math.pi
        self.yaw_rate = -turned / dt if dt > 0 else 0.0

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

    # -- what the vehicle says -------------------------------------------------------------------

    def message(self, name: str, now: float) -> dict[str, Any] | None:
        """Fields of one telemetry message as the vehicle is now; None for one it cannot send."""
        builder = getattr(self, "_msg_" + name.lower(), None)
        return None if builder is None else builder(now)

    def _ms(self, now: float) -> int:
        return int((now - self.boot) * 1000) & 0xFFFFFFFF

    def _battery_mv(self) -> int:
        return int(12600 * (0.8 + 0.2 * self.model.battery))  # a 3S pack, linear enough here

    def _msg_heartbeat(self, now: float) -> dict[str, Any]:
        base = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | MAV_MODE_FLAG_AUTO_GUIDED_STABILIZE
        if self.armed:
            base |= MAV_MODE_FLAG_SAFETY_ARMED
        state = MAV_STATE_ACTIVE if self.armed else MAV_STATE_STANDBY
        if self.model.battery <= 0.0:
            state = MAV_STATE_CRITICAL
        return {"type": MAV_TYPE_GROUND_ROVER, "autopilot": MAV_AUTOPILOT_PX4, "base_mode": base,
                "custom_mode": px4_custom_mode(self.mode), "system_status": state, "mavlink_version": 3}

    def _msg_sys_status(self, now: float) -> dict[str, Any]:
        enabled = _SENSORS | (_MOTOR_OUTPUTS if self.armed else 0)
        return {
            "onboard_control_sensors_present": _SENSORS | _MOTOR_OUTPUTS,
            "onboard_control_sensors_enabled": enabled,
            "onboard_control_sensors_health": _SENSORS | _MOTOR_OUTPUTS,
            "load": 150, "voltage_battery": self._battery_mv(), "current_battery": -1,
            "battery_remaining": round(100 * self.model.battery),
        }

    def _msg_extended_sys_state(self, now: float) -> dict[str, Any]:
        return {"vtol_state": 0, "landed_state": MAV_LANDED_STATE_IN_AIR if self.armed else MAV_LANDED_STATE_ON_GROUND}

    def _yaw(self) -> float:
        return math.remainder(math.radians(self.model.heading_deg_compass), 2 * math.pi)

    def _msg_attitude(self, now: float) -> dict[str, Any]:
        return {"time_boot_ms": self._ms(now), "yaw": self._yaw(), "yawspeed": self.yaw_rate}

    def _msg_gps_raw_int(self, now: float) -> dict[str, Any]:
        lat, lon = self.position()
        alt_mm = int(self.home[2] * 1000)
        return {
            "time_usec": int(time.time() * 1e6), "lat": round(lat * 1e7), "lon": round(lon * 1e7),
            "alt": alt_mm, "eph": 70, "epv": 110, "vel": round(self.model.speed * 100),
            "cog": round(self.model.heading_deg_compass * 100) % 36000, "fix_type": 3,
            "satellites_visible": 14, "alt_ellipsoid": alt_mm, "h_acc": 300, "v_acc": 500,
            "vel_acc": 100,
        }

    def _msg_global_position_int(self, now: float) -> dict[str, Any]:
        lat, lon = self.position()
        v_east, v_north = self.model.velocity
        return {
            "time_boot_ms": self._ms(now), "lat": round(lat * 1e7), "lon": round(lon * 1e7),
            "alt": int(self.home[2] * 1000), "relative_alt": 0,
            "vx": round(v_north * 100), "vy": round(v_east * 100), "vz": 0,
            "hdg": round(self.model.heading_deg_compass * 100) % 36000,
        }

    def _msg_local_position_ned(self, now: float) -> dict[str, Any]:
        v_east, v_north = self.model.velocity
        return {"time_boot_ms": self._ms(now), "x": self.model.north, "y": self.model.east, "z": 0.0,
                "vx": v_north, "vy": v_east, "vz": 0.0}

    def _msg_vfr_hud(self, now: float) -> dict[str, Any]:
        throttle = round(100 * self.model.speed / self.model.params.max_speed)
        return {"groundspeed": self.model.speed, "alt": self.home[2],
                "heading": round(self.model.heading_deg_compass) % 360, "throttle": throttle}

    def _msg_battery_status(self, now: float) -> dict[str, Any]:
        return {
            "current_consumed": -1, "energy_consumed": -1, "temperature": 0x7FFF,
            "voltages": [self._battery_mv()] + [0xFFFF] * 9, "current_battery": -1, "id": 0,
            "battery_function": 1, "type": 1, "battery_remaining": round(100 * self.model.battery),
            "charge_state": 1,
        }

    def _msg_home_position(self, now: float) -> dict[str, Any]:
        return {"latitude": round(self.home[0] * 1e7), "longitude": round(self.home[1] * 1e7),
                "altitude": int(self.home[2] * 1000), "q": [1.0, 0.0, 0.0, 0.0],
                "time_usec": int(time.time() * 1e6)}

    def _msg_autopilot_version(self, now: float) -> dict[str, Any]:
        return {"capabilities": _CAPABILITIES, "uid": 0x524F564552000000 + self.system_id,
                "flight_sw_version": (0 << 24) | (1 << 16) | (0 << 8) | 0xFF}

    def params(self) -> list[tuple[str, float, int]]:
        """The parameters a station can read (none can be set): name, value, MAV_PARAM_TYPE."""
        return [("COM_OF_LOSS_T", self.failsafe_s, MAV_PARAM_TYPE_REAL32),
                ("MAV_SYS_ID", float(self.system_id), MAV_PARAM_TYPE_INT32)]

    # -- what the vehicle hears ------------------------------------------------------------------

    def _for_us(self, msg: Message) -> bool:
        return int(msg.get("target_system", 0)) in (0, self.system_id) and \
            int(msg.get("target_component", 0)) in (0, COMPONENT_ID)

    def on_message(self, msg: Message, link: Link) -> None:
        now = time.monotonic()
        name = msg.name
        if name == "SET_POSITION_TARGET_LOCAL_NED":
            self.on_setpoint(msg.fields, now)
        elif name in ("COMMAND_LONG", "COMMAND_INT"):
            if self._for_us(msg):
                self._on_command(msg, link, now)
        elif name == "SET_MODE":
            if int(msg["target_system"]) == self.system_id and msg["base_mode"] & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                custom = int(msg["custom_mode"])
                self.request_mode(px4_mode_name((custom >> 16) & 0xFF, (custom >> 24) & 0xFF), now)
        elif name == "PARAM_REQUEST_LIST" and self._for_us(msg):
            for i in range(len(self.params())):
                self._send_param(link, i, now)
        elif name == "PARAM_REQUEST_READ" and self._for_us(msg):
            names = [p[0] for p in self.params()]
            index = int(msg["param_index"])
            if index < 0 and msg["param_id"] in names:
                index = names.index(msg["param_id"])
            if 0 <= index < len(names):
                self._send_param(link, index, now)
        elif name == "PARAM_SET" and self._for_us(msg):
            names = [p[0] for p in self.params()]
            if msg["param_id"] in names:  # read-only: the answer is the unchanged value
                self._send_param(link, names.index(msg["param_id"]), now)
        elif name == "MISSION_REQUEST_LIST" and self._for_us(msg):
            link.send("MISSION_COUNT", {"count": 0, "target_system": msg.sysid, "target_component": msg.compid,
                                        "mission_type": msg["mission_type"]}, now)
        elif name == "PING" and int(msg["target_system"]) == 0:
            link.send("PING", {"time_usec": msg["time_usec"], "seq": msg["seq"],
                               "target_system": msg.sysid, "target_component": msg.compid}, now)
        elif name == "TIMESYNC" and int(msg["tc1"]) == 0:
            link.send("TIMESYNC", {"tc1": time.monotonic_ns(), "ts1": msg["ts1"]}, now)

    def _send_param(self, link: Link, index: int, now: float) -> None:
        params = self.params()
        pid, value, ptype = params[index]
        if ptype == MAV_PARAM_TYPE_INT32:  # bytewise: the integer's bits travel in the float
            (value,) = struct.unpack("<f", struct.pack("<i", int(value)))
        link.send("PARAM_VALUE", {"param_id": pid, "param_value": value, "param_type": ptype,
                                  "param_count": len(params), "param_index": index}, now)

    def _on_command(self, msg: Message, link: Link, now: float) -> None:
        command = int(msg["command"])
        after: str | None = None  # a message to send once the command is acknowledged
        if command == _CMD_ARM:
            result = self.request_arm(round(msg["param1"]) == 1)
        elif command == _CMD_DO_SET_MODE:
            if int(msg["param1"]) & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                result = self.request_mode(px4_mode_name(round(msg["param2"]), round(msg["param3"])), now)
            else:
                result = MAV_RESULT_DENIED
        elif command == _CMD_RTL:
            result = self.request_mode("return", now)
        elif command in (_CMD_REQUEST_MESSAGE, _CMD_CAPABILITIES, _CMD_GET_HOME):
            wanted = {_CMD_CAPABILITIES: 148, _CMD_GET_HOME: 242}.get(command, round(msg["param1"]))
            spec = BY_ID.get(wanted)
            after = spec.name if spec is not None and self.message(spec.name, now) is not None else None
            result = MAV_RESULT_ACCEPTED if after else MAV_RESULT_DENIED
        elif command == _CMD_SET_INTERVAL:
            spec = BY_ID.get(round(msg["param1"]))
            if spec is not None and spec.name != "AUTOPILOT_VERSION" and self.message(spec.name, now) is not None:
                link.set_interval(spec.name, float(msg["param2"]))
                result = MAV_RESULT_ACCEPTED
            else:
                result = MAV_RESULT_DENIED
        else:
            result = MAV_RESULT_UNSUPPORTED
        link.send("COMMAND_ACK", {"command": command, "result": result, "target_system": msg.sysid,
                                  "target_component": msg.compid}, now)
        if after is not None:
            fields = self.message(after, now)
            if fields is not None:
                link.send(after, fields, now)

    # -- the loop --------------------------------------------------------------------------------

    async def run(self) -> int:
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, self._stop.set)
        urls = [(self.url, "onboard")] + ([(self.gcs_url, "normal")] if self.gcs_url else [])
        try:
            for url, profile in urls:
                link = Link(url, profile, system_id=self.system_id, component_id=COMPONENT_ID,
                            max_rate_hz=self.rate_hz, on_message=self.on_message)
                self.links.append(link)
                await link.open()
        except LinkUrlError as exc:
            print(f"rover-agent vehicle-sim: {exc}", file=sys.stderr)
            for link in self.links:
                link.close()
            return 2
        log.info(
            "vehicle-sim %d on %s, home %.7f, %.7f, %.0f Hz, failsafe %.2f s",
            self.system_id, ", ".join(u for u, _ in urls), self.home[0], self.home[1], self.rate_hz, self.failsafe_s,
        )
        try:
            period = 1.0 / self.rate_hz
            status_period = 1.0 / self.status_hz if self.status_hz > 0 else math.inf
            last = time.monotonic()
            next_tick = last
            next_status = last if self.status_hz > 0 else math.inf
            while not self._stop.is_set():
                now = time.monotonic()
                # Clamp dt: after a stall the model must not jump across the field in one step.
                self.step(now, min(now - last, 0.2))
                last = now
                for link in self.links:
                    for name in link.due(now):
                        fields = self.message(name, now)
                        if fields is not None:
                            link.send(name, fields, now)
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
            for link in self.links:
                link.close()


def main(args: argparse.Namespace) -> int:
    logging.basicConfig(
        level=getattr(logging, str(args.log_level).upper(), logging.INFO),
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
    )
    for url in (args.mavlink_url, args.gcs_url):
        if url is not None:
            try:
                LinkUrl.parse(url)
            except LinkUrlError as exc:
                print(f"rover-agent vehicle-sim: {exc}", file=sys.stderr)
                return 2
    if not 1 <= int(args.system_id) <= 250:
        print("rover-agent vehicle-sim: --system-id must be in 1..250", file=sys.stderr)
        return 2
    try:
        return asyncio.run(VehicleSim(args).run())
    except KeyboardInterrupt:
        return 0
