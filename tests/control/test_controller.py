"""The closed loop: coverage matches the target, agents stay in the box, metric behaves."""

from __future__ import annotations

import numpy as np
import pytest

from rover_agent.bench.micro import bimodal_case
from rover_agent.control import (
    Basis,
    ControllerConfig,
    ErgodicController,
    advance_stats,
    coverage_coefficients,
    ergodic_metric,
    grid_coefficients,
    normalize_metric,
    run_coverage,
    start_stats,
    team_coefficients,
)
from rover_agent.sim.coverage import wall_strip_mass, wall_strip_time

CASE = bimodal_case()
CONFIG = ControllerConfig(dt=0.1, horizon=15, max_speed=1.0)


@pytest.mark.parametrize("n_agents, tolerance", [(1, 0.1), (5, 0.05)])
def test_bimodal_coverage_matches_mode_masses(n_agents: int, tolerance: float) -> None:
    """100 m x 100 m at 1 m/s for 2,000 s: time nearer each mode ~ its mass; E falls >= 20x."""
    start = np.random.default_rng(7).uniform(10.0, 90.0, size=(n_agents, 2))
    run = run_coverage(CASE.basis, CONFIG, CASE.phik, start, 2000.0, record_every=10)
    fractions = CASE.time_fractions(run.states[..., :2])
    np.testing.assert_allclose(fractions, CASE.mode_mass, atol=tolerance)
    assert run.metric[0] / run.metric[-1] >= 20.0
    if n_agents > 1:
        # Agents that forecast each other split between the modes instead of herding from one
        # to the other, which puts the team below i.i.d. sampling. At one instant the metric
        # moves by a factor of three or so as the team shuffles between the modes (seed 7:
        # 0.28-1.06 of i.i.d. over its last 1,000 s, and where in that range the last second
        # falls changes with the last bits of numpy's trigonometry), so the test takes the
        # median of five times over the second half (measured 0.37-0.46 of i.i.d.).
        at = np.array([1000.0, 1250.0, 1500.0, 1750.0, 2000.0])
        rows = np.searchsorted(run.t, at - 1e-6)
        ratios = [run.metric[i] / CASE.iid_metric(int(t) * n_agents) for i, t in zip(rows, at)]
        print("team metric over i.i.d. at", at.tolist(), "s:", np.round(ratios, 3).tolist())
        assert float(np.median(ratios)) < 1.0


def test_unicycle_covers_too() -> None:
    cfg = ControllerConfig(dt=0.1, horizon=15, max_speed=1.0, max_turn_rate=1.0, dynamics="unicycle")
    start = np.array([[50.0, 50.0, 0.0]])
    run = run_coverage(CASE.basis, cfg, CASE.phik, start, 2000.0, record_every=10)
    np.testing.assert_allclose(CASE.time_fractions(run.states[..., :2]), CASE.mode_mass, atol=0.1)
    assert run.metric[0] / run.metric[-1] >= 20.0
    speeds = np.linalg.norm(np.diff(run.states[:, 0, :2], axis=0), axis=-1) / 1.0
    assert speeds.max() <= cfg.max_speed + 1e-9


def corner_grid() -> np.ndarray:
    grid = np.full((50, 50), 1e-4)
    grid[-3:, :3] = 1.0  # south-west corner
    return grid


def corner_target(basis: Basis) -> np.ndarray:
    return grid_coefficients(corner_grid(), basis)


