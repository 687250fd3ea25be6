"""How the state file writes what JSON has no type for: arrays and Lamport versions."""

from __future__ import annotations

import base64
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..vocabulary import Version


def encode_array(a: NDArray[Any]) -> str:
    """Arrays travel as base64 of their little-endian bytes: a 1024 x 1024 grid saves in ms."""
    if a.dtype == np.bool_:
        return base64.b64encode(np.packbits(a.ravel()).tobytes()).decode("ascii")
    return base64.b64encode(a.astype("<f8").tobytes()).decode("ascii")


def decode_array(text: str, shape: tuple[int, int], mask: bool) -> NDArray[Any]:
    """``encode_array`` read back as an array of ``shape``: a bit mask (``mask``) or float64."""
    raw = base64.b64decode(text)
    n = shape[0] * shape[1]
    if mask:
        return np.unpackbits(np.frombuffer(raw, dtype=np.uint8))[:n].astype(np.bool_).reshape(shape)
    return np.frombuffer(raw, dtype="<f8").astype(np.float64).reshape(shape)


def version_json(v: Version) -> dict[str, Any]:
    """A version as the file names its parts, so a reader never depends on a tuple's order."""
    return {"counter": v.counter, "origin": v.origin}


def version_from(doc: Any) -> Version:
    """``version_json`` read back; a bare integer is a schema-1 file's counter (no origin)."""
    if isinstance(doc, int):  # schema 1: a bare counter
        return Version(doc, "")
    return Version(int(doc["counter"]), str(doc["origin"]))
