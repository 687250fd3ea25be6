"""What the simulated rover says: the fields of each telemetry message as the vehicle is now.

``message(name, now)`` builds one message by name (``_msg_<name>``), for the links' streams at
PX4's rates and for a station's request; ``params`` is the read-only parameter set.
"""

from __future__ import annotations

import math
import time
from typing import Any

from rover_agent.vehicle_sim.behaviour import RoverBehaviour
from rover_agent.vehicle_sim.px4 import (
    MAV_AUTOPILOT_PX4,
    MAV_LANDED_STATE_IN_AIR,
    MAV_LANDED_STATE_ON_GROUND,
    MAV_MODE_FLAG_AUTO_GUIDED_STABILIZE,
    MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
    MAV_MODE_FLAG_SAFETY_ARMED,
    MAV_PARAM_TYPE_INT32,
    MAV_PARAM_TYPE_REAL32,
    MAV_STATE_ACTIVE,
    MAV_STATE_CRITICAL,
    MAV_STATE_STANDBY,
    MAV_TYPE_GROUND_ROVER,
    px4_custom_mode,
)

# Sensors reported present, enabled and healthy: gyro, accel, mag, GPS, AHRS, battery, pre-arm.
_SENSORS = 1 | 2 | 4 | 32 | 0x200000 | 0x2000000 | 0x10000000
_MOTOR_OUTPUTS = 0x8000
# MAVLink 2, COMMAND_INT, local-NED setpoints, float parameters sent bytewise (as PX4 does).
_CAPABILITIES = 8192 | 8 | 128 | 2 | 16


class Px4Telemetry(RoverBehaviour):
    """The rover's telemetry, as a PX4 ground rover sends it."""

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
