"""Scenario files: what an operator writes to describe a simulated mission.

A scenario is a TOML file (see ``scenarios/README.md`` for the format with an example of
every key). This module reads one into typed, validated objects and rasterizes its shapes;
it does no simulation. Every error is a ``ScenarioError`` that names the key at fault.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from .. import gridfile
from ..control.basis import ROVER_K
from ..control.geometry import inside_polygon, signed_area2
from ..vocabulary import MAX_K

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

SCENARIO_DIR = Path(__file__).resolve().parents[2] / "scenarios"


class ScenarioError(ValueError):
    """A scenario file that cannot be run, with the key at fault in the message."""


@dataclass(frozen=True)
class Region:
    """A named shape in field metres (east, north from the south-west corner)."""

    name: str
    shape: Literal["rect", "disc", "ring", "polygon"]
    params: dict[str, Any]

    def contains(self, points: FloatArray) -> BoolArray:
        """Which of (..., 2) points lie inside; NaN points never do."""
        p = np.asarray(points, dtype=np.float64)
        x, y = p[..., 0], p[..., 1]
        with np.errstate(invalid="ignore"):
            if self.shape == "rect":
                (x0, x1), (y0, y1) = self.params["x"], self.params["y"]
                return (x >= x0) & (x <= x1) & (y >= y0) & (y <= y1)
            if self.shape in ("disc", "ring"):
                cx, cy = self.params["center"]
                r2 = (x - cx) ** 2 + (y - cy) ** 2
                outer = self.params["radius"] if self.shape == "disc" else self.params["outer"]
                inner = 0.0 if self.shape == "disc" else self.params["inner"]
                return (r2 <= outer**2) & (r2 >= inner**2)
        return inside_polygon(p, self.params["points"])

    def polygon(self, sides: int = 24) -> FloatArray:
        """The shape's outline as (P, 2) corners; a disc becomes a regular polygon around it.

        The disc's polygon has the disc's area (circumradius r sqrt(2 pi / (P sin(2 pi / P))))
        so an obstacle drawn as a disc blocks as much ground as it says.
        """
        if self.shape == "rect":
            (x0, x1), (y0, y1) = self.params["x"], self.params["y"]
            return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=np.float64)
        if self.shape == "disc":
            (cx, cy), r = self.params["center"], self.params["radius"]
            a = 2.0 * np.pi * np.arange(sides) / sides
            R = r * np.sqrt(2.0 * np.pi / (sides * np.sin(2.0 * np.pi / sides)))
            return np.stack([cx + R * np.cos(a), cy + R * np.sin(a)], axis=-1)
        if self.shape == "polygon":
            return np.asarray(self.params["points"], dtype=np.float64)
        raise ValueError(f"{self.name}: a {self.shape} has no single outline")


@dataclass(frozen=True)
class TargetSpec:
    """A target as shapes (attract / repel region names), a grid file, or uniform."""

    attract: tuple[str, ...] = ()
    repel: tuple[str, ...] = ()
    grid: FloatArray | None = None
    smooth_cells: float = 1.0


@dataclass(frozen=True)
class MarkerSpec:
    kind: Literal["ee", "dd"]
    x: float
    y: float
    weight: float = 1.0
    at_s: float = 0.0  # when it becomes known (unless it must be found)
    found_by_sensor: bool = False  # known only once an agent comes within sensor range


@dataclass(frozen=True)
class Event:
    at_s: float
    action: Literal["set_target", "invert_target", "disable_agents", "add_marker"]
    target: TargetSpec | None = None
    region: str | None = None
    marker: MarkerSpec | None = None


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    field_m: tuple[float, float]
    grid: tuple[int, int]  # target raster (width, height)
    duration_s: float
    dt: float
    agents: tuple[int, ...]  # one run per swarm size
    start_x: tuple[float, float]
    start_y: tuple[float, float]
    max_speed: float
    dynamics: Literal["single_integrator", "unicycle"]
    dd_blockers: int
    horizon: int
    horizon_dt: float
    K: int  # basis modes per axis: control.K, else what rovers use (``basis.ROVER_K``)
    gossip_rate_hz: float
    gossip_delay_s: float
    gossip_loss: float
    dropout_s: float
    sensor_range_m: float
    regions: dict[str, Region]
    target: TargetSpec
    markers: tuple[MarkerSpec, ...]
    events: tuple[Event, ...]
    tags_count: int
    tags_region: str | None
    tags_inside: float
    seed: int
    extra: dict[str, Any] = field(default_factory=dict)
    obstacles: tuple[Region, ...] = ()  # buildings: rect, disc or polygon shapes
    planner: bool = False  # run the local planner (always on when obstacles exist)
    safety_radius_m: float = 1.0  # rover centres keep at least this apart
    clearance_m: float = 1.0  # how far out from a building's corners paths turn

    def cell_centres(self) -> FloatArray:
        """(H, W, 2) east/north centres of the target raster, row 0 north."""
        W, H = self.grid
        L1, L2 = self.field_m
        xs = (np.arange(W) + 0.5) * L1 / W
        ys = L2 - (np.arange(H) + 0.5) * L2 / H
        X, Y = np.meshgrid(xs, ys)
        return np.stack([X, Y], axis=-1)

    def mask(self, names: tuple[str, ...]) -> BoolArray:
        """Union of the named regions on the target raster (H, W)."""
        centres = self.cell_centres()
        out = np.zeros(centres.shape[:2], dtype=bool)
        for n in names:
            out |= self.regions[n].contains(centres)
        return out


# ----------------------------------------------------------------------------- parsing


def _get(table: dict[str, Any], key: str, kind: type | tuple[type, ...], where: str, default: Any = ...) -> Any:
    if key not in table:
        if default is ...:
            raise ScenarioError(f"{where}.{key}: missing")
        return default
    value = table[key]
    if kind is float and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    if not isinstance(value, kind) or (isinstance(value, bool) and kind is not bool):
        raise ScenarioError(f"{where}.{key}: expected {getattr(kind, '__name__', kind)}, got {value!r}")
    return value


def _pair(value: Any, where: str) -> tuple[float, float]:
    if not (isinstance(value, list) and len(value) == 2 and all(isinstance(v, (int, float)) for v in value)):
        raise ScenarioError(f"{where}: expected a pair of numbers, got {value!r}")
    return float(value[0]), float(value[1])


def _positive(value: float, where: str, allow_zero: bool = False) -> float:
    if not np.isfinite(value) or value < 0 or (value == 0 and not allow_zero):
        raise ScenarioError(f"{where}: must be {'>= 0' if allow_zero else '> 0'}, got {value}")
    return value


def _modes(ctl: dict[str, Any]) -> int:
    """control.K: modes per axis in 2..MAX_K; absent, what rovers use (``basis.ROVER_K``)."""
    K: int = _get(ctl, "K", int, "control", ROVER_K)
    if not 2 <= K <= MAX_K:
        raise ScenarioError(f"control.K: must lie in 2..{MAX_K} (what a rover's messages carry), got {K}")
    return K


def _region(raw: dict[str, Any], index: int, section: str = "regions") -> Region:
    where = f"{section}[{index}]"
    name = _get(raw, "name", str, where)
    shape = _get(raw, "shape", str, where)
    params: dict[str, Any]
    if shape == "rect":
        params = {"x": _pair(raw.get("x"), f"{where}.x"), "y": _pair(raw.get("y"), f"{where}.y")}
    elif shape == "disc":
        params = {"center": _pair(raw.get("center"), f"{where}.center"),
                  "radius": _positive(_get(raw, "radius", float, where), f"{where}.radius")}
    elif shape == "ring":
        params = {"center": _pair(raw.get("center"), f"{where}.center"),
                  "inner": _positive(_get(raw, "inner", float, where), f"{where}.inner", allow_zero=True),
                  "outer": _positive(_get(raw, "outer", float, where), f"{where}.outer")}
        if params["inner"] >= params["outer"]:
            raise ScenarioError(f"{where}: inner radius must be below the outer one")
    elif shape == "polygon":
        pts = raw.get("points")
        if not (isinstance(pts, list) and len(pts) >= 3):
            raise ScenarioError(f"{where}.points: a polygon needs at least three [x, y] points")
        params = {"points": [_pair(p, f"{where}.points") for p in pts]}
    else:
        raise ScenarioError(f"{where}.shape: expected rect, disc, ring or polygon, got {shape!r}")
    return Region(name, shape, params)


def _obstacle(raw: dict[str, Any], index: int, field_m: tuple[float, float]) -> Region:
    """A building: a region-like shape (rect, disc or polygon), named or not."""
    where = f"obstacles[{index}]"
    if not isinstance(raw, dict):
        raise ScenarioError(f"{where}: expected a table")
    reg = _region({"name": f"obstacle_{index}", **raw}, index, "obstacles")
    if reg.shape == "ring":
        raise ScenarioError(f"{where}.shape: an obstacle is a rect, disc or polygon, got 'ring'")
    pts = reg.polygon()
    nxt = np.roll(pts, -1, axis=0)
    if abs(signed_area2(pts)) < 1e-9 or not np.all(np.any(nxt != pts, axis=1)):
        raise ScenarioError(f"{where}: the shape has no area or repeats a corner")
    if np.any(pts.max(axis=0) <= 0) or np.any(pts.min(axis=0) >= np.asarray(field_m)):
        raise ScenarioError(f"{where}: the shape lies outside the field")
    return Region(reg.name, reg.shape, reg.params)


def _target(raw: dict[str, Any], where: str, regions: dict[str, Region], base: Path, grid: tuple[int, int]) -> TargetSpec:
    unknown = set(raw) - {"attract", "repel", "grid_csv", "uniform", "smooth_cells"}
    if unknown:
        raise ScenarioError(f"{where}: unknown keys {sorted(unknown)}")
    smooth = _positive(_get(raw, "smooth_cells", float, where, 1.0), f"{where}.smooth_cells", allow_zero=True)
    if "grid_csv" in raw:
        # The product's one grid reader: the files `rover-agent target put` takes read here too.
        path = base / _get(raw, "grid_csv", str, where)
        try:
            values = gridfile.read_grid(path)
        except gridfile.GridFileError as exc:
            raise ScenarioError(f"{where}.grid_csv: {exc}") from None
        return TargetSpec(grid=values, smooth_cells=smooth)
    names = []
    for key in ("attract", "repel"):
        lst = raw.get(key, [])
        if not isinstance(lst, list) or not all(isinstance(n, str) for n in lst):
            raise ScenarioError(f"{where}.{key}: expected a list of region names")
        for n in lst:
            if n not in regions:
                raise ScenarioError(f"{where}.{key}: no region named {n!r}")
        names.append(tuple(lst))
    return TargetSpec(attract=names[0], repel=names[1], smooth_cells=smooth)


def _marker(raw: dict[str, Any], where: str) -> MarkerSpec:
    kind = _get(raw, "kind", str, where)
    if kind not in ("ee", "dd"):
        raise ScenarioError(f"{where}.kind: expected 'ee' or 'dd', got {kind!r}")
    x, y = _pair([raw.get("x"), raw.get("y")], f"{where}.x/y")
    return MarkerSpec(
        kind,
        x,
        y,
        _positive(_get(raw, "weight", float, where, 1.0), f"{where}.weight"),
        _positive(_get(raw, "at_s", float, where, 0.0), f"{where}.at_s", allow_zero=True),
        _get(raw, "found_by_sensor", bool, where, False),
    )


def parse_scenario(text: str, *, name: str = "scenario", base: Path = Path(".")) -> Scenario:
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{name}: not valid TOML: {exc}") from None
    fld = _get(raw, "field", dict, name)
    field_m = (_positive(_get(fld, "width_m", float, "field"), "field.width_m"),
               _positive(_get(fld, "height_m", float, "field"), "field.height_m"))
    grid_raw = fld.get("grid", [100, 100])
    if not (isinstance(grid_raw, list) and len(grid_raw) == 2 and all(isinstance(v, int) and 4 <= v <= 1024 for v in grid_raw)):
        raise ScenarioError("field.grid: expected [width, height] cells, each in 4..1024")
    grid = (grid_raw[0], grid_raw[1])

    ag = _get(raw, "agents", dict, name)
    count = ag.get("count", 10)
    counts = tuple(count) if isinstance(count, list) else (count,)
    if not counts or not all(isinstance(c, int) and 1 <= c <= 100_000 for c in counts):
        raise ScenarioError(f"agents.count: expected a swarm size or a list of sizes in 1..100000, got {count!r}")
    start = ag.get("start", {"x": [0, field_m[0]], "y": [0, field_m[1]]})
    start_x, start_y = _pair(start.get("x"), "agents.start.x"), _pair(start.get("y"), "agents.start.y")
    dynamics = _get(ag, "dynamics", str, "agents", "single_integrator")
    if dynamics not in ("single_integrator", "unicycle"):
        raise ScenarioError(f"agents.dynamics: expected single_integrator or unicycle, got {dynamics!r}")

    regions: dict[str, Region] = {}
    for i, r in enumerate(raw.get("regions", [])):
        reg = _region(r, i)
        if reg.name in regions:
            raise ScenarioError(f"regions[{i}].name: {reg.name!r} is defined twice")
        regions[reg.name] = reg

    target = _target(raw.get("target", {}), "target", regions, base, grid)
    obstacles = tuple(_obstacle(o, i, field_m) for i, o in enumerate(raw.get("obstacles", [])))
    pl = raw.get("planner", {})
    unknown = set(pl) - {"enabled", "safety_radius_m", "clearance_m"}
    if unknown:
        raise ScenarioError(f"planner: unknown keys {sorted(unknown)}")
    planner = bool(obstacles) or _get(pl, "enabled", bool, "planner", False)
    markers = tuple(_marker(m, f"markers[{i}]") for i, m in enumerate(raw.get("markers", [])))

    events = []
    for i, ev in enumerate(raw.get("events", [])):
        where = f"events[{i}]"
        at = _positive(_get(ev, "at_s", float, where), f"{where}.at_s", allow_zero=True)
        action = _get(ev, "action", str, where)
        if action == "set_target":
            events.append(Event(at, "set_target", target=_target(ev.get("target", {}), f"{where}.target", regions, base, grid)))
        elif action == "invert_target":
            events.append(Event(at, "invert_target"))
        elif action == "disable_agents":
            reg = _get(ev, "region", str, where)
            if reg not in regions:
                raise ScenarioError(f"{where}.region: no region named {reg!r}")
            events.append(Event(at, "disable_agents", region=reg))
        elif action == "add_marker":
            events.append(Event(at, "add_marker", marker=_marker(ev.get("marker", {}), f"{where}.marker")))
        else:
            raise ScenarioError(f"{where}.action: expected set_target, invert_target, disable_agents or add_marker, "
                                f"got {action!r}")

    gs = raw.get("gossip", {})
    ctl = raw.get("control", {})
    sensor = raw.get("sensor", {})
    tags = raw.get("tags", {})
    tags_region = tags.get("region")
    if tags_region is not None and tags_region not in regions:
        raise ScenarioError(f"tags.region: no region named {tags_region!r}")
    loss = _get(gs, "loss", float, "gossip", 0.0)
    if not 0.0 <= loss < 1.0:
        raise ScenarioError(f"gossip.loss: must lie in [0, 1), got {loss}")
    inside = _get(tags, "inside", float, "tags", 0.8)
    if not 0.0 <= inside <= 1.0:
        raise ScenarioError(f"tags.inside: must lie in [0, 1], got {inside}")
    dt = _positive(_get(ctl, "dt", float, "control", 0.1), "control.dt")
    duration = _positive(_get(raw, "duration_s", float, name, 1800.0), "duration_s")
    return Scenario(
        name=_get(raw, "name", str, name, name),
        description=_get(raw, "description", str, name, ""),
        field_m=field_m,
        grid=grid,
        duration_s=duration,
        dt=dt,
        agents=counts,
        start_x=start_x,
        start_y=start_y,
        max_speed=_positive(_get(ag, "max_speed", float, "agents", 2.0), "agents.max_speed"),
        dynamics=dynamics,
        dd_blockers=int(_get(ag, "dd_blockers", int, "agents", 0)),
        horizon=int(_get(ctl, "horizon", int, "control", 15)),
        horizon_dt=_positive(_get(ctl, "horizon_dt", float, "control", 1.0), "control.horizon_dt"),
        K=_modes(ctl),
        gossip_rate_hz=_positive(_get(gs, "rate_hz", float, "gossip", 2.0), "gossip.rate_hz"),
        gossip_delay_s=_positive(_get(gs, "delay_s", float, "gossip", 0.1), "gossip.delay_s", allow_zero=True),
        gossip_loss=loss,
        dropout_s=_positive(_get(gs, "dropout_s", float, "gossip", 60.0), "gossip.dropout_s"),
        sensor_range_m=_positive(_get(sensor, "range_m", float, "sensor", 5.0), "sensor.range_m"),
        regions=regions,
        target=target,
        markers=markers,
        events=tuple(sorted(events, key=lambda e: e.at_s)),
        tags_count=int(_get(tags, "count", int, "tags", 0)),
        tags_region=tags_region,
        tags_inside=inside,
        seed=int(_get(raw, "seed", int, name, 0)),
        obstacles=obstacles,
        planner=planner,
        safety_radius_m=_positive(_get(pl, "safety_radius_m", float, "planner", 1.0), "planner.safety_radius_m", allow_zero=True),
        clearance_m=_positive(_get(pl, "clearance_m", float, "planner", 1.0), "planner.clearance_m"),
    )


def load_scenario(name_or_path: str) -> Scenario:
    """A scenario by file path, or by name from the repository's ``scenarios/`` folder."""
    path = Path(name_or_path)
    if not path.exists():
        candidate = SCENARIO_DIR / f"{name_or_path}.toml"
        if not candidate.exists():
            known = sorted(p.stem for p in SCENARIO_DIR.glob("*.toml"))
            raise ScenarioError(f"no scenario file {name_or_path!r}; known scenarios: {', '.join(known)}")
        path = candidate
    return parse_scenario(path.read_text(), name=path.stem, base=path.parent)
