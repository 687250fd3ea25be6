"""A target as kept: the check of a ``PUT /api/target`` body, and the body given back."""

from __future__ import annotations

import pytest

from rover_agent.state import parse_target


def test_grid_target_and_body() -> None:
    body = {"grid": {"width": 2, "height": 2, "data": [0, 1, 2, 3]}, "team": "blue"}
    rec = parse_target(body, version=1, origin="x")
    assert rec.kind == "grid" and rec.data is not None
    assert rec.data.tolist() == [[0.0, 1.0], [2.0, 3.0]] and rec.team == "blue"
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
