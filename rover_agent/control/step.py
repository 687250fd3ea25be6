"""One control tick, written once, for every caller: a rover (N = 1) and the simulators (N agents).

Two parts, so that a caller whose vehicle moves by itself takes only the first:

    decide     fuse the team -> plan -> local planner -> command     (the rover's daemon)
    team_step  decide -> integrate -> advance the statistics         (the simulators)

For agents i = 0..N-1 with state x_i, warm-start plan u_i and running sums (S_i, D_i):

1. Own statistics:  c_i = S_i / D_i, or F(x_i) while D_i = 0   (``ergodic.coverage_coefficients``)
2. Fusion:          (c_i^T, n_i, o_i) = fuse(c_i, h_j, f_j, d_j)  (``ergodic.fuse_team``)
   the team c_k, how many agents it averages, and how the teammates will move it over the
   horizon, from a table of teammates j with c_k h_j, freshness f_j and forecast change d_j.
3. Plan:            u_i' = plan(x_i, u_i, S_i, D_i, c_i^T, n_i, phi_i, c_i, o_i)
                    (``ErgodicController.plan``); the warm start of the next tick is shift(u_i').
4. Command:         v_i = u_i'[0], or with the local planner (v_i, g_i') = avoid(x_i, u_i', p_m, w_m, g_i)
                    (``planner.plan_velocity``): p_m, w_m the neighbours' positions and
                    velocities, g_i the detour goal carried between ticks.
5. Move (team_step):  x_i' = integrate(x_i, v_i), and x_i' = x_i for a disabled agent;
                      the velocity over the tick  w_i = (x_i' - x_i) / dt.
6. Statistics (team_step):  (S_i, D_i) += the straight segment x_i -> x_i' over dt
                      (``ergodic.advance_stats``), unchanged for a disabled agent.

Where a teammate's forecast d_j comes from is the one real difference between callers,
so it is an argument (``Teammates``), each kind with the caller it serves:

- ``TrueTeam``: every agent hears every teammate at once; the table is the team's true
  state of this tick and d_j = forecast(x_j, w_j, c_j, D_j) is made now. The in-memory
  loops (``simulate.step_team``, ``simulate.step_team_avoiding``) have no gossip to model.
- ``HeardTable``: what arrived over (simulated) gossip, each publication's d_j made once,
  on arrival, from where the sender said it was: d_j = forecast(x_j^sent, w_j^sent, c_j^sent,
  D_j^sent). The scenario simulator (``sim.engine``) shares one table among thousands of
  agents; forecasting each row once per arrival (a few per tick) instead of every row every
  tick keeps its tick O(N K^2). What it leaves out, the sender's motion since it sent, is
  the gossip delay (tenths of a second) against a horizon of seconds.
- ``PeerTable``: a rover's own table of its teammates, forecast at every tick from the last
  position carried on at the last velocity for the age a_j of what was heard:
  d_j = forecast(clip(x_j + w_j a_j), w_j, c_j, D_j) (``ErgodicController.peer_forecast``
  with ``age_s``). The daemon has a handful of teammates and a tick whose time it only knows
  when it comes (a late tick ages every entry), so it forecasts at the tick, and the age
  corrects for a teammate heard a while ago. A teammate without a position is held at its c_k.
- None: a team of one each (a rover cut off from its peers).

The local planner runs when the caller passes ``Avoidance`` (an obstacle map, the detour
state, and for ``decide`` the neighbours; ``team_step`` finds them from the team's true
state). Shapes: N agents, M table rows, H rollout steps, K x K coefficients.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple, TypeAlias

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .controller import ErgodicController, integrate
from .ergodic import CoverageStats, TeamView, advance_stats, coverage_coefficients, fuse_team, start_stats
from .planner import ObstacleMap, PlannerConfig, nearest_neighbours, plan_velocity

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class TeamState:
    """Everything a team of N agents carries from one tick to the next."""

    x: FloatArray  # (N, 2|3) kinematic state
    plan: FloatArray  # (N, H, 2) warm-start controls
    stats: CoverageStats
    velocity: FloatArray  # (N, 2) east/north velocity over the last tick


def start_team(ctrl: ErgodicController, initial_state: ArrayLike) -> TeamState:
    """N agents standing at ``initial_state`` (N, 2|3) with zero plans and no history."""
    x = np.array(initial_state, dtype=np.float64, ndmin=2)
    n = x.shape[0]
    return TeamState(x, ctrl.initial_plan(n), start_stats(ctrl.basis, x[:, :2]), np.zeros((n, 2)))


# ----------------------------------------------------------------------------- teammates
#
# The records below are made at every tick (a rover's 20 Hz loop, a simulator's every step),
# so they are NamedTuples: as immutable as a frozen dataclass at a third of its cost to build.


class TrueTeam(NamedTuple):
    """The agents that plan are the whole table, heard without delay, forecast now.

    ``velocity`` (N, 2) each agent's velocity over the last tick, None to hold every teammate
    at its c_k (no forecast). ``teams`` (N,) integer labels 0..T-1 split the agents into
    independent teams run side by side (fusion, forecasts and, in ``team_step``, neighbours
    within a team only); None: one team.
    """

    velocity: FloatArray | None
    teams: NDArray[np.int64] | None = None


class HeardTable(NamedTuple):
    """A table of M publications whose forecasts were made when they arrived.

    ``ck`` (M, K, K) h_j; ``fresh`` (M,) f_j, None: all; ``own_row`` (N,) the row of agent i's
    own publication (-1: none), None: no agent has a row; ``delta`` (M, K, K) d_j, None: no
    forecast. The arguments of ``ergodic.fuse_team``, which says how they combine.
    """

    ck: FloatArray
    fresh: NDArray[np.bool_] | None = None
    own_row: NDArray[np.intp] | None = None
    delta: FloatArray | None = None


class PeerTable(NamedTuple):
    """A rover's teammates (fresh ones only, the rover itself not among them), forecast now.

    ``ck`` (M, K, K); ``duration`` (M,) D_j; ``position`` (M, 2) field metres, a NaN row for
    a teammate whose position is unknown (held at its c_k); ``velocity`` (M, 2);
    ``age_s`` (M,) seconds since each was heard, on the controller's clock (None: 0).
    """

    ck: FloatArray
    duration: FloatArray
    position: FloatArray
    velocity: FloatArray
    age_s: FloatArray | None = None


Teammates: TypeAlias = TrueTeam | HeardTable | PeerTable | None


def team_sums(teams: ArrayLike, a: ArrayLike) -> FloatArray:
    """sum_{j: g_j = g_i} a_j for every agent i, teams g (N,) labels 0..T-1 -> the shape of ``a``."""
    g = np.asarray(teams, dtype=np.int64)
    onehot = (g[None, :] == np.arange(g.max() + 1)[:, None]).astype(np.float64)  # (T, N)
    av = np.asarray(a, dtype=np.float64)
    flat = av.reshape(av.shape[0], -1)
    return (onehot.T @ (onehot @ flat)).reshape(av.shape)


def team_view(ctrl: ErgodicController, x: ArrayLike, ck: FloatArray, duration: FloatArray,
              teammates: Teammates) -> TeamView:
    """Step 2: what each of N agents steers by, its team c_k, team size and forecast.

    x (N, 2|3) and duration (N,) are only read for a ``TrueTeam`` (its forecast); ck (N, K, K)
    is each agent's own c_k. For a ``TrueTeam`` with labels g (team sizes n_g):
        c_i^T = sum_{g_j = g_i} c_j / n_{g_i},   o_i = (sum_{g_j = g_i} d_j - d_i) / n_{g_i}.
    """
    n = ck.shape[0]
    if teammates is None:
        return fuse_team(ck)
    if isinstance(teammates, HeardTable):
        return fuse_team(ck, teammates.ck, teammates.fresh, own_row=teammates.own_row, heard_delta=teammates.delta)
    if isinstance(teammates, PeerTable):
        h = teammates.ck
        if h.shape[0] == 0:
            return fuse_team(ck)
        known = np.isfinite(teammates.position)  # (M, 2)
        delta: FloatArray | None = None
        if known.all():  # every teammate placed, as on most ticks: no test row by row
            delta = ctrl.peer_forecast(teammates.position, teammates.velocity, h, teammates.duration,
                                       age_s=teammates.age_s)
        else:
            placed = np.logical_and.reduce(known, axis=1)  # (M,)
            if placed.any():  # a teammate without a position changes nothing over the horizon
                age = None if teammates.age_s is None else teammates.age_s[placed]
                delta = np.zeros_like(h)
                delta[placed] = ctrl.peer_forecast(teammates.position[placed], teammates.velocity[placed], h[placed],
                                                   teammates.duration[placed], age_s=age)
        return fuse_team(ck, h, heard_delta=delta)
    if n == 1:  # a team of one: its own statistics are the team's
        return fuse_team(ck)
    xa = np.asarray(x, dtype=np.float64)
    d = None if teammates.velocity is None else ctrl.peer_forecast(xa[:, :2], teammates.velocity, ck, duration)
    if teammates.teams is None:  # one team hearing itself: row i is agent i, all fresh
        return fuse_team(None, ck, own_row=np.arange(n), heard_delta=d)
    g = np.asarray(teammates.teams, dtype=np.int64)  # g_i (N,)
    size = np.bincount(g)[g].astype(np.float64)  # n_{g_i} (N,)
    team = team_sums(g, ck) / size[:, None, None]
    return TeamView(team, size, None if d is None else (team_sums(g, d) - d) / size[:, None, None])


# ----------------------------------------------------------------------------- decide


class Avoidance(NamedTuple):
    """What the local planner needs: buildings, its tuning, detour goals and neighbours.

    ``detour`` (N, 2) the goals agents are committed to (``detour.no_detour``; None: none).
    ``neighbour_pos``, ``neighbour_vel`` (N, M, 2), NaN rows absent: the rovers each agent
    keeps clear of. ``decide`` needs them; ``team_step`` finds each agent's k nearest
    teammates from the team's true state when they are None.
    """

    omap: ObstacleMap
    config: PlannerConfig
    detour: FloatArray | None = None
    neighbour_pos: FloatArray | None = None
    neighbour_vel: FloatArray | None = None


class Decision(NamedTuple):
    """What one tick decided for N agents.

    ``command`` (N, 2) to apply now; ``plan`` (N, H, 2) the controller's new plan (its first
    control is what the controller alone would command); ``next_plan`` the warm start of the
    next tick; ``detour`` (N, 2) the planner's state to pass back, None when the planner did
    not run (nobody is committed to a detour: ``detour.no_detour``); ``team`` what each
    agent steered by.
    """

    command: FloatArray
    plan: FloatArray
    next_plan: FloatArray
    detour: FloatArray | None
    team: TeamView


def avoid(ctrl: ErgodicController, x: ArrayLike, plan: FloatArray,
          avoidance: Avoidance) -> tuple[FloatArray, FloatArray]:
    """Step 4 with the planner: (safe command (N, 2), detour (N, 2)) for the controller's new plan."""
    if avoidance.neighbour_pos is None or avoidance.neighbour_vel is None:
        raise ValueError("avoid needs the neighbours' positions and velocities (N, M, 2)")
    c = ctrl.config
    return plan_velocity(avoidance.omap, x, plan, avoidance.neighbour_pos, avoidance.neighbour_vel, dt=c.dt,
                         horizon_dt=c.horizon_dt, max_speed=c.max_speed, detour=avoidance.detour,
                         cfg=avoidance.config, dynamics=c.dynamics, max_turn_rate=c.max_turn_rate)


