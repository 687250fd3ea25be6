"""A team of agents closing the loop with the controller, in memory.

Pure: arrays in, arrays out, deterministic. Every agent hears every teammate each tick (the
table is the team's true state, ``step.TrueTeam``); the scenario simulator adds gossip
delay, loss and events on top. The tick itself is ``step.team_step``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .basis import Basis
from .controller import ControllerConfig, ErgodicController
from .ergodic import CoverageStats, coverage_coefficients, ergodic_metric
from .planner import ObstacleMap, PlannerConfig
from .step import Avoidance, TeamState, TrueTeam, start_team, team_step

FloatArray = NDArray[np.float64]

__all__ = ["CoverageRun", "TeamState", "run_coverage", "start_team", "step_team", "step_team_avoiding"]


def step_team(
    ctrl: ErgodicController,
    team: TeamState,
    phik: ArrayLike,
    *,
    share: bool = True,
    forecast_peers: bool = True,
    memory_s: float | None = None,
    stats_dtype: type = np.float64,
) -> TeamState:
    """One control tick for every agent: fuse c_k, plan, move, integrate the statistics.

    ``step.team_step`` with the team's true state as the table (``step.TrueTeam``). With
    ``share`` the agents fuse their c_k as one team; without it every agent is a team of one
    (a rover cut off from its peers). With ``forecast_peers`` each agent also extrapolates
    its teammates' last velocities over the horizon, as a rover does from its peers'
    gossiped state. ``stats_dtype=np.float32`` trades the statistics' last digits for speed
    in simulations of thousands of agents.
    """
    mates = TrueTeam(team.velocity if forecast_peers else None) if share else None
    return team_step(ctrl, team, phik, mates, memory_s=memory_s, stats_dtype=stats_dtype)[0]


def step_team_avoiding(
    ctrl: ErgodicController,
    team: TeamState,
    phik: ArrayLike,
    omap: ObstacleMap,
    detour: FloatArray,
    cfg: PlannerConfig | None = None,
    *,
    memory_s: float | None = None,
    teams: ArrayLike | None = None,
) -> tuple[TeamState, FloatArray]:
    """``step_team`` with the local planner between controller and integrator.

    Returns the new team state and the planner's detour state (start with ``no_detour``).

    The team shares c_k and forecasts its members (as ``step_team`` with its defaults); each
    agent's neighbours are its nearest teammates at their last velocities. ``teams`` (N,)
    integer labels 0..T-1 split the agents into independent teams run side by side (fusion,
    forecasts and neighbours within a team only), so several runs cost one batched loop.
    Single integrator or unicycle, as the controller's configuration says.
    """
    labels = None if teams is None else np.asarray(teams, dtype=np.int64)
    new, decision = team_step(ctrl, team, phik, TrueTeam(team.velocity, labels),
                              Avoidance(omap, cfg or PlannerConfig(), detour), memory_s=memory_s)
    assert decision.detour is not None  # the planner ran
    return new, decision.detour


@dataclass(frozen=True)
class CoverageRun:
    """What a run produced: times (T,), states (T, N, 2|3), team metric (T,), final stats."""

    t: FloatArray
    states: FloatArray
    metric: FloatArray
    stats: CoverageStats


def run_coverage(
    basis: Basis,
    config: ControllerConfig,
    phik: ArrayLike,
    initial_state: ArrayLike,
    duration_s: float,
    *,
    share: bool = True,
    forecast_peers: bool = True,
    memory_s: float | None = None,
    record_every: int = 1,
) -> CoverageRun:
    """Drive N agents for ``duration_s`` seconds with ``step_team``, recording every few ticks."""
    ctrl = ErgodicController(basis, config)
    phi = np.asarray(phik, dtype=np.float64)
    team = start_team(ctrl, initial_state)
    steps = round(duration_s / config.dt)
    ts, xs, es = [], [], []
    for step in range(steps):
        team = step_team(ctrl, team, phi, share=share, forecast_peers=forecast_peers, memory_s=memory_s)
        if (step + 1) % record_every == 0:
            ts.append((step + 1) * config.dt)
            xs.append(team.x.copy())
            c_team = coverage_coefficients(basis, team.stats).mean(axis=0)
            es.append(float(ergodic_metric(c_team, phi, basis.lam)))
    return CoverageRun(np.array(ts), np.array(xs), np.array(es), team.stats)
