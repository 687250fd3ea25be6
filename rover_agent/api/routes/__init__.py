"""The operator API's routes, one module per kind of resource, named after its path.

``add_routes(app)`` adds them all in the order the OpenAPI document lists them. Reads are open;
every state-changing route takes ``deps.Authorized``.
"""

from __future__ import annotations

from fastapi import FastAPI

from . import commands, coverage, detections, health, markers, metrics, obstacles, status, target, ws


def add_routes(app: FastAPI) -> None:
    """Add every route of the operator API to ``app``."""
    health.add(app)
    status.add(app)
    target.add(app)
    markers.add(app)
    obstacles.add(app)
    commands.add(app)
    coverage.add(app)
    detections.add(app)
    metrics.add(app)
    ws.add(app)


__all__ = ["add_routes"]
