"""The saved state: target parsing, atomic replacement, round trip."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from daemon_helpers import corner_drawing

from rover_agent.safety import CommandState
from rover_agent.state import MarkerRecord, RoverState, StateStore, atomic_write, parse_target


def test_round_trip(tmp_path: Path) -> None:
    store = StateStore(tmp_path)
    assert store.load() == RoverState()
    target = parse_target(corner_drawing(), version=3, origin="op", received_at=12.5)
    state = RoverState(target=target, target_version=3, markers=(MarkerRecord("m1", "dd", 3.0, 4.0, 2.0, "op"),),
                       markers_version=2, command=CommandState("stop", 7, "op"))
    store.save(state)
    assert store.load() == state
    assert store.load().target.digest == target.digest  # type: ignore[union-attr]


def test_grid_target_and_body() -> None:
    body = {"grid": {"width": 2, "height": 2, "data": [0, 1, 2, 3]}, "team": "blue"}
    rec = parse_target(body, version=1, origin="x")
    assert rec.kind == "grid" and rec.data is not None and rec.data.tolist() == [[0.0, 1.0], [2.0, 3.0]] and rec.team == "blue"
    assert rec.body() == {"grid": {"width": 2, "height": 2, "data": [0.0, 1.0, 2.0, 3.0]}, "team": "blue"}


@pytest.mark.parametrize(
    ("body", "message"),
    [
        ({}, "exactly one of"),
        ({"grid": {}, "drawing": {}}, "exactly one of"),
        ({"grid": {"width": 2, "height": 2, "data": [1, 2, 3]}}, "has 3 values"),
        ({"grid": {"width": 0, "height": 2, "data": []}}, "width must be an integer"),
        ({"grid": {"width": 1, "height": 1, "data": ["a"]}}, "only numbers"),
        ({"drawing": {"width": 1, "height": 1, "attract": [2]}}, "only 0 and 1"),
        ({"drawing": {"width": 1, "height": 1}}, "needs an 'attract' or a 'repel'"),
        ({"grid": {"width": 1, "height": 1, "data": [1]}, "colour": "red"}, "unknown keys"),
    ],
)
def test_bad_targets(body: dict[str, object], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        parse_target(body, version=1, origin="x")


def test_atomic_write_leaves_no_temp_and_keeps_old_on_failure(tmp_path: Path) -> None:
    path = tmp_path / "f.json"
    atomic_write(path, b"old")
    atomic_write(path, b"new")
    assert path.read_bytes() == b"new"
    assert os.listdir(tmp_path) == ["f.json"]

    with pytest.raises(TypeError):
        atomic_write(path, "not bytes")  # type: ignore[arg-type]
    assert path.read_bytes() == b"new"
    assert os.listdir(tmp_path) == ["f.json"]


def test_corrupt_state_is_set_aside(tmp_path: Path) -> None:
    (tmp_path / "state.json").write_text("{not json")
    assert StateStore(tmp_path).load() == RoverState()
    assert any(p.name.startswith("state.json.corrupt-") for p in tmp_path.iterdir())
