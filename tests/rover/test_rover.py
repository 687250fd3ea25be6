"""The Rover in one process with the real SimDriver: commands, faults, peers, resets."""

from __future__ import annotations

import asyncio
import json
import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from rover_agent.drivers.sim import SimDriver
from rover_agent.rover import Rover
from rover_agent.testing import drawing
from rover_agent.vocabulary import Version
from tests.conftest import RunningRovers, until
from tests.rover.conftest import MakeRover


def reason(rover: Rover) -> str:
    return rover.status()["safety"]["reason"]


@pytest.mark.asyncio
async def test_no_target_holds_then_target_drives(rover: Rover, tmp_path: Path) -> None:
    await until(lambda: reason(rover) == "no target", 2.0, "hold without a target")
    result = await rover.apply_target(drawing())
    assert result.applied and result.version == 1
    await until(lambda: reason(rover) == "following the controller", 2.0, "driving")
    assert json.loads((tmp_path / "state.json").read_text())["target"]["version"] == 1
    other = await rover.apply_target({**drawing(), "team": "red"})
    assert not other.applied and "team" in other.reason
    old = await rover.apply_target(drawing("sw"), version=Version(1, rover.config.id))
    assert not old.applied and rover.status()["target"]["version"] == 1


@pytest.mark.asyncio
async def test_stop_recall_resume(rover: Rover, tmp_path: Path) -> None:
    await rover.apply_target(drawing())
    await until(lambda: (rover.status()["speed"] or 0) > 1.0, 3.0, "moving")
    assert (await rover.command("stop")).applied
    await until(lambda: rover.status()["speed"] < 0.05, 1.0, "stopped")
    assert rover.status()["command"] == "stop" and reason(rover) == "stopped by operator"
    assert (await rover.command("recall")).applied
    home = rover.limits.home
    await until(lambda: reason(rover) == "recalled: at home", 5.0, "back home")
    pos = rover.status()["position"]
    assert math.hypot(pos["x"] - home[0], pos["y"] - home[1]) <= rover.config.home_tolerance_m + 0.5
    stale = await rover.command("resume", version=Version(1, rover.config.id))
    assert not stale.applied and rover.status()["command"] == "recall"
    assert (await rover.command("resume")).applied
    await until(lambda: reason(rover) == "following the controller", 1.0, "driving again")
    saved = json.loads((tmp_path / "state.json").read_text())["command"]
    assert saved["kind"] == "run" and saved["version"] == 3


@pytest.mark.asyncio
async def test_exception_in_a_tick_is_counted_and_holds_then_recovers(rover: Rover) -> None:
    await rover.apply_target(drawing())
    await until(lambda: reason(rover) == "following the controller", 2.0, "driving")
    real_plan = rover.controller.plan
    failures = {"left": 10}

    def flaky(*args: Any, **kw: Any) -> Any:
        if failures["left"] > 0:
            failures["left"] -= 1
            raise RuntimeError("injected")
        return real_plan(*args, **kw)

    rover.controller.plan = flaky  # type: ignore[method-assign]
    await until(lambda: reason(rover) == "control error: RuntimeError", 1.0, "hold on error")
    await until(lambda: reason(rover) == "following the controller", 2.0, "recovery")
    assert rover.status()["loop"]["errors"] == 10


@pytest.mark.asyncio
async def test_stale_telemetry_holds_until_the_driver_is_back(rover: Rover) -> None:
    await rover.apply_target(drawing())
    await until(lambda: rover.status()["link"] == "up" and reason(rover) == "following the controller", 2.0, "driving")
    assert isinstance(rover.driver, SimDriver)
    rover.driver.fall_silent()
    await until(lambda: reason(rover) == "telemetry stale", 5.0, "hold on stale telemetry")  # 1 s timeout
    assert rover.status()["link"] == "down"
    await rover.driver.connect()
    await until(lambda: reason(rover) == "following the controller", 2.0, "recovery")


