"""The detections book: tags this rover's sensors saw, and those its teammates report.

Every detection is kept and spread to the team, whatever its kind (``ied``, ``hvt``, ...), so an
operator looking at any rover's app sees all of them; one whose kind is, or is mapped to, a
marker kind (``ee``/``dd``) also says so, for the marker it makes. One record per (detector,
tag): a newer sighting of the same tag replaces the older one. A detection is versioned by the
rover that records it; a teammate's is adopted when newer. At most ``MAX_DETECTIONS`` are
kept, the oldest dropped first.
"""

from __future__ import annotations

import logging
import math
import time

from ..comms.wire import DetectionMsg
from ..config import RoverConfig
from ..control.field import Field
from ..safety import is_outside
from ..state import DetectionRecord
from ..vocabulary import DETECTION_KIND, MARKER_KINDS, MAX_DETECTION_KIND, MAX_DETECTIONS, NAME, next_version
from .ledger import ChangeResult, Ledger

logger = logging.getLogger("rover_agent.rover")


class DetectionBook:
    """The detections this rover holds, its own and its team's."""

    def __init__(self, config: RoverConfig, field: Field, ledger: Ledger) -> None:
        self.config = config
        self.field = field
        self._ledger = ledger
        self._msgs: tuple[tuple[DetectionRecord, ...], tuple[DetectionMsg, ...]] = ((), ())

    def _find(self, detector: str, tag_id: int) -> DetectionRecord | None:
        return next((d for d in self._ledger.state.detections if (d.detector, d.tag_id) == (detector, tag_id)), None)

    def check(self, tag_id: int, kind: str, x: float, y: float, marker_kind: str | None, detector: str) -> None:
        """ValueError naming what makes a detection unusable."""
        if isinstance(tag_id, bool) or not isinstance(tag_id, int) or not 0 <= tag_id < 2**32:
            raise ValueError(f"tag id {tag_id!r}: an integer in [0, 2^32)")
        if not DETECTION_KIND.match(kind):
            raise ValueError(f"kind {kind!r}: 1-{MAX_DETECTION_KIND} letters, digits, '.', '_' or '-', "
                             "starting with a letter or digit")
        if marker_kind is not None and marker_kind not in MARKER_KINDS:
            raise ValueError(f"marker kind {marker_kind!r}: expected ee or dd")
        if not NAME.match(detector):
            raise ValueError(f"detector {detector!r}: a rover id")
        if not (math.isfinite(x) and math.isfinite(y)) or is_outside((x, y), self.field.lengths, tol=0.0):
            raise ValueError(f"({x}, {y}) m lies outside the field")

    async def add(self, tag_id: int, kind: str, x: float, y: float, *, marker_kind: str | None = None,
                  detector: str | None = None) -> ChangeResult:
        """Tag ``tag_id`` of ``kind`` was seen at field metres (x, y), by this rover unless
        ``detector`` names another; ValueError for an unusable one."""
        who = detector or self.config.id
        self.check(tag_id, kind, x, y, marker_kind, who)
        ledger = self._ledger
        async with ledger.lock:
            old = self._find(who, tag_id)
            v = next_version(old.lamport if old else None, self.config.id)
            lat, lon = (float(c) for c in self.field.to_geodetic([x, y]))
            rec = DetectionRecord(who, int(tag_id), kind, float(x), float(y), lat, lon, v.counter, v.origin,
                                  marker_kind, time.time())
            await ledger.commit(ledger.state.with_detection(rec, MAX_DETECTIONS))
        await self._log(rec)
        ledger.announce(lambda a: a.announce_detection(self.msg(rec)))
        return ChangeResult.of(True, v)

    async def adopt(self, msg: DetectionMsg) -> bool:
        """Adopt a teammate's detection newer than this rover's record of that tag."""
        if msg.team != self.config.team:
            return False
        detector = msg.detector or msg.sender
        ledger = self._ledger
        async with ledger.lock:
            old = self._find(detector, msg.tag_id)
            if old is not None and msg.version <= old.lamport:
                return False
            rec = DetectionRecord(detector, msg.tag_id, msg.kind, msg.x, msg.y, msg.lat, msg.lon,
                                  msg.version.counter, msg.version.origin, msg.marker_kind, time.time())
            await ledger.commit(ledger.state.with_detection(rec, MAX_DETECTIONS))
        await self._log(rec)
        return True

    async def _log(self, rec: DetectionRecord) -> None:
        await self._ledger.record(self._ledger.log.record_detection(
            action="detect", marker_id=f"{rec.detector}/{rec.tag_id}", kind=rec.kind, x=rec.x, y=rec.y, lat=rec.lat,
            lon=rec.lon, weight=None, origin=rec.detector))

    def msg(self, d: DetectionRecord) -> DetectionMsg:
        return DetectionMsg(sender=self.config.id, team=self.config.team, version=d.lamport, tag_id=d.tag_id,
                            kind=d.kind, x=d.x, y=d.y, lat=d.lat, lon=d.lon, detector=d.detector,
                            marker_kind=d.marker_kind)  # type: ignore[arg-type]  # checked: ee, dd or None

    def msgs(self) -> tuple[DetectionMsg, ...]:
        """Every detection as the swarm carries it, built once per detection set (as
        ``TargetBook.marker_msgs``)."""
        detections = self._ledger.state.detections
        if self._msgs[0] is not detections:
            self._msgs = (detections, tuple(self.msg(d) for d in detections))
        return self._msgs[1]
