"""The planner's guidance on the visibility graph: where an agent goes when a building is in its way.

The first of the planner's two layers (``control.planner`` states the method and proves what
it guarantees): the controller's rollout (``rollout_path``) gives a local goal past the first
building it meets (``local_goal``); the shortest free path to it on the visibility graph gives
the first waypoint (``first_waypoint``); ``detour_guidance`` decides which agents the planner
steers and holds the one piece of state, a committed detour goal (``no_detour`` to start).
``preferred_velocity`` and ``preferred_controls`` turn that into the command each agent would
like, which the dynamic window (``control.dynamic_window``) then makes safe. Pure numpy,
batched over a leading agent axis.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .obstacle_map import _EPS, ObstacleMap, _in_box, edge_distance, inside, segments_blocked

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


def rollout_path(x0: ArrayLike, plan: ArrayLike, horizon_dt: float, lengths: ArrayLike,
                 dynamics: str = "single_integrator") -> FloatArray:
    """The controller's forward simulation, start included: (N, H+1, 2), kept in the field.

    As in the controller's own rollout. Single integrator: x_{h+1} = x_h + u_h dt_h.
    Unicycle, u = (speed v, turn rate w), x0 (N, 3) with the heading:
        th_h = th_0 + dt_h sum_{i<h} w_i,   x_{h+1} = x_h + v_h dt_h (cos th_h, sin th_h).
    """
    x = np.asarray(x0, dtype=np.float64)
    u = np.asarray(plan, dtype=np.float64)
    L = np.asarray(lengths, dtype=np.float64)
    if dynamics == "unicycle":
        th = x[:, 2:3] + np.concatenate([np.zeros_like(x[:, 2:3]), np.cumsum(u[:, :-1, 1], axis=1)], axis=1) * horizon_dt
        step = (u[:, :, 0] * horizon_dt)[..., None] * np.stack([np.cos(th), np.sin(th)], axis=-1)
    else:
        step = u * horizon_dt
    pts = np.clip(x[:, None, :2] + np.cumsum(step, axis=1), 0.0, L)
    return np.concatenate([x[:, None, :2], pts], axis=1)


def local_goal(omap: ObstacleMap, path: FloatArray, ray_step: float | None = None,
               look_ahead: int | None = None) -> tuple[FloatArray, BoolArray]:
    """Where the planner steers each agent -> (goal (N, 2), blocked (N,)).

    ``blocked`` says the rollout meets a building within its first ``look_ahead`` steps
    (default: anywhere); only then is the goal used. It
    is the first rollout point after the first blocked segment that lies outside every
    building; if none does, the first free point on the ray that continues the rollout's
    last direction; failing that (the ray leaves the field inside a building), the graph
    corner nearest the rollout's end.
    """
    _, H1, _ = path.shape
    la = H1 - 1 if look_ahead is None else max(1, min(int(look_ahead), H1 - 1))
    seg_hit = segments_blocked(omap, path[:, :la], path[:, 1:la + 1])  # (N, la)
    blocked = np.asarray(seg_hit.any(axis=1), dtype=np.bool_)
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


def in_sight(omap: ObstacleMap, a: ArrayLike, b: ArrayLike, margin: ArrayLike = 0.0) -> BoolArray:
    """Whether segments a -> b (broadcastable (..., 2)) cross no building and pass every
    building corner q at least ``margin`` away -> (...,).

    Distance of q to the segment: |q - a - t (b - a)|, t = clip((q - a) . (b - a) / |b - a|^2, 0, 1).
    """
    A = np.asarray(a, dtype=np.float64)
    B = np.asarray(b, dtype=np.float64)
    clear = ~segments_blocked(omap, A, B)
    m = np.asarray(margin, dtype=np.float64)
    if omap.edge_a.shape[0] == 0 or not np.any(m > 0):
        return clear
    r = (B - A)[..., None, :]  # (..., 1, 2)
    qa = omap.edge_a - A[..., None, :]  # (..., E, 2)
    t = np.clip(np.sum(qa * r, axis=-1) / np.maximum(np.sum(r * r, axis=-1), _EPS), 0.0, 1.0)
    gap = np.linalg.norm(qa - t[..., None] * r, axis=-1).min(axis=-1)
    return clear & (gap >= m)


def first_waypoint(omap: ObstacleMap, x: FloatArray, goal: FloatArray,
                   margin: ArrayLike = 0.0) -> tuple[FloatArray, BoolArray]:
    """First point of the shortest free path x -> goal on the visibility graph -> ((N, 2), found (N,)).

    waypoint = goal if it is in sight, else c_a* with (a*, b*) = argmin_{a, b} cost(a, b).
    The agent's own sight lines (to the goal and to the corners) must pass the buildings'
    corners ``margin`` (N,) away: an agent inside the clearance band by a corner otherwise
    "sees" the next corner along a line that grazes the building, steps back out of it,
    sees the grown corner again and alternates between the two for ever (measured: two
    rovers held at a corner for 1,500 s of a coverage run).
    """
    m = np.broadcast_to(np.asarray(margin, dtype=np.float64), x.shape[:1])
    direct = in_sight(omap, x, goal, m)
    way = goal.copy()
    found = direct.copy()
    todo = np.flatnonzero(~direct)
    if todo.size == 0 or len(omap.corners) == 0:
        return way, found
    C = omap.corners
    xs, gs = x[todo], goal[todo]
    from_x = np.where(in_sight(omap, xs[:, None, :], C[None], m[todo, None]),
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


def detour_guidance(
    omap: ObstacleMap,
    x: ArrayLike,
    path: FloatArray,
    detour: ArrayLike,
    max_speed: float,
    reach: float,
    look_ahead: int | None = None,
    margin: float = 0.0,
    commit_all: bool = False,
) -> tuple[BoolArray, FloatArray, FloatArray]:
    """Which agents the planner steers, and where -> (active (N,), velocity (N, 2), detour (N, 2)).

    ``path`` (N, H+1, 2) is the controller's rollout (``rollout_path``). An agent is active
    while its rollout meets a building within ``look_ahead`` steps, or while it holds a
    committed detour goal; its velocity is then top speed towards the first waypoint round
    the buildings to the goal (the rows of inactive agents are zero).

    Why only the first ``look_ahead`` steps: the rollout is a 15 s forecast that the
    controller replans every tick. Acting on where it *would* meet a building 10 s from now
    replaced the controller's first control by a top-speed dash towards the far side of
    the building, every tick the tail of the rollout poked into it and not the next; agents
    in the middle of an attract region next to a building zig-zagged there, and that is
    what made the obstacle runs cover less evenly than the obstacle-free ones (measured on
    the coverage test's eight starts over 1,800 s: worst total variation 0.144 acting on
    the whole rollout, 0.098 acting on its first step; tests/planner/test_coverage.py).
    The part of the rollout beyond the look-ahead is the controller's business: by the time
    the agent gets there it has planned again.

    A goal is committed to only when the way round starts by moving away from it, as out of
    the pocket of a concave building: there a rollout that ends just short of the wall
    alternates "clear, go on" and "blocked, go round" and a memoryless agent dithers in the
    pocket. A committed goal is held, also over fresh ones, until the agent is within
    ``reach`` of it, sees it with its rollout clear, or its controller points away from it.
    Everywhere else the goal is fresh each tick, so the agent follows the controller as it
    changes its mind; holding every detour goal sends agents round and round a building
    whose far side always has the larger deficit.

    ``commit_all`` (unicycles) commits to every detour and holds it until the goal is
    reached or in sight: a unicycle's rollout starts along its heading, so one that has
    turned along a wall has a clear first step, follows its controller back into the wall,
    and turns away again; and whether its controller "points away" from the goal says as
    much about where it faces as about what it wants.
    """
    xa = np.asarray(x, dtype=np.float64)[:, :2]
    old = np.asarray(detour, dtype=np.float64)
    fresh, blocked = local_goal(omap, path, look_ahead=look_ahead)
    held = np.all(np.isfinite(old), axis=1)
    if held.any():
        h = np.flatnonzero(held)
        to_goal = old[h] - xa[h]
        intent = path[h, -1] - xa[h]
        arrived = np.linalg.norm(to_goal, axis=-1) <= reach
        seen = ~segments_blocked(omap, xa[h], old[h]) & ~blocked[h]
        turned = (np.sum(to_goal * intent, axis=-1) <= 0.0) & (not commit_all)
        held[h] = ~(arrived | seen | turned)
    # A held goal wins over a fresh one: the rollout of an agent on its way round keeps
    # poking into the walls it is rounding, and each poke would offer a worse goal.
    goal = np.where(held[:, None], old, np.where(blocked[:, None], fresh, np.nan))
    velocity = np.zeros_like(xa)
    active = np.zeros(xa.shape[0], dtype=bool)
    idx = np.flatnonzero(blocked | held)
    if idx.size == 0:
        return active, velocity, goal
    # Sight lines from the agent keep clear of the corners by ``margin``, or by 0.9 of the
    # agent's own distance to the buildings where it is closer than that.
    m = np.minimum(margin, 0.9 * edge_distance(omap, xa[idx])) if margin > 0 else 0.0
    way, found = first_waypoint(omap, xa[idx], goal[idx], m)
    d = way - xa[idx]
    dist = np.linalg.norm(d, axis=-1, keepdims=True)
    velocity[idx] = d * (max_speed / np.maximum(dist, _EPS))
    active[idx] = found & (dist[:, 0] > _EPS)
    # Commit only where the way round starts by moving away from the goal (the pocket of a
    # concave building); a detour round a corner follows the controller's goal as it sweeps.
    away = np.sum(d * (goal[idx] - xa[idx]), axis=-1) < 0.0
    keep = found & (held[idx] | away | commit_all)
    goal[idx] = np.where(keep[:, None], goal[idx], np.nan)
    return active, velocity, goal


def preferred_velocity(
    omap: ObstacleMap,
    x: ArrayLike,
    plan: ArrayLike,
    detour: ArrayLike,
    horizon_dt: float,
    max_speed: float,
    reach: float,
    look_ahead: int | None = None,
    margin: float = 0.0,
) -> tuple[FloatArray, FloatArray]:
    """What each single-integrator agent would like to do -> (velocity (N, 2), detour (N, 2)).

    The controller's first control while its rollout is clear for ``look_ahead`` steps (and
    no detour is held), else top speed towards the first waypoint round the buildings to
    the local goal (``detour_guidance``). ``detour`` holds each agent's committed goal (NaN:
    none), passed back in next tick like the controller's plan.
    """
    xa = np.asarray(x, dtype=np.float64)[:, :2]
    u0 = np.asarray(plan, dtype=np.float64)[:, 0]
    if omap.empty:  # no building to go round: the controller's first control, no detour held
        return u0.copy(), no_detour(xa.shape[0])
    path = rollout_path(xa, plan, horizon_dt, omap.lengths)
    active, toward, goal = detour_guidance(omap, xa, path, detour, max_speed, reach, look_ahead, margin)
    return np.where(active[:, None], toward, u0), goal


def preferred_controls(
    omap: ObstacleMap,
    x: ArrayLike,
    plan: ArrayLike,
    detour: ArrayLike,
    horizon_dt: float,
    dt: float,
    max_speed: float,
    max_turn_rate: float,
    reach: float,
    look_ahead: int | None = None,
    margin: float = 0.0,
) -> tuple[FloatArray, FloatArray]:
    """``preferred_velocity`` for unicycle agents -> (controls (N, 2) speed, turn rate; detour).

    x (N, 3) with the heading th. Following the controller, its first control. On a
    detour, the wanted direction psi becomes controls that face it and then drive:
        e = wrap(psi - th),   w = clip(e / dt, +-w_max),   v = v_max max(cos e, 0)
    (dead-beat on the heading: a turn that fits in one tick is done in one tick, without
    overshoot; the rover slows while it faces away and turns on the spot beyond 90 deg).
    """
    xa = np.asarray(x, dtype=np.float64)
    u0 = np.asarray(plan, dtype=np.float64)[:, 0]
    if omap.empty:  # no building to go round: the controller's first control, no detour held
        return u0.copy(), no_detour(xa.shape[0])
    path = rollout_path(xa, plan, horizon_dt, omap.lengths, dynamics="unicycle")
    active, toward, goal = detour_guidance(omap, xa, path, detour, max_speed, reach, look_ahead, margin,
                                           commit_all=True)
    psi = np.arctan2(toward[:, 1], toward[:, 0])
    e = np.angle(np.exp(1j * (psi - xa[:, 2])))
    turn = np.stack([max_speed * np.maximum(np.cos(e), 0.0), np.clip(e / dt, -max_turn_rate, max_turn_rate)], axis=-1)
    return np.where(active[:, None], turn, u0), goal


__all__ = [
    "detour_guidance", "first_waypoint", "in_sight", "local_goal", "no_detour", "preferred_controls",
    "preferred_velocity", "rollout_path",
]
