"""A real rover (sim driver, control loop running) serving the real API, for tests that talk HTTP.

The rover and its API run in a background thread's event loop, wired exactly as the daemon
wires them (``rover.add_task("api", lambda: serve(app, host, port))``); tests use ordinary
synchronous clients over loopback. The API and browser tests build on this one class.
"""

from __future__ import annotations

import asyncio
import socket
import threading
import time
from collections.abc import Coroutine
from pathlib import Path
from typing import Any, ClassVar, TypeVar

import httpx

from rover_agent.api import ApiSettings, create_app, serve
from rover_agent.config import RoverConfig
from rover_agent.rover import Rover, make_driver

T = TypeVar("T")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class LiveRover:
    """One rover with its API on a loopback port (a free one unless given), in its own thread."""

    defaults: ClassVar[dict[str, Any]] = {}

    def __init__(self, state_dir: Path, *, token: str | None, settings: ApiSettings | None = None,
                 port: int | None = None, **overrides: Any) -> None:
        cfg: dict[str, Any] = dict(id="r1", team="blue", state_dir=state_dir, **self.defaults)
        cfg.update(overrides)
        config = RoverConfig(**cfg)
        self.rover = Rover(config, make_driver(config), state_dir)
        self.app = create_app(self.rover, token=token, settings=settings)
        self.port = port or free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.ws_url = f"ws://127.0.0.1:{self.port}/ws"
        self.loop: asyncio.AbstractEventLoop | None = None
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name=f"live-{config.id}", daemon=True)

    @property
    def services(self) -> Any:
        return self.app.state.services

    def _run(self) -> None:
        try:
            asyncio.run(self._main())
        except BaseException as exc:  # noqa: BLE001 - handed to the test thread, which raises it
            self._error = exc
            self._ready.set()

    async def _main(self) -> None:
        self.loop = asyncio.get_running_loop()
        self.rover.add_task("api", lambda: serve(self.app, "127.0.0.1", self.port))
        self._ready.set()
        await self.rover.run()

    def start(self) -> Any:
        self._thread.start()
        self._ready.wait(10)
        deadline = time.monotonic() + 15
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
        if self.loop is not None and self._thread.is_alive():
            self.loop.call_soon_threadsafe(self.rover.request_stop)
        self._thread.join(10)

    def call(self, coro: Coroutine[Any, Any, T], timeout: float = 10) -> T:
        """Run a coroutine on the rover's loop (where the rover's own methods must run)."""
        assert self.loop is not None
        return asyncio.run_coroutine_threadsafe(coro, self.loop).result(timeout)
