"""A target as a rover keeps it, and the check that makes a ``PUT /api/target`` body one.

What happens to a target once it is adopted (its coefficients, gossip, steering) is
``rover.targets``'; this module is only what a target is and what a valid one looks like.
"""

from __future__ import annotations

import hashlib
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from ..vocabulary import MAX_GRID_SIDE, Version
from .encoding import decode_array, encode_array

# "coefficients": a target adopted from a peer, which gossips phi_k rather than the grid.
TargetKind = Literal["grid", "drawing", "coefficients"]
BoolArray = NDArray[np.bool_]
FloatArray = NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class TargetRecord:
    """One operator target: a density grid, a drawing, or (from a peer) its coefficients.

    Grids are kept as arrays (``data`` for a grid, ``attract``/``repel`` masks for a drawing,
    (H, W) row 0 north) because a full-size grid as Python lists costs the control loop tens
    of milliseconds. The rover an operator gave the target to keeps the grid as drawn; the
    swarm only ever carries phi_k (a grid does not fit a datagram), so a rover that adopted it
    from a peer keeps ``phik`` (K, K) and the field ``lengths`` it was computed for, from
    which a grid can be reconstructed.

    ``version``/``origin`` are the Lamport version (origin = the rover that issued it);
    ``source`` says how this rover got it ("inbox", "target-file", "api", "gossip:<peer>").
    """

    version: int
    origin: str
    kind: TargetKind
    data: FloatArray | None = None
    attract: BoolArray | None = None
    repel: BoolArray | None = None
    team: str | None = None
    received_at: float = 0.0  # wall-clock seconds (time.time())
    phik: FloatArray | None = None
    lengths: tuple[float, float] | None = None
    source: str = ""
    digest: str = field(init=False)

    def __post_init__(self) -> None:
        arrays = [a for a in (self.data, self.attract, self.repel, self.phik) if a is not None]
        if not arrays:
            raise ValueError("target has no grid")
        if self.kind == "coefficients" and (self.phik is None or self.lengths is None):
            raise ValueError("a coefficient target needs phik and lengths")
        h = hashlib.sha256(f"{self.kind}:{arrays[0].shape}".encode())
        for name, a in (("data", self.data), ("attract", self.attract), ("repel", self.repel), ("phik", self.phik)):
            h.update(name.encode())
            if a is not None:
                a.setflags(write=False)
                h.update(np.ascontiguousarray(a).tobytes())
        object.__setattr__(self, "digest", h.hexdigest()[:16])

    @property
    def lamport(self) -> Version:
        return Version(self.version, self.origin)

    @property
    def shape(self) -> tuple[int, int]:
        """(H, W) of the grid; (K, K) for a coefficient target."""
        a = next(a for a in (self.data, self.attract, self.repel, self.phik) if a is not None)
        return int(a.shape[0]), int(a.shape[1])

    @property
    def width(self) -> int:
        return self.shape[1]

    @property
    def height(self) -> int:
        return self.shape[0]

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, TargetRecord):
            return NotImplemented
        return (self.version, self.origin, self.kind, self.team, self.received_at, self.digest, self.source) == (
            other.version, other.origin, other.kind, other.team, other.received_at, other.digest, other.source)

    def __hash__(self) -> int:
        return hash((self.version, self.digest))

    def body(self) -> dict[str, Any]:
        """The target in the ``PUT /api/target`` shape it arrived in (lists, row 0 north).

        A coefficient target has no grid; it answers ``{"coefficients": {K, lengths, phik}}``.
        """
        out: dict[str, Any]
        if self.kind == "coefficients":
            assert self.phik is not None and self.lengths is not None
            out = {"coefficients": {"K": self.width, "lengths": list(self.lengths), "phik": self.phik.ravel().tolist()}}
        else:
            inner: dict[str, Any] = {"width": self.width, "height": self.height}
            if self.kind == "grid":
                assert self.data is not None
                inner["data"] = self.data.ravel().tolist()
            for name, mask in (("attract", self.attract), ("repel", self.repel)):
                if mask is not None:
                    inner[name] = mask.ravel().astype(np.int8).tolist()
            out = {self.kind: inner}
        if self.team is not None:
            out["team"] = self.team
        return out

    def to_json(self) -> dict[str, Any]:
        """Compact form for the state file and the mission log: arrays base64-encoded."""
        doc: dict[str, Any] = {
            "version": self.version, "origin": self.origin, "kind": self.kind, "team": self.team,
            "received_at": self.received_at, "width": self.width, "height": self.height, "digest": self.digest,
            "source": self.source, "lengths": list(self.lengths) if self.lengths is not None else None,
        }
        for name in ("data", "attract", "repel", "phik"):
            a = getattr(self, name)
            doc[name] = None if a is None else encode_array(a)
        return doc

    @classmethod
    def from_json(cls, doc: Mapping[str, Any]) -> TargetRecord:
        shape = (int(doc["height"]), int(doc["width"]))
        arrays = {
            name: None if doc.get(name) is None else decode_array(doc[name], shape, mask=name in ("attract", "repel"))
            for name in ("data", "attract", "repel", "phik")
        }
        lengths = doc.get("lengths")
        rec = cls(int(doc["version"]), str(doc["origin"]), doc["kind"], team=doc.get("team"),
                  received_at=float(doc["received_at"]), source=str(doc.get("source", "")),
                  lengths=(float(lengths[0]), float(lengths[1])) if lengths is not None else None, **arrays)
        if doc.get("digest") not in (None, rec.digest):
            raise ValueError("target digest does not match its data")
        return rec


