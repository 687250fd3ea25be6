"""The control loop: every period, read the vehicle, update coverage, plan, decide, actuate.

The loop steers by a ``Steering`` snapshot (phi_k and the obstacle maps) that the books swap
whole when the target, a marker or the buildings change, so a tick never sees half a change.
It owns the control memory (coverage statistics, warm-start plan, planner detour, metric),
which restarts with each new target. The safety layer (``rover_agent.safety``) has the last
word on every command.
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections.abc import Awaitable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..config import RoverConfig
from ..control import Basis, CoverageStats, ErgodicController, advance_stats, coverage_coefficients, start_stats
from ..control import step as control_step
from ..control.detour import no_detour
from ..control.ergodic import ergodic_metric, normalize_metric
from ..control.field import Field
from ..control.obstacle_map import inside as inside_obstacle
from ..control.planner import ObstacleMap, PlannerConfig, obstacle_map
from ..drivers.base import Driver, DriverError, Telemetry
from ..pulse import next_on_grid, sleep_until
from ..safety import Decision, Inputs, Limits, decide, is_outside
from .ledger import Ledger
from .loop_stats import LoopStats
from .peers import Peers

logger = logging.getLogger("rover_agent.rover")
FloatArray = NDArray[np.float64]

# A loop gap longer than this is not integrated as one straight segment of coverage.
MAX_SEGMENT_S = 1.0


@dataclass(frozen=True)
class Steering:
    """What the controller steers by, swapped whole by the books.

    ``phik`` the composed target (drawing with markers, for this rover's role; None: no
    target, hold); ``grown`` the buildings grown by the clearance and ``raw`` as drawn.
    """

    phik: FloatArray | None
    grown: ObstacleMap
    raw: ObstacleMap


class ControlLoop:
    """One rover's control tick and the loop that runs it at ``control_rate_hz``."""

    def __init__(self, config: RoverConfig, driver: Driver, field: Field, basis: Basis,
                 controller: ErgodicController, limits: Limits, planner_config: PlannerConfig,
                 ledger: Ledger, peers: Peers, down: set[str], faults: Any, *, time_scale: float) -> None:
        self.config = config
        self.driver = driver
        self.field = field
        self.basis = basis
        self.controller = controller
        self.limits = limits
        self.planner_config = planner_config
        self._ledger = ledger
        self._peers = peers
        self._down = down
        self._faults = faults
        self.time_scale = time_scale
        self.period = 1.0 / config.control_rate_hz
        # Ticks fall at phase + k * period on the monotonic clock (``pulse``): the rover's own
        # phase, on which its gossip reads and background tasks wake too.
        self.phase = time.monotonic() % self.period
        empty = obstacle_map([], field.lengths)
        self.steering = Steering(None, empty, empty)
        self.loop_stats = LoopStats(window=max(100, int(60 * config.control_rate_hz)))
        self.planner_stats = LoopStats(window=self.loop_stats.window)

        # Control memory, restarted with every target.
        self.stats: CoverageStats | None = None
        self._plan = controller.initial_plan(1)
        self._segment_t: float | None = None  # monotonic time of the last integrated sample
        self.metric_value: float | None = None
        self.metric_norm: float | None = None
        self._metric_max: float | None = None
        self.team_size = 1
        self._detour = no_detour(1)
        # state: idle (the controller is not driving), clear (the controller's velocity goes
        # out), detouring, blocked (standing still), inside (a building drawn over the rover).
        self.planner: dict[str, Any] = {"state": "idle", "neighbours": 0, "detour_goal": None}

        # What the last tick saw and did.
        self.telemetry: Telemetry | None = None
        self.position: tuple[float, float] | None = None
        self._proposal: tuple[float, float] | None = None
        self._proposal_t = 0.0
        self.decision = Decision("hold", reason="starting")
        self._held = False
        self._last_hold_t = -math.inf

    # ------------------------------------------------------------------ what it steers by

    def steer_by(self, phik: FloatArray | None) -> None:
        """A new composed target (a target or marker change): the metric's scale restarts."""
        self.steering = replace(self.steering, phik=phik)
        self._metric_max = None

    def avoid(self, maps: tuple[ObstacleMap, ObstacleMap]) -> None:
        """A new set of buildings (grown, as drawn); a detour in progress is dropped."""
        self.steering = replace(self.steering, grown=maps[0], raw=maps[1])
        self._detour = no_detour(1)

    def restart_coverage(self) -> None:
        """A new target: statistics, plan and metric start again."""
        self.stats = None
        self._segment_t = None
        self._plan = self.controller.initial_plan(1)
        self.metric_value = self.metric_norm = self._metric_max = None

    def resume_coverage(self, integral: FloatArray, duration: float) -> None:
        """Carry on from saved sums (a restart): the next tick starts a segment where it stands."""
        here = np.full((1, 2), np.nan)
        self.stats = CoverageStats(np.asarray(integral, dtype=np.float64)[None], np.array([float(duration)]), here)
        self._segment_t = None

    def own_ck(self) -> FloatArray | None:
        """This rover's c_k (K, K), None before its first tick with a target."""
        return None if self.stats is None else coverage_coefficients(self.basis, self.stats)[0]

    @property
    def coverage_duration(self) -> float:
        return 0.0 if self.stats is None else float(self.stats.duration[0])

    # ------------------------------------------------------------------ one tick

    def step(self, now: float) -> Decision:
        """One control tick without I/O: read telemetry, update coverage, plan, decide."""
        tel = self.driver.telemetry()
        self.telemetry = tel
        pos: tuple[float, float] | None = None
        tel_age: float | None = None
        if tel is not None:
            tel_age = now - tel.stamp
            pos = self.field.projector.to_local(tel.lat, tel.lon)
        self.position = pos
        state = self._ledger.state
        steering = self.steering
        fresh = pos is not None and tel_age is not None and tel_age <= self.config.telemetry_timeout_s
        running = (
            fresh and steering.phik is not None and state.command.kind == "run"
            and not self._down and not is_outside(pos, self.field.lengths)  # type: ignore[arg-type]
        )
        if running:
            assert steering.phik is not None
            self._plan_from(np.clip(np.asarray(pos), 0.0, self.field.lengths), now, steering)
        else:
            self._segment_t = None  # coverage counts only time the controller is driving
            self.planner = {"state": "idle", "neighbours": 0, "detour_goal": None}
        target = state.target
        return decide(self.limits, Inputs(
            position=pos,
            telemetry_age_s=tel_age,
            command=state.command,
            has_target=steering.phik is not None,
            target_age_s=None if target is None else max(0.0, time.time() - target.received_at),
            proposal=self._proposal,
            proposal_age_s=(now - self._proposal_t) if self._proposal is not None else None,
            fault=", ".join(sorted(self._down)) or None,
        ))

    def _plan_from(self, x: FloatArray, now: float, steering: Steering) -> None:
        assert steering.phik is not None
        basis = self.basis
        here = x[None, :]
        if self.stats is None:
            self.stats = start_stats(basis, here)
        elif self._segment_t is None or now - self._segment_t > MAX_SEGMENT_S:
            # Coming back from a hold or a stall: restart the segment where the rover is.
            self.stats = CoverageStats(self.stats.integral, self.stats.duration, here)
        else:
            self.stats = advance_stats(basis, self.stats, here, (now - self._segment_t) * self.time_scale)
        self._segment_t = now
        table = self._peers.peer_table(now, self._ledger.state.target_version)
        # The control step every caller shares; the planner runs separately below, timed alone.
        d = control_step.decide(self.controller, here, self._plan, self.stats, steering.phik, table)
        view = d.team
        vx, vy = self.local_plan(here, d.plan, now)
        self._proposal = (vx, vy)
        self._proposal_t = now
        self._plan = d.next_plan
        value = float(ergodic_metric(view.ck[0], steering.phik, basis.lam))
        self.metric_norm, self._metric_max = normalize_metric(value, self._metric_max)
        self.metric_value = value
        self.team_size = int(view.size[0])

    def neighbours(self, here: FloatArray, now: float) -> tuple[FloatArray, FloatArray]:
        """The rovers the planner keeps clear of this tick, (1, M, 2) positions and velocities:
        those that could come within its reach during its look-ahead (``Peers.neighbours``)."""
        cfg, c = self.planner_config, self.controller.config
        return self._peers.neighbours(
            here, now, reach_base=cfg.safety_radius + 2.0 * c.max_speed * c.dt, max_speed=c.max_speed,
            time_horizon=cfg.time_horizon, k=cfg.neighbours)

    def local_plan(self, here: FloatArray, plan: FloatArray, now: float) -> tuple[float, float]:
        """The velocity this tick commands: the controller's first control, or the planner's
        collision-free one when a building or another rover is in play.

        The controller's rollout is the goal. With no buildings and nobody within reach the
        planner is not called at all, so a rover alone in an open field drives exactly as
        the controller says.
        """
        steering = self.steering
        grown, raw = steering.grown, steering.raw
        want = (float(plan[0, 0, 0]), float(plan[0, 0, 1]))
        cfg = self.planner_config
        npos, nvel = self.neighbours(here, now)
        if grown.empty and npos.shape[1] == 0:
            self.planner = {"state": "clear", "neighbours": 0, "detour_goal": None}
            self._detour = no_detour(1)
            return want
        t0 = time.perf_counter()
        # Inside the clearance band (a late tick, a GPS jump, a building drawn close by) the
        # grown outline would forbid every way out; the outline as drawn still holds.
        # (With no buildings nothing is inside one: the test is skipped, as on most ticks.)
        omap = raw if not grown.empty and bool(inside_obstacle(grown, here)[0]) else grown
        avoidance = control_step.Avoidance(omap, cfg, self._detour, npos, nvel)
        v, self._detour = control_step.avoid(self.controller, here, plan, avoidance)
        self.planner_stats.add(time.perf_counter() - t0, 0.0)
        vx, vy = float(v[0, 0]), float(v[0, 1])
        moving = math.hypot(*want) > 1e-6
        if not raw.empty and bool(inside_obstacle(raw, here)[0]):
            state = "inside"
        elif moving and math.hypot(vx, vy) <= 1e-9:
            state = "blocked"
        elif math.hypot(vx - want[0], vy - want[1]) > 1e-6 * max(1.0, math.hypot(*want)):
            state = "detouring"
        else:
            state = "clear"
        gx, gy = self._detour[0].tolist()
        self.planner = {"state": state, "neighbours": int(npos.shape[1]),
                        "detour_goal": [gx, gy] if math.isfinite(gx) and math.isfinite(gy) else None}
        return vx, vy

    # ------------------------------------------------------------------ the loop

    async def _command(self, command: Awaitable[None]) -> None:
        """Send one vehicle command, given at most a control period (0.1 s at least).

        asyncio.timeout, not wait_for: before Python 3.12, wait_for can swallow the task
        group's cancellation when the command completes at that instant, and a control loop
        that outlives its cancellation keeps the daemon from ever stopping. A driver whose
        commands never wait (``Driver.commands_never_wait``) is sent them without the timer,
        which could not fire there and cost a timer set and cancelled at every tick.
        """
        if self.driver.commands_never_wait:
            await command
            return
        async with asyncio.timeout(max(self.period, 0.1)):
            await command

    async def _actuate(self, decision: Decision, now: float) -> None:
        if self.telemetry is None:
            return  # nothing connected yet: there is no vehicle to command
        if decision.action == "drive":
            await self._command(self.driver.set_velocity(decision.v_east, decision.v_north))
            self._held = False
        elif not self._held or (now - self._last_hold_t > 1.0 and self.telemetry.mode != "hold"):
            # Hold on entry, and again only if the vehicle has not settled into it: for a
            # MAVLink vehicle a hold is a mode change, not a setpoint to stream.
            await self._command(self.driver.hold())
            self._held, self._last_hold_t = True, now

    async def run(self) -> None:
        """The ``control`` task: tick at the control rate until cancelled.

        Each tick's time is on the rover's wakeup grid (``pulse``) and the loop sleeps until
        exactly that time: a look of the gossip endpoint or a background task due at the same
        instant then runs in the same wakeup, the look just before the tick.
        """
        period, phase = self.period, self.phase
        loop = asyncio.get_running_loop()
        next_t = loop.time()
        last_errors_logged = -math.inf
        while True:
            next_t = next_on_grid(next_t, phase, period)
            if next_t > loop.time():
                await sleep_until(next_t)
            woke = time.monotonic()
            late = woke - next_t
            if late >= period:
                skipped = int(late // period)
                self.loop_stats.missed += skipped
                next_t += skipped * period
                late = woke - next_t
            try:
                decision = self.step(woke)
            except Exception as exc:  # a bad tick must not stop the loop
                self.loop_stats.errors += 1
                self._proposal = None
                decision = Decision("hold", reason=f"control error: {type(exc).__name__}")
                if woke - last_errors_logged > 5.0:
                    logger.exception("control tick failed (%d so far); holding", self.loop_stats.errors)
                    last_errors_logged = woke
            if decision.reason != self.decision.reason:
                logger.info("%s: %s", decision.action, decision.reason)
            self.decision = decision
            # The tick's own work ends here; sending the command awaits the driver, and what
            # the event loop runs meanwhile (API, gossip) is not the controller's time.
            computed = time.monotonic()
            try:
                await self._actuate(decision, woke)
            except (TimeoutError, DriverError, OSError) as exc:
                self._faults["driver_command"] += 1
                self._held = False
                if woke - last_errors_logged > 5.0:
                    logger.warning("vehicle command failed (%d so far): %s", self._faults["driver_command"],
                                   exc or type(exc).__name__)
                    last_errors_logged = woke
            self.loop_stats.add(computed - woke, late)

    def stopped(self) -> None:
        self.decision = Decision("hold", reason="stopped")
