"""Pydantic models of every request body and response of the operator API.

The target bodies repeat the shape checks of ``rover_agent.state.parse_target`` on purpose:
pydantic names the offending field (``grid.data.17``) before anything reaches the rover,
and the OpenAPI document then describes exactly what is accepted. Density checks that need
the whole grid (not all zero) and the conversion itself stay with the rover, which answers
a ``ValueError`` the API turns into a 422 as well.

Grids are row-major lists, row 0 at the field's NORTH edge, column 0 at its WEST edge.

Every number an operator or a script sends is validated strictly: a JSON number, never
``true``/``false`` or a numeric string. Pydantic's lax mode would take ``true`` as a density of
1 and ``"1"`` as 1, so a grid of booleans or of strings would become an active target; here they
are a 422 naming the field (``grid.data.17: Input should be a valid number``). An integer is a
valid float; a float is not a valid integer (cell counts, stroke cells, tag ids).
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from ..vocabulary import MAX_GRID_SIDE, MAX_OBSTACLE_VERTICES

Side = Annotated[int, Field(strict=True, ge=1, le=MAX_GRID_SIDE, description=f"cells, 1..{MAX_GRID_SIDE}")]
Density = Annotated[float, Field(strict=True, ge=0.0, allow_inf_nan=False)]
Stroke = Annotated[int, Field(strict=True, ge=0, le=1)]
Number = Annotated[float, Field(strict=True, allow_inf_nan=False)]
Latitude = Annotated[float, Field(strict=True, ge=-90, le=90)]
Longitude = Annotated[float, Field(strict=True, ge=-180, le=180)]
TeamName = Annotated[str, Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9][A-Za-z0-9._-]*$")]
CommandKind = Literal["stop", "recall", "resume"]
MarkerKind = Literal["ee", "dd"]


class Strict(BaseModel):
    """Unknown keys are errors: a misspelt field silently ignored is a wrong target."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


def _check_length(name: str, values: list[Any] | None, width: int, height: int) -> None:
    if values is not None and len(values) != width * height:
        raise ValueError(f"{name} has {len(values)} values; width x height = {width} x {height} needs {width * height}")


class GridSpec(Strict):
    """A density grid: any non-negative finite numbers, not all zero; normalised by the rover."""

    width: Side
    height: Side
    data: list[Density]

    @model_validator(mode="after")
    def _shape(self) -> GridSpec:
        _check_length("grid.data", self.data, self.width, self.height)
        if not any(v > 0 for v in self.data):
            raise ValueError("grid.data is all zero; a target needs some positive density")
        return self


class DrawingSpec(Strict):
    """An operator drawing: attract and/or repel stroke masks of 0/1 cells, same shape."""

    width: Side
    height: Side
    attract: list[Stroke] | None = None
    repel: list[Stroke] | None = None

    @model_validator(mode="after")
    def _shape(self) -> DrawingSpec:
        if self.attract is None and self.repel is None:
            raise ValueError("drawing needs an 'attract' or a 'repel' mask")
        _check_length("drawing.attract", self.attract, self.width, self.height)
        _check_length("drawing.repel", self.repel, self.width, self.height)
        return self


class TargetBody(Strict):
    """``PUT /api/target``: exactly one of ``grid`` or ``drawing``, plus an optional team."""

    grid: GridSpec | None = None
    drawing: DrawingSpec | None = None
    team: TeamName | None = None

    @model_validator(mode="after")
    def _one(self) -> TargetBody:
        if (self.grid is None) == (self.drawing is None):
            raise ValueError("target needs exactly one of 'grid' or 'drawing'")
        return self

    def spec(self) -> dict[str, Any]:
        """The body as the rover's ``apply_target`` takes it."""
        return self.model_dump(exclude_none=True)


class VersionRef(BaseModel):
    """A Lamport version: ``version`` counter and the ``origin`` rover that issued it."""

    version: int
    origin: str | None = None


class GridOut(BaseModel):
    width: int
    height: int
    data: list[float]


class TargetOut(VersionRef):
    """``GET /api/target``: the active target as densities summing to 1, row 0 north.

    ``grid`` is null when no target is active (the version of the clear is still given).
    """

    active: bool
    kind: str | None = None
    team: str | None = None
    received_at: float | None = Field(None, description="wall-clock seconds the rover took it")
    digest: str | None = None
    grid: GridOut | None = None


