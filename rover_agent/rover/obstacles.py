"""The obstacles book: the team's buildings, one versioned set.

An edit here replaces the whole set at the next version, is committed, then announced; a
newer set from a teammate replaces it the same way. Until the first edit the configured
buildings are in force (every rover of a team is expected to start from the same config).
Each change hands the control loop new obstacle maps: the outlines grown by the clearance
(what the planner keeps out of) and as drawn (what holds when a rover is inside the band).
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Callable, Sequence
from dataclasses import replace
from typing import Any

import numpy as np

from ..comms.wire import ObstaclePolygon, ObstaclesMsg, WireError
from ..config import RoverConfig
from ..config_types import polygon_problem
from ..control.field import Field
from ..control.geometry import grow_polygon
from ..control.obstacle_map import ObstacleMap, obstacle_map
from ..control.obstacle_map import inside as inside_obstacle
from ..state import ObstacleRecord
from ..vocabulary import MAX_OBSTACLE_ID, MAX_OBSTACLES, OBSTACLE_ID, Version, next_version
from .control_loop import ControlLoop
from .ledger import ChangeResult, Ledger
from .peers import Peers
from .targets import SIZE_PROBE, same_lengths

logger = logging.getLogger("rover_agent.rover")
Maps = tuple[ObstacleMap, ObstacleMap]


def obstacle_record(obstacle_id: str, points: Sequence[Sequence[float]]) -> ObstacleRecord:
    try:
        poly = tuple((float(p[0]), float(p[1])) for p in points)
    except (TypeError, ValueError, IndexError):
        raise ValueError("a polygon is a list of [x, y] pairs in field metres") from None
    return ObstacleRecord(obstacle_id, poly)


class ObstacleBook:
    """The buildings in force on this rover and the maps the planner uses."""

    def __init__(self, config: RoverConfig, field: Field, home: tuple[float, float], clearance: float,
                 ledger: Ledger, peers: Peers, control: ControlLoop) -> None:
        self.config = config
        self.field = field
        self.home = home
        self.clearance = clearance  # the planner's corner clearance
        self._ledger = ledger
        self._peers = peers
        self._control = control
        self._configured = tuple(ObstacleRecord(ob.id, tuple(poly))
                                 for ob, poly in zip(config.obstacles, config.obstacle_polygons))
        control.avoid(self.maps(self.records))

    @property
    def records(self) -> tuple[ObstacleRecord, ...]:
        """The buildings in force, in field metres."""
        state = self._ledger.state
        return state.obstacles if state.obstacles is not None else self._configured

    def maps(self, records: Sequence[ObstacleRecord]) -> Maps:
        grown = [grow_polygon(o.polygon, self.config.obstacle_clearance) for o in records]
        raw = [list(o.polygon) for o in records]
        return (obstacle_map(grown, self.field.lengths, self.clearance),
                obstacle_map(raw, self.field.lengths, self.clearance))

    def check(self, records: Sequence[ObstacleRecord], *, operator: bool) -> None:
        """ValueError naming what makes a set unusable; an operator's edit must also fit the
        swarm's one datagram and leave the home point reachable."""
        if len(records) > MAX_OBSTACLES:
            raise ValueError(f"at most {MAX_OBSTACLES} obstacles, got {len(records)}")
        ids = [o.id for o in records]
        for o in records:
            if not OBSTACLE_ID.match(o.id):
                raise ValueError(f"obstacle id {o.id!r}: 1-{MAX_OBSTACLE_ID} letters, digits, '.', '_' or '-'")
            if ids.count(o.id) > 1:
                raise ValueError(f"obstacle id {o.id!r} is used twice")
            problem = polygon_problem(o.polygon, self.field.lengths)
            if problem is not None:
                raise ValueError(f"obstacle {o.id!r}: {problem}")
        if not operator:
            return
        home = np.asarray(self.home, dtype=np.float64)
        raw = obstacle_map([list(o.polygon) for o in records], self.field.lengths) if records else None
        if raw is not None and bool(inside_obstacle(raw, home)):
            raise ValueError(f"the home point ({home[0]:.1f}, {home[1]:.1f}) m would lie inside a building")
        try:
            SIZE_PROBE.encode(self._msg(records, Version(2**63, "x" * 64)))
        except WireError as exc:
            raise ValueError(f"the obstacle set does not fit the swarm's messages: {exc}") from None

    def _msg(self, records: Sequence[ObstacleRecord], version: Version) -> ObstaclesMsg:
        return ObstaclesMsg(
            sender=self.config.id, team=self.config.team, version=version, lengths=self.field.lengths,
            polygons=tuple(ObstaclePolygon(id=o.id, points=o.polygon) for o in records))

    async def _edit(self, edit: Callable[[list[ObstacleRecord]], list[ObstacleRecord]], what: str,
                    source: str) -> ChangeResult:
        ledger = self._ledger
        async with ledger.lock:
            records = edit(list(self.records))
            self.check(records, operator=True)
            current = ledger.state.obstacles_version
            heard = self._peers.newest("obstacles")
            v = next_version(heard if heard is not None and heard > current else current, self.config.id)
            maps = await asyncio.to_thread(self.maps, records)
            await ledger.commit(replace(ledger.state, obstacles=tuple(records), obstacles_version=v))
            self._control.avoid(maps)
        await ledger.record(ledger.log.record_event("info", "obstacles",
                                                    f"{what} at {v} ({source}): {len(records)} obstacles"))
        logger.info("obstacles: %s at %s (%s); %d in force", what, v, source, len(records))
        ledger.announce(lambda a: a.announce_obstacles())
        return ChangeResult.of(True, v)

    async def add(self, points: Sequence[Sequence[float]], *, obstacle_id: str | None = None,
                  source: str = "api") -> ChangeResult:
        """Add a building (outline in field metres); ValueError for an unusable one or a taken id."""
        oid = obstacle_id or f"{self.config.id[:20]}-o{self._ledger.state.obstacles_version.counter + 1}"
        rec = obstacle_record(oid, points)

        def edit(current: list[ObstacleRecord]) -> list[ObstacleRecord]:
            if any(o.id == oid for o in current):
                raise ValueError(f"obstacle {oid!r} exists already (replace it instead)")
            return [*current, rec]

        result = await self._edit(edit, f"added {oid!r}", source)
        return replace(result, reason=oid)

    async def replace(self, obstacle_id: str, points: Sequence[Sequence[float]], *,
                      source: str = "api") -> ChangeResult:
        """Give an existing building a new outline; KeyError when there is none of that id."""
        rec = obstacle_record(obstacle_id, points)

        def edit(current: list[ObstacleRecord]) -> list[ObstacleRecord]:
            if not any(o.id == obstacle_id for o in current):
                raise KeyError(obstacle_id)
            return [rec if o.id == obstacle_id else o for o in current]

        return await self._edit(edit, f"replaced {obstacle_id!r}", source)

    async def remove(self, obstacle_id: str, *, source: str = "api") -> ChangeResult:
        """Remove a building; KeyError when there is none of that id."""
        def edit(current: list[ObstacleRecord]) -> list[ObstacleRecord]:
            if not any(o.id == obstacle_id for o in current):
                raise KeyError(obstacle_id)
            return [o for o in current if o.id != obstacle_id]

        return await self._edit(edit, f"removed {obstacle_id!r}", source)

    def current_msg(self) -> ObstaclesMsg | None:
        """The set in force as the swarm carries it; None while it is the configured one."""
        v = self._ledger.state.obstacles_version
        if v.counter == 0:
            return None
        return self._msg(self.records, v)

    async def adopt(self, msg: ObstaclesMsg, swarm_counts: Any) -> bool:
        """Adopt a teammate's obstacle set if it is for this team and field, valid, and newer."""
        if msg.team != self.config.team:
            return False
        if not same_lengths(msg.lengths, self.field.lengths):
            swarm_counts["obstacles_mismatch"] += 1
            logger.warning("obstacles %s from %s refused: for a %.1f x %.1f m field", msg.version, msg.sender,
                           *msg.lengths)
            return False
        records = [ObstacleRecord(p.id, tuple((float(x), float(y)) for x, y in p.points)) for p in msg.polygons]
        try:
            self.check(records, operator=False)
            maps = await asyncio.to_thread(self.maps, records)
        except ValueError as exc:
            swarm_counts["obstacles_invalid"] += 1
            logger.warning("obstacles %s from %s refused: %s", msg.version, msg.sender, exc)
            return False
        ledger = self._ledger
        async with ledger.lock:
            if msg.version <= ledger.state.obstacles_version:
                return False
            await ledger.commit(replace(ledger.state, obstacles=tuple(records), obstacles_version=msg.version))
            self._control.avoid(maps)
        await ledger.record(ledger.log.record_event("info", "obstacles", f"adopted {msg.version} from {msg.sender}: "
                                                    f"{len(records)} obstacles"))
        logger.info("obstacles %s (via %s): %d in force", msg.version, msg.sender, len(records))
        return True
