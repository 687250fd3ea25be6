"""The FastAPI application: REST routes, ``/ws``, ``/metrics`` and the static operator UI.

``create_app(rover, token=...)`` builds an app around one rover. The rover, the settings
and the shared services reach the routes through dependencies (``get_view``,
``get_settings``, ``get_ops``) as in FastAPI's own examples, so a test can build the app
around a real in-process ``Rover`` with the simulated driver, or override any of them.

Reads are open (the touchscreen app polls them); every state-changing call needs
``Authorization: Bearer <token>`` when a token is configured. ``/healthz`` and ``/readyz``
are always open, for supervisors and load balancers.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import time
from collections import deque
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from dataclasses import replace
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, Literal

from fastapi import Depends, FastAPI, Query, Request, Response
from fastapi import Path as PathParam
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, PlainTextResponse, RedirectResponse
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from fastapi.staticfiles import StaticFiles
from pydantic import ValidationError
from starlette.types import ASGIApp, Message, Receive, Scope, Send
from starlette.websockets import WebSocket

from .. import vocabulary
from . import grids, maps
from .adapter import RoverView
from .metrics import CONTENT_TYPE, Metrics
from .models import (
    ChangeOut,
    DetectionIn,
    DetectionPosted,
    DetectionsOut,
    ErrorOut,
    Health,
    MarkerChangeOut,
    MarkerIn,
    MarkersOut,
    MetricHistoryOut,
    ObstacleChangeOut,
    ObstacleIn,
    ObstaclesOut,
    Readiness,
    ReconstructionOut,
    StatusOut,
    TargetBody,
    TargetOut,
)
from .ops import ApiError, Operations, token_ok
from .port import OperatedRover
from .settings import ApiSettings
from .ws import Hub

log = logging.getLogger("rover_agent.api")

STATUS_TTL_S = 0.1
ERRORS: dict[int | str, dict[str, Any]] = {
    400: {"model": ErrorOut, "description": "malformed input"},
    401: {"model": ErrorOut, "description": "missing or wrong bearer token"},
    409: {"model": ErrorOut, "description": "declined by the rover (older version, another team)"},
    413: {"model": ErrorOut, "description": "body too large"},
    422: {"model": ErrorOut, "description": "invalid input; detail names the field"},
}




def web_dir() -> Path:
    """The operator app shipped as package data (``rover_agent/web``).

    Found through ``importlib.resources``, so a wheel, a non-editable install, the image and a
    source checkout serve the same files. A package installed as a zip would need the files
    extracted first; setuptools installs this one as plain files.
    """
    return Path(str(resources.files("rover_agent") / "web"))


# ----------------------------------------------------------------------------- services


class MetricHistory:
    """The normalized metric sampled since the last target change (the operator's trend)."""

    def __init__(self, view: RoverView, maxlen: int) -> None:
        self.view = view
        self.points: deque[tuple[float, float | None, float | None]] = deque(maxlen=maxlen)
        self.version: tuple[int, str | None] | None = None
        self.since: float | None = None
        self._t0 = time.monotonic()

    def sample(self) -> None:
        version = self.view.target_version()
        rec = self.view.target_record()
        if version != self.version:
            self.version = version
            self.points.clear()
            self._t0 = time.monotonic()
            self.since = rec.received_at if rec is not None else time.time()
        m = self.view.rover.metric()  # twice a second: not the whole status document
        if rec is None and m.get("value") is None:
            return
        self.points.append((time.monotonic() - self._t0, m.get("value"), m.get("normalized")))


class Services:
    """Everything one app shares between requests: the rover view and what hangs off it."""

    def __init__(self, rover: OperatedRover, settings: ApiSettings) -> None:
        self.settings = settings
        self.view = RoverView(rover, tls=settings.tls)
        self.ops = Operations(self.view, settings)
        self.hub = Hub(self.view, self.ops, settings)
        self.metrics = Metrics(self.view, lambda: len(self.hub.clients), lambda: self.hub.dropped)
        self.history = MetricHistory(self.view, settings.metric_history_len)
        self._status: tuple[float, Any, bytes] | None = None

    def status_json(self) -> bytes:
        """``GET /api/status`` encoded, shared by requests within ``STATUS_TTL_S`` of each other.

        Hundreds of polls a second (one touchscreen app per operator, dashboards) then cost
        the event loop -- which the control loop shares -- a few documents a second. Any
        change of the rover's saved state (a new ``RoverState`` object: target, command,
        markers) makes a fresh one at once, so a client always reads its own writes.
        """
        now = time.monotonic()
        state = self.view.rover.state
        cached = self._status
        if cached is None or cached[1] is not state or now - cached[0] > STATUS_TTL_S:
            raw = self.view.status()
            try:
                body = StatusOut.model_validate(raw).model_dump_json().encode()
            except ValidationError as exc:
                # The rover's document grew in a way the model does not know yet: answer it
                # as it is rather than fail the operator's most basic read.
                log.warning("status document does not match StatusOut (%s); served unvalidated", exc.error_count())
                body = json.dumps(raw, default=str).encode()
            cached = self._status = (now, state, body)
        return cached[2]

    async def sample_loop(self) -> None:
        """Fold tick durations into the histogram and sample the metric history."""
        while True:
            with contextlib.suppress(Exception):
                self.metrics.sample_ticks()
                self.view.loop_alive()
                self.history.sample()
            await asyncio.sleep(min(0.5, self.settings.metric_sample_s))


# The dependencies are ``async def`` although they never await: FastAPI runs a plain ``def``
# dependency in a worker thread, a thread hop per dependency per request that cost the event
# loop (shared with the control loop) more than the whole /api/status answer, and let worker
# threads contend with the control tick for the GIL.


async def get_services(request: Request) -> Services:
    return request.app.state.services  # type: ignore[no-any-return]


async def get_services_ws(websocket: WebSocket) -> Services:
    return websocket.app.state.services  # type: ignore[no-any-return]


async def get_view(services: Annotated[Services, Depends(get_services)]) -> RoverView:
    return services.view


async def get_settings(services: Annotated[Services, Depends(get_services)]) -> ApiSettings:
    return services.settings


async def get_ops(services: Annotated[Services, Depends(get_services)]) -> Operations:
    return services.ops


ServicesDep = Annotated[Services, Depends(get_services)]
ViewDep = Annotated[RoverView, Depends(get_view)]
SettingsDep = Annotated[ApiSettings, Depends(get_settings)]
OpsDep = Annotated[Operations, Depends(get_ops)]

bearer = HTTPBearer(auto_error=False, description="the rover's operator token")


async def require_token(
    settings: SettingsDep, credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(bearer)]
) -> None:
    """Refuse a state change without the configured bearer token (401 naming why)."""
    if settings.token is None:
        return
    challenge = {"WWW-Authenticate": "Bearer"}
    if credentials is None:
        raise ApiError(401, "missing bearer token: send 'Authorization: Bearer <token>'", headers=challenge)
    if not token_ok(credentials.credentials, settings.token):
        raise ApiError(401, "wrong bearer token", headers=challenge)


