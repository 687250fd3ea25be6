"""The MAVLink messages MavsdkDriver sends by hand: velocity setpoints and mode changes.

Both go through MAVSDK's MavlinkDirect plugin from a coroutine on the event loop, never through
its Offboard plugin (the driver's docstring says why: a frozen loop must send nothing). The
mode numbers are PX4's, or ArduPilot Rover's when the heartbeat reports ArduPilot.
"""

from __future__ import annotations

import json
import time
from typing import TYPE_CHECKING

from rover_agent.drivers.base import DriverError

if TYPE_CHECKING:
    from rover_agent.drivers.mavsdk_session import Session

MAV_CMD_DO_SET_MODE = 176
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_FRAME_LOCAL_NED = 1
# SET_POSITION_TARGET_LOCAL_NED: ignore position (bits 0-2), acceleration (6-8), yaw (10) and
# yaw rate (11); only the velocity is meant.
VELOCITY_ONLY_TYPE_MASK = 0b0000_1101_1100_0111

# (custom main mode, custom sub mode) per autopilot family, for DO_SET_MODE.
_PX4_MODES: dict[str, tuple[int, int]] = {"offboard": (6, 0), "hold": (4, 3), "return": (4, 5)}
_ARDUPILOT_ROVER_MODES: dict[str, tuple[int, int]] = {"offboard": (15, 0), "hold": (4, 0), "return": (11, 0)}


async def send_setpoint(s: Session, v_east: float, v_north: float) -> None:
    """One SET_POSITION_TARGET_LOCAL_NED, velocity only (vx = north, vy = east), through MavlinkDirect."""
    from mavsdk.asyncio.plugins.mavlink_direct import MavlinkMessage

    target = await s.system.get_system_id()
    fields_json = json.dumps(
        {
            "time_boot_ms": int(time.monotonic() * 1000) & 0xFFFFFFFF,
            "target_system": target,
            "target_component": 1,
            "coordinate_frame": MAV_FRAME_LOCAL_NED,
            "type_mask": VELOCITY_ONLY_TYPE_MASK,
            "x": 0.0, "y": 0.0, "z": 0.0,
            "vx": v_north, "vy": v_east, "vz": 0.0,
            "afx": 0.0, "afy": 0.0, "afz": 0.0,
            "yaw": 0.0, "yaw_rate": 0.0,
        }
    )
    await s.direct.send_message(
        MavlinkMessage("SET_POSITION_TARGET_LOCAL_NED", 0, 0, target, 1, fields_json)
    )


async def set_mode(s: Session, mode: str) -> None:
    """Switch the vehicle to ``mode`` with DO_SET_MODE in its autopilot's numbers; DriverError if it refuses."""
    from mavsdk.asyncio.plugins.mavlink_direct import MavlinkMessage

    table = _ARDUPILOT_ROVER_MODES if s.autopilot == "ardupilot" else _PX4_MODES
    main_mode, sub_mode = table[mode]
    target = await s.system.get_system_id()
    command = {
        "target_system": target, "target_component": 1,
        "command": MAV_CMD_DO_SET_MODE, "confirmation": 0,
        "param1": MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, "param2": main_mode, "param3": sub_mode,
        "param4": 0, "param5": 0, "param6": 0, "param7": 0,
    }
    ack = await s.direct.send_command(MavlinkMessage("COMMAND_LONG", 0, 0, target, 1, json.dumps(command)))
    result = json.loads(ack.fields_json or "{}").get("result")
    if result != 0:
        raise DriverError(f"the vehicle refused mode {mode} (MAV_RESULT {result})")
