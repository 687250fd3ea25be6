"""The dependencies every route takes: the services, the view, the settings, the operations, the token.

As in FastAPI's own examples, the rover and what hangs off it reach the routes through these,
so a test can override any of them (``app.dependency_overrides``). ``Authorized`` guards every
state-changing route; ``ERRORS`` is the error answers such a route documents.
"""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import Depends, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from starlette.websockets import WebSocket

from .adapter import RoverView
from .models import ErrorOut
from .ops import ApiError, Operations, token_ok
from .services import Services
from .settings import ApiSettings

ERRORS: dict[int | str, dict[str, Any]] = {
    400: {"model": ErrorOut, "description": "malformed input"},
    401: {"model": ErrorOut, "description": "missing or wrong bearer token"},
    409: {"model": ErrorOut, "description": "declined by the rover (older version, another team)"},
    413: {"model": ErrorOut, "description": "body too large"},
    422: {"model": ErrorOut, "description": "invalid input; detail names the field"},
}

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


__all__ = [
    "ERRORS", "Authorized", "OpsDep", "ServicesDep", "SettingsDep", "ViewDep", "get_ops", "get_services",
    "get_services_ws", "get_settings", "get_view", "require_token",
]
