"""Wire format: round trips, size limits, every rejection reason, the replay guard."""

from __future__ import annotations

import dataclasses
import hashlib
import math
import random
import struct

import numpy as np
import pytest

from rover_agent.comms.fields import COEF_STEPS
from rover_agent.comms.wire import (
    MAX_DATAGRAM,
    Codec,
    CommandAction,
    CommandMsg,
    DetectionMsg,
    MarkerAction,
    MarkerInfo,
    MarkerMsg,
    ObstaclePolygon,
    ObstaclesMsg,
    Reason,
    Rejected,
    ReplayGuard,
    StateMsg,
    TargetMsg,
    Version,
    WireError,
    decode,
    encode,
    parse_key,
)
from rover_agent.vocabulary import MAX_K

KEY = bytes(range(32))
OTHER_KEY = bytes(range(1, 33))
LONG_ID = "rover-" + "x" * 58  # 64 characters, the longest id the daemon allows


def realistic_markers(n: int = 10) -> tuple[MarkerInfo, ...]:
    return tuple(
        MarkerInfo(id=f"rover-{i % 7:02d}-{100 + i}", kind="ee" if i % 3 else "dd", x=12.5 * i, y=7.25 * i, weight=1.0 + i)
        for i in range(n)
    )


def samples(sender: str = "r1", team: str = "alpha", K: int = 10) -> list:
    v = Version(7, "r9")
    return [
        StateMsg(sender=sender, team=team, boot_id=2**64 - 1, seq=1, role="dd-blocker", send_time=1234.5, x=1.5, y=-2.25,
                 lat=40.4406, lon=-79.9959, vx=0.5, vy=-0.25, battery=0.75, mode="stop", target_version=v,
                 command_version=Version(3, "r2"), markers_digest=2**32 - 1, detections_digest=7, coverage_s=60.0, K=K,
                 ck=tuple(float(i) / 8 for i in range(K * K))),
        StateMsg(sender=sender, team=team, boot_id=1, seq=2),  # a rover that has nothing yet
        TargetMsg(sender=sender, team=team, boot_id=3, seq=3, version=v, K=K, lengths=(450.0, 225.0),
                  phik=tuple(1.0 / (1 + i) for i in range(K * K)), markers=realistic_markers()),
        TargetMsg(sender=sender, team=team, boot_id=3, seq=4, version=Version(8, "r1"), K=K, lengths=(10.0, 10.0),
                  cleared=True),
        MarkerMsg(sender=sender, team=team, boot_id=3, seq=5, version=v, action=MarkerAction.ADD, id="egg-1", kind="ee",
                  x=3.0, y=4.0, weight=2.0),
        MarkerMsg(sender=sender, team=team, boot_id=3, seq=6, version=v, action=MarkerAction.REMOVE, id="egg-1", kind="dd"),
        DetectionMsg(sender=sender, team=team, boot_id=3, seq=7, version=v, tag_id=2**32 - 1, kind="dd", x=1.0, y=2.0,
                     lat=-33.9, lon=151.2, detector="r5"),
        CommandMsg(sender=sender, team=team, boot_id=3, seq=8, version=v, action=CommandAction.STOP),
        CommandMsg(sender=sender, team=team, boot_id=3, seq=9, version=v, action=CommandAction.RESUME),
        CommandMsg(sender=sender, team=team, boot_id=3, seq=10, version=v, action=CommandAction.RECALL),
        ObstaclesMsg(sender=sender, team=team, boot_id=3, seq=11, version=v, lengths=(200.0, 120.0),
                     polygons=realistic_obstacles(3)),
        ObstaclesMsg(sender=sender, team=team, boot_id=3, seq=12, version=Version(9, "r1"), lengths=(200.0, 120.0)),
        StateMsg(sender=sender, team=team, boot_id=3, seq=13, obstacles_version=Version(4, "r3")),
    ]


def realistic_obstacles(n: int) -> tuple[ObstaclePolygon, ...]:
    """Rectangular buildings with ids as the API makes them."""
    return tuple(
        ObstaclePolygon(id=f"rover-{i % 7:02d}-o{i:08x}", points=((5.0 * i, 2.0), (5.0 * i + 3.5, 2.0),
                                                                    (5.0 * i + 3.5, 9.25), (5.0 * i, 9.25)))
        for i in range(n)
    )


