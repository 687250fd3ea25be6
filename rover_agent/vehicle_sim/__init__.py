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
on stdout (monotonic time, local east/north metres, speed, mode, armed, ..., and the API link's
stream rates in Hz as ``streams``) so tests and humans can watch the vehicle from outside the
MAVLink link. Logs go to stderr. SIGINT/SIGTERM stop it
cleanly (exit 0); a URL that cannot be opened exits 2 with a one-line error.

Where the parts live: this module is the command (``add_arguments``, ``main``); ``vehicle``
the running rover (``VehicleSim``: its links and the simulation loop), built in layers:
``behaviour`` (the rules, no MAVLink), ``telemetry`` (what it says), ``commands`` (what it
hears); ``px4`` holds the MAVLink and PX4 numbers.
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import sys

from rover_agent.drivers.rover_model import RoverParams
from rover_agent.vehicle_link import LinkUrl, LinkUrlError
from rover_agent.vehicle_sim.px4 import OFFBOARD_LOSS_S
from rover_agent.vehicle_sim.vehicle import VehicleSim

# Centre of the daemon's default embedded field, so both defaults put the rover in the field.
DEFAULT_HOME_LAT = 40.0805404
DEFAULT_HOME_LON = -88.2188276
DEFAULT_URL = "udpout://127.0.0.1:14540"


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
    parser.add_argument("--rate-hz", type=float, default=20.0,
                        help="simulation rate: the model moves in steps of 1/RATE, streams are capped at it (default 20)")
    parser.add_argument("--max-speed", type=float, default=RoverParams.max_speed,
                        help=f"top speed, m/s (default {RoverParams.max_speed})")
    parser.add_argument(
        "--failsafe-s",
        type=float,
        default=OFFBOARD_LOSS_S,
        help=f"offboard-loss timeout: no setpoint for this long stops the rover (default {OFFBOARD_LOSS_S:g})",
    )
    parser.add_argument("--system-id", type=int, default=1, help="MAVLink system id, 1..250 (default 1)")
    parser.add_argument(
        "--status-hz",
        type=float,
        default=0.0,
        help="print a JSON status line on stdout this often (default 0: never)",
    )
    parser.add_argument("--log-level", default="INFO", help="logging level (default INFO)")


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


__all__ = ["DEFAULT_HOME_LAT", "DEFAULT_HOME_LON", "DEFAULT_URL", "add_arguments", "main"]
