"""Target distributions phi over the box and their basis coefficients phi_k.

Grids follow the wire convention: ``(H, W)`` row-major, row 0 at the field's NORTH edge,
column 0 at its WEST edge, each cell the constant density over its own rectangle.
Coefficient arrays are ``(K, K)`` indexed ``[k1 (east), k2 (north)]`` as in ``basis``.

Every distribution here is a probability density over the box (it integrates to 1), so
``phi_k[0, 0] == 1 / sqrt(L1 L2)`` always, and the mass of any density with coefficients
f_k is ``f_k[0, 0] * sqrt(L1 L2)``. That is what lets markers and drawings be combined
and renormalised without leaving coefficient space.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .basis import Basis

FloatArray = NDArray[np.float64]

DEFAULT_MAX_GRID = (1024, 1024)
# The paper's marker width: Sigma = diag(0.01, 0.01) in the box scaled to unit longest side.
MARKER_VARIANCE_UNIT = 0.01
DRAWING_NOISE = 1e-3  # undrawn cells get U[0, 0.001) when only one kind of stroke exists
DRAWING_BACKGROUND = 0.5  # undrawn cells when both kinds exist

MarkerKind = Literal["ee", "dd"]
Role = Literal["explorer", "dd_blocker"]


# ----------------------------------------------------------------------------- validation


def _as_grid(name: str, values: ArrayLike, max_shape: tuple[int, int]) -> FloatArray:
    """A finite 2-D float grid no larger than ``max_shape``; ValueError naming the problem."""
    arr = np.asarray(values)
    if arr.dtype == np.bool_:
        arr = arr.astype(np.float64)
    if arr.dtype.kind not in "iuf":
        raise ValueError(f"{name}: expected numbers, got dtype {arr.dtype}")
    if arr.ndim != 2:
        raise ValueError(f"{name}: expected a 2-D grid (height, width), got shape {arr.shape}")
    if arr.size == 0:
        raise ValueError(f"{name}: grid is empty (shape {arr.shape})")
    if arr.shape[0] > max_shape[0] or arr.shape[1] > max_shape[1]:
        raise ValueError(
            f"{name}: grid {arr.shape[0]}x{arr.shape[1]} exceeds the cap "
            f"{max_shape[0]}x{max_shape[1]} (height x width)"
        )
    arr = arr.astype(np.float64, copy=False)
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: grid contains NaN or infinite values")
    return arr


def validate_density(
    grid: ArrayLike, *, max_shape: tuple[int, int] = DEFAULT_MAX_GRID, name: str = "density grid"
) -> FloatArray:
    """A density grid as float64; rejects NaN/inf, negatives, wrong shape/dtype, empty, all-zero."""
    arr = _as_grid(name, grid, max_shape)
    if np.any(arr < 0):
        raise ValueError(f"{name}: grid contains negative values (min {arr.min():g})")
    if not np.any(arr > 0):
        raise ValueError(f"{name}: grid is all zero; a target needs some positive density")
    return arr


def _as_mask(name: str, values: ArrayLike, max_shape: tuple[int, int]) -> NDArray[np.bool_]:
    arr = _as_grid(name, values, max_shape)
    if not np.all((arr == 0) | (arr == 1)):
        raise ValueError(f"{name}: a stroke mask holds only 0 and 1")
    return arr.astype(np.bool_)


# ----------------------------------------------------------------------------- grids <-> phi_k


def _cell_integral_factors(n: int, K: int) -> FloatArray:
    """sinc(k / 2n): turns a cell-centre cosine sum into the exact integral over each cell.

    int over cell j of cos(k pi s / L) ds = (L / n) * cos(k pi (j + 1/2) / n) * sinc(k / 2n)
    """
    return np.sinc(np.arange(K) / (2.0 * n))


def grid_coefficients(
    grid: ArrayLike, basis: Basis, *, max_shape: tuple[int, int] = DEFAULT_MAX_GRID
) -> FloatArray:
    """phi_k of a density grid taken as piecewise constant over its cells, normalised to mass 1.

    A 2-D type-II DCT gives the cell-centre cosine sums; one sinc factor per axis makes them
    the exact integrals over each cell, so any H x W (including non-square) is handled alike.
    """
    g = validate_density(grid, max_shape=max_shape)
    H, W = g.shape
    K = basis.K
    # Flip rows so index 0 is the south edge (y = 0); axes become (north j, east i).
    sums = _cosine_sums(g[::-1, :], K)
    fx = _cell_integral_factors(W, K)
    fy = _cell_integral_factors(H, K)
    # density = g / (sum(g) * cell area); integral = cell area * sum(...) -> cell areas cancel.
    return sums * fx[:, None] * fy[None, :] * basis.inv_h / g.sum()


def _cosine_sums(south_up: FloatArray, K: int) -> FloatArray:
    """sum_{j,i} g[j, i] cos(k1 pi (i + 1/2) / W) cos(k2 pi (j + 1/2) / H) -> (K, K) [k1 east, k2 north].

    The first K outputs of a 2-D type-II DCT (scipy's unnormalised DCT-II over both axes,
    divided by 4), as two matrix products with the K cosine rows of each axis: for the K
    modes a basis keeps this is O(K H W) and, reducing the north axis first, faster than an
    FFT-based DCT of the whole grid (0.4 ms against 0.9 ms for 450 x 225 at K = 10). It also
    keeps scipy, 23 MB resident, out of the daemon. Works for grids coarser than K cells.
    """
    H, W = south_up.shape
    k = np.arange(K)[:, None]
    cx = np.cos(np.pi * k * (np.arange(W)[None, :] + 0.5) / W)  # (K, W)
    cy = np.cos(np.pi * k * (np.arange(H)[None, :] + 0.5) / H)  # (K, H)
    return cx @ (cy @ south_up).T


def reconstruct(coefficients: ArrayLike, basis: Basis, width: int, height: int) -> FloatArray:
    """sum_k c_k F_k at the cell centres of a height x width grid (row 0 north)."""
    c = np.asarray(coefficients, dtype=np.float64)
    if c.shape != basis.shape:
        raise ValueError(f"coefficients: expected shape {basis.shape}, got {c.shape}")
    if not (1 <= int(width) <= 4096 and 1 <= int(height) <= 4096):
        raise ValueError(f"reconstruction size must be within 1..4096, got {width}x{height}")
    L1, L2 = basis.lengths
    xs = (np.arange(width) + 0.5) * L1 / width
    ys = L2 - (np.arange(height) + 0.5) * L2 / height  # row 0 is north
    cx = np.cos(xs[:, None] * basis.omega[0])  # (W, K)
    cy = np.cos(ys[:, None] * basis.omega[1])  # (H, K)
    return cy @ (c * basis.inv_h).T @ cx.T


def uniform_coefficients(basis: Basis) -> FloatArray:
    """phi_k of the uniform density 1 / (L1 L2): only the constant mode is non-zero."""
    phi = np.zeros(basis.shape)
    phi[0, 0] = 1.0 / np.sqrt(basis.area)
    return phi


def mass(coefficients: FloatArray, basis: Basis) -> float:
    """Integral over the box of the function with these coefficients."""
    return float(coefficients[0, 0] * np.sqrt(basis.area))


def normalized(coefficients: FloatArray, basis: Basis) -> FloatArray:
    m = mass(coefficients, basis)
    if not m > 0:
        raise ValueError("target has no positive mass")
    return coefficients / m


# ----------------------------------------------------------------------------- drawings


def drawing_density(
    attract: ArrayLike | None,
    repel: ArrayLike | None,
    *,
    seed: int = 0,
    smooth_cells: float = 0.0,
    max_shape: tuple[int, int] = DEFAULT_MAX_GRID,
) -> FloatArray:
    """An operator drawing (attract/repel stroke masks) -> a density grid summing to 1.

    attract cells 1, repel cells 0 (repel wins where both were drawn: avoiding is the safe
    reading); undrawn cells U[0, 0.001) if only one kind of stroke exists, 0.5 if both do;
    nothing drawn at all is uniform. The noise is drawn from ``seed`` so every rover that
    converts the same drawing gets the same target.
    """
    if attract is None and repel is None:
        raise ValueError("drawing: needs an attract or a repel mask")
    a = _as_mask("attract mask", attract, max_shape) if attract is not None else None
    r = _as_mask("repel mask", repel, max_shape) if repel is not None else None
    if a is not None and r is not None and a.shape != r.shape:
        raise ValueError(f"drawing: attract mask {a.shape} and repel mask {r.shape} differ in shape")
    shape = (a if a is not None else r).shape  # type: ignore[union-attr]
    a = a if a is not None else np.zeros(shape, dtype=np.bool_)
    r = r if r is not None else np.zeros(shape, dtype=np.bool_)
    if not smooth_cells >= 0 or not np.isfinite(smooth_cells):
        raise ValueError(f"drawing: smoothing must be a finite non-negative width, got {smooth_cells}")

    has_a, has_r = bool(a.any()), bool(r.any())
    if not has_a and not has_r:
        grid = np.ones(shape)
    else:
        if has_a and has_r:
            grid = np.full(shape, DRAWING_BACKGROUND)
        else:
            grid = np.random.default_rng(seed).uniform(0.0, DRAWING_NOISE, size=shape)
        grid[a] = 1.0
        grid[r] = 0.0
        if smooth_cells > 0:
            # Only the scenario simulator smooths drawings; a daemon never loads scipy for it.
            from scipy.ndimage import gaussian_filter

            grid = gaussian_filter(grid, sigma=smooth_cells, mode="nearest")
    total = grid.sum()
    if not total > 0:
        raise ValueError("drawing: repel strokes cover the whole field; nothing is left to explore")
    return grid / total


# ----------------------------------------------------------------------------- markers


@dataclass(frozen=True)
class Marker:
    """An easter egg (attract) or disabling device (repel) at a box point, with a weight > 0."""

    kind: MarkerKind
    x: float
    y: float
    weight: float = 1.0

    def __post_init__(self) -> None:
        if self.kind not in ("ee", "dd"):
            raise ValueError(f"marker kind must be 'ee' or 'dd', got {self.kind!r}")
        if not (np.isfinite(self.x) and np.isfinite(self.y)):
            raise ValueError("marker position must be finite")
        if not (np.isfinite(self.weight) and self.weight > 0):
            raise ValueError(f"marker weight must be a positive number, got {self.weight}")


@functools.cache
def _gauss_legendre() -> tuple[FloatArray, FloatArray]:
    """256 Gauss-Legendre nodes and weights on [-1, 1], made at the first marker: numpy's
    polynomial package is not loaded by a daemon that never sees one."""
    from numpy.polynomial.legendre import leggauss

    nodes, weights = leggauss(256)
    return nodes, weights


def gaussian_coefficients(centres: ArrayLike, basis: Basis) -> FloatArray:
    """Coefficients of exp(-|x - c|^2 / (2 sigma^2)) truncated to the box, per centre -> (M, K, K).

    sigma^2 = 0.01 * max(L)^2 (the paper's Sigma in the box scaled to unit longest side). The
    Gaussian is separable, so each coefficient is a product of two 1-D integrals, done by
    256-point Gauss-Legendre quadrature (exact to rounding for a function this smooth).
    """
    c = np.atleast_2d(np.asarray(centres, dtype=np.float64))
    sigma2 = MARKER_VARIANCE_UNIT * max(basis.lengths) ** 2
    axes = []
    nodes, weights = _gauss_legendre()
    for i, L in enumerate(basis.lengths):
        s = 0.5 * L * (nodes + 1.0)  # nodes on [0, L]
        w = 0.5 * L * weights
        g = np.exp(-((s[None, :] - c[:, i, None]) ** 2) / (2.0 * sigma2))  # (M, n)
        axes.append((g * w) @ np.cos(s[:, None] * basis.omega[i]))  # (M, K)
    return axes[0][:, :, None] * axes[1][:, None, :] * basis.inv_h


def role_view(markers: Sequence[Marker], role: Role) -> list[Marker]:
    """The markers as one role sees them: a DD-blocker is drawn to every DD."""
    if role == "explorer":
        return list(markers)
    if role == "dd_blocker":
        return [Marker("ee", m.x, m.y, m.weight) if m.kind == "dd" else m for m in markers]
    raise ValueError(f"unknown role {role!r}")


def _ee_mixture(markers: Sequence[Marker], basis: Basis) -> FloatArray:
    """sum_i a_i G_i with sum a_i = 1, normalised to mass 1 (the paper's EE term)."""
    w = np.array([m.weight for m in markers])
    g = gaussian_coefficients([[m.x, m.y] for m in markers], basis)
    return normalized(np.einsum("m,mij->ij", w / w.sum(), g), basis)


def point_values(coefficients: ArrayLike, basis: Basis, points: ArrayLike) -> FloatArray:
    """sum_k c_k F_k at points (M, 2) -> (M,)."""
    return np.einsum("ij,mij->m", np.asarray(coefficients, dtype=np.float64), basis.values(points))


def compose(
    basis: Basis,
    drawing: FloatArray | None = None,
    markers: Sequence[Marker] = (),
    *,
    role: Role = "explorer",
    marker_share: float = 0.5,
) -> FloatArray:
    """The active phi_k a rover of ``role`` steers by, from a drawing and markers.

    - base: the drawing (mass 1), or uniform exploration when there is none;
    - easter eggs: the paper's sum of Gaussians sum_i a_i G_i (weights rescaled to sum 1),
      mixed in with mass share ``marker_share`` -- or the whole target when nothing is drawn;
    - disabling devices carve a Gaussian hole into whatever the rest is:
          phi <- phi - sum_j b_j phi(x_j) G_j,   b_j = min(weight_j, 1),
      so the target vanishes at a DD (b = 1) and is unchanged far from it. With no drawing and
      no EE this is exactly the paper's DD term (1 - G_j) / eta; unlike that term a DD also
      empties an attract stroke it falls into. Where the rest falls off faster than the hole,
      phi dips below zero: agents then avoid the spot all the more.

    Every step is linear in the coefficients, so nothing leaves coefficient space.
    """
    if not 0.0 < marker_share < 1.0:
        raise ValueError(f"marker_share must lie in (0, 1), got {marker_share}")
    base: FloatArray | None = None
    if drawing is not None:
        d = np.asarray(drawing, dtype=np.float64)
        if d.shape != basis.shape or not np.all(np.isfinite(d)):
            raise ValueError(f"drawing coefficients must be finite with shape {basis.shape}")
        base = normalized(d, basis)
    view = role_view(markers, role)
    ees = [m for m in view if m.kind == "ee"]
    dds = [m for m in view if m.kind == "dd"]
    if ees:
        ee = _ee_mixture(ees, basis)
        base = ee if base is None else (1.0 - marker_share) * base + marker_share * ee
    if base is None:
        base = uniform_coefficients(basis)
    if dds:
        centres = np.array([[m.x, m.y] for m in dds])
        depth = np.minimum([m.weight for m in dds], 1.0) * np.maximum(point_values(base, basis, centres), 0.0)
        base = base - np.einsum("m,mij->ij", depth, gaussian_coefficients(centres, basis))
    return normalized(base, basis)
