"""The swarm's wire format: small, versioned, authenticated datagrams.

Every datagram is one message and fits in 1,200 bytes, so it never needs IP fragmentation
(one lost fragment would lose the whole datagram) and survives the smallest common path MTU
(IPv6 minimum 1,280, tunnels and LTE included).

Layout, all integers big-endian (network order)::

    header   magic "RA" | version u8 | flags u8 | kind u8 | boot_id u64 | seq u64
             | team (u8 length + ASCII) | sender (u8 length + ASCII)
    sealed   nonce (12 bytes) | ChaCha20-Poly1305(body) incl. 16-byte tag   (flags & SEALED)
    plain    body | CRC-32 of header + body (u32)                            (no key configured)

The header is the AEAD's associated data: the protocol version, team, sender, boot id and
sequence are authenticated although they travel in clear (the receiver needs them before it
can decrypt, and the replay guard needs them before it trusts anything). A plain packet's
CRC only catches corruption; it proves nothing about who sent it.

``decode`` turns *any* bytes into one message or raises ``Rejected`` with a ``Reason``: every
length is checked before it is used, every float must be finite, every name must be short
ASCII from a fixed alphabet, and ``struct``/``UnicodeDecodeError``/``ValueError`` are caught
at the boundary, so a transport only ever has to catch one exception type.
"""

from __future__ import annotations

import math
import os
import re
import struct
import zlib
from collections.abc import Iterable, Sequence
from typing import Any, Final

from cryptography.exceptions import InvalidTag
from cryptography.hazmat.primitives.ciphers.aead import ChaCha20Poly1305

from ..vocabulary import (
    MAX_DATAGRAM,
    MAX_DETECTION_KIND,
    MAX_K,
    MAX_MARKER_ID,
    MAX_NAME,
    MAX_OBSTACLE_ID,
    MAX_OBSTACLE_VERTICES,
    MAX_SHORT,
    MarkerKind,
    Version,
)
from .errors import Reason, Rejected, WireError
from .messages import (
    AnyMessage,
    CommandAction,
    CommandMsg,
    DetectionMsg,
    Kind,
    MarkerAction,
    MarkerInfo,
    MarkerMsg,
    Message,
    ObstaclePolygon,
    ObstaclesMsg,
    StateMsg,
    TargetMsg,
    command_action,
    command_word,
)
from .replay import ReplayGuard

MAGIC: Final = b"RA"
# 2: STATE carries the obstacle set version, and OBSTACLES exists. 3: DETECTION carries
# the detector's own kind of what it saw (any name, not only ee/dd) beside the marker kind
# the swarm steers by, if any. A rover of another version refuses each datagram as
# bad_version rather than misreading it.
PROTOCOL_VERSION: Final = 3
KEY_BYTES: Final = 32
NONCE_BYTES: Final = 12
TAG_BYTES: Final = 16
CRC_BYTES: Final = 4
FLAG_SEALED: Final = 0x01

_NAME_RE: Final = re.compile(rb"[A-Za-z0-9][A-Za-z0-9._-]*\Z")
_FIXED_HEADER: Final = struct.Struct(">2sBBBQQ")  # magic, version, flags, kind, boot_id, seq
_U8: Final = struct.Struct(">B")
_U32: Final = struct.Struct(">I")
_U64: Final = struct.Struct(">Q")
_F32: Final = struct.Struct(">f")
_F64: Final = struct.Struct(">d")


_MARKER_KINDS: Final[dict[str, int]] = {"ee": 1, "dd": 2}
_MARKER_NAMES: Final[dict[int, MarkerKind]] = {1: "ee", 2: "dd"}


# ----------------------------------------------------------------------------- field codecs