def _drive_near_walls(dynamics: str, target: str, steps: int = 3000) -> tuple[np.ndarray, np.ndarray, Basis]:
    """12 agents started beside two corners; every command checked to stay in the box -> (positions (T, N, 2),
    the target grid (row 0 north), basis)."""
    basis = Basis((100.0, 60.0), K=10)
    grid = {
        "corner": corner_grid(),
        "uniform": np.ones((30, 50)),
        "random": np.random.default_rng(3).random((30, 50)) ** 4,
    }[target]
    phik = grid_coefficients(grid, basis)
    cfg = ControllerConfig(dt=0.1, horizon=15, max_speed=2.0, max_turn_rate=1.5, dynamics=dynamics)  # type: ignore[arg-type]
    ctrl = ErgodicController(basis, cfg)
    rng = np.random.default_rng(11)
    n = 12
    pos = np.concatenate([rng.uniform(3.0, 8.0, (n // 2, 2)), rng.uniform([92.0, 52.0], [97.0, 57.0], (n // 2, 2))])
    x = pos if dynamics == "single_integrator" else np.concatenate([pos, rng.uniform(-np.pi, np.pi, (n, 1))], axis=1)
    stats = start_stats(basis, pos)
    plan = ctrl.initial_plan(n)
    L = np.asarray(basis.lengths)
    seen = []
    for _ in range(steps):
        ck = coverage_coefficients(basis, stats)
        team = np.broadcast_to(ck.mean(axis=0), ck.shape)
        plan = ctrl.plan(x, plan, stats.integral, stats.duration, team, np.full(n, float(n)), phik)
        u = plan[:, 0]
        if dynamics == "single_integrator":
            nxt = x + u * cfg.dt
            pos = nxt
        else:
            pos = x[:, :2] + (u[:, 0] * cfg.dt)[:, None] * np.stack([np.cos(x[:, 2]), np.sin(x[:, 2])], -1)
            nxt = np.concatenate([pos, (x[:, 2] + u[:, 1] * cfg.dt)[:, None]], axis=1)
        assert np.all(pos >= 0.0) and np.all(pos <= L), "a command would leave the box"
        seen.append(pos.copy())
        x = nxt
        stats = advance_stats(basis, stats, pos, cfg.dt)
        plan = ctrl.shift(plan)
    return np.array(seen), grid, basis


@pytest.mark.parametrize("dynamics", ["single_integrator", "unicycle"])
@pytest.mark.parametrize("target", ["corner", "uniform", "random"])
def test_commands_never_leave_the_box(dynamics: str, target: str) -> None:
    """Unclipped moves stay inside: the controller's own commands keep agents in (the fold of
    reflecting walls, the unicycle's barrier), not the integrator's clip."""
    seen, _, _ = _drive_near_walls(dynamics, target)
    assert np.isfinite(seen).all()


@pytest.mark.parametrize("target", ["uniform", "random"])
def test_nobody_rides_the_walls(target: str) -> None:
    """With no mass at the walls, the time spent within 1 m of one is about the mass there
    (reflecting walls bounce agents off; they do not slide along)."""
    seen, grid, basis = _drive_near_walls("single_integrator", target)
    time_near = wall_strip_time(seen, basis.lengths, 1.0)
    mass_near = wall_strip_mass(grid, basis.lengths, 1.0)
    print(f"{target}: time within 1 m of a wall {time_near:.3f}, target mass there {mass_near:.3f}")
    assert time_near < 2.0 * mass_near


def test_a_corner_target_is_served_in_the_corner() -> None:
    """Mass in a corner is reached and held: agents spend most of their time in the corner's
    cell, and every command stays in the box on the way."""
    seen, _, _ = _drive_near_walls("single_integrator", "corner")
    in_corner = (seen[..., 0] < 12.0) & (seen[..., 1] < 8.0)
    print(f"corner: share of agent-time in the corner cell over the last half {in_corner[1500:].mean():.3f}")
    assert in_corner[1500:].mean() > 0.8


def test_controller_is_deterministic() -> None:
    start = np.array([[20.0, 80.0], [60.0, 10.0]])
    a = run_coverage(CASE.basis, CONFIG, CASE.phik, start, 30.0)
    b = run_coverage(CASE.basis, CONFIG, CASE.phik, start, 30.0)
    np.testing.assert_array_equal(a.states, b.states)


def test_commands_do_not_reverse_from_tick_to_tick() -> None:
    """Each tick takes a partial step of the plan's optimisation (``plan_step``): a team keeps
    its heading from one tick to the next and makes way at about its top speed. With the full
    step the commands of 5 agents here reversed at 64 % of the ticks and their progress over a
    second was half the top speed: they shuffled in place."""
    start = np.random.default_rng(3).uniform(40.0, 60.0, size=(5, 2))
    run = run_coverage(CASE.basis, CONFIG, CASE.phik, start, 300.0)
    v = np.diff(run.states, axis=0)[100:]  # (ticks, N, 2), after the first 10 s
    speed = np.linalg.norm(v, axis=-1)
    cos = (v[1:] * v[:-1]).sum(axis=-1) / np.maximum(speed[1:] * speed[:-1], 1e-12)
    progress = np.linalg.norm(run.states[10::10] - run.states[:-10:10], axis=-1) / CONFIG.max_speed  # per second
    print(f"reversals {np.mean(cos < 0):.3f}, median progress over 1 s {np.median(progress):.3f} of the top speed")
    assert np.mean(cos < 0) < 0.05
    assert np.median(progress) > 0.9


def test_first_tick_heads_for_the_mass() -> None:
    """From the empty north-east, the first command points south-west toward the heavy mode."""
    ctrl = ErgodicController(CASE.basis, CONFIG)
    x = np.array([[90.0, 90.0]])
    stats = start_stats(CASE.basis, x)
    ck = coverage_coefficients(CASE.basis, stats)
    plan = ctrl.plan(x, ctrl.initial_plan(1), stats.integral, stats.duration, ck, np.ones(1), CASE.phik)
    u = plan[0, 0]
    assert np.linalg.norm(u) == pytest.approx(CONFIG.max_speed)
    assert u[0] < 0 and u[1] < 0


# ----------------------------------------------------------------------------- statistics and metric


def test_metric_is_zero_only_at_the_target() -> None:
    lam = CASE.basis.lam
    assert ergodic_metric(CASE.phik, CASE.phik, lam) == 0.0
    other = CASE.phik.copy()
    other[1, 2] += 1e-6
    assert ergodic_metric(other, CASE.phik, lam) > 0.0


def test_normalized_metric_starts_at_one_and_never_exceeds_it() -> None:
    run = run_coverage(CASE.basis, CONFIG, CASE.phik, [[50.0, 50.0]], 200.0)
    top = None
    values = []
    for e in run.metric:
        v, top = normalize_metric(float(e), top)
        values.append(v)
    assert values[0] == 1.0
    assert max(values) <= 1.0 and values[-1] < 1.0
    v, _ = normalize_metric(5.0, None)  # a new target resets the maximum
    assert v == 1.0


def test_stats_are_the_time_average_over_the_path() -> None:
    basis = CASE.basis
    path = np.array([[10.0, 10.0], [11.0, 10.5], [11.0, 10.5], [12.5, 9.0]])
    stats = start_stats(basis, path[:1])
    np.testing.assert_allclose(coverage_coefficients(basis, stats)[0], basis.values(path[0]))  # no history yet
    for p in path[1:]:
        stats = advance_stats(basis, stats, p[None], 0.5)
    expected = sum(basis.segment_integrals(a, b, 0.5) for a, b in zip(path[:-1], path[1:])) / 1.5
    np.testing.assert_allclose(coverage_coefficients(basis, stats)[0], expected, rtol=1e-12)


def test_forgetting_horizon_weights_recent_motion_more() -> None:
    """c_k = sum_i exp(-(t - t_i) / memory) seg_i / sum_i exp(-(t - t_i) / memory) dt."""
    basis = CASE.basis
    path = [np.array([[10.0, 10.0]])] * 100 + [np.array([[90.0, 90.0]])] * 100
    stats = start_stats(basis, path[0])
    full = start_stats(basis, path[0])
    segments = []
    last = path[0]
    for p in path:
        segments.append(basis.segment_integrals(last, p, 1.0)[0])
        last = p
        stats = advance_stats(basis, stats, p, 1.0, memory_s=50.0)
        full = advance_stats(basis, full, p, 1.0)
    w = np.exp(-(len(path) - 1 - np.arange(len(path))) / 50.0)
    expected = np.einsum("i,ijk->jk", w, np.array(segments)) / w.sum()
    np.testing.assert_allclose(coverage_coefficients(basis, stats)[0], expected, rtol=1e-9)
    # The old corner counts for far less than in the plain time average.
    sw = basis.values(np.array([10.0, 10.0]))
    dist = lambda s: np.abs(coverage_coefficients(basis, s)[0] - sw).sum()  # noqa: E731
    assert dist(stats) > 1.5 * dist(full)


def test_team_fusion_is_the_mean_of_fresh_members() -> None:
    ck = np.stack([np.full((3, 3), v) for v in (1.0, 2.0, 6.0)])
    np.testing.assert_allclose(team_coefficients(ck), np.full((3, 3), 3.0))
    np.testing.assert_allclose(team_coefficients(ck, [True, True, False]), np.full((3, 3), 1.5))
    with pytest.raises(ValueError, match="fresh"):
        team_coefficients(ck, [False, False, False])


@pytest.mark.parametrize(
    "kwargs, needle",
    [(dict(dt=0.0), "dt"), (dict(horizon=0), "horizon"), (dict(max_speed=-1.0), "max_speed"), (dict(dynamics="boat"), "dynamics"), (dict(barrier_margin=0.7), "barrier_margin"),
     (dict(plan_step=0.0), "plan_step"), (dict(plan_step=1.5), "plan_step")],
)
def test_bad_controller_config_raises(kwargs: dict, needle: str) -> None:
    with pytest.raises(ValueError, match=needle):
        ControllerConfig(**kwargs)
