"""``rover-agent demo``: a short simulated mission from an operator drawing, with plots.

Five simulated rovers on a 200 m x 120 m field take a drawing with one attract region and
one repel region, run for ten simulated minutes and write what an operator would look at:
trajectories over the target, the reconstruction of the team's time-averaged coverage, and
the normalized ergodic metric over time.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from .control import (
    Basis,
    ControllerConfig,
    drawing_density,
    grid_coefficients,
    normalize_metric,
    reconstruct,
    run_coverage,
)


def demo_drawing(height: int = 60, width: int = 100) -> tuple[np.ndarray, np.ndarray]:
    """An attract disc in the north-west and a repel band across the south-east."""
    rows, cols = np.mgrid[0:height, 0:width]
    attract = (rows - 0.3 * height) ** 2 + (cols - 0.25 * width) ** 2 < (0.18 * height) ** 2
    repel = (rows > 0.6 * height) & (cols > 0.55 * width)
    return attract, repel


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, default=Path("out/demo"), help="folder for the plots (default out/demo)")
    parser.add_argument("--agents", type=int, default=5, help="number of rovers (default 5)")
    parser.add_argument("--duration", type=float, default=600.0, help="simulated seconds (default 600)")


def main(args: argparse.Namespace) -> int:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if args.agents < 1 or not args.duration > 0:
        print("rover-agent demo: --agents must be >= 1 and --duration > 0")
        return 2
    L = (200.0, 120.0)
    basis = Basis(L, K=10)
    attract, repel = demo_drawing()
    grid = drawing_density(attract, repel, smooth_cells=1.0)
    phik = grid_coefficients(grid, basis)
    config = ControllerConfig(dt=0.1, horizon=15, max_speed=2.0)
    start = np.random.default_rng(0).uniform([90.0, 50.0], [110.0, 70.0], size=(args.agents, 2))

    t0 = time.perf_counter()
    run = run_coverage(basis, config, phik, start, args.duration, record_every=5)
    wall = time.perf_counter() - t0
    top = None
    normalized = []
    for e in run.metric:
        v, top = normalize_metric(float(e), top)
        normalized.append(v)

    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    extent = (0.0, L[0], 0.0, L[1])
    fig, ax = plt.subplots(figsize=(8, 5))
    ax.imshow(grid, extent=extent, cmap="Blues", origin="upper")
    for j in range(args.agents):
        ax.plot(run.states[:, j, 0], run.states[:, j, 1], lw=0.6)
    ax.set(title="Trajectories over the target", xlabel="east (m)", ylabel="north (m)")
    fig.savefig(out / "trajectories.png", dpi=100, bbox_inches="tight")
    plt.close(fig)

    team_ck = run.stats.integral.sum(axis=0) / run.stats.duration.sum()
    fig, axes = plt.subplots(1, 2, figsize=(12, 4))
    axes[0].imshow(reconstruct(phik, basis, 200, 120), extent=extent, origin="upper")
    axes[0].set_title("Target (K = 10 reconstruction)")
    axes[1].imshow(reconstruct(team_ck, basis, 200, 120), extent=extent, origin="upper")
    axes[1].set_title(f"Team coverage after {args.duration:.0f} s")
    fig.savefig(out / "reconstruction.png", dpi=100, bbox_inches="tight")
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(8, 3))
    ax.semilogy(run.t, normalized)
    ax.set(title="Normalized ergodic metric", xlabel="time (s)", ylabel="E / max E")
    fig.savefig(out / "metric.png", dpi=100, bbox_inches="tight")
    plt.close(fig)

    summary = {
        "agents": args.agents,
        "simulated_s": args.duration,
        "wall_s": round(wall, 2),
        "normalized_metric_end": normalized[-1],
        "plots": sorted(str(p) for p in out.glob("*.png")),
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    print(f"{args.agents} rovers, {args.duration:.0f} s simulated in {wall:.1f} s; "
          f"normalized metric now {normalized[-1]:.3f}")
    print(f"plots in {out}/: trajectories.png reconstruction.png metric.png")
    return 0
