"""The MAVLink frames the vehicle simulator speaks: a small, exact codec for a fixed message set.

Why not a MAVLink library on the vehicle side: MAVSDK's server side (the only vehicle-side
library among the runtime dependencies) writes the HEARTBEAT itself, always with
MAV_AUTOPILOT_GENERIC and without a system status, so a station cannot tell it is a PX4 rover
and decode its modes as PX4's. A vehicle needs only a few dozen messages, so the simulator
frames them itself; real ground stations (MAVSDK, pymavlink) on the other end check the framing
in the tests, and ``tests/mavlink/test_wire.py`` compares every message here byte for byte with
pymavlink's encoder.

Frames are MAVLink 2 on send (payload zero-truncated, unsigned). On receive both MAVLink 1 and 2
are understood, since a station may start in version 1 until it hears the vehicle; a signed
frame's signature is skipped, not checked (this simulator does not sign). Frames whose CRC does
not match, or whose id is not in the table below, are dropped and counted.

Each message is described by its fields in wire order (base fields sorted by type size as
the MAVLink generator orders them, then the extension fields) and its CRC_EXTRA, the checksum
seed the MAVLink generator derives from the base fields; both are part of the MAVLink standard.
"""

from __future__ import annotations

import binascii
import struct
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any

STX_V1 = 0xFE
STX_V2 = 0xFD
_V2_HEADER = struct.Struct("<BBBBBBBHB")  # stx, len, incompat, compat, seq, sysid, compid, msgid (24 bit)
_V1_HEADER = struct.Struct("<BBBBBB")  # stx, len, seq, sysid, compid, msgid
_IFLAG_SIGNED = 0x01
_SIGNATURE_LEN = 13


@dataclass(frozen=True)
class MessageSpec:
    """One message: id, CRC_EXTRA and its fields in wire order as (name, struct code, count)."""

    name: str
    msg_id: int
    crc_extra: int
    fields: tuple[tuple[str, str, int], ...]
    struct: struct.Struct = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        parts = []
        for _, code, count in self.fields:
            parts.append(f"{count}s" if code == "s" else code * count)
        object.__setattr__(self, "struct", struct.Struct("<" + "".join(parts)))


def _f(*spec: str) -> tuple[tuple[str, str, int], ...]:
    """Fields from 'name:code' or 'name:code*count' strings."""
    out = []
    for item in spec:
        name, code = item.split(":")
        count = 1
        if "*" in code:
            code, n = code.split("*")
            count = int(n)
        out.append((name, code, count))
    return tuple(out)


