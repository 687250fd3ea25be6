"""What the local planner adds to a rover's control tick, behind ``rover-agent bench
--planner-tick [--planner-seconds SECONDS]`` (one JSON object).

One in-process rover (sim driver, 10 Hz, 5x time) on the embedded 200 m x 120 m field, steered
towards its east edge, run three times for SECONDS (default 20) each: with no buildings and
nobody near (the planner is never called), with six buildings in the way, and ``crowded``:
no buildings, but eight teammates 3-6 m around it wherever it drives, each heard twice a
second as a heartbeat would tell it (the dynamic window among close neighbours on every tick,
the case of a swarm gathered on a small drawing). For each run: the tick duration
(``status.loop.duration_ms``: the control work of a tick, planner included) and the planner's
own share (``status.planner.duration_ms``), p50/p99/max in milliseconds.

Its numbers are for people, not assertions; ``planner_tick_ms`` of the micro-benchmarks is the
planner alone, outside a rover.
"""

from __future__ import annotations

import asyncio
import math
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from rover_agent.config import DEFAULT_FIELD, RoverConfig
from rover_agent.control.field import GeoProjector
from rover_agent.rover import Rover, make_driver

# The embedded field's south-west corner: the origin its x/y are measured from.
_FIELD = GeoProjector(DEFAULT_FIELD["sw_lat"], DEFAULT_FIELD["sw_lon"])


def geo(x: float, y: float) -> list[float]:
    """[lat, lon] of the point x m east and y m north of the embedded field's south-west corner."""
    lat, lon = _FIELD.to_geodetic(x, y)
    return [lat, lon]


def six_buildings() -> list[dict[str, Any]]:
    corners = [(25, 6), (60, 60), (100, 20), (140, 70), (40, 80), (160, 10)]
    return [{"id": f"b{i}", "polygon": [geo(x, y), geo(x + 12, y), geo(x + 12, y + 25), geo(x, y + 25)]}
            for i, (x, y) in enumerate(corners)]


CROWD = 8  # teammates around the rover in the crowded run
CROWD_HZ = 2.0  # how often each is heard (the gossip's heartbeat rate)


async def crowd(rover: Rover, stop: asyncio.Event) -> None:
    """Keep ``CROWD`` teammates 3-6 m around the rover, slowly circling it, fresh at ``CROWD_HZ``."""
    K = rover.basis.K
    ck = np.zeros((K, K))
    ck[0, 0] = 1.0
    t0 = asyncio.get_running_loop().time()
    while not stop.is_set():
        pos = rover.status()["position"]
        t = asyncio.get_running_loop().time() - t0
        for i in range(CROWD):
            angle = 2.0 * math.pi * i / CROWD + 0.2 * t
            radius = 3.0 + 3.0 * (i % 3) / 2.0
            rover.peers.update(f"crowd-{i}", team=rover.config.team, ck=ck, target_version=rover.state.target_version,
                               position=(pos["x"] + radius * math.cos(angle), pos["y"] + radius * math.sin(angle)),
                               velocity=(-0.2 * radius * math.sin(angle), 0.2 * radius * math.cos(angle)),
                               duration_s=t)
        await asyncio.sleep(1.0 / CROWD_HZ)


async def one_run(state_dir: Path, obstacles: list[dict[str, Any]], seconds: float, crowded: bool = False) -> dict[str, Any]:
    home = geo(8, 20)
    config = RoverConfig(id="m", state_dir=state_dir, control_rate_hz=10, sim_time_scale=5.0, home_lat=home[0],
                         home_lon=home[1], obstacles=obstacles)
    rover = Rover(config, make_driver(config), state_dir)
    width, height = 20, 12
    attract = [1 if c >= width - 3 else 0 for _ in range(height) for c in range(width)]
    task = asyncio.create_task(rover.run())
    await asyncio.sleep(0.3)
    await rover.apply_target({"drawing": {"width": width, "height": height, "attract": attract}})
    stop = asyncio.Event()
    neighbours = asyncio.create_task(crowd(rover, stop)) if crowded else None
    await asyncio.sleep(seconds)
    status = rover.status()
    stop.set()
    if neighbours is not None:
        await neighbours
    rover.request_stop()
    await task
    return {"tick_ms": status["loop"]["duration_ms"], "ticks": status["loop"]["ticks"],
            "planner_ms": status["planner"]["duration_ms"], "planner_ticks": status["planner"]["ticks"]}


async def measure(seconds: float) -> dict[str, Any]:
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name, obstacles, crowded in (("no_buildings", [], False), ("six_buildings", six_buildings(), False),
                                         ("crowded", [], True)):
            d = Path(tmp) / name
            d.mkdir()
            out[name] = await one_run(d, obstacles, seconds, crowded)
    return out


def figures(seconds: float = 20.0) -> dict[str, Any]:
    """The three runs of ``seconds`` each, one after the other, in a loop of this process's own."""
    return asyncio.run(measure(seconds))