class _Writer:
    __slots__ = ("parts",)

    def __init__(self) -> None:
        self.parts: list[bytes] = []

    def u8(self, v: int) -> None:
        self.parts.append(_U8.pack(v))

    def u32(self, v: int) -> None:
        self.parts.append(_U32.pack(v))

    def u64(self, v: int) -> None:
        self.parts.append(_U64.pack(v))

    def f32(self, v: float) -> None:
        self.parts.append(_F32.pack(_finite(v)))

    def f64(self, v: float) -> None:
        self.parts.append(_F64.pack(_finite(v)))

    def f32s(self, vs: Sequence[float]) -> None:
        vals = [_finite(float(v)) for v in vs]
        self.parts.append(struct.pack(f">{len(vals)}f", *vals))

    def name(self, s: str, limit: int = MAX_NAME, *, empty: bool = False) -> None:
        raw = s.encode("ascii")
        if len(raw) > limit or (raw and not _NAME_RE.match(raw)) or (not raw and not empty):
            raise WireError(f"{s!r}: names are 1-{limit} letters, digits, '.', '_' or '-'")
        self.parts.append(_U8.pack(len(raw)) + raw)

    def version(self, v: Version) -> None:
        self.u64(v.counter)
        self.name(v.origin, empty=True)

    def getvalue(self) -> bytes:
        return b"".join(self.parts)


def _finite(v: float) -> float:
    if not math.isfinite(v):
        raise WireError(f"non-finite value {v!r}")
    return v


class _Reader:
    """Bounds-checked reads; every failure is a ``Rejected`` with the right reason."""

    __slots__ = ("buf", "pos")

    def __init__(self, buf: bytes, pos: int = 0) -> None:
        self.buf = buf
        self.pos = pos

    def take(self, n: int) -> bytes:
        end = self.pos + n
        if end > len(self.buf):
            raise Rejected(Reason.TRUNCATED, f"need {n} bytes at {self.pos}")
        out = self.buf[self.pos : end]
        self.pos = end
        return out

    def u8(self) -> int:
        return self.take(1)[0]

    def u32(self) -> int:
        return int(_U32.unpack(self.take(4))[0])

    def u64(self) -> int:
        return int(_U64.unpack(self.take(8))[0])

    def f32(self, lo: float = -math.inf, hi: float = math.inf) -> float:
        return _bounded(_F32.unpack(self.take(4))[0], lo, hi)

    def f64(self, lo: float = -math.inf, hi: float = math.inf) -> float:
        return _bounded(_F64.unpack(self.take(8))[0], lo, hi)

    def f32s(self, n: int) -> tuple[float, ...]:
        vals: tuple[float, ...] = struct.unpack(f">{n}f", self.take(4 * n))
        if not all(map(math.isfinite, vals)):
            raise Rejected(Reason.BAD_FIELD, "non-finite coefficient")
        return vals

    def name(self, limit: int = MAX_NAME, *, empty: bool = False) -> str:
        n = self.u8()
        if n > limit or (n == 0 and not empty):
            raise Rejected(Reason.BAD_FIELD, f"name length {n}")
        raw = self.take(n)
        if raw and not _NAME_RE.match(raw):
            raise Rejected(Reason.BAD_FIELD, "name charset")
        return raw.decode("ascii")

    def version(self) -> Version:
        counter = self.u64()
        origin = self.name(empty=True)
        if counter > 0 and not origin:
            raise Rejected(Reason.BAD_FIELD, "version without origin")
        return Version(counter, origin)

    def done(self) -> None:
        if self.pos != len(self.buf):
            raise Rejected(Reason.TRAILING, f"{len(self.buf) - self.pos} bytes after the message")


def _bounded(v: float, lo: float, hi: float) -> float:
    if not (math.isfinite(v) and lo <= v <= hi):
        raise Rejected(Reason.BAD_FIELD, f"value {v!r} outside [{lo}, {hi}]")
    return float(v)


def _too_large(coefficients: tuple[float, ...]) -> bool:
    """Whether any coefficient exceeds ``_COEF_LIMIT`` in magnitude (they are finite here).

    max and min run in C; a generator over the 100 coefficients of every STATE heard was a
    fifth of the decoding time."""
    return bool(coefficients) and (max(coefficients) > _COEF_LIMIT or min(coefficients) < -_COEF_LIMIT)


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


