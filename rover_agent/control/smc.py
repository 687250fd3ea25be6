"""Spectral multiscale coverage (SMC): the classic feedback law, kept as a yardstick.

Mathew and Mezic's feedback law for first-order agents (2011) steers each agent j at top
speed down the gradient of the accumulated coverage deficit:

    S_k(t) = sum_j int_0^t F_k(x_j(s)) ds - N t phi_k     (the team's, or the agent's own)
    B_j    = sum_k Lambda_k S_k grad F_k(x_j(t))
    u_j    = -u_max B_j / |B_j|

No look-ahead and no forecast of teammates: every agent of a team follows the same S_k, so
agents that meet keep moving together (they herd), while a lone agent does well. The
benchmark reports it beside the receding-horizon law on the same cases (``E_smc``,
``simulate.run_coverage(law="smc")``); the rovers never run it.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .basis import Basis
from .ergodic import CoverageStats
from .step import team_sums

FloatArray = NDArray[np.float64]


def smc_velocity(
    basis: Basis,
    positions: ArrayLike,
    stats: CoverageStats,
    phik: ArrayLike,
    max_speed: float,
    *,
    share: bool = True,
    teams: NDArray[np.int64] | None = None,
) -> FloatArray:
    """The SMC command (N, 2) for N single-integrator agents with running sums ``stats``.

    ``share``: the agents form one team (or the teams of ``teams``, labels 0..T-1) and follow
    its S_k; otherwise each follows its own. An agent with B = 0 (the first instant, or a
    perfect match) stands still.
    """
    p = np.asarray(positions, dtype=np.float64)[:, :2]
    phi = np.asarray(phik, dtype=np.float64)
    S = stats.integral - stats.duration[:, None, None] * phi  # (N, K, K) each agent's own part
    if share:
        S = np.broadcast_to(S.sum(axis=0), S.shape) if teams is None else team_sums(teams, S)
    B = basis.weighted_gradient(p, basis.lam * S)  # (N, 2)
    norm = np.sqrt((B * B).sum(axis=-1, keepdims=True))
    return np.where(norm > 0, -max_speed * B / np.where(norm > 0, norm, 1.0), 0.0)
