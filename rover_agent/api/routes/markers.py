"""Marker routes: ``GET|POST|DELETE /api/markers`` and ``DELETE /api/markers/{id}`` (easter eggs, disabling devices)."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import FastAPI, Query
from fastapi import Path as PathParam

from ..deps import ERRORS, Authorized, OpsDep, ViewDep
from ..models import ChangeOut, ErrorOut, MarkerChangeOut, MarkerIn, MarkersOut


def add(app: FastAPI) -> None:
    """Add the marker routes to ``app``."""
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