@pytest.mark.asyncio
async def test_team_coverage_uses_fresh_teammates_only(make_rover: MakeRover, rovers: RunningRovers) -> None:
    rover = rovers.start(make_rover(dropout_s=60.0, K=10), stop_within=3.0)  # run below the default on purpose
    await rover.apply_target(drawing())
    await until(lambda: rover.control.own_ck() is not None, 2.0, "own coverage")
    ck = rover.control.own_ck()
    now = time.monotonic()
    rover.peer_update("r2", team="blue", ck=ck, target_version=Version(1, ""), position=(10.0, 10.0))
    rover.peer_update("r3", team="blue", ck=ck, target_version=Version(1, ""), stamp=now - 120.0)  # silent > dropout
    rover.peer_update("r4", team="red", ck=ck, target_version=Version(1, ""))  # other team
    rover.peer_update("r5", team="blue", ck=ck, target_version=Version(0, ""))  # older target
    await until(lambda: rover.status()["team_size"] == 2, 1.0, "team of two")
    peers = {p["id"]: p for p in rover.status()["peers"]}
    assert peers["r3"]["lost"] and not peers["r2"]["lost"]
    assert rover.status()["metric"]["K_for_team"] == 4  # two rovers hide from nothing K = 10 sees
    # A team large enough to hide a lattice of visits from K = 10 says so (25 rovers need 12).
    for i in range(23):
        rover.peer_update(f"m{i}", team="blue", ck=ck, target_version=Version(1, ""), position=(20.0 + i, 10.0))
    await until(lambda: rover.status()["team_size"] == 25, 1.0, "team of 25")
    assert rover.status()["metric"]["K"] == 10 and rover.status()["metric"]["K_for_team"] == 12
    # From 64 on a team needs more modes than a message carries: the need is reported as it is.
    for i in range(23, 62):
        rover.peer_update(f"m{i}", team="blue", ck=ck, target_version=Version(1, ""), position=(20.0 + i, 12.0))
    await until(lambda: rover.status()["team_size"] == 64, 1.0, "team of 64")
    assert rover.status()["metric"]["K_for_team"] == 18 > rover.status()["metric"]["K_max"] == 16
    assert rover.status()["metric"]["largest_team"] == 63
    assert peers["r2"]["position"]["x"] == 10.0 and "lat" in peers["r2"]["position"]


@pytest.mark.asyncio
async def test_target_change_resets_coverage_and_metric_max(rover: Rover) -> None:
    await rover.apply_target(drawing())
    await until(lambda: rover.control.coverage_duration > 5.0, 3.0, "coverage building up")
    await until(lambda: (rover.status()["metric"]["normalized"] or 1.0) < 0.95, 3.0, "metric falling")
    # Held while the target changes, so no control tick can start the new coverage before
    # the checks (a tick may run while the change's log row is written).
    assert (await rover.command("stop")).applied
    await rover.apply_target(drawing("sw"))
    assert rover.control.coverage_duration == 0.0
    assert rover.status()["metric"]["normalized"] is None
    resumed = time.monotonic()
    assert (await rover.command("resume")).applied
    await until(lambda: rover.status()["metric"]["normalized"] is not None, 3.0, "metric restarted")
    # Counted from the change, not on from the 5 s before it: at most the simulated time since
    # the resume (a loaded machine may have run a few ticks before this look) and one tick.
    scale, tick = rover.config.sim_time_scale, rover.config.sim_time_scale / rover.config.control_rate_hz
    assert rover.control.coverage_duration <= (time.monotonic() - resumed) * scale + tick


@pytest.mark.asyncio
async def test_markers_persist_and_change_the_target(rover: Rover, rovers: RunningRovers,
                                                     make_rover: MakeRover) -> None:
    await rover.apply_target(drawing())
    before = np.array(rover.phik)
    added = await rover.add_marker("dd", 45.0, 30.0, marker_id="dd1")
    assert added.applied and rover.phik is not None
    assert not np.allclose(before, rover.phik)
    assert (await rover.remove_marker("dd1")).applied and rover.phik is not None
    assert np.allclose(before, rover.phik)
    await rover.add_marker("ee", 10.0, 10.0, marker_id="ee1")
    await rovers.stop(rover)

    again = make_rover()
    assert [m.id for m in again.state.live_markers] == ["ee1"] and again.state.markers_version.counter == 3
    assert [m.id for m in again.state.markers if m.removed] == ["dd1"]  # the removal is kept as a tombstone


