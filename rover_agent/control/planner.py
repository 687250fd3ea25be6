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
   is tier 0 with no penalty nothing can beat it, and the other candidates are skipped
   (a handful of agents among neighbours score every candidate in one pass instead, which
   is cheaper there and chooses the same).
   No two rovers of a team that all run this planner come closer than r once apart by r:
   a pair further than r + 2 v_max dt apart stays beyond r because either one's worst_c
   says so, whatever the other does within v_max; a closer pair does not close in, since
   |d + s_j - s_i|^2 = |d|^2 + 2 d . (s_j - s_i) + |s_j - s_i|^2 >= |d|^2 when both steps recede.

Coordinates are field metres (east, north) from the south-west corner; polygons are lists of
corners in either winding order.

Where each part lives: ``obstacle_map`` (the buildings as the planner sees them, once per
map), ``detour`` (layer 1, the guidance), ``dynamic_window`` (layer 2, the safe command),
``keep_right`` (the head-on convention the window's preference follows),
``encounter`` (the geometry of two moving discs the window scores neighbours by),
``reachable`` (what the team can cover among buildings). This module is the tick that puts
them together (``plan_velocity``) and its benchmark case; it also offers the names callers
use with it.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .detour import no_detour, preferred_controls, preferred_velocity
from .dynamic_window import (
    candidate_controls,
    candidate_velocities,
    nearest_neighbours,
    safe_controls,
    safe_velocity,
    unicycle_sweep,
)
from .encounter import closest_approach, could_meet, time_to_collision
from .keep_right import keep_right
from .obstacle_map import (
    ObstacleMap,
    PlannerConfig,
    edge_distance,
    inside,
    obstacle_map,
    segments_blocked,
)

FloatArray = NDArray[np.float64]

# ----------------------------------------------------------------------------- the tick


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
    "could_meet", "edge_distance", "inside", "keep_right", "nearest_neighbours", "obstacle_map", "plan_velocity",
    "safe_controls", "safe_velocity", "segments_blocked", "time_to_collision", "unicycle_sweep",
]