def approx_equal(a: object, b: object) -> bool:
    """Equality with float32 rounding of the fields that travel as float32, and coefficients
    within the half step of their 16-bit encoding (plus the scale's float32 rounding)."""
    if type(a) is not type(b):
        return False
    for name in a.__dataclass_fields__:  # type: ignore[attr-defined]
        x, y = getattr(a, name), getattr(b, name)
        if name in ("ck", "phik"):
            step = max(map(abs, x), default=0.0) / COEF_STEPS
            if len(x) != len(y) or not all(abs(p - q) <= 0.5 * step + 1e-7 * abs(p) for p, q in zip(x, y, strict=True)):
                return False
        elif isinstance(x, float):
            if not math.isclose(x, y, rel_tol=1e-6, abs_tol=1e-6):
                return False
        elif isinstance(x, tuple) and x and isinstance(x[0], float):
            if len(x) != len(y) or not all(math.isclose(p, q, rel_tol=1e-6, abs_tol=1e-6) for p, q in zip(x, y, strict=True)):
                return False
        elif isinstance(x, tuple) and x and isinstance(x[0], tuple):
            flat_x = [c for p in x for c in p]
            flat_y = [c for p in y for c in p]
            if len(flat_x) != len(flat_y) or not all(math.isclose(p, q, rel_tol=1e-6, abs_tol=1e-5)
                                                     for p, q in zip(flat_x, flat_y, strict=True)):
                return False
        elif isinstance(x, tuple) and x and isinstance(x[0], (MarkerInfo, ObstaclePolygon)):
            if len(x) != len(y) or not all(approx_equal(p, q) for p, q in zip(x, y, strict=True)):
                return False
        elif x != y:
            return False
    return True


@pytest.mark.parametrize("key", [KEY, None], ids=["sealed", "plain"])
@pytest.mark.parametrize("index", range(len(samples())))
def test_round_trip_every_kind(key: bytes | None, index: int) -> None:
    msg = samples()[index]
    data = encode(msg, key)
    assert len(data) <= MAX_DATAGRAM
    back = decode(data, key)
    assert approx_equal(back, msg), (back, msg)


@pytest.mark.parametrize("K", [10, MAX_K])
def test_sizes_with_the_longest_ids_and_realistic_markers(K: int) -> None:
    sizes = {}
    for msg in samples(sender=LONG_ID, team="t" * 64, K=K):
        data = Codec(KEY).encode(msg)
        sizes[type(msg).__name__] = max(sizes.get(type(msg).__name__, 0), len(data))
        assert len(data) <= MAX_DATAGRAM
    assert sizes["StateMsg"] < 400 + 2 * K * K  # c_k is 4 + 2 K^2 bytes of it
    assert sizes["TargetMsg"] <= MAX_DATAGRAM


def test_the_largest_state_fits_a_datagram() -> None:
    """The rovers' K = 16 beside every name and version origin at its longest: a STATE never
    outgrows a datagram, whatever the swarm's ids."""
    longest = Version(2**64 - 1, LONG_ID)
    msg = StateMsg(sender=LONG_ID, team="t" * 64, boot_id=2**64 - 1, seq=2**64 - 1, role="r" * 16, mode="m" * 16,
                   target_version=longest, command_version=longest, obstacles_version=longest, K=MAX_K,
                   ck=tuple(math.sin(i) for i in range(MAX_K * MAX_K)))
    data = Codec(KEY).encode(msg)
    print(f"largest STATE: {len(data)} bytes")
    assert len(data) <= MAX_DATAGRAM and approx_equal(Codec(KEY).decode(data), msg)


def test_target_too_big_fails_clearly_at_encode() -> None:
    msg = TargetMsg(sender="r1", team="a", version=Version(1, "r1"), K=10, lengths=(1.0, 1.0),
                    phik=(0.0,) * 100, markers=realistic_markers(40))
    with pytest.raises(WireError, match=r"needs \d+ bytes > 1200 .*40 markers"):
        encode(msg, KEY)
    # How many realistic markers still fit beside K = 16 coefficients: a field's worth (the
    # rest travel as MARKER messages).
    fits = max(n for n in range(0, 60) if _fits(n))
    assert fits >= 15