# Agents per controller call. Each agent's plan is independent of the others', so a large team
# is planned in blocks: a block's rollout tables (K x 2 x H floats each for cos and sin per
# agent, about 2.4 MB for 1,024 agents) stay in the processor's cache between the steps that read
# them, where one table for thousands of agents would go out to memory at every step; fewer,
# larger blocks make fewer calls. Measured for 1,000 agents of the emp scenario, interleaved in
# one process: 512 a little faster than 256, and 1,024 (one call) than 512, by about 5 % of the
# whole tick. The result is the same, up to the float32 rounding of a small last block's
# trigonometry (``Basis.rollout_terms``).
PLAN_BLOCK = 1024


def _plan_in_blocks(ctrl: ErgodicController, x: ArrayLike, plan: ArrayLike, stats: CoverageStats, view: TeamView,
                    phik: ArrayLike, ck: FloatArray) -> FloatArray:
    """Step 3 (``ErgodicController.plan``) for N > PLAN_BLOCK agents, PLAN_BLOCK agents at a time."""
    n = ck.shape[0]
    xa, pa, phi = np.asarray(x), np.asarray(plan), np.asarray(phik)
    blocks = []
    for i in range(0, n, PLAN_BLOCK):
        b = slice(i, i + PLAN_BLOCK)
        blocks.append(ctrl.plan(xa[b], pa[b], stats.integral[b], stats.duration[b], view.ck[b], view.size[b],
                                phi[b] if phi.ndim == 3 else phi, own_ck=ck[b],
                                peers_forecast=None if view.forecast is None else view.forecast[b]))
    return np.concatenate(blocks)