class ChangeOut(VersionRef):
    """The answer to a state change: applied or why not, and the version now in force."""

    applied: bool
    reason: str = ""


class MarkerChangeOut(ChangeOut):
    """A marker added or moved: its id (given or generated) and its place in field metres."""

    marker_id: str
    x: float
    y: float


class MarkerIn(Strict):
    """An easter egg (``ee``, attracts) or disabling device (``dd``, repels).

    Give its place as field metres (``x`` east, ``y`` north of the SW corner) or as
    ``lat``/``lon``; an existing ``id`` moves that marker.
    """

    kind: MarkerKind
    x: Number | None = None
    y: Number | None = None
    lat: Latitude | None = None
    lon: Longitude | None = None
    weight: Annotated[float, Field(strict=True, gt=0, le=1e6)] = 1.0
    id: Annotated[str, Field(min_length=1, max_length=32, pattern=r"^[A-Za-z0-9][A-Za-z0-9._-]*$")] | None = None

    @model_validator(mode="after")
    def _place(self) -> MarkerIn:
        local = self.x is not None and self.y is not None
        geo = self.lat is not None and self.lon is not None
        if local == geo:
            raise ValueError("marker needs its place as x and y (field metres) or as lat and lon, not both")
        return self


class MarkerOut(BaseModel):
    id: str
    kind: str
    x: float
    y: float
    lat: float
    lon: float
    weight: float
    origin: str | None = None
    version: int | None = None


class MarkersOut(BaseModel):
    version: int
    origin: str | None = None
    markers: list[MarkerOut]


ObstacleId = Annotated[str, Field(min_length=1, max_length=32, pattern=r"^[A-Za-z0-9][A-Za-z0-9._-]*$")]
Point = tuple[Number, Number]
MAX_VERTICES = MAX_OBSTACLE_VERTICES


class ObstacleIn(Strict):
    """A building: its outline as ``polygon`` [[x, y], ...] in field metres (x east, y north
    of the SW corner) or as ``latlon`` [[lat, lon], ...] in degrees, 3-64 vertices in either
    winding order. Without ``id`` the rover makes one. The rover checks the rest: inside the
    field, not crossing itself, the home point outside, the team's set still one datagram.
    """

    id: ObstacleId | None = None
    polygon: Annotated[list[Point], Field(min_length=3, max_length=MAX_VERTICES)] | None = None
    latlon: Annotated[list[Point], Field(min_length=3, max_length=MAX_VERTICES)] | None = None

    @model_validator(mode="after")
    def _outline(self) -> ObstacleIn:
        if (self.polygon is None) == (self.latlon is None):
            raise ValueError("obstacle needs its outline as 'polygon' (field metres) or as 'latlon', not both")
        for lat, lon in self.latlon or ():
            if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
                raise ValueError(f"latlon: ({lat}, {lon}) is not a latitude/longitude pair in degrees")
        return self


class ObstacleOut(BaseModel):
    id: str
    polygon: list[list[float]] = Field(description="[[x, y], ...] field metres")
    latlon: list[list[float]] = Field(description="[[lat, lon], ...] degrees")


class ObstaclesOut(VersionRef):
    """The team's buildings: ``source`` "config" until an operator first edits the set."""

    source: Literal["config", "edited"]
    obstacles: list[ObstacleOut]


class ObstacleChangeOut(ChangeOut):
    obstacle_id: str


class DetectionIn(Strict):
    """What an onboard detector saw: a tag id, what it is (``ied``, ``hvt``, ...) and where."""

    tag_id: Annotated[int, Field(strict=True, ge=0, le=2**31 - 1)]
    kind: Annotated[str, Field(min_length=1, max_length=32, pattern=r"^[A-Za-z0-9_.-]+$")]
    x: Number | None = None
    y: Number | None = None
    lat: Latitude | None = None
    lon: Longitude | None = None
    detector: Annotated[str, Field(min_length=1, max_length=16, pattern=r"^[A-Za-z0-9][A-Za-z0-9._-]*$")] | None = None

    @model_validator(mode="after")
    def _place(self) -> DetectionIn:
        local = self.x is not None and self.y is not None
        geo = self.lat is not None and self.lon is not None
        if local == geo:
            raise ValueError("detection needs its place as x and y (field metres) or as lat and lon, not both")
        return self


