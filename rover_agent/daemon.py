"""``rover-agent run``: one rover's whole life.

Start: load the config (see ``rover_agent.config`` for its sources), lock the state
directory, restore the saved target, markers and command, build the field, basis and
controller, and make the driver. Then one asyncio task group runs, each task supervised
(a failure is logged, counted, and the task restarted with backoff; a *critical* task
failing makes the rover hold until it is back):

- ``control``: the control loop at ``control_rate_hz`` (tick duration and wake-up jitter
  measured), ending every tick in the safety layer (``rover_agent.safety``),
- ``driver``: connects the vehicle, retrying with backoff, and watches its link,
- ``missionlog``: commits the buffered trajectory and metric rows once a second,
- ``status``: writes ``STATE_DIR/status.json`` once a second, the ``/api/status`` document,
  as a debugging aid for people and tests,
- ``inbox``: applies JSON files dropped into ``STATE_DIR/inbox/`` (a ``PUT /api/target``
  body, or ``{"command": "stop" | "recall" | "resume"}``) and deletes each one only after
  the change is durably saved; a debugging aid until the operator API is there,
- whatever the comms and API layers register with ``Rover.add_task``.

They reach the rover only through ``Rover``'s methods: ``apply_target``, ``clear_target``,
``command``, ``add_marker``/``remove_marker``, ``peer_update``, ``own_coverage`` and
``status``. SIGINT/SIGTERM: hold, close the driver, save, flush the log, exit 0.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import fcntl
import json
import logging
import math
import os
import signal
import sys
import time
from collections import Counter, deque
from collections.abc import Awaitable, Callable, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, TextIO

import numpy as np
from numpy.typing import NDArray

from .config import FIELD_HELP, FIELD_NAMES, ConfigError, RoverConfig, load_config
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
from .drivers.base import Driver, DriverError, Telemetry
from .missionlog import MissionLog
from .safety import Decision, Inputs, Limits, apply_command, decide, is_outside
from .state import MarkerRecord, RoverState, StateStore, TargetRecord, atomic_write, parse_target

logger = logging.getLogger("rover_agent.daemon")
FloatArray = NDArray[np.float64]

STATUS_FILE = "status.json"
INBOX_DIR = "inbox"
LOCK_FILE = "lock"
# A loop gap longer than this is not integrated as one straight segment of coverage.
MAX_SEGMENT_S = 1.0
SHUTDOWN_STEP_S = 0.5  # each shutdown step (hold, close, flush) gets at most this long

TaskFactory = Callable[[], Awaitable[None]]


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
    """What the gossip layer last heard from a teammate; ``stamp`` is time.monotonic()."""

    id: str
    team: str
    ck: FloatArray
    stamp: float
    target_version: int | None = None
    position: tuple[float, float] | None = None


@dataclass(frozen=True)
class ChangeResult:
    """The answer to an operator change: applied or not, why, and the version now in force."""

    applied: bool
    version: int
    reason: str = ""


# ----------------------------------------------------------------------------- the rover


class Rover:
    """One rover: its state, its control loop and the methods the comms and API layers call."""

    def __init__(self, config: RoverConfig, driver: Driver, state_dir: Path, *, log: MissionLog | None = None) -> None:
        self.config = config
        self.driver = driver
        self.state_dir = Path(state_dir)
        self.field = config.field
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
                logger.error("restored target %d unusable (%s); holding without a target", self.state.target.version, exc)
                self.state = replace(self.state, target=None)
        self._recompose()
        if self.state.target is not None:
            logger.info(
                "restored target version %d from %s (%s); command %s",
                self.state.target.version, self.state.target.origin, self.state.target.digest, self.state.command.kind,
            )

    # ------------------------------------------------------------------ target and markers

    def _target_coefficients(self, rec: TargetRecord) -> FloatArray:
        """phi_k of a received target; ValueError when its densities make no usable target."""
        if rec.kind == "grid":
            assert rec.data is not None
            grid = rec.data
        else:
            grid = drawing_density(rec.attract, rec.repel)
        return grid_coefficients(grid, self.basis)

    def _recompose(self) -> None:
        markers = [Marker(m.kind, m.x, m.y, m.weight) for m in self.state.markers]
        if self._target_phik is None and not markers:
            self.phik = None
        else:
            self.phik = compose(self.basis, self._target_phik, markers, role=self.config.role)
        self._metric_max = None

    def _reset_coverage(self) -> None:
        self._stats = None
        self._segment_t = None
        self._plan = self.controller.initial_plan(1)
        self._metric_value = self._metric_norm = self._metric_max = None

    async def _save(self, new_state: RoverState) -> None:
        await asyncio.to_thread(self.store.save, new_state)
        self.state = new_state

    async def _logged(self, fut: Any) -> None:
        """Wait for a mission-log row; a log failure is reported but never undoes a change."""
        try:
            await asyncio.wrap_future(fut)
        except Exception as exc:  # noqa: BLE001 - the log is secondary to the state file
            self.faults["missionlog"] += 1
            logger.error("mission log write failed: %s", exc)

    async def apply_target(
        self, spec: Mapping[str, Any], *, version: int | None = None, origin: str | None = None
    ) -> ChangeResult:
        """Make a ``PUT /api/target`` body the active target; ValueError for a malformed one.

        ``version`` (from gossip) must be newer than the one in force, else it is ignored;
        without it the next version is taken. The change is on disk before this returns.
        """
        origin = origin or self.config.id
        async with self._lock:
            v = self.state.target_version + 1 if version is None else int(version)
            rec = parse_target(spec, version=v, origin=origin)
            reason = ""
            if v <= self.state.target_version:
                reason = f"version {v} is not newer than {self.state.target_version}"
            elif rec.team is not None and rec.team != self.config.team:
                reason = f"target is for team {rec.team!r}, this rover is in {self.config.team!r}"
            if reason:
                await self._logged(self._log_target(rec, applied=False))
                logger.info("target version %d from %s ignored: %s", v, origin, reason)
                return ChangeResult(False, self.state.target_version, reason)
            target_phik = await asyncio.to_thread(self._target_coefficients, rec)
            await self._save(replace(self.state, target=rec, target_version=v))
            self._target_phik = target_phik
            self._recompose()
            self._reset_coverage()
        await self._logged(self._log_target(rec, applied=True))
        logger.info("target version %d from %s active (%s %dx%d, %s)", v, origin, rec.kind, rec.width, rec.height, rec.digest)
        return ChangeResult(True, v)

    def _log_target(self, rec: TargetRecord, *, applied: bool) -> Any:
        return self.log.record_target(
            version=rec.version, origin=rec.origin, team=rec.team, kind=rec.kind, width=rec.width,
            height=rec.height, digest=rec.digest, applied=applied, body=rec.to_json(),
        )

    async def clear_target(self, *, version: int | None = None, origin: str | None = None) -> ChangeResult:
        """Drop the active target (the rover then holds); versioned like ``apply_target``."""
        origin = origin or self.config.id
        async with self._lock:
            v = self.state.target_version + 1 if version is None else int(version)
            if v <= self.state.target_version:
                return ChangeResult(False, self.state.target_version, "not newer")
            await self._save(replace(self.state, target=None, target_version=v))
            self._target_phik = None
            self._recompose()
            self._reset_coverage()
        await self._logged(self.log.record_event("info", "target", f"target cleared at version {v} by {origin}"))
        logger.info("target cleared (version %d, by %s)", v, origin)
        return ChangeResult(True, v)

    async def command(self, kind: str, *, version: int | None = None, origin: str | None = None) -> ChangeResult:
        """STOP, RECALL or RESUME; a version not newer than the one in force is ignored."""
        origin = origin or self.config.id
        async with self._lock:
            current = self.state.command
            v = current.version + 1 if version is None else int(version)
            new = apply_command(current, kind, v, origin)
            if new is not None:
                await self._save(replace(self.state, command=new))
        await self._logged(self.log.record_command(kind=kind, version=v, origin=origin, applied=new is not None))
        if new is None:
            logger.info("command %s version %d from %s ignored (in force: version %d)", kind, v, origin, current.version)
            return ChangeResult(False, current.version, "not newer")
        logger.info("command %s (version %d, by %s): now %s", kind, v, origin, new.kind)
        return ChangeResult(True, v)

    async def add_marker(
        self, kind: str, x: float, y: float, *, weight: float = 1.0, marker_id: str | None = None,
        version: int | None = None, origin: str | None = None,
    ) -> ChangeResult:
        """Add (or move) an easter egg ``ee`` or disabling device ``dd`` at field metres (x, y)."""
        origin = origin or self.config.id
        Marker(kind, x, y, weight)  # type: ignore[arg-type]  # validates kind, finiteness, weight
        if is_outside((x, y), self.field.lengths, tol=0.0):
            raise ValueError(f"marker ({x:.1f}, {y:.1f}) m lies outside the field")
        async with self._lock:
            v = self.state.markers_version + 1 if version is None else int(version)
            if v <= self.state.markers_version:
                return ChangeResult(False, self.state.markers_version, "not newer")
            mid = marker_id or f"{self.config.id}-{v}"
            rec = MarkerRecord(mid, kind, float(x), float(y), float(weight), origin)  # type: ignore[arg-type]
            others = [m for m in self.state.markers if m.id != mid]
            await self._save(self.state.with_markers([*others, rec], v))
            self._recompose()
        lat, lon = (float(c) for c in self.field.to_geodetic([x, y]))
        await self._logged(self.log.record_detection(
            action="add", marker_id=mid, kind=kind, x=x, y=y, lat=lat, lon=lon, weight=weight, origin=origin))
        return ChangeResult(True, v, mid)

    async def remove_marker(self, marker_id: str, *, version: int | None = None, origin: str | None = None) -> ChangeResult:
        origin = origin or self.config.id
        async with self._lock:
            v = self.state.markers_version + 1 if version is None else int(version)
            if v <= self.state.markers_version:
                return ChangeResult(False, self.state.markers_version, "not newer")
            if not any(m.id == marker_id for m in self.state.markers):
                return ChangeResult(False, self.state.markers_version, f"no marker {marker_id!r}")
            await self._save(self.state.with_markers([m for m in self.state.markers if m.id != marker_id], v))
            self._recompose()
        await self._logged(self.log.record_detection(
            action="remove", marker_id=marker_id, kind=None, x=None, y=None, lat=None, lon=None, weight=None, origin=origin))
        return ChangeResult(True, v)

    # ------------------------------------------------------------------ peers

    def peer_update(
        self, peer_id: str, *, team: str, ck: Any, target_version: int | None = None,
        position: tuple[float, float] | None = None, stamp: float | None = None,
    ) -> None:
        """Record a teammate's coverage c_k (K, K) as heard by gossip; ``stamp`` is monotonic."""
        if peer_id == self.config.id:
            return
        c = np.asarray(ck, dtype=np.float64)
        if c.shape != self.basis.shape or not np.all(np.isfinite(c)):
            raise ValueError(f"peer {peer_id}: c_k must be finite with shape {self.basis.shape}, got {c.shape}")
        self.peers[peer_id] = Peer(peer_id, team, c, time.monotonic() if stamp is None else stamp, target_version, position)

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

    def _team_coefficients(self, own: FloatArray, now: float) -> tuple[FloatArray, int]:
        """Mean c_k of this rover and its fresh teammates on the same target version."""
        members = [own]
        for p in self.peers.values():
            if p.team != self.config.team or now - p.stamp > self.config.dropout_s:
                continue
            if p.target_version is not None and p.target_version != self.state.target_version:
                continue
            members.append(p.ck)
        return np.mean(members, axis=0), len(members)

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
        team, n = self._team_coefficients(own, now)
        plan = self.controller.plan(here, self._plan, stats.integral, stats.duration, team[None], np.array([float(n)]), self.phik)
        self._proposal = (float(plan[0, 0, 0]), float(plan[0, 0, 1]))
        self._proposal_t = now
        self._plan = self.controller.shift(plan)
        value = float(ergodic_metric(team, self.phik, basis.lam))
        self._metric_norm, self._metric_max = normalize_metric(value, self._metric_max)
        self._metric_value = value
        self._team_size = n

    async def _actuate(self, decision: Decision, now: float) -> None:
        if self._telemetry is None:
            return  # nothing connected yet: there is no vehicle to command
        timeout = max(self.period, 0.1)
        if decision.action == "drive":
            await asyncio.wait_for(self.driver.set_velocity(decision.v_east, decision.v_north), timeout)
            self._held = False
        elif not self._held or (now - self._last_hold_t > 1.0 and self._telemetry.mode != "hold"):
            # Hold on entry, and again only if the vehicle has not settled into it: for a
            # MAVLink vehicle a hold is a mode change, not a setpoint to stream.
            await asyncio.wait_for(self.driver.hold(), timeout)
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
            try:
                await self._actuate(decision, woke)
            except (DriverError, asyncio.TimeoutError, OSError) as exc:
                self.faults["driver_command"] += 1
                self._held = False
                if woke - last_errors_logged > 5.0:
                    logger.warning("vehicle command failed (%d so far): %s", self.faults["driver_command"], exc or type(exc).__name__)
                    last_errors_logged = woke
            self.loop_stats.add(time.monotonic() - woke, late)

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
            await asyncio.sleep(min(1.0, 1.0 / self.config.trajectory_hz))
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
                    wall, self.state.target_version, self._metric_value, self._metric_norm, self._team_size,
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
        try:
            body = json.loads(path.read_text())
            if isinstance(body, dict) and "command" in body:
                result = await self.command(str(body["command"]), version=body.get("version"), origin=body.get("origin"))
            else:
                result = await self.apply_target(body, version=None, origin="inbox")
            logger.info("inbox %s: %s", path.name, "applied" if result.applied else f"ignored ({result.reason})")
            path.unlink()
        except (ValueError, TypeError, OSError) as exc:
            logger.error("inbox %s rejected: %s", path.name, exc)
            with contextlib.suppress(OSError):
                os.replace(path, path.with_suffix(".rejected"))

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
        peers = []
        known = sorted(self.peers.values(), key=lambda p: p.id)
        placed = [p for p in known if p.position is not None]
        # One geodetic conversion for the whole table: a swarm can have hundreds of peers.
        geo = self.field.to_geodetic(np.array([p.position for p in placed])) if placed else np.zeros((0, 2))
        geo_of = {p.id: (float(g[0]), float(g[1])) for p, g in zip(placed, geo)}
        for p in known:
            age = now - p.stamp
            ppos = None
            if p.position is not None:
                lat, lon = geo_of[p.id]
                ppos = {"lat": lat, "lon": lon, "x": p.position[0], "y": p.position[1]}
            peers.append({"id": p.id, "team": p.team, "position": ppos, "age_s": round(age, 3), "lost": age > self.config.dropout_s})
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
                "version": self.state.target_version,
                "origin": target.origin if target else None,
                "kind": target.kind if target else None,
                "digest": target.digest if target else None,
                "active": self.has_target,
            },
            "metric": {"value": self._metric_value, "normalized": self._metric_norm},
            "command": self.state.command.kind,
            "command_version": self.state.command.version,
            "markers": [{"id": m.id, "kind": m.kind, "x": m.x, "y": m.y, "weight": m.weight} for m in self.state.markers],
            "safety": {"action": self._decision.action, "reason": self._decision.reason},
            "team_size": self._team_size,
            "peers": peers,
            "loop": {"rate_hz": self.config.control_rate_hz, **self.loop_stats.summary()},
            "faults": dict(self.faults),
            "uptime_s": round(now - self._started, 3),
        }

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
                await self.apply_target(initial_target, origin="target-file")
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
    try:
        return asyncio.run(rover.run(initial_target))
    except ValueError as exc:
        return _fail(f"--target-file {args.target_file}: {exc}")
    finally:
        os.close(lock_fd)