def decide(
    ctrl: ErgodicController,
    x: ArrayLike,
    plan: ArrayLike,
    stats: CoverageStats,
    phik: ArrayLike,
    teammates: Teammates,
    avoidance: Avoidance | None = None,
) -> Decision:
    """Steps 1-4 for N agents: x (N, 2|3), plan (N, H, 2), stats of N agents, phik (K, K) or
    (N, K, K). The statistics are used as given: a rover advances them from its telemetry
    before it decides."""
    ck = coverage_coefficients(ctrl.basis, stats)  # c_i (N, K, K)
    view = team_view(ctrl, x, ck, stats.duration, teammates)
    if ck.shape[0] <= PLAN_BLOCK:
        new_plan = ctrl.plan(x, plan, stats.integral, stats.duration, view.ck, view.size, phik, own_ck=ck,
                             peers_forecast=view.forecast)
    else:
        new_plan = _plan_in_blocks(ctrl, x, plan, stats, view, phik, ck)
    detour: FloatArray | None = None
    if avoidance is None:
        command = new_plan[:, 0]
    else:
        command, detour = avoid(ctrl, x, new_plan, avoidance)
    return Decision(command, new_plan, ctrl.shift(new_plan), detour, view)


# ----------------------------------------------------------------------------- the team step


def team_step(
    ctrl: ErgodicController,
    team: TeamState,
    phik: ArrayLike,
    teammates: Teammates,
    avoidance: Avoidance | None = None,
    *,
    alive: NDArray[np.bool_] | None = None,
    memory_s: float | None = None,
    stats_dtype: type = np.float64,
) -> tuple[TeamState, Decision]:
    """Steps 1-6 for a team whose vehicles the caller moves in memory.

    ``alive`` (N,) bool, None: all; a disabled agent still plans but neither moves nor
    gathers statistics (the scenario simulator's disabled rovers). ``memory_s`` the
    statistics' forgetting horizon (None: the plain average); ``stats_dtype=np.float32``
    trades the statistics' last digits for speed in simulations of thousands of agents.
    With ``avoidance`` and no neighbours given, each agent keeps clear of its k nearest
    teammates (``TrueTeam.teams`` keeps them to its own team) at their true positions and
    last velocities.
    """
    basis, config = ctrl.basis, ctrl.config
    x, stats = team.x, team.stats
    if avoidance is not None and avoidance.neighbour_pos is None:
        labels = teammates.teams if isinstance(teammates, TrueTeam) else None
        near_pos, near_vel = nearest_neighbours(x, team.velocity, avoidance.config.neighbours, teams=labels)
        avoidance = avoidance._replace(neighbour_pos=near_pos, neighbour_vel=near_vel)
    d = decide(ctrl, x, team.plan, stats, phik, teammates, avoidance)
    moved = integrate(x, d.command, config, basis.lengths)  # x_i' (N, 2|3)
    if alive is not None:
        moved = np.where(alive[:, None], moved, x)
    velocity = (moved[:, :2] - x[:, :2]) / config.dt  # w_i (N, 2)
    new_stats = advance_stats(basis, stats, moved[:, :2], config.dt, memory_s, stats_dtype)
    if alive is not None:  # a disabled agent's statistics stop where it stopped
        new_stats = CoverageStats(
            np.where(alive[:, None, None], new_stats.integral, stats.integral),
            np.where(alive, new_stats.duration, stats.duration),
            new_stats.last,
        )
    return TeamState(moved, d.next_plan, new_stats, velocity), d