def _size(name: str, value: Any) -> int:
    if not isinstance(value, int) or isinstance(value, bool) or not 1 <= value <= MAX_GRID_SIDE:
        raise ValueError(f"{name} must be an integer in 1..{MAX_GRID_SIDE}, got {value!r}")
    return value


def _grid(name: str, values: Any, shape: tuple[int, int]) -> FloatArray:
    if not isinstance(values, Sequence) or isinstance(values, (str, bytes)):
        raise ValueError(f"{name} must be a list of numbers")
    count = shape[0] * shape[1]
    if len(values) != count:
        raise ValueError(f"{name} has {len(values)} values; width x height needs {count}")
    try:
        arr = np.asarray(values)
    except (ValueError, TypeError):
        raise ValueError(f"{name} must hold only numbers") from None
    if arr.ndim != 1 or arr.dtype.kind not in "iufb":
        raise ValueError(f"{name} must hold only numbers")
    return arr.astype(np.float64).reshape(shape)


def parse_target(
    spec: Mapping[str, Any], *, version: int, origin: str, received_at: float | None = None, source: str = ""
) -> TargetRecord:
    """Check a ``PUT /api/target`` body and make it a record; ValueError says what is wrong.

    Only the shape is checked here; whether the densities make a usable target (finite,
    non-negative, not all zero) is the control core's ``validate_density``.
    """
    if not isinstance(spec, Mapping):
        raise ValueError("target must be a JSON object")
    unknown = set(spec) - {"grid", "drawing", "team"}
    if unknown:
        raise ValueError(f"target: unknown keys {sorted(unknown)}")
    if ("grid" in spec) == ("drawing" in spec):
        raise ValueError("target needs exactly one of 'grid' or 'drawing'")
    team = spec.get("team")
    if team is not None and not isinstance(team, str):
        raise ValueError("target team must be a string")
    kind: TargetKind = "grid" if "grid" in spec else "drawing"
    inner = spec[kind]
    if not isinstance(inner, Mapping):
        raise ValueError(f"target {kind} must be an object")
    shape = (_size(f"{kind}.height", inner.get("height")), _size(f"{kind}.width", inner.get("width")))
    stamp = time.time() if received_at is None else received_at
    if kind == "grid":
        data = _grid("grid.data", inner.get("data"), shape)
        return TargetRecord(version, origin, kind, data=data, team=team, received_at=stamp, source=source)
    masks: dict[str, BoolArray | None] = {}
    for name in ("attract", "repel"):
        raw = inner.get(name)
        if raw is None:
            masks[name] = None
            continue
        vals = _grid(f"drawing.{name}", raw, shape)
        if not np.all((vals == 0.0) | (vals == 1.0)):
            raise ValueError(f"drawing.{name} must hold only 0 and 1")
        masks[name] = vals.astype(np.bool_)
    if masks["attract"] is None and masks["repel"] is None:
        raise ValueError("drawing needs an 'attract' or a 'repel' mask")
    return TargetRecord(version, origin, kind, attract=masks["attract"], repel=masks["repel"], team=team,
                        received_at=stamp, source=source)
