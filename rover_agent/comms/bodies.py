"""Message bodies of the wire format: each message kind to bytes and back.

``decode_body`` reads any body with the reference reader and refuses it by reason;
``state_fast`` reads the STATE a swarm sends most of (see its comment).
"""

from __future__ import annotations

import math
import struct
from typing import Any, Final

from ..vocabulary import (
    MAX_DETECTION_KIND,
    MAX_K,
    MAX_MARKER_ID,
    MAX_OBSTACLE_ID,
    MAX_OBSTACLE_VERTICES,
    MAX_SHORT,
    MarkerKind,
)
from .errors import Reason, Rejected, WireError
from .fields import Reader, Writer, coefficient_values, name_at, version_at
from .messages import (
    AnyMessage,
    CommandAction,
    CommandMsg,
    DetectionMsg,
    Kind,
    MarkerAction,
    MarkerInfo,
    MarkerMsg,
    ObstaclePolygon,
    ObstaclesMsg,
    StateMsg,
    TargetMsg,
)

_MARKER_KINDS: Final[dict[str, int]] = {"ee": 1, "dd": 2}
_MARKER_NAMES: Final[dict[int, MarkerKind]] = {1: "ee", 2: "dd"}


def _marker_kind(code: int) -> MarkerKind:
    try:
        return _MARKER_NAMES[code]
    except KeyError:
        raise Rejected(Reason.BAD_FIELD, f"marker kind {code}") from None


def _marker_code(kind: str) -> int:
    try:
        return _MARKER_KINDS[kind]
    except KeyError:
        raise WireError(f"marker kind must be 'ee' or 'dd', got {kind!r}") from None


def _write_marker(w: Writer, m: MarkerInfo | MarkerMsg) -> None:
    """A marker's id, kind, position and weight: the same bytes in a TARGET's list and a MARKER."""
    w.name(m.id, MAX_MARKER_ID)
    w.u8(_marker_code(m.kind))
    w.f32(m.x)
    w.f32(m.y)
    w.f32(m.weight)


def _check_k(K: int, n: int) -> None:
    if not 0 <= K <= MAX_K or n != K * K:
        raise WireError(f"need K in 0..{MAX_K} and K*K coefficients, got K={K} with {n}")


# Physical plausibility bounds: generous, but they keep garbage out of the control math.


_COORD: Final = 1.0e7  # metres
_SPEED: Final = 1.0e3  # m/s
_COEF_LIMIT: Final = 1.0e6


def encode_body(msg: AnyMessage) -> bytes:
    w = Writer()
    if isinstance(msg, StateMsg):
        _check_k(msg.K, len(msg.ck))
        w.name(msg.role, MAX_SHORT)
        w.f64(msg.send_time)
        for v in (msg.x, msg.y):
            w.f32(v)
        w.f64(msg.lat)
        w.f64(msg.lon)
        for v in (msg.vx, msg.vy, msg.battery):
            w.f32(v)
        w.name(msg.mode, MAX_SHORT)
        w.version(msg.target_version)
        w.version(msg.command_version)
        w.u32(msg.markers_digest)
        w.u32(msg.detections_digest)
        w.f32(msg.coverage_s)
        w.u8(msg.K)
        w.coefficients(msg.ck, _COEF_LIMIT)
        w.version(msg.obstacles_version)
    elif isinstance(msg, TargetMsg):
        if msg.cleared and msg.phik:
            raise WireError("a cleared target carries no coefficients")
        if not 1 <= msg.K <= MAX_K:
            raise WireError(f"target K must be in 1..{MAX_K}, got {msg.K}")
        n = 0 if msg.cleared else msg.K * msg.K
        _check_k(msg.K, len(msg.phik) if not msg.cleared else msg.K * msg.K)
        if len(msg.markers) > 255:
            raise WireError("at most 255 markers per target")
        w.version(msg.version)
        w.u8(1 if msg.cleared else 0)
        w.u8(msg.K)
        w.f32(msg.lengths[0])
        w.f32(msg.lengths[1])
        if n:
            w.coefficients(msg.phik, _COEF_LIMIT)
        w.u8(len(msg.markers))
        for m in msg.markers:
            _write_marker(w, m)
    elif isinstance(msg, MarkerMsg):
        w.version(msg.version)
        w.u8(int(MarkerAction(msg.action)))
        _write_marker(w, msg)
    elif isinstance(msg, DetectionMsg):
        if not 0 <= msg.tag_id < 2**32:
            raise WireError(f"tag id {msg.tag_id} outside u32")
        w.version(msg.version)
        w.u32(msg.tag_id)
        w.u8(0 if msg.marker_kind is None else _marker_code(msg.marker_kind))
        w.name(msg.kind, MAX_DETECTION_KIND)
        w.f32(msg.x)
        w.f32(msg.y)
        w.f64(msg.lat)
        w.f64(msg.lon)
        w.name(msg.detector or msg.sender)
    elif isinstance(msg, CommandMsg):
        w.version(msg.version)
        w.u8(int(CommandAction(msg.action)))
    elif isinstance(msg, ObstaclesMsg):
        if msg.version.counter == 0:
            raise WireError("an obstacle set needs a version > 0")
        if len(msg.polygons) > 255:
            raise WireError("at most 255 obstacles per set")
        w.version(msg.version)
        w.f32(msg.lengths[0])
        w.f32(msg.lengths[1])
        w.u8(len(msg.polygons))
        for poly in msg.polygons:
            if not 3 <= len(poly.points) <= MAX_OBSTACLE_VERTICES:
                raise WireError(f"obstacle {poly.id!r}: 3-{MAX_OBSTACLE_VERTICES} vertices, got {len(poly.points)}")
            w.name(poly.id, MAX_OBSTACLE_ID)
            w.u8(len(poly.points))
            w.f32s([c for p in poly.points for c in (p[0], p[1])])
    else:
        raise WireError(f"not a wire message: {type(msg).__name__}")
    return w.getvalue()


