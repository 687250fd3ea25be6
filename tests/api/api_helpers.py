"""Helpers of the API tests: a real rover (sim driver, control loop running) serving the API.

The rover and its API run in a background thread's event loop, wired exactly as the daemon
wires them (``rover.add_task("api", lambda: serve(app, host, port))``); tests talk to it
over loopback with ordinary synchronous clients. One live rover is shared per module to
keep the suite quick, so tests compare against the state they found, not a fresh one.
"""

from __future__ import annotations

import asyncio
import socket
import threading
import time
from collections.abc import Coroutine
from pathlib import Path
from typing import Any, TypeVar

import httpx
import pymap3d

from rover_agent.api import ApiSettings, create_app, serve
from rover_agent.config import RoverConfig
from rover_agent.daemon import Rover, make_driver

TOKEN = "test-token-0123456789"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
T = TypeVar("T")


def field_corners(width_m: float, height_m: float, sw: tuple[float, float] = (40.08, -88.22)) -> dict[str, float]:
    ne_lat, ne_lon, _ = pymap3d.enu2geodetic(width_m, height_m, 0.0, sw[0], sw[1], 0.0)
    return {"sw_lat": sw[0], "sw_lon": sw[1], "ne_lat": float(ne_lat), "ne_lon": float(ne_lon)}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def quarter_drawing(width: int = 20, height: int = 12, corner: str = "nw") -> dict[str, Any]:
    """A drawing whose attract stroke fills one quarter; row 0 is north, column 0 west."""
    attract = [0] * (width * height)
    rows = range(height // 2) if corner[0] == "n" else range(height // 2, height)
    cols = range(width // 2) if corner[1] == "w" else range(width // 2, width)
    for r in rows:
        for c in cols:
            attract[r * width + c] = 1
    return {"drawing": {"width": width, "height": height, "attract": attract}}


class Live:
    """One rover with its API on a free loopback port, in its own thread and event loop."""

    def __init__(self, state_dir: Path, *, token: str | None = TOKEN, settings: ApiSettings | None = None,
                 **overrides: Any) -> None:
        cfg: dict[str, Any] = dict(id="r1", team="blue", state_dir=state_dir, control_rate_hz=20,
                                   sim_time_scale=10.0, **field_corners(60, 40))
        cfg.update(overrides)
        config = RoverConfig(**cfg)
        self.rover = Rover(config, make_driver(config), state_dir)
        self.app = create_app(self.rover, token=token, settings=settings)
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.ws_url = f"ws://127.0.0.1:{self.port}/ws"
        self.loop: asyncio.AbstractEventLoop | None = None
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="live-rover", daemon=True)

    @property
    def services(self) -> Any:
        return self.app.state.services

    def _run(self) -> None:
        try:
            asyncio.run(self._main())
        except BaseException as exc:  # noqa: BLE001 - reported to the test thread
            self._error = exc
            self._ready.set()

    async def _main(self) -> None:
        self.loop = asyncio.get_running_loop()
        self.rover.add_task("api", lambda: serve(self.app, "127.0.0.1", self.port))
        self._ready.set()
        await self.rover.run()

    def start(self) -> Live:
        self._thread.start()
        self._ready.wait(10)
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            if self._error is not None:
                raise self._error
            try:
                if httpx.get(self.url + "/healthz", timeout=1).status_code == 200:
                    return self
            except httpx.TransportError:
                pass
            time.sleep(0.05)
        raise AssertionError("API did not come up")

    def stop(self) -> None:
        if self.loop is not None:
            self.loop.call_soon_threadsafe(self.rover.request_stop)
        self._thread.join(10)

    def call(self, coro: Coroutine[Any, Any, T], timeout: float = 10) -> T:
        """Run a coroutine on the rover's loop (where the rover's own methods must run)."""
        assert self.loop is not None
        return asyncio.run_coroutine_threadsafe(coro, self.loop).result(timeout)

    def wait(self, predicate: Any, timeout: float, what: str) -> None:
        deadline = time.monotonic() + timeout
        while not predicate():
            if time.monotonic() > deadline:
                raise AssertionError(f"timed out waiting for {what}")
            time.sleep(0.05)

    def target_key(self) -> tuple[Any, ...]:
        """What must stay the same when an input is refused."""
        s = self.rover.state
        t = s.target
        return (s.target_version, None if t is None else t.digest)
