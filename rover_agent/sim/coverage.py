"""How well a run's visits match the target: total variation on a coarse grid of the field.

The ergodic metric weighs coarse modes more than fine ones and cannot be compared across
fields or targets; the figure an operator can read is the total variation distance

    TV = 1/2 sum_cells |visits_cell - mass_cell|,

the share of agent-time that would have to move to another cell for the visits to match the
drawing exactly, on a b x b grid of the field (8 x 8 and 16 x 16). Visits are the positions
sampled at 1 Hz (NaN, a disabled agent, is not a visit); a target cell of the raster that
straddles two coarse cells gives each its overlapping share of the cell's mass.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

TV_GRIDS = (8, 16)


def _overlap(cells: int, bins: int) -> FloatArray:
    """(bins, cells): the share of each of ``cells`` equal cells lying in each of ``bins`` bins."""
    edges_c = np.linspace(0.0, 1.0, cells + 1)
    edges_b = np.linspace(0.0, 1.0, bins + 1)
    lo = np.maximum(edges_b[:-1, None], edges_c[None, :-1])
    hi = np.minimum(edges_b[1:, None], edges_c[None, 1:])
    return np.maximum(hi - lo, 0.0) * cells


def target_mass(grid: ArrayLike, bins: int) -> FloatArray:
    """The target raster (H, W), row 0 north, as mass per coarse cell (bins, bins) [east, north]."""
    g = np.asarray(grid, dtype=np.float64)
    east_north = g[::-1].T  # (W, H): column index east, row index north
    m = _overlap(east_north.shape[0], bins) @ east_north @ _overlap(east_north.shape[1], bins).T
    return m / m.sum()


def visit_histogram(positions: ArrayLike, field_m: ArrayLike, bins: int) -> FloatArray:
    """Share of the samples (..., 2) east/north metres in each coarse cell (bins, bins) [east, north]."""
    p = np.asarray(positions, dtype=np.float64).reshape(-1, 2)
    p = p[np.all(np.isfinite(p), axis=1)]
    L1, L2 = (float(v) for v in np.asarray(field_m, dtype=np.float64))
    if p.shape[0] == 0:
        return np.zeros((bins, bins))
    # A sample exactly on the far wall belongs to the last cell, as histogram2d puts it.
    h, _, _ = np.histogram2d(p[:, 0], p[:, 1], bins=bins, range=[[0.0, L1], [0.0, L2]])
    return h / max(h.sum(), 1.0)


def total_variation(positions: ArrayLike, grid: ArrayLike, field_m: ArrayLike, bins: int) -> float:
    """TV between the visits ``positions`` (..., 2) and the target raster ``grid`` on bins x bins."""
    return float(0.5 * np.abs(visit_histogram(positions, field_m, bins) - target_mass(grid, bins)).sum())


def tv_figures(positions: ArrayLike, grid: ArrayLike, field_m: ArrayLike) -> dict[str, float]:
    """{"8x8": TV, "16x16": TV}: what ``metrics.json`` reports per run."""
    return {f"{b}x{b}": total_variation(positions, grid, field_m, b) for b in TV_GRIDS}


def _strip_share(cells: int, length: float, width_m: float) -> FloatArray:
    """(cells,): the share of each of ``cells`` equal cells along a side within ``width_m`` of its ends."""
    edges = np.linspace(0.0, length, cells + 1)
    w = min(width_m, length / 2)
    near = np.clip(w - edges[:-1], 0.0, edges[1:] - edges[:-1]) + np.clip(edges[1:] - (length - w), 0.0, edges[1:] - edges[:-1])
    return np.minimum(near / (length / cells), 1.0)


def wall_strip_mass(grid: ArrayLike, field_m: ArrayLike, width_m: float) -> float:
    """Target mass within ``width_m`` of any wall (uniform density inside each raster cell)."""
    g = np.asarray(grid, dtype=np.float64)
    H, W = g.shape
    L1, L2 = (float(v) for v in np.asarray(field_m, dtype=np.float64))
    fx = _strip_share(W, L1, width_m)[None, :]
    fy = _strip_share(H, L2, width_m)[:, None]  # symmetric: row order does not matter
    return float((g * (fx + fy - fx * fy)).sum() / g.sum())


def wall_strip_time(positions: ArrayLike, field_m: ArrayLike, width_m: float) -> float:
    """Share of the samples (..., 2) within ``width_m`` of any wall."""
    p = np.asarray(positions, dtype=np.float64).reshape(-1, 2)
    p = p[np.all(np.isfinite(p), axis=1)]
    L = np.asarray(field_m, dtype=np.float64)
    if p.shape[0] == 0:
        return 0.0
    return float(np.mean(np.min(np.minimum(p, L - p), axis=1) < width_m))


def edge_ring(bins: int) -> NDArray[np.bool_]:
    """(bins, bins): the cells of a bins x bins grid that touch a wall."""
    ring = np.zeros((bins, bins), dtype=bool)
    ring[[0, -1], :] = True
    ring[:, [0, -1]] = True
    return ring


def wall_cells_share(positions: ArrayLike, grid: ArrayLike, field_m: ArrayLike, bins: int = 8) -> tuple[float, float]:
    """(share of the visits, share of the target's mass) in the cells of the b x b grid that
    touch a wall: the wall coverage at the resolution TV is read on."""
    ring = edge_ring(bins)
    return float(visit_histogram(positions, field_m, bins)[ring].sum()), float(target_mass(grid, bins)[ring].sum())
