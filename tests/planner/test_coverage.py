"""With buildings on 15 % of the field the team still covers what it can reach as it would.

Definitions (all on the field's 8 x 8 grid of cells, each 12.5 m square):

- Reachable ground R: the points outside every building that an agent can drive to from
  where the team starts, along the planner's own graph (``reachable.reachable_mask``).
- Reachable target mass: the operator's target (a 64 x 64 density grid) restricted to the
  grid cells whose centres lie in R and renormalised to sum 1 there
  (``reachable.reachable_target``). The obstacle run steers by it; nothing else is coverable.
- Time-averaged coverage of a run: the share of agent-time spent in each 8 x 8 cell,
  counting only positions in R, sampled every 0.5 s after a 60 s start-up. Both runs are
  restricted the same way; the obstacle run never leaves R, the obstacle-free run steers by
  the full target and its time over buildings is dropped before renormalising.
- The figure: total variation TV = 1/2 sum_cells |coverage_obstacles - coverage_free|.

The obstacle-free run is the controller alone (five agents, no buildings, nothing between
controller and vehicle); the obstacle run is the same team from the same starts with the
planner (buildings and rover-rover avoidance) in the loop. Both last 1,800 s (3,600 s with
``--soak``). The issue asks TV <= 0.1. With reflecting walls, seeds 1-4 at 1,800 s: 0.061,
0.076, 0.076, 0.081; the default run checks seeds 1 and 2 (``SEEDS``), ``--soak`` all four
(``SOAK_SEEDS``) at 3,600 s; the seeds of a run share one batched loop, and
``total_variations(seeds)`` runs any others. Before them (the wall barrier), at 3,600 s, over
start seeds 1-8: 0.084, 0.081, 0.062, 0.083, 0.052, 0.059, 0.046, 0.052; the same runs cut
at 1,800 s: 0.098, 0.095, 0.066, 0.064, 0.069, 0.079, 0.072, 0.055. While the planner acted on the whole rollout (and its sight
lines could graze a corner) the 1,800 s figures were 0.119, 0.144, 0.078, 0.085, 0.134,
0.107, 0.067, 0.086: agents beside a building zig-zagged in the attract region, and now
and then two rovers held each other at a corner for good. Two obstacle-free runs from
different starts differ by 0.04-0.08 at 1,800 s: what is left is mostly how differently
two chaotic runs cover, and it shrinks with the length of the run.
"""

from __future__ import annotations

import numpy as np

from rover_agent.control import (
    Basis,
    ControllerConfig,
    ErgodicController,
    drawing_density,
    grid_coefficients,
    start_team,
    step_team,
    step_team_avoiding,
)
from rover_agent.control.detour import no_detour
from rover_agent.control.planner import (
    ObstacleMap,
    PlannerConfig,
    inside,
    obstacle_map,
)
from rover_agent.control.reachable import reachable_mask, reachable_target

L = 100.0
BUILDINGS = [
    np.array([[38.0, 45.0], [52.0, 45.0], [52.0, 80.0], [38.0, 80.0]]),  # eats into the disc's east side
    np.array([[70.0, 20.0], [80.0, 20.0], [80.0, 35.0], [70.0, 35.0]]),  # inside the rectangle
    np.array([[60.0, 55.0], [90.0, 55.0], [75.0, 80.0]]),
    np.array([[10.0, 15.0], [40.0, 15.0], [40.0, 31.0], [10.0, 31.0]]),
]
SEEDS, SOAK_SEEDS = (1, 2), (1, 2, 3, 4)
AGENTS = 5
DURATION_S, SOAK_S, SETTLE_S, SAMPLE_EVERY = 1800.0, 3600.0, 60.0, 5
ALONE = PlannerConfig(neighbours=0)  # no rover-rover avoidance: with no buildings, the controller alone
AVOIDING = PlannerConfig(safety_radius=1.0, clearance=1.0)


