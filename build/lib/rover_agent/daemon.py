"""``rover-agent run``: one rover's whole life.

Start: load the config (see ``rover_agent.config`` for its sources), lock the state
directory, restore the saved target, markers and command, build the field, basis and
controller, and make the driver. Then one asyncio task group runs, each task supervised
(a failure is logged, counted, and the task restarted with backoff; a *critical* task
failing makes the rover hold until it is back):

- ``control``: the control loop at ``control_rate_hz`` (tick duration and wake-up jitter
  measured): the ergodic controller plans, the local planner (``control.planner``) turns
  its plan into a velocity that enters no building and keeps clear of the rovers gossip
  tells of (skipped when there is nothing to avoid; its own time measured), and the
  safety layer (``rover_agent.safety``) has the last word,
- ``driver``: connects the vehicle, retrying with backoff, and watches its link,
- ``missionlog``: commits the buffered trajectory and metric rows once a second,
- ``status``: writes ``STATE_DIR/status.json`` once a second, the ``/api/status`` document,
  as a debugging aid for people and tests,
- ``inbox``: applies JSON files dropped into ``STATE_DIR/inbox/`` (a ``PUT /api/target``
  body, ``{"command": "stop" | "recall" | "resume"}``, ``{"clear_target": true}``,
  ``{"marker": {"kind", "x", "y", ["id", "weight"]}}`` or ``{"remove_marker": ID}``) and
  deletes each one only after the change is durably saved, with the file's stamp in the
  same write, so a file left behind by a kill in between is deleted, not applied twice;
  a debugging aid until the operator API is there,
- ``gossip`` (when the rover is in a swarm, see ``RoverConfig.gossip_enabled``): the
  ``comms.Gossip`` endpoint, with this ``Rover`` as its ``GossipHost``. It sends the
  rover's heartbeat (position, health, versions, own c_k) and offers what teammates send:
  their c_k and motion feed team fusion and the teammate forecast of every control tick;
  targets, commands, markers and detections newer than the ones in force are adopted,
  saved and re-broadcast, so an operator who reaches one rover reaches its whole team,
- whatever the API layer registers with ``Rover.add_task``.

They reach the rover only through ``Rover``'s methods: ``apply_target``, ``clear_target``,
``command``, ``add_marker``/``remove_marker``, ``add_detection``,
``add_obstacle``/``replace_obstacle``/``remove_obstacle``, the ``GossipHost`` methods
(``local_state``, ``current_*``, ``on_*``) and ``status``. A change made on this rover takes
the next Lamport version, is saved, then announced to the swarm. SIGINT/SIGTERM: hold,
close the driver, leave the swarm, save, flush the log, exit 0.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import contextvars
import fcntl
import json
import logging
import ipaddress
import math
import os
import re
import signal
import sys
import time
from collections import Counter, deque
from collections.abc import Awaitable, Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, TextIO

import numpy as np
from numpy.typing import NDArray

from .comms import Gossip, GossipConfig, next_version
from .comms.wire import (
    MAX_MARKER_ID,
    Codec,
    CommandAction,
    CommandMsg,
    DetectionMsg,
    MarkerAction,
    MarkerInfo,
    MarkerMsg,
    ObstaclePolygon,
    ObstaclesMsg,
    StateMsg,
    TargetMsg,
    Version,
    WireError,
)
from .config import (
    FIELD_HELP,
    FIELD_NAMES,
    MAX_OBSTACLES,
    OBSTACLE_ID,
    ConfigError,
    RoverConfig,
    load_config,
    polygon_problem,
)
from .control import (
    Basis,
    ControllerConfig,
    CoverageStats,
    ErgodicController,
    Marker,
    advance_stats,
    compose,
    coverage_coefficients,
    drawing_density,
    ergodic_metric,
    grid_coefficients,
    normalize_metric,
    start_stats,
)
from .control.field import GeoProjector
from .control.ergodic import fuse_team
from .control.planner import ObstacleMap, PlannerConfig, no_detour, obstacle_map, plan_velocity
from .control.planner import inside as inside_obstacle
from .drivers.base import Driver, DriverError, Telemetry
from .missionlog import MissionLog
from .safety import CommandState, Decision, Inputs, Limits, apply_command, decide, is_outside
from .state import (
    DetectionRecord,
    InboxStamp,
    MarkerRecord,
    ObstacleRecord,
    RoverState,
    StateStore,
    TargetRecord,
    atomic_write,
    parse_target,
)

logger = logging.getLogger("rover_agent.daemon")
FloatArray = NDArray[np.float64]

STATUS_FILE = "status.json"
INBOX_DIR = "inbox"
LOCK_FILE = "lock"
# A loop gap longer than this is not integrated as one straight segment of coverage.
MAX_SEGMENT_S = 1.0
SHUTDOWN_STEP_S = 0.5  # each shutdown step (hold, close, flush) gets at most this long
NO_FIX = "no-fix"  # the heartbeat's mode while this rover has no position to tell
_MARKER_ID = re.compile(rf"^[A-Za-z0-9][A-Za-z0-9._-]{{0,{MAX_MARKER_ID - 1}}}$")
_ACTION_OF: dict[str, CommandAction] = {"run": CommandAction.RESUME, "recall": CommandAction.RECALL,
                                        "stop": CommandAction.STOP}
_KIND_OF: dict[CommandAction, str] = {CommandAction.RESUME: "resume", CommandAction.RECALL: "recall",
                                      CommandAction.STOP: "stop"}
# Encodes (sealed, the larger form) to check a TARGET fits one datagram; never sends.
_SIZE_PROBE = Codec(bytes(32))
# A peer's last velocity is carried on for at most this long (s); after that it is a disc
# standing where it was last seen heading, as its heartbeat says nothing newer.
PEER_MOTION_S = 2.0
# The graph corners of the planner sit at least this far beyond a (grown) building.
MIN_CORNER_CLEARANCE_M = 0.5

TaskFactory = Callable[[], Awaitable[None]]
# The inbox file whose change is being made: ``Rover._save`` writes its stamp in the same
# state write as the change. A context variable, so only the inbox task's own calls carry
# it and a gossip adoption saved meanwhile (another task) does not.
_INBOX_FILE: contextvars.ContextVar[InboxStamp | None] = contextvars.ContextVar("inbox_file", default=None)


class _Stop(Exception):
    """Raised inside the task group to end it after a signal."""


# ----------------------------------------------------------------------------- loop timing


@dataclass
class LoopStats:
    """Counters and a sliding window of tick durations and wake-up lateness, in seconds."""

    window: int = 600
    ticks: int = 0
    missed: int = 0
    errors: int = 0
    durations: deque[float] = field(default_factory=deque)
    jitters: deque[float] = field(default_factory=deque)

    def add(self, duration: float, jitter: float) -> None:
        self.ticks += 1
        for q, v in ((self.durations, duration), (self.jitters, jitter)):
            q.append(v)
            if len(q) > self.window:
                q.popleft()

    @staticmethod
    def _pct(q: deque[float]) -> dict[str, float | None]:
        if not q:
            return {"p50": None, "p99": None, "max": None}
        a = np.fromiter(q, dtype=np.float64) * 1e3
        return {"p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)), "max": float(a.max())}

    def summary(self) -> dict[str, Any]:
        return {
            "ticks": self.ticks,
            "missed": self.missed,
            "errors": self.errors,
            "duration_ms": self._pct(self.durations),
            "jitter_ms": self._pct(self.jitters),
        }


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


@dataclass(frozen=True)
class ChangeResult:
    """The answer to an operator change: applied or not, why, and the version now in force
    (``version`` the Lamport counter, ``origin`` the rover that issued it)."""

    applied: bool
    version: int
    origin: str = ""
    reason: str = ""


def _heard_target(p: Peer) -> Version | None:
    return p.target_version


def _fmt(v: Version) -> str:
    return f"v{v.counter}@{v.origin or '-'}"


def _pair(v: Version) -> tuple[int, str]:
    return v.counter, v.origin


def _lamport(cmd: CommandState) -> Version:
    return Version(cmd.version, cmd.origin)


def _same_lengths(a: Sequence[float], b: Sequence[float]) -> bool:
    """Field sizes agree to float32 precision and a centimetre: coefficients are per field."""
    return all(abs(float(x) - float(y)) <= 1e-4 * max(abs(float(y)), 1.0) + 0.01 for x, y in zip(a, b))


def grow_polygon(points: Sequence[Sequence[float]], margin: float) -> list[tuple[float, float]]:
    """The outline moved out by ``margin``: each vertex along its corner bisector (a mitre).

    The planner's hard check is on the outline it is given and assumes the vehicle goes
    where it is told within a tick; a real one turns and brakes at finite rates, so the
    daemon hands it buildings grown by the configured clearance. Vertex p with the
    outward normals n1, n2 of its edges moves to p + margin (n1 + n2) / (1 + n1 . n2).
    """
    P = np.asarray(points, dtype=np.float64)
    if margin <= 0:
        return [(float(x), float(y)) for x, y in P]
    nxt = np.roll(P, -1, axis=0)
    area2 = float(np.sum(P[:, 0] * nxt[:, 1] - nxt[:, 0] * P[:, 1]))
    e = nxt - P
    n = np.stack([e[:, 1], -e[:, 0]], axis=-1) / np.linalg.norm(e, axis=-1, keepdims=True)
    if area2 < 0:  # clockwise: (e_y, -e_x) points inwards
        n = -n
    n_in = np.roll(n, 1, axis=0)
    offset = (n_in + n) / np.maximum(1.0 + np.sum(n_in * n, axis=-1, keepdims=True), 0.25)
    return [(float(x), float(y)) for x, y in P + margin * offset]


def _is_ipv4(text: str) -> bool:
    try:
        ipaddress.IPv4Address(text)
    except ValueError:
        return False
    return True


# ----------------------------------------------------------------------------- the rover


class Rover:
    """One rover: its state, its control loop and the methods the comms and API layers call."""

    def __init__(self, config: RoverConfig, driver: Driver, state_dir: Path, *, log: MissionLog | None = None) -> None:
        self.config = config
        self.driver = driver
        self.state_dir = Path(state_dir)
        self.field = config.field
        self._geo = GeoProjector(self.field.sw_lat, self.field.sw_lon)  # places peers (``_place_peer``)
        lengths = self.field.lengths
        self.basis = Basis(lengths, config.K)
        self.time_scale = config.sim_time_scale if config.driver == "sim" else 1.0
        self.period = 1.0 / config.control_rate_hz
        self.controller = ErgodicController(
            self.basis,
            ControllerConfig(
                dt=self.period * self.time_scale, horizon=config.horizon, max_speed=config.max_speed
            ),
        )
        hx, hy = (float(v) for v in self.field.to_local(*config.home))
        self.limits = Limits(
            lengths=lengths,
            home=(hx, hy),
            max_speed=config.max_speed,
            telemetry_timeout_s=config.telemetry_timeout_s,
            proposal_timeout_s=max(3.0 * self.period, 0.3),
            target_ttl_s=config.target_ttl_s,
            fence_lookahead_s=config.fence_lookahead_s,
            home_tolerance_m=config.home_tolerance_m,
        )
        self.store = StateStore(self.state_dir)
        self.log = log if log is not None else MissionLog(self.state_dir)
        self.state: RoverState = self.store.load()
        self.peers: dict[str, Peer] = {}
        self.swarm_counts: Counter[str] = Counter()  # swarm messages refused by this rover (not by gossip)
        self._gossip: Gossip | None = None
        self._gossip_stats: dict[str, Any] | None = None  # the last endpoint's counters, once closed
        self._target_msg: TargetMsg | None = None
        self.loop_stats = LoopStats(window=max(100, int(60 * config.control_rate_hz)))
        self.faults: Counter[str] = Counter()
        self._down: set[str] = set()
        self._tasks: list[tuple[str, TaskFactory, bool]] = []
        self._lock = asyncio.Lock()
        self._stop = asyncio.Event()
        self._started = time.monotonic()

        # Control memory, reset whenever the target changes.
        self._target_phik: FloatArray | None = None
        self.phik: FloatArray | None = None
        self._stats: CoverageStats | None = None
        self._plan = self.controller.initial_plan(1)
        self._segment_t: float | None = None  # monotonic time of the last integrated sample
        self._metric_value: float | None = None
        self._metric_norm: float | None = None
        self._metric_max: float | None = None
        self._team_size = 1

        # The local planner under the controller: buildings (the team's set) and peers.
        self.planner_config = PlannerConfig(
            safety_radius=config.safety_radius, clearance=max(config.obstacle_clearance, MIN_CORNER_CLEARANCE_M))
        self._config_obstacles = tuple(ObstacleRecord(ob.id, tuple(poly))
                                       for ob, poly in zip(config.obstacles, config.obstacle_polygons))
        empty = obstacle_map([], self.field.lengths)
        self._omaps: tuple[ObstacleMap, ObstacleMap] = (empty, empty)  # (grown by the clearance, as drawn)
        self._detour = no_detour(1)
        # state: idle (the controller is not driving), clear (the controller's velocity goes
        # out), detouring, blocked (standing still), inside (a building drawn over the rover).
        self._planner: dict[str, Any] = {"state": "idle", "neighbours": 0, "detour_goal": None}
        self.planner_stats = LoopStats(window=self.loop_stats.window)
        self._rebuild_obstacles()

        # What the last tick saw and did.
        self._telemetry: Telemetry | None = None
        self._position: tuple[float, float] | None = None
        self._proposal: tuple[float, float] | None = None
        self._proposal_t = 0.0
        self._decision = Decision("hold", reason="starting")
        self._held = False
        self._last_hold_t = -math.inf
        self._link_up = False

        if self.state.target is not None:
            try:
                self._target_phik = self._target_coefficients(self.state.target)
            except ValueError as exc:
                logger.error("restored target %s unusable (%s); holding without a target",
                             _fmt(self.state.target.lamport), exc)
                self.state = replace(self.state, target=None)
        self._recompose()
        if self.state.target is not None:
            logger.info(
                "restored target %s (%s, %s); command %s",
                _fmt(self.state.target.lamport), self.state.target.source, self.state.target.digest,
                self.state.command.kind,
            )
            # A kill between saving a change and logging it leaves the mission log without a
            # target the rover runs: record it now, once.
            rec = self.state.target
            if not self.log.has_target(rec.version, rec.origin):
                self._log_target(rec, applied=True)

    # ------------------------------------------------------------------ target and markers
    #
    # Every change has a Lamport version. One an operator makes on this rover takes the next
    # version after the newest this rover knows (``next_version``), is applied, saved, and
    # only then announced to the swarm. One that arrives from a peer (the ``on_*`` methods
    # of the swarm section below) is adopted only if it is newer than the one in force,
    # saved the same way, and gossip re-broadcasts it.

    def _target_coefficients(self, rec: TargetRecord) -> FloatArray:
        """phi_k of a target; ValueError when it makes no usable target for this field."""
        if rec.kind == "coefficients":
            assert rec.phik is not None and rec.lengths is not None
            if rec.phik.shape != self.basis.shape:
                raise ValueError(f"coefficients have shape {rec.phik.shape}, this rover uses K = {self.config.K}")
            if not _same_lengths(rec.lengths, self.field.lengths):
                raise ValueError(f"coefficients are for a {rec.lengths[0]:.1f} x {rec.lengths[1]:.1f} m field")
            if not np.all(np.isfinite(rec.phik)):
                raise ValueError("coefficients are not finite")
            return np.array(rec.phik, dtype=np.float64)
        if rec.kind == "grid":
            assert rec.data is not None
            grid = rec.data
        else:
            grid = drawing_density(rec.attract, rec.repel)
        return grid_coefficients(grid, self.basis)

    def _recompose(self) -> None:
        """The phi_k this rover steers by: the drawing's, with the live markers, for its role."""
        markers = [Marker(m.kind, m.x, m.y, m.weight) for m in self.state.live_markers]
        if self._target_phik is None and not markers:
            self.phik = None
        else:
            self.phik = compose(self.basis, self._target_phik, markers, role=self.config.role)
        self._metric_max = None
        self._target_msg = self._make_target_msg()

    def _reset_coverage(self) -> None:
        self._stats = None
        self._segment_t = None
        self._plan = self.controller.initial_plan(1)
        self._metric_value = self._metric_norm = self._metric_max = None

    async def _save(self, new_state: RoverState) -> None:
        stamp = _INBOX_FILE.get()
        if stamp is not None:  # a change from an inbox file: its stamp goes in the same write
            new_state = replace(new_state, inbox=stamp)
        await asyncio.to_thread(self.store.save, new_state)
        self.state = new_state

    async def _logged(self, fut: Any) -> None:
        """Wait for a mission-log row; a log failure is reported but never undoes a change."""
        try:
            await asyncio.wrap_future(fut)
        except Exception as exc:  # noqa: BLE001 - the log is secondary to the state file
            self.faults["missionlog"] += 1
            logger.error("mission log write failed: %s", exc)

    def _version(self, given: Version | int | None, current: Version, origin: str | None = None,
                 heard: Callable[[Peer], Version | None] | None = None) -> Version:
        """The version of a change made here: the next after the newest known, unless given.

        "Known" includes what teammates' heartbeats say they hold (``heard``): an operator
        acting here while a newer change is still on its way must not be overruled by it.
        """
        if given is None:
            newest = current
            if heard is not None:
                for p in self.peers.values():
                    v = heard(p) if p.team == self.config.team else None
                    if v is not None and v > newest:
                        newest = v
            return next_version(newest, self.config.id)
        if isinstance(given, Version):
            return given
        return Version(int(given), origin or self.config.id)

    async def apply_target(
        self, spec: Mapping[str, Any], *, version: Version | int | None = None, source: str = "api"
    ) -> ChangeResult:
        """Make a ``PUT /api/target`` body the active target; ValueError for a malformed one.

        The version is the next one after the newest known (a given ``version`` must be newer,
        else the body is ignored). The change is on disk before this returns, then announced.
        """
        async with self._lock:
            v = self._version(version, self.state.target_version, heard=_heard_target)
            rec = parse_target(spec, version=v.counter, origin=v.origin, source=source)
            reason = ""
            if v <= self.state.target_version:
                reason = f"version {_fmt(v)} is not newer than {_fmt(self.state.target_version)}"
            elif rec.team is not None and rec.team != self.config.team:
                reason = f"target is for team {rec.team!r}, this rover is in {self.config.team!r}"
            if reason:
                await self._logged(self._log_target(rec, applied=False))
                logger.info("target %s from %s ignored: %s", _fmt(v), source, reason)
                return ChangeResult(False, *_pair(self.state.target_version), reason)
            target_phik = await asyncio.to_thread(self._target_coefficients, rec)
            await self._install_target(rec, target_phik)
        await self._logged(self._log_target(rec, applied=True))
        logger.info("target %s from %s active (%s %dx%d, %s)", _fmt(v), source, rec.kind, rec.width, rec.height, rec.digest)
        self._announce_target()
        return ChangeResult(True, *_pair(v))

    async def _install_target(self, rec: TargetRecord | None, target_phik: FloatArray | None,
                              cleared_at: Version | None = None) -> None:
        """Save and switch to a new target (None: cleared); coverage restarts with it."""
        version = rec.lamport if rec is not None else cleared_at
        assert version is not None
        await self._save(replace(self.state, target=rec, target_version=version))
        self._target_phik = target_phik
        self._recompose()
        self._reset_coverage()

    def _log_target(self, rec: TargetRecord, *, applied: bool) -> Any:
        return self.log.record_target(
            version=rec.version, origin=rec.origin, team=rec.team, kind=rec.kind, width=rec.width,
            height=rec.height, digest=rec.digest, applied=applied, body=rec.to_json(),
        )

    async def clear_target(self, *, version: Version | int | None = None, source: str = "api") -> ChangeResult:
        """Drop the active target (the rover then holds); versioned like ``apply_target``."""
        async with self._lock:
            v = self._version(version, self.state.target_version, heard=_heard_target)
            if v <= self.state.target_version:
                return ChangeResult(False, *_pair(self.state.target_version), "not newer")
            await self._install_target(None, None, cleared_at=v)
        await self._logged(self.log.record_event("info", "target", f"target cleared at {_fmt(v)} ({source})"))
        logger.info("target cleared (%s, %s)", _fmt(v), source)
        self._announce_target()
        return ChangeResult(True, *_pair(v))

    async def command(self, kind: str, *, version: Version | int | None = None, origin: str | None = None) -> ChangeResult:
        """STOP, RECALL or RESUME; one that does not order after the command in force is ignored.

        See ``safety.CommandState.order``: a STOP beats a concurrent RESUME of the same counter.
        """
        v = self._version(version, _lamport(self.state.command), origin, heard=lambda p: p.command_version)
        new, current, v = await self._set_command(kind, v)
        if new is None:
            logger.info("command %s %s ignored (in force: %s %s)", kind, _fmt(v), current.kind, _fmt(_lamport(current)))
            return ChangeResult(False, current.version, current.origin, "not newer")
        self._announce_command()
        return ChangeResult(True, *_pair(v))

    async def _set_command(self, kind: str, v: Version) -> tuple[CommandState | None, CommandState, Version]:
        async with self._lock:
            current = self.state.command
            new = apply_command(current, kind, v.counter, v.origin)
            if new is not None:
                await self._save(replace(self.state, command=new))
        await self._logged(self.log.record_command(kind=kind, version=v.counter, origin=v.origin, applied=new is not None))
        if new is not None:
            logger.info("command %s (%s): now %s", kind, _fmt(v), new.kind)
        return new, current, v

    async def add_marker(
        self, kind: str, x: float, y: float, *, weight: float = 1.0, marker_id: str | None = None,
        version: Version | int | None = None, source: str = "api",
    ) -> ChangeResult:
        """Add (or move) an easter egg ``ee`` or disabling device ``dd`` at field metres (x, y)."""
        Marker(kind, x, y, weight)  # type: ignore[arg-type]  # validates kind, finiteness, weight
        if is_outside((x, y), self.field.lengths, tol=0.0):
            raise ValueError(f"marker ({x:.1f}, {y:.1f}) m lies outside the field")
        if marker_id is not None and not _MARKER_ID.match(marker_id):
            raise ValueError(f"marker id {marker_id!r}: 1-{MAX_MARKER_ID} letters, digits, '.', '_' or '-'")
        async with self._lock:
            v = self._version(version, self.state.markers_version)
            mid = marker_id or f"{self.config.id[:20]}-{v.counter}"
            old = self.state.marker(mid)
            if old is not None and v <= old.lamport:
                return ChangeResult(False, old.version, old.origin, "not newer")
            rec = MarkerRecord(mid, kind, float(x), float(y), float(weight), v.origin, v.counter)  # type: ignore[arg-type]
            await self._save(self.state.with_marker(rec))
            self._recompose()
        await self._log_marker(rec, source)
        self._announce_marker(rec)
        return ChangeResult(True, v.counter, v.origin, mid)

    async def remove_marker(self, marker_id: str, *, version: Version | int | None = None, source: str = "api") -> ChangeResult:
        """Remove a marker: it stays as a tombstone, so an older add cannot bring it back."""
        async with self._lock:
            v = self._version(version, self.state.markers_version)
            old = self.state.marker(marker_id)
            if old is None or old.removed:
                return ChangeResult(False, *_pair(self.state.markers_version), f"no marker {marker_id!r}")
            if v <= old.lamport:
                return ChangeResult(False, old.version, old.origin, "not newer")
            rec = replace(old, origin=v.origin, version=v.counter, removed=True)
            await self._save(self.state.with_marker(rec))
            self._recompose()
        await self._log_marker(rec, source)
        self._announce_marker(rec)
        return ChangeResult(True, v.counter, v.origin)

    async def _log_marker(self, rec: MarkerRecord, source: str) -> None:
        if rec.removed:
            await self._logged(self.log.record_detection(
                action="remove", marker_id=rec.id, kind=None, x=None, y=None, lat=None, lon=None, weight=None,
                origin=rec.origin))
        else:
            lat, lon = (float(c) for c in self.field.to_geodetic([rec.x, rec.y]))
            await self._logged(self.log.record_detection(
                action="add", marker_id=rec.id, kind=rec.kind, x=rec.x, y=rec.y, lat=lat, lon=lon, weight=rec.weight,
                origin=rec.origin))
        logger.info("marker %s %s (%s, %s)", rec.id, "removed" if rec.removed else f"{rec.kind} at ({rec.x:.1f}, {rec.y:.1f})",
                    _fmt(rec.lamport), source)

    async def add_detection(self, tag_id: int, kind: str, x: float, y: float) -> ChangeResult:
        """This rover saw tag ``tag_id`` (an ``ee`` or ``dd``) at field metres (x, y)."""
        Marker(kind, x, y)  # type: ignore[arg-type]  # validates kind and finiteness
        async with self._lock:
            old = next((d for d in self.state.detections if (d.detector, d.tag_id) == (self.config.id, tag_id)), None)
            v = next_version(old.lamport if old else None, self.config.id)
            lat, lon = (float(c) for c in self.field.to_geodetic([x, y]))
            rec = DetectionRecord(self.config.id, int(tag_id), kind, float(x), float(y), lat, lon,  # type: ignore[arg-type]
                                  v.counter, v.origin)
            await self._save(self.state.with_detection(rec))
        await self._log_detection(rec)
        if self._gossip is not None:
            self._gossip.announce_detection(self._detection_msg(rec))
        return ChangeResult(True, v.counter, v.origin)

    async def _log_detection(self, rec: DetectionRecord) -> None:
        await self._logged(self.log.record_detection(
            action="detect", marker_id=f"{rec.detector}/{rec.tag_id}", kind=rec.kind, x=rec.x, y=rec.y, lat=rec.lat,
            lon=rec.lon, weight=None, origin=rec.detector))

    # ------------------------------------------------------------------ obstacles
    #
    # The team's buildings are one versioned set, like the target: an edit here replaces the
    # whole set at the next version, is saved, then announced; a newer set from a peer
    # replaces it the same way. Until the first edit the configured buildings are in force
    # (every rover of a team is expected to start from the same config).

    @property
    def obstacles(self) -> tuple[ObstacleRecord, ...]:
        """The buildings in force, in field metres."""
        return self.state.obstacles if self.state.obstacles is not None else self._config_obstacles

    def _build_maps(self, records: Sequence[ObstacleRecord]) -> tuple[ObstacleMap, ObstacleMap]:
        clearance = self.planner_config.clearance
        grown = [grow_polygon(o.polygon, self.config.obstacle_clearance) for o in records]
        raw = [list(o.polygon) for o in records]
        return (obstacle_map(grown, self.field.lengths, clearance), obstacle_map(raw, self.field.lengths, clearance))

    def _rebuild_obstacles(self) -> None:
        self._omaps = self._build_maps(self.obstacles)
        self._detour = no_detour(1)

    def _check_obstacles(self, records: Sequence[ObstacleRecord], *, operator: bool) -> None:
        """ValueError naming what makes a set unusable; an operator's edit must also fit the
        swarm's one datagram and leave the home point reachable."""
        if len(records) > MAX_OBSTACLES:
            raise ValueError(f"at most {MAX_OBSTACLES} obstacles, got {len(records)}")
        ids = [o.id for o in records]
        for o in records:
            if not OBSTACLE_ID.match(o.id):
                raise ValueError(f"obstacle id {o.id!r}: 1-32 letters, digits, '.', '_' or '-'")
            if ids.count(o.id) > 1:
                raise ValueError(f"obstacle id {o.id!r} is used twice")
            problem = polygon_problem(o.polygon, self.field.lengths)
            if problem is not None:
                raise ValueError(f"obstacle {o.id!r}: {problem}")
        if not operator:
            return
        home = np.asarray(self.limits.home, dtype=np.float64)
        raw = obstacle_map([list(o.polygon) for o in records], self.field.lengths) if records else None
        if raw is not None and bool(inside_obstacle(raw, home)):
            raise ValueError(f"the home point ({home[0]:.1f}, {home[1]:.1f}) m would lie inside a building")
        msg = self._obstacles_msg(records, Version(2**63, "x" * 64))
        try:
            _SIZE_PROBE.encode(msg)
        except WireError as exc:
            raise ValueError(f"the obstacle set does not fit the swarm's messages: {exc}") from None

    def _obstacles_msg(self, records: Sequence[ObstacleRecord], version: Version) -> ObstaclesMsg:
        return ObstaclesMsg(
            sender=self.config.id, team=self.config.team, version=version, lengths=self.field.lengths,
            polygons=tuple(ObstaclePolygon(id=o.id, points=o.polygon) for o in records))

    async def _edit_obstacles(self, edit: Callable[[list[ObstacleRecord]], list[ObstacleRecord]], what: str,
                              source: str) -> ChangeResult:
        async with self._lock:
            records = edit(list(self.obstacles))
            self._check_obstacles(records, operator=True)
            v = self._version(None, self.state.obstacles_version, heard=lambda p: p.obstacles_version)
            maps = await asyncio.to_thread(self._build_maps, records)
            await self._save(replace(self.state, obstacles=tuple(records), obstacles_version=v))
            self._omaps, self._detour = maps, no_detour(1)
        await self._logged(self.log.record_event("info", "obstacles", f"{what} at {_fmt(v)} ({source}): "
                                                 f"{len(records)} obstacles"))
        logger.info("obstacles: %s at %s (%s); %d in force", what, _fmt(v), source, len(records))
        if self._gossip is not None:
            self._gossip.announce_obstacles()
        return ChangeResult(True, *_pair(v))

    @staticmethod
    def _record(obstacle_id: str, points: Sequence[Sequence[float]]) -> ObstacleRecord:
        try:
            poly = tuple((float(p[0]), float(p[1])) for p in points)
        except (TypeError, ValueError, IndexError):
            raise ValueError("a polygon is a list of [x, y] pairs in field metres") from None
        return ObstacleRecord(obstacle_id, poly)

    async def add_obstacle(self, points: Sequence[Sequence[float]], *, obstacle_id: str | None = None,
                           source: str = "api") -> ChangeResult:
        """Add a building (outline in field metres); ValueError for an unusable one or a taken id."""
        oid = obstacle_id or f"{self.config.id[:20]}-o{self.state.obstacles_version.counter + 1}"
        rec = self._record(oid, points)

        def edit(current: list[ObstacleRecord]) -> list[ObstacleRecord]:
            if any(o.id == oid for o in current):
                raise ValueError(f"obstacle {oid!r} exists already (replace it instead)")
            return [*current, rec]

        result = await self._edit_obstacles(edit, f"added {oid!r}", source)
        return replace(result, reason=oid)

    async def replace_obstacle(self, obstacle_id: str, points: Sequence[Sequence[float]], *,
                               source: str = "api") -> ChangeResult:
        """Give an existing building a new outline; KeyError when there is none of that id."""
        rec = self._record(obstacle_id, points)

        def edit(current: list[ObstacleRecord]) -> list[ObstacleRecord]:
            if not any(o.id == obstacle_id for o in current):
                raise KeyError(obstacle_id)
            return [rec if o.id == obstacle_id else o for o in current]

        return await self._edit_obstacles(edit, f"replaced {obstacle_id!r}", source)

    async def remove_obstacle(self, obstacle_id: str, *, source: str = "api") -> ChangeResult:
        """Remove a building; KeyError when there is none of that id."""
        def edit(current: list[ObstacleRecord]) -> list[ObstacleRecord]:
            if not any(o.id == obstacle_id for o in current):
                raise KeyError(obstacle_id)
            return [o for o in current if o.id != obstacle_id]

        return await self._edit_obstacles(edit, f"removed {obstacle_id!r}", source)

    def current_obstacles(self) -> ObstaclesMsg | None:
        """The set in force as the swarm carries it; None while it is the configured one."""
        v = self.state.obstacles_version
        if v.counter == 0:
            return None
        return self._obstacles_msg(self.obstacles, v)

    async def on_obstacles(self, msg: ObstaclesMsg) -> bool:
        """Adopt a peer's obstacle set if it is for this team and field, valid, and newer."""
        if msg.team != self.config.team:
            return False
        if not _same_lengths(msg.lengths, self.field.lengths):
            self.swarm_counts["obstacles_mismatch"] += 1
            logger.warning("obstacles %s from %s refused: for a %.1f x %.1f m field", _fmt(msg.version), msg.sender,
                           *msg.lengths)
            return False
        records = [ObstacleRecord(p.id, tuple((float(x), float(y)) for x, y in p.points)) for p in msg.polygons]
        try:
            self._check_obstacles(records, operator=False)
            maps = await asyncio.to_thread(self._build_maps, records)
        except ValueError as exc:
            self.swarm_counts["obstacles_invalid"] += 1
            logger.warning("obstacles %s from %s refused: %s", _fmt(msg.version), msg.sender, exc)
            return False
        async with self._lock:
            if msg.version <= self.state.obstacles_version:
                return False
            await self._save(replace(self.state, obstacles=tuple(records), obstacles_version=msg.version))
            self._omaps, self._detour = maps, no_detour(1)
        await self._logged(self.log.record_event("info", "obstacles", f"adopted {_fmt(msg.version)} from {msg.sender}: "
                                                 f"{len(records)} obstacles"))
        logger.info("obstacles %s (via %s): %d in force", _fmt(msg.version), msg.sender, len(records))
        return True

    # ------------------------------------------------------------------ the swarm (GossipHost)
    #
    # ``comms.Gossip`` owns the socket and asks this rover, through these methods, what to
    # send and whether to adopt what arrived. Messages of other teams reach only
    # ``on_peer_state`` (they are listed, never fused); the ``on_*`` adopters re-check the
    # version under the state lock, since two offers may be in flight at once.

    def gossip_config(self) -> GossipConfig:
        c = self.config
        peers = c.gossip_peer_addresses
        return GossipConfig(
            id=c.id, team=c.team, key=c.swarm_key_bytes, group=c.gossip_group, port=c.gossip_port,
            interface=c.gossip_interface, ttl=c.gossip_ttl, peers=peers,
            bind_host=c.gossip_interface if peers and _is_ipv4(c.gossip_interface) else "0.0.0.0",
            insecure=c.insecure, state_rate_hz=c.gossip_rate_hz, dropout_s=c.dropout_s,
        )

    def local_state(self) -> StateMsg:
        """This rover's heartbeat: position, velocity, health, versions in force, own c_k."""
        tel, pos = self._telemetry, self._position
        ck: tuple[float, ...] = ()
        duration = 0.0
        if self._stats is not None:
            ck = tuple(float(c) for c in coverage_coefficients(self.basis, self._stats)[0].ravel())
            duration = float(self._stats.duration[0])
        located = tel is not None and pos is not None and all(map(math.isfinite, pos))
        cmd = self.state.command
        mode = cmd.kind if cmd.kind != "run" else self._decision.action
        return StateMsg(
            sender=self.config.id, team=self.config.team, role=self.config.role, send_time=time.monotonic(),
            x=pos[0] if located else 0.0, y=pos[1] if located else 0.0,  # type: ignore[index]
            lat=tel.lat if located else 0.0, lon=tel.lon if located else 0.0,  # type: ignore[union-attr]
            vx=tel.v_east if tel else 0.0, vy=tel.v_north if tel else 0.0,
            battery=min(max(tel.battery, 0.0), 1.0) if tel and math.isfinite(tel.battery) else -1.0,
            mode=mode if located else NO_FIX,
            target_version=self.state.target_version, command_version=_lamport(cmd),
            coverage_s=duration, K=self.config.K if ck else 0, ck=ck,
            obstacles_version=self.state.obstacles_version,
        )

    def current_target(self) -> TargetMsg | None:
        return self._target_msg

    def _make_target_msg(self) -> TargetMsg | None:
        """The target in force as the swarm carries it: the drawing's phi_k (markers travel
        on their own, with their own versions; the ones that fit ride along for information)."""
        v = self.state.target_version
        if v.counter == 0:
            return None
        base = dict(sender=self.config.id, team=self.config.team, version=v, K=self.config.K,
                    lengths=self.field.lengths)
        if self.state.target is None or self._target_phik is None:
            return TargetMsg(**base, cleared=True)  # type: ignore[arg-type]
        phik = tuple(float(c) for c in self._target_phik.ravel())
        markers = [MarkerInfo(id=m.id, kind=m.kind, x=m.x, y=m.y, weight=m.weight) for m in self.state.live_markers]
        while True:
            msg = TargetMsg(**base, phik=phik, markers=tuple(markers))  # type: ignore[arg-type]
            try:
                _SIZE_PROBE.encode(msg)
                return msg
            except WireError:
                if not markers:
                    raise
                markers.pop()

    def current_command(self) -> CommandMsg | None:
        cmd = self.state.command
        if cmd.version == 0:
            return None
        return CommandMsg(sender=self.config.id, team=self.config.team, version=_lamport(cmd),
                          action=_ACTION_OF[cmd.kind])

    def current_markers(self) -> Sequence[MarkerMsg]:
        return [self._marker_msg(m) for m in self.state.markers]

    def _marker_msg(self, m: MarkerRecord) -> MarkerMsg:
        return MarkerMsg(sender=self.config.id, team=self.config.team, version=m.lamport,
                         action=MarkerAction.REMOVE if m.removed else MarkerAction.ADD,
                         id=m.id, kind=m.kind, x=m.x, y=m.y, weight=m.weight)

    def current_detections(self) -> Sequence[DetectionMsg]:
        return [self._detection_msg(d) for d in self.state.detections]

    def _detection_msg(self, d: DetectionRecord) -> DetectionMsg:
        return DetectionMsg(sender=self.config.id, team=self.config.team, version=d.lamport, tag_id=d.tag_id,
                            kind=d.kind, x=d.x, y=d.y, lat=d.lat, lon=d.lon, detector=d.detector)

    def on_peer_state(self, msg: StateMsg, arrived: float) -> None:
        """List every rover heard; keep what team fusion and the teammate forecast need."""
        ck: Any = None
        if msg.K == self.config.K and len(msg.ck) == self.config.K ** 2:
            ck = np.asarray(msg.ck, dtype=np.float64).reshape(self.basis.shape)
        elif msg.K and msg.team == self.config.team:
            self.swarm_counts["peer_k_mismatch"] += 1  # listed, never fused: another basis
        located = msg.mode != NO_FIX
        was = self.peers.get(msg.sender)
        self.peer_update(
            msg.sender, team=msg.team, ck=ck, target_version=msg.target_version,
            position=(msg.x, msg.y) if located else None, velocity=(msg.vx, msg.vy), duration_s=msg.coverage_s,
            stamp=arrived, role=msg.role, battery=None if msg.battery < 0 else msg.battery, mode=msg.mode,
            geo=(msg.lat, msg.lon) if located else None, command_version=msg.command_version,
            obstacles_version=msg.obstacles_version,
        )
        if was is None or was.lost:
            logger.info("peer %s (team %s) %s", msg.sender, msg.team, "back" if was is not None else "heard")

    def on_peer_lost(self, peer_id: str) -> None:
        p = self.peers.get(peer_id)
        if p is not None and not p.lost:
            p.lost = True
            logger.warning("peer %s lost (silent > %g s); it leaves team fusion", peer_id, self.config.dropout_s)
            self.log.record_event("warning", "peer", f"peer {peer_id} lost")

    async def on_target(self, msg: TargetMsg) -> bool:
        """Adopt a peer's target (or clear) if it is for this team, this basis and newer.

        Only phi_k is taken: the message's marker list has no per-marker versions, so
        markers are adopted from MARKER messages alone (tombstones included).
        """
        if msg.team != self.config.team:
            return False
        if msg.K != self.config.K or not _same_lengths(msg.lengths, self.field.lengths):
            self.swarm_counts["target_mismatch"] += 1
            logger.warning("target %s from %s refused: K = %d on %.1f x %.1f m, this rover: K = %d on %.1f x %.1f m",
                           _fmt(msg.version), msg.sender, msg.K, *msg.lengths, self.config.K, *self.field.lengths)
            return False
        rec: TargetRecord | None = None
        phik: FloatArray | None = None
        if not msg.cleared:
            arr = np.asarray(msg.phik, dtype=np.float64).reshape(self.basis.shape)
            rec = TargetRecord(msg.version.counter, msg.version.origin, "coefficients", phik=arr,
                               lengths=(float(msg.lengths[0]), float(msg.lengths[1])), team=self.config.team,
                               received_at=time.time(), source=f"gossip:{msg.sender}")
            phik = self._target_coefficients(rec)
        async with self._lock:
            if msg.version <= self.state.target_version:
                return False
            await self._install_target(rec, phik, cleared_at=msg.version)
        if rec is not None:
            await self._logged(self._log_target(rec, applied=True))
        logger.info("target %s from %s (via %s) %s", _fmt(msg.version), msg.version.origin, msg.sender,
                    "cleared" if msg.cleared else "active")
        return True

    async def on_command(self, msg: CommandMsg) -> bool:
        if msg.team != self.config.team:
            return False
        new, _, _ = await self._set_command(_KIND_OF[msg.action], msg.version)
        return new is not None

    async def on_marker(self, msg: MarkerMsg) -> bool:
        """Adopt a marker change newer than this rover's record of that marker (tombstones too)."""
        if msg.team != self.config.team:
            return False
        removed = msg.action == MarkerAction.REMOVE
        if not removed and is_outside((msg.x, msg.y), self.field.lengths):
            self.swarm_counts["marker_outside"] += 1
            return False
        async with self._lock:
            old = self.state.marker(msg.id)
            if old is not None and msg.version <= old.lamport:
                return False
            rec = MarkerRecord(msg.id, msg.kind, float(msg.x), float(msg.y), float(msg.weight), msg.version.origin,
                               msg.version.counter, removed)
            await self._save(self.state.with_marker(rec))
            self._recompose()
        await self._log_marker(rec, f"gossip:{msg.sender}")
        return True

    async def on_detection(self, msg: DetectionMsg) -> bool:
        if msg.team != self.config.team:
            return False
        detector = msg.detector or msg.sender
        async with self._lock:
            old = next((d for d in self.state.detections if (d.detector, d.tag_id) == (detector, msg.tag_id)), None)
            if old is not None and msg.version <= old.lamport:
                return False
            rec = DetectionRecord(detector, msg.tag_id, msg.kind, msg.x, msg.y, msg.lat, msg.lon,
                                  msg.version.counter, msg.version.origin)
            await self._save(self.state.with_detection(rec))
        await self._log_detection(rec)
        return True

    def _announce_target(self) -> None:
        if self._gossip is not None:
            self._gossip.announce_target()

    def _announce_command(self) -> None:
        if self._gossip is not None:
            self._gossip.announce_command()

    def _announce_marker(self, rec: MarkerRecord) -> None:
        if self._gossip is not None:
            self._gossip.announce_marker(self._marker_msg(rec))

    async def _gossip_task(self) -> None:
        """Join the swarm for as long as the rover runs; a failure (no network yet) retries."""
        gossip = Gossip(self.gossip_config(), self)
        await gossip.start()
        self._gossip = gossip
        c = self.config
        where = f"unicast to {c.gossip_peers}" if c.gossip_peers else f"{c.gossip_group}:{c.gossip_port} on {c.gossip_interface}"
        logger.info("gossip %s (%s)", where, "sealed" if gossip.codec.sealed else "UNAUTHENTICATED")
        try:
            await asyncio.Event().wait()
        finally:
            self._gossip = None
            self._gossip_stats = gossip.stats.snapshot()
            await gossip.close()

    # ------------------------------------------------------------------ peers

    def peer_update(
        self, peer_id: str, *, team: str, ck: Any, target_version: Version | int | None = None,
        position: tuple[float, float] | None = None, velocity: tuple[float, float] = (0.0, 0.0),
        duration_s: float = 0.0, stamp: float | None = None, role: str = "", battery: float | None = None,
        mode: str = "", geo: tuple[float, float] | None = None, command_version: Version | None = None,
        obstacles_version: Version | None = None,
    ) -> None:
        """Record what a peer last told the swarm; ``stamp`` is this rover's time.monotonic().

        ``ck`` (K, K) or None (no coverage yet, or another basis: listed, not fused).
        """
        if peer_id == self.config.id:
            return
        c = None
        if ck is not None:
            c = np.asarray(ck, dtype=np.float64)
            if c.shape != self.basis.shape or not np.all(np.isfinite(c)):
                raise ValueError(f"peer {peer_id}: c_k must be finite with shape {self.basis.shape}, got {c.shape}")
        tv = Version(target_version, "") if isinstance(target_version, int) else target_version
        placed, placed_by = self._place_peer(position, geo)
        self.peers[peer_id] = Peer(
            peer_id, team, c, time.monotonic() if stamp is None else stamp, tv, placed, velocity, command_version,
            duration_s, role, battery, mode, geo, obstacles_version=obstacles_version, reported=position,
            placed_by=placed_by,
        )

    def _place_peer(self, reported: tuple[float, float] | None,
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

    def own_coverage(self) -> dict[str, Any]:
        """What gossip sends about this rover: c_k, the target version it refers to, position."""
        ck = coverage_coefficients(self.basis, self._stats)[0] if self._stats is not None else None
        return {
            "id": self.config.id,
            "team": self.config.team,
            "ck": ck,
            "duration_s": float(self._stats.duration[0]) if self._stats is not None else 0.0,
            "target_version": self.state.target_version,
            "position": self._position,
        }

    def _teammates(self, now: float) -> list[Peer]:
        """The peers whose c_k join this rover's: same team, heard within the dropout time,
        same basis, and steering by the same target (a c_k restarts with each target)."""
        out = []
        for p in self.peers.values():
            if p.team != self.config.team or p.ck is None or p.lost or now - p.stamp > self.config.dropout_s:
                continue
            tv = p.target_version
            if tv is not None and tv.origin and tv != self.state.target_version:
                continue
            if tv is not None and not tv.origin and tv.counter != self.state.target_version.counter:
                continue
            out.append(p)
        return out

    def _team_view(self, own: FloatArray, now: float) -> tuple[FloatArray, int, FloatArray | None]:
        """Team c_k (the mean over this rover and its fresh teammates), the team size, and
        how the teammates will move it over the horizon (``control.ergodic.fuse_team``).

        Each placed teammate is forecast at every tick from its last position, carried on
        at its velocity for the time since this rover heard it, then straight on over the
        horizon (``ErgodicController.peer_forecast`` with ``age_s``); one without a position
        is held at its c_k. Without the forecast every rover of a team sees the same deficit
        and all of them chase it together. The peer table never holds this rover itself.
        """
        mates = self._teammates(now)
        heard = np.array([p.ck for p in mates]) if mates else None
        placed = [i for i, p in enumerate(mates) if p.position is not None]
        delta = None
        if heard is not None and placed:
            rows = [mates[i] for i in placed]
            forecast = self.controller.peer_forecast(
                np.array([p.position for p in rows], dtype=np.float64),
                np.array([p.velocity for p in rows], dtype=np.float64),
                heard[placed], np.array([p.duration_s for p in rows]),
                age_s=np.array([(now - p.stamp) * self.time_scale for p in rows]),
            )
            if len(placed) == len(mates):
                delta = forecast
            else:  # a teammate without a position changes nothing over the horizon
                delta = np.zeros_like(heard)
                delta[placed] = forecast
        view = fuse_team(own[None], heard, heard_delta=delta)
        return view.ck[0], int(view.size[0]), None if view.forecast is None else view.forecast[0]

    # ------------------------------------------------------------------ the control loop

    @property
    def has_target(self) -> bool:
        return self.phik is not None

    def _target_age(self) -> float | None:
        t = self.state.target
        return None if t is None else max(0.0, time.time() - t.received_at)

    def step(self, now: float) -> Decision:
        """One control tick without I/O: read telemetry, update coverage, plan, decide."""
        tel = self.driver.telemetry()
        self._telemetry = tel
        pos: tuple[float, float] | None = None
        tel_age: float | None = None
        if tel is not None:
            tel_age = now - tel.stamp
            xy = self.field.to_local(tel.lat, tel.lon)
            pos = (float(xy[0]), float(xy[1]))
        self._position = pos
        fresh = pos is not None and tel_age is not None and tel_age <= self.config.telemetry_timeout_s
        running = (
            fresh and self.phik is not None and self.state.command.kind == "run"
            and not self._down and not is_outside(pos, self.field.lengths)  # type: ignore[arg-type]
        )
        if running:
            self._plan_from(np.clip(np.asarray(pos), 0.0, self.field.lengths), now)
        else:
            self._segment_t = None  # coverage counts only time the controller is driving
            self._planner = {"state": "idle", "neighbours": 0, "detour_goal": None}
        return decide(self.limits, Inputs(
            position=pos,
            telemetry_age_s=tel_age,
            command=self.state.command,
            has_target=self.has_target,
            target_age_s=self._target_age(),
            proposal=self._proposal,
            proposal_age_s=(now - self._proposal_t) if self._proposal is not None else None,
            fault=", ".join(sorted(self._down)) or None,
        ))

    def _plan_from(self, x: FloatArray, now: float) -> None:
        assert self.phik is not None
        basis = self.basis
        here = x[None, :]
        if self._stats is None:
            self._stats = start_stats(basis, here)
        elif self._segment_t is None or now - self._segment_t > MAX_SEGMENT_S:
            # Coming back from a hold or a stall: restart the segment where the rover is.
            self._stats = CoverageStats(self._stats.integral, self._stats.duration, here)
        else:
            self._stats = advance_stats(basis, self._stats, here, (now - self._segment_t) * self.time_scale)
        self._segment_t = now
        stats = self._stats
        own = coverage_coefficients(basis, stats)[0]
        team, n, forecast = self._team_view(own, now)
        plan = self.controller.plan(
            here, self._plan, stats.integral, stats.duration, team[None], np.array([float(n)]), self.phik,
            own_ck=own[None], peers_forecast=None if forecast is None else forecast[None],
        )
        vx, vy = self._local_plan(here, plan, now)
        self._proposal = (vx, vy)
        self._proposal_t = now
        self._plan = self.controller.shift(plan)
        value = float(ergodic_metric(team, self.phik, basis.lam))
        self._metric_norm, self._metric_max = normalize_metric(value, self._metric_max)
        self._metric_value = value
        self._team_size = n

    def _neighbours(self, here: FloatArray, now: float) -> tuple[FloatArray, FloatArray]:
        """The other rovers the planner must keep clear of -> positions, velocities (1, M, 2).

        Every rover heard, of any team (a disc is a disc), carried on at its last velocity
        for the time since it was heard, but only as far as its velocity still means
        something (``PEER_MOTION_S``). Only those that could come within the planner's
        reach during its look-ahead, and at most its ``neighbours`` nearest, are kept.
        """
        cfg, c = self.planner_config, self.controller.config
        lengths = np.asarray(self.field.lengths)
        pos, vel = [], []
        for p in self.peers.values():
            age = now - p.stamp
            if p.position is None or p.lost or age > self.config.dropout_s:
                continue
            v = np.asarray(p.velocity, dtype=np.float64) if age <= PEER_MOTION_S else np.zeros(2)
            # The carried-on position stays in the field (a rover does not drive through its
            # fence), but one already outside it (on a neighbouring field) is not pulled in
            # onto this field's edge, where it would be a disc that is not there.
            base = np.asarray(p.position, dtype=np.float64)
            pos.append(np.clip(base + v * min(age, PEER_MOTION_S) * self.time_scale,
                               np.minimum(base, 0.0), np.maximum(base, lengths)))
            vel.append(v)
        if not pos:
            return np.zeros((1, 0, 2)), np.zeros((1, 0, 2))
        P, V = np.array(pos), np.array(vel)
        dist = np.linalg.norm(P - here[0], axis=-1)
        reach = (cfg.safety_radius + 2.0 * c.max_speed * c.dt
                 + (c.max_speed + np.linalg.norm(V, axis=-1)) * cfg.time_horizon)
        near = np.flatnonzero(dist <= reach)
        near = near[np.argsort(dist[near])][: cfg.neighbours]
        return P[near][None], V[near][None]

    def _local_plan(self, here: FloatArray, plan: FloatArray, now: float) -> tuple[float, float]:
        """The velocity this tick commands: the controller's first control, or the planner's
        collision-free one when a building or another rover is in play.

        The controller's rollout is the goal. With no buildings and nobody within reach the
        planner is not called at all, so a rover alone in an open field drives exactly as
        the controller says.
        """
        grown, raw = self._omaps
        want = (float(plan[0, 0, 0]), float(plan[0, 0, 1]))
        npos, nvel = self._neighbours(here, now)
        if grown.empty and npos.shape[1] == 0:
            self._planner = {"state": "clear", "neighbours": 0, "detour_goal": None}
            self._detour = no_detour(1)
            return want
        t0 = time.perf_counter()
        # Inside the clearance band (a late tick, a GPS jump, a building drawn close by) the
        # grown outline would forbid every way out; the outline as drawn still holds.
        omap = raw if bool(inside_obstacle(grown, here)[0]) else grown
        c = self.controller.config
        v, self._detour = plan_velocity(omap, here, plan, npos, nvel, dt=c.dt, horizon_dt=c.horizon_dt,
                                        max_speed=c.max_speed, detour=self._detour, cfg=self.planner_config)
        self.planner_stats.add(time.perf_counter() - t0, 0.0)
        vx, vy = float(v[0, 0]), float(v[0, 1])
        moving = math.hypot(*want) > 1e-6
        if bool(inside_obstacle(raw, here)[0]):
            state = "inside"
        elif moving and math.hypot(vx, vy) <= 1e-9:
            state = "blocked"
        elif math.hypot(vx - want[0], vy - want[1]) > 1e-6 * max(1.0, math.hypot(*want)):
            state = "detouring"
        else:
            state = "clear"
        goal = self._detour[0]
        self._planner = {"state": state, "neighbours": int(npos.shape[1]),
                         "detour_goal": [float(goal[0]), float(goal[1])] if np.all(np.isfinite(goal)) else None}
        return vx, vy

    async def _actuate(self, decision: Decision, now: float) -> None:
        if self._telemetry is None:
            return  # nothing connected yet: there is no vehicle to command
        # asyncio.timeout, not wait_for: before Python 3.12, wait_for can swallow the task
        # group's cancellation when the command completes at that instant, and a control
        # loop that outlives its cancellation keeps the daemon from ever stopping.
        timeout = max(self.period, 0.1)
        if decision.action == "drive":
            async with asyncio.timeout(timeout):
                await self.driver.set_velocity(decision.v_east, decision.v_north)
            self._held = False
        elif not self._held or (now - self._last_hold_t > 1.0 and self._telemetry.mode != "hold"):
            # Hold on entry, and again only if the vehicle has not settled into it: for a
            # MAVLink vehicle a hold is a mode change, not a setpoint to stream.
            async with asyncio.timeout(timeout):
                await self.driver.hold()
            self._held, self._last_hold_t = True, now

    async def _control_task(self) -> None:
        period = self.period
        next_t = time.monotonic()
        last_errors_logged = -math.inf
        while True:
            next_t += period
            delay = next_t - time.monotonic()
            if delay > 0:
                await asyncio.sleep(delay)
            woke = time.monotonic()
            late = woke - next_t
            if late >= period:
                skipped = int(late // period)
                self.loop_stats.missed += skipped
                next_t += skipped * period
                late = woke - next_t
            try:
                decision = self.step(woke)
            except Exception as exc:  # noqa: BLE001 - a bad tick must not stop the loop
                self.loop_stats.errors += 1
                self._proposal = None
                decision = Decision("hold", reason=f"control error: {type(exc).__name__}")
                if woke - last_errors_logged > 5.0:
                    logger.exception("control tick failed (%d so far); holding", self.loop_stats.errors)
                    last_errors_logged = woke
            if decision.reason != self._decision.reason:
                logger.info("%s: %s", decision.action, decision.reason)
            self._decision = decision
            # The tick's own work ends here; sending the command awaits the driver, and what
            # the event loop runs meanwhile (API, gossip) is not the controller's time.
            computed = time.monotonic()
            try:
                await self._actuate(decision, woke)
            except (DriverError, asyncio.TimeoutError, OSError) as exc:
                self.faults["driver_command"] += 1
                self._held = False
                if woke - last_errors_logged > 5.0:
                    logger.warning("vehicle command failed (%d so far): %s", self.faults["driver_command"], exc or type(exc).__name__)
                    last_errors_logged = woke
            self.loop_stats.add(computed - woke, late)

    # ------------------------------------------------------------------ other tasks

    async def _driver_task(self) -> None:
        backoff = 0.5
        while True:
            try:
                await self.driver.connect()
                break
            except DriverError as exc:
                self.faults["driver_connect"] += 1
                logger.warning("vehicle connect failed: %s; retrying in %.1f s", exc, backoff)
                await asyncio.sleep(backoff)
                backoff = min(backoff * 2.0, 10.0)
        logger.info("vehicle connected (%s driver)", self.config.driver)
        while True:
            tel = self.driver.telemetry()
            up = tel is not None and tel.link == "up" and time.monotonic() - tel.stamp <= self.config.telemetry_timeout_s
            if up != self._link_up:
                self._link_up = up
                msg = "vehicle link up" if up else "vehicle link down"
                (logger.info if up else logger.warning)(msg)
                self.log.record_event("info" if up else "warning", "link", msg)
            await asyncio.sleep(0.1)

    async def _missionlog_task(self) -> None:
        next_traj = 0.0
        next_metric = 0.0
        while True:
            # Until the first trajectory row, look every control period: a restarted rover
            # drives from its first tick, and its log must not start a second later.
            await asyncio.sleep(min(1.0, 1.0 / self.config.trajectory_hz) if next_traj else self.period)
            now = time.monotonic()
            wall = time.time()
            tel, pos = self._telemetry, self._position
            if now >= next_traj and tel is not None and pos is not None:
                self.log.add_trajectory((
                    wall, pos[0], pos[1], tel.lat, tel.lon, tel.heading_deg, math.hypot(tel.v_east, tel.v_north),
                    tel.battery, tel.mode, tel.link, self._decision.action,
                ))
                next_traj = now + 1.0 / self.config.trajectory_hz
            if now >= next_metric:
                loop = self.loop_stats.summary()
                self.log.add_metric((
                    wall, self.state.target_version.counter, self._metric_value, self._metric_norm, self._team_size,
                    loop["duration_ms"]["p99"], loop["jitter_ms"]["p99"],
                ))
                next_metric = now + 1.0
                await asyncio.wrap_future(self.log.flush())

    async def _status_task(self) -> None:
        path = self.state_dir / STATUS_FILE
        while True:
            doc = json.dumps(self.status(), indent=1).encode()
            await asyncio.to_thread(atomic_write, path, doc, durable=False)
            await asyncio.sleep(1.0)

    async def _inbox_task(self) -> None:
        inbox = self.state_dir / INBOX_DIR
        inbox.mkdir(exist_ok=True)
        while True:
            for path in sorted(inbox.glob("*.json")):
                await self._apply_inbox_file(path)
            await asyncio.sleep(0.2)

    async def _apply_inbox_file(self, path: Path) -> None:
        """Apply one inbox file exactly once, even across a kill.

        The change is saved with the file's stamp (``state.InboxStamp``) in one atomic
        write, and the file is deleted afterwards; a file that still matches the saved
        stamp is the leftover of a kill between the two and is deleted without applying.
        """
        token: contextvars.Token[InboxStamp | None] | None = None
        try:
            mtime_ns = path.stat().st_mtime_ns
            raw = path.read_bytes()
            stamp = InboxStamp.of(path.name, raw, mtime_ns)
            if stamp == self.state.inbox:
                logger.info("inbox %s: applied before the restart; deleting it", path.name)
                path.unlink()
                return
            body = json.loads(raw)
            token = _INBOX_FILE.set(stamp)
            if isinstance(body, dict) and "command" in body:
                result = await self.command(str(body["command"]), version=body.get("version"), origin=body.get("origin"))
            elif isinstance(body, dict) and body.get("clear_target") is True:
                result = await self.clear_target(source="inbox")
            elif isinstance(body, dict) and isinstance(body.get("marker"), dict):
                m = body["marker"]
                result = await self.add_marker(str(m.get("kind")), float(m["x"]), float(m["y"]),
                                               weight=float(m.get("weight", 1.0)), marker_id=m.get("id"), source="inbox")
            elif isinstance(body, dict) and "remove_marker" in body:
                result = await self.remove_marker(str(body["remove_marker"]), source="inbox")
            else:
                result = await self.apply_target(body, source="inbox")
            logger.info("inbox %s: %s", path.name, "applied" if result.applied else f"ignored ({result.reason})")
            path.unlink()
        except (ValueError, TypeError, KeyError, OSError) as exc:
            logger.error("inbox %s rejected: %s", path.name, exc)
            with contextlib.suppress(OSError):
                os.replace(path, path.with_suffix(".rejected"))
        finally:
            if token is not None:
                _INBOX_FILE.reset(token)

    def add_task(self, name: str, factory: TaskFactory, *, critical: bool = False) -> None:
        """Run ``factory()`` in the task group, supervised; call before ``run``.

        The task is meant to run until cancelled: if it raises (or returns) it is logged,
        counted in ``status()["faults"]`` and started again after a backoff (0.5 s doubling
        to 10 s). A critical task (one the rover cannot drive safely without) makes the
        rover hold while it is down.
        """
        self._tasks.append((name, factory, critical))

    async def _supervise(self, name: str, factory: TaskFactory, critical: bool) -> None:
        backoff = 0.5
        while True:
            try:
                await factory()
                logger.warning("task %s ended; restarting", name)
            except asyncio.CancelledError:
                raise
            except Exception as exc:  # noqa: BLE001 - supervised: logged, counted, restarted
                self.faults[f"task:{name}"] += 1
                if critical:
                    self._down.add(name)
                logger.error("task %s failed (%s: %s); restarting in %.1f s", name, type(exc).__name__, exc, backoff,
                             exc_info=exc)
                with contextlib.suppress(RuntimeError):
                    self.log.record_event("error", f"task:{name}", f"{type(exc).__name__}: {exc}")
            await asyncio.sleep(backoff)
            backoff = min(backoff * 2.0, 10.0)
            self._down.discard(name)

    # ------------------------------------------------------------------ status

    def status(self) -> dict[str, Any]:
        """The ``GET /api/status`` document."""
        now = time.monotonic()
        tel, pos = self._telemetry, self._position
        position = None
        if tel is not None and pos is not None:
            position = {"lat": tel.lat, "lon": tel.lon, "x": pos[0], "y": pos[1]}
        link_up = tel is not None and tel.link == "up" and now - tel.stamp <= self.config.telemetry_timeout_s
        target = self.state.target
        tv = self.state.target_version
        peers = []
        for p in sorted(self.peers.values(), key=lambda q: q.id):
            age = now - p.stamp
            ppos = None
            if p.position is not None:
                lat, lon = p.geo if p.geo is not None else (None, None)
                ppos = {"lat": lat, "lon": lon, "x": p.position[0], "y": p.position[1]}
            peers.append({
                "id": p.id, "team": p.team, "role": p.role, "position": ppos, "placed_by": p.placed_by,
                "age_s": round(age, 3),
                "lost": p.lost or age > self.config.dropout_s, "battery": p.battery, "mode": p.mode,
                "target": None if p.target_version is None else {"version": p.target_version.counter,
                                                                 "origin": p.target_version.origin},
            })
        return {
            "id": self.config.id,
            "team": self.config.team,
            "role": self.config.role,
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
                "active": self.has_target,
                "adopted_at": target.received_at if target else None,  # wall clock, s
            },
            "metric": {"value": self._metric_value, "normalized": self._metric_norm},
            "command": self.state.command.kind,
            "command_version": self.state.command.version,
            "command_origin": self.state.command.origin or None,
            "markers": [{"id": m.id, "kind": m.kind, "x": m.x, "y": m.y, "weight": m.weight,
                         "version": m.version, "origin": m.origin} for m in self.state.live_markers],
            "detections": [{"detector": d.detector, "tag_id": d.tag_id, "kind": d.kind, "x": d.x, "y": d.y}
                           for d in self.state.detections],
            "safety": {"action": self._decision.action, "reason": self._decision.reason},
            # Polygons in field metres, as the app draws them; the ids and version beside.
            "obstacles": [[list(p) for p in o.polygon] for o in self.obstacles],
            "obstacle_set": {
                "version": self.state.obstacles_version.counter,
                "origin": self.state.obstacles_version.origin or None,
                "source": "config" if self.state.obstacles is None else "edited",
                "items": [{"id": o.id, "polygon": [list(p) for p in o.polygon]} for o in self.obstacles],
            },
            "planner": {
                **self._planner,
                "safety_radius_m": self.config.safety_radius,
                "clearance_m": self.config.obstacle_clearance,
                "ticks": self.planner_stats.ticks,
                "duration_ms": LoopStats._pct(self.planner_stats.durations),
            },
            "team_size": self._team_size,
            "peers": peers,
            "gossip": self._gossip_status(),
            "loop": {"rate_hz": self.config.control_rate_hz, **self.loop_stats.summary()},
            "faults": dict(self.faults),
            "uptime_s": round(now - self._started, 3),
        }

    def _gossip_status(self) -> dict[str, Any]:
        """The swarm endpoint's counters: packets, bytes, and rejections by reason (a wrong
        key shows as ``auth_failed``, a replayed packet as ``replay``)."""
        c = self.config
        doc: dict[str, Any] = {"enabled": c.gossip_enabled}
        if not c.gossip_enabled:
            return doc
        g = self._gossip
        doc.update({
            "running": g is not None,
            "group": None if c.gossip_peers else f"{c.gossip_group}:{c.gossip_port}",
            "peers": c.gossip_peers or None,
            "interface": c.gossip_interface,
            "sealed": c.swarm_key is not None,
            "refused": dict(self.swarm_counts),
        })
        stats = g.stats.snapshot() if g is not None else self._gossip_stats
        if stats is not None:
            doc.update(stats)
        return doc

    # ------------------------------------------------------------------ lifecycle

    def request_stop(self) -> None:
        self._stop.set()

    async def _wait_stop(self) -> None:
        await self._stop.wait()
        raise _Stop

    async def run(self, initial_target: Mapping[str, Any] | None = None) -> int:
        """Run until SIGINT/SIGTERM (or ``request_stop``); returns the exit code."""
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            with contextlib.suppress(NotImplementedError, RuntimeError):
                loop.add_signal_handler(sig, self.request_stop)
        if initial_target is not None:
            try:
                await self.apply_target(initial_target, source="target-file")
            except ValueError:
                self.log.close(timeout=SHUTDOWN_STEP_S)
                raise
        builtin: list[tuple[str, TaskFactory, bool]] = [
            ("control", self._control_task, True),
            ("driver", self._driver_task, True),
            ("missionlog", self._missionlog_task, False),
            ("status", self._status_task, False),
            ("inbox", self._inbox_task, False),
        ]
        if self.config.gossip_enabled:
            builtin.append(("gossip", self._gossip_task, False))
        logger.info(
            "rover %s (team %s, %s) running at %g Hz; field %.0f x %.0f m; state in %s",
            self.config.id, self.config.team, self.config.role, self.config.control_rate_hz,
            *self.field.lengths, self.state_dir,
        )
        try:
            async with asyncio.TaskGroup() as tg:
                for name, factory, critical in [*builtin, *self._tasks]:
                    tg.create_task(self._supervise(name, factory, critical), name=name)
                tg.create_task(self._wait_stop(), name="stop")
        except* _Stop:
            pass
        finally:
            await self._shutdown()
        return 0

    async def _shutdown(self) -> None:
        logger.info("stopping: holding the vehicle")
        with contextlib.suppress(Exception):
            await asyncio.wait_for(self.driver.hold(), SHUTDOWN_STEP_S)
        with contextlib.suppress(Exception):
            await asyncio.wait_for(self.driver.close(), SHUTDOWN_STEP_S)
        self._decision = Decision("hold", reason="stopped")
        try:
            self.store.save(self.state)
        except OSError as exc:
            logger.error("could not save state on exit: %s", exc)
        with contextlib.suppress(Exception):
            atomic_write(self.state_dir / STATUS_FILE, json.dumps(self.status(), indent=1).encode(), durable=False)
        try:
            self.log.close(timeout=SHUTDOWN_STEP_S)
        except Exception as exc:  # noqa: BLE001
            logger.error("mission log did not flush on exit: %s", exc)
        logger.info("stopped")


# ----------------------------------------------------------------------------- process setup


def make_driver(config: RoverConfig) -> Driver:
    """The configured vehicle driver; the MAVSDK one is imported only when chosen."""
    if config.driver == "mavsdk":
        from .drivers.mavsdk_driver import MavsdkDriver

        return MavsdkDriver(config.mavlink_url)
    from .drivers.rover_model import RoverParams
    from .drivers.sim import SimDriver

    return SimDriver(
        config.field, config.home, params=RoverParams(max_speed=config.max_speed), time_scale=config.sim_time_scale
    )


class JsonFormatter(logging.Formatter):
    """One JSON object per line: ts, level, logger, msg (and exc when there is one)."""

    def __init__(self, rover_id: str) -> None:
        super().__init__()
        self.rover_id = rover_id

    def format(self, record: logging.LogRecord) -> str:
        doc: dict[str, Any] = {
            "ts": time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(record.created)) + f".{int(record.msecs):03d}Z",
            "level": record.levelname.lower(),
            "logger": record.name,
            "rover": self.rover_id,
            "msg": record.getMessage(),
        }
        if record.exc_info:
            doc["exc"] = self.formatException(record.exc_info)
        return json.dumps(doc)