def _check_k(K: int, n: int) -> None:
    if not 0 <= K <= MAX_K or n != K * K:
        raise WireError(f"need K in 0..{MAX_K} and K*K coefficients, got K={K} with {n}")


# Physical plausibility bounds: generous, but they keep garbage out of the control math.
_COORD: Final = 1.0e7  # metres
_SPEED: Final = 1.0e3  # m/s
_COEF_LIMIT: Final = 1.0e6


# ----------------------------------------------------------------------------- bodies


def _encode_body(msg: AnyMessage) -> bytes:
    w = _Writer()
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
        w.f32s(msg.ck)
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
            w.f32s(msg.phik)
        w.u8(len(msg.markers))
        for m in msg.markers:
            w.name(m.id, MAX_MARKER_ID)
            w.u8(_marker_code(m.kind))
            w.f32(m.x)
            w.f32(m.y)
            w.f32(m.weight)
    elif isinstance(msg, MarkerMsg):
        w.version(msg.version)
        w.u8(int(MarkerAction(msg.action)))
        w.name(msg.id, MAX_MARKER_ID)
        w.u8(_marker_code(msg.kind))
        w.f32(msg.x)
        w.f32(msg.y)
        w.f32(msg.weight)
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


# ----------------------------------------------------------------------------- STATE, fast

# A STATE arrives from every peer twice a second; the others are rare. Its fixed runs are read
# with one precompiled struct each, and the names and versions it repeats datagram after
# datagram (team, sender, role, mode, the versions in force) are looked up by their bytes
# rather than validated and built again. This path only ever *accepts*: anything it does not
# take as a well-formed STATE goes to the reference reader (``_decode_body``), which names
# the reason, so both refuse exactly the same datagrams.

_STATE_MOTION: Final = struct.Struct(">dffddfff")  # send_time, x, y, lat, lon, vx, vy, battery
_STATE_SETS: Final = struct.Struct(">IIfB")  # markers digest, detections digest, coverage_s, K
_COEFS: Final = tuple(struct.Struct(f">{k * k}f") for k in range(MAX_K + 1))
_CACHE_LIMIT: Final = 4096  # names (and versions) remembered; cleared when full, never grown
_names: dict[bytes, str] = {}  # a valid non-empty name's bytes -> the name
_versions: dict[bytes, Version] = {}  # counter (8 bytes) + length-prefixed origin -> the valid Version


def _name_at(buf: bytes, pos: int, limit: int) -> tuple[str | None, int]:
    """The non-empty name of at most ``limit`` letters at ``pos`` (length byte first) and
    the position after it; None when it is not one (the reference reader says why)."""
    if pos >= len(buf):
        return None, pos
    end = pos + 1 + buf[pos]
    if buf[pos] > limit or buf[pos] == 0 or end > len(buf):
        return None, pos
    raw = buf[pos + 1 : end]
    name = _names.get(raw)
    if name is None:
        if not _NAME_RE.match(raw):
            return None, pos
        if len(_names) >= _CACHE_LIMIT:
            _names.clear()
        name = _names[raw] = raw.decode("ascii")
    return name, end


def _version_at(buf: bytes, pos: int) -> tuple[Version | None, int]:
    """The Version at ``pos`` and the position after it, or None (as ``_name_at``)."""
    if pos + 9 > len(buf):
        return None, pos
    end = pos + 9 + buf[pos + 8]
    if end > len(buf):
        return None, pos
    raw = buf[pos:end]
    v = _versions.get(raw)
    if v is not None:
        return v, end
    if buf[pos + 8] > MAX_NAME:
        return None, pos
    origin = ""
    if buf[pos + 8]:
        name, _ = _name_at(buf, pos + 8, MAX_NAME)
        if name is None:
            return None, pos
        origin = name
    (counter,) = _U64.unpack_from(buf, pos)
    if counter > 0 and not origin:
        return None, pos
    if len(_versions) >= _CACHE_LIMIT:
        _versions.clear()
    v = _versions[raw] = Version(counter, origin)
    return v, end


