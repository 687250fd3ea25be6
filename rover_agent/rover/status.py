"""The ``GET /api/status`` document, built from what the rover's parts hold.

Pure: values in, one JSON-ready dict out, no I/O, so the status file, the API and tests all
get the same document and a test can build one from hand-made parts.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from ..config import RoverConfig
from ..control.basis import largest_team, modes_for_team
from ..state import ObstacleRecord, RoverState
from ..vocabulary import MAX_K
from .control_loop import ControlLoop
from .loop_stats import percentiles_ms
from .peers import Peer


@dataclass(frozen=True)
class StatusParts:
    """Everything the document reads, taken at one instant."""

    config: RoverConfig
    state: RoverState
    control: ControlLoop
    peers: Sequence[Peer]
    obstacles: Sequence[ObstacleRecord]
    gossip: Mapping[str, Any]
    faults: Mapping[str, int]
    uptime_s: float
    now: float  # time.monotonic()


def _peer_doc(p: Peer, now: float, dropout_s: float) -> dict[str, Any]:
    age = now - p.stamp
    ppos = None
    if p.position is not None:
        lat, lon = p.geo if p.geo is not None else (None, None)
        ppos = {"lat": lat, "lon": lon, "x": p.position[0], "y": p.position[1]}
    return {
        "id": p.id, "team": p.team, "role": p.role, "position": ppos, "placed_by": p.placed_by,
        "age_s": round(age, 3),
        "lost": p.lost or age > dropout_s, "battery": p.battery, "mode": p.mode,
        "target": None if p.target_version is None else {"version": p.target_version.counter,
                                                         "origin": p.target_version.origin},
    }


def _polygons(obstacles: Iterable[ObstacleRecord]) -> list[list[list[float]]]:
    return [[list(p) for p in o.polygon] for o in obstacles]


def build_status(parts: StatusParts) -> dict[str, Any]:
    """The status document: identity, position, link, target, metric, command, markers,
    detections, safety, buildings, planner, team, peers, gossip, loop, faults, uptime."""
    cfg, state, control, now = parts.config, parts.state, parts.control, parts.now
    tel, pos = control.telemetry, control.position
    position = None
    if tel is not None and pos is not None:
        position = {"lat": tel.lat, "lon": tel.lon, "x": pos[0], "y": pos[1]}
    link_up = tel is not None and tel.link == "up" and now - tel.stamp <= cfg.telemetry_timeout_s
    target = state.target
    tv = state.target_version
    return {
        "id": cfg.id,
        "team": cfg.team,
        "role": cfg.role,
        "position": position,
        "heading_deg": tel.heading_deg if tel else None,
        "speed": math.hypot(tel.v_east, tel.v_north) if tel else None,
        "battery": tel.battery if tel else None,
        "mode": tel.mode if tel else None,
        "link": "up" if link_up else "down",
        "target": {
            "version": tv.counter,
            "origin": tv.origin or None,
            "source": target.source if target else None,
            "kind": target.kind if target else None,
            "digest": target.digest if target else None,
            "active": control.steering.phik is not None,
            "adopted_at": target.received_at if target else None,  # wall clock, s
        },
        # K_for_team: the fewest modes that see every lattice the team heard could form
        # (``basis.modes_for_team``, not capped at what a STATE carries, K_max); above K, every
        # rover needs the larger K, and above K_max the team must be split into teams of at
        # most largest_team.
        "metric": {"value": control.metric_value, "normalized": control.metric_norm,
                   "K": cfg.K, "K_for_team": modes_for_team(control.team_size, most=None), "K_max": MAX_K,
                   "largest_team": largest_team(MAX_K)},
        "command": state.command.kind,
        "command_version": state.command.version,
        "command_origin": state.command.origin or None,
        "markers": [{"id": m.id, "kind": m.kind, "x": m.x, "y": m.y, "weight": m.weight,
                     "version": m.version, "origin": m.origin} for m in state.live_markers],
        "detections": [{"detector": d.detector, "tag_id": d.tag_id, "kind": d.kind, "marker_kind": d.marker_kind,
                        "x": d.x, "y": d.y} for d in state.detections],
        "safety": {"action": control.decision.action, "reason": control.decision.reason},
        # Polygons in field metres, as the app draws them; the ids and version beside.
        "obstacles": _polygons(parts.obstacles),
        "obstacle_set": {
            "version": state.obstacles_version.counter,
            "origin": state.obstacles_version.origin or None,
            "source": "config" if state.obstacles is None else "edited",
            "items": [{"id": o.id, "polygon": [list(p) for p in o.polygon]} for o in parts.obstacles],
        },
        "planner": {
            **control.planner,
            "safety_radius_m": cfg.safety_radius,
            "clearance_m": cfg.obstacle_clearance,
            "ticks": control.planner_stats.ticks,
            "duration_ms": percentiles_ms(control.planner_stats.durations),
        },
        "team_size": control.team_size,
        "peers": [_peer_doc(p, now, cfg.dropout_s) for p in sorted(parts.peers, key=lambda q: q.id)],
        "gossip": dict(parts.gossip),
        "loop": {"rate_hz": cfg.control_rate_hz, **control.loop_stats.summary()},
        "faults": dict(parts.faults),
        "uptime_s": round(parts.uptime_s, 3),
    }
