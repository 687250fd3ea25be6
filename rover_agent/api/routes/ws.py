"""The operator websocket route: ``WS /ws``, handed to the hub (``api.ws``)."""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, FastAPI
from starlette.websockets import WebSocket

from ..deps import get_services_ws
from ..services import Services


def add(app: FastAPI) -> None:
    """Add the websocket route to ``app``."""
    @app.websocket("/ws")
    async def ws(websocket: WebSocket, services: Annotated[Services, Depends(get_services_ws)]) -> None:
        await services.hub.handle(websocket)