def _fits(n: int) -> bool:
    msg = TargetMsg(sender="r1", team="alpha", version=Version(1, "r1"), K=MAX_K, lengths=(1.0, 1.0),
                    phik=(0.0,) * MAX_K**2, markers=realistic_markers(n))
    try:
        encode(msg, KEY)
    except WireError:
        return False
    return True


@pytest.mark.parametrize("bad", [
    StateMsg(sender="bad id", team="a"),
    StateMsg(sender="r1", team=""),
    StateMsg(sender="r1", team="a", x=math.nan),
    StateMsg(sender="r1", team="a", x=1e39),  # not a float32
    StateMsg(sender="r1", team="a", K=3, ck=(1.0,)),
    StateMsg(sender="r1", team="a", K=17, ck=(1.0,) * 289),
    StateMsg(sender="r1", team="a", role="r" * 17),
    StateMsg(sender="r1", team="a", seq=2**64),
    DetectionMsg(sender="r1", team="a", version=Version(1, "r1"), tag_id=2**32, kind="ee", x=0, y=0),
    MarkerMsg(sender="r1", team="a", version=Version(1, "r1"), action=MarkerAction.ADD, id="m", kind="xx"),  # type: ignore[arg-type]
])
def test_encode_refuses_invalid_messages(bad: object) -> None:
    with pytest.raises(WireError):
        encode(bad, KEY)  # type: ignore[arg-type]


def _reason(data: bytes, key: bytes | None = KEY, **kw: object) -> str:
    with pytest.raises(Rejected) as info:
        decode(data, key, **kw)  # type: ignore[arg-type]
    return info.value.reason.value


def test_each_rejection_reason() -> None:
    state = samples()[0]
    good = encode(state, KEY)
    plain = encode(state, None)
    assert _reason(b"") == "truncated"
    assert _reason(b"X") == "bad_magic"
    assert _reason(b"XX" + good[2:]) == "bad_magic"
    assert _reason(good[:10]) == "truncated"
    assert _reason(good[:2] + b"\x09" + good[3:]) == "bad_version"
    assert _reason(good[:4] + b"\x05" + good[5:]) == "auth_failed"  # kind is authenticated
    assert _reason(good[:4] + b"\x63" + good[5:]) == "bad_kind"
    assert _reason(good[:6] + bytes([good[6] ^ 1]) + good[7:]) == "auth_failed"  # boot id too
    assert good[21:27] == b"\x05alpha"
    assert _reason(good[:22] + b"b" + good[23:]) == "auth_failed"  # and the team
    assert _reason(good[:3] + b"\x80" + good[4:]) == "bad_field"  # unknown flag bit
    assert _reason(good + b"\x00" * (MAX_DATAGRAM + 1 - len(good))) == "oversize"
    assert _reason(good[:-1] + bytes([good[-1] ^ 1])) == "auth_failed"
    assert _reason(good, OTHER_KEY) == "auth_failed"
    assert _reason(plain, KEY) == "unsealed"
    assert _reason(good, None) == "no_key"
    assert _reason(plain[:-1] + bytes([plain[-1] ^ 1]), None) == "bad_checksum"
    assert _reason(good, KEY, team="beta") == "wrong_team"
    # A header length byte pointing past the end.
    cut = bytearray(plain)
    cut[21] = 200
    assert _reason(bytes(cut), None) in {"truncated", "bad_field"}


def test_decoder_validates_fields_even_under_a_valid_seal() -> None:
    """An authentic but buggy (or key-holding but hostile) sender cannot push garbage through."""
    codec = Codec(KEY)
    from rover_agent.comms import wire

    def sealed(kind: wire.Kind, body: bytes) -> bytes:
        msg = StateMsg(sender="r1", team="a", boot_id=1, seq=1)
        head = bytearray(wire._header(msg, wire.FLAG_SEALED))
        head[4] = int(kind)
        nonce = b"\x01" * 12
        return bytes(head) + nonce + codec._cipher.encrypt(nonce, body, bytes(head))  # type: ignore[union-attr]

    valid_cmd = wire.encode_body(samples()[7])
    assert isinstance(codec.decode(sealed(wire.Kind.COMMAND, valid_cmd)), CommandMsg)
    assert _codec_reason(codec, sealed(wire.Kind.COMMAND, valid_cmd + b"\x00")) == "trailing_bytes"
    assert _codec_reason(codec, sealed(wire.Kind.COMMAND, valid_cmd[:-1] + b"\x09")) == "bad_field"
    assert _codec_reason(codec, sealed(wire.Kind.COMMAND, b"\x00" * 8 + b"\x00" + b"\x03")) == "bad_field"  # version 0
    nan_state = bytearray(wire.encode_body(samples()[0]))
    role_len = nan_state[0]
    struct.pack_into(">d", nan_state, 1 + role_len, math.inf)  # send_time
    assert _codec_reason(codec, sealed(wire.Kind.STATE, bytes(nan_state))) == "bad_field"
    bad_name = bytearray(valid_cmd)
    bad_name[9] = 0xFF  # first byte of the origin id: not in the charset
    assert _codec_reason(codec, sealed(wire.Kind.COMMAND, bytes(bad_name))) == "bad_field"


