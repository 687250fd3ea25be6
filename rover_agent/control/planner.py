"""The local planner under the ergodic controller: buildings and other rovers, every tick.

The controller stays obstacle-agnostic. Each tick it hands over its plan, whose rollout says
where it would drive over the next ``H * horizon_dt`` seconds; this module turns that into one
command that enters no building and keeps every other rover outside a safety radius. What
the controller could not reach at once it asks for again later, because its statistics keep
the deficit; so coverage of the free ground recovers without the controller knowing why.

Which planner, and why. The paper's rovers ran RT-RRT* (Naderi, Rajamaki and Hamalainen,
2015) under the ergodic controller. This module follows instead the global dynamic window
approach (Brock and Khatib, 1999): a global path gives the direction, a dynamic window
(Fox, Burgard and Thrun, 1997) picks each tick's command among sampled admissible ones.
Brock and Khatib take the global part from a grid navigation function; here it is the
visibility graph (Lozano-Perez and Wesley, 1979), which for polygonal buildings gives the
exact shortest paths that RT-RRT*'s rewired tree only approaches as it keeps sampling.
Moving rovers enter the window as velocity obstacles (Fiorini and Shiller, 1998); RT-RRT*
handles them by re-planning its tree. The reasons not to grow RT-RRT*'s tree:
- it is per-agent state carried and grown between ticks, so it cannot be one vectorized
  computation over the leading agent axis that the simulator runs for thousands of rovers
  and the daemon for one; everything here is a fixed amount of array arithmetic per tick;
- its paths are random (they depend on the samples drawn), so two runs from the same state
  differ, and a path found is short only after enough rewiring; the graph is exact and
  deterministic, and built once per map;
- its real-time bound is a sampling budget per tick, not a bound on the answer's quality.
What is kept from the paper's interface: the controller's forward-simulated path is the
planner's goal, and the planner answers with one command per tick.

Guarantees (with the configuration's radii; "step" is what the vehicle drives in one tick):
- No step enters a building or leaves the field: each candidate is tested exactly (segment
  crossings and end point inside, no sampling), and a command that stays put (for a
  unicycle: turning on the spot) is always admissible, so a safe command always exists.
- Rovers of a team that all run this planner, once further apart than the safety radius,
  never come closer than it (tiers below), whatever their speeds and turns; for unicycles
  the radius is widened by the most an arc can stray from the straight step.
- If a free path round the (clearance-grown) buildings to the goal exists on the graph, the
  guidance finds its first waypoint; there is no path (``found`` False) only when the goal
  is sealed off, and the agent then follows its controller (safely).
- With no building within the look-ahead and no rover near, the command is the
  controller's, bit for bit: in free space the planner changes nothing.
- Bounded time: per agent and tick O(H E + V^2 + C M) operations (rollout steps H, building
  edges E, graph corners V, candidates C, neighbours M), no iteration to convergence;
  ``rover-agent bench`` reports ``planner_tick_ms`` (median, p95) against a 5 ms budget.
Not guaranteed: progress among moving rovers. Head-on pairs pass by a keep-right
convention, but a crowd can in principle hold a rover up; the ergodic layer, whose
statistics keep growing where it stands, then moves its goals.

Method, in two layers, both batched over a leading agent axis:

1. Guidance on the visibility graph. The nodes are the buildings' convex corners pushed out
   by a clearance; the edges are the straight segments between nodes that cross no building.
   Shortest node-to-node distances D (V, V) are solved once per map (Floyd-Warshall). Per
   tick only the agent's and the goal's sight lines are new, so the first waypoint of the
   shortest path is a closed-form minimum over node pairs:
       cost(a, b) = |x - c_a| + D_ab + |c_b - g|,  c_a seen from x, c_b seen from g
   (or |x - g| when g is in sight). The agent's own sight lines must pass the buildings'
   corners 0.9 of a clearance away (less where the agent itself is closer), so that one
   standing inside the clearance band does not aim along a line grazing the building. The goal g
   comes from the controller's rollout:
   its first free point past the first blocked segment or, when the rollout ends inside a
   building, the first free point further along its last direction. The planner acts only
   when the rollout meets a building within ``look_ahead_s`` (one rollout step by default):
   the rest of the rollout is a forecast the controller replans every tick, and acting on
   it made agents beside a building zig-zag (``detour_guidance`` has the measurements).
   While the planner does not act, the preferred command is the controller's first one.
   One piece of state, passed in and returned like the controller's plan: a detour goal an
   agent has committed to (``detour_guidance`` says when and why). It breaks the local
   minimum of a concave building, where a memoryless planner dithers in the pocket.

2. The dynamic window for the tick itself. Single integrator: candidates u_c are the
   preferred velocity, a ring of headings at a few speeds, and standing still; the step is
   x -> x + u_c dt. Unicycle: candidates are (speed, turn rate) pairs within the limits
   (the preferred pair, a grid, turning on the spot); the step is both what the integrator
   drives (straight along the heading) and the arc of constant speed and turn rate, and the
   safety radius grows by the most the two can differ (``unicycle_sweep``). A candidate must
   stay in the field and cross no building edge. Against each neighbour j, at d_j = p_j - x
   with known velocity v_j and the candidate's step velocity u_c:
       approach_c = min_j min_{t in [0, dt]} |d_j + (v_j - u_c) t|      (it keeps its velocity)
       worst_c    = min_j |d_j - u_c dt| - v_max dt                     (it does anything)
   and receding_c: for every neighbour closer than r + 2 v_max dt (where no step can keep
   worst_c >= r), the step does not close in on it, s_c . d_j <= 0. Tier 0: approach_c and
   worst_c at least the safety radius r; tier 1: approach_c >= r and receding; tier 2
   (neighbours whose known velocities bring them too close already): receding, the largest
   approach_c; tiers 3 and 4 (approach_c >= r only; neither) are never needed, since
   standing still recedes from everyone. Within tiers 0, 1 and 3 the candidate nearest the
   preference wins, plus a velocity-obstacle
   penalty that grows as the time to reach r + 2 v_max dt of a neighbour falls below
   ``time_horizon`` (closing speed ranks candidates once inside that radius), so rovers give
   way before the hard check bites. A preference aimed into a close neighbour's disc is
   first turned to pass it on the right (``keep_right``), as both rovers of a head-on pair
   do, so they pass rather than hold each other up. The preference itself is scored first, alone: when it
   is tier 0 with no penalty nothing can beat it, and the other candidates are skipped.
   No two rovers of a team that all run this planner come closer than r once apart by r:
   a pair further than r + 2 v_max dt apart stays beyond r because either one's worst_c
   says so, whatever the other does within v_max; a closer pair does not close in, since
   |d + s_j - s_i|^2 = |d|^2 + 2 d . (s_j - s_i) + |s_j - s_i|^2 >= |d|^2 when both steps recede.

Coordinates are field metres (east, north) from the south-west corner; polygons are lists of
corners in either winding order.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .dynamic_window import (
    candidate_controls,
    candidate_velocities,
    closest_approach,
    could_meet,
    keep_right,
    nearest_neighbours,
    safe_controls,
    safe_velocity,
    time_to_collision,
    unicycle_sweep,
)
from .obstacle_map import (
    _EPS,
    ObstacleMap,
    PlannerConfig,
    _in_box,
    edge_distance,
    inside,
    obstacle_map,
    segments_blocked,
)

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

# ----------------------------------------------------------------------------- guidance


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
    dynamics: str = "single_integrator",
    max_turn_rate: float = 1.5,
) -> tuple[FloatArray, FloatArray]:
    """One planner tick for N agents -> (safe command (N, 2), detour (N, 2)).

    plan (N, H, 2) is the controller's new plan; apply the command in place of
    ``plan[:, 0]`` and pass the detour back next tick (``no_detour`` to start; None means
    no agent is committed to a detour). Single integrator (the default): the command is a
    velocity. ``dynamics="unicycle"``: x is (N, 3) with the heading, the plan and the
    command are (speed, turn rate), and the turn rate is limited to ``max_turn_rate``.
    """
    cfg = cfg or PlannerConfig()
    xa = np.asarray(x, dtype=np.float64)
    state = no_detour(xa.shape[0]) if detour is None else detour
    reach = max(2.0 * cfg.clearance, max_speed * horizon_dt)
    ahead = cfg.look_ahead_steps(horizon_dt)
    margin = 0.9 * cfg.clearance  # most of the way out to the graph's corners
    if dynamics == "unicycle":
        u_pref, state = preferred_controls(omap, xa, plan, state, horizon_dt, dt, max_speed, max_turn_rate, reach, ahead,
                                           margin)
        return safe_controls(omap, xa, u_pref, neighbour_pos, neighbour_vel, dt, max_speed, max_turn_rate, cfg), state
    if dynamics != "single_integrator":
        raise ValueError(f"unknown dynamics {dynamics!r}")
    v_pref, state = preferred_velocity(omap, xa[:, :2], plan, state, horizon_dt, max_speed, reach, ahead, margin)
    return safe_velocity(omap, xa[:, :2], v_pref, neighbour_pos, neighbour_vel, dt, max_speed, cfg), state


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


def benchmark_case(n_neighbours: int = 8, seed: int = 0) -> dict[str, object]:
    """A representative single-agent tick (keyword arguments of ``plan_velocity``).

    A 100 m field with six buildings (four rectangles, two hexagons), the agent's rollout
    running through one of them from its first step on (so the tick takes the detour: the
    guidance on the graph as well as the candidate check), and ``n_neighbours`` rovers
    around it.
    """
    rng = np.random.default_rng(seed)
    L = np.array([100.0, 100.0])
    rects = [(20, 35, 20, 45), (55, 75, 10, 25), (60, 80, 55, 70), (25, 40, 65, 85)]
    polys: list[FloatArray] = [np.array([[a, c], [b, c], [b, d], [a, d]], dtype=float) for a, b, c, d in rects]
    ang = np.arange(6) * np.pi / 3
    for cx, cy in ((50.0, 50.0), (85.0, 35.0)):
        polys.append(np.stack([cx + 6 * np.cos(ang), cy + 6 * np.sin(ang)], axis=-1))
    omap = obstacle_map(polys, L, clearance=1.0)
    x = np.array([[18.5, 30.0]])  # 1.5 m west of the first building
    plan = np.tile([[[1.0, 0.1]]], (1, 15, 1)) * 2.0  # heads east straight through a building
    ang_n = rng.uniform(0, 2 * np.pi, n_neighbours)
    rad_n = rng.uniform(3.0, 12.0, n_neighbours)
    pos = x[0] + np.stack([rad_n * np.cos(ang_n), rad_n * np.sin(ang_n)], axis=-1)
    vel = rng.normal(0.0, 1.0, (n_neighbours, 2))
    return {"omap": omap, "x": x, "plan": plan, "neighbour_pos": pos[None], "neighbour_vel": vel[None],
            "dt": 0.1, "horizon_dt": 1.0, "max_speed": 2.0}


__all__ = [
    "ObstacleMap", "PlannerConfig", "benchmark_case", "candidate_controls", "candidate_velocities", "closest_approach",
    "could_meet",
    "detour_guidance", "edge_distance", "first_waypoint", "free_mask", "in_sight", "inside", "keep_right", "local_goal",
    "nearest_neighbours", "no_detour", "obstacle_map", "plan_velocity", "preferred_controls", "preferred_velocity",
    "reachable_mask", "reachable_target", "rollout_path", "safe_controls", "safe_velocity", "segments_blocked",
    "time_to_collision", "unicycle_sweep",
]
