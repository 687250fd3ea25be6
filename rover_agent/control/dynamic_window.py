"""The dynamic window of the local planner: one safe command per agent and tick.

Candidates around the preferred command (a ring of headings at a few speeds and standing still
for a single integrator; (speed, turn rate) pairs for a unicycle) are scored against the
buildings (exact segment tests) and the neighbouring rovers as velocity obstacles, in the
tiers the planner's docstring (``control.planner``) states and proves; the best admissible one
is the command. How two moving discs meet (gating, closest approach, time to collision) is
``encounter``'s. Pure numpy, batched over agents and candidates.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .encounter import FLOAT_GATE, closest_approach_sq_parts, could_meet, could_meet_one, time_to_collision_parts
from .keep_right import keep_right
from .obstacle_map import _EPS, ObstacleMap, PlannerConfig, _in_box, edge_distance, inside, segments_blocked

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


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
    """(N, C, 2): the preferred velocity, a ring of headings (aligned with it) at each speed, 0.

    Ring candidate (s, a) is s max_speed (cos, sin)(heading + 2 pi a / A), speed-major.
    """
    N, A = v_pref.shape[0], cfg.headings
    heading = np.arctan2(v_pref[:, 1], v_pref[:, 0])  # (N,)
    angles = heading[:, None] + _ring_offsets(A)  # (N, A)
    speeds = max_speed * _ring_speeds(cfg.speeds)  # (S, 1)
    out = np.zeros((N, candidate_count(cfg), 2))
    out[:, 0] = v_pref
    out[:, 1:-1, 0] = (speeds * np.cos(angles)[:, None, :]).reshape(N, -1)
    out[:, 1:-1, 1] = (speeds * np.sin(angles)[:, None, :]).reshape(N, -1)
    return out


@functools.lru_cache(maxsize=8)
def _ring_speeds(speeds: tuple[float, ...]) -> FloatArray:
    """The ring's speed fractions as a column (S, 1), made once per configuration."""
    column: FloatArray = np.asarray(speeds, dtype=np.float64)[:, None]
    column.setflags(write=False)
    return column


@functools.lru_cache(maxsize=8)
def _ring_offsets(headings: int) -> FloatArray:
    """2 pi a / A for a = 0..A-1: the ring's headings relative to the preference's."""
    offsets: FloatArray = 2.0 * np.pi * np.arange(headings) / headings
    offsets.setflags(write=False)
    return offsets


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

    def rows(self, agents: NDArray[np.int64]) -> _Near:
        """The neighbours of agents ``agents`` only."""
        return _Near(self.busy[agents], self.dx[agents], self.dy[agents], self.vx[agents], self.vy[agents],
                     self.dd[agents], self.dist[agents])




def _near(x: FloatArray, P: FloatArray, V: FloatArray, r_plan: float, max_speed: float, horizon: float) -> _Near | None:
    """The neighbours that matter to the dynamic window of agents x (N, 2), or None if none does.

    Absent rows are masked only when there are any: a daemon's neighbours are all known
    and, having passed the same ``could_meet`` test before they were handed over (all but
    those only within the keep-right band), mostly present, and masking with an all-true
    mask is a copy. A single agent's few neighbours (a daemon's) are tested one by one in
    plain floats (``_present_one``), the same answer as the array test for a fraction of
    its numpy calls.
    """
    if not P.size:
        return None
    d = P - x[:, None, :]
    if x.shape[0] == 1 and P.shape[1] <= FLOAT_GATE:
        present = _present_one(x, P, V, r_plan, max_speed, horizon)
        if present is None:
            return None
        busy = np.ones(1, dtype=np.bool_)
    else:
        if np.isfinite(d).all() and np.isfinite(V).all():
            present = could_meet(d, V, r_plan, max_speed, horizon)
        else:
            # (N, M): neither position nor velocity absent
            known: BoolArray = np.logical_and(np.isfinite(d).all(axis=-1), np.isfinite(V).all(axis=-1))
            k2 = known[..., None]
            present = np.logical_and(known, could_meet(np.where(k2, d, 1e9), np.where(k2, V, 0.0), r_plan, max_speed,
                                                       horizon))
        busy = np.asarray(present.any(axis=1), dtype=np.bool_)
        if not busy.any():
            return None
    if present.all():
        dx, dy = d[:, None, :, 0], d[:, None, :, 1]
        vx, vy = V[:, None, :, 0], V[:, None, :, 1]
    else:
        pr = present[:, None, :]
        dx = np.where(pr, d[:, None, :, 0], 1e9)
        dy = np.where(pr, d[:, None, :, 1], 1e9)
        vx = np.where(pr, V[:, None, :, 0], 0.0)
        vy = np.where(pr, V[:, None, :, 1], 0.0)
    dd = dx * dx + dy * dy
    return _Near(busy, dx, dy, vx, vy, dd, np.sqrt(dd))


