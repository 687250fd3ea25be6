"""The vehicle simulator's MAVLink codec against pymavlink's, message by message."""

from __future__ import annotations

import pytest
from pymavlink.dialects.v10 import common as v1
from pymavlink.dialects.v20 import common as v2

from rover_agent import mavlink_wire as wire


def sample_values(spec: wire.MessageSpec) -> dict[str, object]:
    """Distinct non-zero values per field, so a swapped or mis-sized field shows."""
    out: dict[str, object] = {}
    for i, (name, code, count) in enumerate(spec.fields, start=1):
        if code == "s":
            out[name] = f"P{i}"
        elif code in "fd":
            out[name] = i + 0.25 if count == 1 else [i + 0.25 + k for k in range(count)]
        else:
            out[name] = i if count == 1 else [(i + k) % 120 for k in range(count)]
    return out


def pymavlink_args(cls: type, values: dict[str, object]) -> list[object]:
    return [v.encode() if isinstance(v, str) else v for v in (values[n] for n in cls.fieldnames)]


@pytest.mark.parametrize("spec", wire.BY_NAME.values(), ids=lambda s: s.name)
def test_every_message_is_framed_byte_for_byte_as_pymavlink_frames_it(spec: wire.MessageSpec) -> None:
    cls = v2.mavlink_map[spec.msg_id]
    assert cls.crc_extra == spec.crc_extra
    assert list(cls.ordered_fieldnames) == [f[0] for f in spec.fields]
    values = sample_values(spec)
    mav = v2.MAVLink(None, srcSystem=7, srcComponent=1)
    mav.seq = 42
    theirs = cls(*pymavlink_args(cls, values)).pack(mav)
    mine = wire.encode(spec.name, values, seq=42, sysid=7, compid=1)
    assert mine == theirs
    # And back: pymavlink reads ours, we read theirs.
    decoded = v2.MAVLink(None).decode(bytearray(mine))
    assert decoded.get_type() == spec.name
    (back,) = wire.parse(theirs)
    assert (back.name, back.sysid, back.compid) == (spec.name, 7, 1)
    for name, code, _ in spec.fields:
        if code in "fd":
            assert back[name] == pytest.approx(values[name])
        else:
            assert back[name] == values[name], name


def test_mavlink1_frames_from_a_station_that_has_not_switched_yet_are_understood() -> None:
    mav = v1.MAVLink(None, srcSystem=255, srcComponent=190)
    frame = v1.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(mav)
    (msg,) = wire.parse(bytes(frame))
    assert msg.version == 1 and msg.name == "COMMAND_LONG"
    assert (msg["command"], msg["param1"], msg.sysid) == (400, 1.0, 255)


def test_damaged_unknown_and_signed_frames() -> None:
    good = wire.encode("HEARTBEAT", {"type": 10, "autopilot": 12}, seq=0, sysid=1, compid=1)
    stats = wire.ParseStats()
    damaged = bytearray(good)
    damaged[-3] ^= 0xFF
    assert list(wire.parse(bytes(damaged), stats)) == [] and stats.bad_crc >= 1

    # An id outside the table is skipped whole; what follows it in the datagram still counts.
    mav = v2.MAVLink(None, srcSystem=9, srcComponent=1)
    other = v2.MAVLink_system_time_message(1, 2).pack(mav)
    stats = wire.ParseStats()
    msgs = list(wire.parse(bytes(b"\x00\x01" + other + good), stats))
    assert [m.name for m in msgs] == ["HEARTBEAT"] and stats.unknown == 1 and stats.garbage == 2

    # A signed frame: the 13 signature bytes are skipped, not taken for the next frame.
    signed = bytearray(good)
    signed[2] |= 0x01
    from rover_agent.mavlink_wire import crc16  # the CRC covers the flags, so recompute it
    body = bytes(signed[1:-2])
    crc = crc16(bytes((wire.BY_NAME["HEARTBEAT"].crc_extra,)), crc16(body))
    signed[-2:] = crc.to_bytes(2, "little")
    msgs = list(wire.parse(bytes(signed) + bytes(13) + good))
    assert [m.name for m in msgs] == ["HEARTBEAT", "HEARTBEAT"]


def test_zero_truncated_payloads_decode_to_zero_fields() -> None:
    frame = wire.encode("SET_POSITION_TARGET_LOCAL_NED", {"vx": 1.0}, seq=0, sysid=1, compid=1)
    assert frame[1] < wire.BY_NAME["SET_POSITION_TARGET_LOCAL_NED"].struct.size
    (msg,) = wire.parse(frame)
    assert msg["vx"] == 1.0 and msg["vy"] == 0.0 and msg["coordinate_frame"] == 0


def crc16_bitwise(data: bytes, crc: int = 0xFFFF) -> int:
    """CRC-16/MCRF4XX as the MAVLink specification writes it, bit by bit."""
    for b in data:
        tmp = (b ^ crc) & 0xFF
        tmp = (tmp ^ (tmp << 4)) & 0xFF
        crc = ((crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF
    return crc


def test_the_checksum_is_the_specifications_for_every_length_and_start() -> None:
    import random

    rng = random.Random(3)
    assert wire.crc16(b"123456789") == crc16_bitwise(b"123456789") == 0x6F91  # CRC-16/MCRF4XX check value
    assert wire.crc16(b"") == 0xFFFF
    for n in list(range(0, 40)) + [255, 280]:
        data = bytes(rng.randrange(256) for _ in range(n))
        start = rng.randrange(1 << 16)
        assert wire.crc16(data) == crc16_bitwise(data)
        assert wire.crc16(data, start) == crc16_bitwise(data, start)
        # Chained as a frame's checksum is (header and payload, then the message's extra byte).
        assert wire.crc16(bytes((n & 0xFF,)), wire.crc16(data)) == crc16_bitwise(bytes((n & 0xFF,)), crc16_bitwise(data))
