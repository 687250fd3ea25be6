"""``WS /ws``: the operator's live channel.

The server pushes a ``snapshot`` (every known rover's place and state, the metric, the
versions in force) about 5 times a second and the team's ``reconstruction`` about every
2 s; the client sends ``deploy`` / ``clear`` / ``marker`` / ``obstacle`` / ``stop`` /
``recall`` / ``resume`` and gets an ``ack`` (with the version now in force) or an ``error`` with the
reason for each. A malformed message is answered with an error; the connection stays.

Why a hub with bounded queues: a snapshot is built and encoded once per period whatever
the number of clients, and handed to each client's own queue without waiting. A client
that does not keep up fills its queue (or takes longer than ``send_timeout_s`` for one
message) and is dropped; nothing any client does can make the broadcaster -- let alone
the control loop sharing this event loop -- wait.

Authentication: when a token is configured, give it as ``?token=...`` or as the first
message ``{"type": "auth", "token": "..."}`` within ``auth_timeout_s``. Origin is checked
against the allow-list before the handshake completes.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import time
from dataclasses import dataclass, field
from typing import Any

from pydantic import ValidationError
from starlette.websockets import WebSocket, WebSocketDisconnect, WebSocketState

from ..pulse import reached, sleep_on_grid
from .adapter import RoverView
from .models import WsMessage
from .ops import ApiError, Operations, token_ok
from .settings import ApiSettings

log = logging.getLogger("rover_agent.api.ws")

CLOSE_POLICY = 1008  # auth failed, bad origin
CLOSE_TOO_BIG = 1009
CLOSE_TOO_SLOW = 1013  # "try again later": the client could not keep up
BROADCAST_SLICE = 8


@dataclass(eq=False)
class Client:
    ws: WebSocket
    queue: asyncio.Queue[str]
    peer: str
    gone: asyncio.Event = field(default_factory=asyncio.Event)
    reason: str = ""
    sent: int = 0


class Hub:
    """The connected clients and the periodic pushes to them."""

    def __init__(self, view: RoverView, ops: Operations, settings: ApiSettings) -> None:
        self.view = view
        self.ops = ops
        self.settings = settings
        self.clients: set[Client] = set()
        self.dropped = 0
        self.last_drop = ""
        self._snapshot: tuple[float, Any, str] | None = None
        # Set while anyone is connected: with nobody to push to, the push task sleeps until
        # someone is, instead of waking every push period for nothing.
        self._listened = asyncio.Event()

    def snapshot_text(self) -> str:
        """The snapshot as JSON text, shared by everything sent within one push period.

        A new client gets this one too: two hundred operators reconnecting at once (a Wi-Fi
        drop) would otherwise build and encode two hundred snapshots in one turn of the
        event loop, long enough to make the control loop miss a tick. A change of the
        rover's saved state (a new ``RoverState``) makes a fresh one at once.
        """
        now = time.monotonic()
        state = self.view.rover.state
        cached = self._snapshot
        if cached is None or cached[1] is not state or now - cached[0] >= self.settings.snapshot_interval_s * 0.5:
            text = json.dumps(self.view.snapshot(), allow_nan=False, default=_jsonable)
            cached = self._snapshot = (now, state, text)
        return cached[2]

    # ------------------------------------------------------------------ fan-out

    def offer(self, client: Client, text: str) -> bool:
        """Queue one message for a client without waiting; a full queue drops the client."""
        if client.gone.is_set():
            return False
        try:
            client.queue.put_nowait(text)
        except asyncio.QueueFull:
            self.drop(client, "too slow: send queue full")
            return False
        return True

    async def broadcast(self, text: str) -> None:
        """Offer ``text`` to every client, yielding every few clients.

        Each offer wakes that client's sender; yielding in between keeps one loop iteration
        to a few sends, so a control tick that falls due waits for a few sends, not a
        hundred.
        """
        for i, c in enumerate(list(self.clients)):
            self.offer(c, text)
            if i % BROADCAST_SLICE == BROADCAST_SLICE - 1:
                await asyncio.sleep(0)

    def drop(self, client: Client, reason: str) -> None:
        if client.gone.is_set():
            return
        client.reason = reason
        client.gone.set()
        self.clients.discard(client)
        self.dropped += 1
        self.last_drop = f"{client.peer}: {reason}"
        log.warning("websocket client %s dropped: %s", client.peer, reason)

    async def run(self) -> None:
        """Push snapshots and reconstructions until cancelled (one task for all clients)."""
        s = self.settings
        next_recon = time.monotonic()
        while True:
            if not self.clients:
                self._listened.clear()
                await self._listened.wait()
            await sleep_on_grid(s.snapshot_interval_s, self.view.rover.wake_phase)  # in a tick's wakeup
            if not self.clients:
                continue
            try:
                await self.broadcast(self.snapshot_text())
                now = time.monotonic()
                if reached(now, next_recon, s.snapshot_interval_s):
                    next_recon = now + s.reconstruction_interval_s
                    doc = await asyncio.to_thread(self.view.reconstruction, s.reconstruction_resolution)
                    await self.broadcast(json.dumps({"type": "reconstruction", **doc}, allow_nan=False))
            except Exception:  # one bad snapshot must not end the pushes
                log.exception("websocket push failed")

    # ------------------------------------------------------------------ one connection

    def origin_allowed(self, ws: WebSocket) -> bool:
        origin = ws.headers.get("origin")
        if origin is None:
            return True  # not a browser: scripts and tools send no Origin
        allowed = self.settings.allowed_origins
        if allowed is not None:
            return "*" in allowed or origin.rstrip("/") in allowed
        host = ws.headers.get("host", "")
        return origin.split("://", 1)[-1].rstrip("/") == host

    async def handle(self, ws: WebSocket) -> None:
        if not self.origin_allowed(ws):
            await ws.close(code=CLOSE_POLICY, reason="origin not allowed")
            return
        await ws.accept()
        peer = f"{ws.client.host}:{ws.client.port}" if ws.client else "?"
        client = Client(ws, asyncio.Queue(maxsize=self.settings.ws_queue_size), peer)
        token = self.settings.token
        authed = token is None or token_ok(ws.query_params.get("token"), token)
        if not authed and ws.query_params.get("token") is not None:
            await self._refuse(ws, "wrong token")
            return
        if not authed:
            authed = await self._first_message_auth(ws)
            if not authed:
                return
        self.clients.add(client)
        self._listened.set()
        self.offer(client, json.dumps({"type": "hello", "id": self.view.id, "authenticated": True,
                                       "snapshot_hz": 1.0 / self.settings.snapshot_interval_s}))
        self.offer(client, self.snapshot_text())
        sender = asyncio.create_task(self._send_loop(client), name=f"ws-send {peer}")
        receiver = asyncio.create_task(self._receive_loop(client), name=f"ws-recv {peer}")
        gone = asyncio.create_task(client.gone.wait())
        try:
            await asyncio.wait({sender, receiver, gone}, return_when=asyncio.FIRST_COMPLETED)
        finally:
            self.clients.discard(client)
            for t in (sender, receiver, gone):
                t.cancel()
            for t in (sender, receiver, gone):
                with contextlib.suppress(asyncio.CancelledError, Exception):
                    await t
            if client.reason:
                await self._close(ws, CLOSE_TOO_SLOW, client.reason[:120])
            else:
                await self._close(ws, 1000, "")

    async def _refuse(self, ws: WebSocket, reason: str) -> None:
        with contextlib.suppress(Exception):
            await ws.send_text(json.dumps({"type": "error", "reason": f"unauthorized: {reason}"}))
        await self._close(ws, CLOSE_POLICY, f"unauthorized: {reason}")

    async def _first_message_auth(self, ws: WebSocket) -> bool:
        try:
            async with asyncio.timeout(self.settings.ws_auth_timeout_s):
                text = await ws.receive_text()
        except TimeoutError:
            await self._refuse(ws, "no token: give ?token= or a first message {type: auth, token}")
            return False
        except (WebSocketDisconnect, RuntimeError, KeyError):
            return False
        try:
            msg = json.loads(text)
        except (ValueError, RecursionError):  # nesting too deep for the decoder is malformed too
            msg = None
        if not isinstance(msg, dict) or msg.get("type") != "auth":
            await self._refuse(ws, "the first message must be {type: auth, token}")
            return False
        tok = msg.get("token")
        if not token_ok(tok if isinstance(tok, str) else None, self.settings.token or ""):
            await self._refuse(ws, "wrong token")
            return False
        with contextlib.suppress(Exception):
            await ws.send_text(json.dumps({"type": "ack", "op": "auth", "id": msg.get("id")}))
        return True

    async def _close(self, ws: WebSocket, code: int, reason: str) -> None:
        if ws.application_state == WebSocketState.DISCONNECTED or ws.client_state == WebSocketState.DISCONNECTED:
            return
        with contextlib.suppress(Exception):
            async with asyncio.timeout(1.0):
                await ws.close(code=code, reason=reason)

    async def _send_loop(self, client: Client) -> None:
        timeout = self.settings.ws_send_timeout_s
        while True:
            text = await client.queue.get()
            try:
                async with asyncio.timeout(timeout):
                    await client.ws.send_text(text)
            except TimeoutError:
                self.drop(client, f"too slow: one message took over {timeout:g} s")
                return
            client.sent += 1

    async def _receive_loop(self, client: Client) -> None:
        limit = self.settings.max_body_bytes
        while True:
            try:
                text = await client.ws.receive_text()
            except (WebSocketDisconnect, RuntimeError):
                return
            except KeyError:  # a binary frame: receive_text finds no "text"
                self.offer(client, _error(None, "send JSON text messages, not binary"))
                continue
            if len(text) > limit:
                self.offer(client, _error(None, f"message of {len(text)} bytes exceeds {limit}"))
                continue
            reply = await self.answer(text)
            self.offer(client, reply)
            # Messages already buffered are received without suspending: a client flooding
            # thousands of them would hold the event loop (and the control loop's timer)
            # until its last one is answered. One message per turn of the loop, then.
            await asyncio.sleep(0)

    async def answer(self, text: str) -> str:
        """One client message -> its ack or error, as JSON text. Never raises."""
        try:
            raw = json.loads(text)
        except ValueError as exc:
            return _error(None, f"malformed JSON: {exc}")
        except RecursionError:  # "[[[[..." deeper than the decoder goes: answered, not fatal
            return _error(None, "malformed JSON: nested too deeply")
        mid = raw.get("id") if isinstance(raw, dict) else None
        try:
            msg = WsMessage.model_validate(raw)
        except ValidationError as exc:
            return _error(mid, "; ".join(f"{'.'.join(map(str, e['loc'])) or 'message'}: {e['msg']}" for e in exc.errors()))
        body = {k: v for k, v in raw.items() if k not in ("type", "id")}
        try:
            doc = await self._dispatch(msg.type, body)
        except ApiError as exc:
            return json.dumps({"type": "error", "id": mid, "op": msg.type, "reason": exc.detail,
                               "errors": exc.errors, "status": exc.status_code})
        except Exception as exc:  # a bug must answer, not kill the connection
            log.exception("websocket %s failed", msg.type)
            return _error(mid, f"internal error: {type(exc).__name__}")
        return json.dumps({"type": "ack", "id": mid, "op": msg.type, **doc}, default=_jsonable)

    async def _dispatch(self, kind: str, body: dict[str, Any]) -> dict[str, Any]:
        ops = self.ops
        if kind == "ping":
            return {"t": time.time()}
        if kind == "auth":
            return {}
        if kind == "deploy":
            spec = body.get("target", body)
            return (await ops.deploy_json(spec)).as_dict()
        if kind == "clear":
            return (await ops.clear()).as_dict()
        if kind in ("stop", "recall", "resume"):
            return (await ops.command(kind)).as_dict()
        if kind == "obstacle":
            action = body.pop("action", "add")
            if action == "remove":
                oid = body.get("obstacle_id")
                if not isinstance(oid, str):
                    raise ApiError(422, "obstacle remove needs 'obstacle_id'")
                return await ops.remove_obstacle(oid)
            if action != "add":
                raise ApiError(422, f"obstacle action must be 'add' or 'remove', got {action!r}")
            if "obstacle_id" in body:
                body["id"] = body.pop("obstacle_id")
            return await ops.add_obstacle_json(body)
        # marker
        action = body.pop("action", "add")
        if action == "remove":
            mid = body.get("marker_id", body.get("marker", body.get("id")))
            if not isinstance(mid, str):
                raise ApiError(422, "marker remove needs 'marker_id'")
            return (await ops.remove_marker(mid)).as_dict()
        if action != "add":
            raise ApiError(422, f"marker action must be 'add' or 'remove', got {action!r}")
        if "marker_id" in body:
            body["id"] = body.pop("marker_id")
        return await ops.add_marker_json(body)


def _error(mid: Any, reason: str) -> str:
    return json.dumps({"type": "error", "id": mid, "reason": reason})


def _jsonable(o: Any) -> Any:
    """numpy scalars and arrays in status documents."""
    tolist = getattr(o, "tolist", None)
    if callable(tolist):
        return tolist()
    raise TypeError(f"{type(o).__name__} is not JSON serialisable")
