"""The swarm's messages: what a rover tells its team, as typed values.

``wire`` turns them into datagrams and back; ``gossip`` decides when to send which. Each
versioned message (target, marker, detection, command, obstacle set) carries a Lamport
``Version``; a receiver adopts it only when it is newer than what it holds.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, ClassVar, TypeAlias

from ..vocabulary import CommandWord, MarkerKind, Version, marker_kind_of

if TYPE_CHECKING:
    from .coefficients import Coefficients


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
    ck: tuple[float, ...] | Coefficients = ()  # K*K, row-major in (k1, k2)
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
    datagrams while K*K 16-bit coefficients always fit in one. ``cleared`` means "no target" at this
    version (phik then empty)."""

    KIND: ClassVar[Kind] = Kind.TARGET

    version: Version
    K: int
    lengths: tuple[float, float]  # the field's L1, L2 the coefficients were computed for
    phik: tuple[float, ...] | Coefficients = ()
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
        object.__setattr__(self, "marker_kind", marker_kind_of(self.kind, self.marker_kind))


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
