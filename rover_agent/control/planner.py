"""The local planner under the ergodic controller: buildings and other rovers, every tick.

The controller stays obstacle-agnostic. Each tick it hands over its plan, whose rollout says
where it would drive over the next ``H * horizon_dt`` seconds; this module turns that into one
velocity that enters no building and keeps every other rover outside a safety radius. What
the controller could not reach at once it asks for again later, because its statistics keep
the deficit; so coverage of the free ground recovers without the controller knowing why.

Method, in two layers, both batched over a leading agent axis:

1. Guidance on a visibility graph (Lozano-Perez and Wesley, 1979). The nodes are the
   buildings' convex corners pushed out by a clearance; the edges are the straight segments
   between nodes that cross no building. Shortest node-to-node distances D (V, V) are solved
   once per map (Floyd-Warshall). Per tick only the agent's and the goal's sight lines are
   new, so the first waypoint of the shortest path is a closed-form minimum over node pairs:
       cost(a, b) = |x - c_a| + D_ab + |c_b - g|,  c_a seen from x, c_b seen from g
   (or |x - g| when g is in sight). The goal g comes from the controller's rollout: its first
   free point past the first blocked segment or, when the rollout ends inside a building,
   the first free point further along its last direction. While the rollout is clear the
   preferred velocity is the controller's first control, unchanged: in free space the
   planner is transparent.
   One piece of state, passed in and returned like the controller's plan: a detour goal an
   agent has committed to (``preferred_velocity`` says when and why). It breaks the local
   minimum of a concave building, where a memoryless planner dithers in the pocket.

2. A sampled velocity-space check for the tick itself, in the spirit of the dynamic window
   (Fox, Burgard and Thrun, 1997), with velocity obstacles (Fiorini and Shiller, 1998) for
   the moving discs. Candidates u_c are the preferred velocity, a ring of headings at a few
   speeds, and standing still. A candidate's step x -> x + u_c dt must stay in the field and
   cross no building edge (exact segment tests; never relaxed, and standing still is always
   allowed). Against each neighbour j, at d_j = p_j - x with known velocity v_j:
       approach_c = min_j min_{t in [0, dt]} |d_j + (v_j - u_c) t|      (it keeps its velocity)
       worst_c    = min_j |d_j - u_c dt| - v_max dt                     (it does anything)
   Tier 0: both at least the safety radius r; tier 1: approach_c >= r only; tier 2 (a
   neighbour driving at an agent pinned against a wall): the largest min(approach, worst).
   Within a tier the candidate nearest the preferred velocity wins, plus a velocity-obstacle
   penalty that grows as the time to reach r + 2 v_max dt of a neighbour falls below
   ``time_horizon`` (closing speed ranks candidates once inside that radius), so rovers give
   way before the hard check bites. If every agent of a team finds a tier-0 step, no two
   come closer than r whatever the others (no faster than v_max) do in the same tick: the
   triangle inequality on worst_c.

The paper's rovers ran RT-RRT* (Naderi, Rajamaki and Hamalainen, 2015) here. A tree grown
and rewired around every rover is state carried between ticks and costs per agent what the
simulator must pay for thousands. For polygonal buildings in a plane the visibility graph
gives the shortest paths the rewired tree converges to, exactly and without sampling, and
the velocity sampling handles the moving discs that the tree treats as re-planning triggers.

Coordinates are field metres (east, north) from the south-west corner; polygons are lists of
corners in either winding order.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .controller import ErgodicController, integrate
from .ergodic import advance_stats, coverage_coefficients
from .simulate import TeamState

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
    return hit.any(axis=-1)


def inside(omap: ObstacleMap, points: ArrayLike) -> BoolArray:
    """Which of (..., 2) points lie inside a building (crossing number per polygon) -> (...,)."""
    p = np.asarray(points, dtype=np.float64)
    if omap.n_polygons == 0:
        return np.zeros(p.shape[:-1], dtype=bool)
    px, py = p[..., 0, None], p[..., 1, None]  # (..., 1)
    ax, ay = omap.edge_a[:, 0], omap.edge_a[:, 1]
    bx, by = omap.edge_b[:, 0], omap.edge_b[:, 1]
    straddle = (ay > py) != (by > py)  # (..., E)
    dy = np.where(by != ay, by - ay, 1.0)
    x_cross = ax + (py - ay) * (bx - ax) / dy
    crossing = straddle & (px < x_cross)
    onehot = np.zeros((omap.edge_a.shape[0], omap.n_polygons))
    onehot[np.arange(omap.edge_a.shape[0]), omap.edge_poly] = 1.0
    counts = crossing.astype(np.float64) @ onehot  # (..., P)
    return (np.round(counts).astype(np.int64) % 2 == 1).any(axis=-1)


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
    return np.all((points >= 0.0) & (points <= lengths), axis=-1)


def obstacle_map(polygons: list[ArrayLike] | tuple[ArrayLike, ...], lengths: ArrayLike, clearance: float = 1.0) -> ObstacleMap:
    """Edges, graph corners and all-pairs corner distances for a list of (P_i, 2) polygons.

    A convex corner p with neighbouring edge normals n1, n2 (pointing out of the building)
    moves to p + clearance (n1 + n2) / (1 + n1 . n2), the corner of the building grown by
    ``clearance``. Concave corners are never on a shortest path and are dropped, as are
    corners that land outside the field or inside another building.
    """
    L = np.asarray(lengths, dtype=np.float64)
    edge_a, edge_b, edge_poly, corners = [], [], [], []
    for k, poly in enumerate(polygons):
        P = np.asarray(poly, dtype=np.float64)
        if P.ndim != 2 or P.shape[1] != 2 or P.shape[0] < 3 or not np.all(np.isfinite(P)):
            raise ValueError(f"obstacle {k}: expected at least three finite [x, y] corners")
        nxt = np.roll(P, -1, axis=0)
        area2 = float(np.sum(_cross(P, nxt)))
        if abs(area2) < _EPS:
            raise ValueError(f"obstacle {k}: polygon has zero area")
        if area2 < 0:  # make it counter-clockwise: outward normal of edge e is (e_y, -e_x)
            P, nxt = P[::-1].copy(), np.roll(P[::-1], -1, axis=0)
        edge_a.append(P)
        edge_b.append(nxt)
        edge_poly.append(np.full(len(P), len(edge_poly)))
        e = nxt - P
        n = np.stack([e[:, 1], -e[:, 0]], axis=-1) / np.linalg.norm(e, axis=-1, keepdims=True)
        n_in, n_out = np.roll(n, 1, axis=0), n  # normals of the edges into and out of corner i
        convex = _cross(np.roll(e, 1, axis=0), e) > 0
        offset = (n_in + n_out) / np.maximum(1.0 + np.sum(n_in * n_out, axis=-1, keepdims=True), 0.25)
        corners.append((P + clearance * offset)[convex])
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


# ----------------------------------------------------------------------------- guidance


def rollout_path(x0: ArrayLike, plan: ArrayLike, horizon_dt: float, lengths: ArrayLike) -> FloatArray:
    """The controller's forward simulation, start included: (N, H+1, 2), kept in the field.

    Single integrator: x_{h+1} = x_h + u_h dt_h, as in the controller's own rollout.
    """
    x = np.asarray(x0, dtype=np.float64)[:, :2]
    u = np.asarray(plan, dtype=np.float64)
    pts = np.clip(x[:, None, :] + np.cumsum(u, axis=1) * horizon_dt, 0.0, np.asarray(lengths, dtype=np.float64))
    return np.concatenate([x[:, None, :], pts], axis=1)


def local_goal(omap: ObstacleMap, path: FloatArray, ray_step: float | None = None) -> tuple[FloatArray, BoolArray]:
    """Where the planner steers each agent -> (goal (N, 2), blocked (N,)).

    ``blocked`` says the rollout meets a building somewhere; only then is the goal used. It
    is the first rollout point after the first blocked segment that lies outside every
    building; if none does, the first free point on the ray that continues the rollout's
    last direction; failing that (the ray leaves the field inside a building), the graph
    corner nearest the rollout's end.
    """
    N, H1, _ = path.shape
    seg_hit = segments_blocked(omap, path[:, :-1], path[:, 1:])  # (N, H)
    blocked = seg_hit.any(axis=1)
    goal = path[:, -1].copy()
    if not blocked.any():
        return goal, blocked
    idx = np.flatnonzero(blocked)
    P = path[idx]
    free = ~inside(omap, P)  # (n, H+1)
    first_hit = np.argmax(seg_hit[idx], axis=1)  # segment h joins points h and h+1
    after = np.arange(H1)[None, :] > first_hit[:, None]
    usable = free & after
    has = usable.any(axis=1)
    pick = np.argmax(usable, axis=1)
    g = P[np.arange(len(idx)), pick]
    if (~has).any():
        m = np.flatnonzero(~has)
        end = P[m, -1]
        direction = P[m, -1] - P[m, -2]
        lazy = np.linalg.norm(direction, axis=-1) < _EPS
        direction[lazy] = (P[m, -1] - P[m, 0])[lazy]
        norm = np.linalg.norm(direction, axis=-1, keepdims=True)
        direction = direction / np.maximum(norm, _EPS)
        step = ray_step or max(float(np.min(omap.lengths)) / 100.0, 0.25)
        reach = float(np.hypot(*omap.lengths))
        s = np.arange(1, int(reach / step) + 1) * step  # (S,)
        ray = end[:, None, :] + s[None, :, None] * direction[:, None, :]  # (m, S, 2)
        ok = _in_box(ray, omap.lengths) & ~inside(omap, ray) & (norm > _EPS)
        found = ok.any(axis=1)
        g_ray = ray[np.arange(len(m)), np.argmax(ok, axis=1)]
        if len(omap.corners):
            near = np.argmin(np.sum((end[:, None, :] - omap.corners[None]) ** 2, axis=-1), axis=1)
            g_fallback = omap.corners[near]
        else:
            g_fallback = P[m, 0]
        g[m] = np.where(found[:, None], g_ray, g_fallback)
    goal[idx] = g
    return goal, blocked


def first_waypoint(omap: ObstacleMap, x: FloatArray, goal: FloatArray) -> tuple[FloatArray, BoolArray]:
    """First point of the shortest free path x -> goal on the visibility graph -> ((N, 2), found (N,)).

    waypoint = goal if it is in sight, else c_a* with (a*, b*) = argmin_{a, b} cost(a, b).
    """
    direct = ~segments_blocked(omap, x, goal)
    way = goal.copy()
    found = direct.copy()
    todo = np.flatnonzero(~direct)
    if todo.size == 0 or len(omap.corners) == 0:
        return way, found
    C = omap.corners
    xs, gs = x[todo], goal[todo]
    from_x = np.where(~segments_blocked(omap, xs[:, None, :], C[None]),
                      np.linalg.norm(xs[:, None, :] - C[None], axis=-1), np.inf)  # (n, V)
    to_g = np.where(~segments_blocked(omap, C[None], gs[:, None, :]),
                    np.linalg.norm(C[None] - gs[:, None, :], axis=-1), np.inf)  # (n, V)
    # Through b: best_b = min_a from_x[a] + D[a, b]; then + to_g[b].
    via = from_x[:, :, None] + omap.corner_dist[None]  # (n, V_a, V_b)
    a_star = np.argmin(via, axis=1)  # (n, V_b)
    total = np.take_along_axis(via, a_star[:, None, :], axis=1)[:, 0] + to_g  # (n, V_b)
    b_star = np.argmin(total, axis=1)
    ok = np.isfinite(total[np.arange(todo.size), b_star])
    way[todo] = C[a_star[np.arange(todo.size), b_star]]
    found[todo] = ok
    return way, found


def no_detour(n_agents: int) -> FloatArray:
    """The detour state of agents that all follow their controllers: (N, 2) of NaN."""
    return np.full((n_agents, 2), np.nan)


def preferred_velocity(
    omap: ObstacleMap,
    x: ArrayLike,
    plan: ArrayLike,
    detour: ArrayLike,
    horizon_dt: float,
    max_speed: float,
    reach: float,
) -> tuple[FloatArray, FloatArray]:
    """What each agent would like to do this tick -> (velocity (N, 2), detour (N, 2)).

    The controller's first control while its rollout is clear, else top speed towards the
    first waypoint round the buildings to the local goal. ``detour`` holds each agent's
    committed goal (NaN: none), passed back in next tick like the controller's plan.

    A goal is committed to only when the way round starts by moving away from it, as out of
    the pocket of a concave building: there a rollout that ends just short of the wall
    alternates "clear, go on" and "blocked, go round" and a memoryless agent dithers in the
    pocket. A committed goal is held, also over fresh ones, until the agent is within
    ``reach`` of it, sees it with its rollout clear, or its controller points away from it.
    Everywhere else the goal is fresh each tick, so the agent follows the controller as it
    changes its mind; holding every detour goal sends agents round and round a building
    whose far side always has the larger deficit (measured: the coverage test's total
    variation doubles).
    """
    xa = np.asarray(x, dtype=np.float64)[:, :2]
    u0 = np.asarray(plan, dtype=np.float64)[:, 0].copy()
    old = np.asarray(detour, dtype=np.float64)
    path = rollout_path(xa, plan, horizon_dt, omap.lengths)
    fresh, blocked = local_goal(omap, path)
    held = np.all(np.isfinite(old), axis=1)
    if held.any():
        h = np.flatnonzero(held)
        to_goal = old[h] - xa[h]
        intent = path[h, -1] - xa[h]
        arrived = np.linalg.norm(to_goal, axis=-1) <= reach
        in_sight = ~segments_blocked(omap, xa[h], old[h]) & ~blocked[h]
        turned = np.sum(to_goal * intent, axis=-1) <= 0.0
        held[h] = ~(arrived | in_sight | turned)
    # A held goal wins over a fresh one: the rollout of an agent on its way round keeps
    # poking into the walls it is rounding, and each poke would offer a worse goal.
    goal = np.where(held[:, None], old, np.where(blocked[:, None], fresh, np.nan))
    active = np.flatnonzero(blocked | held)
    if active.size == 0:
        return u0, goal
    way, found = first_waypoint(omap, xa[active], goal[active])
    d = way - xa[active]
    dist = np.linalg.norm(d, axis=-1, keepdims=True)
    toward = d * (max_speed / np.maximum(dist, _EPS))
    use = found & (dist[:, 0] > _EPS)
    u0[active] = np.where(use[:, None], toward, u0[active])
    # Commit only where the way round starts by moving away from the goal (the pocket of a
    # concave building); a detour round a corner follows the controller's goal as it sweeps.
    away = np.sum(d * (goal[active] - xa[active]), axis=-1) < 0.0
    keep = found & (held[active] | away)
    goal[active] = np.where(keep[:, None], goal[active], np.nan)
    return u0, goal


# ----------------------------------------------------------------------------- the tick


def nearest_neighbours(positions: ArrayLike, velocities: ArrayLike, k: int,
                       valid: ArrayLike | None = None) -> tuple[FloatArray, FloatArray]:
    """For each of N team members its k nearest others -> positions, velocities (N, k, 2).

    Absent slots (fewer than k others, or invalid ones such as disabled rovers) are NaN.
    """
    p = np.asarray(positions, dtype=np.float64)
    v = np.asarray(velocities, dtype=np.float64)
    N = p.shape[0]
    ok = np.ones(N, dtype=bool) if valid is None else np.asarray(valid, dtype=bool)
    k = min(k, N - 1)
    if k <= 0:
        return np.full((N, 0, 2), np.nan), np.full((N, 0, 2), np.nan)
    d2 = np.sum((p[:, None, :] - p[None, :, :]) ** 2, axis=-1)
    d2[np.arange(N), np.arange(N)] = np.inf
    d2[:, ~ok] = np.inf
    d2 = np.where(np.isnan(d2), np.inf, d2)
    nearest = np.argpartition(d2, k - 1, axis=1)[:, :k] if k < N - 1 else np.argsort(d2, axis=1)[:, :k]
    absent = ~np.isfinite(np.take_along_axis(d2, nearest, axis=1))
    pos = np.where(absent[..., None], np.nan, p[nearest])
    vel = np.where(absent[..., None], np.nan, v[nearest])
    return pos, vel


def candidate_velocities(v_pref: FloatArray, max_speed: float, cfg: PlannerConfig) -> FloatArray:
    """(N, C, 2): the preferred velocity, a ring of headings (aligned with it) at each speed, 0."""
    N = v_pref.shape[0]
    heading = np.arctan2(v_pref[:, 1], v_pref[:, 0])  # (N,)
    angles = heading[:, None] + 2.0 * np.pi * np.arange(cfg.headings)[None, :] / cfg.headings  # (N, A)
    unit = np.stack([np.cos(angles), np.sin(angles)], axis=-1)  # (N, A, 2)
    speeds = max_speed * np.asarray(cfg.speeds)
    ring = (speeds[None, :, None, None] * unit[:, None]).reshape(N, -1, 2)
    return np.concatenate([v_pref[:, None], ring, np.zeros((N, 1, 2))], axis=1)


def closest_approach(rel_pos: FloatArray, rel_vel: FloatArray, dt: float) -> FloatArray:
    """min_{t in [0, dt]} |d + w t| for (..., 2) relative positions d and velocities w -> (...,).

    t* = clip(-d . w / |w|^2, 0, dt).
    """
    ww = np.sum(rel_vel * rel_vel, axis=-1)
    t = np.clip(-np.sum(rel_pos * rel_vel, axis=-1) / np.maximum(ww, _EPS), 0.0, dt)
    return np.linalg.norm(rel_pos + rel_vel * t[..., None], axis=-1)


def time_to_collision(rel_pos: FloatArray, rel_vel: FloatArray, radius: float) -> FloatArray:
    """First t >= 0 with |d + w t| = radius (inf if never; 0 if already closer) -> (...,).

    |w|^2 t^2 + 2 (d . w) t + |d|^2 - radius^2 = 0, smaller root.
    """
    a = np.sum(rel_vel * rel_vel, axis=-1)
    b = np.sum(rel_pos * rel_vel, axis=-1)
    c = np.sum(rel_pos * rel_pos, axis=-1) - radius**2
    disc = b * b - a * c
    approaching = (b < 0) & (disc > 0) & (a > _EPS)
    t = (-b - np.sqrt(np.maximum(disc, 0.0))) / np.maximum(a, _EPS)
    return np.where(c <= 0, 0.0, np.where(approaching, t, np.inf))


def safe_velocity(
    omap: ObstacleMap,
    x: ArrayLike,
    v_pref: ArrayLike,
    neighbour_pos: ArrayLike,
    neighbour_vel: ArrayLike,
    dt: float,
    max_speed: float,
    cfg: PlannerConfig,
) -> FloatArray:
    """The admissible candidate nearest the preferred velocity -> (N, 2) (see the module notes).

    x (N, 2); v_pref (N, 2); neighbour_pos, neighbour_vel (N, M, 2), NaN rows absent.
    """
    xa = np.asarray(x, dtype=np.float64)[:, :2]
    vp = np.asarray(v_pref, dtype=np.float64)
    speed = np.linalg.norm(vp, axis=-1, keepdims=True)
    vp = vp * np.minimum(1.0, max_speed / np.maximum(speed, _EPS))
    U = candidate_velocities(vp, max_speed, cfg)  # (N, C, 2)
    end = xa[:, None, :] + U * dt

    # Buildings and walls: hard. Only agents within one step of an edge can reach one.
    wall_ok = _in_box(end, omap.lengths)
    near = np.flatnonzero(edge_distance(omap, xa) <= max_speed * dt * (1.0 + 1e-6) + 1e-9)
    if near.size:
        e = end[near]
        wall_ok[near] &= ~segments_blocked(omap, xa[near, None, :], e) & ~inside(omap, e)
    wall_ok[:, -1] = True  # standing still enters nothing

    cost = np.sum((U - vp[:, None, :]) ** 2, axis=-1)  # (N, C)
    tier = np.zeros(cost.shape)
    P = np.asarray(neighbour_pos, dtype=np.float64)
    V = np.asarray(neighbour_vel, dtype=np.float64)
    r_plan = cfg.safety_radius + 2.0 * max_speed * dt
    if P.size:
        # Only rovers that could meet within the look-ahead matter: |d| <= r + (v + |v_j|) tau.
        present = np.all(np.isfinite(P), axis=-1) & np.all(np.isfinite(V), axis=-1)  # (N, M)
        reach = r_plan + (max_speed + np.linalg.norm(np.nan_to_num(V), axis=-1)) * cfg.time_horizon
        present &= np.linalg.norm(np.nan_to_num(P - xa[:, None, :], nan=1e9), axis=-1) <= reach
        busy = np.flatnonzero(present.any(axis=1))
        if busy.size:
            pr = present[busy]
            d = np.where(pr[..., None], P[busy] - xa[busy, None, :], 1e9)[:, None]  # (n, 1, M, 2)
            w = np.where(pr[..., None], V[busy], 0.0)[:, None] - U[busy][:, :, None, :]  # (n, C, M, 2)
            approach = closest_approach(d, w, dt).min(axis=-1)  # (n, C)
            # Whatever a neighbour does within its top speed, it ends the tick within
            # max_speed dt of where it is now: |x + u dt - p_j| - max_speed dt is the worst gap.
            worst = (np.linalg.norm(d - U[busy][:, :, None, :] * dt, axis=-1) - max_speed * dt).min(axis=-1)
            ttc = time_to_collision(d, w, r_plan)
            urgency = np.clip(1.0 - ttc / cfg.time_horizon, 0.0, 1.0)
            # Already inside the planning radius every candidate "collides" at t = 0; rank
            # them by closing speed instead, so moving apart costs nothing and the two
            # rovers do not hold each other in place.
            dist = np.linalg.norm(d, axis=-1)
            closing = -np.sum(d * w, axis=-1) / np.maximum(dist, _EPS) / (2.0 * max_speed)
            urgency = np.where(dist <= r_plan, np.clip(closing, 0.0, 1.0), urgency)
            c = cost[busy] + cfg.avoid_weight * max_speed**2 * np.sum(urgency**2, axis=-1)
            r = cfg.safety_radius
            t = np.where(approach >= r, np.where(worst >= r, 0.0, 1.0), 2.0)
            # Last resort: the largest closest approach, whatever the preference.
            cost[busy] = np.where(t == 2.0, -np.minimum(approach, worst), c)
            tier[busy] = t
    score = np.where(wall_ok, tier * 1e12 + cost, np.inf)
    best = np.argmin(score, axis=1)
    return U[np.arange(U.shape[0]), best]


def plan_velocity(
    omap: ObstacleMap,
    x: ArrayLike,
    plan: ArrayLike,
    neighbour_pos: ArrayLike,
    neighbour_vel: ArrayLike,
    *,
    dt: float,
    horizon_dt: float,
    max_speed: float,
    detour: ArrayLike | None = None,
    cfg: PlannerConfig | None = None,
) -> tuple[FloatArray, FloatArray]:
    """One planner tick for N agents -> (safe velocity (N, 2), detour (N, 2)).

    plan (N, H, 2) is the controller's new plan; apply the velocity in place of
    ``plan[:, 0]`` (single-integrator kinematics) and pass the detour back next tick
    (``no_detour`` to start; None means no agent is committed to a detour).
    """
    cfg = cfg or PlannerConfig()
    xa = np.asarray(x, dtype=np.float64)[:, :2]
    state = no_detour(xa.shape[0]) if detour is None else detour
    reach = max(2.0 * cfg.clearance, max_speed * horizon_dt)
    v_pref, state = preferred_velocity(omap, xa, plan, state, horizon_dt, max_speed, reach)
    return safe_velocity(omap, xa, v_pref, neighbour_pos, neighbour_vel, dt, max_speed, cfg), state


def step_team_avoiding(
    ctrl: ErgodicController,
    team: TeamState,
    phik: ArrayLike,
    omap: ObstacleMap,
    detour: FloatArray,
    cfg: PlannerConfig | None = None,
    *,
    memory_s: float | None = None,
) -> tuple[TeamState, FloatArray]:
    """``simulate.step_team`` with the planner between controller and integrator.

    Returns the new team state and the planner's detour state (start with ``no_detour``).

    The team shares c_k and forecasts its members (as ``step_team`` with its defaults); each
    agent's neighbours are its nearest teammates at their last velocities. Single integrator.
    """
    cfg = cfg or PlannerConfig()
    basis, config = ctrl.basis, ctrl.config
    if config.dynamics != "single_integrator":
        raise ValueError("the local planner steers single-integrator agents")
    x, stats = team.x, team.stats
    n = x.shape[0]
    ck = coverage_coefficients(basis, stats)
    fused = np.broadcast_to(ck.mean(axis=0), ck.shape)
    others = None
    if n > 1:
        delta = ctrl.peer_forecast(x[:, :2], team.velocity, ck, stats.duration)
        others = (delta.sum(axis=0) - delta) / n
    plan = ctrl.plan(x, team.plan, stats.integral, stats.duration, fused, np.full(n, float(n)), phik,
                     own_ck=ck, peers_forecast=others)
    near_pos, near_vel = nearest_neighbours(x, team.velocity, cfg.neighbours)
    command, detour = plan_velocity(omap, x, plan, near_pos, near_vel, dt=config.dt, horizon_dt=config.horizon_dt,
                                    max_speed=config.max_speed, detour=detour, cfg=cfg)
    moved = integrate(x, command, config, basis.lengths)
    velocity = (moved - x) / config.dt
    stats = advance_stats(basis, stats, moved, config.dt, memory_s)
    return TeamState(moved, ctrl.shift(plan), stats, velocity), detour


def free_mask(omap: ObstacleMap, centres: ArrayLike) -> BoolArray:
    """Which cell centres (..., 2) are outside every building: the reachable part of a raster."""
    return ~inside(omap, centres)


def benchmark_case(n_neighbours: int = 8, seed: int = 0) -> dict[str, object]:
    """A representative single-agent tick (keyword arguments of ``plan_velocity``).

    A 100 m field with six buildings (four rectangles, two hexagons), the agent's rollout
    running through one of them, and ``n_neighbours`` rovers around it.
    """
    rng = np.random.default_rng(seed)
    L = np.array([100.0, 100.0])
    rects = [(20, 35, 20, 45), (55, 75, 10, 25), (60, 80, 55, 70), (25, 40, 65, 85)]
    polys: list[FloatArray] = [np.array([[a, c], [b, c], [b, d], [a, d]], dtype=float) for a, b, c, d in rects]
    ang = np.arange(6) * np.pi / 3
    for cx, cy in ((50.0, 50.0), (85.0, 35.0)):
        polys.append(np.stack([cx + 6 * np.cos(ang), cy + 6 * np.sin(ang)], axis=-1))
    omap = obstacle_map(polys, L, clearance=1.0)
    x = np.array([[10.0, 30.0]])
    plan = np.tile([[[1.0, 0.1]]], (1, 15, 1)) * 2.0  # heads east straight through a building
    ang_n = rng.uniform(0, 2 * np.pi, n_neighbours)
    rad_n = rng.uniform(3.0, 12.0, n_neighbours)
    pos = x[0] + np.stack([rad_n * np.cos(ang_n), rad_n * np.sin(ang_n)], axis=-1)
    vel = rng.normal(0.0, 1.0, (n_neighbours, 2))
    return {"omap": omap, "x": x, "plan": plan, "neighbour_pos": pos[None], "neighbour_vel": vel[None],
            "dt": 0.1, "horizon_dt": 1.0, "max_speed": 2.0}
