"""Health routes: ``GET /healthz`` (the process answers) and ``GET /readyz`` (link up, loop ticking).

Both are always open, for supervisors and load balancers.
"""

from __future__ import annotations

from fastapi import FastAPI
from fastapi.responses import JSONResponse

from ..deps import ViewDep
from ..models import Health, Readiness


def add(app: FastAPI) -> None:
    """Add the health routes to ``app``."""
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
