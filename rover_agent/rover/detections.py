"""The detections book: tags this rover's sensors saw, and those its teammates report.

One record per (detector, tag): a newer sighting of the same tag replaces the older one.
A rover's own detections are versioned by itself; a teammate's are adopted when newer.
"""

from __future__ import annotations

import logging

from ..comms.wire import DetectionMsg
from ..config import RoverConfig
from ..control import Marker
from ..control.field import Field
from ..state import DetectionRecord
from ..vocabulary import next_version
from .ledger import ChangeResult, Ledger

logger = logging.getLogger("rover_agent.rover")


class DetectionBook:
    """The detections this rover holds, its own and its team's."""

    def __init__(self, config: RoverConfig, field: Field, ledger: Ledger) -> None:
        self.config = config
        self.field = field
        self._ledger = ledger

    def _find(self, detector: str, tag_id: int) -> DetectionRecord | None:
        return next((d for d in self._ledger.state.detections if (d.detector, d.tag_id) == (detector, tag_id)), None)

    async def add(self, tag_id: int, kind: str, x: float, y: float) -> ChangeResult:
        """This rover saw tag ``tag_id`` (an ``ee`` or ``dd``) at field metres (x, y)."""
        Marker(kind, x, y)  # type: ignore[arg-type]  # validates kind and finiteness
        ledger = self._ledger
        async with ledger.lock:
            old = self._find(self.config.id, tag_id)
            v = next_version(old.lamport if old else None, self.config.id)
            lat, lon = (float(c) for c in self.field.to_geodetic([x, y]))
            rec = DetectionRecord(self.config.id, int(tag_id), kind, float(x), float(y), lat, lon,  # type: ignore[arg-type]
                                  v.counter, v.origin)
            await ledger.commit(ledger.state.with_detection(rec))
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
                                  msg.version.counter, msg.version.origin)
            await ledger.commit(ledger.state.with_detection(rec))
        await self._log(rec)
        return True

    async def _log(self, rec: DetectionRecord) -> None:
        await self._ledger.record(self._ledger.log.record_detection(
            action="detect", marker_id=f"{rec.detector}/{rec.tag_id}", kind=rec.kind, x=rec.x, y=rec.y, lat=rec.lat,
            lon=rec.lon, weight=None, origin=rec.detector))

    def msg(self, d: DetectionRecord) -> DetectionMsg:
        return DetectionMsg(sender=self.config.id, team=self.config.team, version=d.lamport, tag_id=d.tag_id,
                            kind=d.kind, x=d.x, y=d.y, lat=d.lat, lon=d.lon, detector=d.detector)

    def msgs(self) -> list[DetectionMsg]:
        return [self.msg(d) for d in self._ledger.state.detections]
