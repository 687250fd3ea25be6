"""A restarted rover carries on its coverage: the sums are saved with the state and restored."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from rover_agent.rover import Rover
from tests.conftest import RunningRovers, until
from tests.rover.conftest import MakeRover

DRAWING = {"drawing": {"width": 4, "height": 2, "attract": [0, 0, 1, 1, 0, 0, 1, 1], "repel": [0] * 8}}


async def drive(rovers: RunningRovers, rover: Rover, seconds_of_coverage: float,
                target: dict[str, Any] | None = None) -> None:
    """Run the rover until its own coverage spans ``seconds_of_coverage``, then stop it."""
    rovers.start(rover)
    if target is not None:
        assert (await rover.apply_target(target)).applied
    await until(lambda: rover.control.coverage_duration >= seconds_of_coverage, 20.0, "coverage building up")
    await rovers.stop(rover)


@pytest.mark.asyncio
async def test_coverage_sums_survive_a_restart(tmp_path: Path, make_rover: MakeRover, rovers: RunningRovers) -> None:
    first = make_rover()
    await drive(rovers, first, 5.0, DRAWING)
    saved = json.loads((tmp_path / "state.json").read_text())["coverage"]
    assert saved["target_version"] == {"counter": 1, "origin": "r1"} and saved["duration"] >= 5.0
    duration = first.control.coverage_duration
    ck = first.control.own_ck()
    assert ck is not None

    again = make_rover()
    # Restored before the first tick: the heartbeat carries the saved share at once.
    assert again.control.coverage_duration == pytest.approx(duration)
    assert np.allclose(again.control.own_ck(), ck)
    assert again.local_state().coverage_s == pytest.approx(duration)
    await drive(rovers, again, duration + 2.0)  # it carries on from there, not from zero
    assert again.control.coverage_duration >= duration + 2.0


@pytest.mark.asyncio
async def test_sums_of_another_target_are_not_restored(make_rover: MakeRover, rovers: RunningRovers) -> None:
    await drive(rovers, make_rover(), 3.0, DRAWING)
    second = rovers.start(make_rover())
    assert (await second.apply_target({"grid": {"width": 1, "height": 1, "data": [1.0]}})).applied
    assert second.state.coverage is None  # the saved sums went with the old target
    await rovers.stop(second)
    third = make_rover()
    saved = third.state.coverage
    assert saved is None or saved.target_version == third.state.target_version
    assert third.control.coverage_duration == (0.0 if saved is None else pytest.approx(saved.duration))