def _state_fast(body: bytes, sender: str, team: str, boot_id: int, seq: int) -> StateMsg | None:
    """A well-formed STATE body as a message, or None for the reference reader to refuse."""
    role, pos = _name_at(body, 0, MAX_SHORT)
    if role is None or pos + _STATE_MOTION.size > len(body):
        return None
    send_time, x, y, lat, lon, vx, vy, battery = _STATE_MOTION.unpack_from(body, pos)
    if not (math.isfinite(send_time) and -_COORD <= x <= _COORD and -_COORD <= y <= _COORD and -90.0 <= lat <= 90.0
            and -180.0 <= lon <= 180.0 and -_SPEED <= vx <= _SPEED and -_SPEED <= vy <= _SPEED
            and -1.0 <= battery <= 1.0):
        return None
    mode, pos = _name_at(body, pos + _STATE_MOTION.size, MAX_SHORT)
    if mode is None:
        return None
    tv, pos = _version_at(body, pos)
    if tv is None:
        return None
    cv, pos = _version_at(body, pos)
    if cv is None or pos + _STATE_SETS.size > len(body):
        return None
    md, dd, coverage_s, K = _STATE_SETS.unpack_from(body, pos)
    pos += _STATE_SETS.size
    if not (0.0 <= coverage_s < math.inf) or K > MAX_K or pos + _COEFS[K].size > len(body):
        return None
    ck: tuple[float, ...] = _COEFS[K].unpack_from(body, pos)
    # min and max bound the magnitude; a NaN can slip past them (its comparisons are all
    # False), never past the sum (bounded terms cannot overflow it, a NaN or inf makes it so).
    if ck and not (-_COEF_LIMIT <= min(ck) and max(ck) <= _COEF_LIMIT and math.isfinite(sum(ck))):
        return None
    ov, pos = _version_at(body, pos + _COEFS[K].size)
    if ov is None or pos != len(body):
        return None
    return StateMsg(
        sender=sender, team=team, boot_id=boot_id, seq=seq, role=role, send_time=send_time, x=x, y=y, lat=lat,
        lon=lon, vx=vx, vy=vy, battery=battery, mode=mode, target_version=tv, command_version=cv, markers_digest=md,
        detections_digest=dd, coverage_s=coverage_s, K=K, ck=ck, obstacles_version=ov,
    )


def _decode_body(kind: Kind, r: _Reader, sender: str, team: str, boot_id: int, seq: int) -> AnyMessage:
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
        ck = r.f32s(K * K)
        if _too_large(ck):
            raise Rejected(Reason.BAD_FIELD, "coefficient magnitude")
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
        phik = () if cleared else r.f32s(K * K)
        if _too_large(phik):
            raise Rejected(Reason.BAD_FIELD, "coefficient magnitude")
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


# ----------------------------------------------------------------------------- packets


def _header(msg: Message, flags: int) -> bytes:
    if not (0 <= msg.boot_id < 2**64 and 0 <= msg.seq < 2**64):
        raise WireError("boot_id and seq must fit in 64 bits")
    w = _Writer()
    w.parts.append(_FIXED_HEADER.pack(MAGIC, PROTOCOL_VERSION, flags, int(msg.KIND), msg.boot_id, msg.seq))
    w.name(msg.team)
    w.name(msg.sender)
    return w.getvalue()


def _aead(key: bytes) -> ChaCha20Poly1305:
    if not isinstance(key, bytes) or len(key) != KEY_BYTES:
        raise WireError(f"a swarm key is {KEY_BYTES} bytes")
    return ChaCha20Poly1305(key)


