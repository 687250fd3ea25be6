"""Field codecs of the wire format: bounds-checked reads and checked writes of integers,
floats, names and versions.

``Reader`` is the reference: every failure is a ``Rejected`` with its reason. ``name_at``
and ``version_at`` are its fast counterparts for what a swarm repeats datagram after
datagram (team, sender, role and mode names, the versions in force): looked up by their
bytes once they have been read and checked, returning None where the reference reader
would refuse, so a caller falls back to it to learn why.
"""

from __future__ import annotations

import math
import re
import struct
from collections.abc import Sequence
from typing import Final

import numpy as np
from numpy.typing import NDArray

from ..vocabulary import MAX_NAME, Version
from .coefficients import Coefficients
from .errors import Reason, Rejected, WireError

_NAME_RE: Final = re.compile(rb"[A-Za-z0-9][A-Za-z0-9._-]*\Z")
_U8: Final = struct.Struct(">B")
U32: Final = struct.Struct(">I")
_U64: Final = struct.Struct(">Q")
_F32: Final = struct.Struct(">f")
_F64: Final = struct.Struct(">d")
# Coefficients (c_k, phi_k) travel as one float32 scale, the largest magnitude among them, and
# a signed 16-bit count of scale / COEF_STEPS steps each: half the bytes of float32, so the
# 256 of K = 16 fit a datagram beside the longest names, and an error of at most half a step,
# 1.5e-5 of the largest coefficient, whatever the field's size (float16 would lose the
# smallest coefficients of a large field to its subnormals).
COEF_STEPS: Final = 32767
_STEP: Final = np.dtype(">i2")  # a coefficient's step count as it travels
_BEYOND: Final = b"\x80\x00"  # -32768 as it travels: the one count below -COEF_STEPS
_F32_TINY: Final = 2.0**-126  # below float32's normal range a scale would not survive its own rounding
_CACHE_LIMIT: Final = 4096  # names (and versions) remembered; cleared when full, never grown
_names: dict[bytes, str] = {}  # a valid non-empty name's bytes -> the name
_versions: dict[bytes, Version] = {}  # counter (8 bytes) + length-prefixed origin -> the valid Version


def coefficient_values(scale: float, buf: bytes, pos: int, n: int) -> Coefficients | None:
    """The ``n`` coefficients a scale and the step counts at ``pos`` stand for, or None when a
    step lies beyond the scale (the one dequantization, for the reference reader and the
    fast STATE path alike).

    Each value is the exact float of its step times scale / COEF_STEPS, computed in numpy.
    The only 16-bit count beyond the scale is -32768, found as its two bytes at a step's
    place: a search of the bytes, not a reduction over the steps."""
    end = pos + 2 * n
    at = buf.find(_BEYOND, pos, end)
    while at >= 0:
        if (at - pos) % 2 == 0:
            return None
        at = buf.find(_BEYOND, at + 1, end)
    return Coefficients(np.multiply(np.frombuffer(buf, _STEP, n, pos), scale / COEF_STEPS, dtype=np.float64))


def name_at(buf: bytes, pos: int, limit: int) -> tuple[str | None, int]:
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


def version_at(buf: bytes, pos: int) -> tuple[Version | None, int]:
    """The Version at ``pos`` and the position after it, or None (as ``name_at``)."""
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
        name, _ = name_at(buf, pos + 8, MAX_NAME)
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


class Writer:
    __slots__ = ("parts",)

    def __init__(self) -> None:
        self.parts: list[bytes] = []

    def u8(self, v: int) -> None:
        self.parts.append(_U8.pack(v))

    def u32(self, v: int) -> None:
        self.parts.append(U32.pack(v))

    def u64(self, v: int) -> None:
        self.parts.append(_U64.pack(v))

    def f32(self, v: float) -> None:
        self.parts.append(_F32.pack(_finite(v)))

    def f64(self, v: float) -> None:
        self.parts.append(_F64.pack(_finite(v)))

    def f32s(self, vs: Sequence[float]) -> None:
        vals = _finite_floats(vs)
        self.parts.append(struct.pack(f">{len(vals)}f", *vals))

    def coefficients(self, vs: Sequence[float], limit: float) -> None:
        """K*K coefficients: their scale, then each as a whole number of steps (``COEF_STEPS``);
        WireError for a scale above ``limit``, which every receiver would refuse."""
        vals = _finite_array(vs)
        largest = float(np.max(np.abs(vals), initial=0.0))
        if largest > limit:
            raise WireError(f"a coefficient of magnitude {largest:g} is above {limit:g}")
        scale = _F32.unpack(_F32.pack(largest))[0] if largest >= _F32_TINY else 0.0
        per_step = COEF_STEPS / scale if scale > 0.0 else 0.0
        # rint rounds half to even, as round() does: the same steps as one by one in Python.
        steps = np.rint(vals * per_step)
        if steps.size and (steps.max() > COEF_STEPS or steps.min() < -COEF_STEPS):  # the scale rounded below the largest
            steps = np.clip(steps, -COEF_STEPS, COEF_STEPS)
        self.parts.append(_F32.pack(scale) + steps.astype(_STEP).tobytes())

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


class Reader:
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
        return int(U32.unpack(self.take(4))[0])

    def u64(self) -> int:
        return int(_U64.unpack(self.take(8))[0])

    def f32(self, lo: float = -math.inf, hi: float = math.inf) -> float:
        return _bounded(_F32.unpack(self.take(4))[0], lo, hi)

    def f64(self, lo: float = -math.inf, hi: float = math.inf) -> float:
        return _bounded(_F64.unpack(self.take(8))[0], lo, hi)

    def f32s(self, n: int) -> tuple[float, ...]:
        vals: tuple[float, ...] = struct.unpack(f">{n}f", self.take(4 * n))
        if not all(map(math.isfinite, vals)):
            raise Rejected(Reason.BAD_FIELD, "non-finite value")
        return vals

    def coefficients(self, n: int, limit: float) -> Coefficients:
        """``n`` coefficients as ``Writer.coefficients`` wrote them, their scale at most ``limit``."""
        scale = self.f32()
        if not 0.0 <= scale <= limit:
            raise Rejected(Reason.BAD_FIELD, "coefficient magnitude")
        values = coefficient_values(scale, self.take(2 * n), 0, n)
        if values is None:
            raise Rejected(Reason.BAD_FIELD, "coefficient step beyond the scale")
        return values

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


def _finite_floats(vs: Sequence[float]) -> list[float]:
    """``vs`` as floats, or WireError naming the first that is no finite number.

    Converted and checked in C (map, all): a Python call per value was slow for long lists
    (coefficients, obstacle vertices). Any fault goes to the one-by-one loop, which names the
    first."""
    try:
        vals = list(map(float, vs))
    except (TypeError, ValueError):
        vals = [_finite(float(v)) for v in vs]
    if not all(map(math.isfinite, vals)):
        vals = [_finite(v) for v in vals]
    return vals


def _finite_array(vs: Sequence[float]) -> NDArray[np.float64]:
    """``vs`` as a float64 array, or WireError naming the first that is no finite number
    (``_finite_floats``); the array itself for ``Coefficients``."""
    if isinstance(vs, Coefficients) and np.isfinite(vs.array).all():
        return vs.array
    return np.array(_finite_floats(vs), dtype=np.float64)


def _bounded(v: float, lo: float, hi: float) -> float:
    if not (math.isfinite(v) and lo <= v <= hi):
        raise Rejected(Reason.BAD_FIELD, f"value {v!r} outside [{lo}, {hi}]")
    return float(v)
