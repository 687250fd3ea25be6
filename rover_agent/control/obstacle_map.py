"""The buildings as the local planner sees them: edges, graph corners and corner distances.

``PlannerConfig`` holds the planner's radii and budgets; ``obstacle_map`` turns polygons (field
metres, either winding) into an ``ObstacleMap`` once per map: the edges every segment test
runs against, the convex corners pushed out by the clearance, and the shortest corner-to-corner
distances along the visibility graph (Floyd-Warshall). ``segments_blocked`` and ``inside`` are
the exact tests (no sampling) every candidate step passes. Pure numpy, batched.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .geometry import edge_normals, inside_edges, mitre_offsets, signed_area2

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

_EPS = 1e-12


@dataclass(frozen=True)
class PlannerConfig:
    """Tuning of the local planner; lengths in metres, times in seconds."""

    safety_radius: float = 1.0  # rover centres never come closer than this
    clearance: float = 1.0  # graph corners sit this far out from a building's corners
    headings: int = 16  # candidate directions on the ring
    speeds: tuple[float, ...] = (1.0, 0.5, 0.25)  # ring speeds, fractions of the top speed
    neighbours: int = 8  # nearest rovers each agent checks against
    time_horizon: float = 3.0  # velocity-obstacle look-ahead
    avoid_weight: float = 1.0  # penalty of an imminent collision, in (top speed)^2 units
    look_ahead_s: float = 1.0  # how much of the controller's rollout the planner acts on

    def __post_init__(self) -> None:
        if not (self.safety_radius >= 0 and np.isfinite(self.safety_radius)):
            raise ValueError(f"safety_radius must be >= 0, got {self.safety_radius}")
        if not (self.clearance > 0 and np.isfinite(self.clearance)):
            raise ValueError(f"clearance must be positive, got {self.clearance}")
        if not (isinstance(self.headings, int) and 4 <= self.headings <= 256):
            raise ValueError(f"headings must be an integer in [4, 256], got {self.headings!r}")
        if not self.speeds or not all(0 < s <= 1 for s in self.speeds):
            raise ValueError(f"speeds must be fractions in (0, 1], got {self.speeds!r}")
        if not (isinstance(self.neighbours, int) and 0 <= self.neighbours <= 64):
            raise ValueError(f"neighbours must be an integer in [0, 64], got {self.neighbours!r}")
        if not self.time_horizon > 0:
            raise ValueError(f"time_horizon must be positive, got {self.time_horizon}")
        if not self.avoid_weight >= 0:
            raise ValueError(f"avoid_weight must be >= 0, got {self.avoid_weight}")
        if not (self.look_ahead_s > 0 and np.isfinite(self.look_ahead_s)):
            raise ValueError(f"look_ahead_s must be positive, got {self.look_ahead_s}")

    def look_ahead_steps(self, horizon_dt: float) -> int:
        """Rollout steps the planner acts on: ceil(look_ahead_s / horizon_dt), at least one."""
        return max(1, int(np.ceil(self.look_ahead_s / horizon_dt - 1e-9)))


# ----------------------------------------------------------------------------- geometry


def _cross(a: FloatArray, b: FloatArray) -> FloatArray:
    """z of the cross product of (..., 2) vectors."""
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


@dataclass(frozen=True)
class ObstacleMap:
    """Buildings as polygon edges, plus the visibility graph around them (built once).

    edge_a, edge_b (E, 2): each edge's ends; edge_poly (E,): which polygon it bounds;
    corners (V, 2): graph nodes; corner_dist (V, V): shortest node-to-node path lengths
    through free space (inf when there is none).
    """

    lengths: FloatArray  # (2,) field size
    edge_a: FloatArray
    edge_b: FloatArray
    edge_poly: NDArray[np.int64]
    n_polygons: int
    corners: FloatArray
    corner_dist: FloatArray

    @property
    def empty(self) -> bool:
        return self.n_polygons == 0


def segments_blocked(omap: ObstacleMap, a: ArrayLike, b: ArrayLike) -> BoolArray:
    """Whether segments a -> b (broadcastable (..., 2)) touch any building edge -> (...,).

    With r = b - a and s = d - c for an edge c -> d, the lines meet at a + t r = c + w s with
        t = (c - a) x s / (r x s),   w = (c - a) x r / (r x s);
    the segments touch when both t and w lie in [0, 1]. Parallel pairs count as apart: a
    segment that slides along an edge does not enter the building, and one that does enter
    crosses another edge or ends inside (``inside``).
    """
    A = np.asarray(a, dtype=np.float64)[..., None, :]  # (..., 1, 2)
    B = np.asarray(b, dtype=np.float64)[..., None, :]
    if omap.edge_a.shape[0] == 0:
        return np.zeros(np.broadcast_shapes(A.shape, B.shape)[:-2], dtype=bool)
    r = B - A
    s = omap.edge_b - omap.edge_a  # (E, 2)
    ca = omap.edge_a - A  # (..., E, 2)
    den = _cross(r, s)
    ok = np.abs(den) > _EPS
    safe = np.where(ok, den, 1.0)
    t = _cross(ca, s) / safe
    w = _cross(ca, r) / safe
    hit = ok & (t >= 0.0) & (t <= 1.0) & (w >= 0.0) & (w <= 1.0)
    return np.asarray(hit.any(axis=-1), dtype=np.bool_)


def inside(omap: ObstacleMap, points: ArrayLike) -> BoolArray:
    """Which of (..., 2) points lie inside a building (crossing number per polygon) -> (...,)."""
    return inside_edges(points, omap.edge_a, omap.edge_b, omap.edge_poly, omap.n_polygons)


def edge_distance(omap: ObstacleMap, points: ArrayLike) -> FloatArray:
    """Distance from (..., 2) points to the nearest building edge (inf with no buildings).

    To the segment a -> b: |p - (a + t (b - a))| with t = clip((p - a) . (b - a) / |b - a|^2, 0, 1).
    """
    p = np.asarray(points, dtype=np.float64)[..., None, :]  # (..., 1, 2)
    if omap.edge_a.shape[0] == 0:
        return np.full(p.shape[:-2], np.inf)
    e = omap.edge_b - omap.edge_a
    t = np.clip(np.sum((p - omap.edge_a) * e, axis=-1) / np.sum(e * e, axis=-1), 0.0, 1.0)
    gap = p - (omap.edge_a + t[..., None] * e)
    return np.sqrt(np.min(np.sum(gap * gap, axis=-1), axis=-1))


def _in_box(points: FloatArray, lengths: FloatArray) -> BoolArray:
    # the ufunc's reduce itself: what np.all runs, without its Python layers (this runs every planner tick)
    return np.logical_and.reduce((points >= 0.0) & (points <= lengths), axis=-1)


def obstacle_map(polygons: Sequence[ArrayLike], lengths: ArrayLike, clearance: float = 1.0) -> ObstacleMap:
    """Edges, graph corners and all-pairs corner distances for a list of (P_i, 2) polygons.

    A convex corner p with neighbouring edge normals n1, n2 (pointing out of the building)
    moves to p + clearance (n1 + n2) / (1 + n1 . n2), the corner of the building grown by
    ``clearance`` (``geometry.mitre_offsets``). Concave corners are never on a shortest path
    and are dropped, as are corners that land outside the field or inside another building.
    """
    L = np.asarray(lengths, dtype=np.float64)
    edge_a: list[FloatArray] = []
    edge_b: list[FloatArray] = []
    edge_poly: list[NDArray[np.int64]] = []
    corners: list[FloatArray] = []
    for k, poly in enumerate(polygons):
        P = np.asarray(poly, dtype=np.float64)
        if P.ndim != 2 or P.shape[1] != 2 or P.shape[0] < 3 or not np.all(np.isfinite(P)):
            raise ValueError(f"obstacle {k}: expected at least three finite [x, y] corners")
        area2 = signed_area2(P)
        if abs(area2) < _EPS:
            raise ValueError(f"obstacle {k}: polygon has zero area")
        if area2 < 0:  # make it counter-clockwise: the edge normals (e_y, -e_x) then point out
            P = P[::-1].copy()
        nxt = np.roll(P, -1, axis=0)
        edge_a.append(P)
        edge_b.append(nxt)
        edge_poly.append(np.full(len(P), len(edge_poly)))
        e = nxt - P
        convex = _cross(np.roll(e, 1, axis=0), e) > 0
        corners.append((P + clearance * mitre_offsets(edge_normals(P)))[convex])
    if not edge_a:
        return ObstacleMap(L, np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0, dtype=np.int64), 0,
                           np.zeros((0, 2)), np.zeros((0, 0)))
    base = ObstacleMap(L, np.concatenate(edge_a), np.concatenate(edge_b), np.concatenate(edge_poly),
                       len(edge_a), np.zeros((0, 2)), np.zeros((0, 0)))
    C = np.concatenate(corners)
    C = C[_in_box(C, L) & ~inside(base, C)]
    # Sight lines between corners, then shortest paths: D_ij = min(D_ij, D_ik + D_kj) over k.
    seen = ~segments_blocked(base, C[:, None, :], C[None, :, :])
    D = np.where(seen, np.linalg.norm(C[:, None, :] - C[None, :, :], axis=-1), np.inf)
    np.fill_diagonal(D, 0.0)
    for k in range(len(C)):
        D = np.minimum(D, D[:, k, None] + D[None, k, :])
    return ObstacleMap(L, base.edge_a, base.edge_b, base.edge_poly, base.n_polygons, C, D)
