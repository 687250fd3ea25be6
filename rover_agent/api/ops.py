"""The operator's actions, shared by the REST routes and the websocket.

Each one validates first and only then calls the rover, so a rejected input never reaches
it; the rover validates again (it is the authority) and its ``ValueError`` becomes a 422
here too. Either way the active target is untouched. A change the rover declines (an older
version, another team's target) is a 409 with the rover's reason.

Validation of a large grid runs in a worker thread: parsing and checking a 1024 x 1024
body takes longer than a control period, and the control loop shares this event loop.
"""

from __future__ import annotations

import asyncio
import hmac
import uuid
from collections.abc import Callable
from typing import Any

from pydantic import ValidationError

from ..rover.ledger import ChangeResult
from ..state import DetectionRecord
from ..vocabulary import MARKER_KINDS
from .adapter import Change, RoverView
from .models import DetectionIn, MarkerIn, ObstacleIn, TargetBody
from .settings import ApiSettings

# A body this small is validated inline; a thread hop costs more than the work.
INLINE_BYTES = 64 * 1024

class ApiError(Exception):
    """A refused request: HTTP status, one-line ``detail`` naming the problem, per-field errors."""

    def __init__(self, status_code: int, detail: str, errors: list[dict[str, str]] | None = None,
                 headers: dict[str, str] | None = None) -> None:
        super().__init__(detail)
        self.status_code = status_code
        self.detail = detail
        self.errors = errors or []
        self.headers = headers


def token_ok(given: str | None, expected: str) -> bool:
    """Constant-time comparison, so response timing does not leak the token."""
    return given is not None and hmac.compare_digest(given.encode(), expected.encode())


def _loc(loc: tuple[Any, ...]) -> str:
    parts = [str(p) for p in loc if p not in ("body",)]
    return ".".join(parts) or "body"


def _msg(text: str) -> str:
    return text.removeprefix("Value error, ")


def validation_error(exc: ValidationError, what: str = "body") -> ApiError:
    """A pydantic error -> 400 for JSON that does not parse, else 422 naming each field."""
    errs = exc.errors(include_url=False, include_input=False)
    if any(e["type"] == "json_invalid" for e in errs):
        first = next(e for e in errs if e["type"] == "json_invalid")
        return ApiError(400, f"malformed JSON: {first.get('ctx', {}).get('error', first['msg'])}",
                        [{"loc": what, "msg": first["msg"]}])
    items = [{"loc": _loc(tuple(e["loc"])), "msg": _msg(e["msg"])} for e in errs]
    shown = "; ".join(f"{i['loc']}: {i['msg']}" for i in items[:5])
    more = f" (and {len(items) - 5} more)" if len(items) > 5 else ""
    return ApiError(422, shown + more, items)


