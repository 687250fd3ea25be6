"""What the team can cover among buildings: the free cells, the reachable cells, the target on them.

A target's mass inside a building, or in a courtyard the buildings seal off, is nothing any
rover can sense; the simulator and the coverage tests compare visits with the target
renormalised on the cells an agent can drive to along the planner's own graph. Pure numpy.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .obstacle_map import ObstacleMap, inside, segments_blocked

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


def free_mask(omap: ObstacleMap, centres: ArrayLike) -> BoolArray:
    """Which cell centres (..., 2) are outside every building: the free part of a raster."""
    return ~inside(omap, centres)


def reachable_mask(omap: ObstacleMap, centres: ArrayLike, sources: ArrayLike) -> BoolArray:
    """Which cell centres (..., 2) an agent at one of ``sources`` (S, 2) can drive to.

    A free centre c is reachable when a source sees it, or when a graph corner that some
    source reaches sees it; a corner b is reached when a source sees a corner a with a
    finite path length D_ab. So "reachable" means reachable along the planner's own
    graph: a gap too narrow for the clearance-grown corners is closed, as it is to the
    planner. Courtyards sealed by buildings are not reachable; their target mass is not
    coverable and counts for nothing.
    """
    c = np.asarray(centres, dtype=np.float64)
    flat = c.reshape(-1, 2)
    src = np.asarray(sources, dtype=np.float64).reshape(-1, 2)[:, :2]
    free = ~inside(omap, flat)
    if omap.empty:
        return free.reshape(c.shape[:-1])
    src = src[~inside(omap, src)]
    seen = np.zeros(len(flat), dtype=bool)
    for s in src:  # a handful of sources; each test is vectorized over the cells
        seen |= ~segments_blocked(omap, s, flat)
    C = omap.corners
    if len(C) and len(src):
        sees = ~segments_blocked(omap, src[:, None, :], C[None])  # (S, V)
        reached = (sees[:, :, None] & np.isfinite(omap.corner_dist)[None]).any(axis=(0, 1))  # (V,)
        for b in np.flatnonzero(reached):
            seen |= ~segments_blocked(omap, C[b], flat)
    return (free & seen).reshape(c.shape[:-1])


def reachable_target(grid: ArrayLike, reachable: ArrayLike) -> FloatArray:
    """The reachable target mass: the target on the reachable cells, renormalised there.

        phi_R(c) = phi(c) 1[c in R] / sum_{c' in R} phi(c')
    with R the reachable cells (``reachable_mask``). What the team can cover is all the
    operator asked for that it can get to; the rest (inside buildings, behind them in a
    sealed courtyard) no rover can sense. With no mass on R at all, uniform on R.
    """
    g = np.asarray(grid, dtype=np.float64)
    r = np.asarray(reachable, dtype=bool)
    masked = np.where(r, g, 0.0)
    total = masked.sum()
    return masked / total if total > 0 else np.where(r, 1.0, 0.0) / max(int(r.sum()), 1)



__all__ = ["free_mask", "reachable_mask", "reachable_target"]
