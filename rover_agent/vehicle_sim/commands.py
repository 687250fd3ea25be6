"""What the simulated rover hears: commands, setpoints, mode, parameter and mission requests, pings.

``on_message`` is the links' callback for every message that arrives. Each command is answered
with COMMAND_ACK; the vehicle's decision itself is the rules' (``behaviour``).
"""

from __future__ import annotations

import struct
import time

from rover_agent.mavlink_wire import BY_ID, Message
from rover_agent.vehicle_link import Link
from rover_agent.vehicle_sim.px4 import (
    COMPONENT_ID,
    MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
    MAV_PARAM_TYPE_INT32,
    MAV_RESULT_ACCEPTED,
    MAV_RESULT_DENIED,
    MAV_RESULT_UNSUPPORTED,
    px4_mode_name,
)
from rover_agent.vehicle_sim.telemetry import Px4Telemetry

_CMD_DO_SET_MODE, _CMD_RTL, _CMD_ARM = 176, 20, 400
_CMD_GET_HOME, _CMD_SET_INTERVAL, _CMD_REQUEST_MESSAGE, _CMD_CAPABILITIES = 410, 511, 512, 520


class Px4Commands(Px4Telemetry):
    """The rover's answers to what a station sends."""

    def _for_us(self, msg: Message) -> bool:
        return int(msg.get("target_system", 0)) in (0, self.system_id) and \
            int(msg.get("target_component", 0)) in (0, COMPONENT_ID)

    def on_message(self, msg: Message, link: Link) -> None:
        now = time.monotonic()
        self.advance(now)  # what came before this message happened under the old command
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