def _codec_reason(codec: Codec, data: bytes) -> str:
    with pytest.raises(Rejected) as info:
        codec.decode(data)
    return info.value.reason.value


def test_nonces_differ_and_ciphertext_hides_the_body() -> None:
    msg = samples()[7]
    a, b = encode(msg, KEY), encode(msg, KEY)
    assert a != b  # fresh random nonce each time
    assert wire_body_visible(encode(msg, None), msg) and not wire_body_visible(a, msg)


def wire_body_visible(data: bytes, msg: CommandMsg) -> bool:
    """Whether the message's body, as an unsealed datagram carries it after the sender's name,
    appears in ``data``. The whole body (a dozen bytes and more), not one field: a two-byte name
    such as the origin "r9" turns up in random ciphertext about once in a thousand datagrams."""
    plain = encode(msg, None)
    sender = msg.sender.encode()
    body = plain[plain.index(sender) + len(sender):]
    assert len(body) >= 12
    return body in data


def test_parse_key() -> None:
    assert parse_key("00" * 32) == bytes(32)
    assert parse_key(None) is None
    for bad in ("00" * 31, "zz" * 32, "00" * 33):
        with pytest.raises(WireError):
            parse_key(bad)


def test_version_and_command_order() -> None:
    assert Version(2, "a") > Version(1, "z") > Version(1, "b")
    stop = CommandMsg(sender="a", team="t", version=Version(5, "a"), action=CommandAction.STOP)
    resume_same = CommandMsg(sender="z", team="t", version=Version(5, "z"), action=CommandAction.RESUME)
    resume_after = CommandMsg(sender="a", team="t", version=Version(6, "a"), action=CommandAction.RESUME)
    assert stop.order > resume_same.order  # concurrent: STOP wins whatever the ids
    assert resume_after.order > stop.order  # a RESUME that saw the STOP wins


# ----------------------------------------------------------------------------- replay guard


def test_replay_guard_window_reordering_and_duplicates() -> None:
    g = ReplayGuard(window=64)
    for s in (5, 3, 4, 1, 2, 10, 7):
        g.accept("r1", 1, s, now=0.0)
    for s in (5, 3, 10, 7, 1):
        with pytest.raises(Rejected) as info:
            g.accept("r1", 1, s, now=0.0)
        assert info.value.reason is Reason.REPLAY
    g.accept("r1", 1, 6, now=0.0)  # reordered, inside the window: passes once
    g.accept("r1", 1, 200, now=0.0)
    with pytest.raises(Rejected):
        g.accept("r1", 1, 200 - 64, now=0.0)  # fell out of the window
    g.accept("r1", 1, 200 - 63, now=0.0)
    g.accept("r2", 1, 5, now=0.0)  # senders are independent


def test_replay_guard_boot_ids() -> None:
    g = ReplayGuard(reboot_quiet_s=2.0)
    g.accept("r1", 111, 500, now=0.0)
    with pytest.raises(Rejected) as info:
        g.accept("r1", 222, 1, now=1.0)  # second boot while the first still talks
    assert info.value.reason is Reason.BOOT_CONFLICT
    g.accept("r1", 222, 1, now=3.0)  # after a silence: a restart, sequence starts again
    g.accept("r1", 222, 2, now=3.1)
    with pytest.raises(Rejected) as info:
        g.accept("r1", 111, 501, now=100.0)  # the old run, replayed later: never again
    assert info.value.reason is Reason.STALE_BOOT
    assert g.current_boot("r1") == 222


def test_replay_guard_memory_is_bounded() -> None:
    g = ReplayGuard(max_senders=100)
    for i in range(1000):
        g.accept(f"r{i}", 1, 1, now=float(i))
    assert len(g._senders) <= 100


