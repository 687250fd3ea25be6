"""Cosine basis of the box ``[0, L1] x [0, L2]`` and the ergodic metric's weights.

    F_k(x) = (1 / h_k) * cos(k1 pi x1 / L1) * cos(k2 pi x2 / L2),   k in {0..K-1}^2
    h_k^2  = integral over the box of the two cosines squared
           = (L1 if k1 == 0 else L1 / 2) * (L2 if k2 == 0 else L2 / 2)
    Lambda_k = (1 + |kappa_k|^2) ** (-3/2),   kappa_k,i = k_i * max(L) / L_i

Axes: a coefficient array is ``(..., K, K)`` with axis ``-2`` the east index k1 and axis ``-1``
the north index k2; a point array is ``(..., 2)`` (east, north) in the box's units (metres).

``kappa`` is the wavenumber in half-periods per unit length of the box scaled so its longest
side is 1. On a square box it equals the index k, as in the paper; on a long thin field it
weighs a mode by the spatial frequency it really has, not by its index.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..vocabulary import MAX_K

FloatArray = NDArray[np.float64]

DEFAULT_K = 10  # a bare Basis: the paper's choice, kept by its scenarios and the bench's cases
ROVER_K = MAX_K
"""Modes per axis a rover (and a scenario that names none) uses: the finest basis a STATE carries.