Authorized = [Depends(require_token)]


# ----------------------------------------------------------------------------- body limit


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


# ----------------------------------------------------------------------------- the app


def create_app(
    rover: OperatedRover,
    *,
    token: str | None = None,
    settings: ApiSettings | None = None,
) -> FastAPI:
    """The operator API around ``rover``; ``token`` (or ``settings.token``) guards changes."""
    if settings is None:
        settings = ApiSettings(token=token)
    elif token is not None:
        settings = replace(settings, token=token)
    services = Services(rover, settings)

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        tasks = [asyncio.create_task(services.hub.run(), name="api-ws-push"),
                 asyncio.create_task(services.sample_loop(), name="api-sampler")]
        try:
            yield
        finally:
            for t in tasks:
                t.cancel()
            for t in tasks:
                with contextlib.suppress(asyncio.CancelledError):
                    await t

    app = FastAPI(
        title="rover-agent operator API",
        summary="Steer a swarm by drawing where information is; one rover's view of it.",
        version="1",
        lifespan=lifespan,
    )
    app.state.services = services
    app.add_middleware(BodyLimit, limit=settings.max_body_bytes)
    app.add_middleware(StatusFastPath, services=services)

    @app.exception_handler(ApiError)
    async def _api_error(request: Request, exc: ApiError) -> JSONResponse:
        return JSONResponse({"detail": exc.detail, "errors": exc.errors}, status_code=exc.status_code,
                            headers=exc.headers)

    @app.exception_handler(RequestValidationError)
    async def _validation(request: Request, exc: RequestValidationError) -> JSONResponse:
        errs = list(exc.errors())
        if any(e.get("type") == "json_invalid" for e in errs):
            return JSONResponse({"detail": "malformed JSON body", "errors": [{"loc": "body", "msg": "invalid JSON"}]},
                                status_code=400)
        items = [{"loc": ".".join(str(p) for p in e.get("loc", ()) if p != "body") or "body",
                  "msg": str(e.get("msg", "")).removeprefix("Value error, ")} for e in errs]
        return JSONResponse({"detail": "; ".join(f"{i['loc']}: {i['msg']}" for i in items[:5]), "errors": items},
                            status_code=422)

    _routes(app)
    app.include_router(maps.router(rover.config))
    _document_target_body(app)
    web = settings.web_dir or web_dir()
    if (web / "index.html").is_file():
        app.mount("/", StaticFiles(directory=web, html=True), name="web")
    else:
        @app.get("/", include_in_schema=False)
        async def _root() -> RedirectResponse:
            return RedirectResponse("/docs")

    return app