_SPECS = (
    MessageSpec("HEARTBEAT", 0, 50, _f("custom_mode:I", "type:B", "autopilot:B", "base_mode:B",
                                       "system_status:B", "mavlink_version:B")),
    MessageSpec("SYS_STATUS", 1, 124, _f(
        "onboard_control_sensors_present:I", "onboard_control_sensors_enabled:I",
        "onboard_control_sensors_health:I", "load:H", "voltage_battery:H", "current_battery:h",
        "drop_rate_comm:H", "errors_comm:H", "errors_count1:H", "errors_count2:H", "errors_count3:H",
        "errors_count4:H", "battery_remaining:b", "onboard_control_sensors_present_extended:I",
        "onboard_control_sensors_enabled_extended:I", "onboard_control_sensors_health_extended:I")),
    MessageSpec("PING", 4, 237, _f("time_usec:Q", "seq:I", "target_system:B", "target_component:B")),
    MessageSpec("SET_MODE", 11, 89, _f("custom_mode:I", "target_system:B", "base_mode:B")),
    MessageSpec("PARAM_REQUEST_READ", 20, 214, _f("param_index:h", "target_system:B",
                                                  "target_component:B", "param_id:s*16")),
    MessageSpec("PARAM_REQUEST_LIST", 21, 159, _f("target_system:B", "target_component:B")),
    MessageSpec("PARAM_VALUE", 22, 220, _f("param_value:f", "param_count:H", "param_index:H",
                                           "param_id:s*16", "param_type:B")),
    MessageSpec("PARAM_SET", 23, 168, _f("param_value:f", "target_system:B", "target_component:B",
                                         "param_id:s*16", "param_type:B")),
    MessageSpec("GPS_RAW_INT", 24, 24, _f(
        "time_usec:Q", "lat:i", "lon:i", "alt:i", "eph:H", "epv:H", "vel:H", "cog:H", "fix_type:B",
        "satellites_visible:B", "alt_ellipsoid:i", "h_acc:I", "v_acc:I", "vel_acc:I", "hdg_acc:I",
        "yaw:H")),
    MessageSpec("ATTITUDE", 30, 39, _f("time_boot_ms:I", "roll:f", "pitch:f", "yaw:f", "rollspeed:f",
                                       "pitchspeed:f", "yawspeed:f")),
    MessageSpec("LOCAL_POSITION_NED", 32, 185, _f("time_boot_ms:I", "x:f", "y:f", "z:f", "vx:f",
                                                  "vy:f", "vz:f")),
    MessageSpec("GLOBAL_POSITION_INT", 33, 104, _f("time_boot_ms:I", "lat:i", "lon:i", "alt:i",
                                                   "relative_alt:i", "vx:h", "vy:h", "vz:h", "hdg:H")),
    MessageSpec("MISSION_REQUEST_LIST", 43, 132, _f("target_system:B", "target_component:B",
                                                    "mission_type:B")),
    MessageSpec("MISSION_COUNT", 44, 221, _f("count:H", "target_system:B", "target_component:B",
                                             "mission_type:B")),
    MessageSpec("VFR_HUD", 74, 20, _f("airspeed:f", "groundspeed:f", "alt:f", "climb:f", "heading:h",
                                      "throttle:H")),
    MessageSpec("COMMAND_INT", 75, 158, _f(
        "param1:f", "param2:f", "param3:f", "param4:f", "x:i", "y:i", "z:f", "command:H",
        "target_system:B", "target_component:B", "frame:B", "current:B", "autocontinue:B")),
    MessageSpec("COMMAND_LONG", 76, 152, _f(
        "param1:f", "param2:f", "param3:f", "param4:f", "param5:f", "param6:f", "param7:f",
        "command:H", "target_system:B", "target_component:B", "confirmation:B")),
    MessageSpec("COMMAND_ACK", 77, 143, _f("command:H", "result:B", "progress:B", "result_param2:i",
                                           "target_system:B", "target_component:B")),
    MessageSpec("SET_POSITION_TARGET_LOCAL_NED", 84, 143, _f(
        "time_boot_ms:I", "x:f", "y:f", "z:f", "vx:f", "vy:f", "vz:f", "afx:f", "afy:f", "afz:f",
        "yaw:f", "yaw_rate:f", "type_mask:H", "target_system:B", "target_component:B",
        "coordinate_frame:B")),
    MessageSpec("TIMESYNC", 111, 34, _f("tc1:q", "ts1:q")),
    MessageSpec("BATTERY_STATUS", 147, 154, _f(
        "current_consumed:i", "energy_consumed:i", "temperature:h", "voltages:H*10",
        "current_battery:h", "id:B", "battery_function:B", "type:B", "battery_remaining:b",
        "time_remaining:i", "charge_state:B", "voltages_ext:H*4", "mode:B", "fault_bitmask:I")),
    MessageSpec("AUTOPILOT_VERSION", 148, 178, _f(
        "capabilities:Q", "uid:Q", "flight_sw_version:I", "middleware_sw_version:I",
        "os_sw_version:I", "board_version:I", "vendor_id:H", "product_id:H",
        "flight_custom_version:B*8", "middleware_custom_version:B*8", "os_custom_version:B*8",
        "uid2:B*18")),
    MessageSpec("HOME_POSITION", 242, 104, _f(
        "latitude:i", "longitude:i", "altitude:i", "x:f", "y:f", "z:f", "q:f*4", "approach_x:f",
        "approach_y:f", "approach_z:f", "time_usec:Q")),
    MessageSpec("EXTENDED_SYS_STATE", 245, 130, _f("vtol_state:B", "landed_state:B")),
)

BY_NAME: dict[str, MessageSpec] = {s.name: s for s in _SPECS}
BY_ID: dict[int, MessageSpec] = {s.msg_id: s for s in _SPECS}


# Each byte value with its bits in reverse order (bit 0 <-> bit 7).
_REVERSED = bytes(int(f"{b:08b}"[::-1], 2) for b in range(256))


def _reverse16(x: int) -> int:
    return (_REVERSED[x & 0xFF] << 8) | _REVERSED[x >> 8]


def crc16(data: bytes, crc: int = 0xFFFF) -> int:
    """CRC-16/MCRF4XX, the checksum of every MAVLink frame.

    That is CRC-CCITT (polynomial 0x1021) with every byte and the result bit-reversed, so it
    is computed by the C one ``binascii.crc_hqx`` over the bit-reversed bytes, from the
    bit-reversed start value: a simulator sending tens of frames a second spent about a
    tenth of its time in the bitwise Python loop of the MAVLink specification, which the tests
    hold this to."""
    return _reverse16(binascii.crc_hqx(data.translate(_REVERSED), _reverse16(crc)))


