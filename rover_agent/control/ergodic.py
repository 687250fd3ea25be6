"""Coverage statistics c_k, team fusion and the ergodic metric.

An agent's statistics are the exact time integral of F_k along its path, where the path
between two control ticks is the straight segment the agent drove:

    S_k(t) = int_0^t w(t - s) F_k(x(s)) ds,    D(t) = int_0^t w(t - s) ds,    c_k = S_k / D

with w = 1 (the plain time average since the last target change, the default) or
w(tau) = exp(-tau / memory) for a forgetting horizon. No sampling, no FIFO of positions:
the two running sums are the whole memory, so they are also what a rover gossips.

    team c_k = mean of the fresh c_k of the team (own included), see ``fuse_team``
    E        = sum_k Lambda_k (c_k - phi_k)^2
    E_norm   = E / max(E since the last target change)
"""

from __future__ import annotations

from collections.abc import Callable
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
    if np.logical_and.reduce(d > 0, axis=None):  # np.all's reduction, called directly (every tick)
        return stats.integral * (1.0 / d)[:, None, None]  # a product: a third of a division's time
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


_ONES = np.ones(64)
_ONES.setflags(write=False)


def _ones(n: int) -> FloatArray:
    """n ones without an allocation for small n: a lone rover fuses at every control tick."""
    return _ONES[:n] if n <= _ONES.size else np.ones(n)


@dataclass(frozen=True)
class TeamView:
    """What each of N agents steers by once its teammates are fused in.

    ``ck`` (N, K, K) the team c_k, ``size`` (N,) how many agents it averages (own included),
    ``forecast`` (N, K, K) how the teammates will move that team c_k over the horizon, or
    None when nobody is forecast. They are ``ErgodicController.plan``'s ``team_ck``,
    ``team_size`` and ``peers_forecast``.
    """

    ck: FloatArray
    size: FloatArray
    forecast: FloatArray | None


