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

import enum
import math
import os
import re
import struct
import time
import zlib
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar, Final, Literal, TypeAlias

from cryptography.exceptions import InvalidTag
from cryptography.hazmat.primitives.ciphers.aead import ChaCha20Poly1305

from ..vocabulary import (
    MARKER_KINDS,
    MAX_DATAGRAM,
    MAX_DETECTION_KIND,
    MAX_K,
    MAX_MARKER_ID,
    MAX_NAME,
    MAX_OBSTACLE_ID,
    MAX_OBSTACLE_VERTICES,
    MAX_SHORT,
    CommandWord,
    MarkerKind,
    Version,
)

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


class Reason(enum.StrEnum):
    """Why a datagram was refused; the value is the label used in counters and metrics."""

    OVERSIZE = "oversize"
    TRUNCATED = "truncated"
    BAD_MAGIC = "bad_magic"
    BAD_VERSION = "bad_version"
    BAD_KIND = "bad_kind"
    BAD_FIELD = "bad_field"
    BAD_CHECKSUM = "bad_checksum"
    TRAILING = "trailing_bytes"
    AUTH_FAILED = "auth_failed"  # tag wrong: wrong key, forged or corrupted
    UNSEALED = "unsealed"  # plain packet while this rover requires a key
    NO_KEY = "no_key"  # sealed packet while this rover has no key
    REPLAY = "replay"
    STALE_BOOT = "stale_boot"  # a boot id the sender has already left behind
    BOOT_CONFLICT = "boot_conflict"  # a second boot id while the current one is still talking
    WRONG_TEAM = "wrong_team"
    ID_CONFLICT = "id_conflict"  # another process uses this rover's id
    INTERNAL = "internal"  # a bug in a handler; counted, never raised past the transport


class Rejected(Exception):
    """The one exception ``decode`` (and the replay guard) raise for a datagram they refuse."""

    def __init__(self, reason: Reason, detail: str = "") -> None:
        super().__init__(f"{reason.value}: {detail}" if detail else reason.value)
        self.reason = reason
        self.detail = detail


class WireError(ValueError):
    """Raised by ``encode`` for a message that cannot be sent as it is (too big, bad field)."""


class Kind(enum.IntEnum):
    STATE = 1
    TARGET = 2
    MARKER = 3
    DETECTION = 4
    COMMAND = 5
    OBSTACLES = 6


class CommandAction(enum.IntEnum):
    """Operator commands. The value doubles as priority between concurrent commands: see
    ``CommandMsg.order``."""

    RESUME = 1
    RECALL = 2
    STOP = 3


def command_action(word: CommandWord) -> CommandAction:
    """The wire code of an operator's command word."""
    return CommandAction[word.upper()]


def command_word(action: CommandAction) -> CommandWord:
    """The operator's command word a wire code stands for."""
    return action.name.lower()  # type: ignore[return-value]  # RESUME/RECALL/STOP are the words


class MarkerAction(enum.IntEnum):
    ADD = 1  # add or move
    REMOVE = 2


_MARKER_KINDS: Final[dict[str, int]] = {"ee": 1, "dd": 2}
_MARKER_NAMES: Final[dict[int, MarkerKind]] = {1: "ee", 2: "dd"}


# ----------------------------------------------------------------------------- messages


@dataclass(frozen=True, kw_only=True)
class Message:
    """Fields every datagram carries in its header. ``boot_id`` and ``seq`` are filled by the
    transport; a decoded message has them as sent."""

    KIND: ClassVar[Kind]

    sender: str
    team: str
    boot_id: int = 0
    seq: int = 0


@dataclass(frozen=True, kw_only=True)
class StateMsg(Message):
    """A rover's periodic heartbeat: where it is, how it is, what it has and its coverage."""

    KIND: ClassVar[Kind] = Kind.STATE

    role: str = "default"
    send_time: float = 0.0  # the sender's own clock; informational, never compared across rovers
    x: float = 0.0  # field metres east of the SW corner
    y: float = 0.0  # field metres north of the SW corner
    lat: float = 0.0
    lon: float = 0.0
    vx: float = 0.0
    vy: float = 0.0
    battery: float = -1.0  # fraction 0..1, or -1 when unknown
    mode: str = "run"
    target_version: Version = field(default_factory=Version)
    command_version: Version = field(default_factory=Version)
    # Fingerprints of the marker and detection sets (``set_digest``), filled by gossip: a
    # teammate whose fingerprint differs from ours is missing something one of us knows.
    markers_digest: int = 0
    detections_digest: int = 0
    coverage_s: float = 0.0  # how much time the c_k average spans
    K: int = 0  # 0: no coverage yet
    ck: tuple[float, ...] = ()  # K*K, row-major in (k1, k2)
    obstacles_version: Version = field(default_factory=Version)


