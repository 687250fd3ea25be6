"""What a scenario run leaves behind: metrics.json, trajectories.npz and PNG plots."""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..control import Basis, reconstruct
from .coverage import tv_figures
from .engine import SimResult


def run_tv(r: SimResult) -> dict[str, float]:
    """TV (8x8, 16x16) of the explorers' 1 Hz visits since the final target came into force.

    DD-blockers steer by another target, so their visits are left out.
    """
    since = r.t > r.target_since_s + 1e-9
    explorers = np.array([role != "dd_blocker" for role in r.roles], dtype=bool)
    visits = r.positions[since][:, explorers] if r.positions.size else r.positions
    return tv_figures(visits, r.target_grid, r.field_m)


def _run_json(r: SimResult) -> dict[str, object]:
    return {
        "agents": r.n_agents,
        "K": int(r.phik_end.shape[0]),
        "roles": {role: r.roles.count(role) for role in sorted(set(r.roles))},
        "wall_s": round(r.wall_s, 3),
        "t": r.t.round(3).tolist(),
        "metric": r.metric.tolist(),
        "normalized_metric": r.normalized.tolist(),
        "region_fractions": {k: v.round(5).tolist() for k, v in r.region_fractions.items()},
        "time_fractions": r.time_fractions,
        "region_mass": r.region_mass,
        "tv": run_tv(r),
        "detections": r.detections.tolist(),
        "events": r.events,
    }


def _draw_buildings(ax: Any, r: SimResult, *, filled: bool) -> None:
    """Buildings as polygons: filled on a map (under the trajectories, so an entry would
    show), outlined and hatched over a reconstruction's colours."""
    for k, poly in enumerate(r.obstacles):
        P = np.asarray(poly)
        ax.fill(P[:, 0], P[:, 1], facecolor="0.45" if filled else "none", edgecolor="black", lw=0.8,
                hatch=None if filled else "////", zorder=1.5 if filled else 3, label="building" if k == 0 else None)


def _mark_unreachable(ax: Any, r: SimResult, extent: tuple[float, float, float, float]) -> None:
    """Grey out the target cells no agent can reach (inside buildings or sealed off by them)."""
    if r.unreachable is None or not r.unreachable.any():
        return
    overlay = np.zeros((*r.unreachable.shape, 4))
    overlay[r.unreachable] = (0.5, 0.5, 0.5, 0.75)
    ax.imshow(overlay, extent=extent, origin="upper", interpolation="nearest", zorder=2)


def write_outputs(results: Sequence[SimResult], out: Path) -> list[Path]:
    """Write every artefact for one scenario's runs (one per swarm size); returns the files."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    main = max(results, key=lambda r: r.n_agents)
    metrics = {"scenario": main.scenario, "field_m": list(main.field_m), "runs": [_run_json(r) for r in results]}
    (out / "metrics.json").write_text(json.dumps(metrics))
    written.append(out / "metrics.json")

    for r in results:
        names = ["trajectories.npz"] if r is main else []
        if len(results) > 1:
            names.append(f"trajectories_{r.n_agents}.npz")
        for name in names:
            np.savez_compressed(out / name, t=r.t, positions=r.positions, field=np.array(r.field_m), target=r.target_grid)
            written.append(out / name)

    L1, L2 = main.field_m
    extent = (0.0, L1, 0.0, L2)
    fig, ax = plt.subplots(figsize=(7, 7 * L2 / L1 + 0.5))
    ax.imshow(main.target_grid, extent=extent, origin="upper", cmap="Blues")
    _draw_buildings(ax, main, filled=True)
    step = max(1, main.n_agents // 40)
    for j in range(0, main.n_agents, step):
        color = "tab:red" if main.roles[j] == "dd_blocker" else None
        ax.plot(main.positions[:, j, 0], main.positions[:, j, 1], lw=0.5, color=color)
    ax.set(title=f"{main.scenario}: trajectories over the target ({main.n_agents} agents)", xlabel="east (m)",
           ylabel="north (m)", xlim=(0, L1), ylim=(0, L2))
    fig.savefig(out / "trajectories.png", dpi=90, bbox_inches="tight")
    plt.close(fig)

    basis = Basis(main.field_m, K=main.phik_end.shape[0])
    W = 120
    H = max(8, round(W * L2 / L1))
    fig, axes = plt.subplots(2, 2, figsize=(10, 10 * L2 / L1 + 1))
    panels = [(main.phik_start, "target at start"), (main.coverage_start, "coverage at start"),
              (main.phik_end, "target at end"), (main.coverage_end, "coverage at end")]
    for ax, (coef, title) in zip(axes.ravel(), panels):
        ax.imshow(reconstruct(coef, basis, W, H), extent=extent, origin="upper")
        _mark_unreachable(ax, main, extent)
        _draw_buildings(ax, main, filled=False)
        ax.set(title=title, xlim=(0, L1), ylim=(0, L2))
    fig.savefig(out / "reconstruction.png", dpi=80, bbox_inches="tight")
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(8, 3.5))
    for r in results:
        ax.plot(r.t, r.normalized, label=f"{r.n_agents} agents")
    for ev in main.events:
        ax.axvline(float(ev["t"]), color="grey", lw=0.5, ls="--")  # type: ignore[arg-type]
    ax.set(title=f"{main.scenario}: normalized ergodic metric", xlabel="time (s)", ylabel="E / max E since last change",
           yscale="log")
    ax.legend()
    fig.savefig(out / "metric.png", dpi=90, bbox_inches="tight")
    plt.close(fig)
    written += [out / "trajectories.png", out / "reconstruction.png", out / "metric.png"]

    if any(r.detections.max(initial=0) > 0 for r in results):
        fig, ax = plt.subplots(figsize=(8, 3.5))
        for r in results:
            ax.plot(r.t, r.detections, label=f"{r.n_agents} agents")
        ax.set(title=f"{main.scenario}: distinct tags detected", xlabel="time (s)", ylabel="tags")
        ax.legend()
        fig.savefig(out / "detections.png", dpi=90, bbox_inches="tight")
        plt.close(fig)
        written.append(out / "detections.png")
    return written
