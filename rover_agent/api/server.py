"""Serving the app inside the daemon's own event loop.

The rover runs one asyncio task group; the API is one more task in it, not a thread or a
process, so routes call the rover directly and a change is applied by the same loop that
runs the controller. uvicorn therefore must not install signal handlers (the daemon owns
SIGINT/SIGTERM and cancels the task) nor start its own loop.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import sys
from typing import TYPE_CHECKING

import uvicorn
from fastapi import FastAPI

from ..pulse import next_on_grid
from .settings import is_loopback
from .tls import TlsMaterial, load, self_signed

if TYPE_CHECKING:
    from ..rover import Rover

log = logging.getLogger("rover_agent.api")


class _Server(uvicorn.Server):
    """A uvicorn server that leaves signals to its host and wakes once a second, not ten times.

    uvicorn's own main loop sleeps 0.1 s between looks at ``should_exit``. On a node running
    dozens of rovers to a core every wakeup of every daemon costs, so this one sleeps until
    asked to exit or until the next second of the rover's wakeup grid (``pulse``; the
    resolution of the Date header it refreshes), which falls in a control tick's wakeup
    wherever a second is a whole number of control periods (10 Hz, the default), and hands
    uvicorn's per-tick check the counter it expects once a second.
    """

    def __init__(self, config: uvicorn.Config, *, wake_phase_s: float = 0.0) -> None:
        self._exit_asked = asyncio.Event()
        self._wake_phase_s = wake_phase_s
        super().__init__(config)

    @property
    def should_exit(self) -> bool:
        return self._exit_asked.is_set()

    @should_exit.setter
    def should_exit(self, value: bool) -> None:
        if value:
            self._exit_asked.set()
        else:
            self._exit_asked.clear()

    @contextlib.contextmanager
    def capture_signals(self):  # type: ignore[no-untyped-def]
        yield

    async def main_loop(self) -> None:
        loop = asyncio.get_running_loop()
        counter = 0
        while not await self.on_tick(counter):
            counter = (counter + 10) % 864000
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout_at(next_on_grid(loop.time(), self._wake_phase_s, 1.0)):
                    await self._exit_asked.wait()


def make_server(app: FastAPI, host: str, port: int, *, log_level: str = "warning",
                tls: TlsMaterial | None = None, wake_phase_s: float = 0.0) -> uvicorn.Server:
    config = uvicorn.Config(
        app, host=host, port=port, lifespan="on", log_level=log_level, access_log=False,
        # Every client gets the same pushes: compressing each copy per connection would cost
        # the event loop (and so the control loop) more than the bytes it saves on a LAN.
        ws_max_size=4 * 1024 * 1024, ws_ping_interval=20.0, ws_ping_timeout=20.0, ws_per_message_deflate=False,
        timeout_graceful_shutdown=2, server_header=False,
        ssl_certfile=None if tls is None else str(tls.cert), ssl_keyfile=None if tls is None else str(tls.key),
    )
    return _Server(config, wake_phase_s=wake_phase_s)


async def _serve_once(server: uvicorn.Server, host: str, port: int) -> None:
    try:
        await server.serve()
    except SystemExit:
        # uvicorn exits the process when it cannot bind or its lifespan fails; inside the
        # daemon that must be an ordinary, supervised failure of this one task instead.
        raise OSError(f"operator API could not start on {host}:{port} (address in use?)") from None
    if not server.started:
        raise OSError(f"operator API could not listen on {host}:{port}")


async def serve(app: FastAPI, host: str, port: int, *, log_level: str = "warning",
                tls: TlsMaterial | None = None, wake_phase_s: float = 0.0) -> None:
    """Run the app until cancelled, in the running loop; OSError if it cannot listen.

    On cancellation the server is asked to exit (open websockets closed, at most 2 s of
    grace) and the cancellation then propagates, as a task-group member's should. The
    server runs in its own task so that a cancel lets it shut down instead of cutting it off
    mid-request, and its listening socket is always closed.
    """
    server = make_server(app, host, port, log_level=log_level, tls=tls, wake_phase_s=wake_phase_s)
    task = asyncio.ensure_future(_serve_once(server, host, port))
    try:
        await asyncio.shield(task)
    except asyncio.CancelledError:
        server.should_exit = True
        with contextlib.suppress(BaseException):
            async with asyncio.timeout(3.0):
                await task
        raise
    log.info("operator API on %s:%d stopped", host, port)


def attach(rover: Rover) -> FastAPI:
    """Build the API from ``rover.config`` and register it as the rover's ``api`` task.

    The token comes from the config (``--token`` / ``ROVER_AGENT_TOKEN``); listening beyond
    loopback without one is refused (ValueError) unless ``insecure``. Not a critical task:
    the rover keeps driving its last target if the API fails, and the supervisor restarts it.
    """
    from .app import create_app
    from .settings import ApiSettings, check_bind

    cfg = rover.config
    token = cfg.token.get_secret_value() if cfg.token is not None else None
    check_bind(cfg.http_host, token, cfg.insecure)
    tls = operator_tls(rover)
    if tls is None and not is_loopback(cfg.http_host):
        log.warning("operator API on %s:%d is plain HTTP beyond this host: the bearer token crosses the network in "
                    "clear text (give --tls self-signed or --tls-cert/--tls-key)", cfg.http_host, cfg.http_port)
    settings = ApiSettings(token=token, detection_rules=cfg.rules, allowed_origins=cfg.origins, tls=tls)
    app = create_app(rover, settings=settings)
    rover.add_task("api", lambda: serve(app, cfg.http_host, cfg.http_port, tls=tls, wake_phase_s=rover.wake_phase))
    return app


def operator_tls(rover: Rover) -> TlsMaterial | None:
    """The certificate and key the API serves, checked now (ValueError naming the setting)."""
    cfg = rover.config
    if cfg.tls_cert is not None and cfg.tls_key is not None:
        tls = load(cfg.tls_cert, cfg.tls_key)
    elif cfg.tls == "self-signed":
        tls = self_signed(rover.state_dir, cfg.id, cfg.http_host)
    else:
        return None
    log.info("operator API over HTTPS (%s certificate), SHA-256 fingerprint %s", tls.source, tls.fingerprint_sha256)
    print(f"rover-agent run: {cfg.id} TLS certificate SHA-256 fingerprint {tls.fingerprint_sha256}", file=sys.stderr)
    return tls
