"""The other rovers as this one knows them: the peer table and the team it fuses with.

Every rover heard is listed (any team: the planner keeps clear of all of them, the operator
sees all of them); only teammates that are fresh, share the basis and steer by the same
target join team fusion. Positions are kept in THIS rover's field metres.
"""

from __future__ import annotations

import logging
import math
import operator
import time
from collections.abc import Iterator
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from ..control import ErgodicController
from ..control.encounter import could_meet_one
from ..control.ergodic import TeamView
from ..control.field import Field
from ..control.step import PeerTable
from ..control.step import team_view as step_team_view
from ..vocabulary import Version

logger = logging.getLogger("rover_agent.rover")
FloatArray = NDArray[np.float64]

# A peer's last velocity is carried on for at most this long (s); after that it is a disc
# standing where it was last seen heading, as its heartbeat says nothing newer.
PEER_MOTION_S = 2.0
# A peer table's fusion reads neither the agent's position nor its duration.
_NOWHERE = np.zeros((1, 2))
_NO_DURATION = np.zeros(1)


@dataclass
class Peer:
    """What this rover last heard from another one; ``stamp`` is this rover's time.monotonic().

    ``ck`` is None while the peer has no coverage yet or uses another basis; ``position`` is
    None while it has no fix. ``velocity`` (m/s east/north) and ``duration_s`` (the time its
    c_k averages over) let the controller forecast the peer's coverage over the horizon.

    ``position`` is in THIS rover's field metres: the peer's reported lat/lon (``geo``)
    projected into this rover's field whenever it gave one, since its own x/y are measured
    from its own field corners, which a teammate configured differently does not share.
    ``reported`` keeps the x/y it sent, ``placed_by`` says which of the two ``position`` is
    ("gps" or "reported").

    An entry is replaced whole by every heartbeat (``Peers.update``), never changed in place
    but for ``lost``: the team view's rows are kept per set of entries (``Peers._rows``).
    """

    id: str
    team: str
    ck: FloatArray | None
    stamp: float
    target_version: Version | None = None
    position: tuple[float, float] | None = None
    velocity: tuple[float, float] = (0.0, 0.0)
    command_version: Version | None = None
    duration_s: float = 0.0
    role: str = ""
    battery: float | None = None
    mode: str = ""
    geo: tuple[float, float] | None = None  # (lat, lon) as the peer reported it
    lost: bool = False
    obstacles_version: Version | None = None
    reported: tuple[float, float] | None = None  # (x, y) in the peer's own field, as it sent them
    placed_by: str = "reported"


class _Rows(NamedTuple):
    """The part of a ``PeerTable`` that changes only with the teammates' heartbeats."""

    ck: FloatArray
    duration: FloatArray
    position: FloatArray
    velocity: FloatArray