class Operations:
    """State changes on the rover, each returning the ``Change`` now in force."""

    def __init__(self, view: RoverView, settings: ApiSettings) -> None:
        self.view = view
        self.settings = settings

    # ------------------------------------------------------------------ target

    async def _validated(self, fn: Callable[[Any], TargetBody], arg: Any, size: int) -> TargetBody:
        try:
            if size <= INLINE_BYTES:
                return fn(arg)
            return await asyncio.to_thread(fn, arg)
        except ValidationError as exc:
            raise validation_error(exc) from None

    async def deploy_raw(self, raw: bytes) -> Change:
        """A ``PUT /api/target`` JSON body as bytes."""
        body = await self._validated(TargetBody.model_validate_json, raw, len(raw))
        return await self.deploy(body)

    async def deploy_json(self, spec: Any) -> Change:
        """A ``PUT /api/target`` body already decoded (from a websocket message)."""
        if not isinstance(spec, dict):
            raise ApiError(422, "target must be a JSON object with 'grid' or 'drawing'")
        size = sum(len(v.get("data") or ()) + len(v.get("attract") or ()) + len(v.get("repel") or ())
                   for v in spec.values() if isinstance(v, dict)) * 8
        body = await self._validated(TargetBody.model_validate, spec, size)
        return await self.deploy(body)

    async def deploy_grid(self, grid: Any, team: str | None) -> Change:
        """A density grid (H, W, row 0 north) from CSV."""
        h, w = grid.shape
        spec: dict[str, Any] = {"grid": {"width": int(w), "height": int(h), "data": grid.ravel().tolist()}}
        if team is not None:
            spec["team"] = team
        return await self.deploy_json(spec)

    async def deploy(self, body: TargetBody) -> Change:
        spec = body.spec()
        try:
            result = await self.view.rover.apply_target(spec)
        except ValueError as exc:
            kind = "grid" if body.grid is not None else "drawing"
            raise ApiError(422, f"{kind}: {exc}", [{"loc": kind, "msg": str(exc)}]) from None
        return self._checked(result)

    async def clear(self) -> Change:
        """Back to uniform exploration: a new target version whose density is flat.

        Clearing never leaves the team without a target (which would hold every rover): the
        operator's "clear" means "stop favouring anywhere", as it did in the paper's app.
        """
        return self._checked(await self.view.rover.clear_target())

    def _checked(self, result: ChangeResult) -> Change:
        change = Change.of(result)
        if not change.applied:
            raise ApiError(409, f"not applied: {change.reason or 'declined by the rover'}")
        return change

    # ------------------------------------------------------------------ commands

    async def command(self, kind: str) -> Change:
        try:
            result = await self.view.rover.command(kind)
        except ValueError as exc:
            raise ApiError(422, str(exc)) from None
        return self._checked(result)

    # ------------------------------------------------------------------ markers

    async def add_marker_json(self, doc: Any) -> dict[str, Any]:
        try:
            m = MarkerIn.model_validate(doc)
        except ValidationError as exc:
            raise validation_error(exc) from None
        return await self.add_marker(m)

    async def add_marker(self, m: MarkerIn) -> dict[str, Any]:
        if m.lat is not None and m.lon is not None:
            x, y = self.view.to_local(m.lat, m.lon)
        else:
            assert m.x is not None and m.y is not None
            x, y = m.x, m.y
        marker_id = m.id or f"{self.view.id[:20]}-m{uuid.uuid4().hex[:8]}"
        try:
            result = await self.view.rover.add_marker(m.kind, x, y, weight=m.weight, marker_id=marker_id)
        except ValueError as exc:
            raise ApiError(422, f"marker: {exc}", [{"loc": "marker", "msg": str(exc)}]) from None
        change = self._checked(result)
        return {**change.as_dict(), "reason": "", "marker_id": marker_id, "x": x, "y": y}

    async def remove_marker(self, marker_id: str) -> Change:
        if not any(m.id == marker_id for m in self.view.markers()):
            raise ApiError(404, f"no marker {marker_id!r}")
        return self._checked(await self.view.rover.remove_marker(marker_id))

    # ------------------------------------------------------------------ obstacles

    def obstacles_doc(self) -> dict[str, Any]:
        """``GET /api/obstacles``: the set in force with its version, each outline both ways."""
        rover = self.view.rover
        state = rover.state
        v = state.obstacles_version
        out = []
        for o in rover.obstacles:
            geo = self.view.rover.field.to_geodetic([list(p) for p in o.polygon])
            out.append({"id": o.id, "polygon": [list(p) for p in o.polygon],
                        "latlon": [[float(a), float(b)] for a, b in geo]})
        return {"version": v.counter, "origin": v.origin or None,
                "source": "config" if state.obstacles is None else "edited", "obstacles": out}

    def _outline(self, m: ObstacleIn) -> list[list[float]]:
        if m.latlon is not None:
            return [list(self.view.to_local(lat, lon)) for lat, lon in m.latlon]
        assert m.polygon is not None
        return [[float(x), float(y)] for x, y in m.polygon]

    def _has_obstacle(self, obstacle_id: str) -> bool:
        return any(o.id == obstacle_id for o in self.view.rover.obstacles)

    async def add_obstacle_json(self, doc: Any) -> dict[str, Any]:
        try:
            m = ObstacleIn.model_validate(doc)
        except ValidationError as exc:
            raise validation_error(exc) from None
        return await self.add_obstacle(m)

    async def add_obstacle(self, m: ObstacleIn) -> dict[str, Any]:
        """Add a building; an id already in the set is a 409 (``PUT`` replaces)."""
        if m.id is not None and self._has_obstacle(m.id):
            raise ApiError(409, f"obstacle {m.id!r} exists already: PUT /api/obstacles/{m.id} replaces it")
        oid = m.id or f"{self.view.id[:20]}-o{uuid.uuid4().hex[:8]}"
        try:
            result = await self.view.rover.add_obstacle(self._outline(m), obstacle_id=oid)
        except ValueError as exc:
            raise ApiError(422, f"obstacle: {exc}", [{"loc": "obstacle", "msg": str(exc)}]) from None
        return {**self._checked(result).as_dict(), "reason": "", "obstacle_id": oid}

    async def replace_obstacle(self, obstacle_id: str, m: ObstacleIn) -> dict[str, Any]:
        if m.id is not None and m.id != obstacle_id:
            raise ApiError(422, f"id: the body names {m.id!r}, the path {obstacle_id!r}")
        if not self._has_obstacle(obstacle_id):
            raise ApiError(404, f"no obstacle {obstacle_id!r}")
        try:
            result = await self.view.rover.replace_obstacle(obstacle_id, self._outline(m))
        except KeyError:
            raise ApiError(404, f"no obstacle {obstacle_id!r}") from None
        except ValueError as exc:
            raise ApiError(422, f"obstacle: {exc}", [{"loc": "obstacle", "msg": str(exc)}]) from None
        return {**self._checked(result).as_dict(), "obstacle_id": obstacle_id}

    async def remove_obstacle(self, obstacle_id: str) -> dict[str, Any]:
        if not self._has_obstacle(obstacle_id):
            raise ApiError(404, f"no obstacle {obstacle_id!r}")
        try:
            result = await self.view.rover.remove_obstacle(obstacle_id)
        except KeyError:
            raise ApiError(404, f"no obstacle {obstacle_id!r}") from None
        return {**self._checked(result).as_dict(), "obstacle_id": obstacle_id}

    # ------------------------------------------------------------------ detections

    async def detection(self, d: DetectionIn) -> tuple[dict[str, Any], dict[str, Any] | None]:
        """Record a detection (any kind: the rover keeps it and spreads it to the team); a
        configured rule for its kind also makes (or moves) a marker."""
        if d.lat is not None and d.lon is not None:
            x, y = self.view.to_local(d.lat, d.lon)
        else:
            assert d.x is not None and d.y is not None
            x, y = d.x, d.y
        if not (0.0 <= x <= self.view.rover.field.lengths[0] and 0.0 <= y <= self.view.rover.field.lengths[1]):
            raise ApiError(422, f"detection ({x:.1f}, {y:.1f}) m lies outside the field", [{"loc": "x", "msg": "outside"}])
        detector = d.detector or self.view.id
        rule = self.settings.detection_rules.get(d.kind)
        marker_kind = rule or (d.kind if d.kind in MARKER_KINDS else None)
        try:
            await self.view.rover.add_detection(d.tag_id, d.kind, x, y, marker_kind=marker_kind, detector=detector)
        except ValueError as exc:
            raise ApiError(422, f"detection: {exc}", [{"loc": "detection", "msg": str(exc)}]) from None
        marker = None
        if rule is not None:
            marker = await self.add_marker(MarkerIn(kind=rule, x=x, y=y, id=self._rule_marker_id(detector, d.tag_id)))
        rec = next(r for r in self.view.rover.state.detections if (r.detector, r.tag_id) == (detector, d.tag_id))
        return self._detection_doc(rec), marker

    @staticmethod
    def _rule_marker_id(detector: str, tag_id: int) -> str:
        return f"det-{detector}-{tag_id}"

    def _detection_doc(self, rec: DetectionRecord) -> dict[str, Any]:
        rule = self.settings.detection_rules.get(rec.kind)
        return {"detector": rec.detector, "tag_id": rec.tag_id, "kind": rec.kind, "x": rec.x, "y": rec.y,
                "lat": rec.lat, "lon": rec.lon, "t": rec.seen_at or None, "marker_kind": rec.marker_kind,
                "marker_id": self._rule_marker_id(rec.detector, rec.tag_id) if rule is not None else None,
                "shared": True}

    def all_detections(self) -> list[dict[str, Any]]:
        """Every detection the rover holds, its own and its team's, oldest first."""
        return [self._detection_doc(rec) for rec in self.view.rover.state.detections]
