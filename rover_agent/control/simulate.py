"""A team of agents closing the loop with the controller, in memory.

Pure: arrays in, arrays out, deterministic. Every agent hears every teammate each tick (the
table is the team's true state, ``step.TrueTeam``); the scenario simulator adds gossip
delay, loss and events on top. The tick itself is ``step.team_step``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .basis import Basis
from .controller import ControllerConfig, ErgodicController, integrate
from .ergodic import CoverageStats, advance_stats, coverage_coefficients, ergodic_metric
from .planner import ObstacleMap, PlannerConfig
from .smc import smc_velocity
from .step import Avoidance, TeamState, TrueTeam, start_team, team_step, team_sums

FloatArray = NDArray[np.float64]
Law = Literal["receding_horizon", "smc"]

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
    teams: ArrayLike | None = None,
) -> TeamState:
    """One control tick for every agent: fuse c_k, plan, move, integrate the statistics.

    ``step.team_step`` with the team's true state as the table (``step.TrueTeam``). With
    ``share`` the agents fuse their c_k as one team; without it every agent is a team of one
    (a rover cut off from its peers). With ``forecast_peers`` each agent also extrapolates
    its teammates' last velocities over the horizon, as a rover does from its peers'
    gossiped state. ``stats_dtype=np.float32`` trades the statistics' last digits for speed
    in simulations of thousands of agents. ``teams`` (N,) integer labels 0..T-1 run several
    independent teams side by side (fusion and forecasts within a team only).
    """
    labels = None if teams is None else np.asarray(teams, dtype=np.int64)
    mates = TrueTeam(team.velocity if forecast_peers else None, labels) if share else None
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
    """What a run produced: times (T,), states (T, N, 2|3), metric (T,) of the whole team or
    (T, n_teams) with ``teams``, and the final statistics."""

    t: FloatArray
    states: FloatArray
    metric: FloatArray
    stats: CoverageStats


def team_metric(basis: Basis, stats: CoverageStats, phik: FloatArray, teams: NDArray[np.int64] | None) -> FloatArray:
    """E of each team's mean c_k: a scalar array for one team, (n_teams,) with labels."""
    ck = coverage_coefficients(basis, stats)
    if teams is None:
        return np.asarray(ergodic_metric(ck.mean(axis=0), phik, basis.lam))
    _, first = np.unique(teams, return_index=True)  # one agent of each team
    mean = team_sums(teams, ck)[first] / np.bincount(teams)[:, None, None]
    return np.asarray(ergodic_metric(mean, phik, basis.lam))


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
    teams: ArrayLike | None = None,
    law: Law = "receding_horizon",
) -> CoverageRun:
    """Drive N agents for ``duration_s`` seconds, recording every few ticks.

    ``law`` "receding_horizon" is ``step_team`` (what the rovers run); "smc" the classic
    feedback law (``smc.smc_velocity``, single integrator only), kept as a yardstick: the
    same loop, integrator and statistics, so the two laws' figures compare like for like.
    ``teams`` (N,) labels run independent teams side by side (several starts in one batch).
    """
    if law == "smc" and config.dynamics != "single_integrator":
        raise ValueError("the SMC law here is for single-integrator agents")
    labels = None if teams is None else np.asarray(teams, dtype=np.int64)
    ctrl = ErgodicController(basis, config)
    phi = np.asarray(phik, dtype=np.float64)
    team = start_team(ctrl, initial_state)
    steps = round(duration_s / config.dt)
    ts, xs, es = [], [], []
    for step in range(steps):
        if law == "smc":
            u = smc_velocity(basis, team.x, team.stats, phi, config.max_speed, share=share, teams=labels)
            x = integrate(team.x, u, config, basis.lengths)
            team = TeamState(x, team.plan, advance_stats(basis, team.stats, x, config.dt, memory_s), u)
        else:
            team = step_team(ctrl, team, phi, share=share, forecast_peers=forecast_peers, memory_s=memory_s,
                             teams=labels)
        if (step + 1) % record_every == 0:
            ts.append((step + 1) * config.dt)
            xs.append(team.x.copy())
            es.append(team_metric(basis, team.stats, phi, labels))
    return CoverageRun(np.array(ts), np.array(xs), np.array(es), team.stats)