# A STATE arrives from every peer twice a second; the others are rare. Its fixed runs are read
# with one precompiled struct each, and the names and versions it repeats datagram after
# datagram (team, sender, role, mode, the versions in force) are looked up by their bytes
# rather than validated and built again. This path only ever *accepts*: anything it does not
# take as a well-formed STATE goes to the reference reader (``decode_body``), which names
# the reason, so both refuse exactly the same datagrams.

_STATE_MOTION: Final = struct.Struct(">dffddfff")  # send_time, x, y, lat, lon, vx, vy, battery
_STATE_SETS: Final = struct.Struct(">IIfB")  # markers digest, detections digest, coverage_s, K
_SCALE: Final = struct.Struct(">f")  # the coefficients' scale, before their steps (``fields.Writer.coefficients``)


def state_fast(body: bytes, sender: str, team: str, boot_id: int, seq: int) -> StateMsg | None:
    """A well-formed STATE body as a message, or None for the reference reader to refuse."""
    role, pos = name_at(body, 0, MAX_SHORT)
    if role is None or pos + _STATE_MOTION.size > len(body):
        return None
    send_time, x, y, lat, lon, vx, vy, battery = _STATE_MOTION.unpack_from(body, pos)
    if not (math.isfinite(send_time) and -_COORD <= x <= _COORD and -_COORD <= y <= _COORD and -90.0 <= lat <= 90.0
            and -180.0 <= lon <= 180.0 and -_SPEED <= vx <= _SPEED and -_SPEED <= vy <= _SPEED
            and -1.0 <= battery <= 1.0):
        return None
    mode, pos = name_at(body, pos + _STATE_MOTION.size, MAX_SHORT)
    if mode is None:
        return None
    tv, pos = version_at(body, pos)
    if tv is None:
        return None
    cv, pos = version_at(body, pos)
    if cv is None or pos + _STATE_SETS.size > len(body):
        return None
    md, dd, coverage_s, K = _STATE_SETS.unpack_from(body, pos)
    pos += _STATE_SETS.size
    end = pos + _SCALE.size + 2 * K * K
    if not (0.0 <= coverage_s < math.inf) or K > MAX_K or end > len(body):
        return None
    (scale,) = _SCALE.unpack_from(body, pos)
    if not 0.0 <= scale <= _COEF_LIMIT:  # a NaN scale fails this too
        return None
    ck = coefficient_values(scale, body, pos + _SCALE.size, K * K)
    if ck is None:
        return None
    ov, pos = version_at(body, end)
    if ov is None or pos != len(body):
        return None
    return StateMsg(
        sender=sender, team=team, boot_id=boot_id, seq=seq, role=role, send_time=send_time, x=x, y=y, lat=lat,
        lon=lon, vx=vx, vy=vy, battery=battery, mode=mode, target_version=tv, command_version=cv, markers_digest=md,
        detections_digest=dd, coverage_s=coverage_s, K=K, ck=ck, obstacles_version=ov,
    )


