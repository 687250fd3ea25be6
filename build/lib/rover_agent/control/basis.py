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

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

DEFAULT_K = 10
_SIGNS = np.array([1.0, -1.0])[:, None, None]


@dataclass(frozen=True, eq=False)
class Basis:
    """The first K x K cosine modes of a box with side lengths ``lengths`` = (L1, L2)."""

    lengths: tuple[float, float]
    K: int = DEFAULT_K
    # Derived tables; computed once in __post_init__ because every tick reads them.
    omega: FloatArray = field(init=False, repr=False)  # (2, K): k pi / L_i per axis
    inv_h: FloatArray = field(init=False, repr=False)  # (K, K): 1 / h_k
    lam: FloatArray = field(init=False, repr=False)  # (K, K): Lambda_k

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
        for name, value in (("omega", omega), ("inv_h", 1.0 / np.sqrt(h2)), ("lam", lam)):
            value.setflags(write=False)
            object.__setattr__(self, name, value)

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

    def segment_integrals(
        self, a: ArrayLike, b: ArrayLike, duration: ArrayLike, dtype: type = np.float64
    ) -> FloatArray:
        """Exact integral of F_k over a straight move from a to b lasting ``duration``.

        a, b: (..., 2) points; duration: (...) seconds (or broadcastable) -> (..., K, K).
        ``dtype=np.float32`` does the trigonometry in single precision (about ten times
        faster, error ~1e-6 of the largest coefficient) for simulations of thousands of agents; the result and
        the sums it feeds stay float64.
        With alpha_i = omega_i a_i and beta_i = omega_i (b_i - a_i), the product of cosines is
        a sum of two cosines whose phase is linear in time, each integrating in closed form:
            int_0^1 cos(p + q s) ds = cos(p + q/2) * sinc(q / 2)
        """
        aa = np.asarray(a, dtype=np.float64)
        ba = np.asarray(b, dtype=np.float64)
        half = 0.5 * (ba - aa)[..., None] * self.omega  # (..., axis, K): beta / 2
        mid = aa[..., None] * self.omega + half  # alpha + beta / 2
        # (..., 2, K, K): the sum (row 0) and difference (row 1) of the two axes' phases.
        p: FloatArray = (mid[..., 0, None, :, None] + _SIGNS * mid[..., 1, None, None, :]).astype(dtype, copy=False)
        q: FloatArray = (half[..., 0, None, :, None] + _SIGNS * half[..., 1, None, None, :]).astype(dtype, copy=False)
        sinc = np.divide(np.sin(q), q, out=np.ones_like(q), where=q != 0.0)
        mean = 0.5 * (np.cos(p) * sinc).sum(axis=-3, dtype=np.float64)
        dur = np.asarray(duration, dtype=np.float64)[..., None, None]
        return mean * dur * self.inv_h