def test_encode_refuses_non_ascii_and_wrong_types_with_wire_error() -> None:
    for bad in (StateMsg(sender="rövér", team="a"), StateMsg(sender="r1", team="a", K=1, ck=(None,))):  # type: ignore[arg-type]
        with pytest.raises(WireError):
            encode(bad, KEY)


# ----------------------------------------------------------------------------- obstacle sets


def test_obstacle_set_that_does_not_fit_fails_clearly_at_encode() -> None:
    msg = ObstaclesMsg(sender="r1", team="a", version=Version(1, "r1"), lengths=(200.0, 120.0),
                       polygons=realistic_obstacles(40))
    with pytest.raises(WireError, match=r"needs \d+ bytes > 1200 \(40 obstacles, 160 vertices"):
        encode(msg, KEY)
    # With the longest rover ids and team names, a field's worth of rectangular buildings fits.
    fits = max(n for n in range(0, 60) if _obstacles_fit(n))
    assert fits >= 16


def _obstacles_fit(n: int) -> bool:
    msg = ObstaclesMsg(sender=LONG_ID, team="t" * 64, version=Version(2**63, LONG_ID), lengths=(200.0, 120.0),
                       polygons=realistic_obstacles(n))
    try:
        Codec(KEY).encode(msg)
    except WireError:
        return False
    return True


@pytest.mark.parametrize("bad", [
    ObstaclesMsg(sender="r1", team="a", version=Version(), lengths=(1.0, 1.0)),
    ObstaclesMsg(sender="r1", team="a", version=Version(1, "r1"), lengths=(1.0, 1.0),
                 polygons=(ObstaclePolygon(id="two", points=((0.0, 0.0), (1.0, 1.0))),)),
    ObstaclesMsg(sender="r1", team="a", version=Version(1, "r1"), lengths=(1.0, 1.0),
                 polygons=(ObstaclePolygon(id="nan", points=((0.0, 0.0), (1.0, math.nan), (1.0, 0.0))),)),
    ObstaclesMsg(sender="r1", team="a", version=Version(1, "r1"), lengths=(1.0, 1.0),
                 polygons=(ObstaclePolygon(id="bad id", points=((0.0, 0.0), (1.0, 1.0), (1.0, 0.0))),)),
    ObstaclesMsg(sender="r1", team="a", version=Version(1, "r1"), lengths=(1.0, 1.0),
                 polygons=(ObstaclePolygon(id="x" * 33, points=((0.0, 0.0), (1.0, 1.0), (1.0, 0.0))),)),
])
def test_encode_refuses_invalid_obstacle_sets(bad: ObstaclesMsg) -> None:
    with pytest.raises(WireError):
        encode(bad, KEY)


def _plain_packet(msg: ObstaclesMsg, body: bytes) -> bytes:
    from rover_agent.comms import wire

    data = wire._header(msg, 0) + body
    return data + struct.pack(">I", __import__("zlib").crc32(data))


def test_mangled_obstacle_bodies_are_rejected_or_decode_to_a_sane_set() -> None:
    """Structure-aware fuzzing: the body is mangled *before* the checksum is computed, so the
    parser itself meets the garbage. Every outcome is one Rejected or a set whose every
    polygon has 3-64 finite vertices and a unique id."""
    from rover_agent.comms import wire

    rng = random.Random(9)
    base = samples()[10]
    assert isinstance(base, ObstaclesMsg)
    body = wire.encode_body(base)
    codec = Codec(None)
    outcomes: dict[str, int] = {}
    for _ in range(5000):
        b = bytearray(body)
        op = rng.randrange(4)
        if op == 0:
            for _ in range(rng.randint(1, 6)):
                b[rng.randrange(len(b))] = rng.choice((0, 1, 2, 3, 64, 65, 0x7F, 0x80, 0xFF, rng.randrange(256)))
        elif op == 1:
            del b[rng.randrange(len(b)):]
        elif op == 2:
            i = rng.randrange(len(b) + 1)
            b[i:i] = rng.randbytes(rng.randint(1, 24))
        else:
            b += rng.randbytes(rng.randint(1, 64))
        try:
            msg = codec.decode(_plain_packet(base, bytes(b)))
        except Rejected as rej:
            assert rej.reason is not Reason.INTERNAL, rej
            outcomes[rej.reason.value] = outcomes.get(rej.reason.value, 0) + 1
            continue
        assert isinstance(msg, ObstaclesMsg)
        assert msg.version.counter > 0
        assert len({p.id for p in msg.polygons}) == len(msg.polygons)
        for poly in msg.polygons:
            assert 3 <= len(poly.points) <= 64
            assert all(math.isfinite(c) for p in poly.points for c in p)
        outcomes["decoded"] = outcomes.get("decoded", 0) + 1
    assert outcomes.get("truncated", 0) > 0 and outcomes.get("bad_field", 0) > 0


