"""A team of agents closing the loop with the controller, in memory: the core of every sim.

Pure: arrays in, arrays out, deterministic. The batched scenario simulator adds gossip delay,
loss and events on top; this loop assumes every agent hears every teammate each tick.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .basis import Basis
from .controller import ControllerConfig, ErgodicController, integrate
from .ergodic import CoverageStats, advance_stats, coverage_coefficients, ergodic_metric, fuse_team, start_stats

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class TeamState:
    """Everything a team of N agents carries from one tick to the next."""

    x: FloatArray  # (N, 2|3) kinematic state
    plan: FloatArray  # (N, H, 2) warm-start controls
    stats: CoverageStats
    velocity: FloatArray  # (N, 2) east/north velocity over the last tick


def start_team(ctrl: ErgodicController, initial_state: ArrayLike) -> TeamState:
    x = np.array(initial_state, dtype=np.float64, ndmin=2)
    n = x.shape[0]
    return TeamState(x, ctrl.initial_plan(n), start_stats(ctrl.basis, x[:, :2]), np.zeros((n, 2)))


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

    With ``share`` the agents fuse their c_k as one team; without it every agent is a team
    of one (a rover cut off from its peers). With ``forecast_peers`` each agent also
    extrapolates its teammates' last velocities over the horizon, as a rover does from its
    peers' gossiped state. ``stats_dtype=np.float32`` trades the statistics' last digits
    for speed in simulations of thousands of agents.
    """
    basis, config = ctrl.basis, ctrl.config
    x, stats = team.x, team.stats
    n = x.shape[0]
    ck = coverage_coefficients(basis, stats)
    if share and n > 1:
        # Every agent hears every other at once, itself included: the table is the team's
        # current c_k, agent i is its row i, and everyone is fresh.
        delta = ctrl.peer_forecast(x[:, :2], team.velocity, ck, stats.duration) if forecast_peers else None
        view = fuse_team(None, ck, own_row=np.arange(n), heard_delta=delta)
    else:  # a team of one each: the agent's own statistics are the team's
        view = fuse_team(ck)
    plan = ctrl.plan(
        x, team.plan, stats.integral, stats.duration, view.ck, view.size, phik, own_ck=ck,
        peers_forecast=view.forecast,
    )
    moved = integrate(x, plan[:, 0], config, basis.lengths)
    velocity = (moved[:, :2] - x[:, :2]) / config.dt
    stats = advance_stats(basis, stats, moved[:, :2], config.dt, memory_s, stats_dtype)
    return TeamState(moved, ctrl.shift(plan), stats, velocity)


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
    steps = int(round(duration_s / config.dt))
    ts, xs, es = [], [], []
    for step in range(steps):
        team = step_team(ctrl, team, phi, share=share, forecast_peers=forecast_peers, memory_s=memory_s)
        if (step + 1) % record_every == 0:
            ts.append((step + 1) * config.dt)
            xs.append(team.x.copy())
            c_team = coverage_coefficients(basis, team.stats).mean(axis=0)
            es.append(float(ergodic_metric(c_team, phi, basis.lam)))
    return CoverageRun(np.array(ts), np.array(xs), np.array(es), team.stats)
