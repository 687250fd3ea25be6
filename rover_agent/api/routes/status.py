"""Status routes: ``GET /api/schema`` (the domain's words) and ``GET /api/status`` (this rover and its peers).

``GET /api/status`` is answered before routing by ``middleware.StatusFastPath``; the route
stays for the OpenAPI document and answers the same bytes.
"""

from __future__ import annotations

from typing import Any

from fastapi import FastAPI, Response

from ... import vocabulary
from ..deps import ServicesDep
from ..models import StatusOut


def add(app: FastAPI) -> None:
    """Add the status routes to ``app``."""
    @app.get("/api/schema", tags=["status"])
    async def schema() -> dict[str, Any]:
        """The domain's words the app and scripts share with the rover: command words and
        what each puts in force, marker kinds, id alphabet and limits."""
        return vocabulary.schema()

    @app.get("/api/status", response_model=StatusOut, tags=["status"])
    async def status(services: ServicesDep) -> Response:
        """This rover, its target, metric, command and every peer it knows (at most 0.1 s old)."""
        return Response(services.status_json(), media_type="application/json")
