"""The dynamic window of the local planner: one safe command per agent and tick.

Candidates around the preferred command (a ring of headings at a few speeds and standing still
for a single integrator; (speed, turn rate) pairs for a unicycle) are scored against the
buildings (exact segment tests) and the neighbouring rovers as velocity obstacles, in the
tiers the planner's docstring (``control.planner``) states and proves; the best admissible one
is the command. Pure numpy, batched over agents and candidates.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .obstacle_map import _EPS, ObstacleMap, PlannerConfig, _in_box, edge_distance, inside, segments_blocked

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


def could_meet(rel_pos: ArrayLike, rel_vel: ArrayLike, radius: float, speed: float, horizon: float) -> BoolArray:
    """Whether a neighbour at d = p_j - x moving at v_j can come within ``radius`` of an agent
    that moves at any velocity up to ``speed``, within ``horizon`` seconds -> (...,).

    That is: some t in [0, horizon] has |d + v_j t| <= radius + speed t (the agent can close
    at most ``speed`` t of the gap by then). With g(t) = |d + v t|^2 - (r + s t)^2
    = a t^2 + 2 b t + c, a = |v|^2 - s^2, b = d . v - r s, c = |d|^2 - r^2 (both sides of the
    inequality are non-negative, so squaring keeps it), the minimum of g over the interval
    is at an end or, for a > 0, at t* = -b / a. A neighbour for which this is False can
    change no candidate's score in the dynamic window: its distance stays above r + s t, so
    no candidate step gets within the safety radius, no time to collision falls inside the
    velocity-obstacle look-ahead, and it is beyond the radius where steps must recede.
    """
    d = np.asarray(rel_pos, dtype=np.float64)
    v = np.asarray(rel_vel, dtype=np.float64)
    r = radius * (1.0 + 1e-9) + 1e-9  # on the boundary counts as meeting
    # Per component rather than sums over a last axis of two: the same arithmetic in fewer
    # numpy calls (this runs every tick, on a handful of neighbours, where calls are the cost).
    dx, dy, vx, vy = d[..., 0], d[..., 1], v[..., 0], v[..., 1]
    a = (vx * vx + vy * vy) - speed * speed
    b = (dx * vx + dy * vy) - r * speed
    c = (dx * dx + dy * dy) - r * r
    end = a * horizon * horizon + 2.0 * b * horizon + c
    inner = (a > 0.0) & (b < 0.0) & (-b < a * horizon) & (a * c <= b * b)
    return np.asarray((c <= 0.0) | (end <= 0.0) | inner, dtype=np.bool_)


def nearest_neighbours(positions: ArrayLike, velocities: ArrayLike, k: int,
                       valid: ArrayLike | None = None, *,
                       teams: ArrayLike | None = None) -> tuple[FloatArray, FloatArray]:
    """For each of N team members its k nearest others -> positions, velocities (N, k, 2).

    Absent slots (fewer than k others, or invalid ones such as disabled rovers) are NaN.
    ``teams`` (N,) labels, if given, keep each agent to its own team's members (several
    independent teams simulated in one batch).
    """
    p = np.asarray(positions, dtype=np.float64)[:, :2]
    v = np.asarray(velocities, dtype=np.float64)
    N = p.shape[0]
    ok = np.ones(N, dtype=bool) if valid is None else np.asarray(valid, dtype=bool)
    k = min(k, N - 1)
    if k <= 0:
        return np.full((N, 0, 2), np.nan), np.full((N, 0, 2), np.nan)
    d2 = np.sum((p[:, None, :] - p[None, :, :]) ** 2, axis=-1)
    d2[np.arange(N), np.arange(N)] = np.inf
    d2[:, ~ok] = np.inf
    if teams is not None:
        label = np.asarray(teams)
        d2[label[:, None] != label[None, :]] = np.inf
    d2 = np.where(np.isnan(d2), np.inf, d2)
    nearest = np.argpartition(d2, k - 1, axis=1)[:, :k] if k < N - 1 else np.argsort(d2, axis=1)[:, :k]
    absent = ~np.isfinite(np.take_along_axis(d2, nearest, axis=1))
    pos = np.where(absent[..., None], np.nan, p[nearest])
    vel = np.where(absent[..., None], np.nan, v[nearest])
    return pos, vel


def candidate_count(cfg: PlannerConfig) -> int:
    """C of ``candidate_velocities``: the preference, the ring, standing still (the last)."""
    return 2 + cfg.headings * len(cfg.speeds)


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
    dx, dy, wx, wy = rel_pos[..., 0], rel_pos[..., 1], rel_vel[..., 0], rel_vel[..., 1]
    return _closest_approach(dx, dy, wx, wy, dx * wx + dy * wy, wx * wx + wy * wy, dt)


def time_to_collision(rel_pos: FloatArray, rel_vel: FloatArray, radius: float) -> FloatArray:
    """First t >= 0 with |d + w t| = radius (inf if never; 0 if already closer) -> (...,).

    |w|^2 t^2 + 2 (d . w) t + |d|^2 - radius^2 = 0, smaller root.
    """
    dx, dy, wx, wy = rel_pos[..., 0], rel_pos[..., 1], rel_vel[..., 0], rel_vel[..., 1]
    return _time_to_collision(dx * dx + dy * dy, dx * wx + dy * wy, wx * wx + wy * wy, radius)


# The two above on x and y components with the dot products given: the dynamic window has
# them already (it needs them for other terms too), and on a daemon's few neighbours each
# numpy call saved is time saved.
def _closest_approach(dx: FloatArray, dy: FloatArray, wx: FloatArray, wy: FloatArray, dw: FloatArray, ww: FloatArray,
                      dt: float) -> FloatArray:
    t = np.minimum(np.maximum(-dw / np.maximum(ww, _EPS), 0.0), dt)
    ex, ey = dx + wx * t, dy + wy * t
    return np.sqrt(ex * ex + ey * ey)


def _time_to_collision(dd: FloatArray, dw: FloatArray, ww: FloatArray, radius: float) -> FloatArray:
    c = dd - radius**2
    disc = dw * dw - ww * c
    approaching = (dw < 0) & (disc > 0) & (ww > _EPS)
    t = (-dw - np.sqrt(np.maximum(disc, 0.0))) / np.maximum(ww, _EPS)
    return np.where(c <= 0, 0.0, np.where(approaching, t, np.inf))


class _Near(NamedTuple):
    """The neighbours as the dynamic window sees them, made once per tick for every agent.

    They depend on where the agent and its neighbours are, not on the candidate, while the
    window scores the preference alone and then (where it does not win outright) every
    candidate: computing them once spares that second pass the gating and the distances.
    ``busy`` (N,) the agents with any neighbour that could come within the planning radius
    (``could_meet``); dx, dy (N, 1, M) the offsets p_j - x, 1e9 where absent; vx, vy (N, 1, M)
    the neighbours' velocities, 0 where absent; dd, dist (N, 1, M) |d|^2 and |d|.
    """

    busy: BoolArray
    dx: FloatArray
    dy: FloatArray
    vx: FloatArray
    vy: FloatArray
    dd: FloatArray
    dist: FloatArray


def _near(x: FloatArray, P: FloatArray, V: FloatArray, r_plan: float, max_speed: float, horizon: float) -> _Near | None:
    """The neighbours that matter to the dynamic window of agents x (N, 2), or None if none does."""
    if not P.size:
        return None
    d = P - x[:, None, :]
    # (N, M): neither position nor velocity absent
    known: BoolArray = np.logical_and(np.isfinite(d).all(axis=-1), np.isfinite(V).all(axis=-1))
    k2 = known[..., None]
    present = np.logical_and(known, could_meet(np.where(k2, d, 1e9), np.where(k2, V, 0.0), r_plan, max_speed, horizon))
    busy = np.asarray(present.any(axis=1), dtype=np.bool_)
    if not busy.any():
        return None
    pr = present[:, None, :]
    dx = np.where(pr, d[:, None, :, 0], 1e9)
    dy = np.where(pr, d[:, None, :, 1], 1e9)
    dd = dx * dx + dy * dy
    return _Near(busy, dx, dy, np.where(pr, V[:, None, :, 0], 0.0), np.where(pr, V[:, None, :, 1], 0.0), dd, np.sqrt(dd))


def _scores(
    omap: ObstacleMap,
    x: FloatArray,
    step: FloatArray,
    sweep: FloatArray,
    cost: FloatArray,
    still: BoolArray,
    near: _Near | None,
    agents: NDArray[np.int64],
    dt: float,
    max_speed: float,
    cfg: PlannerConfig,
    slack: float,
) -> FloatArray:
    """Score (n, C) of candidate ticks (lower wins, inf inadmissible): tier * 1e12 + cost.

    x (n, 2); step (n, C, 2) each candidate's displacement over the tick, as straight as the
    vehicle drives it; sweep (n, C, S, 2) the points it passes after x (its end included),
    checked against the buildings as a polyline; cost (n, C) distance from the preference;
    still (n, C) or (C,) the candidates that stay put (always admissible: turning on the
    spot enters nothing); ``near`` the neighbours of every agent (``_near``), of which these
    are rows ``agents``.
    ``slack`` is how far the driven path may stray from the straight step (0 for a single
    integrator): it is added to the safety radius.

    The rover-rover part is written per component (x and y arrays) rather than with norms
    and sums over a last axis of two: for the one agent of a daemon and a few neighbours
    every array is tiny and the time is numpy's per-call cost, so fewer, plainer calls are
    what make it cheaper. The arithmetic is the same, operation for operation, so the
    scores are the same bit for bit.
    """
    wall_ok = np.all(_in_box(sweep, omap.lengths), axis=-1)
    if not omap.empty:
        # Only agents within one step of an edge can reach one.
        close = np.flatnonzero(edge_distance(omap, x) <= max_speed * dt * (1.0 + 1e-6) + slack + 1e-9)
        if close.size:
            q = np.concatenate([np.broadcast_to(x[close, None, None, :], (close.size, sweep.shape[1], 1, 2)),
                                sweep[close]], axis=2)
            wall_ok[close] &= ~segments_blocked(omap, q[:, :, :-1], q[:, :, 1:]).any(axis=-1) & ~inside(omap, q[:, :, -1])
    wall_ok |= still  # standing still enters nothing
    if near is None:
        return np.where(wall_ok, cost, np.inf)
    # Only rovers that could come within r_plan during the look-ahead (or this tick)
    # change a score (``could_meet`` says why); an agent with none keeps its cost.
    busy = np.flatnonzero(near.busy[agents])
    if not busy.size:
        return np.where(wall_ok, cost, np.inf)
    tier = np.zeros(cost.shape)
    cost = cost.copy()
    # Either of two rovers may stray from its straight step by ``slack``.
    r_safe = cfg.safety_radius + 2.0 * slack
    r_plan = r_safe + 2.0 * max_speed * dt
    rows = agents[busy]
    dx, dy, dd, dist = near.dx[rows], near.dy[rows], near.dd[rows], near.dist[rows]  # (b, 1, M)
    sx, sy = step[busy, :, None, 0], step[busy, :, None, 1]  # (b, C, 1)
    wx = near.vx[rows] - sx / dt  # (b, C, M): the neighbour's velocity relative to the candidate's
    wy = near.vy[rows] - sy / dt
    ww = wx * wx + wy * wy
    dw = dx * wx + dy * wy
    # Closest approach within the tick, each neighbour keeping its velocity.
    approach = _closest_approach(dx, dy, wx, wy, dw, ww, dt).min(axis=-1)  # (b, C)
    # Whatever a neighbour does within its top speed, it ends the tick within
    # max_speed dt of where it is now: |x + u dt - p_j| - max_speed dt is the worst gap.
    gx, gy = dx - sx, dy - sy
    worst = (np.sqrt(gx * gx + gy * gy) - max_speed * dt).min(axis=-1)
    ttc = _time_to_collision(dd, dw, ww, r_plan)
    urgency = np.clip(1.0 - ttc / cfg.time_horizon, 0.0, 1.0)
    # Already inside the planning radius every candidate "collides" at t = 0; rank
    # them by closing speed instead, so moving apart costs nothing and the two
    # rovers do not hold each other in place.
    closing = -dw / np.maximum(dist, _EPS) / (2.0 * max_speed)
    inner = dist <= r_plan
    urgency = np.where(inner, np.clip(closing, 0.0, 1.0), urgency)
    c = cost[busy] + cfg.avoid_weight * max_speed**2 * np.sum(urgency**2, axis=-1)
    r = r_safe
    # Closer than r_plan no step keeps worst >= r for sure (a unicycle cannot even
    # back straight off); there a step that does not close in on the neighbour's
    # current position (step . d_j <= 0) is what a team can rely on: if both of two
    # rovers take such steps, |d + s_j - s_i|^2 = |d|^2 + 2 d . (s_j - s_i) + ... >= |d|^2
    # all through the tick, so a pair never closes below where it stands.
    receding = np.all(~inner | (sx * dx + sy * dy <= 0.0), axis=-1)  # (b, C)
    t = np.where(approach >= r, np.where(worst >= r, 0.0, np.where(receding, 1.0, 3.0)),
                 np.where(receding, 2.0, 4.0))
    # Where the neighbours' known velocities already bring them too close: the
    # largest closest approach (receding steps first; then whatever the preference).
    cost[busy] = np.where(t == 2.0, -approach, np.where(t == 4.0, -np.minimum(approach, worst), c))
    tier[busy] = t
    return np.where(wall_ok, tier * 1e12 + cost, np.inf)


def _choose(score_fn: Callable[[NDArray[np.int64], NDArray[np.int64]], FloatArray], n: int,
            n_candidates: int) -> NDArray[np.int64]:
    """argmin of ``score_fn(agents, candidates)`` per agent, trying candidate 0 alone first.

    Candidate 0 is the preference (cost 0). Where it is admissible at tier 0 with no
    collision penalty its score is 0, the least any candidate can have, so it wins and
    the other candidates need not be scored: most ticks of most agents end here.
    """
    best = np.zeros(n, dtype=np.int64)
    first = score_fn(np.arange(n), np.arange(1))[:, 0]
    rest = np.flatnonzero(~(first <= 0.0))
    if rest.size:
        best[rest] = np.argmin(score_fn(rest, np.arange(n_candidates)), axis=1)
    return best


def keep_right(x: FloatArray, v_pref: FloatArray, neighbour_pos: FloatArray, radius: float) -> FloatArray:
    """Preferences aimed into a close neighbour's disc, turned to pass it on the right -> (N, 2).

    For the nearest neighbour within 2 ``radius`` at d = p_j - x, with psi the angle from the
    preference to d and beta = asin(min(1, radius / |d|)) the half-angle the disc subtends:
    if |psi| < beta the preference turns to the heading angle(d) - beta, same speed. Two
    rovers meeting head-on each turn right and pass; scoring candidates by closeness to the
    preference alone leaves both standing still, each its own best option while the other
    blocks the way (measured: two rovers held at a building's corner for good).
    """
    P = np.asarray(neighbour_pos, dtype=np.float64)
    if P.size == 0:
        return v_pref
    d = P - x[:, None, :]
    dist = np.linalg.norm(d, axis=-1)
    dist = np.where(np.isfinite(dist), dist, np.inf)
    close = dist <= 2.0 * radius
    if not close.any():
        return v_pref  # nobody near enough to pass: every preference stands
    j = np.argmin(dist, axis=1)
    rows = np.arange(x.shape[0])
    dj, rj = d[rows, j], dist[rows, j]
    speed = np.linalg.norm(v_pref, axis=-1)
    ang_d = np.arctan2(dj[:, 1], dj[:, 0])
    psi = np.angle(np.exp(1j * (ang_d - np.arctan2(v_pref[:, 1], v_pref[:, 0]))))
    beta = np.arcsin(np.minimum(1.0, radius / np.maximum(rj, _EPS)))
    turn = (rj <= 2.0 * radius) & (np.abs(psi) < beta) & (speed > _EPS)
    heading = ang_d - beta
    turned = speed[:, None] * np.stack([np.cos(heading), np.sin(heading)], axis=-1)
    return np.where(turn[:, None], turned, v_pref)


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
    P = np.asarray(neighbour_pos, dtype=np.float64)
    vp = keep_right(xa, vp, P, cfg.safety_radius + 2.0 * max_speed * dt)
    V = np.asarray(neighbour_vel, dtype=np.float64)
    C = candidate_count(cfg)
    near = _near(xa, P, V, cfg.safety_radius + 2.0 * max_speed * dt, max_speed, max(cfg.time_horizon, dt))
    # The ring is made only when some preference does not win outright (most ticks it does).
    ring: list[FloatArray] = []

    def candidates(agents: NDArray[np.int64], cands: NDArray[np.int64]) -> FloatArray:
        if cands.shape[0] == 1 and cands[0] == 0:
            return vp[agents, None, :]
        if not ring:
            ring.append(candidate_velocities(vp, max_speed, cfg))
        return ring[0][agents][:, cands]

    def score(agents: NDArray[np.int64], cands: NDArray[np.int64]) -> FloatArray:
        u = candidates(agents, cands)
        still = cands == C - 1
        cost = np.sum((u - vp[agents, None, :]) ** 2, axis=-1)
        return _scores(omap, xa[agents], u * dt, xa[agents, None, None, :] + u[:, :, None, :] * dt, cost, still,
                       near, agents, dt, max_speed, cfg, 0.0)

    best = _choose(score, xa.shape[0], C)
    return ring[0][np.arange(xa.shape[0]), best] if ring else vp.copy()


def candidate_controls(u_pref: FloatArray, max_speed: float, max_turn_rate: float, cfg: PlannerConfig) -> FloatArray:
    """(N, C, 2) unicycle candidates (speed, turn rate): the preference, then a grid.

    Speeds: the ring speeds forward, half the slowest in reverse, and 0; turn rates:
    ``headings // 2 + 1`` values evenly over [-w_max, w_max] (0 included for an odd count).
    Every speed-0 candidate turns on the spot and so enters nothing.
    """
    N = u_pref.shape[0]
    speeds = max_speed * np.concatenate([np.asarray(cfg.speeds), [-0.5 * min(cfg.speeds), 0.0]])
    turns = np.linspace(-max_turn_rate, max_turn_rate, cfg.headings // 2 + 1)
    grid = np.stack(np.meshgrid(speeds, turns, indexing="ij"), axis=-1).reshape(-1, 2)
    return np.concatenate([u_pref[:, None], np.broadcast_to(grid, (N, *grid.shape))], axis=1)


def unicycle_sweep(x: FloatArray, controls: FloatArray, dt: float, samples: int = 4) -> tuple[FloatArray, FloatArray, float]:
    """What a unicycle drives in one tick -> (step (..., 2), sweep (..., samples + 1, 2), slack).

    x (N, 3); controls (N, C, 2). Two paths count as driven: the simulator's integrator
    moves straight along the current heading, x + v dt (cos th, sin th), and a vehicle
    holding (v, w) drives the arc x(s) = x + (v / w) (sin(th + w s) - sin th,
    cos th - cos(th + w s)). ``sweep`` holds the arc at ``samples`` points (its end last
    but one) and the straight end last, so the polyline x -> arc -> straight end covers
    both; ``step`` is the straight one. ``slack`` bounds how far either strays from the
    straight step: |v| dt sin(|w| dt) <= v_max dt min(1, w_max dt), added to the safety radius.
    """
    v, w = controls[..., 0], controls[..., 1]
    th = x[:, None, 2]
    s = dt * np.arange(1, samples + 1) / samples  # (S,)
    phi = th[..., None] + w[..., None] * s  # (N, C, S)
    small = np.abs(w) < 1e-9
    ws = np.where(small, 1.0, w)[..., None]
    arc_x = np.where(small[..., None], v[..., None] * s * np.cos(th[..., None]),
                     v[..., None] * (np.sin(phi) - np.sin(th[..., None])) / ws)
    arc_y = np.where(small[..., None], v[..., None] * s * np.sin(th[..., None]),
                     v[..., None] * (np.cos(th[..., None]) - np.cos(phi)) / ws)
    arc = x[:, None, None, :2] + np.stack([arc_x, arc_y], axis=-1)  # (N, C, S, 2)
    step = (v * dt)[..., None] * np.stack([np.cos(th), np.sin(th)], axis=-1)
    sweep = np.concatenate([arc, (x[:, None, :2] + step)[:, :, None, :]], axis=2)
    slack = float(np.max(np.abs(v), initial=0.0) * dt * min(1.0, float(np.max(np.abs(w), initial=0.0)) * dt))
    return step, sweep, slack


def safe_controls(
    omap: ObstacleMap,
    x: ArrayLike,
    u_pref: ArrayLike,
    neighbour_pos: ArrayLike,
    neighbour_vel: ArrayLike,
    dt: float,
    max_speed: float,
    max_turn_rate: float,
    cfg: PlannerConfig,
) -> FloatArray:
    """``safe_velocity`` for unicycle agents: admissible (speed, turn rate) nearest u_pref -> (N, 2).

    x (N, 3). The candidates are controls; each is checked on the path the vehicle drives
    with it (``unicycle_sweep``), against buildings and neighbours alike; the preference
    distance is ((v - v_p) / v_max)^2 + ((w - w_p) / w_max)^2, times v_max^2 so the
    collision penalty weighs as for the single integrator.
    """
    xa = np.asarray(x, dtype=np.float64)
    up = np.asarray(u_pref, dtype=np.float64).copy()
    up[:, 0] = np.clip(up[:, 0], -max_speed, max_speed)
    up[:, 1] = np.clip(up[:, 1], -max_turn_rate, max_turn_rate)
    P = np.asarray(neighbour_pos, dtype=np.float64)
    V = np.asarray(neighbour_vel, dtype=np.float64)
    scale = np.array([1.0, max_speed / max_turn_rate])
    _, _, slack = unicycle_sweep(xa[:1], np.array([[[max_speed, max_turn_rate]]]), dt)
    # Keep right, as the single integrator does, on the direction the preference drives:
    # turn towards the kept-right direction (forwards, or backwards when reversing).
    th = xa[:, 2]
    motion = up[:, :1] * np.stack([np.cos(th), np.sin(th)], axis=-1)
    kept = keep_right(xa[:, :2], motion, P, cfg.safety_radius + 2.0 * slack + 2.0 * max_speed * dt)
    moved = np.any(kept != motion, axis=-1)
    if moved.any():
        face = np.arctan2(kept[:, 1], kept[:, 0]) + np.where(up[:, 0] < 0, np.pi, 0.0)
        e = np.angle(np.exp(1j * (face - th)))
        up = np.where(moved[:, None], np.stack([up[:, 0] * np.maximum(np.cos(e), 0.0),
                                                np.clip(e / dt, -max_turn_rate, max_turn_rate)], axis=-1), up)
    U = candidate_controls(up, max_speed, max_turn_rate, cfg)
    near = _near(xa[:, :2], P, V, cfg.safety_radius + 2.0 * slack + 2.0 * max_speed * dt, max_speed,
                 max(cfg.time_horizon, dt))

    def score(agents: NDArray[np.int64], cands: NDArray[np.int64]) -> FloatArray:
        u = U[agents][:, cands]
        step, sweep, _ = unicycle_sweep(xa[agents], u, dt)
        cost = np.sum(((u - up[agents, None, :]) * scale) ** 2, axis=-1)
        return _scores(omap, xa[agents, :2], step, sweep, cost, u[..., 0] == 0.0, near, agents, dt,
                       max_speed, cfg, slack)

    best = _choose(score, xa.shape[0], U.shape[1])
    return U[np.arange(U.shape[0]), best]