The coverage suite (``rover-agent bench --coverage-suite``, TV 8x8 of visits against the
drawing, 1,800 s, median of three starts) measured 16 modes against 10: five rovers' TV fell
on every shape, by a third to a half (a drawn L 0.040 -> 0.022, a tablet grid 0.110 -> 0.048,
the whole field 0.056 -> 0.028), 25 rovers' on six of seven against the 12 their lattice
needs, and a lone rover's on five of seven (two rose by 0.012). The finest half-period the law
sees, L/(K - 1), is 10 m on a 150 m field at K = 16, which a drawing's detail and a 4 % wall
strip need; at K = 10 it is 17 m, which blurs both.
At 16 modes ``modes_for_team`` is met up to 63 rovers. A lower K saves traffic (a STATE of
about 380 bytes at 10, 690 at 16) and the batched simulator's time, never a rover's tick.
"""
_SIGNS = np.array([1.0, -1.0])[:, None, None]
# Three-point Gauss-Legendre rule on [0, 1], and the phase change up to which it stands in
# for the closed-form segment integral (``Basis.segment_integrals``).
_GAUSS_S = 0.5 + 0.5 * np.array([-np.sqrt(0.6), 0.0, np.sqrt(0.6)])
_GAUSS_W = np.array([5.0, 8.0, 5.0]) / 18.0
_GAUSS_PHASE = 0.1
# Up to this many table entries ``Basis.rollout_terms`` evaluates every multiple directly (a
# rover's own tick); above it the recurrence's few calls over large slabs are faster.
_DIRECT_TERMS = 4096


def modes_for_team(n_agents: int, *, least: int = 2, most: int | None = MAX_K) -> int:
    """The fewest modes per axis K a team of ``n_agents`` needs so that no arrangement of it hides from the metric.

    M points per axis at the cell centres (j + 1/2) L / M of a square lattice are invisible to
    the modes k = 1 .. 2M - 1 of that axis, for their cosines sum to zero there:
        sum_{j<M} cos(k pi (j + 1/2) / M) = 0,   0 < k < 2M
    so M^2 <= N agents each circling its own lattice point leave every c_k but k = (0, 0)
    with k1, k2 <= K - 1 < 2M at the value of a uniform target, while their visits pile up
    on the lattice. The metric first sees such a lattice at k = 2M; its weight there is small, so
    the team needs one mode more than that, at the least ``least`` and at the most ``most`` (16
    by default: what a STATE message carries; None: what the team needs, however many):
        M = floor(sqrt(N)),   K = clip(2 M + 2, least, most)
    Ten modes serve teams of up to 24 agents; 25 to 35 need 12, 36 to 48 need 14, 49 to 63 need
    16. Rovers use ``ROVER_K`` = 16, which meets this up to 63 (``largest_team``); a rover run
    with fewer says so in its status when the team it hears needs more.
    """
    if n_agents < 1:
        raise ValueError(f"a team has at least one agent, got {n_agents}")
    if not 1 <= least <= (most if most is not None else least):
        raise ValueError(f"modes: need 1 <= least <= most, got least={least}, most={most}")
    needed = max(2 * math.isqrt(int(n_agents)) + 2, least)
    return int(needed if most is None else min(needed, most))


def largest_team(K: int) -> int:
    """The most agents K modes per axis serve (``modes_for_team`` inverted), 0 if none.

    2 floor(sqrt(N)) + 2 <= K holds while floor(sqrt(N)) <= K // 2 - 1, so up to
    N = (K // 2)^2 - 1: 24 agents at K = 10, 63 at 16. A larger team must be split into teams
    of at most that many, each averaging its own c_k.
    """
    if K < 1:
        raise ValueError(f"K must be at least 1, got {K}")
    return max((K // 2) ** 2 - 1, 0)


@dataclass(frozen=True, eq=False)
class Basis:
    """The first K x K cosine modes of a box with side lengths ``lengths`` = (L1, L2)."""

    lengths: tuple[float, float]
    K: int = DEFAULT_K
    # Derived tables; computed once in __post_init__ because every tick reads them.
    omega: FloatArray = field(init=False, repr=False)  # (2, K): k pi / L_i per axis
    inv_h: FloatArray = field(init=False, repr=False)  # (K, K): 1 / h_k
    lam: FloatArray = field(init=False, repr=False)  # (K, K): Lambda_k
    _omega_axes: FloatArray = field(init=False, repr=False)  # (1, 2, K, 1): omega laid out for small tables
    # -omega of each axis shaped to scale the rows (east) or columns (north) of a weight table,
    # in float32 and float64, for ``gradient_sums``.
    _neg_omega_scales: dict[type, tuple[NDArray[Any], NDArray[Any]]] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        L = np.asarray(self.lengths, dtype=np.float64)
        if L.shape != (2,) or not np.all(np.isfinite(L)) or np.any(L <= 0):
            raise ValueError(f"basis lengths must be two positive finite numbers, got {self.lengths}")
        if not isinstance(self.K, (int, np.integer)) or not 1 <= int(self.K) <= 64:
            raise ValueError(f"basis K must be an integer in [1, 64], got {self.K!r}")
        K = int(self.K)
        k = np.arange(K, dtype=np.float64)
        omega = k[None, :] * np.pi / L[:, None]
        half = np.where(k == 0, 1.0, 0.5)  # integral of cos^2 over one side, per unit length
        h2 = (L[0] * half)[:, None] * (L[1] * half)[None, :]
        kappa1 = k[:, None] * L.max() / L[0]
        kappa2 = k[None, :] * L.max() / L[1]
        lam = (1.0 + kappa1**2 + kappa2**2) ** -1.5
        for name, value in (("omega", omega), ("inv_h", 1.0 / np.sqrt(h2)), ("lam", lam),
                            ("_omega_axes", np.ascontiguousarray(omega[None, :, :, None])),
                            ):
            value.setflags(write=False)
            object.__setattr__(self, name, value)
        scales = {t: ((-omega[0]).astype(t)[:, None], (-omega[1]).astype(t)) for t in (np.float32, np.float64)}
        object.__setattr__(self, "_neg_omega_scales", scales)

    @property
    def shape(self) -> tuple[int, int]:
        return (int(self.K), int(self.K))

    @property
    def area(self) -> float:
        return float(self.lengths[0] * self.lengths[1])

    def axis_terms(self, x: ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """cos and sin of k pi x_i / L_i per axis: four (..., K) arrays cx, cy, sx, sy."""
        xa = np.asarray(x, dtype=np.float64)
        a1 = xa[..., 0, None] * self.omega[0]
        a2 = xa[..., 1, None] * self.omega[1]
        return np.cos(a1), np.cos(a2), np.sin(a1), np.sin(a2)

    def values(self, x: ArrayLike) -> FloatArray:
        """F_k at points (..., 2) -> (..., K, K)."""
        cx, cy, _, _ = self.axis_terms(x)
        return cx[..., :, None] * cy[..., None, :] * self.inv_h

    def gradients(self, x: ArrayLike) -> FloatArray:
        """dF_k/dx at points (..., 2) -> (..., K, K, 2), including the 1/L_i chain factor."""
        cx, cy, sx, sy = self.axis_terms(x)
        d1 = (-self.omega[0] * sx)[..., :, None] * cy[..., None, :]
        d2 = cx[..., :, None] * (-self.omega[1] * sy)[..., None, :]
        return np.stack([d1, d2], axis=-1) * self.inv_h[..., None]

    def weighted_gradient(self, x: ArrayLike, weights: ArrayLike) -> FloatArray:
        """sum_k w_k dF_k/dx at points (..., 2) -> (..., 2), never forming the (..., K, K, 2) array.

        ``weights`` is (K, K) or broadcastable to (..., K, K) with the points' leading axes
        (e.g. one weight table per agent for points of shape (agents, horizon, 2)).
        """
        cx, cy, sx, sy = self.axis_terms(x)
        w = np.asarray(weights, dtype=np.float64) * self.inv_h
        dx = -self.omega[0] * sx
        dy = -self.omega[1] * sy
        # (..., K) @ (..., K, K) -> (..., K); then a dot with the other axis' terms.
        g1 = np.sum(np.matmul(dx[..., None, :], w)[..., 0, :] * cy, axis=-1)
        g2 = np.sum(np.matmul(cx[..., None, :], w)[..., 0, :] * dy, axis=-1)
        return np.stack([g1, g2], axis=-1)

    def rollout_terms(
        self, points: ArrayLike, dtype: type = np.float32, with_sin: bool = True
    ) -> tuple[NDArray[Any], NDArray[Any] | None]:
        """cos and sin of omega_{i,k} x_i at N x M points (N, M, 2) -> two (K, N, 2, M) arrays.

        The multiples k = 0..K-1 of each phase come from the three-term recurrence
        cos((k+1)t) = 2 cos t cos(kt) - cos((k-1)t) (the same for sin), so the trigonometry is
        done once per point and axis instead of K times. The recurrence runs in ``dtype``: in
        single precision its error stays below ~4e-6 for K = 10, which a prediction along a
        rollout tolerates, and far below the float64 rounding in double precision. The mode
        index leads so each step of the recurrence writes one contiguous slab;
        ``visit_sums`` and ``gradient_sums`` read the tables through transposed views.
        ``with_sin=False`` returns None for the sines (a sum of F_k needs only cosines).
        """
        x = np.asarray(points, dtype=np.float64).transpose(0, 2, 1)  # (N, 2, M)
        K = int(self.K)
        if K == 1 or K * x.size <= _DIRECT_TERMS:  # a few agents: K evaluations beat the recurrence's many steps
            # Stored agent-first (N, 2, K, M) and returned as mode-first views: a rover's tiny
            # matrices are then contiguous for the products that read them.
            phase: NDArray[Any] = (self._omega_axes * x[:, :, None, :]).astype(dtype, copy=False)
            return np.cos(phase).transpose(2, 0, 1, 3), (np.sin(phase).transpose(2, 0, 1, 3) if with_sin else None)
        # (N, 2, M): the first mode's phase, any angle, rounded to ``dtype`` as it is written into
        # an array laid out in that order (the points' east/north axis is innermost), so the
        # trigonometry below reads it in order; one pass, no float64 temporary.
        theta: NDArray[Any] = np.empty(x.shape, dtype)
        np.multiply(x, self.omega[:, 1:2], out=theta, casting="same_kind")
        # cos and sin follow the same recurrence with the same factor 2 cos t: one table
        # (K, cos|sin, N, 2, M) runs both in each step's two calls.
        table: NDArray[Any] = np.empty((K, 2 if with_sin else 1, *theta.shape), dtype)
        table[0, 0] = 1.0
        np.cos(theta, out=table[1, 0])
        if with_sin:
            table[0, 1] = 0.0
            np.sin(theta, out=table[1, 1])
        # Each mode's slab as one flat row, and the factor 2 cos t laid out as a whole row
        # (repeated for the sines): every call of the recurrence then has operands of one
        # shape, numpy's plainest loop, where broadcasting the factor over the cos|sin axis
        # took its general one, about twice the cost on a rover's tables. The same products
        # and differences, element for element.
        rows = list(table.reshape(K, -1))
        two = table[1, 0] + table[1, 0]
        two_row = np.concatenate([two.ravel()] * 2) if with_sin else two.ravel()
        for k in range(2, K):
            np.multiply(two_row, rows[k - 1], out=rows[k])
            np.subtract(rows[k], rows[k - 2], out=rows[k])
        return table[:, 0], (table[:, 1] if with_sin else None)

    def visit_sums(self, cos: NDArray[Any], weights: ArrayLike | None = None) -> NDArray[Any]:
        """sum_m w_m F_k(x_m) from ``rollout_terms``' cosines (K, N, 2, M) -> (N, K, K), float64.

        ``weights`` (M,) per point, None: all 1. One small matrix product per agent, in the
        table's precision.
        """
        cx = cos[:, :, 0].transpose(1, 0, 2)  # (N, K, M), a view
        if weights is not None:
            cx = cx * np.asarray(weights, dtype=cos.dtype)
        return np.matmul(cx, cos[:, :, 1].transpose(1, 2, 0)) * self.inv_h

    def gradient_sums(self, cos: NDArray[Any], sin: NDArray[Any], weights: ArrayLike) -> FloatArray:
        """sum_k w_k d/dx_i [cos(omega_1 x_1) cos(omega_2 x_2)]_k at the tables' points -> (N, M, 2).

        ``weights`` (N, K, K) per agent (1/h_k folded in by the caller, as in
        ``weighted_gradient``, which is the same sum at arbitrary points in float64); the
        arithmetic runs in the tables' precision, the result is float64. d/dx cos(omega x) =
        -omega sin(omega x): the -omega of the differentiated axis is folded into the weights
        (rows for east, columns for north), so the large table is multiplied only once.
        """
        w = np.asarray(weights, dtype=cos.dtype)
        rows, cols = self._neg_omega_scales[cos.dtype.type]  # -omega_1 (K, 1), -omega_2 (K,)
        along = np.empty_like(sin)  # (K, N, 2, M): sum over the other axis' modes
        view = along.transpose(1, 2, 0, 3)  # (N, 2, K, M)
        tables = cos.transpose(1, 2, 0, 3)  # (N, 2, K, M)
        np.matmul(w * rows, tables[:, 1], out=view[:, 0])
        np.matmul((w * cols).transpose(0, 2, 1), tables[:, 0], out=view[:, 1])
        along *= sin
        return along.sum(axis=0).astype(np.float64).transpose(0, 2, 1)  # (N, M, 2), a view

    def segment_integrals(
        self, a: ArrayLike, b: ArrayLike, duration: ArrayLike, dtype: type = np.float64
    ) -> FloatArray:
        """Integral of F_k over a straight move from a to b lasting ``duration``, exact to rounding.

        a, b: (..., 2) points; duration: (...) seconds (or broadcastable) -> (..., K, K).

        A control tick's move is short: for a batch of segments in none of which a mode's
        phase changes by more than ``_GAUSS_PHASE``, three-point Gauss-Legendre quadrature
        along the segment is used. Its error is at most 5e-7 * beta^6 of a mode's amplitude
        (beta the phase change, the sixth derivative of cos * cos bounded by beta^6), below
        5e-13 at the bound, and it costs three evaluations of the separable F_k per segment
        (``rollout_terms`` in float64) instead of K^2 cosines and sines.

        Longer moves take the closed form. With alpha_i = omega_i a_i and beta_i = omega_i
        (b_i - a_i), the product of cosines is a sum of two cosines whose phase is linear in
        time, each integrating exactly:
            int_0^1 cos(p + q s) ds = cos(p + q/2) * sinc(q / 2)
        ``dtype=np.float32`` does that path's trigonometry in single precision (error ~1e-6
        of the largest coefficient); the result and the sums it feeds stay float64.
        """
        aa = np.asarray(a, dtype=np.float64)
        ba = np.asarray(b, dtype=np.float64)
        step = ba - aa
        if step.size and np.maximum.reduce(np.abs(step) @ self.omega[:, -1], axis=None) <= _GAUSS_PHASE:
            # (the largest mode's phase change over each segment; NaN fails the test too)
            # Nodes (3, P, 2), node-major: the table (K, 3, 2, P) then has the P segments as its
            # innermost axis, and the sum over the three nodes per segment, a (K, 3) @ (3, K)
            # product each, reads it in place (numpy's own loop: no copy, no call per segment).
            start = (aa if aa.shape == step.shape else np.broadcast_to(aa, step.shape)).reshape(-1, 2)
            nodes = start + step.reshape(-1, 2) * _GAUSS_S[:, None, None]
            cos, _ = self.rollout_terms(nodes, np.float64, with_sin=False)  # (K, node, axis, P)
            east = (cos[:, :, 0] * _GAUSS_W[:, None]).transpose(2, 0, 1)  # w_m cos(omega_1 x_1) (P, K, 3)
            north = cos[:, :, 1].transpose(2, 1, 0)  # cos(omega_2 x_2) (P, 3, K)
            mean = np.matmul(east, north).reshape(*step.shape[:-1], *self.shape)
            return mean * (self.inv_h * np.asarray(duration, dtype=np.float64)[..., None, None])
        half = 0.5 * (ba - aa)[..., None] * self.omega  # (..., axis, K): beta / 2
        mid = aa[..., None] * self.omega + half  # alpha + beta / 2
        # (..., 2, K, K): the sum (row 0) and difference (row 1) of the two axes' phases.
        p: FloatArray = (mid[..., 0, None, :, None] + _SIGNS * mid[..., 1, None, None, :]).astype(dtype, copy=False)
        q: FloatArray = (half[..., 0, None, :, None] + _SIGNS * half[..., 1, None, None, :]).astype(dtype, copy=False)
        sinc = np.divide(np.sin(q), q, out=np.ones_like(q), where=q != 0.0)
        mean = 0.5 * (np.cos(p) * sinc).sum(axis=-3, dtype=np.float64)
        dur = np.asarray(duration, dtype=np.float64)[..., None, None]
        return mean * dur * self.inv_h
