"""Command routes: ``POST /api/commands/{stop|recall|resume}``, team-wide."""

from __future__ import annotations

from typing import Any, Literal

from fastapi import FastAPI

from ..deps import ERRORS, Authorized, OpsDep
from ..models import ChangeOut


def add(app: FastAPI) -> None:
    """Add the command route to ``app``."""
    @app.post("/api/commands/{kind}", response_model=ChangeOut, tags=["commands"], dependencies=Authorized,
              responses=ERRORS)
    async def post_command(kind: Literal["stop", "recall", "resume"], ops: OpsDep) -> dict[str, Any]:
        """STOP (hold), RECALL (drive home) or RESUME (follow the target again), team-wide."""
        return (await ops.command(kind)).as_dict()
