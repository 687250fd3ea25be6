"""Read models the routes answer with, built from the rover (``port.OperatedRover``) on each call.

Everything here reads the rover's own typed state; nothing is cached but the address the
rover is reached at. The team coverage the API serves is the rover's ``team_view()``: the
same fusion (fresh teammates, lost ones out, same target) the control tick steers by.
"""

from __future__ import annotations

import math
import socket
import time
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..comms.gossip import GossipStats
from ..control import drawing_density, reconstruct
from ..rover.ledger import ChangeResult
from ..state import MarkerRecord, TargetRecord
from .port import OperatedRover
from .tls import TlsMaterial

FloatArray = NDArray[np.float64]
MAX_RESOLUTION = 512


@dataclass(frozen=True)
class Change:
    """A rover ``ChangeResult`` as the API answers it: counter and origin apart (None if unset)."""

    applied: bool
    version: int
    origin: str | None
    reason: str

    @classmethod
    def of(cls, result: ChangeResult) -> Change:
        return cls(result.applied, result.version, result.origin or None, result.reason)

    def as_dict(self) -> dict[str, Any]:
        return {"applied": self.applied, "version": self.version, "origin": self.origin, "reason": self.reason}


def _finite(v: float | None) -> float | None:
    if v is None:
        return None
    f = float(v)
    return f if math.isfinite(f) else None


