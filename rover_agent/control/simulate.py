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
from .ergodic import CoverageStats, advance_stats, coverage_coefficients, ergodic_metric, start_stats

FloatArray = NDArray[np.float64]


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
    memory_s: float | None = None,
    record_every: int = 1,
) -> CoverageRun:
    """Drive N agents for ``duration_s`` seconds; with ``share`` they fuse their c_k as one team.

    Without ``share`` every agent is a team of one (a rover cut off from its peers).
    """
    ctrl = ErgodicController(basis, config)
    x = np.array(initial_state, dtype=np.float64, ndmin=2)
    n = x.shape[0]
    phi = np.asarray(phik, dtype=np.float64)
    stats = start_stats(basis, x[:, :2])
    plan = ctrl.initial_plan(n)
    steps = int(round(duration_s / config.dt))
    team_size = np.full(n, float(n if share else 1))
    ts, xs, es = [], [], []
    for step in range(steps):
        ck = coverage_coefficients(basis, stats)
        team = np.broadcast_to(ck.mean(axis=0), ck.shape) if share else ck
        plan = ctrl.plan(x, plan, stats.integral, stats.duration, team, team_size, phi)
        x = integrate(x, plan[:, 0], config, basis.lengths)
        stats = advance_stats(basis, stats, x[:, :2], config.dt, memory_s)
        plan = ctrl.shift(plan)
        if (step + 1) % record_every == 0:
            ts.append((step + 1) * config.dt)
            xs.append(x.copy())
            c_team = coverage_coefficients(basis, stats).mean(axis=0)
            es.append(float(ergodic_metric(c_team, phi, basis.lam)))
    return CoverageRun(np.array(ts), np.array(xs), np.array(es), stats)
