"""The micro-benchmarks (the default of ``rover-agent bench``): how fast the control core is,
and how well it covers.

Every timing is the median (and p95 where a distribution matters) of repeated runs in this
process, so quote ratios measured in one run rather than absolute values across runs.

Keys of ``--json``: ``controller_tick_us`` {median, p95} (one agent, K = 10, horizon 15, the
full tick: fuse, plan, move, c_k update), ``phik_ms`` {"450x225", "64x64"} (grid -> phi_k),
``new_target_ms`` (a 450x225 grid -> the phi_k the controller steers by),
``batched_step_ms_1000`` (one full tick for 1,000 agents sharing c_k and forecasting each
other; ``batched_step_ms_1000_f32_stats`` the same with single-precision statistics),
``planner_tick_ms`` {median, p95} (one agent's local-planner tick: six buildings, eight
neighbours, a rollout through a building; ``planner_tick_ms_unicycle`` the same for a unicycle),
and unless ``--skip-coverage``,
``coverage``: the bimodal coverage run of the test suite for 1 and 5 agents, its E at 2,000 s
beside the mean E of as many i.i.d. draws from the target as the run has seconds x agents
and ``E_smc``, the classic SMC feedback law's E on the same case (``control.smc``); both
also from 32 start draws in all, with ``E_over_iid_median`` and ``E_smc_over_iid_median``
(fewer are a lottery: the same 8 starts gave a 5-agent median of 0.39 or 0.57 in two runs
that differed only in float32 rounding).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..control import (
    Basis,
    ControllerConfig,
    ErgodicController,
    compose,
    ergodic_metric,
    grid_coefficients,
    run_coverage,
    start_team,
    step_team,
)
from ..control.planner import benchmark_case, plan_velocity

FloatArray = NDArray[np.float64]


def _timings(fn: Callable[[], object], repeats: int, warmup: int = 3) -> FloatArray:
    for _ in range(warmup):
        fn()
    out = np.empty(repeats)
    for i in range(repeats):
        t0 = time.perf_counter()
        fn()
        out[i] = time.perf_counter() - t0
    return out


@dataclass(frozen=True)
class BimodalCase:
    """The coverage check: 100 m x 100 m, two Gaussian modes holding 0.7 and 0.3 of the mass."""

    basis: Basis
    grid: FloatArray  # (H, W), row 0 north
    phik: FloatArray
    modes: FloatArray  # (2, 2) east/north metres
    mode_mass: FloatArray  # (2,) target mass nearer each mode

    def time_fractions(self, positions: FloatArray) -> FloatArray:
        """Fraction of samples (any leading axes, last axis east/north) nearer each mode."""
        d = np.sum((positions[..., None, :] - self.modes) ** 2, axis=-1)
        nearest = np.argmin(d, axis=-1)
        return np.array([np.mean(nearest == i) for i in range(len(self.modes))])

    def iid_metric(self, n_samples: int, trials: int = 20, seed: int = 0) -> float:
        """Mean E of ``n_samples`` i.i.d. draws from the target grid (uniform within a cell)."""
        rng = np.random.default_rng(seed)
        H, W = self.grid.shape
        L1, L2 = self.basis.lengths
        p = (self.grid / self.grid.sum()).ravel()
        values = []
        for _ in range(trials):
            idx = rng.choice(p.size, size=n_samples, p=p)
            row, col = np.divmod(idx, W)
            pts = np.stack(
                [(col + rng.random(n_samples)) * L1 / W, L2 - (row + rng.random(n_samples)) * L2 / H], axis=-1
            )
            ck = self.basis.values(pts).mean(axis=0)
            values.append(float(ergodic_metric(ck, self.phik, self.basis.lam)))
        return float(np.mean(values))


def bimodal_case(K: int = 10, resolution: int = 200) -> BimodalCase:
    L = 100.0
    basis = Basis((L, L), K=K)
    c = (np.arange(resolution) + 0.5) * L / resolution
    X, Y = np.meshgrid(c, L - c)
    modes = np.array([[30.0, 30.0], [70.0, 70.0]])
    sigma2 = 10.0**2
    bumps = [np.exp(-((X - m[0]) ** 2 + (Y - m[1]) ** 2) / (2 * sigma2)) for m in modes]
    grid = 0.7 * bumps[0] / bumps[0].sum() + 0.3 * bumps[1] / bumps[1].sum()
    nearer_first = (X - modes[0, 0]) ** 2 + (Y - modes[0, 1]) ** 2 < (X - modes[1, 0]) ** 2 + (Y - modes[1, 1]) ** 2
    m0 = grid[nearer_first].sum() / grid.sum()
    return BimodalCase(basis, grid, grid_coefficients(grid, basis), modes, np.array([m0, 1.0 - m0]))


def _tick_fn(basis: Basis, n_agents: int, seed: int = 0, stats_dtype: type = np.float64) -> Callable[[], None]:
    """One full control tick for n agents sharing c_k (the simulator's step), state carried."""
    ctrl = ErgodicController(basis, ControllerConfig(dt=0.1, horizon=15, max_speed=1.0))
    phik = bimodal_case(basis.K).phik
    start = np.random.default_rng(seed).uniform(0.0, basis.lengths[0], size=(n_agents, 2))
    box = {"team": start_team(ctrl, start)}

    def tick() -> None:
        box["team"] = step_team(ctrl, box["team"], phik, stats_dtype=stats_dtype)

    return tick


def measure(skip_coverage: bool = False) -> dict[str, object]:
    basis = Basis((100.0, 100.0), K=10)
    tick = _timings(_tick_fn(basis, 1), repeats=3000, warmup=50) * 1e6
    batched = _timings(_tick_fn(basis, 1000), repeats=30) * 1e3
    batched32 = _timings(_tick_fn(basis, 1000, stats_dtype=np.float32), repeats=30) * 1e3
    rng = np.random.default_rng(0)
    wide = Basis((450.0, 225.0), K=10)
    big = rng.random((225, 450))
    small = rng.random((64, 64))
    phik_big = _timings(lambda: grid_coefficients(big, wide), repeats=200) * 1e3
    phik_small = _timings(lambda: grid_coefficients(small, basis), repeats=500) * 1e3
    new_target = _timings(lambda: compose(wide, grid_coefficients(big, wide)), repeats=200) * 1e3
    case = benchmark_case()
    planner = _timings(lambda: plan_velocity(**case), repeats=1000, warmup=20) * 1e3  # type: ignore[arg-type]
    # The same tick for a unicycle heading east into the building: (speed, turn rate) commands.
    uni = {**case, "x": np.array([[18.5, 30.0, 0.05]]), "plan": np.tile([[[2.0, 0.0]]], (1, 15, 1)),
           "dynamics": "unicycle"}
    planner_uni = _timings(lambda: plan_velocity(**uni), repeats=1000, warmup=20) * 1e3  # type: ignore[arg-type]
    out: dict[str, object] = {
        "controller_tick_us": {"median": float(np.median(tick)), "p95": float(np.percentile(tick, 95))},
        "phik_ms": {"450x225": float(np.median(phik_big)), "64x64": float(np.median(phik_small))},
        "new_target_ms": float(np.median(new_target)),
        "batched_step_ms_1000": float(np.median(batched)),
        "batched_step_ms_1000_f32_stats": float(np.median(batched32)),
        "planner_tick_ms": {"median": float(np.median(planner)), "p95": float(np.percentile(planner, 95))},
        "planner_tick_ms_unicycle": {"median": float(np.median(planner_uni)),
                                     "p95": float(np.percentile(planner_uni, 95))},
    }
    if not skip_coverage:
        out["coverage"] = coverage_figures()
    return out


def coverage_figures(duration_s: float = 2000.0, starts: int = 32) -> dict[str, object]:
    """E at the end of the bimodal run next to i.i.d. sampling at 1 Hz and the SMC law, for 1 and 5 agents.

    Each swarm size runs from ``starts`` start draws in one batch (independent teams side by
    side). The first is the case this bench always reported (``E_end``, ``E_smc``); the
    medians over all of them are the figures to compare laws by, since one start's E at one
    instant swings by a factor of two or more from start to start.
    """
    case = bimodal_case()
    cfg = ControllerConfig(dt=0.1, horizon=15, max_speed=1.0)
    figures: dict[str, object] = {}
    for n in (1, 5):
        start = np.concatenate([np.random.default_rng(n if t == 0 else 1000 * n + t).uniform(40.0, 60.0, size=(n, 2))
                                for t in range(starts)])
        labels = np.repeat(np.arange(starts), n)
        t0 = time.perf_counter()
        run = run_coverage(case.basis, cfg, case.phik, start, duration_s, record_every=10, teams=labels)
        wall = time.perf_counter() - t0
        smc = run_coverage(case.basis, cfg, case.phik, start, duration_s, record_every=10, teams=labels, law="smc")
        e_iid = case.iid_metric(int(duration_s) * n)
        ours, theirs = run.metric[-1] / e_iid, smc.metric[-1] / e_iid  # (starts,)
        figures[f"agents_{n}"] = {
            "E_end": float(run.metric[-1, 0]),
            "E_iid": e_iid,
            "E_end_over_iid": float(ours[0]),
            "E_smc": float(smc.metric[-1, 0]),
            "E_smc_over_iid": float(theirs[0]),
            "starts": starts,
            "E_over_iid_median": float(np.median(ours)),
            "E_smc_over_iid_median": float(np.median(theirs)),
            "E_over_iid_each": [round(float(v), 3) for v in ours],
            "E_smc_over_iid_each": [round(float(v), 3) for v in theirs],
            "E_first_over_end": float(run.metric[0, 0] / run.metric[-1, 0]),
            "time_fractions": case.time_fractions(run.states[:, :n, :2]).tolist(),
            "target_mass": case.mode_mass.tolist(),
            "wall_s": wall,
        }
    return figures


def report_text(result: dict[str, object]) -> str:
    """The figures of ``measure`` as lines for people."""
    tick = result["controller_tick_us"]
    phik = result["phik_ms"]
    lines = [f"controller tick (1 agent, K=10, H=15): median {tick['median']:.1f} us, p95 {tick['p95']:.1f} us",  # type: ignore[index]
             f"phi_k 450x225: {phik['450x225']:.3f} ms   64x64: {phik['64x64']:.3f} ms",  # type: ignore[index]
             f"new target (450x225 grid -> active phi_k): {result['new_target_ms']:.3f} ms",
             f"batched step, 1000 agents: {result['batched_step_ms_1000']:.2f} ms "
             f"({result['batched_step_ms_1000_f32_stats']:.2f} ms with single-precision statistics)"]
    coverage: dict[str, dict[str, Any]] = result.get("coverage", {})  # type: ignore[assignment]
    for name, fig in coverage.items():
        lines.append(
            f"coverage {name}: E(2000 s) {fig['E_end']:.3e} vs i.i.d. {fig['E_iid']:.3e} "
            f"(x{fig['E_end_over_iid']:.2f}), SMC law {fig['E_smc']:.3e} (x{fig['E_smc_over_iid']:.2f}); "
            f"median over {fig['starts']} starts x{fig['E_over_iid_median']:.2f} vs SMC x{fig['E_smc_over_iid_median']:.2f}; "
            f"E fell x{fig['E_first_over_end']:.0f}; "
            f"time fractions {np.round(fig['time_fractions'], 3).tolist()} vs mass {np.round(fig['target_mass'], 3).tolist()}"
        )
    return "\n".join(lines)
