"""The ASGI layers in front of the routes: the body limit and the ``GET /api/status`` fast path."""

from __future__ import annotations

from typing import TYPE_CHECKING

from fastapi.responses import JSONResponse
from starlette.types import ASGIApp, Message, Receive, Scope, Send

if TYPE_CHECKING:
    from .services import Services


class BodyLimit:
    """Refuse request bodies over ``limit`` bytes with 413, before they are buffered whole.

    A declared Content-Length is checked at once; a chunked body is counted as it streams.
    """

    def __init__(self, app: ASGIApp, limit: int) -> None:
        self.app = app
        self.limit = limit

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        for name, value in scope.get("headers", ()):
            if name == b"content-length":
                try:
                    declared = int(value)
                except ValueError:
                    declared = 0
                if declared > self.limit:
                    await self._refuse(scope, receive, send, declared)
                    return
        seen = 0
        started = False

        async def limited() -> Message:
            nonlocal seen
            msg = await receive()
            if msg["type"] == "http.request":
                seen += len(msg.get("body", b""))
                if seen > self.limit:
                    raise _TooLarge
            return msg

        async def tracking_send(msg: Message) -> None:
            nonlocal started
            started = started or msg["type"] == "http.response.start"
            await send(msg)

        try:
            await self.app(scope, limited, tracking_send)
        except _TooLarge:
            if not started:
                await self._refuse(scope, receive, send, seen)

    async def _refuse(self, scope: Scope, receive: Receive, send: Send, size: int) -> None:
        resp = JSONResponse({"detail": f"body of {size} bytes exceeds the limit of {self.limit} bytes", "errors": []},
                            status_code=413)
        await resp(scope, receive, send)


class _TooLarge(Exception):
    pass


class StatusFastPath:
    """``GET /api/status`` answered with the shared body (``Services.status_json``) before
    routing.

    At a thousand polls a second, routing, dependency resolution and a response object per
    request cost the event loop -- which the control loop shares -- more than the answer
    itself, and a busier daemon is preempted more often mid-tick on a loaded machine. The
    route stays for the OpenAPI document and answers the same bytes.
    """

    def __init__(self, app: ASGIApp, services: Services) -> None:
        self.app = app
        self.services = services

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or scope["path"] != "/api/status" or scope["method"] != "GET":
            await self.app(scope, receive, send)
            return
        body = self.services.status_json()
        await send({"type": "http.response.start", "status": 200,
                    "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode())]})
        await send({"type": "http.response.body", "body": body})
