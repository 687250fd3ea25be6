"""A restarted rover carries on its coverage: the sums are saved with the state and restored."""

from __future__ import annotations

import asyncio
import json
import time
from pathlib import Path
from typing import Any

import numpy as np
import pymap3d
import pytest

from rover_agent.config import RoverConfig
from rover_agent.rover import Rover, make_driver

DRAWING = {"drawing": {"width": 4, "height": 2, "attract": [0, 0, 1, 1, 0, 0, 1, 1], "repel": [0] * 8}}


def make_rover(state_dir: Path) -> Rover:
    ne_lat, ne_lon, _ = pymap3d.enu2geodetic(60.0, 40.0, 0.0, 40.08, -88.22, 0.0)
    config = RoverConfig(id="r1", team="blue", state_dir=state_dir, control_rate_hz=20, sim_time_scale=10.0,
                         sw_lat=40.08, sw_lon=-88.22, ne_lat=float(ne_lat), ne_lon=float(ne_lon))
    return Rover(config, make_driver(config), state_dir)


async def drive(rover: Rover, seconds_of_coverage: float, target: dict[str, Any] | None = None) -> None:
    """Run the rover until its own coverage spans ``seconds_of_coverage``, then stop it."""
    task = asyncio.create_task(rover.run())
    try:
        if target is not None:
            assert (await rover.apply_target(target)).applied
        deadline = time.monotonic() + 20.0
        while rover.control.coverage_duration < seconds_of_coverage:
            assert time.monotonic() < deadline, "coverage did not build up"
            await asyncio.sleep(0.05)
    finally:
        rover.request_stop()
        assert await asyncio.wait_for(task, 5.0) == 0


@pytest.mark.asyncio
async def test_coverage_sums_survive_a_restart(tmp_path: Path) -> None:
    first = make_rover(tmp_path)
    await drive(first, 5.0, DRAWING)
    saved = json.loads((tmp_path / "state.json").read_text())["coverage"]
    assert saved["target_version"] == {"counter": 1, "origin": "r1"} and saved["duration"] >= 5.0
    duration = first.control.coverage_duration
    ck = first.control.own_ck()
    assert ck is not None

    again = make_rover(tmp_path)
    try:
        # Restored before the first tick: the heartbeat carries the saved share at once.
        assert again.control.coverage_duration == pytest.approx(duration)
        assert np.allclose(again.control.own_ck(), ck)
        assert again.local_state().coverage_s == pytest.approx(duration)
    finally:
        again.log.close()
    await drive(again, duration + 2.0)  # it carries on from there, not from zero
    assert again.control.coverage_duration >= duration + 2.0


@pytest.mark.asyncio
async def test_sums_of_another_target_are_not_restored(tmp_path: Path) -> None:
    first = make_rover(tmp_path)
    await drive(first, 3.0, DRAWING)
    second = make_rover(tmp_path)
    task = asyncio.create_task(second.run())
    try:
        assert (await second.apply_target({"grid": {"width": 1, "height": 1, "data": [1.0]}})).applied
        assert second.control.coverage_duration == 0.0  # a new target restarts coverage
    finally:
        second.request_stop()
        assert await asyncio.wait_for(task, 5.0) == 0
    third = make_rover(tmp_path)
    try:
        saved = third.state.coverage
        assert saved is None or saved.target_version == third.state.target_version
        assert third.control.coverage_duration == (0.0 if saved is None else pytest.approx(saved.duration))
    finally:
        third.log.close()