@pytest.mark.asyncio
async def test_geofence_holds_a_rover_pushed_at_the_wall(rover: Rover, rovers: RunningRovers) -> None:
    """A controller that only ever says 'north-east, full speed' still leaves the rover inside."""
    xs: list[tuple[float, float]] = []
    H = rover.config.horizon

    def push(*args: Any, **kw: Any) -> Any:
        return np.tile(np.array([1.5, 1.5]), (1, H, 1))

    rover.controller.plan = push  # type: ignore[method-assign]
    await rover.apply_target(drawing())
    deadline = time.monotonic() + 4.0  # 40 simulated seconds: ~85 m of driving if unchecked
    while time.monotonic() < deadline:
        pos = rover.status()["position"]
        if pos:
            xs.append((pos["x"], pos["y"]))
        await asyncio.sleep(0.02)
    await rovers.stop(rover)

    L1, L2 = rover.field.lengths
    p = np.array(xs)
    assert p[:, 0].max() <= L1 + 0.25 and p[:, 1].max() <= L2 + 0.25
    assert p[-1, 0] > L1 - 1.0 and p[-1, 1] > L2 - 1.0  # it did get pushed into the corner


@pytest.mark.asyncio
async def test_rover_found_outside_is_driven_back_in(rover: Rover) -> None:
    await rover.apply_target(drawing())
    await until(lambda: reason(rover) == "following the controller", 2.0, "driving")
    L1, _ = rover.field.lengths
    rover.driver.model.east = L1 + 8.0  # type: ignore[attr-defined]  # e.g. towed out, or a GPS jump
    await until(lambda: reason(rover) == "outside the field: returning", 1.0, "recovery mode")
    await until(lambda: reason(rover) == "following the controller", 4.0, "back inside")
    assert rover.status()["position"]["x"] <= L1 + 0.25


@pytest.mark.asyncio
async def test_a_failing_critical_task_is_counted_holds_and_is_restarted(make_rover: MakeRover,
                                                                         rovers: RunningRovers) -> None:
    runs = {"n": 0}
    driving = asyncio.Event()  # the first run fails once the rover is seen driving, however long that took

    async def flaky_link() -> None:
        runs["n"] += 1
        if runs["n"] == 1:
            await driving.wait()
            raise ConnectionError("injected")
        await asyncio.Event().wait()

    rover = make_rover()
    rover.add_task("uplink", flaky_link, critical=True)
    rovers.start(rover, stop_within=3.0)
    await rover.apply_target(drawing())
    await until(lambda: reason(rover) == "following the controller", 5.0, "driving")
    driving.set()
    await until(lambda: reason(rover) == "fault: uplink", 2.0, "hold while the task is down")
    assert rover.status()["faults"] == {"task:uplink": 1}
    await until(lambda: reason(rover) == "following the controller", 2.0, "recovery after restart")
    assert runs["n"] == 2


@pytest.mark.asyncio
async def test_inbox_applies_commands_and_sets_bad_files_aside(rover: Rover, tmp_path: Path) -> None:
    inbox = tmp_path / "inbox"
    await until(inbox.exists, 2.0, "inbox created")
    (inbox / "a.json").write_text(json.dumps({"command": "stop"}))
    (inbox / "b.json").write_text(json.dumps({"command": "dance"}))
    (inbox / "c.json").write_text("{broken")
    await until(lambda: not list(inbox.glob("*.json")), 2.0, "inbox drained")
    assert rover.status()["command"] == "stop"
    assert sorted(p.name for p in inbox.iterdir()) == ["b.rejected", "c.rejected"]
