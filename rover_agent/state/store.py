"""``state.json``: the schema of the saved state and the store that reads and writes it."""

from __future__ import annotations

import json
import logging
import os
import time
from collections.abc import Mapping
from dataclasses import asdict
from pathlib import Path
from typing import Any

from ..safety import CommandState
from .atomic import atomic_write
from .encoding import version_from, version_json
from .records import CoverageRecord, DetectionRecord, InboxStamp, MarkerRecord, ObstacleRecord, RoverState
from .target import TargetRecord

log = logging.getLogger(__name__)

SCHEMA = 2  # 2: Lamport versions (counter, origin), marker tombstones, detections, obstacles, inbox, coverage (optional keys)


def _to_json(state: RoverState) -> dict[str, Any]:
    return {
        "schema": SCHEMA,
        "target": state.target.to_json() if state.target else None,
        "target_version": version_json(state.target_version),
        "markers": [asdict(m) for m in state.markers],
        "markers_version": version_json(state.markers_version),
        "command": asdict(state.command),
        "detections": [asdict(d) for d in state.detections],
        "obstacles": None if state.obstacles is None else [
            {"id": o.id, "polygon": [list(p) for p in o.polygon]} for o in state.obstacles],
        "obstacles_version": version_json(state.obstacles_version),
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
        target_version=version_from(doc["target_version"]),
        markers=tuple(MarkerRecord(**m) for m in doc["markers"]),
        markers_version=version_from(doc["markers_version"]),
        command=CommandState(**doc["command"]),
        detections=tuple(DetectionRecord(**d) for d in doc.get("detections", ())),
        obstacles=None if doc.get("obstacles") is None else tuple(
            ObstacleRecord(str(o["id"]), tuple((float(x), float(y)) for x, y in o["polygon"])) for o in doc["obstacles"]),
        obstacles_version=version_from(doc.get("obstacles_version", 0)),
        inbox=None if doc.get("inbox") is None else InboxStamp(
            str(doc["inbox"]["name"]), str(doc["inbox"]["digest"]), int(doc["inbox"]["mtime_ns"])),
        coverage=None if doc.get("coverage") is None else CoverageRecord.from_json(doc["coverage"]),
    )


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
