"""What the local planner adds to a rover's control tick, behind ``rover-agent bench
--planner-tick [--planner-seconds SECONDS]`` (one JSON object).

One in-process rover (sim driver, 10 Hz, 5x time) on the embedded 200 m x 120 m field, steered
towards its east edge, run twice for SECONDS (default 20) each: once with no buildings (the
planner is never called) and once with six buildings in the way. For each run: the tick
duration (``status.loop.duration_ms``: the control work of a tick, planner included) and the
planner's own share (``status.planner.duration_ms``), p50/p99/max in milliseconds.

Its numbers are for people, not assertions; ``planner_tick_ms`` of the micro-benchmarks is the
planner alone, outside a rover.
"""

from __future__ import annotations

import asyncio
import tempfile
from pathlib import Path
from typing import Any

import pymap3d

from rover_agent.config import DEFAULT_FIELD, RoverConfig
from rover_agent.rover import Rover, make_driver


def geo(x: float, y: float) -> list[float]:
    lat, lon, _ = pymap3d.enu2geodetic(x, y, 0.0, DEFAULT_FIELD["sw_lat"], DEFAULT_FIELD["sw_lon"], 0.0)
    return [float(lat), float(lon)]


def six_buildings() -> list[dict[str, Any]]:
    corners = [(25, 6), (60, 60), (100, 20), (140, 70), (40, 80), (160, 10)]
    return [{"id": f"b{i}", "polygon": [geo(x, y), geo(x + 12, y), geo(x + 12, y + 25), geo(x, y + 25)]}
            for i, (x, y) in enumerate(corners)]


async def one_run(state_dir: Path, obstacles: list[dict[str, Any]], seconds: float) -> dict[str, Any]:
    home = geo(8, 20)
    config = RoverConfig(id="m", state_dir=state_dir, control_rate_hz=10, sim_time_scale=5.0, home_lat=home[0],
                         home_lon=home[1], obstacles=obstacles)
    rover = Rover(config, make_driver(config), state_dir)
    width, height = 20, 12
    attract = [1 if c >= width - 3 else 0 for _ in range(height) for c in range(width)]
    task = asyncio.create_task(rover.run())
    await asyncio.sleep(0.3)
    await rover.apply_target({"drawing": {"width": width, "height": height, "attract": attract}})
    await asyncio.sleep(seconds)
    status = rover.status()
    rover.request_stop()
    await task
    return {"tick_ms": status["loop"]["duration_ms"], "ticks": status["loop"]["ticks"],
            "planner_ms": status["planner"]["duration_ms"], "planner_ticks": status["planner"]["ticks"]}


async def measure(seconds: float) -> dict[str, Any]:
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name, obstacles in (("no_buildings", []), ("six_buildings", six_buildings())):
            d = Path(tmp) / name
            d.mkdir()
            out[name] = await one_run(d, obstacles, seconds)
    return out


def figures(seconds: float = 20.0) -> dict[str, Any]:
    """Both runs of ``seconds`` each, one after the other, in a loop of this process's own."""
    return asyncio.run(measure(seconds))
