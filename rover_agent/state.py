"""The state a rover must get back after a crash: active target, markers, operator command.

It is small and changes only when an operator (or a peer relaying one) acts, so it lives in
one JSON file that is replaced atomically: written to a temporary file in the same
directory, fsynced, renamed over the old one, and the directory fsynced. A reader therefore
sees the old state or the new one, never half of either, and once ``save`` returns the new
state survives a kill -9 or a power cut. The daemon saves *before* it acknowledges a change.
"""

from __future__ import annotations

import base64
import contextlib
import hashlib
import json
import logging
import os
import tempfile
import time
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from .safety import CommandState

log = logging.getLogger(__name__)

SCHEMA = 1
MAX_GRID_SIDE = 1024
TargetKind = Literal["grid", "drawing"]
BoolArray = NDArray[np.bool_]
FloatArray = NDArray[np.float64]


def _encode(a: NDArray[Any]) -> str:
    """Arrays travel as base64 of their little-endian bytes: a 1024 x 1024 grid saves in ms."""
    if a.dtype == np.bool_:
        return base64.b64encode(np.packbits(a.ravel()).tobytes()).decode("ascii")
    return base64.b64encode(a.astype("<f8").tobytes()).decode("ascii")


def _decode(text: str, shape: tuple[int, int], mask: bool) -> NDArray[Any]:
    raw = base64.b64decode(text)
    n = shape[0] * shape[1]
    if mask:
        return np.unpackbits(np.frombuffer(raw, dtype=np.uint8))[:n].astype(np.bool_).reshape(shape)
    return np.frombuffer(raw, dtype="<f8").astype(np.float64).reshape(shape)


@dataclass(frozen=True, eq=False)
class TargetRecord:
    """One operator target as received: a density grid or a drawing, (H, W) row 0 north.

    Grids are kept as arrays (``data`` for a grid, ``attract``/``repel`` masks for a drawing)
    because a full-size grid as Python lists costs the control loop tens of milliseconds.
    """

    version: int
    origin: str
    kind: TargetKind
    data: FloatArray | None = None
    attract: BoolArray | None = None
    repel: BoolArray | None = None
    team: str | None = None
    received_at: float = 0.0  # wall-clock seconds (time.time())
    digest: str = field(init=False)

    def __post_init__(self) -> None:
        arrays = [a for a in (self.data, self.attract, self.repel) if a is not None]
        if not arrays:
            raise ValueError("target has no grid")
        h = hashlib.sha256(f"{self.kind}:{arrays[0].shape}".encode())
        for name, a in (("data", self.data), ("attract", self.attract), ("repel", self.repel)):
            h.update(name.encode())
            if a is not None:
                a.setflags(write=False)
                h.update(np.ascontiguousarray(a).tobytes())
        object.__setattr__(self, "digest", h.hexdigest()[:16])

    @property
    def shape(self) -> tuple[int, int]:
        a = next(a for a in (self.data, self.attract, self.repel) if a is not None)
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
        return (self.version, self.origin, self.kind, self.team, self.received_at, self.digest) == (
            other.version, other.origin, other.kind, other.team, other.received_at, other.digest)

    def __hash__(self) -> int:
        return hash((self.version, self.digest))

    def body(self) -> dict[str, Any]:
        """The target in the ``PUT /api/target`` shape it arrived in (lists, row 0 north)."""
        inner: dict[str, Any] = {"width": self.width, "height": self.height}
        if self.kind == "grid":
            assert self.data is not None
            inner["data"] = self.data.ravel().tolist()
        for name, mask in (("attract", self.attract), ("repel", self.repel)):
            if mask is not None:
                inner[name] = mask.ravel().astype(np.int8).tolist()
        out: dict[str, Any] = {self.kind: inner}
        if self.team is not None:
            out["team"] = self.team
        return out

    def to_json(self) -> dict[str, Any]:
        """Compact form for the state file and the mission log: arrays base64-encoded."""
        doc: dict[str, Any] = {
            "version": self.version, "origin": self.origin, "kind": self.kind, "team": self.team,
            "received_at": self.received_at, "width": self.width, "height": self.height, "digest": self.digest,
        }
        for name in ("data", "attract", "repel"):
            a = getattr(self, name)
            doc[name] = None if a is None else _encode(a)
        return doc

    @classmethod
    def from_json(cls, doc: Mapping[str, Any]) -> TargetRecord:
        shape = (int(doc["height"]), int(doc["width"]))
        arrays = {
            name: None if doc.get(name) is None else _decode(doc[name], shape, mask=name != "data")
            for name in ("data", "attract", "repel")
        }
        rec = cls(int(doc["version"]), str(doc["origin"]), doc["kind"], team=doc.get("team"),
                  received_at=float(doc["received_at"]), **arrays)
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