@dataclass(frozen=True, kw_only=True)
class MarkerInfo:
    """A marker inside a TARGET message (the markers in force with that target)."""

    id: str
    kind: MarkerKind
    x: float
    y: float
    weight: float = 1.0


@dataclass(frozen=True, kw_only=True)
class TargetMsg(Message):
    """An operator target as coefficients, not as a grid: a 450x225 grid would need dozens of
    datagrams while K*K float32 always fit in one. ``cleared`` means "no target" at this
    version (phik then empty)."""

    KIND: ClassVar[Kind] = Kind.TARGET

    version: Version
    K: int
    lengths: tuple[float, float]  # the field's L1, L2 the coefficients were computed for
    phik: tuple[float, ...] = ()
    markers: tuple[MarkerInfo, ...] = ()
    cleared: bool = False


@dataclass(frozen=True, kw_only=True)
class MarkerMsg(Message):
    """Add, move or remove one marker; per-marker last-writer-wins by ``version``."""

    KIND: ClassVar[Kind] = Kind.MARKER

    version: Version
    action: MarkerAction
    id: str
    kind: MarkerKind = "ee"
    x: float = 0.0
    y: float = 0.0
    weight: float = 1.0


@dataclass(frozen=True, kw_only=True)
class DetectionMsg(Message):
    """A rover saw a tag. Keyed by (detector, tag_id); a newer ``version`` updates it.

    ``kind`` is what the detector says it saw (``ied``, ``hvt``, ``ee``, ...); ``marker_kind``
    the marker the swarm steers by because of it (``ee``/``dd``; None: none). A detection of
    kind ``ee`` or ``dd`` is that marker kind unless told otherwise.
    """

    KIND: ClassVar[Kind] = Kind.DETECTION

    version: Version
    tag_id: int
    kind: str
    x: float
    y: float
    lat: float = 0.0
    lon: float = 0.0
    detector: str = ""
    marker_kind: MarkerKind | None = None

    def __post_init__(self) -> None:
        if self.marker_kind is None and self.kind in MARKER_KINDS:
            object.__setattr__(self, "marker_kind", self.kind)


@dataclass(frozen=True, kw_only=True)
class CommandMsg(Message):
    """STOP / RECALL / RESUME, versioned like targets."""

    KIND: ClassVar[Kind] = Kind.COMMAND

    version: Version
    action: CommandAction

    @property
    def order(self) -> tuple[int, int, str]:
        """Sort key between commands. Two commands with the same Lamport counter were issued
        concurrently (neither operator had seen the other's); then the safer one wins (STOP
        over RECALL over RESUME) whatever the origin ids, so a STOP can never lose a race to a
        RESUME that did not know about it. A RESUME issued *after* seeing the STOP has a higher
        counter and wins, as it must."""
        return (self.version.counter, int(self.action), self.version.origin)


@dataclass(frozen=True, kw_only=True)
class ObstaclePolygon:
    """One building of an OBSTACLES message: id and outline in field metres (x east, y north)."""

    id: str
    points: tuple[tuple[float, float], ...]


@dataclass(frozen=True, kw_only=True)
class ObstaclesMsg(Message):
    """The team's whole obstacle set at one version, replacing the one in force (an empty
    set clears it). Whole-set, not per-building, so a rover that adopts it holds exactly
    what the operator drew; a set that does not fit one datagram is refused at ``encode``
    (16-25 rectangles fit, by the length of ids and names), and the rover refuses the edit that would need it.
    ``lengths`` is the field the metres refer to, checked as for targets."""

    KIND: ClassVar[Kind] = Kind.OBSTACLES

    version: Version
    lengths: tuple[float, float]
    polygons: tuple[ObstaclePolygon, ...] = ()


AnyMessage: TypeAlias = StateMsg | TargetMsg | MarkerMsg | DetectionMsg | CommandMsg | ObstaclesMsg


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
        if any(abs(c) > _COEF_LIMIT for c in ck):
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
        if any(abs(c) > _COEF_LIMIT for c in phik):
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
        mk = None if code == 0 else _marker_kind(code)
        what = r.name(MAX_DETECTION_KIND)
        x, y = r.f32(-_COORD, _COORD), r.f32(-_COORD, _COORD)
        lat, lon = r.f64(-90.0, 90.0), r.f64(-180.0, 180.0)
        detector = r.name()
        r.done()
        return DetectionMsg(**common, version=version, tag_id=tag, kind=what, x=x, y=y, lat=lat, lon=lon,
                            detector=detector, marker_kind=mk)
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
            return self._decode(bytes(data), team)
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