@dataclass
class Message:
    """A decoded frame: who sent it and its fields by name (char arrays as str, arrays as lists)."""

    name: str
    sysid: int
    compid: int
    fields: dict[str, Any]
    version: int = 2

    def __getitem__(self, key: str) -> Any:
        return self.fields[key]

    def get(self, key: str, default: Any = None) -> Any:
        return self.fields.get(key, default)


def pack_payload(spec: MessageSpec, values: Mapping[str, Any]) -> bytes:
    """The full (untruncated) payload; fields not given are zero."""
    flat: list[Any] = []
    for name, code, count in spec.fields:
        v = values.get(name)
        if code == "s":
            raw = v.encode("ascii", "replace") if isinstance(v, str) else bytes(v or b"")
            flat.append(raw[:count])
        elif count == 1:
            flat.append(_number(code, v))
        else:
            items = list(v or [])[:count]
            items += [0] * (count - len(items))
            flat.extend(_number(code, x) for x in items)
    return spec.struct.pack(*flat)


def _number(code: str, v: Any) -> int | float:
    if code in "fd":
        return float(v or 0.0)
    return int(v or 0)


def unpack_payload(spec: MessageSpec, payload: bytes) -> dict[str, Any]:
    """Fields of a payload; a short one (zero-truncated, or from an older sender) is zero-padded
    and a long one (extensions this table does not know) cut."""
    size = spec.struct.size
    raw = payload[:size] + bytes(max(0, size - len(payload)))
    flat = spec.struct.unpack(raw)
    out: dict[str, Any] = {}
    i = 0
    for name, code, count in spec.fields:
        if code == "s":
            out[name] = flat[i].split(b"\x00", 1)[0].decode("ascii", "replace")
            i += 1
        elif count == 1:
            out[name] = flat[i]
            i += 1
        else:
            out[name] = list(flat[i:i + count])
            i += count
    return out


def encode(name: str, values: Mapping[str, Any], *, seq: int, sysid: int, compid: int) -> bytes:
    """One MAVLink 2 frame (unsigned) carrying message ``name``."""
    spec = BY_NAME[name]
    payload = pack_payload(spec, values).rstrip(b"\x00") or b"\x00"
    header = _V2_HEADER.pack(STX_V2, len(payload), 0, 0, seq & 0xFF, sysid, compid,
                             spec.msg_id & 0xFFFF, spec.msg_id >> 16)
    crc = crc16(bytes((spec.crc_extra,)), crc16(header[1:] + payload))
    return header + payload + struct.pack("<H", crc)


@dataclass
class ParseStats:
    """What a receiver dropped, for its log and its tests."""

    bad_crc: int = 0
    unknown: int = 0
    garbage: int = 0


def parse(data: bytes, stats: ParseStats | None = None) -> Iterator[Message]:
    """The known, intact messages in one datagram (a datagram may carry several frames)."""
    stats = stats if stats is not None else ParseStats()
    i, n = 0, len(data)
    while i < n:
        stx = data[i]
        if stx == STX_V2 and i + _V2_HEADER.size <= n:
            _, length, iflags, _, _, sysid, compid, lo, hi = _V2_HEADER.unpack_from(data, i)
            msg_id = lo | (hi << 16)
            end = i + _V2_HEADER.size + length + 2
            sig = _SIGNATURE_LEN if iflags & _IFLAG_SIGNED else 0
            if end + sig > n:
                stats.garbage += 1
                i += 1
                continue
            header_and_payload = data[i + 1:end - 2]
            payload = data[i + _V2_HEADER.size:end - 2]
            version = 2
        elif stx == STX_V1 and i + _V1_HEADER.size <= n:
            _, length, _, sysid, compid, msg_id = _V1_HEADER.unpack_from(data, i)
            end = i + _V1_HEADER.size + length + 2
            sig = 0
            if end > n:
                stats.garbage += 1
                i += 1
                continue
            header_and_payload = data[i + 1:end - 2]
            payload = data[i + _V1_HEADER.size:end - 2]
            version = 1
        else:
            stats.garbage += 1
            i += 1
            continue
        spec = BY_ID.get(msg_id)
        if spec is None:
            stats.unknown += 1
            i = end + sig
            continue
        (crc,) = struct.unpack_from("<H", data, end - 2)
        if crc16(bytes((spec.crc_extra,)), crc16(header_and_payload)) != crc:
            # Not a frame after all (or a damaged one): resynchronise on the next byte.
            stats.bad_crc += 1
            i += 1
            continue
        i = end + sig
        yield Message(spec.name, sysid, compid, unpack_payload(spec, payload), version)