class RoverView:
    """Read models the routes answer with, built from the rover on each call."""

    def __init__(self, rover: OperatedRover, *, tls: TlsMaterial | None = None) -> None:
        self.rover = rover
        self.tls = tls
        self._ticks_seen: tuple[int, float] = (-1, time.monotonic())

    # ------------------------------------------------------------------ identity, versions

    @cached_property
    def ip(self) -> str | None:
        """The address operators reach this rover at: the API's bind address, or for a
        wildcard bind the address of the interface that routes off this host."""
        host = self.rover.config.http_host
        if host not in ("", "0.0.0.0", "::"):
            return host
        try:
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                s.connect(("10.255.255.255", 9))  # no packet is sent; only a route is chosen
                return str(s.getsockname()[0])
        except OSError:
            return None

    @property
    def id(self) -> str:
        return self.rover.config.id

    def target_version(self) -> tuple[int, str | None]:
        v = self.rover.state.target_version
        return v.counter, v.origin or None

    def markers_version(self) -> tuple[int, str | None]:
        v = self.rover.state.markers_version
        return v.counter, v.origin or None

    # ------------------------------------------------------------------ target

    def target_record(self) -> TargetRecord | None:
        return self.rover.state.target

    def target_grid(self, resolution: int | None = None) -> FloatArray | None:
        """The active target as densities summing to 1, (H, W) row 0 north; None if none.

        A drawing is converted the way the rover converts it; a target adopted from a peer
        as coefficients only is reconstructed (negative ripples clipped) at ``resolution``
        cells along the field's longer side.
        """
        rec = self.target_record()
        if rec is None:
            return None
        if rec.kind == "grid" and rec.data is not None:
            g = np.asarray(rec.data, dtype=np.float64)
        elif rec.kind == "drawing":
            g = drawing_density(rec.attract, rec.repel)
        elif rec.phik is not None:
            w, h = self.grid_size(resolution or 64)
            g = np.clip(reconstruct(rec.phik, self.rover.basis, w, h), 0.0, None)
        else:
            return None
        total = g.sum()
        return g / total if total > 0 else g

    def grid_size(self, resolution: int) -> tuple[int, int]:
        """(width, height) with ``resolution`` cells along the longer side, the field's aspect."""
        n = max(1, min(int(resolution), MAX_RESOLUTION))
        L1, L2 = (float(v) for v in self.rover.field.lengths)
        if L1 >= L2:
            return n, max(1, round(n * L2 / L1))
        return max(1, round(n * L1 / L2)), n

    # ------------------------------------------------------------------ markers

    def markers(self) -> list[MarkerRecord]:
        return list(self.rover.state.live_markers)

    def marker_docs(self) -> list[dict[str, Any]]:
        ms = self.markers()
        if not ms:
            return []
        geo = self.rover.field.to_geodetic(np.array([[m.x, m.y] for m in ms], dtype=np.float64))
        return [
            {"id": m.id, "kind": m.kind, "x": float(m.x), "y": float(m.y), "lat": float(g[0]), "lon": float(g[1]),
             "weight": float(m.weight), "origin": m.origin or None, "version": m.version or None}
            for m, g in zip(ms, geo)
        ]

    def to_local(self, lat: float, lon: float) -> tuple[float, float]:
        xy = self.rover.field.to_local(lat, lon)
        return float(xy[0]), float(xy[1])

    def to_geodetic(self, x: float, y: float) -> tuple[float, float]:
        g = self.rover.field.to_geodetic([x, y])
        return float(g[0]), float(g[1])

    # ------------------------------------------------------------------ coverage

    def team_coverage(self) -> tuple[FloatArray | None, int]:
        """The team's c_k and team size, exactly as the controller fuses them now."""
        view = self.rover.team_view()
        if view is None:
            return None, 0
        return np.asarray(view.ck[0], dtype=np.float64), int(view.size[0])

    def reconstruction_grid(self, resolution: int) -> tuple[dict[str, Any], FloatArray | None]:
        """(width, height, team_size, target_version) and the (H, W) coverage grid or None."""
        w, h = self.grid_size(resolution)
        ck, n = self.team_coverage()
        grid = None if ck is None else reconstruct(ck, self.rover.basis, w, h)
        return {"width": w, "height": h, "team_size": n, "target_version": self.target_version()[0]}, grid

    def reconstruction(self, resolution: int) -> dict[str, Any]:
        doc, grid = self.reconstruction_grid(resolution)
        return {**doc, "data": None if grid is None else grid.ravel().tolist()}

    # ------------------------------------------------------------------ status

    def status(self) -> dict[str, Any]:
        """The rover's status document with the API's additions: the address it is reached
        at, the field an operator draws on, the target's time, finite metric values."""
        doc = dict(self.rover.status())
        rec = self.target_record()
        doc["target"] = {**doc["target"], "time": rec.received_at if rec is not None else None}
        m = doc["metric"]
        doc["metric"] = {**m, "value": _finite(m["value"]), "normalized": _finite(m["normalized"])}
        doc["ip"] = self.ip
        doc["field"] = self.field_info()
        doc["tls"] = {"enabled": False} if self.tls is None else self.tls.status()
        return jsonsafe(doc)  # type: ignore[no-any-return]

    def field_info(self) -> dict[str, Any]:
        """The field an operator draws on: size in metres, GPS corners, the deploy grid."""
        f = self.rover.field
        L1, L2 = (float(v) for v in f.lengths)
        w, h = self.grid_size(100)
        return {
            "width_m": L1,
            "height_m": L2,
            "sw_lat": f.sw_lat,
            "sw_lon": f.sw_lon,
            "ne_lat": f.ne_lat,
            "ne_lon": f.ne_lon,
            "grid": {"width": w, "height": h},
        }

    def snapshot(self) -> dict[str, Any]:
        """The websocket's 5 Hz push: every known rover's place and state, metric, versions."""
        s = self.status()
        me = {k: s.get(k) for k in ("id", "team", "role", "position", "heading_deg", "speed", "battery", "mode", "link",
                                    "command")}
        me["safety"] = s.get("safety")
        return {
            "type": "snapshot",
            "t": time.time(),
            "rover": me,
            "peers": s.get("peers", []),
            "metric": s.get("metric"),
            "target": s.get("target"),
            "command": s.get("command"),
            "markers": self.marker_docs(),
            "obstacles": s.get("obstacles", []),
            "obstacle_set": s.get("obstacle_set"),
            "planner": s.get("planner"),
            "team_size": s.get("team_size"),
        }

    # ------------------------------------------------------------------ loop and link health

    def loop_alive(self, stall_s: float = 2.0) -> bool:
        """Whether the control loop ticked within ``stall_s`` (sampled on every call)."""
        ticks = self.rover.loop_stats.ticks
        now = time.monotonic()
        last, when = self._ticks_seen
        if ticks != last:
            self._ticks_seen = (ticks, now)
            return ticks > 0
        return ticks > 0 and now - when <= stall_s

    def gossip_stats(self) -> dict[str, Any] | None:
        """The gossip endpoint's counters while the rover is in a swarm, else None."""
        gossip = self.rover.gossip
        stats: GossipStats | None = None if gossip is None else gossip.stats
        return None if stats is None else stats.snapshot()


def jsonsafe(obj: Any) -> Any:
    """Non-finite floats -> None and numpy values -> Python, so the JSON is valid everywhere."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: jsonsafe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonsafe(v) for v in obj]
    if isinstance(obj, np.generic):
        return jsonsafe(obj.item())
    if isinstance(obj, np.ndarray):
        return jsonsafe(obj.tolist())
    return obj