# ----------------------------------------------------------------------------- replay guard


@dataclass
class _Boot:
    boot_id: int
    highest: int = 0
    bitmap: int = 0  # bit i set: sequence (highest - i) already seen
    last_heard: float = 0.0


@dataclass
class _Sender:
    current: _Boot
    retired: list[int] = field(default_factory=list)


class ReplayGuard:
    """Refuses a datagram seen before, whatever order datagrams arrive in.

    Per sender it keeps the current boot id with the highest sequence seen and a bitmap of
    the ``window`` sequences below it (as IPsec's anti-replay window): a reordered datagram
    inside the window passes once, a repeated one or one older than the window is refused.
    No clocks of other rovers are used; ``now`` is this rover's monotonic clock.

    Boot ids. A restarted rover draws a new random boot id and starts its sequence again, so
    a new boot id must be accepted. Only the AEAD makes that safe: the guard must be asked
    *after* authentication, and without the swarm key nobody can produce a packet with a new
    boot id (or any packet) that passes. What an insider-free attacker *can* do is record
    authentic traffic and replay it later. Defences, in order:

    - a boot id the sender has moved away from is remembered (``retired``) and refused
      forever (``stale_boot``), so a recording of an earlier run cannot be replayed to a
      rover that saw the sender restart;
    - a different boot id while the current one was heard within ``reboot_quiet_s`` is
      refused (``boot_conflict``): a real restart implies silence, so a replay injected
      while the real rover talks cannot take over its identity (nor can a second process
      misconfigured with the same id flap the table);
    - a recording of a run this rover never saw, replayed while the real rover is silent,
      is accepted once per packet. It can only show stale STATE: targets, commands and
      markers are Lamport-versioned, so replaying them never rolls anything back. The real
      rover's next run then retires the replayed boot.

    Memory is bounded: at most ``max_senders`` senders (least recently heard dropped first)
    and ``max_retired`` retired boot ids per sender.
    """

    def __init__(self, *, window: int = 256, reboot_quiet_s: float = 2.0, max_senders: int = 4096,
                 max_retired: int = 16) -> None:
        self.window = window
        self.reboot_quiet_s = reboot_quiet_s
        self.max_senders = max_senders
        self.max_retired = max_retired
        self._senders: dict[str, _Sender] = {}

    def check(self, sender: str, boot_id: int, seq: int, now: float | None = None) -> None:
        """Raise ``Rejected`` if (sender, boot_id, seq) must be refused; records nothing."""
        self._verdict(sender, boot_id, seq, self._now(now))

    def accept(self, sender: str, boot_id: int, seq: int, now: float | None = None) -> None:
        """``check`` and, when it passes, record the datagram as seen."""
        t = self._now(now)
        self._verdict(sender, boot_id, seq, t)
        entry = self._senders.get(sender)
        if entry is None:
            if len(self._senders) >= self.max_senders:
                oldest = min(self._senders, key=lambda s: self._senders[s].current.last_heard)
                del self._senders[oldest]
            entry = _Sender(_Boot(boot_id))
            self._senders[sender] = entry
        elif entry.current.boot_id != boot_id:
            entry.retired.append(entry.current.boot_id)
            del entry.retired[: -self.max_retired]
            entry.current = _Boot(boot_id)
        b = entry.current
        b.last_heard = t
        if seq > b.highest:
            shift = seq - b.highest
            b.bitmap = ((b.bitmap << shift) | 1) & ((1 << self.window) - 1) if shift < self.window else 1
            b.highest = seq
        else:
            b.bitmap |= 1 << (b.highest - seq)

    def current_boot(self, sender: str) -> int | None:
        entry = self._senders.get(sender)
        return None if entry is None else entry.current.boot_id

    def _verdict(self, sender: str, boot_id: int, seq: int, now: float) -> None:
        entry = self._senders.get(sender)
        if entry is None:
            return
        b = entry.current
        if boot_id != b.boot_id:
            if boot_id in entry.retired:
                raise Rejected(Reason.STALE_BOOT, sender)
            if now - b.last_heard < self.reboot_quiet_s:
                raise Rejected(Reason.BOOT_CONFLICT, sender)
            return
        if seq > b.highest:
            return
        age = b.highest - seq
        if age >= self.window or b.bitmap >> age & 1:
            raise Rejected(Reason.REPLAY, f"{sender} seq {seq}")

    @staticmethod
    def _now(now: float | None) -> float:
        return time.monotonic() if now is None else now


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
