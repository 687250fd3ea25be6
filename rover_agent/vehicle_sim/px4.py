"""The MAVLink and PX4 numbers the simulated rover speaks: its component, enum values, PX4's modes.

PX4 encodes a flight mode as (main mode, sub mode) in the heartbeat's custom mode, main mode in
bits 16-23 and sub mode in bits 24-31; ``px4_custom_mode`` and ``px4_mode_name`` go both ways
for the three modes the simulator has.
"""

from __future__ import annotations

COMPONENT_ID = 1  # MAV_COMP_ID_AUTOPILOT1
OFFBOARD_LOSS_S = 0.5  # PX4's COM_OF_LOSS_T: no setpoint for this long and offboard fails safe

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
