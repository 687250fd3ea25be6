"""``Rover``: one rover's parts put together, and the facade the API and tests use.

The parts, one concept each (read in this order to follow a change):

- ``ledger``: the only writer of the durable state (commit -> atomic save -> log -> announce);
- ``peers``: the other rovers heard, the team view and the planner's neighbours;
- ``control``: the control loop, steering by a snapshot the books swap;
- the books: ``targets`` (targets and markers), ``commands``, ``detections``, ``obstacles``:
  each validates a change, commits it through the ledger and says what changed;
- ``link``: the gossip host (what the swarm is told, what is adopted from it);
- the background tasks: ``driver_link``, ``recorder`` (mission log), ``status_file``, ``inbox``,
  ``checkpoint`` (coverage sums saved with the state),
  each run and restarted by the ``supervisor``;
- ``status()``: the ``/api/status`` document (``rover.status.build_status``).

Start: restore the saved target, markers, obstacles and command. ``run()``: one asyncio task
group with every task supervised, until SIGINT/SIGTERM or ``request_stop``; then hold,
close the driver, leave the swarm, save, flush the log.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import signal
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..comms import Gossip
from ..comms.wire import CommandMsg, DetectionMsg, MarkerMsg, ObstaclesMsg, StateMsg, TargetMsg
from ..config import RoverConfig
from ..control import Basis, ControllerConfig, ErgodicController
from ..control.ergodic import TeamView
from ..control.field import Field
from ..control.planner import PlannerConfig
from ..drivers.base import Driver
from ..missionlog import MissionLog
from ..safety import Limits
from ..state import ObstacleRecord, RoverState, StateStore
from ..vocabulary import Version
from .checkpoint import Checkpoint
from .commands import CommandBook
from .control_loop import ControlLoop
from .detections import DetectionBook
from .driver_link import DriverLink
from .inbox import Inbox
from .ledger import ChangeResult, Ledger
from .loop_stats import LoopStats
from .obstacles import ObstacleBook
from .peers import Peer, Peers
from .recorder import Recorder
from .status import StatusParts, build_status
from .status_file import StatusFile
from .supervisor import Supervisor, TaskFactory, TaskSpec
from .swarm_link import SwarmLink
from .targets import TargetBook

logger = logging.getLogger("rover_agent.rover")
FloatArray = NDArray[np.float64]

SHUTDOWN_STEP_S = 0.5  # each shutdown step (hold, close, flush) gets at most this long
# The graph corners of the planner sit at least this far beyond a (grown) building.
MIN_CORNER_CLEARANCE_M = 0.5


class _Stop(Exception):
    """Raised inside the task group to end it after a signal."""


class Rover:
    """One rover: its parts, and the methods the comms and API layers call."""

    def __init__(self, config: RoverConfig, driver: Driver, state_dir: Path, *, log: MissionLog | None = None) -> None:
        self.config = config
        self.driver = driver
        self.state_dir = Path(state_dir)
        self.field: Field = config.field
        self.basis = Basis(self.field.lengths, config.K)
        self.time_scale = config.sim_time_scale if config.driver == "sim" else 1.0
        period = 1.0 / config.control_rate_hz
        self.controller = ErgodicController(
            self.basis, ControllerConfig(dt=period * self.time_scale, horizon=config.horizon,
                                         max_speed=config.max_speed))
        hx, hy = (float(v) for v in self.field.to_local(*config.home))
        self.limits = Limits(
            lengths=self.field.lengths, home=(hx, hy), max_speed=config.max_speed,
            telemetry_timeout_s=config.telemetry_timeout_s, proposal_timeout_s=max(3.0 * period, 0.3),
            target_ttl_s=config.target_ttl_s, fence_lookahead_s=config.fence_lookahead_s,
            home_tolerance_m=config.home_tolerance_m,
        )
        self.planner_config = PlannerConfig(
            safety_radius=config.safety_radius, clearance=max(config.obstacle_clearance, MIN_CORNER_CLEARANCE_M))
        self.log = log if log is not None else MissionLog(self.state_dir)
        self.supervisor = Supervisor(self.log)
        self.ledger = Ledger(StateStore(self.state_dir), self.log, self.supervisor.faults)
        self.peers = Peers(config.id, config.team, self.field, self.controller, dropout_s=config.dropout_s,
                           time_scale=self.time_scale)
        self.control = ControlLoop(config, driver, self.field, self.basis, self.controller, self.limits,
                                   self.planner_config, self.ledger, self.peers, self.supervisor.down,
                                   self.supervisor.faults, time_scale=self.time_scale)
        self.targets = TargetBook(config, self.field, self.basis, self.ledger, self.peers, self.control)
        self.commands = CommandBook(config.id, config.team, self.ledger, self.peers)
        self.detections = DetectionBook(config, self.field, self.ledger)
        self.obstacle_book = ObstacleBook(config, self.field, self.limits.home, self.planner_config.clearance,
                                          self.ledger, self.peers, self.control)
        self.link = SwarmLink(config, self.ledger, self.peers, self.control, self.targets, self.commands,
                              self.detections, self.obstacle_book)
        self.driver_link = DriverLink(driver, config.driver, config.telemetry_timeout_s, self.log,
                                      self.supervisor.faults, phase=self.control.phase)
        self.recorder = Recorder(self.log, self.control, self.ledger, config.trajectory_hz)
        self.status_file = StatusFile(self.state_dir, self.status, phase=self.control.phase)
        self.inbox = Inbox(self.state_dir, self.ledger, self.targets, self.commands, phase=self.control.phase)
        self.checkpoint = Checkpoint(self.ledger, self.control)
        self._stop = asyncio.Event()
        self._started = time.monotonic()
        self.targets.restore()
        self.checkpoint.restore()

    # ------------------------------------------------------------------ what the API reads

    @property
    def state(self) -> RoverState:
        return self.ledger.state

    @property
    def phik(self) -> FloatArray | None:
        return self.targets.phik

    @property
    def has_target(self) -> bool:
        return self.targets.phik is not None

    @property
    def obstacles(self) -> tuple[ObstacleRecord, ...]:
        """The buildings in force, in field metres."""
        return self.obstacle_book.records

    @property
    def loop_stats(self) -> LoopStats:
        return self.control.loop_stats

    @property
    def wake_phase(self) -> float:
        """The phase of the wakeup grid the tick and the periodic tasks share (``pulse``)."""
        return self.control.phase

    @property
    def planner_stats(self) -> LoopStats:
        return self.control.planner_stats

    @property
    def faults(self) -> Any:
        return self.supervisor.faults

    @property
    def swarm_counts(self) -> Any:
        return self.link.refused

    @property
    def gossip(self) -> Gossip | None:
        """The swarm endpoint while the rover is in a swarm."""
        return self.link.gossip

    def team_view(self) -> TeamView | None:
        """What the controller steers by now: the team's c_k, its size and the teammates'
        forecast, fused exactly as the control tick fuses them; None before the first tick
        with a target (no own c_k yet)."""
        own = self.control.own_ck()
        if own is None:
            return None
        return self.peers.team_view(own, time.monotonic(), self.state.target_version)

    def status(self) -> dict[str, Any]:
        """The ``GET /api/status`` document."""
        now = time.monotonic()
        return build_status(StatusParts(
            config=self.config, state=self.state, control=self.control, peers=self.peers.values(),
            obstacles=self.obstacles, gossip=self.link.status(), faults=self.supervisor.faults,
            uptime_s=now - self._started, now=now,
        ))

    def metric(self) -> dict[str, float | None]:
        """The coverage metric now, ``value`` and ``normalized``: the status document's
        ``metric``, without building the rest of the document."""
        return {"value": self.control.metric_value, "normalized": self.control.metric_norm}

    # ------------------------------------------------------------------ changes (the books)

    async def apply_target(self, spec: Mapping[str, Any], *, version: Version | None = None,
                           source: str = "api") -> ChangeResult:
        return await self.targets.apply(spec, version=version, source=source)

    async def clear_target(self, *, version: Version | None = None, source: str = "api") -> ChangeResult:
        return await self.targets.clear(version=version, source=source)

    async def command(self, kind: str, *, version: Version | None = None) -> ChangeResult:
        return await self.commands.command(kind, version=version)

    async def add_marker(self, kind: str, x: float, y: float, *, weight: float = 1.0, marker_id: str | None = None,
                         version: Version | None = None, source: str = "api") -> ChangeResult:
        return await self.targets.add_marker(kind, x, y, weight=weight, marker_id=marker_id, version=version,
                                             source=source)

    async def remove_marker(self, marker_id: str, *, version: Version | None = None,
                            source: str = "api") -> ChangeResult:
        return await self.targets.remove_marker(marker_id, version=version, source=source)

    async def add_detection(self, tag_id: int, kind: str, x: float, y: float, *, marker_kind: str | None = None,
                            detector: str | None = None) -> ChangeResult:
        return await self.detections.add(tag_id, kind, x, y, marker_kind=marker_kind, detector=detector)

    async def add_obstacle(self, points: Sequence[Sequence[float]], *, obstacle_id: str | None = None,
                           source: str = "api") -> ChangeResult:
        return await self.obstacle_book.add(points, obstacle_id=obstacle_id, source=source)

    async def replace_obstacle(self, obstacle_id: str, points: Sequence[Sequence[float]], *,
                               source: str = "api") -> ChangeResult:
        return await self.obstacle_book.replace(obstacle_id, points, source=source)

    async def remove_obstacle(self, obstacle_id: str, *, source: str = "api") -> ChangeResult:
        return await self.obstacle_book.remove(obstacle_id, source=source)

    # ------------------------------------------------------------------ the swarm (GossipHost)

    def local_state(self) -> StateMsg:
        return self.link.local_state()

    def current_target(self) -> TargetMsg | None:
        return self.link.current_target()

    def current_command(self) -> CommandMsg | None:
        return self.link.current_command()

    def current_markers(self) -> Sequence[MarkerMsg]:
        return self.link.current_markers()

    def current_detections(self) -> Sequence[DetectionMsg]:
        return self.link.current_detections()

    def current_obstacles(self) -> ObstaclesMsg | None:
        return self.link.current_obstacles()

    def on_peer_state(self, msg: StateMsg, arrived: float) -> None:
        self.link.on_peer_state(msg, arrived)

    def on_peer_lost(self, peer_id: str) -> None:
        self.link.on_peer_lost(peer_id)

    async def on_target(self, msg: TargetMsg) -> bool:
        return await self.link.on_target(msg)

    async def on_command(self, msg: CommandMsg) -> bool:
        return await self.link.on_command(msg)

    async def on_marker(self, msg: MarkerMsg) -> bool:
        return await self.link.on_marker(msg)

    async def on_detection(self, msg: DetectionMsg) -> bool:
        return await self.link.on_detection(msg)

    async def on_obstacles(self, msg: ObstaclesMsg) -> bool:
        return await self.link.on_obstacles(msg)

    def peer_update(self, peer_id: str, **fields: Any) -> Peer | None:
        """Record what a peer told the swarm (see ``Peers.update``)."""
        return self.peers.update(peer_id, **fields)

    # ------------------------------------------------------------------ lifecycle

    def add_task(self, name: str, factory: TaskFactory, *, critical: bool = False) -> None:
        """Run ``factory()`` in the rover's task group, supervised (``Supervisor``); call before ``run``."""
        self.supervisor.add(name, factory, critical=critical)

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
        builtin = [
            TaskSpec("control", self.control.run, True),
            TaskSpec("driver", self.driver_link.run, True),
            TaskSpec("missionlog", self.recorder.run),
            TaskSpec("status", self.status_file.run),
            TaskSpec("inbox", self.inbox.run),
            TaskSpec("checkpoint", self.checkpoint.run),
        ]
        if self.config.gossip_enabled:
            builtin.append(TaskSpec("gossip", self.link.run))
        c = self.config
        logger.info("rover %s (team %s, %s) running at %g Hz; field %.0f x %.0f m; state in %s",
                    c.id, c.team, c.role, c.control_rate_hz, *self.field.lengths, self.state_dir)
        try:
            async with asyncio.TaskGroup() as tg:
                for spec in [*builtin, *self.supervisor.tasks]:
                    tg.create_task(self.supervisor.supervise(spec), name=spec.name)
                tg.create_task(self._wait_stop(), name="stop")
        except* _Stop:
            pass
        finally:
            await self._shutdown()
        return 0

    async def _shutdown(self) -> None:
        logger.info("stopping: holding the vehicle")
        with contextlib.suppress(Exception):
            async with asyncio.timeout(SHUTDOWN_STEP_S):
                await self.driver.hold()
        with contextlib.suppress(Exception):
            async with asyncio.timeout(SHUTDOWN_STEP_S):
                await self.driver.close()
        self.control.stopped()
        self.ledger.replace_unsaved(self.checkpoint.with_coverage(self.ledger.state))
        self.ledger.save_now()
        with contextlib.suppress(Exception):
            self.status_file.write()
        try:
            self.log.close(timeout=SHUTDOWN_STEP_S)
        except Exception as exc:  # noqa: BLE001
            logger.error("mission log did not flush on exit: %s", exc)
        logger.info("stopped")


__all__ = ["ChangeResult", "Rover"]
