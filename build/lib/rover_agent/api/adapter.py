"""A thin read/write view of the daemon's ``Rover`` for the API.

The API only calls the rover's public methods (``apply_target``, ``clear_target``,
``command``, ``add_marker``, ``remove_marker``, ``status``, ``own_coverage``) and reads its
public attributes (``config``, ``field``, ``basis``, ``state``, ``peers``, ``loop_stats``).
Everything that depends on how those look -- versions as plain integers or as Lamport
``Version(counter, origin)`` pairs, markers with or without tombstones, a peer table as a
dict or as the gossip layer's ``PeerTable`` -- is absorbed here, so the routes stay the
same while the daemon grows.
"""

from __future__ import annotations

import math
import socket
import time
from collections.abc import Iterable
from dataclasses import dataclass
from functools import cached_property
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from ..control import drawing_density, reconstruct

FloatArray = NDArray[np.float64]
MAX_RESOLUTION = 512


class RoverLike(Protocol):
    """What the API needs of a rover; ``rover_agent.daemon.Rover`` is the real one."""

    config: Any
    field: Any
    basis: Any
    state: Any

    def status(self) -> dict[str, Any]: ...
    def own_coverage(self) -> dict[str, Any]: ...
    async def apply_target(self, spec: Any, **kw: Any) -> Any: ...
    async def clear_target(self, **kw: Any) -> Any: ...
    async def command(self, kind: str, **kw: Any) -> Any: ...
    async def add_marker(self, kind: str, x: float, y: float, **kw: Any) -> Any: ...
    async def remove_marker(self, marker_id: str, **kw: Any) -> Any: ...


def counter(v: Any) -> int:
    """The counter of a version that is an int, a ``Version`` or a {counter|version} dict."""
    if v is None:
        return 0
    if isinstance(v, int):
        return v
    if isinstance(v, dict):
        return int(v.get("counter", v.get("version", 0)) or 0)
    return int(getattr(v, "counter", 0))


def origin_of(v: Any, default: str | None = None) -> str | None:
    if isinstance(v, dict):
        return v.get("origin") or default
    o = getattr(v, "origin", None)
    return o if o else default


@dataclass(frozen=True)
class Change:
    """A rover ``ChangeResult`` seen through the API: counter and origin apart."""

    applied: bool
    version: int
    origin: str | None
    reason: str

    def as_dict(self) -> dict[str, Any]:
        return {"applied": self.applied, "version": self.version, "origin": self.origin, "reason": self.reason}


def change_of(result: Any, default_origin: str | None = None) -> Change:
    v = getattr(result, "version", 0)
    origin = getattr(result, "origin", None) or origin_of(v, default_origin)
    return Change(bool(getattr(result, "applied", False)), counter(v), origin,
                  str(getattr(result, "reason", "") or ""))


def _finite(v: Any) -> float | None:
    if v is None:
        return None
    f = float(v)
    return f if math.isfinite(f) else None


