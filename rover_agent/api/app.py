"""The FastAPI application factory: ``create_app(rover, token=...)`` and the static operator UI.

``create_app`` builds one app around one rover: the shared ``Services`` (``services``), the
ASGI layers in front (``middleware``), the error answers, the routes (``routes``, one module
per kind of resource) and the operator app served at ``/``. The rover, the settings and the
shared services reach the routes through dependencies (``deps``: ``get_view``,
``get_settings``, ``get_ops``) as in FastAPI's own examples, so a test can build the app
around a real in-process ``Rover`` with the simulated driver, or override any of them.

Reads are open (the touchscreen app polls them); every state-changing call needs
``Authorization: Bearer <token>`` when a token is configured. ``/healthz`` and ``/readyz``
are always open, for supervisors and load balancers.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from dataclasses import replace
from importlib import resources
from pathlib import Path
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, RedirectResponse
from fastapi.staticfiles import StaticFiles

from . import maps
from .middleware import BodyLimit, StatusFastPath
from .models import TargetBody
from .ops import ApiError
from .port import OperatedRover
from .routes import add_routes
from .services import Services
from .settings import ApiSettings


def web_dir() -> Path:
    """The operator app shipped as package data (``rover_agent/web``).

    Found through ``importlib.resources``, so a wheel, a non-editable install, the image and a
    source checkout serve the same files. A package installed as a zip would need the files
    extracted first; setuptools installs this one as plain files.
    """
    return Path(str(resources.files("rover_agent") / "web"))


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

    add_routes(app)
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


__all__ = ["create_app", "web_dir"]
