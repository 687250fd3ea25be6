"""Detection routes: ``GET|POST /api/detections`` (an onboard detector's tags and the rules that make markers)."""

from __future__ import annotations

from typing import Any

from fastapi import FastAPI

from ..deps import ERRORS, Authorized, OpsDep, ServicesDep
from ..models import DetectionIn, DetectionPosted, DetectionsOut


def add(app: FastAPI) -> None:
    """Add the detection routes to ``app``."""
    @app.get("/api/detections", response_model=DetectionsOut, tags=["detections"])
    async def get_detections(services: ServicesDep) -> dict[str, Any]:
        """Detections reported here, newest last, and the kind -> marker rules in force."""
        return {"rules": services.settings.detection_rules, "detections": services.ops.all_detections()}

    @app.post("/api/detections", response_model=DetectionPosted, status_code=201, tags=["detections"],
              dependencies=Authorized, responses=ERRORS)
    async def post_detection(detection: DetectionIn, ops: OpsDep) -> dict[str, Any]:
        """An onboard detector reports a tag; a rule for its kind turns it into a marker."""
        doc, marker = await ops.detection(detection)
        return {"detection": doc, "marker": marker}
