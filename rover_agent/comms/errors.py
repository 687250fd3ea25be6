"""Why the wire refuses a datagram (``Rejected`` with a ``Reason``) or a message (``WireError``)."""

from __future__ import annotations

import enum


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