class Codec:
    """Encoder/decoder bound to one swarm key (or none). Keeps the cipher object so a rover
    does not re-derive it for each of the hundreds of datagrams a second it may handle."""

    def __init__(self, key: bytes | None) -> None:
        self.key = key
        self._cipher = _aead(key) if key is not None else None

    @property
    def sealed(self) -> bool:
        return self._cipher is not None

    def encode(self, msg: AnyMessage) -> bytes:
        """The datagram for ``msg``; ``WireError`` when it is invalid or would exceed 1,200 bytes."""
        try:
            body = _encode_body(msg)
            head = _header(msg, FLAG_SEALED if self._cipher is not None else 0)
        except WireError:
            raise
        except (struct.error, OverflowError, UnicodeEncodeError, TypeError, ValueError) as exc:
            raise WireError(f"{type(msg).__name__}: {exc}") from None
        if self._cipher is not None:
            # Random 96-bit nonces: with a swarm sending a few hundred datagrams a second the
            # chance of any repeat under one key stays below 1e-9 for years of operation.
            nonce = os.urandom(NONCE_BYTES)
            data = head + nonce + self._cipher.encrypt(nonce, body, head)
        else:
            data = head + body
            data += _U32.pack(zlib.crc32(data))
        if len(data) > MAX_DATAGRAM:
            detail = ""
            if isinstance(msg, TargetMsg):
                detail = f" (K={msg.K}, {len(msg.markers)} markers: send fewer markers here, the rest as MARKER messages)"
            elif isinstance(msg, ObstaclesMsg):
                vertices = sum(len(p.points) for p in msg.polygons)
                detail = (f" ({len(msg.polygons)} obstacles, {vertices} vertices: the team's obstacle set travels"
                          " in one datagram; use fewer or simpler outlines)")
            raise WireError(f"{type(msg).__name__} needs {len(data)} bytes > {MAX_DATAGRAM}{detail}")
        return data

    def decode(self, data: bytes, *, team: str | None = None) -> AnyMessage:
        """The message in ``data``, or ``Rejected``. Nothing else escapes.

        ``team``, when given, refuses messages of any other team (``wrong_team``).
        """
        try:
            return self._decode(data if type(data) is bytes else bytes(data), team)
        except Rejected:
            raise
        except (struct.error, UnicodeDecodeError, ValueError, TypeError, IndexError, OverflowError) as exc:
            raise Rejected(Reason.BAD_FIELD, f"{type(exc).__name__}: {exc}") from None
        except Exception as exc:  # noqa: BLE001 - a decoder bug must still not escape; tests assert none
            raise Rejected(Reason.INTERNAL, f"{type(exc).__name__}: {exc}") from None

    def _decode(self, data: bytes, team: str | None) -> AnyMessage:
        if len(data) > MAX_DATAGRAM:
            raise Rejected(Reason.OVERSIZE, f"{len(data)} bytes")
        if data[: len(MAGIC)] != MAGIC[: len(data)]:
            raise Rejected(Reason.BAD_MAGIC)
        if len(data) < _FIXED_HEADER.size:
            raise Rejected(Reason.TRUNCATED, "header")
        magic, version, flags, kind_code, boot_id, seq = _FIXED_HEADER.unpack_from(data)
        if magic != MAGIC:
            raise Rejected(Reason.BAD_MAGIC)
        if version != PROTOCOL_VERSION:
            raise Rejected(Reason.BAD_VERSION, f"version {version}")
        if flags & ~FLAG_SEALED:
            raise Rejected(Reason.BAD_FIELD, f"flags {flags:#x}")
        try:
            kind = Kind(kind_code)
        except ValueError:
            raise Rejected(Reason.BAD_KIND, f"kind {kind_code}") from None
        msg_team, head_end = _name_at(data, _FIXED_HEADER.size, MAX_NAME)
        sender, head_end = (None, head_end) if msg_team is None else _name_at(data, head_end, MAX_NAME)
        if msg_team is None or sender is None:  # the reference reader names the fault
            r = _Reader(data, _FIXED_HEADER.size)
            msg_team = r.name()
            sender = r.name()
            head_end = r.pos
        sealed = bool(flags & FLAG_SEALED)
        if self._cipher is not None:
            if not sealed:
                raise Rejected(Reason.UNSEALED)
            if len(data) < head_end + NONCE_BYTES + TAG_BYTES:
                raise Rejected(Reason.TRUNCATED, "sealed body")
            nonce = data[head_end : head_end + NONCE_BYTES]
            try:
                body = self._cipher.decrypt(nonce, data[head_end + NONCE_BYTES :], data[:head_end])
            except InvalidTag:
                raise Rejected(Reason.AUTH_FAILED) from None
        else:
            if sealed:
                raise Rejected(Reason.NO_KEY)
            if len(data) < head_end + CRC_BYTES:
                raise Rejected(Reason.TRUNCATED, "checksum")
            (crc,) = _U32.unpack_from(data, len(data) - CRC_BYTES)
            if zlib.crc32(data[: len(data) - CRC_BYTES]) != crc:
                raise Rejected(Reason.BAD_CHECKSUM)
            body = data[head_end : len(data) - CRC_BYTES]
        # Team is checked after authentication so a forger cannot even probe team names.
        if team is not None and msg_team != team:
            raise Rejected(Reason.WRONG_TEAM, msg_team)
        if kind is Kind.STATE:
            state = _state_fast(body, sender, msg_team, boot_id, seq)
            if state is not None:
                return state
        return _decode_body(kind, _Reader(body), sender, msg_team, boot_id, seq)


