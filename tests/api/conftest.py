"""Fixtures of the API tests: a real rover serving the real API.

``live`` (one per module, to keep the suite quick: tests compare against the state they
found, not a fresh one) runs the rover and its API in a background thread's loop, as the
browser tests do, so tests use ordinary synchronous clients (``http``) over loopback.
``served`` is a rover wired as the daemon wires it (``attach(rover)``, then ``run()``) in the
test's own loop, for async tests; it is stopped and awaited at teardown.
"""

from __future__ import annotations

import asyncio
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import httpx
import pytest
import pytest_asyncio

from rover_agent.api import ApiSettings, attach
from rover_agent.config import RoverConfig
from rover_agent.rover import Rover, make_driver
from tests.conftest import RunningRovers, field_corners
from tests.live_rover import LiveRover, free_port

TOKEN = "test-token-0123456789"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
__all__ = ["AUTH", "TOKEN", "Live", "Served", "free_port"]


class Live(LiveRover):
    """The API tests' rover: a small 60 m x 40 m field, its sim running ten times real time."""

    defaults: ClassVar[dict[str, Any]] = dict(control_rate_hz=20, sim_time_scale=10.0, **field_corners(60, 40))

    def __init__(self, state_dir: Path, *, token: str | None = TOKEN, settings: ApiSettings | None = None,
                 **overrides: Any) -> None:
        super().__init__(state_dir, token=token, settings=settings, **overrides)

    def target_key(self) -> tuple[Any, ...]:
        """What must stay the same when an input is refused."""
        s = self.rover.state
        t = s.target
        return (s.target_version, None if t is None else t.digest)


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Live]:
    server = Live(tmp_path_factory.mktemp("rover")).start()
    try:
        yield server
    finally:
        server.stop()


@pytest.fixture(scope="module")
def http(live: Live) -> Iterator[httpx.Client]:
    with httpx.Client(base_url=live.url, timeout=10) as client:
        yield client


@dataclass
class Served:
    """A rover running with its API attached, and where the API answers."""

    rover: Rover
    port: int

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"


@pytest_asyncio.fixture
async def served(tmp_path: Path, rovers: RunningRovers) -> Served:
    """The daemon's wiring in the test's loop: ``attach(rover)`` then ``run()``, up once ``/healthz`` answers."""
    port = free_port()
    config = RoverConfig(id="r9", team="blue", state_dir=tmp_path, http_port=port, token=TOKEN,
                         control_rate_hz=20, **field_corners(60, 40))
    rover = Rover(config, make_driver(config), tmp_path)
    attach(rover)
    rovers.start(rover)
    served = Served(rover, port)
    async with httpx.AsyncClient(base_url=served.url) as c:
        for _ in range(100):
            try:
                if (await c.get("/healthz")).status_code == 200:
                    return served
            except httpx.TransportError:
                pass
            await asyncio.sleep(0.05)
    raise AssertionError(f"the attached API did not answer on port {port}")
