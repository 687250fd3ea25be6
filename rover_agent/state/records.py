"""The saved state's other records (markers, detections, buildings, the inbox stamp, the
coverage sums) and ``RoverState``, the one value that holds everything a rover restores."""

from __future__ import annotations

import hashlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from ..safety import CommandState
from ..vocabulary import Version, marker_kind_of
from .encoding import decode_array, encode_array, version_from, version_json
from .target import TargetRecord

FloatArray = NDArray[np.float64]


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
        return {"target_version": version_json(self.target_version), "K": K, "integral": encode_array(self.integral),
                "duration": float(self.duration), "saved_at": float(self.saved_at)}

    @classmethod
    def from_json(cls, doc: Mapping[str, Any]) -> CoverageRecord:
        K = int(doc["K"])
        if not 1 <= K <= 64:
            raise ValueError(f"coverage K = {K}")
        integral = decode_array(str(doc["integral"]), (K, K), mask=False)
        duration = float(doc["duration"])
        if not (np.all(np.isfinite(integral)) and duration >= 0 and np.isfinite(duration)):
            raise ValueError("coverage sums are not finite")
        return cls(version_from(doc["target_version"]), integral, duration, float(doc.get("saved_at", 0.0)))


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