def setup_logging(config: RoverConfig, stream: TextIO = sys.stderr) -> None:
    handler = logging.StreamHandler(stream)
    if config.log_format == "json":
        handler.setFormatter(JsonFormatter(config.id))
    else:
        handler.setFormatter(logging.Formatter(f"%(asctime)s %(levelname)-7s {config.id} %(name)s: %(message)s"))
    root = logging.getLogger()
    root.handlers[:] = [handler]
    root.setLevel(config.log_level.upper())


def lock_state_dir(state_dir: Path) -> int:
    """Hold an exclusive lock so two daemons never share one state directory."""
    fd = os.open(state_dir / LOCK_FILE, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        raise ConfigError(f"state_dir: {state_dir} is in use by another rover-agent") from None
    os.ftruncate(fd, 0)
    os.write(fd, f"{os.getpid()}\n".encode())
    return fd


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", type=Path, help="TOML or YAML config file (see examples/rover.toml)")
    parser.add_argument("--target-file", type=Path, help="JSON target in the PUT /api/target shape, applied at start")
    parser.add_argument("--print-config", action="store_true", help="print the merged config as JSON (secrets hidden) and exit")
    group = parser.add_argument_group("settings (each also a config key and ROVER_AGENT_<NAME>)")
    for name in FIELD_NAMES:
        flag = "--" + name.replace("_", "-")
        if name == "insecure":
            group.add_argument(flag, action="store_const", const=True, default=argparse.SUPPRESS, help=FIELD_HELP[name])
        else:
            # Strings: pydantic validates, so a bad value gets the same one-line error from any source.
            group.add_argument(flag, dest=name, default=argparse.SUPPRESS, metavar=name.upper(), help=FIELD_HELP[name])


def _fail(message: str) -> int:
    print(f"rover-agent run: {message}", file=sys.stderr)
    return 2


def main(args: argparse.Namespace) -> int:
    overrides = {name: getattr(args, name) for name in FIELD_NAMES if hasattr(args, name)}
    try:
        config = load_config(args.config, overrides)
    except ConfigError as exc:
        return _fail(str(exc))
    if args.print_config:
        doc = config.model_dump(mode="json")
        doc["state_dir"] = str(config.resolved_state_dir)
        doc["home_lat"], doc["home_lon"] = config.home
        print(json.dumps(doc, indent=1))
        return 0
    initial_target = None
    if args.target_file is not None:
        try:
            initial_target = json.loads(args.target_file.read_text())
            parse_target(initial_target, version=1, origin="target-file")
        except (OSError, ValueError) as exc:
            return _fail(f"--target-file {args.target_file}: {exc}")
    state_dir = config.resolved_state_dir
    try:
        state_dir.mkdir(parents=True, exist_ok=True)
        lock_fd = lock_state_dir(state_dir)
    except ConfigError as exc:
        return _fail(str(exc))
    except OSError as exc:
        return _fail(f"state_dir: cannot use {state_dir}: {exc.strerror or exc}")
    setup_logging(config)
    try:
        driver = make_driver(config)
    except (DriverError, ImportError, ValueError) as exc:
        return _fail(f"driver: {exc}")
    rover = Rover(config, driver, state_dir)
    from .api import attach

    try:
        attach(rover)  # the operator API: one more task of the rover's task group
    except ValueError as exc:
        os.close(lock_fd)
        return _fail(str(exc))
    try:
        return asyncio.run(rover.run(initial_target))
    except ValueError as exc:
        return _fail(f"--target-file {args.target_file}: {exc}")
    finally:
        os.close(lock_fd)
