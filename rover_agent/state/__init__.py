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

Where each part lives: ``target`` (a target as kept, and the check that turns a ``PUT
/api/target`` body into one), ``records`` (markers, detections, buildings, the inbox stamp,
the coverage sums, and ``RoverState`` that holds them all), ``store`` (the file's schema and
``StateStore``), ``atomic`` (the atomic replace every saved file uses), ``encoding`` (how
arrays and versions are written in the file).
"""

from .atomic import atomic_write
from .records import CoverageRecord, DetectionRecord, InboxStamp, MarkerRecord, ObstacleRecord, RoverState
from .store import SCHEMA, StateStore
from .target import TargetKind, TargetRecord, parse_target

__all__ = [
    "SCHEMA", "CoverageRecord", "DetectionRecord", "InboxStamp", "MarkerRecord", "ObstacleRecord",
    "RoverState", "StateStore", "TargetKind", "TargetRecord", "atomic_write", "parse_target",
]