class RoverView:
    """Read models the routes answer with, built from the rover on each call."""

    def __init__(self, rover: RoverLike, *, gossip: Any = None) -> None:
        self.rover = rover
        self._gossip = gossip
        self._ticks_seen: tuple[int, float] = (-1, time.monotonic())

    # ------------------------------------------------------------------ identity, versions

    @cached_property
    def ip(self) -> str | None:
        """The address operators reach this rover at: the API's bind address, or for a
        wildcard bind the address of the interface that routes off this host."""
        host = str(getattr(self.rover.config, "http_host", "") or "")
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
        return str(self.rover.config.id)

    @property
    def gossip(self) -> Any:
        return self._gossip if self._gossip is not None else getattr(self.rover, "gossip", None)

    def target_version(self) -> tuple[int, str | None]:
        state = self.rover.state
        v = state.target_version
        rec = state.target
        return counter(v), origin_of(v, rec.origin if rec is not None else None)

    def markers_version(self) -> tuple[int, str | None]:
        v = self.rover.state.markers_version
        return counter(v), origin_of(v)

    # ------------------------------------------------------------------ target

    def target_record(self) -> Any:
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
        kind = getattr(rec, "kind", "grid")
        if kind == "grid" and getattr(rec, "data", None) is not None:
            g = np.asarray(rec.data, dtype=np.float64)
        elif kind == "drawing":
            g = drawing_density(rec.attract, rec.repel)
        elif getattr(rec, "phik", None) is not None:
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

    def markers(self) -> list[Any]:
        state = self.rover.state
        live = getattr(state, "live_markers", None)
        items: Iterable[Any] = live if live is not None else state.markers
        return [m for m in items if not getattr(m, "removed", False)]

    def marker_docs(self) -> list[dict[str, Any]]:
        ms = self.markers()
        if not ms:
            return []
        geo = self.rover.field.to_geodetic(np.array([[m.x, m.y] for m in ms], dtype=np.float64))
        return [
            {"id": m.id, "kind": m.kind, "x": float(m.x), "y": float(m.y), "lat": float(g[0]), "lon": float(g[1]),
             "weight": float(m.weight), "origin": getattr(m, "origin", None) or None,
             "version": counter(getattr(m, "version", None)) or None}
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
        """The team's c_k (mean of this rover's and its fresh teammates') and the team size.

        Uses ``Rover.team_coverage()`` when the rover offers it; otherwise averages the same
        way the control loop does: same team, heard within the dropout time.
        """
        fn = getattr(self.rover, "team_coverage", None)
        if callable(fn):
            ck, n = fn()
            return (None if ck is None else np.asarray(ck, dtype=np.float64)), int(n)
        own = self.rover.own_coverage().get("ck")
        members: list[FloatArray] = [] if own is None else [np.asarray(own, dtype=np.float64)]
        cfg = self.rover.config
        now = time.monotonic()
        shape = tuple(self.rover.basis.shape)
        my_version, my_origin = self.target_version()
        for p in self._peer_objects():
            ck = getattr(p, "ck", None)
            stamp = getattr(p, "stamp", getattr(p, "arrived", None))
            if ck is None or stamp is None or getattr(p, "team", None) != cfg.team:
                continue
            if now - float(stamp) > float(cfg.dropout_s):
                continue
            tv = getattr(p, "target_version", None)
            if tv is not None and counter(tv) != my_version:
                continue
            if origin_of(tv) and my_origin and origin_of(tv) != my_origin:
                continue
            c = np.asarray(ck, dtype=np.float64)
            if c.shape == shape and np.all(np.isfinite(c)):
                members.append(c)
        if not members:
            return None, 0
        return np.mean(members, axis=0), len(members)

    def _peer_objects(self) -> list[Any]:
        peers = getattr(self.rover, "peers", None)
        if peers is None:
            return []
        if isinstance(peers, dict):
            return list(peers.values())
        try:
            return list(peers)
        except TypeError:
            return []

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
        """``Rover.status()`` with versions as counter + origin and the issue's extra fields."""
        doc = dict(self.rover.status())
        t = dict(doc.get("target") or {})
        v, o = self.target_version()
        rec = self.target_record()
        t["version"] = v
        t["origin"] = o
        t.setdefault("active", rec is not None)
        t.setdefault("kind", getattr(rec, "kind", None))
        t.setdefault("time", getattr(rec, "received_at", None) if rec is not None else None)
        doc["target"] = t
        m = doc.get("metric") or {}
        doc["metric"] = {"value": _finite(m.get("value")), "normalized": _finite(m.get("normalized"))}
        for key in ("command_version", "markers_version"):
            if key in doc and not isinstance(doc[key], int):
                doc[key] = counter(doc[key])
        doc.setdefault("ip", self.ip)
        doc["peers"] = [dict(p) for p in doc.get("peers") or []]
        doc["field"] = self.field_info()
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

    def loop_stats(self) -> Any:
        return getattr(self.rover, "loop_stats", None)

    def loop_alive(self, stall_s: float = 2.0) -> bool:
        """Whether the control loop ticked within ``stall_s`` (sampled on every call)."""
        ls = self.loop_stats()
        if ls is None:
            return False
        now = time.monotonic()
        ticks = int(ls.ticks)
        last, when = self._ticks_seen
        if ticks != last:
            self._ticks_seen = (ticks, now)
            return ticks > 0
        return ticks > 0 and now - when <= stall_s

    def gossip_stats(self, status: dict[str, Any] | None = None) -> dict[str, Any] | None:
        """The gossip endpoint's counters: from the endpoint given to the app, else from the
        ``gossip`` section of the rover's status (present while the rover is in a swarm)."""
        stats = getattr(self.gossip, "stats", None)
        snap = getattr(stats, "snapshot", None)
        if callable(snap):
            return snap()  # type: ignore[no-any-return]
        doc = (status if status is not None else self.rover.status()).get("gossip")
        if isinstance(doc, dict) and "packets_in" in doc:
            return doc
        return None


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
