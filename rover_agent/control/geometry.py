"""Outlines in the plane, once for everyone: inside tests, validity checks, growing by a margin.

Polygons are (P, 2) corners in either winding order, implicitly closed (edge i joins corner
i to corner i + 1 mod P), in field metres (east, north) wherever the caller uses them: the
planner's buildings, the configuration's and the operator's obstacles, the scenario's
regions.

- Signed area (shoelace): 2 A = sum_i x_i y_{i+1} - x_{i+1} y_i, positive counter-clockwise.
- Inside (crossing number): a point p is inside when a ray from p towards +x crosses the
  outline an odd number of times. Edge a -> b counts when it straddles the ray's line,
  (a_y > p_y) != (b_y > p_y), and meets it east of p,
      p_x < a_x + (p_y - a_y) (b_x - a_x) / (b_y - a_y).
  Half-open in y, so a ray through a corner counts the corner once; NaN points are outside.
- Growing by a margin m (a mitre): with n_1, n_2 the unit outward normals of the edges
  into and out of corner p, p moves to p + m (n_1 + n_2) / max(1 + n_1 . n_2, 1/4). Each
  edge then lies m further out; the clamp bounds how far a very sharp corner's spike reaches.
- A usable outline (``polygon_problem``): 3 or more finite vertices inside the field, no
  vertex repeating its predecessor, no two non-neighbouring edges touching, non-zero area.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


def signed_area2(points: ArrayLike) -> float:
    """Twice the signed area of a (P, 2) outline: positive counter-clockwise."""
    P = np.asarray(points, dtype=np.float64)
    nxt = np.roll(P, -1, axis=0)
    return float(np.sum(P[:, 0] * nxt[:, 1] - P[:, 1] * nxt[:, 0]))


def edge_normals(points: ArrayLike) -> FloatArray:
    """Unit normals (e_y, -e_x) / |e| of the edges e_i = p_{i+1} - p_i -> (P, 2).

    They point out of a counter-clockwise outline (into a clockwise one).
    """
    P = np.asarray(points, dtype=np.float64)
    e = np.roll(P, -1, axis=0) - P
    n: FloatArray = np.stack([e[:, 1], -e[:, 0]], axis=-1) / np.linalg.norm(e, axis=-1, keepdims=True)
    return n


def mitre_offsets(normals: FloatArray) -> FloatArray:
    """How far each corner moves per unit of margin, from the edges' outward normals (P, 2).

    Corner i joins edge i - 1 (normal n_1) and edge i (normal n_2):
    (n_1 + n_2) / max(1 + n_1 . n_2, 1/4).
    """
    n_in = np.roll(normals, 1, axis=0)
    offset: FloatArray = (n_in + normals) / np.maximum(1.0 + np.sum(n_in * normals, axis=-1, keepdims=True), 0.25)
    return offset


def grow_polygon(points: Sequence[Sequence[float]], margin: float) -> list[tuple[float, float]]:
    """The outline moved out by ``margin``: each vertex along its corner bisector (a mitre).

    The planner's hard check is on the outline it is given and assumes the vehicle goes
    where it is told within a tick; a real one turns and brakes at finite rates, so a rover
    hands it buildings grown by the configured clearance. Winding order is kept.
    """
    P = np.asarray(points, dtype=np.float64)
    if margin <= 0:
        return [(float(x), float(y)) for x, y in P]
    n = edge_normals(P)
    if signed_area2(P) < 0:  # clockwise: (e_y, -e_x) points inwards
        n = -n
    return [(float(x), float(y)) for x, y in P + margin * mitre_offsets(n)]


def _crossings(points: FloatArray, edge_a: FloatArray, edge_b: FloatArray) -> BoolArray:
    """Whether the ray from each of (..., 2) points towards +x crosses each edge -> (..., E)."""
    px, py = points[..., 0, None], points[..., 1, None]  # (..., 1)
    ax, ay = edge_a[:, 0], edge_a[:, 1]
    bx, by = edge_b[:, 0], edge_b[:, 1]
    straddle = (ay > py) != (by > py)  # (..., E)
    dy = np.where(by != ay, by - ay, 1.0)
    x_cross = ax + (py - ay) * (bx - ax) / dy
    crossing: BoolArray = straddle & (px < x_cross)
    return crossing


def inside_edges(points: ArrayLike, edge_a: FloatArray, edge_b: FloatArray, edge_poly: NDArray[np.int64],
                 n_polygons: int) -> BoolArray:
    """Which of (..., 2) points lie inside any of several outlines given as edges -> (...,).

    edge_a, edge_b (E, 2) each edge's ends; edge_poly (E,) which of the ``n_polygons``
    outlines it belongs to. The crossing number is counted per outline.
    """
    p = np.asarray(points, dtype=np.float64)
    if n_polygons == 0:
        return np.zeros(p.shape[:-1], dtype=bool)
    crossing = _crossings(p, edge_a, edge_b)  # (..., E)
    onehot = np.zeros((edge_a.shape[0], n_polygons))
    onehot[np.arange(edge_a.shape[0]), edge_poly] = 1.0
    counts = crossing.astype(np.float64) @ onehot  # (..., P)
    odd: BoolArray = (np.round(counts).astype(np.int64) % 2 == 1).any(axis=-1)
    return odd


def inside_polygon(points: ArrayLike, polygon: ArrayLike) -> BoolArray:
    """Which of (..., 2) points lie inside one (P, 2) outline -> (...,)."""
    p = np.asarray(points, dtype=np.float64)
    a = np.asarray(polygon, dtype=np.float64).reshape(-1, 2)
    odd: BoolArray = np.sum(_crossings(p, a, np.roll(a, -1, axis=0)), axis=-1) % 2 == 1
    return odd


def segments_cross(a: tuple[float, float], b: tuple[float, float], c: tuple[float, float],
                   d: tuple[float, float]) -> bool:
    """Whether segments a-b and c-d share a point (touching and collinear overlap included)."""
    def orient(p: tuple[float, float], q: tuple[float, float], r: tuple[float, float]) -> float:
        return (q[0] - p[0]) * (r[1] - p[1]) - (q[1] - p[1]) * (r[0] - p[0])

    def on(p: tuple[float, float], q: tuple[float, float], r: tuple[float, float]) -> bool:
        return min(p[0], q[0]) - 1e-9 <= r[0] <= max(p[0], q[0]) + 1e-9 and \
            min(p[1], q[1]) - 1e-9 <= r[1] <= max(p[1], q[1]) + 1e-9

    o1, o2, o3, o4 = orient(a, b, c), orient(a, b, d), orient(c, d, a), orient(c, d, b)
    if ((o1 > 0 > o2) or (o1 < 0 < o2)) and ((o3 > 0 > o4) or (o3 < 0 < o4)):
        return True
    return any(abs(o) <= 1e-12 and on(p, q, r) for o, p, q, r in
               ((o1, a, b, c), (o2, a, b, d), (o3, c, d, a), (o4, c, d, b)))


def polygon_problem(points: Sequence[Sequence[float]], lengths: Sequence[float],
                    max_vertices: int | None = None) -> str | None:
    """What makes a building outline unusable in a field of ``lengths`` metres, or None.

    The local planner treats outlines as simple polygons inside the field: one that crosses
    itself has no inside the planner and an operator would agree on, and corners outside
    the field would put walls where the geofence already is. ``max_vertices``: the most
    vertices an outline may have (None: no limit).
    """
    if not isinstance(points, Sequence) or len(points) < 3:
        return f"a polygon needs at least 3 vertices, got {len(points) if isinstance(points, Sequence) else 0}"
    if max_vertices is not None and len(points) > max_vertices:
        return f"a polygon has at most {max_vertices} vertices, got {len(points)}"
    pts: list[tuple[float, float]] = []
    for i, p in enumerate(points):
        if not isinstance(p, Sequence) or len(p) != 2:
            return f"vertex {i} must be a pair of numbers"
        try:
            x, y = float(p[0]), float(p[1])
        except (TypeError, ValueError):
            return f"vertex {i} must be a pair of numbers"
        if not (math.isfinite(x) and math.isfinite(y)):
            return f"vertex {i} is not finite"
        pts.append((x, y))
    L1, L2 = float(lengths[0]), float(lengths[1])
    tol = 1e-6
    for i, (x, y) in enumerate(pts):
        if not (-tol <= x <= L1 + tol and -tol <= y <= L2 + tol):
            return f"vertex {i} at ({x:.1f}, {y:.1f}) m lies outside the {L1:.0f} x {L2:.0f} m field"
    n = len(pts)
    for i in range(n):
        if math.dist(pts[i], pts[i - 1]) < 1e-6:
            return f"vertex {i} repeats vertex {(i - 1) % n}"
    for i in range(n):
        for j in range(i + 1, n):
            if j == i + 1 or (i == 0 and j == n - 1):
                continue  # neighbouring edges share a vertex
            if segments_cross(pts[i], pts[(i + 1) % n], pts[j], pts[(j + 1) % n]):
                return f"the polygon crosses itself (edges {i} and {j})"
    if abs(signed_area2(pts)) < 1e-6:
        return "the polygon has zero area"
    return None