def coverage8(points: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """Share of (weighted) points in each cell of the 8 x 8 grid."""
    h, _, _ = np.histogram2d(points[:, 0], points[:, 1], bins=8, range=[[0, L], [0, L]], weights=weights)
    return h / h.sum()


def run(ctrl: ErgodicController, phik: np.ndarray, omap: ObstacleMap | None, x0: np.ndarray, teams: np.ndarray,
        cfg: PlannerConfig, duration_s: float) -> np.ndarray:
    """Samples (T, N, 2) of every team's positions after the start-up; ``omap`` None: the controller alone."""
    team, detour = start_team(ctrl, x0), no_detour(len(x0))
    samples = []
    for step in range(round(duration_s / ctrl.config.dt)):
        if omap is None:
            team = step_team(ctrl, team, phik, teams=teams)
        else:
            team, detour = step_team_avoiding(ctrl, team, phik, omap, detour, cfg, teams=teams)
        if (step + 1) % SAMPLE_EVERY == 0 and (step + 1) * ctrl.config.dt > SETTLE_S:
            samples.append(team.x[:, :2].copy())
    return np.stack(samples)


def total_variations(seeds: tuple[int, ...] = SEEDS, *, verbose: bool = True, duration_s: float = DURATION_S) -> list[float]:
    """TV(obstacle run, obstacle-free run) per start seed, all seeds' teams in one batched loop."""
    basis = Basis((L, L), K=10)
    omap = obstacle_map(BUILDINGS, (L, L), clearance=1.0)
    W = 64
    c = (np.arange(W) + 0.5) * L / W
    X, Y = np.meshgrid(c, L - c)  # row 0 north
    centres = np.stack([X, Y], axis=-1)
    attract = ((X - 30) ** 2 + (Y - 65) ** 2 <= 15**2) | ((X >= 60) & (X <= 90) & (Y >= 15) & (Y <= 40))
    grid = drawing_density(attract, np.zeros_like(attract), seed=0, smooth_cells=1.0)

    starts = []
    for seed in seeds:
        x0 = np.random.default_rng(seed).uniform(0, L, (40, 2))
        starts.append(x0[~inside(omap, x0)][:AGENTS])
    x0 = np.concatenate(starts)
    teams = np.repeat(np.arange(len(seeds)), AGENTS)
    reach = reachable_mask(omap, centres, x0)
    assert reach.sum() == (~inside(omap, centres)).sum()  # here every free cell is reachable
    phik, phik_reachable = grid_coefficients(grid, basis), grid_coefficients(reachable_target(grid, reach), basis)

    ctrl = ErgodicController(basis, ControllerConfig(dt=0.1, horizon=15, max_speed=2.0))
    free_run = run(ctrl, phik, None, x0, teams, ALONE, duration_s)
    obstacle_run = run(ctrl, phik_reachable, omap, x0, teams, AVOIDING, duration_s)
    assert not inside(omap, obstacle_run.reshape(-1, 2)).any()

    target8 = coverage8(centres.reshape(-1, 2), reachable_target(grid, reach).ravel())
    tvs = []
    for k, seed in enumerate(seeds):
        p_free = free_run[:, teams == k].reshape(-1, 2)
        p_free = p_free[reachable_mask(omap, p_free, x0[teams == k])]
        p_obst = obstacle_run[:, teams == k].reshape(-1, 2)
        tv = 0.5 * np.abs(coverage8(p_obst) - coverage8(p_free)).sum()
        if verbose:
            tv_target = 0.5 * np.abs(coverage8(p_obst) - target8).sum()
            print(f"seed {seed}: TV(obstacle run, obstacle-free run) = {tv:.3f}; "
                  f"TV(obstacle run, reachable target) = {tv_target:.3f}")
        tvs.append(float(tv))
    return tvs


def test_coverage_of_the_reachable_target_matches_the_obstacle_free_run(soak: bool) -> None:
    omap = obstacle_map(BUILDINGS, (L, L), clearance=1.0)
    probe = np.random.default_rng(0).uniform(0, L, (200_000, 2))
    assert abs(inside(omap, probe).mean() - 0.15) < 0.005
    tvs = total_variations(SOAK_SEEDS, duration_s=SOAK_S) if soak else total_variations(SEEDS)
    assert max(tvs) <= 0.1, f"total variations {np.round(tvs, 3).tolist()}"