def test_obstacle_set_under_a_wrong_key_or_flipped_bit_is_refused() -> None:
    msg = samples()[10]
    data = bytearray(Codec(KEY).encode(msg))
    with pytest.raises(Rejected) as wrong:
        Codec(OTHER_KEY).decode(bytes(data))
    assert wrong.value.reason is Reason.AUTH_FAILED
    data[-20] ^= 0x01
    with pytest.raises(Rejected) as flipped:
        Codec(KEY).decode(bytes(data))
    assert flipped.value.reason is Reason.AUTH_FAILED


def test_a_detection_of_any_kind_round_trips_with_its_marker_kind() -> None:
    codec = Codec(bytes(32))
    for kind, marker in (("ied", None), ("hvt", "ee"), ("dd", "dd")):
        msg = DetectionMsg(sender="r1", team="a", version=Version(2, "r1"), tag_id=9, kind=kind, x=1.0, y=2.0,
                           marker_kind=marker)  # type: ignore[arg-type]
        back = codec.decode(codec.encode(msg))
        assert isinstance(back, DetectionMsg)
        assert (back.kind, back.marker_kind) == (kind, marker)
    with pytest.raises(WireError):
        codec.encode(DetectionMsg(sender="r1", team="a", version=Version(2, "r1"), tag_id=9, kind="x" * 33, x=1.0,
                                  y=2.0))


def test_the_fast_state_reader_accepts_only_what_the_reference_reader_accepts() -> None:
    """STATE bodies take a faster path; mangled ones (bit flips, cut or grown bodies, bytes
    set to edge values, non-finite floats) must come out of it either as the very message the
    reference reader makes, or as None for the reference reader to refuse by reason."""
    from rover_agent.comms import wire

    rng = random.Random(17)
    states = [m for m in samples() if isinstance(m, StateMsg)]
    states.append(dataclasses.replace(states[0], K=16, ck=tuple(rng.uniform(-1e6, 1e6) for _ in range(256))))
    nan, inf = struct.pack(">f", float("nan")), struct.pack(">f", float("inf"))
    agreed = fast_none = 0
    for i in range(20_000):
        body = bytearray(wire.encode_body(states[i % len(states)]))
        for _ in range(rng.randint(1, 3)):
            op = rng.randrange(5)
            at = rng.randrange(len(body) + 1)
            if op == 0 and at < len(body):
                body[at] ^= 1 << rng.randrange(8)
            elif op == 1 and at < len(body):
                body[at] = rng.choice((0, 1, 16, 17, 64, 65, 0x7F, 0x80, 0xFF))
            elif op == 2:
                del body[at:]
            elif op == 3:
                body[at:at] = rng.randbytes(rng.randint(1, 9))
            else:
                body[at:at + 4] = rng.choice((nan, inf))
        data = bytes(body)
        try:
            ref: object = wire.decode_body(wire.Kind.STATE, wire.Reader(data), "r1", "alpha", 1, 2)
        except Rejected:
            ref = None
        fast = wire.state_fast(data, "r1", "alpha", 1, 2)
        if fast is None:
            fast_none += 1
            assert ref is None, "the fast path refused a valid STATE"
        else:
            assert fast == ref
            agreed += 1
    # Both outcomes are exercised; the fast path never takes a body the reference refuses.
    assert agreed > 1_000 and fast_none > 1_000
    for m in states:
        assert approx_equal(wire.state_fast(wire.encode_body(m), m.sender, m.team, m.boot_id, m.seq), m)