class DetectionOut(BaseModel):
    detector: str
    tag_id: int
    kind: str
    x: float
    y: float
    lat: float
    lon: float
    t: float | None = Field(None, description="wall-clock seconds it was reported here (null: heard from a peer)")
    marker_kind: str | None = Field(None, description="ee or dd: the kind the swarm carries, when known")
    marker_id: str | None = Field(None, description="the marker a detection rule made of it")
    shared: bool = Field(False, description="recorded by the rover, so it spreads to the team")


class DetectionsOut(BaseModel):
    rules: dict[str, str] = Field(description="detection kind -> marker kind; empty: rules off")
    detections: list[DetectionOut]


class DetectionPosted(BaseModel):
    detection: DetectionOut
    marker: MarkerChangeOut | None = None


class ReconstructionOut(BaseModel):
    """The team's time-averaged coverage sum_k c_k F_k at cell centres (row 0 north)."""

    width: int
    height: int
    data: list[float] | None = Field(description="null before any coverage")
    team_size: int
    target_version: int


class MetricPoint(BaseModel):
    t: float = Field(description="seconds since the target took effect")
    value: float | None
    normalized: float | None


class MetricHistoryOut(BaseModel):
    target_version: int
    since: float | None = Field(description="wall-clock seconds of the target change")
    points: list[MetricPoint]


class Health(BaseModel):
    ok: bool
    detail: str = ""


class Readiness(BaseModel):
    ready: bool
    driver: str
    control_loop: str
    detail: str = ""


class ErrorItem(BaseModel):
    loc: str
    msg: str


class ErrorOut(BaseModel):
    """Every 4xx: ``detail`` is one line naming the problem; ``errors`` lists each field."""

    detail: str
    errors: list[ErrorItem] = []


class StatusPosition(BaseModel):
    lat: float | None = None
    lon: float | None = None
    x: float
    y: float


class StatusTarget(VersionRef):
    model_config = ConfigDict(extra="allow")

    active: bool = False
    kind: str | None = None
    time: float | None = Field(None, description="wall-clock seconds the target took effect")
    digest: str | None = None


class StatusMetric(BaseModel):
    value: float | None = None
    normalized: float | None = None
    K: int | None = Field(None, description="basis modes per axis this rover uses")
    K_for_team: int | None = Field(None, description="the fewest modes per axis the team heard needs "
                                                     "(above K: raise K on every rover; above K_max: split the team)")
    K_max: int | None = Field(None, description="the most modes per axis a rover's messages carry")
    largest_team: int | None = Field(None, description="the most rovers one team may have: what K_max modes serve")


class StatusPeer(BaseModel):
    model_config = ConfigDict(extra="allow")

    id: str
    team: str | None = None
    position: StatusPosition | None = None
    battery: float | None = None
    mode: str | None = None
    age_s: float
    lost: bool


class StatusOut(BaseModel):
    """``GET /api/status``; the rover may add fields beyond these, which pass through."""

    model_config = ConfigDict(extra="allow")

    id: str
    team: str
    role: str | None = None
    position: StatusPosition | None = None
    heading_deg: float | None = None
    speed: float | None = None
    battery: float | None = None
    mode: str | None = None
    link: Literal["up", "down"]
    ip: str | None = None
    target: StatusTarget
    metric: StatusMetric
    command: str
    peers: list[StatusPeer]


# ----------------------------------------------------------------------------- websocket


class WsMessage(BaseModel):
    """A client message on ``/ws``: ``type`` picks the action; ``id`` is echoed in the answer.

    - ``auth`` {token}; ``deploy`` {target: PUT /api/target body} (or the body's keys inline);
      ``clear``; ``marker`` {action: add|remove, ...MarkerIn or id}; ``obstacle`` {action:
      add|remove, obstacle_id, polygon or latlon}; ``stop``/``recall``/``resume``;
      ``ping``.
    """

    model_config = ConfigDict(extra="allow")

    type: Literal["auth", "deploy", "clear", "marker", "obstacle", "stop", "recall", "resume", "ping"]
    id: str | int | None = None
