"""Coverage statistics c_k, team fusion and the ergodic metric.

An agent's statistics are the exact time integral of F_k along its path, where the path
between two control ticks is the straight segment the agent drove:

    S_k(t) = int_0^t w(t - s) F_k(x(s)) ds,    D(t) = int_0^t w(t - s) ds,    c_k = S_k / D

with w = 1 (the plain time average since the last target change, the default) or
w(tau) = exp(-tau / memory) for a forgetting horizon. No sampling, no FIFO of positions:
the two running sums are the whole memory, so they are also what a rover gossips.

    team c_k = mean of the fresh c_k of the team (own included)
    E        = sum_k Lambda_k (c_k - phi_k)^2
    E_norm   = E / max(E since the last target change)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .basis import Basis

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class CoverageStats:
    """Running coverage sums of N agents: ``integral`` (N, K, K), ``duration`` (N,), ``last`` (N, 2)."""

    integral: FloatArray
    duration: FloatArray
    last: FloatArray

    @property
    def n_agents(self) -> int:
        return int(self.duration.shape[0])


def start_stats(basis: Basis, positions: ArrayLike) -> CoverageStats:
    """Empty statistics for agents standing at ``positions`` (N, 2)."""
    p = np.array(positions, dtype=np.float64, ndmin=2)
    return CoverageStats(np.zeros((p.shape[0], *basis.shape)), np.zeros(p.shape[0]), p)


def advance_stats(
    basis: Basis,
    stats: CoverageStats,
    positions: ArrayLike,
    dt: float | ArrayLike,
    memory_s: float | None = None,
    dtype: type = np.float64,
) -> CoverageStats:
    """Add the straight move from ``stats.last`` to ``positions`` lasting ``dt`` seconds.

    ``dtype`` is the precision of the segment's trigonometry (see ``Basis.segment_integrals``).
    """
    p = np.asarray(positions, dtype=np.float64)
    seg = basis.segment_integrals(stats.last, p, dt, dtype)
    dur = np.asarray(dt, dtype=np.float64)
    if memory_s is None:
        return CoverageStats(stats.integral + seg, stats.duration + dur, p)
    decay = np.exp(-dur / memory_s)
    return CoverageStats(
        stats.integral * decay[..., None, None] + seg, stats.duration * decay + dur, p
    )


def coverage_coefficients(basis: Basis, stats: CoverageStats) -> FloatArray:
    """c_k per agent (N, K, K); an agent with no history yet is where it stands."""
    d = stats.duration
    if np.all(d > 0):
        return stats.integral / d[:, None, None]
    here = basis.values(stats.last)
    safe = np.where(d > 0, d, 1.0)[:, None, None]
    return np.where((d > 0)[:, None, None], stats.integral / safe, here)


def team_coefficients(ck: ArrayLike, fresh: ArrayLike | None = None) -> FloatArray:
    """Mean of the fresh agents' c_k (M, K, K) -> (K, K). At least one agent must be fresh."""
    c = np.asarray(ck, dtype=np.float64)
    if fresh is None:
        return c.mean(axis=0)
    f = np.asarray(fresh, dtype=np.bool_)
    if not f.any():
        raise ValueError("team fusion needs at least one fresh c_k")
    return c[f].mean(axis=0)


def ergodic_metric(ck: ArrayLike, phik: ArrayLike, lam: ArrayLike) -> FloatArray:
    """E = sum_k Lambda_k (c_k - phi_k)^2 over the last two axes."""
    diff = np.asarray(ck) - np.asarray(phik)
    return np.sum(np.asarray(lam) * diff * diff, axis=(-2, -1))


def normalize_metric(value: float, running_max: float | None) -> tuple[float, float]:
    """(E / max E since the last target change, the new max). Pass None right after a change."""
    top = value if running_max is None else max(running_max, value)
    return (value / top if top > 0 else 0.0), top
