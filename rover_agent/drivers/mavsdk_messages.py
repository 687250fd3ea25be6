"""The MAVLink messages MavsdkDriver sends by hand: velocity setpoints and mode changes.

Both go through MAVSDK's MavlinkDirect plugin, never through its Offboard plugin (the driver's
docstring says why: a frozen loop must send nothing). A setpoint is sent by the session's
ordered thread, one for each the event loop hands it; a mode change is a command the loop awaits with
its acknowledgement. The mode numbers are PX4's, or ArduPilot Rover's when the heartbeat reports
ArduPilot.
"""

from __future__ import annotations

import asyncio
import json
import logging
import time
from typing import TYPE_CHECKING

from rover_agent.drivers.base import DriverError
from rover_agent.handoff import Handoff

if TYPE_CHECKING:
    from rover_agent.drivers.mavsdk_session import Session

log = logging.getLogger("rover_agent.drivers.mavsdk")

MAV_CMD_DO_SET_MODE = 176
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_FRAME_LOCAL_NED = 1
# SET_POSITION_TARGET_LOCAL_NED: ignore position (bits 0-2), acceleration (6-8), yaw (10) and
# yaw rate (11); only the velocity is meant.
VELOCITY_ONLY_TYPE_MASK = 0b0000_1101_1100_0111

# (custom main mode, custom sub mode) per autopilot family, for DO_SET_MODE.
_PX4_MODES: dict[str, tuple[int, int]] = {"offboard": (6, 0), "hold": (4, 3), "return": (4, 5)}
_ARDUPILOT_ROVER_MODES: dict[str, tuple[int, int]] = {"offboard": (15, 0), "hold": (4, 0), "return": (11, 0)}


# The setpoint's fields as MavlinkDirect takes them, JSON with the changing values left to
# fill in: the thread that sends it wakes for it alone, with cold caches, and there building
# it with json.dumps took about 150 us of the 350 a setpoint cost; the template about 60.
_SETPOINT_FIELDS = (
    '{"time_boot_ms":%d,"target_system":%d,"target_component":1,"coordinate_frame":%d,"type_mask":%d,'
    '"x":0.0,"y":0.0,"z":0.0,"vx":%r,"vy":%r,"vz":0.0,"afx":0.0,"afy":0.0,"afz":0.0,"yaw":0.0,"yaw_rate":0.0}'
)


def send_setpoint(s: Session, v_east: float, v_north: float) -> None:
    """Send one SET_POSITION_TARGET_LOCAL_NED, velocity only (vx = north, vy = east), now.

    A blocking call into MAVSDK (its message is built from JSON there, a few hundred
    microseconds when cold), made from the session's setpoint thread, never from the loop.
    The velocity is finite (the driver checks what it is given), so its ``repr`` is a JSON number."""
    from mavsdk.plugins.mavlink_direct import MavlinkMessage

    target = s.target_system
    fields_json = _SETPOINT_FIELDS % (int(time.monotonic() * 1000) & 0xFFFFFFFF, target, MAV_FRAME_LOCAL_NED,
                                      VELOCITY_ONLY_TYPE_MASK, float(v_north), float(v_east))
    s.direct.send_message(MavlinkMessage("SET_POSITION_TARGET_LOCAL_NED", 0, 0, target, 1, fields_json))


class SetpointSender:
    """Setpoints handed from the event loop to the session's ordered thread, each sent once.

    ``hand`` does not wait (waiting would wake the loop once more to hear the send was done),
    and refuses while the last one is still going out, so a slow link never queues old
    velocities; a setpoint the thread reaches more than ``stale_after_s`` after it was
    handed (a link that stalled the thread) is dropped rather than sent late, and counted.
    ``send`` waits, for the few setpoints that must be out before the next step (priming
    offboard, the zero at close). The session keeps track of both, and lets them end
    before it destroys its instance."""

    def __init__(self, stale_after_s: float) -> None:
        self.stale_after_s = stale_after_s
        self._in_flight = Handoff()
        self.sent = 0  # setpoints MAVSDK took; written by the session's thread only
        self.dropped = 0  # too old by the time the thread reached them

    def hand(self, s: Session, v_east: float, v_north: float) -> bool:
        """Hand one setpoint to the session -> whether it was handed (not while one is in flight)."""
        try:
            free = self._in_flight.ready()
        except Exception as exc:  # noqa: BLE001 - a lost message is not worth a rebuild
            log.debug("setpoint not sent: %s", exc)
            free = True
        if not free:
            return False
        self._in_flight.hand(s.queue(self._send, s, v_east, v_north, time.monotonic()))
        return True

    async def send(self, s: Session, v_east: float, v_north: float) -> None:
        """Send one setpoint and wait until MAVSDK took it."""
        await asyncio.wrap_future(s.queue(self._send, s, v_east, v_north, time.monotonic()))

    def _send(self, s: Session, v_east: float, v_north: float, handed_at: float) -> None:
        if time.monotonic() - handed_at > self.stale_after_s:
            self.dropped += 1
            return
        send_setpoint(s, v_east, v_north)
        self.sent += 1


async def set_mode(s: Session, mode: str) -> None:
    """Switch the vehicle to ``mode`` with DO_SET_MODE in its autopilot's numbers; DriverError if it refuses."""
    from mavsdk.plugins.mavlink_direct import MavlinkMessage

    table = _ARDUPILOT_ROVER_MODES if s.autopilot == "ardupilot" else _PX4_MODES
    main_mode, sub_mode = table[mode]
    target = s.target_system
    command = {
        "target_system": target, "target_component": 1,
        "command": MAV_CMD_DO_SET_MODE, "confirmation": 0,
        "param1": MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, "param2": main_mode, "param3": sub_mode,
        "param4": 0, "param5": 0, "param6": 0, "param7": 0,
    }
    message = MavlinkMessage("COMMAND_LONG", 0, 0, target, 1, json.dumps(command))
    ack = await s.call(s.direct.send_command, message)
    result = json.loads(ack.fields_json or "{}").get("result")
    if result != 0:
        raise DriverError(f"the vehicle refused mode {mode} (MAV_RESULT {result})")