def fuse_team(
    own_ck: ArrayLike | None,
    heard_ck: ArrayLike | None = None,
    fresh: ArrayLike | None = None,
    own_row: ArrayLike | None = None,
    heard_delta: ArrayLike | None = None,
) -> TeamView:
    """Each agent's team c_k and teammate forecast from a table of what was heard.

    Axes: i = 0..N-1 the agents that plan, j = 0..M-1 the rows of the heard table (the
    last publication of each of M agents), (K, K) the basis. Agent i's own publication
    may sit in the table (row r_i): it is then swapped for the agent's current c_k, so
    fusion is O((N + M) K^2), never a sum over each agent's teammates.

        f_j   = 1 if row j is fresh (heard within the dropout time) else 0       (M,)
        s_i   = f_{r_i}: agent i's own row is fresh (0 when it has no row)      (N,)
        n_i   = 1 + sum_j f_j - s_i                                             (N,)
        c_i^T = (c_i + sum_j f_j h_j - s_i h_{r_i}) / n_i                       (N, K, K)
        o_i   = (sum_j f_j d_j - s_i d_{r_i}) / n_i                             (N, K, K)

    with h_j the heard c_k and d_j the heard agent's forecast change of its own c_k over
    the horizon (``ErgodicController.peer_forecast``); a row whose agent cannot be
    forecast (no position) carries d_j = 0: it is held at its c_k.

    own_ck (N, K, K): c_i, each agent's current c_k. None when every agent's own row is
        its current c_k (a team in memory hearing itself without delay, ``own_row`` then
        required and every own row fresh): c_i^T is then the plain mean of the fresh
        rows, sum_j f_j h_j / sum_j f_j, without the swap.
    heard_ck (M, K, K): h_j; None (or no fresh row): every agent is a team of one.
    fresh (M,) bool: f_j; None: every row is fresh.
    own_row (N,) int: r_i, or -1 where agent i has no row; None: no agent has a row
        (a rover's peer table leaves the rover itself out).
    heard_delta (M, K, K): d_j; None: no forecast (``forecast`` is None).
    """
    if heard_ck is None:  # nobody heard: a team of one each
        if own_ck is None:
            raise ValueError("fuse_team needs own_ck or a heard table")
        c = np.asarray(own_ck, dtype=np.float64)
        return TeamView(c, _ones(c.shape[0]), None)
    h = np.asarray(heard_ck, dtype=np.float64)  # h_j (M, K, K)
    f = None if fresh is None else np.asarray(fresh, dtype=np.bool_)  # f_j (M,); None: all 1
    n_fresh = h.shape[0] if f is None else int(f.sum())  # sum_j f_j

    weight = None if f is None else f.astype(np.float64)

    def fresh_sum(a: FloatArray) -> FloatArray:  # sum_j f_j a_j -> (K, K), one pass over the table
        if weight is None:
            return a.sum(axis=0)
        return (weight @ a.reshape(a.shape[0], -1)).reshape(a.shape[1:])

    own_part: Callable[[FloatArray], FloatArray] | None = None  # a -> s_i a_{r_i} (N, K, K)
    every = False  # s_i = 1 for every agent
    n_rows = 0  # N when the agents are given by their rows
    if own_row is not None and n_fresh > 0:
        r = np.asarray(own_row, dtype=np.intp)  # r_i (N,)
        has = r >= 0
        row = np.where(has, r, 0)
        s_i = has if f is None else has & f[row]  # s_i (N,) as booleans
        every, n_rows = bool(s_i.all()), int(r.shape[0])
        # Agent i at row i (a team's own table) needs no gather.
        row_is_agent = r.shape[0] == h.shape[0] and np.array_equal(r, np.arange(h.shape[0]))

        s_weight = s_i.astype(np.float64)[:, None, None]

        def own_part(a: FloatArray) -> FloatArray:
            mine = a if row_is_agent else a[row]
            return mine if every else s_weight * mine

    # per: n_i shaped to divide (N, K, K); a plain number when every agent's team is as
    # large, since dividing by a broadcast (N, 1, 1) array costs three times as much.
    per: float | FloatArray
    if own_ck is None:  # own rows are current: c_i^T = sum_j f_j h_j / sum_j f_j
        if own_part is None or not every or n_fresh == 0:
            raise ValueError("own_ck=None needs every agent's own row in the table, fresh")
        per = float(n_fresh)
        size = np.full(n_rows, per)  # n_i = sum_j f_j
        team = np.broadcast_to(fresh_sum(h) / per, (n_rows, *h.shape[1:]))
    else:
        c = np.asarray(own_ck, dtype=np.float64)  # c_i (N, K, K)
        if n_fresh == 0:  # nobody fresh: a team of one each
            return TeamView(c, _ones(c.shape[0]), None)
        if own_part is None:  # s_i = 0
            per = 1.0 + n_fresh
            size = np.full(c.shape[0], per)  # n_i = 1 + sum_j f_j
            team = (c + fresh_sum(h)) / per  # c_i^T = (c_i + sum_j f_j h_j) / n_i
        else:
            size = 1.0 + n_fresh - s_i.astype(np.float64)  # n_i = 1 + sum_j f_j - s_i
            per = float(n_fresh) if every else size[:, None, None]
            # c_i^T, in place: the tables are large in a simulator, and c_i - h_{r_i} is small
            team = np.subtract(c, own_part(h))
            team += fresh_sum(h)
            team *= 1.0 / per  # (a product costs far less than a division)
    if heard_delta is None:
        return TeamView(team, size, None)
    d = np.asarray(heard_delta, dtype=np.float64)  # d_j (M, K, K)
    if own_part is None:  # the same teammates for every agent
        o = fresh_sum(d) / per  # o_i
        # One agent (a rover's own fusion, at every tick) takes it as a view of one row;
        # broadcasting to (1, K, K) would cost more than the sum.
        return TeamView(team, size, o[None] if team.shape[0] == 1 else np.broadcast_to(o, team.shape))
    forecast = np.subtract(fresh_sum(d), own_part(d))  # o_i
    forecast *= 1.0 / per
    return TeamView(team, size, forecast)


def ergodic_metric(ck: ArrayLike, phik: ArrayLike, lam: ArrayLike) -> FloatArray:
    """E = sum_k Lambda_k (c_k - phi_k)^2 over the last two axes."""
    diff = np.asarray(ck) - np.asarray(phik)
    return np.add.reduce(np.asarray(lam) * diff * diff, axis=(-2, -1))  # np.sum's own reduction, called directly


def normalize_metric(value: float, running_max: float | None) -> tuple[float, float]:
    """(E / max E since the last target change, the new max). Pass None right after a change."""
    top = value if running_max is None else max(running_max, value)
    return (value / top if top > 0 else 0.0), top