def test_a_state_datagram_is_byte_for_byte_the_protocols() -> None:
    """The bytes of a STATE, fixed here, must not move: a rover of this version must be
    understood by every other (a checksummed datagram is deterministic; its SHA-256 stands
    for the 341 bytes). The coefficients may come as any numbers; they travel as a float32
    scale (their largest magnitude) and a signed 16-bit count of scale / 32767 steps each."""
    ck = tuple(np.linspace(-0.5, 0.75, 100).tolist())
    m = StateMsg(sender="r7", team="blue", boot_id=0x0123456789ABCDEF, seq=42, role="blocker", send_time=1234.5,
                 x=12.25, y=-3.5, lat=47.001, lon=8.002, vx=0.5, vy=-0.25, battery=0.75, mode="drive",
                 target_version=Version(3, "r2"), command_version=Version(1, "op"), markers_digest=0xDEADBEEF,
                 detections_digest=7, coverage_s=61.5, K=10, ck=ck, obstacles_version=Version(2, "r1"))
    data = encode(m, None)
    assert len(data) == 341
    assert hashlib.sha256(data).hexdigest() == "a9cc6420a9ab72ca1ab7136e95cd9b64bcffec7f3d40ce34e31a6c07fb615efc"
    small = StateMsg(sender="r7", team="blue", K=2, ck=(np.float64(0.1), np.float32(-2.5), 3, 1e-3))  # type: ignore[arg-type]
    assert encode(small, None).hex() == (
        "52410400010000000000000000000000000000000004626c75650272370764656661756c74000000000000000000000000000000"
        "00000000000000000000000000000000000000000000000000bf8000000372756e00000000000000000000000000000000000000"
        "0000000000000000000000024040000004449556"  # K = 2, scale 3.0, steps 1092, -27306, 32767, 11
        "7fff000b0000000000000000003cf59dd2")


@pytest.mark.parametrize("bad, error", [(math.inf, WireError), (math.nan, WireError), ("x", WireError), (None, WireError)])
def test_a_coefficient_that_is_no_finite_number_is_refused_when_sending(bad: object, error: type) -> None:
    """The first faulty coefficient is named, whatever follows it."""
    ck = [0.1, bad, -math.inf, 0.2]
    with pytest.raises(error, match="inf|nan|could not convert|must be a real number|float"):
        encode(StateMsg(sender="r7", team="blue", K=2, ck=tuple(ck)), None)  # type: ignore[arg-type]
    if isinstance(bad, float):
        with pytest.raises(WireError, match=repr(bad)):
            encode(StateMsg(sender="r7", team="blue", K=2, ck=tuple(ck)), None)  # type: ignore[arg-type]


def test_coefficient_edge_cases_are_refused_alike_and_never_sent() -> None:
    """A step of -32768 (beyond the scale, which no encoder writes) is refused by the reference
    reader and the fast STATE path alike; a coefficient every receiver would refuse (above 1e6)
    is refused when sending; coefficients too small for a float32 scale travel as zeros."""
    from rover_agent.comms import wire
    from rover_agent.comms.fields import Reader
    from rover_agent.comms.messages import Kind

    msg = StateMsg(sender="r7", team="blue", K=2, ck=(0.5, -0.25, 0.125, 1.0))
    body = wire.encode_body(msg)
    steps_at = len(body) - 2 * 4 - 9  # the four steps, then the obstacles version (counter, empty origin)
    assert struct.unpack_from(">4h", body, steps_at) == (16384, -8192, 4096, 32767)
    beyond = body[:steps_at] + struct.pack(">h", -32768) + body[steps_at + 2:]
    assert wire.state_fast(beyond, "r7", "blue", 0, 0) is None
    with pytest.raises(Rejected, match="step beyond the scale"):
        wire.decode_body(Kind.STATE, Reader(beyond), "r7", "blue", 0, 0)
    with pytest.raises(WireError, match="above 1e"):
        encode(StateMsg(sender="r7", team="blue", K=2, ck=(0.0, 2e6, 0.0, 0.0)), None)
    tiny = StateMsg(sender="r7", team="blue", K=2, ck=(1e-40, -3e-41, 0.0, 1e-39))
    back = decode(encode(tiny, None), None)
    assert isinstance(back, StateMsg) and back.ck == (0.0, 0.0, 0.0, 0.0)
    assert encode(back, None) == encode(dataclasses.replace(tiny, ck=(0.0,) * 4), None)


