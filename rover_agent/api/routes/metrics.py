"""The Prometheus route: ``GET /metrics`` (what ``api.metrics`` renders)."""

from __future__ import annotations

from fastapi import FastAPI, Response
from fastapi.responses import PlainTextResponse

from ..deps import ServicesDep
from ..metrics import CONTENT_TYPE


def add(app: FastAPI) -> None:
    """Add the Prometheus route to ``app``."""
    @app.get("/metrics", tags=["health"], response_class=PlainTextResponse,
             responses={200: {"content": {CONTENT_TYPE: {}}}})
    async def metrics(services: ServicesDep) -> Response:
        """Prometheus text: control ticks, gossip packets, peers, metric, websocket clients."""
        return Response(services.metrics.render(), media_type=CONTENT_TYPE)
