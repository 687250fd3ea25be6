"""Coverage routes: ``GET /api/reconstruction`` (the team's coverage as a grid) and ``GET /api/metric-history``."""

from __future__ import annotations

import asyncio
from typing import Annotated, Any

from fastapi import FastAPI, Query, Response

from .. import grids
from ..deps import ServicesDep, ViewDep
from ..models import MetricHistoryOut, ReconstructionOut


def add(app: FastAPI) -> None:
    """Add the coverage routes to ``app``."""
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