def test_coefficients_read_off_the_wire_carry_their_array() -> None:
    """Each coefficient is its step times scale / 32767, exactly; the message holds them as a
    read-only array (what a receiver fuses) that equals and hashes as the plain tuple of the same
    floats, from the reference reader and the fast STATE path alike, and a step of -32768 (beyond
    the scale) is refused by both wherever it lies, never where its bytes straddle two steps."""
    from rover_agent.comms import wire
    from rover_agent.comms.coefficients import Coefficients, coefficient_array
    from rover_agent.comms.fields import Reader
    from rover_agent.comms.messages import Kind

    rng = np.random.default_rng(3)
    msg = StateMsg(sender="r7", team="blue", K=16, ck=tuple(rng.normal(0.0, 1e-3, 256).tolist()))
    body = wire.encode_body(msg)
    steps_at = len(body) - 2 * 256 - 9
    (scale,) = struct.unpack_from(">f", body, steps_at - 4)
    steps = struct.unpack_from(">256h", body, steps_at)
    expected = tuple(s * (scale / COEF_STEPS) for s in steps)
    fast = wire.state_fast(body, "r7", "blue", 0, 0)
    ref = wire.decode_body(Kind.STATE, Reader(body), "r7", "blue", 0, 0)
    for got in (fast, ref):
        assert isinstance(got, StateMsg) and isinstance(got.ck, Coefficients)
        assert got.ck == expected and tuple(got.ck) == expected and hash(got.ck) == hash(expected)
        arr = coefficient_array(got.ck)
        assert not arr.flags.writeable and arr.dtype == np.float64
        assert arr.tolist() == list(expected)
    assert fast == ref == dataclasses.replace(fast, ck=expected)  # type: ignore[type-var]
    assert np.array_equal(coefficient_array(expected), coefficient_array(fast.ck))  # type: ignore[union-attr]
    for at in (0, 1, 255):  # the first, second and last step set to -32768
        bad = bytearray(body)
        bad[steps_at + 2 * at : steps_at + 2 * at + 2] = b"\x80\x00"
        assert wire.state_fast(bytes(bad), "r7", "blue", 0, 0) is None
        with pytest.raises(Rejected, match="beyond the scale"):
            wire.decode_body(Kind.STATE, Reader(bytes(bad)), "r7", "blue", 0, 0)
    straddle = bytearray(body)  # 0x..80 then 0x00..: the bytes of -32768 across two steps
    straddle[steps_at + 1 : steps_at + 3] = b"\x80\x00"
    got = wire.state_fast(bytes(straddle), "r7", "blue", 0, 0)
    assert got is not None and coefficient_array(got.ck).tolist() == [
        s * (scale / COEF_STEPS) for s in struct.unpack_from(">256h", bytes(straddle), steps_at)]


def test_coefficients_made_from_an_array_are_the_tuple_and_encode_as_it() -> None:
    """A rover's own c_k goes out as ``Coefficients`` made from its array: the message equals
    the one with the plain tuple of the same floats and its datagram is the same bytes; a
    non-finite value among them is refused by name as in a tuple."""
    from rover_agent.comms.coefficients import Coefficients, coefficient_array

    own = np.random.default_rng(4).normal(0.0, 1e-3, (16, 16))
    ck = Coefficients.of(own)
    plain = tuple(own.ravel().tolist())
    assert ck == plain and coefficient_array(ck).tolist() == list(plain)
    own[0, 0] = 5.0  # a copy was taken
    assert ck[0] == plain[0]
    with_array = StateMsg(sender="r7", team="blue", K=16, ck=ck)
    with_tuple = StateMsg(sender="r7", team="blue", K=16, ck=plain)
    assert with_array == with_tuple and encode(with_array, None) == encode(with_tuple, None)
    copied = dataclasses.asdict(with_array)["ck"]  # read-only, so a deep copy is the same object
    assert copied is ck and coefficient_array(copied).tolist() == list(plain)
    assert np.asarray(ck) is coefficient_array(ck)  # numpy takes the array, not 256 floats
    assert ck[:3] == plain[:3] and list(ck) == list(plain) and len(ck) == 256
    assert encode(dataclasses.replace(with_array, ck=copied), None) == encode(with_tuple, None)
    bad = np.zeros((2, 2))
    bad[1, 0] = math.nan
    with pytest.raises(WireError, match="nan"):
        encode(StateMsg(sender="r7", team="blue", K=2, ck=Coefficients.of(bad)), None)
