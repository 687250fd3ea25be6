"""Target routes: ``GET|PUT|DELETE /api/target`` (the active target as JSON, CSV or PNG; a new one; back to uniform)."""

from __future__ import annotations

import asyncio
from typing import Annotated, Any, Literal

from fastapi import FastAPI, Query, Request, Response
from fastapi.responses import PlainTextResponse

from .. import grids
from ..deps import ERRORS, Authorized, OpsDep, ViewDep
from ..models import ChangeOut, ErrorOut, TargetOut
from ..ops import ApiError


def add(app: FastAPI) -> None:
    """Add the target routes to ``app``."""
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
