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

This module is the packet (header, seal or checksum, the ``Codec``); the bodies of each kind
are in ``bodies``, their integers, floats and names in ``fields``.
"""

from __future__ import annotations

import os
import struct
import zlib
from collections.abc import Iterable
from typing import Final

from cryptography.exceptions import InvalidTag
from cryptography.hazmat.primitives.ciphers.aead import ChaCha20Poly1305

from ..vocabulary import (
    MAX_DATAGRAM,
    MAX_K,
    MAX_MARKER_ID,
    MAX_NAME,
    MAX_OBSTACLE_ID,
    MAX_OBSTACLE_VERTICES,
    MAX_SHORT,
    MarkerKind,
    Version,
)
from .bodies import decode_body, encode_body, state_fast
from .errors import Reason, Rejected, WireError
from .fields import U32, Reader, Writer, name_at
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
# bad_version rather than misreading it. 4: coefficients travel as a scale and 16-bit steps
# (``fields.Writer.coefficients``), so K = 16 fits a datagram beside the longest names.
PROTOCOL_VERSION: Final = 4
KEY_BYTES: Final = 32
NONCE_BYTES: Final = 12
TAG_BYTES: Final = 16
CRC_BYTES: Final = 4
FLAG_SEALED: Final = 0x01
_FIXED_HEADER: Final = struct.Struct(">2sBBBQQ")  # magic, version, flags, kind, boot_id, seq


def _header(msg: Message, flags: int) -> bytes:
    if not (0 <= msg.boot_id < 2**64 and 0 <= msg.seq < 2**64):
        raise WireError("boot_id and seq must fit in 64 bits")
    w = Writer()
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
            body = encode_body(msg)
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
            data += U32.pack(zlib.crc32(data))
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
        msg_team, head_end = name_at(data, _FIXED_HEADER.size, MAX_NAME)
        sender, head_end = (None, head_end) if msg_team is None else name_at(data, head_end, MAX_NAME)
        if msg_team is None or sender is None:  # the reference reader names the fault
            r = Reader(data, _FIXED_HEADER.size)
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
            (crc,) = U32.unpack_from(data, len(data) - CRC_BYTES)
            if zlib.crc32(data[: len(data) - CRC_BYTES]) != crc:
                raise Rejected(Reason.BAD_CHECKSUM)
            body = data[head_end : len(data) - CRC_BYTES]
        # Team is checked after authentication so a forger cannot even probe team names.
        if team is not None and msg_team != team:
            raise Rejected(Reason.WRONG_TEAM, msg_team)
        if kind is Kind.STATE:
            state = state_fast(body, sender, msg_team, boot_id, seq)
            if state is not None:
                return state
        return decode_body(kind, Reader(body), sender, msg_team, boot_id, seq)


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
