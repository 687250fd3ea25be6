"""Obstacle routes: ``GET|POST /api/obstacles`` and ``PUT|DELETE /api/obstacles/{id}`` (the team's buildings)."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import FastAPI
from fastapi import Path as PathParam

from ..deps import ERRORS, Authorized, OpsDep
from ..models import ErrorOut, ObstacleChangeOut, ObstacleIn, ObstaclesOut


def add(app: FastAPI) -> None:
    """Add the obstacle routes to ``app``."""
    @app.get("/api/obstacles", response_model=ObstaclesOut, tags=["obstacles"])
    async def get_obstacles(ops: OpsDep) -> dict[str, Any]:
        """The team's buildings, which the rovers' local planner drives around."""
        return ops.obstacles_doc()

    @app.post("/api/obstacles", response_model=ObstacleChangeOut, status_code=201, tags=["obstacles"],
              dependencies=Authorized, responses=ERRORS)
    async def post_obstacle(obstacle: ObstacleIn, ops: OpsDep) -> dict[str, Any]:
        """Add a building (outline in field metres or lat/lon); saved, then spread to the team."""
        return await ops.add_obstacle(obstacle)

    @app.put("/api/obstacles/{obstacle_id}", response_model=ObstacleChangeOut, tags=["obstacles"],
             dependencies=Authorized, responses={**ERRORS, 404: {"model": ErrorOut}})
    async def put_obstacle(obstacle_id: Annotated[str, PathParam(max_length=32)], obstacle: ObstacleIn,
                           ops: OpsDep) -> dict[str, Any]:
        """Give an existing building a new outline."""
        return await ops.replace_obstacle(obstacle_id, obstacle)

    @app.delete("/api/obstacles/{obstacle_id}", response_model=ObstacleChangeOut, tags=["obstacles"],
                dependencies=Authorized, responses={**ERRORS, 404: {"model": ErrorOut}})
    async def delete_obstacle(obstacle_id: Annotated[str, PathParam(max_length=32)], ops: OpsDep) -> dict[str, Any]:
        """Remove a building."""
        return await ops.remove_obstacle(obstacle_id)
