"""``state.json``: the saved state read back as it was saved, a corrupt file set aside, and a
schema-1 file migrated."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from rover_agent.safety import CommandState
from rover_agent.state import DetectionRecord, MarkerRecord, RoverState, StateStore, TargetRecord, parse_target
from rover_agent.testing import drawing
from rover_agent.vocabulary import Version


def test_round_trip(tmp_path: Path) -> None:
    store = StateStore(tmp_path)
    assert store.load() == RoverState()
    target = parse_target(drawing(), version=3, origin="op", received_at=12.5)
    state = RoverState(target=target, target_version=Version(3, "op"),
                       markers=(MarkerRecord("m1", "dd", 3.0, 4.0, 2.0, "op", 2),
                                MarkerRecord("m0", "ee", 1.0, 1.0, 1.0, "op", 1, removed=True)),
                       markers_version=Version(2, "op"), command=CommandState("stop", 7, "op"),
                       detections=(DetectionRecord("r2", 17, "ee", 5.0, 6.0, 40.0, -88.0, 1, "r2"),))
    store.save(state)
    assert store.load() == state
    assert store.load().target.digest == target.digest  # type: ignore[union-attr]


def test_corrupt_state_is_set_aside(tmp_path: Path) -> None:
    (tmp_path / "state.json").write_text("{not json")
    assert StateStore(tmp_path).load() == RoverState()
    assert any(p.name.startswith("state.json.corrupt-") for p in tmp_path.iterdir())


def test_coefficient_target_round_trip(tmp_path: Path) -> None:
    """A target adopted from a peer keeps phi_k and the field lengths, not a grid."""
    phik = np.arange(100, dtype=np.float64).reshape(10, 10) / 100.0
    rec = TargetRecord(4, "r2", "coefficients", phik=phik, lengths=(60.0, 40.0), team="blue", source="gossip:r3")
    store = StateStore(tmp_path)
    store.save(RoverState(target=rec, target_version=rec.lamport))
    back = store.load().target
    assert back == rec and back is not None and np.array_equal(back.phik, phik) and back.lengths == (60.0, 40.0)
    assert back.body()["coefficients"]["K"] == 10


def test_schema_1_state_is_migrated(tmp_path: Path) -> None:
    doc = {"schema": 1, "target": None, "target_version": 5, "markers": [], "markers_version": 2,
           "command": {"kind": "stop", "version": 3, "origin": "op"}}
    (tmp_path / "state.json").write_text(json.dumps(doc))
    state = StateStore(tmp_path).load()
    assert state.target_version == Version(5, "") and state.markers_version == Version(2, "")
    assert state.command == CommandState("stop", 3, "op")