def encode(msg: AnyMessage, key: bytes | None) -> bytes:
    """One-shot ``Codec(key).encode(msg)``."""
    return Codec(key).encode(msg)


def decode(data: bytes, key: bytes | None, *, team: str | None = None, guard: ReplayGuard | None = None,
           now: float | None = None) -> AnyMessage:
    """One-shot decode; with ``guard`` also refuses replays (and records this packet as seen)."""
    msg = Codec(key).decode(data, team=team)
    if guard is not None:
        guard.accept(msg.sender, msg.boot_id, msg.seq, now)
    return msg


def set_digest(entries: Iterable[tuple[str, Version]]) -> int:
    """A 32-bit fingerprint of a set of (key, version): equal on two rovers that hold the
    same items at the same versions, whatever order they learnt them in. 0 for an empty set.

    A "highest version" summary is not enough: a rover that missed an old marker while cut
    off and then heard a newer one would look up to date for ever."""
    lines = sorted(f"{k}\x00{v.counter}\x00{v.origin}" for k, v in entries)
    return zlib.crc32("\n".join(lines).encode()) if lines else 0


def new_boot_id() -> int:
    """A random 64-bit boot id (never 0, which marks "unset")."""
    return int.from_bytes(os.urandom(8), "big") or 1


def parse_key(text: str | bytes | None) -> bytes | None:
    """A swarm key from 64 hex digits (as configured) or 32 raw bytes; None stays None."""
    if text is None:
        return None
    if isinstance(text, bytes) and len(text) == KEY_BYTES:
        return text
    raw = text.decode("ascii") if isinstance(text, bytes) else text
    try:
        key = bytes.fromhex(raw.strip())
    except ValueError:
        raise WireError("a swarm key is 64 hex digits") from None
    if len(key) != KEY_BYTES:
        raise WireError("a swarm key is 64 hex digits")
    return key


__all__ = [
    "CRC_BYTES", "FLAG_SEALED", "KEY_BYTES", "MAGIC", "MAX_DATAGRAM", "MAX_K", "MAX_MARKER_ID", "MAX_NAME",
    "MAX_OBSTACLE_ID", "MAX_OBSTACLE_VERTICES", "MAX_SHORT", "NONCE_BYTES", "PROTOCOL_VERSION", "TAG_BYTES",
    "AnyMessage", "Codec", "CommandAction", "CommandMsg", "DetectionMsg", "Kind", "MarkerAction", "MarkerInfo",
    "MarkerKind", "MarkerMsg", "Message", "ObstaclePolygon", "ObstaclesMsg", "Reason", "Rejected", "ReplayGuard",
    "StateMsg", "TargetMsg", "Version", "WireError", "command_action", "command_word", "decode", "encode",
    "new_boot_id", "parse_key", "set_digest",
]