def decode_body(kind: Kind, r: Reader, sender: str, team: str, boot_id: int, seq: int) -> AnyMessage:
    common: dict[str, Any] = {"sender": sender, "team": team, "boot_id": boot_id, "seq": seq}
    if kind is Kind.STATE:
        role = r.name(MAX_SHORT)
        send_time = r.f64()
        x, y = r.f32(-_COORD, _COORD), r.f32(-_COORD, _COORD)
        lat, lon = r.f64(-90.0, 90.0), r.f64(-180.0, 180.0)
        vx, vy = r.f32(-_SPEED, _SPEED), r.f32(-_SPEED, _SPEED)
        battery = r.f32(-1.0, 1.0)
        mode = r.name(MAX_SHORT)
        tv, cv = r.version(), r.version()
        md, dd = r.u32(), r.u32()
        coverage_s = r.f32(0.0, math.inf)
        K = r.u8()
        if K > MAX_K:
            raise Rejected(Reason.BAD_FIELD, f"K={K}")
        ck = r.coefficients(K * K, _COEF_LIMIT)
        ov = r.version()
        r.done()
        return StateMsg(
            **common, role=role, send_time=send_time, x=x, y=y, lat=lat, lon=lon, vx=vx, vy=vy,
            battery=battery, mode=mode, target_version=tv, command_version=cv, markers_digest=md,
            detections_digest=dd,
            coverage_s=coverage_s, K=K, ck=ck, obstacles_version=ov,
        )
    if kind is Kind.TARGET:
        version = r.version()
        if version.counter == 0:
            raise Rejected(Reason.BAD_FIELD, "target version 0")
        flags = r.u8()
        if flags > 1:
            raise Rejected(Reason.BAD_FIELD, f"target flags {flags}")
        cleared = bool(flags)
        K = r.u8()
        if not 1 <= K <= MAX_K:
            raise Rejected(Reason.BAD_FIELD, f"K={K}")
        lengths = (r.f32(1e-3, _COORD), r.f32(1e-3, _COORD))
        phik = () if cleared else r.coefficients(K * K, _COEF_LIMIT)
        markers = []
        for _ in range(r.u8()):
            mid = r.name(MAX_MARKER_ID)
            mk = _marker_kind(r.u8())
            markers.append(MarkerInfo(id=mid, kind=mk, x=r.f32(-_COORD, _COORD), y=r.f32(-_COORD, _COORD),
                                      weight=r.f32(0.0, _COEF_LIMIT)))
        r.done()
        return TargetMsg(**common, version=version, K=K, lengths=lengths, phik=phik, markers=tuple(markers),
                         cleared=cleared)
    if kind is Kind.MARKER:
        version = r.version()
        if version.counter == 0:
            raise Rejected(Reason.BAD_FIELD, "marker version 0")
        code = r.u8()
        if code not in (1, 2):
            raise Rejected(Reason.BAD_FIELD, f"marker action {code}")
        mid = r.name(MAX_MARKER_ID)
        mk = _marker_kind(r.u8())
        x, y = r.f32(-_COORD, _COORD), r.f32(-_COORD, _COORD)
        weight = r.f32(0.0, _COEF_LIMIT)
        r.done()
        return MarkerMsg(**common, version=version, action=MarkerAction(code), id=mid, kind=mk, x=x, y=y, weight=weight)
    if kind is Kind.DETECTION:
        version = r.version()
        if version.counter == 0:
            raise Rejected(Reason.BAD_FIELD, "detection version 0")
        tag = r.u32()
        code = r.u8()
        marker = None if code == 0 else _marker_kind(code)
        what = r.name(MAX_DETECTION_KIND)
        x, y = r.f32(-_COORD, _COORD), r.f32(-_COORD, _COORD)
        lat, lon = r.f64(-90.0, 90.0), r.f64(-180.0, 180.0)
        detector = r.name()
        r.done()
        return DetectionMsg(**common, version=version, tag_id=tag, kind=what, x=x, y=y, lat=lat, lon=lon,
                            detector=detector, marker_kind=marker)
    if kind is Kind.COMMAND:
        version = r.version()
        if version.counter == 0:
            raise Rejected(Reason.BAD_FIELD, "command version 0")
        code = r.u8()
        if code not in (1, 2, 3):
            raise Rejected(Reason.BAD_FIELD, f"command action {code}")
        r.done()
        return CommandMsg(**common, version=version, action=CommandAction(code))
    if kind is Kind.OBSTACLES:
        version = r.version()
        if version.counter == 0:
            raise Rejected(Reason.BAD_FIELD, "obstacle set version 0")
        lengths = (r.f32(1e-3, _COORD), r.f32(1e-3, _COORD))
        polygons = []
        ids: set[str] = set()
        for _ in range(r.u8()):
            pid = r.name(MAX_OBSTACLE_ID)
            if pid in ids:
                raise Rejected(Reason.BAD_FIELD, f"obstacle id {pid!r} twice")
            ids.add(pid)
            n = r.u8()
            if not 3 <= n <= MAX_OBSTACLE_VERTICES:
                raise Rejected(Reason.BAD_FIELD, f"obstacle with {n} vertices")
            flat = r.f32s(2 * n)
            if any(abs(c) > _COORD for c in flat):
                raise Rejected(Reason.BAD_FIELD, "obstacle coordinate")
            polygons.append(ObstaclePolygon(id=pid, points=tuple(zip(flat[0::2], flat[1::2]))))
        r.done()
        return ObstaclesMsg(**common, version=version, lengths=lengths, polygons=tuple(polygons))
    raise Rejected(Reason.BAD_KIND, str(kind))  # pragma: no cover - Kind() already refused
