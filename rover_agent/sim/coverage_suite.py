"""The coverage suite: how closely the swarm's visits match a set of drawn shapes, by swarm size.

``rover-agent bench --coverage-suite`` runs every scenario of ``scenarios/coverage/`` (two
modes, an L, a ring, smooth random blobs, a drawing touching two walls, a tablet-saved grid,
and no drawing at all: the whole field alike, with mass at every wall)
for 1, 5 and 25 agents over a few start seeds and prints, per shape and swarm size, the
median over the seeds of

- TV on the field's 8 x 8 and 16 x 16 grids (``sim.coverage``): the share of agent-time in
  the wrong cell, 0 a perfect match;
- the wall strip: the share of agent-time within 4 % of the shorter side of a wall beside
  the target's mass there (the strip an earlier barrier kept every agent out of);
- the wall cells: the share of agent-time in the cells of the 16 x 16 grid that touch a wall
  beside the target's mass there, the wall coverage at the resolution TV is read on.

``--suite-K`` runs every shape with another basis size than its scenario's: K bounds the
detail the law can see (its finest half-period is L / (K - 1)), and with it what more agents
can add.

Figures, not pass/fail: the tests assert the properties on shorter runs.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from collections.abc import Sequence

import numpy as np

from ..vocabulary import MAX_K
from .coverage import tv_figures, wall_cells_share, wall_strip_mass, wall_strip_time
from .engine import run_scenario
from .scenario import SCENARIO_DIR, Scenario, load_scenario

SUITE_DIR = SCENARIO_DIR / "coverage"
SHAPES = ("two_modes", "l_shape", "ring", "blobs", "walls", "tablet", "uniform")
AGENTS = (1, 5, 25)
STRIP = 0.04  # of the shorter side


def suite_scenario(shape: str) -> Scenario:
    return load_scenario(str(SUITE_DIR / f"{shape}.toml"))


def measure_run(scn: Scenario, n_agents: int, seed: int, duration_s: float | None = None,
                K: int | None = None) -> dict[str, float]:
    """One run of ``scn`` with start seed ``seed`` (and basis size ``K``, None: the scenario's):
    TV figures, wall strip and wall cells time and mass, wall time."""
    scn = dataclasses.replace(scn, seed=seed) if K is None else dataclasses.replace(scn, seed=seed, K=K)
    run = run_scenario(scn, n_agents, duration_s=duration_s)
    strip = STRIP * min(scn.field_m)
    out = tv_figures(run.positions, run.target_grid, run.field_m)
    out["strip_time"] = wall_strip_time(run.positions, run.field_m, strip)
    out["strip_mass"] = wall_strip_mass(run.target_grid, run.field_m, strip)
    out["wall_cells_time"], out["wall_cells_mass"] = wall_cells_share(run.positions, run.target_grid, run.field_m, 16)
    out["wall_s"] = run.wall_s
    return out


def run_suite(
    shapes: Sequence[str] = SHAPES,
    agents: Sequence[int] = AGENTS,
    seeds: int = 3,
    duration_s: float | None = None,
    verbose: bool = True,
    K: int | None = None,
) -> list[dict[str, object]]:
    """Median figures over ``seeds`` start seeds for every shape and swarm size -> table rows."""
    rows: list[dict[str, object]] = []
    for shape in shapes:
        scn = suite_scenario(shape)
        for n in agents:
            runs = [measure_run(scn, n, scn.seed + 1000 * i, duration_s, K) for i in range(seeds)]
            row: dict[str, object] = {"shape": shape, "agents": n, "seeds": seeds, "K": K or scn.K}
            for key in runs[0]:
                row[key] = float(np.median([r[key] for r in runs]))
            row["tv_8x8_each"] = [round(r["8x8"], 4) for r in runs]
            rows.append(row)
            if verbose:
                print(format_row(row), flush=True)
    return rows


HEADER = (f"{'shape':<10} {'agents':>6} {'K':>3} {'TV 8x8':>7} {'TV 16x16':>8} {'strip time':>10} {'strip mass':>10} "
          f"{'wall cells time':>15} {'wall cells mass':>15}  TV 8x8 per seed")


def format_row(row: dict[str, object]) -> str:
    return (f"{row['shape']:<10} {row['agents']:>6} {row['K']:>3} {row['8x8']:>7.3f} {row['16x16']:>8.3f} "
            f"{row['strip_time']:>10.3f} {row['strip_mass']:>10.3f} {row['wall_cells_time']:>15.3f} "
            f"{row['wall_cells_mass']:>15.3f}  {row['tv_8x8_each']}")


def add_options(parser: argparse.ArgumentParser | argparse._ArgumentGroup) -> None:
    parser.add_argument("--coverage-suite", action="store_true",
                        help="instead: TV of the coverage suite's shapes for 1, 5 and 25 agents (minutes)")
    parser.add_argument("--suite-seeds", type=int, default=3, help="start seeds per shape and size (default 3)")
    parser.add_argument("--suite-duration", type=float, default=None,
                        help="simulated seconds per run (default: each scenario's, 1,800 s)")
    parser.add_argument("--suite-shapes", default=",".join(SHAPES), help=f"comma-separated subset of {','.join(SHAPES)}")
    parser.add_argument("--suite-agents", default=",".join(map(str, AGENTS)), help="comma-separated swarm sizes")
    parser.add_argument("--suite-K", type=int, default=None,
                        help="basis modes per axis for every shape (default: each scenario's)")


def main(args: argparse.Namespace) -> int:
    shapes = [s for s in args.suite_shapes.split(",") if s]
    unknown = sorted(set(shapes) - set(SHAPES))
    if unknown:
        print(f"rover-agent bench: unknown suite shapes {unknown}; known: {', '.join(SHAPES)}", file=sys.stderr)
        return 2
    try:
        agents = [int(a) for a in args.suite_agents.split(",") if a]
    except ValueError:
        print(f"rover-agent bench: --suite-agents: expected comma-separated integers, got {args.suite_agents!r}", file=sys.stderr)
        return 2
    if args.suite_seeds < 1 or any(a < 1 for a in agents):
        print("rover-agent bench: --suite-seeds and --suite-agents must be >= 1", file=sys.stderr)
        return 2
    if args.suite_K is not None and not 2 <= args.suite_K <= MAX_K:
        print(f"rover-agent bench: --suite-K must lie in 2..{MAX_K} (what a rover's messages carry), got {args.suite_K}",
              file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    if not args.json:
        print(HEADER)
    rows = run_suite(shapes, agents, args.suite_seeds, args.suite_duration, verbose=not args.json, K=args.suite_K)
    if args.json:
        print(json.dumps({"coverage_suite": rows}))
    else:
        print(f"({len(rows) * args.suite_seeds} runs in {time.perf_counter() - t0:.0f} s; medians over seeds)")
    return 0