def parse_target(spec: Mapping[str, Any], *, version: int, origin: str, received_at: float | None = None) -> TargetRecord:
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
        return TargetRecord(version, origin, kind, data=data, team=team, received_at=stamp)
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
    return TargetRecord(version, origin, kind, attract=masks["attract"], repel=masks["repel"], team=team, received_at=stamp)


@dataclass(frozen=True)
class MarkerRecord:
    """An easter egg (``ee``, attracts) or disabling device (``dd``, repels) in field metres."""

    id: str
    kind: Literal["ee", "dd"]
    x: float
    y: float
    weight: float = 1.0
    origin: str = ""


@dataclass(frozen=True)
class RoverState:
    """Everything restored at start. Versions only grow, even across restarts."""

    target: TargetRecord | None = None
    target_version: int = 0  # highest target version seen (a cleared target keeps its number)
    markers: tuple[MarkerRecord, ...] = ()
    markers_version: int = 0
    command: CommandState = field(default_factory=CommandState)

    def with_markers(self, markers: Sequence[MarkerRecord], version: int) -> RoverState:
        return replace(self, markers=tuple(markers), markers_version=version)


def _to_json(state: RoverState) -> dict[str, Any]:
    return {
        "schema": SCHEMA,
        "target": state.target.to_json() if state.target else None,
        "target_version": state.target_version,
        "markers": [asdict(m) for m in state.markers],
        "markers_version": state.markers_version,
        "command": asdict(state.command),
    }


def _from_json(doc: Mapping[str, Any]) -> RoverState:
    if doc.get("schema") != SCHEMA:
        raise ValueError(f"unsupported state schema {doc.get('schema')!r}")
    t = doc.get("target")
    return RoverState(
        target=TargetRecord.from_json(t) if t is not None else None,
        target_version=int(doc["target_version"]),
        markers=tuple(MarkerRecord(**m) for m in doc["markers"]),
        markers_version=int(doc["markers_version"]),
        command=CommandState(**doc["command"]),
    )


def atomic_write(path: Path, data: bytes, *, durable: bool = True) -> None:
    """Replace ``path`` with ``data`` so readers see old or new, never a mix.

    ``durable`` adds the two fsyncs (file, then directory) that make the new content survive
    a power cut, not just a crash; debugging aids may skip them.
    """
    directory = path.parent
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=directory)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            if durable:
                os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    if durable:
        dir_fd = os.open(directory, os.O_RDONLY)
        try:
            os.fsync(dir_fd)
        finally:
            os.close(dir_fd)


class StateStore:
    """``state.json`` in the rover's state directory."""

    FILENAME = "state.json"

    def __init__(self, state_dir: Path) -> None:
        self.path = Path(state_dir) / self.FILENAME

    def load(self) -> RoverState:
        """The saved state, or an empty one on first start.

        An unreadable file (which atomic writes should make impossible) is set aside as
        ``state.json.corrupt-<time>`` and the rover starts empty: holding with no target is
        safe, refusing to start would leave the vehicle without its safety layer.
        """
        try:
            raw = self.path.read_bytes()
        except FileNotFoundError:
            return RoverState()
        try:
            return _from_json(json.loads(raw))
        except (ValueError, KeyError, TypeError) as exc:
            aside = self.path.with_name(f"{self.FILENAME}.corrupt-{int(time.time())}")
            os.replace(self.path, aside)
            log.error("state file unreadable (%s); moved to %s, starting with no target", exc, aside.name)
            return RoverState()

    def save(self, state: RoverState) -> None:
        atomic_write(self.path, json.dumps(_to_json(state), separators=(",", ":")).encode())