def _document_target_body(app: FastAPI) -> None:
    """Register ``TargetBody`` in the OpenAPI components.

    ``PUT /api/target`` reads its body itself (it takes JSON or CSV), so FastAPI does not
    see the model; the route's ``openapi_extra`` refers to it and this puts it there.
    """
    build = app.openapi

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None:
            schema = build()
            body = TargetBody.model_json_schema(ref_template="#/components/schemas/{model}")
            comps = schema.setdefault("components", {}).setdefault("schemas", {})
            comps.update(body.pop("$defs", {}))
            comps["TargetBody"] = body
            app.openapi_schema = schema
        return app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]


def _routes(app: FastAPI) -> None:
    # ------------------------------------------------------------------ health

    @app.get("/healthz", response_model=Health, tags=["health"])
    async def healthz() -> Health:
        """Liveness: the process answers (the event loop is not stuck)."""
        return Health(ok=True)

    @app.get("/readyz", response_model=Readiness, tags=["health"], responses={503: {"model": Readiness}})
    async def readyz(view: ViewDep) -> JSONResponse:
        """Readiness: the vehicle link is up and the control loop is ticking."""
        link = view.rover.status()["link"] == "up"
        loop = view.loop_alive()
        ok = link and loop
        detail = "" if ok else ", ".join(x for x, bad in (("driver not connected", not link),
                                                          ("control loop not running", not loop)) if bad)
        body = Readiness(ready=ok, driver="up" if link else "down", control_loop="running" if loop else "stalled",
                         detail=detail)
        return JSONResponse(body.model_dump(), status_code=200 if ok else 503)

    # ------------------------------------------------------------------ vocabulary

    @app.get("/api/schema", tags=["status"])
    async def schema() -> dict[str, Any]:
        """The domain's words the app and scripts share with the rover: command words and
        what each puts in force, marker kinds, id alphabet and limits."""
        return vocabulary.schema()

    # ------------------------------------------------------------------ status

    @app.get("/api/status", response_model=StatusOut, tags=["status"])
    async def status(services: ServicesDep) -> Response:
        """This rover, its target, metric, command and every peer it knows (at most 0.1 s old)."""
        return Response(services.status_json(), media_type="application/json")

    # ------------------------------------------------------------------ target

    @app.get(
        "/api/target", response_model=TargetOut, tags=["target"],
        responses={200: {"content": {"text/csv": {}, "image/png": {}}}, 404: {"model": ErrorOut}},
    )
    async def get_target(
        view: ViewDep,
        format: Annotated[Literal["json", "csv", "png"], Query(description="json, csv or png")] = "json",
        resolution: Annotated[int, Query(ge=1, le=512, description="grid cells along the long side, for a target "
                                                                    "known only by its coefficients")] = 64,
        size: Annotated[int, Query(ge=32, le=2048, description="png: pixels along the long side")] = 480,
    ) -> Any:
        """The active target as densities summing to 1 (row 0 north), with its version and origin."""
        version, origin = view.target_version()
        rec = view.target_record()
        grid = await asyncio.to_thread(view.target_grid, resolution) if rec is not None else None
        if format != "json" and grid is None:
            raise ApiError(404, "no active target")
        if format == "csv":
            assert grid is not None
            text = await asyncio.to_thread(grids.to_csv, grid)
            return PlainTextResponse(text, media_type="text/csv",
                                     headers={"X-Target-Version": str(version), "X-Target-Origin": origin or ""})
        if format == "png":
            assert grid is not None
            status = view.rover.status()
            rovers = [(p["position"]["x"], p["position"]["y"]) for p in [status, *status.get("peers", [])]
                      if p.get("position")]
            png = await asyncio.to_thread(grids.render_png, grid, view.rover.field.lengths,
                                          markers=view.marker_docs(), rovers=rovers, size=size)
            return Response(png, media_type="image/png", headers={"X-Target-Version": str(version)})
        out: dict[str, Any] = {"version": version, "origin": origin, "active": rec is not None,
                               "kind": None, "team": None, "received_at": None, "digest": None, "grid": None}
        if rec is not None:
            out.update(kind=rec.kind, team=rec.team, received_at=rec.received_at, digest=rec.digest)
        if grid is not None:
            out["grid"] = {"width": int(grid.shape[1]), "height": int(grid.shape[0])}
        body = await asyncio.to_thread(grids.json_with_grid, out, grid, "grid")
        return Response(body, media_type="application/json")

    @app.put(
        "/api/target", response_model=ChangeOut, tags=["target"], dependencies=Authorized, responses=ERRORS,
        openapi_extra={"requestBody": {"required": True, "content": {
            "application/json": {"schema": {"$ref": "#/components/schemas/TargetBody"}},
            "text/csv": {"schema": {"type": "string", "description": "a density grid, one row per line, row 0 "
                                                                     "north; comma- or whitespace-separated"}},
        }}},
    )
    async def put_target(
        request: Request, ops: OpsDep,
        team: Annotated[str | None, Query(max_length=64, description="csv bodies: the team it is for")] = None,
    ) -> dict[str, Any]:
        """Make a density grid or a drawing the active target (validated, applied, persisted).

        JSON: ``{"grid": {width, height, data}}`` or ``{"drawing": {width, height, attract,
        repel}}`` plus optional ``team``. ``text/csv``: a density grid (``?team=`` optional).
        Any rejection leaves the active target as it was.
        """
        raw = await request.body()
        ctype = request.headers.get("content-type", "application/json").split(";", 1)[0].strip().lower()
        if ctype in ("text/csv", "text/plain", "application/csv"):
            try:
                text = raw.decode("utf-8")
                grid = await asyncio.to_thread(grids.parse_csv, text)
            except UnicodeDecodeError:
                raise ApiError(400, "csv body is not UTF-8 text") from None
            except ValueError as exc:
                raise ApiError(422, str(exc), [{"loc": "body", "msg": str(exc)}]) from None
            change = await ops.deploy_grid(grid, team)
        elif ctype in ("application/json", "") or ctype.endswith("+json"):
            if team is not None:
                raise ApiError(422, "team: give it inside the JSON body, not as a query parameter")
            change = await ops.deploy_raw(raw)
        else:
            raise ApiError(415, f"content type {ctype!r}: send application/json or text/csv")
        return change.as_dict()

    @app.delete("/api/target", response_model=ChangeOut, tags=["target"], dependencies=Authorized,
                responses=ERRORS)
    async def delete_target(ops: OpsDep) -> dict[str, Any]:
        """Back to uniform exploration: a new, flat target (versioned, so it spreads and persists)."""
        return (await ops.clear()).as_dict()

    # ------------------------------------------------------------------ markers

    @app.get("/api/markers", response_model=MarkersOut, tags=["markers"])
    async def get_markers(view: ViewDep) -> dict[str, Any]:
        """Easter eggs (ee, attract) and disabling devices (dd, repel) in force."""
        v, o = view.markers_version()
        return {"version": v, "origin": o, "markers": view.marker_docs()}

    @app.post("/api/markers", response_model=MarkerChangeOut, status_code=201, tags=["markers"],
              dependencies=Authorized, responses=ERRORS)
    async def post_marker(marker: MarkerIn, ops: OpsDep) -> dict[str, Any]:
        """Add (or, with an existing ``id``, move) a marker at x/y metres or lat/lon."""
        return await ops.add_marker(marker)

    @app.delete("/api/markers/{marker_id}", response_model=ChangeOut, tags=["markers"], dependencies=Authorized,
                responses={**ERRORS, 404: {"model": ErrorOut}})
    async def delete_marker(marker_id: Annotated[str, PathParam(max_length=64)], ops: OpsDep) -> dict[str, Any]:
        """Remove one marker."""
        return (await ops.remove_marker(marker_id)).as_dict()

    @app.delete("/api/markers", tags=["markers"], dependencies=Authorized, responses=ERRORS)
    async def delete_markers(
        ops: OpsDep, view: ViewDep, id: Annotated[str | None, Query(max_length=64)] = None
    ) -> dict[str, Any]:
        """Remove the marker ``?id=``, or every marker when no id is given."""
        ids = [id] if id is not None else [m.id for m in view.markers()]
        removed = []
        for mid in ids:
            removed.append((await ops.remove_marker(mid)).as_dict() | {"marker_id": mid})
        v, o = view.markers_version()
        return {"version": v, "origin": o, "removed": removed}

    # ------------------------------------------------------------------ obstacles

    @app.get("/api/obstacles", response_model=ObstaclesOut, tags=["obstacles"])
    async def get_obstacles(ops: OpsDep) -> dict[str, Any]:
        """The team's buildings, which the rovers' local planner drives around."""
        return ops.obstacles_doc()

    @app.post("/api/obstacles", response_model=ObstacleChangeOut, status_code=201, tags=["obstacles"],
              dependencies=Authorized, responses=ERRORS)
    async def post_obstacle(obstacle: ObstacleIn, ops: OpsDep) -> dict[str, Any]:
        """Add a building (outline in field metres or lat/lon); saved, then spread to the team."""
        return await ops.add_obstacle(obstacle)

    @app.put("/api/obstacles/{obstacle_id}", response_model=ObstacleChangeOut, tags=["obstacles"],
             dependencies=Authorized, responses={**ERRORS, 404: {"model": ErrorOut}})
    async def put_obstacle(obstacle_id: Annotated[str, PathParam(max_length=32)], obstacle: ObstacleIn,
                           ops: OpsDep) -> dict[str, Any]:
        """Give an existing building a new outline."""
        return await ops.replace_obstacle(obstacle_id, obstacle)

    @app.delete("/api/obstacles/{obstacle_id}", response_model=ObstacleChangeOut, tags=["obstacles"],
                dependencies=Authorized, responses={**ERRORS, 404: {"model": ErrorOut}})
    async def delete_obstacle(obstacle_id: Annotated[str, PathParam(max_length=32)], ops: OpsDep) -> dict[str, Any]:
        """Remove a building."""
        return await ops.remove_obstacle(obstacle_id)

    # ------------------------------------------------------------------ commands

    @app.post("/api/commands/{kind}", response_model=ChangeOut, tags=["commands"], dependencies=Authorized,
              responses=ERRORS)
    async def post_command(kind: Literal["stop", "recall", "resume"], ops: OpsDep) -> dict[str, Any]:
        """STOP (hold), RECALL (drive home) or RESUME (follow the target again), team-wide."""
        return (await ops.command(kind)).as_dict()

    # ------------------------------------------------------------------ coverage

    @app.get("/api/reconstruction", response_model=ReconstructionOut, tags=["coverage"])
    async def get_reconstruction(
        view: ViewDep,
        resolution: Annotated[int, Query(ge=1, le=512, description="cells along the field's longer side")] = 48,
    ) -> Response:
        """The team's time-averaged coverage as a grid (row 0 north), the field's aspect ratio."""
        doc, grid = await asyncio.to_thread(view.reconstruction_grid, resolution)
        body = await asyncio.to_thread(grids.json_with_grid, doc, grid)
        return Response(body, media_type="application/json")

    @app.get("/api/metric-history", response_model=MetricHistoryOut, tags=["coverage"])
    async def get_metric_history(services: ServicesDep) -> dict[str, Any]:
        """The ergodic metric, raw and normalized, sampled since the last target change."""
        h = services.history
        h.sample()
        return {"target_version": services.view.target_version()[0], "since": h.since,
                "points": [{"t": round(t, 3), "value": v, "normalized": n} for t, v, n in h.points]}

    # ------------------------------------------------------------------ detections

    @app.get("/api/detections", response_model=DetectionsOut, tags=["detections"])
    async def get_detections(services: ServicesDep) -> dict[str, Any]:
        """Detections reported here, newest last, and the kind -> marker rules in force."""
        return {"rules": services.settings.detection_rules, "detections": services.ops.all_detections()}

    @app.post("/api/detections", response_model=DetectionPosted, status_code=201, tags=["detections"],
              dependencies=Authorized, responses=ERRORS)
    async def post_detection(detection: DetectionIn, ops: OpsDep) -> dict[str, Any]:
        """An onboard detector reports a tag; a rule for its kind turns it into a marker."""
        doc, marker = await ops.detection(detection)
        return {"detection": doc, "marker": marker}

    # ------------------------------------------------------------------ metrics, websocket

    @app.get("/metrics", tags=["health"], response_class=PlainTextResponse,
             responses={200: {"content": {CONTENT_TYPE: {}}}})
    async def metrics(services: ServicesDep) -> Response:
        """Prometheus text: control ticks, gossip packets, peers, metric, websocket clients."""
        return Response(services.metrics.render(), media_type=CONTENT_TYPE)

    @app.websocket("/ws")
    async def ws(websocket: WebSocket, services: Annotated[Services, Depends(get_services_ws)]) -> None:
        await services.hub.handle(websocket)


__all__ = ["ApiSettings", "Services", "create_app", "get_ops", "get_services", "get_settings", "get_view"]