class Peers:
    """The peer table (the only writer of it) and the views the rover derives from it."""

    def __init__(self, own_id: str, team: str, field: Field, controller: ErgodicController, *,
                 dropout_s: float, time_scale: float = 1.0) -> None:
        self.own_id = own_id
        self.team = team
        self.field = field
        self.controller = controller
        self.dropout_s = dropout_s
        self.time_scale = time_scale
        self._geo = field.projector
        self._lengths = (float(field.lengths[0]), float(field.lengths[1]))
        self._table: dict[str, Peer] = {}
        # The teammates' rows as the control step takes them, for the entries they were made
        # from (see ``_rows``).
        self._rows_of: tuple[tuple[Peer, ...], _Rows] | None = None

    # ------------------------------------------------------------------ the table

    def __iter__(self) -> Iterator[Peer]:
        return iter(self._table.values())

    def __len__(self) -> int:
        return len(self._table)

    def __contains__(self, peer_id: object) -> bool:
        return peer_id in self._table

    def __getitem__(self, peer_id: str) -> Peer:
        return self._table[peer_id]

    def get(self, peer_id: str) -> Peer | None:
        return self._table.get(peer_id)

    def values(self) -> list[Peer]:
        return list(self._table.values())

    def update(
        self, peer_id: str, *, team: str, ck: FloatArray | None, target_version: Version | None = None,
        position: tuple[float, float] | None = None, velocity: tuple[float, float] = (0.0, 0.0),
        duration_s: float = 0.0, stamp: float | None = None, role: str = "", battery: float | None = None,
        mode: str = "", geo: tuple[float, float] | None = None, command_version: Version | None = None,
        obstacles_version: Version | None = None,
    ) -> Peer | None:
        """Record what a peer last told the swarm -> the entry it replaced (None if new).

        ``ck`` (K, K) or None (no coverage yet, or another basis: listed, not fused); a c_k
        of the wrong shape or not finite is a ValueError. ``stamp`` is this rover's
        time.monotonic(). This rover itself is never listed.
        """
        was = self._table.get(peer_id)
        if peer_id == self.own_id:
            return was
        c = None
        if ck is not None:
            c = np.asarray(ck, dtype=np.float64)
            shape = self.controller.basis.shape
            if c.shape != shape or not np.isfinite(c).all():
                raise ValueError(f"peer {peer_id}: c_k must be finite with shape {shape}, got {c.shape}")
        placed, placed_by = self.place(position, geo)
        self._table[peer_id] = Peer(
            peer_id, team, c, time.monotonic() if stamp is None else stamp, target_version, placed, velocity,
            command_version, duration_s, role, battery, mode, geo, obstacles_version=obstacles_version,
            reported=position, placed_by=placed_by,
        )
        return was

    def mark_lost(self, peer_id: str) -> bool:
        """Mark a silent peer lost -> whether it was not already."""
        p = self._table.get(peer_id)
        if p is None or p.lost:
            return False
        p.lost = True
        return True

    def place(self, reported: tuple[float, float] | None,
              geo: tuple[float, float] | None) -> tuple[tuple[float, float] | None, str]:
        """Where a peer is in this rover's field metres, and from what ("gps" or "reported").

        A peer's own x/y are measured from its own field corners, right here only if the
        team shares one config; its lat/lon are the same for everyone, so they win whenever
        they make a finite point. A peer far outside this field (a neighbouring one) keeps
        its far-away position: the planner's reach filter leaves it out, nothing clamps it
        onto this field's edge. With no usable lat/lon the reported x/y are the best there is.
        """
        if reported is None:
            return None, "reported"
        if geo is not None:
            lat, lon = geo
            if math.isfinite(lat) and math.isfinite(lon) and -90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0:
                x, y = self._geo.to_local(lat, lon)
                if math.isfinite(x) and math.isfinite(y):
                    return (x, y), "gps"
        return (float(reported[0]), float(reported[1])), "reported"

    def newest(self, heard: str) -> Version | None:
        """The newest version teammates' heartbeats say they hold for ``heard`` ("target",
        "command" or "obstacles"): a change made here must order after it."""
        best: Version | None = None
        for p in self._table.values():
            if p.team != self.team:
                continue
            v = {"target": p.target_version, "command": p.command_version, "obstacles": p.obstacles_version}[heard]
            if v is not None and (best is None or v > best):
                best = v
        return best

    # ------------------------------------------------------------------ team fusion

    def teammates(self, now: float, target_version: Version) -> list[Peer]:
        """The peers whose c_k join this rover's: same team, heard within the dropout time,
        same basis, and steering by the same target (a c_k restarts with each target)."""
        out = []
        for p in self._table.values():
            if p.team != self.team or p.ck is None or p.lost or now - p.stamp > self.dropout_s:
                continue
            tv = p.target_version
            if tv is not None and tv.origin and tv != target_version:
                continue
            if tv is not None and not tv.origin and tv.counter != target_version.counter:
                continue
            out.append(p)
        return out

    def peer_table(self, now: float, target_version: Version) -> PeerTable:
        """The fresh teammates as the control step takes them (``control.step.PeerTable``).

        Their forecast is made at every tick, from this table: each placed teammate is
        carried on from its last position at its velocity for the time since this rover
        heard it (``age_s``, on the controller's clock), then straight on over the horizon.
        A rover's table changes at the gossip rate while it replans at the control rate, so
        the age matters; one without a position (a NaN row) is held at its c_k. Without the
        forecast every rover of a team sees the same deficit and all of them chase it together.
        """
        mates = self.teammates(now, target_version)
        rows = self._rows(mates)
        return PeerTable(rows.ck, rows.duration, rows.position, rows.velocity,
                         np.array([(now - p.stamp) * self.time_scale for p in mates], dtype=np.float64))

    def _rows(self, mates: list[Peer]) -> _Rows:
        """The c_k, durations, positions and velocities of ``mates`` stacked, read-only.

        Stacked again only when the teammates' entries change: an entry is replaced whole
        by each heartbeat (``update``), which comes a few times a second while the control
        step asks at every tick, and stacking a dozen (K, K) tables from Python was a fifth
        of a crowded rover's team view. Only the ages change from tick to tick."""
        key = tuple(mates)
        held = self._rows_of
        if held is not None and len(held[0]) == len(key) and all(map(operator.is_, held[0], key)):
            return held[1]
        K = self.controller.basis.shape[0]
        rows = _Rows(
            np.array([p.ck for p in mates], dtype=np.float64).reshape(-1, K, K),
            np.array([p.duration_s for p in mates], dtype=np.float64),
            np.array([p.position if p.position is not None else (math.nan, math.nan) for p in mates],
                     dtype=np.float64).reshape(-1, 2),
            np.array([p.velocity for p in mates], dtype=np.float64).reshape(-1, 2),
        )
        for a in rows:
            a.flags.writeable = False  # shared by every tick until the next heartbeat
        self._rows_of = (key, rows)
        return rows

    def team_view(self, own: FloatArray, now: float, target_version: Version) -> TeamView:
        """Team c_k (the mean over this rover and its fresh teammates), the team size, and
        how the teammates will move it over the horizon, for one agent: ``ck`` (1, K, K),
        ``size`` (1,), ``forecast`` (1, K, K) or None. The same fusion the control step makes
        (``control.step.team_view`` with this rover's ``peer_table``)."""
        return step_team_view(self.controller, _NOWHERE, own[None], _NO_DURATION, self.peer_table(now, target_version))

    # ------------------------------------------------------------------ the planner's neighbours

    def neighbours(self, here: FloatArray, now: float, *, reach_base: float, max_speed: float,
                   time_horizon: float, k: int) -> tuple[FloatArray, FloatArray]:
        """The other rovers the planner must keep clear of -> positions, velocities (1, M, 2).

        Every rover heard, of any team (a disc is a disc), carried on at its last velocity
        for the time since it was heard, but only as far as its velocity still means
        something (``PEER_MOTION_S``). Only those that could come within the planner's
        reach ``reach_base`` during its look-ahead, this rover driving anywhere at up to
        ``max_speed`` and the peer keeping its velocity (``planner.could_meet``: the others
        change nothing the planner decides), or that are within twice that reach (where
        the planner turns a preference to pass on the right), and at most the ``k``
        nearest, are kept. With none kept the planner is not called at all.
        """
        # Plain floats, one peer at a time, and numpy only for the distances: this runs every
        # control tick over every rover heard, and numpy calls on 2-vectors per peer made it
        # the largest part of a tick among 20 rovers; ``could_meet_one`` is ``could_meet`` on
        # the floats already in hand, the same answer without a numpy call. The few kept are
        # chosen and ordered in Python too, stably as argsort(kind="stable") would.
        L1, L2 = self._lengths
        hx, hy = here[0].tolist()
        dropout, scale = self.dropout_s, self.time_scale
        rows: list[tuple[float, float, float, float]] = []  # (x, y, vx, vy)
        dxs: list[float] = []
        dys: list[float] = []
        meets: list[bool] = []
        for p in self._table.values():
            age = now - p.stamp
            if p.position is None or p.lost or age > dropout:
                continue
            if age <= PEER_MOTION_S:
                vx, vy = float(p.velocity[0]), float(p.velocity[1])
                carry = age * scale
            else:
                vx = vy = 0.0
                carry = PEER_MOTION_S * scale
            # The carried-on position stays in the field (a rover does not drive through its
            # fence), but one already outside it (on a neighbouring field) is not pulled in
            # onto this field's edge, where it would be a disc that is not there.
            bx, by = p.position
            x, y = bx + vx * carry, by + vy * carry
            if not (0.0 <= x <= L1):  # inside the field the bounds below change nothing
                x = min(max(x, min(bx, 0.0)), max(bx, L1))
            if not (0.0 <= y <= L2):
                y = min(max(y, min(by, 0.0)), max(by, L2))
            dx, dy = x - hx, y - hy
            rows.append((x, y, vx, vy))
            dxs.append(dx)
            dys.append(dy)
            meets.append(could_meet_one(dx, dy, vx, vy, reach_base, max_speed, time_horizon))
        if not rows:
            return np.zeros((1, 0, 2)), np.zeros((1, 0, 2))
        dist: list[float] = np.hypot(dxs, dys).tolist()
        band = 2.0 * reach_base
        near = [i for i, d in enumerate(dist) if d <= band or meets[i]]
        near.sort(key=dist.__getitem__)  # stable: equal distances keep the table's order
        chosen = near[:k]
        if not chosen:
            return np.zeros((1, 0, 2)), np.zeros((1, 0, 2))
        kept = np.array([rows[i] for i in chosen], dtype=np.float64)  # (M, 4)
        return kept[None, :, :2], kept[None, :, 2:]