def _present_one(x: FloatArray, P: FloatArray, V: FloatArray, r_plan: float, max_speed: float,
                 horizon: float) -> BoolArray | None:
    """``_near``'s mask (1, M) for one agent, None if no neighbour is present: known (every
    coordinate finite) and ``could_meet``, which ``could_meet_one`` answers bit for bit as the
    array form does, on offsets p_j - x rounded as the array's subtraction rounds them."""
    hx, hy = x[0].tolist()
    flags: list[bool] = []
    for (px, py), (vx, vy) in zip(P[0].tolist(), V[0].tolist()):
        dx, dy = px - hx, py - hy
        known = math.isfinite(dx) and math.isfinite(dy) and math.isfinite(vx) and math.isfinite(vy)
        flags.append(known and could_meet_one(dx, dy, vx, vy, r_plan, max_speed, horizon))
    if not any(flags):
        return None
    return np.array([flags], dtype=np.bool_)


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
    scores are the same bit for bit. For the same reason reductions call the ufunc's
    ``reduce`` itself (``np.minimum.reduce`` is what ``.min`` runs, without the Python layers
    in between, which cost more than the reduction on arrays this small).
    """
    in_field = _in_box(sweep, omap.lengths)  # (n, C, S)
    # A single integrator's sweep is its end point alone: nothing to reduce over.
    wall_ok = in_field[..., 0] if in_field.shape[-1] == 1 else np.logical_and.reduce(in_field, axis=-1)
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
    busy = near.busy[agents].nonzero()[0]
    if not busy.size:
        return np.where(wall_ok, cost, np.inf)
    # Where every agent scored is busy (a daemon's one agent among others, most of a
    # crowd) the rows are taken as they are: gathering them would copy every array.
    everyone = busy.size == agents.size
    rows = agents if everyone else agents[busy]
    step_b, cost_b = (step, cost) if everyone else (step[busy], cost[busy])
    # Rows of the neighbours: ``rows`` is sorted, so as many rows as agents is every row.
    nb = near if rows.size == near.busy.size else near.rows(rows)
    # Either of two rovers may stray from its straight step by ``slack``.
    r_safe = cfg.safety_radius + 2.0 * slack
    r_plan = r_safe + 2.0 * max_speed * dt
    dx, dy, dd, dist = nb.dx, nb.dy, nb.dd, nb.dist  # (b, 1, M)
    sx, sy = step_b[:, :, None, 0], step_b[:, :, None, 1]  # (b, C, 1)
    wx = nb.vx - sx / dt  # (b, C, M): the neighbour's velocity relative to the candidate's
    wy = nb.vy - sy / dt
    ww = wx * wx + wy * wy
    ww_safe = np.maximum(ww, _EPS)
    dw = dx * wx + dy * wy
    # Closest approach within the tick, each neighbour keeping its velocity.
    approach = np.sqrt(np.minimum.reduce(closest_approach_sq_parts(dx, dy, wx, wy, dw, ww_safe, dt), axis=-1))  # (b, C)
    # Whatever a neighbour does within its top speed, it ends the tick within
    # max_speed dt of where it is now: |x + u dt - p_j| - max_speed dt is the worst gap
    # (its minimum over j taken before the root and the subtraction, which keep the order).
    gx, gy = dx - sx, dy - sy
    worst = np.sqrt(np.minimum.reduce(gx * gx + gy * gy, axis=-1)) - max_speed * dt
    ttc = time_to_collision_parts(dd, dw, ww, ww_safe, r_plan)
    urgency = np.minimum(np.maximum(1.0 - ttc / cfg.time_horizon, 0.0), 1.0)
    # Already inside the planning radius every candidate "collides" at t = 0; rank
    # them by closing speed instead, so moving apart costs nothing and the two
    # rovers do not hold each other in place.
    # (Mostly no neighbour is that close: then neither this nor the receding test below
    # changes anything, and the candidate-by-neighbour arrays they need are not made.)
    inner = dist <= r_plan
    any_inner = bool(inner.any())
    if any_inner:
        closing = -dw / np.maximum(dist, _EPS) / (2.0 * max_speed)
        urgency = np.where(inner, np.minimum(np.maximum(closing, 0.0), 1.0), urgency)
    c = cost_b + cfg.avoid_weight * max_speed**2 * np.add.reduce(urgency * urgency, axis=-1)
    r = r_safe
    # Closer than r_plan no step keeps worst >= r for sure (a unicycle cannot even
    # back straight off); there a step that does not close in on the neighbour's
    # current position (step . d_j <= 0) is what a team can rely on: if both of two
    # rovers take such steps, |d + s_j - s_i|^2 = |d|^2 + 2 d . (s_j - s_i) + ... >= |d|^2
    # all through the tick, so a pair never closes below where it stands.
    receding: BoolArray | np.bool_ = np.True_  # every step recedes from neighbours beyond r_plan
    if any_inner:
        receding = np.logical_and.reduce(~inner | (sx * dx + sy * dy <= 0.0), axis=-1)  # (b, C)
    t = np.where(approach >= r, np.where(worst >= r, 0.0, np.where(receding, 1.0, 3.0)),
                 np.where(receding, 2.0, 4.0))
    # Where the neighbours' known velocities already bring them too close: the
    # largest closest approach (receding steps first; then whatever the preference).
    scored = t * 1e12 + np.where(t == 2.0, -approach, np.where(t == 4.0, -np.minimum(approach, worst), c))
    if not everyone:  # the others keep their cost (tier 0)
        scored, full = cost.copy(), scored
        scored[busy] = full
    return np.where(wall_ok, scored, np.inf)


# Up to this many (agent, candidate) pairs, ``_choose`` scores them all in one pass.
ONE_PASS_PAIRS = 256


def _choose(score_fn: Callable[[NDArray[np.int64], NDArray[np.int64]], FloatArray], n: int,
            n_candidates: int, alone_first: bool = True) -> NDArray[np.int64]:
    """argmin of ``score_fn(agents, candidates)`` per agent, trying candidate 0 alone first.

    Candidate 0 is the preference (cost 0). Where it is admissible at tier 0 with no
    collision penalty its score is 0, the least any candidate can have, so it wins and
    the other candidates need not be scored: most ticks of most agents end here. Every
    other score is positive (a cost, or a tier of 1e12 and more), and argmin takes the
    first of equal scores, so scoring everything at once picks the same candidate.

    ``alone_first`` False scores all candidates in one pass. That is cheaper for a handful
    of agents among neighbours (``choose_alone_first``): there each numpy call costs
    about the same whatever its size, so two passes cost nearly twice one, and in a crowd
    the preference alone loses about half the time.
    """
    if not alone_first:
        return np.asarray(score_fn(np.arange(n), np.arange(n_candidates)).argmin(axis=1), dtype=np.int64)
    best = np.zeros(n, dtype=np.int64)
    first = score_fn(np.arange(n), np.arange(1))[:, 0]
    rest = np.flatnonzero(~(first <= 0.0))
    if rest.size:
        best[rest] = score_fn(rest, np.arange(n_candidates)).argmin(axis=1)
    return best


def choose_alone_first(near: _Near | None, n: int, n_candidates: int) -> bool:
    """Whether ``_choose`` should score the preferences alone first: unless some agent has
    neighbours that matter (``near``) and there are at most ``ONE_PASS_PAIRS`` (agent,
    candidate) pairs. With nobody near, the preference loses only at a wall; with many
    agents the arrays are large and the pairs spared by the first pass are real work."""
    return near is None or n * n_candidates > ONE_PASS_PAIRS


def _limit_speed(vp: FloatArray, max_speed: float) -> FloatArray:
    """Preferences (N, 2) scaled down to at most ``max_speed``; |v| as np.linalg.norm makes it.

    A single finite preference (a daemon's) in plain floats: the same products, sum and
    root, without five numpy calls on two numbers."""
    if vp.shape[0] == 1:
        vx, vy = vp[0].tolist()
        speed = math.sqrt(vx * vx + vy * vy)
        if math.isfinite(speed):
            f = min(1.0, max_speed / max(speed, _EPS))
            return np.array([[vx * f, vy * f]])
    speed_n = np.sqrt(np.add.reduce(vp * vp, axis=-1, keepdims=True))
    return vp * np.minimum(1.0, max_speed / np.maximum(speed_n, _EPS))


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
    vp = _limit_speed(np.asarray(v_pref, dtype=np.float64), max_speed)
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
        if agents.size == xa.shape[0] and cands.size == C:  # all of them (one pass): no copy
            return ring[0]
        return ring[0][agents][:, cands]

    def score(agents: NDArray[np.int64], cands: NDArray[np.int64]) -> FloatArray:
        u = candidates(agents, cands)
        still = cands == C - 1
        # Every agent (a daemon's one, always): the arrays as they are, not gathered copies.
        x_a, vp_a = (xa, vp) if agents.size == xa.shape[0] else (xa[agents], vp[agents])
        cost = np.add.reduce((u - vp_a[:, None, :]) ** 2, axis=-1)
        step = u * dt
        return _scores(omap, x_a, step, x_a[:, None, None, :] + step[:, :, None, :], cost, still, near, agents, dt,
                       max_speed, cfg, 0.0)

    best = _choose(score, xa.shape[0], C, choose_alone_first(near, xa.shape[0], C))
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

    best = _choose(score, xa.shape[0], U.shape[1], choose_alone_first(near, xa.shape[0], U.shape[1]))
    return U[np.arange(U.shape[0]), best]
