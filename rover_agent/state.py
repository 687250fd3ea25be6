"""The state a rover must get back after a crash: target, markers, command, obstacles, and
which inbox file it applied last (so a kill never makes it apply one twice).

Every item carries a Lamport version (a counter and the id of the rover that issued it), so
the copy each rover of a swarm holds converges on the same newest one whatever order the
gossip delivered them in: the target and the command have one version each, markers and
detections one per item. A removed marker stays as a tombstone with its version, or an older
"add" still travelling through the swarm would bring it back.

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

from .comms.wire import Version
from .safety import CommandState
from .vocabulary import marker_kind_of

log = logging.getLogger(__name__)

SCHEMA = 2  # 2: Lamport versions (counter, origin), marker tombstones, detections, obstacles, inbox, coverage (optional keys)
MAX_GRID_SIDE = 1024
# "coefficients": a target adopted from a peer, which gossips phi_k rather than the grid.
TargetKind = Literal["grid", "drawing", "coefficients"]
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
            doc[name] = None if a is None else _encode(a)
        return doc

    @classmethod
    def from_json(cls, doc: Mapping[str, Any]) -> TargetRecord:
        shape = (int(doc["height"]), int(doc["width"]))
        arrays = {
            name: None if doc.get(name) is None else _decode(doc[name], shape, mask=name in ("attract", "repel"))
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


@dataclass(frozen=True)
class MarkerRecord:
    """An easter egg (``ee``, attracts) or disabling device (``dd``, repels) in field metres.

    ``version``/``origin`` are the marker's own Lamport version; ``removed`` makes it a
    tombstone that outranks every older add or move of the same id.
    """

    id: str
    kind: Literal["ee", "dd"]
    x: float
    y: float
    weight: float = 1.0
    origin: str = ""
    version: int = 0
    removed: bool = False

    @property
    def lamport(self) -> Version:
        return Version(self.version, self.origin)


@dataclass(frozen=True)
class DetectionRecord:
    """A tag a rover saw: keyed by (detector, tag id), newest version wins.

    ``kind`` is what the detector said it saw; ``marker_kind`` the marker the swarm steers by
    because of it (``ee``/``dd``, None: none; a saved ``ee``/``dd`` detection of schema 2
    without the key is that marker). ``seen_at`` is when this rover learnt of it (wall clock).
    """

    detector: str
    tag_id: int
    kind: str
    x: float
    y: float
    lat: float = 0.0
    lon: float = 0.0
    version: int = 0
    origin: str = ""
    marker_kind: str | None = None
    seen_at: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "marker_kind", marker_kind_of(self.kind, self.marker_kind))

    @property
    def lamport(self) -> Version:
        return Version(self.version, self.origin)


@dataclass(frozen=True)
class ObstacleRecord:
    """A building the local planner keeps rovers out of: its outline in field metres."""

    id: str
    polygon: tuple[tuple[float, float], ...]


@dataclass(frozen=True)
class InboxStamp:
    """The inbox file whose change is the last one saved: its name, a digest of its bytes and
    its modification time (ns).

    The daemon deletes an inbox file only after its change is saved, so a kill in between
    leaves the file behind; saved in the same write as the change, this stamp lets the
    restarted rover recognise that leftover and delete it instead of applying it a second
    time (a second version of the same drawing would restart the team's coverage). The
    modification time tells the leftover from the same file dropped again later.
    """

    name: str
    digest: str
    mtime_ns: int

    @classmethod
    def of(cls, name: str, data: bytes, mtime_ns: int) -> InboxStamp:
        return cls(name, hashlib.sha256(data).hexdigest()[:32], int(mtime_ns))


@dataclass(frozen=True, eq=False)
class CoverageRecord:
    """This rover's coverage sums for one target: S_k (K, K) and D (seconds), as of ``saved_at``.

    Saved with the state (periodically and at shutdown), so a restarted rover carries on its
    share of the team's time average instead of starting it again; meaningful only while the
    target it was gathered for (``target_version``) is still in force.
    """

    target_version: Version
    integral: FloatArray
    duration: float
    saved_at: float = 0.0  # wall clock, s

    def to_json(self) -> dict[str, Any]:
        K = int(self.integral.shape[0])
        return {"target_version": _version_json(self.target_version), "K": K, "integral": _encode(self.integral),
                "duration": float(self.duration), "saved_at": float(self.saved_at)}

    @classmethod
    def from_json(cls, doc: Mapping[str, Any]) -> CoverageRecord:
        K = int(doc["K"])
        if not 1 <= K <= 64:
            raise ValueError(f"coverage K = {K}")
        integral = _decode(str(doc["integral"]), (K, K), mask=False)
        duration = float(doc["duration"])
        if not (np.all(np.isfinite(integral)) and duration >= 0 and np.isfinite(duration)):
            raise ValueError("coverage sums are not finite")
        return cls(_version_from(doc["target_version"]), integral, duration, float(doc.get("saved_at", 0.0)))


@dataclass(frozen=True)
class RoverState:
    """Everything restored at start. Versions only grow, even across restarts."""

    target: TargetRecord | None = None
    # The newest target version seen; a cleared target keeps its version (target None).
    target_version: Version = field(default_factory=Version)
    markers: tuple[MarkerRecord, ...] = ()  # tombstones included
    markers_version: Version = field(default_factory=Version)  # the newest marker version seen
    command: CommandState = field(default_factory=CommandState)
    detections: tuple[DetectionRecord, ...] = ()
    # The team's obstacle set, one version for the whole set (an edit replaces it, like a
    # target). None: never edited, so the configured buildings are in force.
    obstacles: tuple[ObstacleRecord, ...] | None = None
    obstacles_version: Version = field(default_factory=Version)
    inbox: InboxStamp | None = None  # the inbox file whose change was the last one from the inbox
    coverage: CoverageRecord | None = None  # this rover's coverage sums for the target in force

    @property
    def live_markers(self) -> tuple[MarkerRecord, ...]:
        return tuple(m for m in self.markers if not m.removed)

    def marker(self, marker_id: str) -> MarkerRecord | None:
        return next((m for m in self.markers if m.id == marker_id), None)

    def with_marker(self, rec: MarkerRecord) -> RoverState:
        """Replace (or add) one marker record and advance the marker clock."""
        others = [m for m in self.markers if m.id != rec.id]
        return replace(self, markers=(*others, rec), markers_version=max(self.markers_version, rec.lamport))

    def with_markers(self, markers: Sequence[MarkerRecord], version: Version) -> RoverState:
        return replace(self, markers=tuple(markers), markers_version=version)

    def with_detection(self, rec: DetectionRecord, keep: int | None = None) -> RoverState:
        """Replace (or add) one detection, newest last; beyond ``keep`` the oldest go."""
        others = [d for d in self.detections if (d.detector, d.tag_id) != (rec.detector, rec.tag_id)]
        kept = (*others, rec)
        return replace(self, detections=kept if keep is None else kept[-keep:])


def _version_json(v: Version) -> dict[str, Any]:
    return {"counter": v.counter, "origin": v.origin}


def _version_from(doc: Any) -> Version:
    if isinstance(doc, int):  # schema 1: a bare counter
        return Version(doc, "")
    return Version(int(doc["counter"]), str(doc["origin"]))


def _to_json(state: RoverState) -> dict[str, Any]:
    return {
        "schema": SCHEMA,
        "target": state.target.to_json() if state.target else None,
        "target_version": _version_json(state.target_version),
        "markers": [asdict(m) for m in state.markers],
        "markers_version": _version_json(state.markers_version),
        "command": asdict(state.command),
        "detections": [asdict(d) for d in state.detections],
        "obstacles": None if state.obstacles is None else [
            {"id": o.id, "polygon": [list(p) for p in o.polygon]} for o in state.obstacles],
        "obstacles_version": _version_json(state.obstacles_version),
        "inbox": None if state.inbox is None else asdict(state.inbox),
        "coverage": None if state.coverage is None else state.coverage.to_json(),
    }


def _from_json(doc: Mapping[str, Any]) -> RoverState:
    """Read schema 2, or migrate schema 1 (integer versions, no tombstones)."""
    if doc.get("schema") not in (1, SCHEMA):
        raise ValueError(f"unsupported state schema {doc.get('schema')!r}")
    t = doc.get("target")
    return RoverState(
        target=TargetRecord.from_json(t) if t is not None else None,
        target_version=_version_from(doc["target_version"]),
        markers=tuple(MarkerRecord(**m) for m in doc["markers"]),
        markers_version=_version_from(doc["markers_version"]),
        command=CommandState(**doc["command"]),
        detections=tuple(DetectionRecord(**d) for d in doc.get("detections", ())),
        obstacles=None if doc.get("obstacles") is None else tuple(
            ObstacleRecord(str(o["id"]), tuple((float(x), float(y)) for x, y in o["polygon"])) for o in doc["obstacles"]),
        obstacles_version=_version_from(doc.get("obstacles_version", 0)),
        inbox=None if doc.get("inbox") is None else InboxStamp(
            str(doc["inbox"]["name"]), str(doc["inbox"]["digest"]), int(doc["inbox"]["mtime_ns"])),
        coverage=None if doc.get("coverage") is None else CoverageRecord.from_json(doc["coverage"]),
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
