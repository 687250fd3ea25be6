"""``control.step``: one tick for the daemon and the simulators.

Two kinds of evidence:

1. The three callers agree on the same inputs. A team of four is seen three ways: as the
   daemon sees it from agent 0 (N = 1, teammates 1-3 in a peer table), as the scenario
   simulator sees it (a heard table holding every agent's publication), and as the in-memory
   team steps see it (the team's true state). When the c_k are dyadic and nobody is forecast
   every fusion is exact, so agent 0's plan and command are bit-identical three ways, with the
   planner on and off. With forecasts the fusions sum the same terms in different orders, so
   the team views agree to 1e-12 and the plans (whose gradient is taken in float32) to 1e-6.
2. Every old caller gives what it gave: the arithmetic each of them did before the step was
   shared, spelt out below from the primitives (``old_*``), against the caller now.
"""

from __future__ import annotations

import numpy as np
import pytest

from rover_agent.control import (
    Avoidance,
    Basis,
    ControllerConfig,
    CoverageStats,
    ErgodicController,
    HeardTable,
    PeerTable,
    TeamState,
    TrueTeam,
    advance_stats,
    coverage_coefficients,
    decide,
    grid_coefficients,
    integrate,
    start_team,
    step_team,
    step_team_avoiding,
    team_step,
)
from rover_agent.control.detour import no_detour
from rover_agent.control.ergodic import fuse_team
from rover_agent.control.planner import (
    ObstacleMap,
    PlannerConfig,
    nearest_neighbours,
    obstacle_map,
    plan_velocity,
)

L = 100.0
BASIS = Basis((L, L), K=8)
K = BASIS.K
BUILDING = np.array([[40.0, 40.0], [60.0, 40.0], [60.0, 60.0], [40.0, 60.0]])
OMAP = obstacle_map([BUILDING], (L, L), clearance=1.0)
PCFG = PlannerConfig(safety_radius=1.5, neighbours=3)


def target() -> np.ndarray:
    c = (np.arange(64) + 0.5) * L / 64
    X, Y = np.meshgrid(c, L - c)
    grid = np.exp(-((X - 75) ** 2 + (Y - 70) ** 2) / 300.0) + 0.2
    return grid_coefficients(grid / grid.sum(), BASIS)


PHIK = target()


def controller(dynamics: str = "single_integrator") -> ErgodicController:
    return ErgodicController(BASIS, ControllerConfig(dt=0.1, horizon=10, max_speed=1.5, dynamics=dynamics))


def a_team(seed: int, n: int = 4, *, dyadic: bool) -> TeamState:
    """n agents just west of the building (its wall at x = 40), with history and warm plans."""
    rng = np.random.default_rng(seed)
    x = np.column_stack([rng.uniform(38.6, 39.4, n), rng.uniform(42.0, 58.0, n)])
    x[0] = (39.3, 50.0)  # agent 0 faces the middle of the west wall
    plan = np.tile([[[1.4, 0.1]]], (n, 10, 1)) + rng.normal(0.0, 0.05, (n, 10, 2))
    if dyadic:  # c_k = S / D exact in binary, so every sum of them is exact in any order
        integral = rng.integers(-64, 64, (n, K, K)) / 64.0
        stats = CoverageStats(integral, np.full(n, 2.0), x.copy())
    else:
        duration = rng.uniform(30.0, 50.0, n)
        integral = rng.normal(0.0, 0.002, (n, K, K)) * duration[:, None, None]
        stats = CoverageStats(integral, duration, x.copy())
    velocity = rng.normal(0.0, 0.7, (n, 2))
    return TeamState(x, plan, stats, velocity)


def first(stats: CoverageStats) -> CoverageStats:
    return CoverageStats(stats.integral[:1], stats.duration[:1], stats.last[:1])


def peers_of_agent_0(ctrl: ErgodicController, team: TeamState, *, placed: bool) -> PeerTable:
    """Agent 0's peer table: teammates 1..N-1 as gossip reports them, heard just now."""
    ck = coverage_coefficients(ctrl.basis, team.stats)
    pos = team.x[1:, :2] if placed else np.full_like(team.x[1:, :2], np.nan)
    return PeerTable(ck[1:], team.stats.duration[1:], pos, team.velocity[1:], np.zeros(len(pos)))


def neighbours_of_agent_0(team: TeamState) -> tuple[np.ndarray, np.ndarray]:
    pos, vel = nearest_neighbours(team.x, team.velocity, PCFG.neighbours)
    return pos[:1], vel[:1]


# ----------------------------------------------------------------------------- 1. the three callers agree


@pytest.mark.parametrize("planner", [False, True])
@pytest.mark.parametrize("seed", range(3))
def test_daemon_simulator_and_team_step_are_bit_identical_on_exact_inputs(planner: bool, seed: int) -> None:
    ctrl = controller()
    team = a_team(seed, dyadic=True)
    n = team.x.shape[0]
    ck = coverage_coefficients(BASIS, team.stats)
    avoid = Avoidance(OMAP, PCFG, no_detour(n)) if planner else None

    truth, by_truth = team_step(ctrl, team, PHIK, TrueTeam(None), avoid)
    heard = HeardTable(ck.copy(), np.ones(n, dtype=bool), np.arange(n), None)  # everyone heard, nobody forecast
    sim, by_sim = team_step(ctrl, team, PHIK, heard, avoid)
    npos, nvel = neighbours_of_agent_0(team)
    daemon_avoid = Avoidance(OMAP, PCFG, no_detour(1), npos, nvel) if planner else None
    rover = decide(ctrl, team.x[:1], team.plan[:1], first(team.stats), PHIK,
                   peers_of_agent_0(ctrl, team, placed=False), daemon_avoid)

    for other in (by_sim, rover):
        np.testing.assert_array_equal(other.team.ck[0], by_truth.team.ck[0])
        assert other.team.size[0] == by_truth.team.size[0] == n
        np.testing.assert_array_equal(other.plan[0], by_truth.plan[0])
        np.testing.assert_array_equal(other.command[0], by_truth.command[0])
        np.testing.assert_array_equal(other.next_plan[0], by_truth.next_plan[0])
        if planner:
            assert other.detour is not None and by_truth.detour is not None
            np.testing.assert_array_equal(other.detour[0], by_truth.detour[0])
        else:
            assert other.detour is None and by_truth.detour is None
    np.testing.assert_array_equal(sim.x, truth.x)
    if planner and seed < 2:  # seeds 0 and 1 steer agent 0 into the wall, so the planner changes the command;
        # seed 2 plans north along the wall, a command the planner keeps (it differed only by rounding before)
        assert not np.allclose(by_truth.command[0], by_truth.plan[0, 0])


@pytest.mark.parametrize("planner", [False, True])
@pytest.mark.parametrize("seed", range(3))
def test_with_forecasts_the_three_agree_to_rounding(planner: bool, seed: int) -> None:
    ctrl = controller()
    team = a_team(10 + seed, dyadic=False)
    n = team.x.shape[0]
    ck = coverage_coefficients(BASIS, team.stats)
    if planner:  # the planner-aware team step, exactly as its callers use it
        _, detour_truth = step_team_avoiding(ctrl, team, PHIK, OMAP, no_detour(n), PCFG)
    truth, by_truth = team_step(ctrl, team, PHIK, TrueTeam(team.velocity),
                                Avoidance(OMAP, PCFG, no_detour(n)) if planner else None)
    # The simulator's table with every publication just arrived and forecast on arrival.
    delta = ctrl.peer_forecast(team.x, team.velocity, ck, team.stats.duration)
    _, by_sim = team_step(ctrl, team, PHIK, HeardTable(ck.copy(), None, np.arange(n), delta),
                          Avoidance(OMAP, PCFG, no_detour(n)) if planner else None)
    npos, nvel = neighbours_of_agent_0(team)
    rover = decide(ctrl, team.x[:1], team.plan[:1], first(team.stats), PHIK,
                   peers_of_agent_0(ctrl, team, placed=True),
                   Avoidance(OMAP, PCFG, no_detour(1), npos, nvel) if planner else None)

    assert by_truth.team.forecast is not None
    for other in (by_sim, rover):
        assert other.team.forecast is not None
        np.testing.assert_allclose(other.team.ck[0], by_truth.team.ck[0], rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(other.team.forecast[0], by_truth.team.forecast[0], rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(other.plan[0], by_truth.plan[0], rtol=1e-6, atol=1e-9)
        np.testing.assert_allclose(other.command[0], by_truth.command[0], rtol=1e-6, atol=1e-9)
    if planner:
        np.testing.assert_array_equal(detour_truth, by_truth.detour)
        assert not np.allclose(by_truth.command[0], by_truth.plan[0, 0])  # the planner acted


# ----------------------------------------------------------------------------- 2. the old callers


def old_step_team(ctrl: ErgodicController, team: TeamState, phik: np.ndarray, share: bool, forecast_peers: bool,
                  memory_s: float | None, stats_dtype: type) -> TeamState:
    """``simulate.step_team`` as it was written before the shared step."""
    basis, config = ctrl.basis, ctrl.config
    x, stats = team.x, team.stats
    n = x.shape[0]
    ck = coverage_coefficients(basis, stats)
    if share and n > 1:
        delta = ctrl.peer_forecast(x[:, :2], team.velocity, ck, stats.duration) if forecast_peers else None
        view = fuse_team(None, ck, own_row=np.arange(n), heard_delta=delta)
    else:
        view = fuse_team(ck)
    plan = ctrl.plan(x, team.plan, stats.integral, stats.duration, view.ck, view.size, phik, own_ck=ck,
                     peers_forecast=view.forecast)
    moved = integrate(x, plan[:, 0], config, basis.lengths)
    velocity = (moved[:, :2] - x[:, :2]) / config.dt
    stats = advance_stats(basis, stats, moved[:, :2], config.dt, memory_s, stats_dtype)
    return TeamState(moved, ctrl.shift(plan), stats, velocity)


def old_step_team_avoiding(ctrl: ErgodicController, team: TeamState, phik: np.ndarray, omap: ObstacleMap,
                           detour: np.ndarray, cfg: PlannerConfig,
                           teams: np.ndarray | None) -> tuple[TeamState, np.ndarray]:
    """``planner.step_team_avoiding`` as it was written before the shared step."""
    basis, config = ctrl.basis, ctrl.config
    x, stats = team.x, team.stats
    n = x.shape[0]
    label = np.zeros(n, dtype=np.int64) if teams is None else np.asarray(teams, dtype=np.int64)
    onehot = (label[None, :] == np.arange(label.max() + 1)[:, None]).astype(np.float64)
    size = onehot.sum(axis=1)[label]
    ck = coverage_coefficients(basis, stats)
    flat = ck.reshape(n, -1)
    fused = (onehot.T @ (onehot @ flat)).reshape(ck.shape) / size[:, None, None]
    others = None
    if n > 1:
        delta = ctrl.peer_forecast(x[:, :2], team.velocity, ck, stats.duration).reshape(n, -1)
        others = ((onehot.T @ (onehot @ delta) - delta) / size[:, None]).reshape(ck.shape)
    plan = ctrl.plan(x, team.plan, stats.integral, stats.duration, fused, size, phik, own_ck=ck, peers_forecast=others)
    near_pos, near_vel = nearest_neighbours(x, team.velocity, cfg.neighbours, teams=teams)
    command, detour = plan_velocity(omap, x, plan, near_pos, near_vel, dt=config.dt, horizon_dt=config.horizon_dt,
                                    max_speed=config.max_speed, detour=detour, cfg=cfg, dynamics=config.dynamics,
                                    max_turn_rate=config.max_turn_rate)
    moved = integrate(x, command, config, basis.lengths)
    velocity = (moved[:, :2] - x[:, :2]) / config.dt
    stats = advance_stats(basis, stats, moved[:, :2], config.dt, None)
    return TeamState(moved, ctrl.shift(plan), stats, velocity), detour


@pytest.mark.parametrize(("share", "forecast", "memory_s", "dtype"), [
    (True, True, None, np.float64), (False, True, None, np.float64), (True, False, None, np.float64),
    (True, True, 30.0, np.float64), (True, True, None, np.float32),
])
@pytest.mark.parametrize("dynamics", ["single_integrator", "unicycle"])
def test_step_team_gives_what_it_gave(share: bool, forecast: bool, memory_s: float | None, dtype: type,
                                      dynamics: str) -> None:
    ctrl = controller(dynamics)
    rng = np.random.default_rng(5)
    start = rng.uniform(10.0, 90.0, (6, 2))
    if dynamics == "unicycle":
        start = np.column_stack([start, rng.uniform(-np.pi, np.pi, 6)])
    new = old = start_team(ctrl, start)
    for _ in range(60):
        new = step_team(ctrl, new, PHIK, share=share, forecast_peers=forecast, memory_s=memory_s, stats_dtype=dtype)
        old = old_step_team(ctrl, old, PHIK, share, forecast, memory_s, dtype)
    for a, b in zip((new.x, new.plan, new.velocity, new.stats.integral, new.stats.duration),
                    (old.x, old.plan, old.velocity, old.stats.integral, old.stats.duration)):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("teams", [None, "two"])
@pytest.mark.parametrize("dynamics", ["single_integrator", "unicycle"])
def test_step_team_avoiding_gives_what_it_gave(teams: str | None, dynamics: str) -> None:
    ctrl = controller(dynamics)
    rng = np.random.default_rng(8)
    start = np.column_stack([rng.uniform(20.0, 38.0, 6), rng.uniform(30.0, 70.0, 6)])
    if dynamics == "unicycle":
        start = np.column_stack([start, rng.uniform(-np.pi, np.pi, 6)])
    labels = None if teams is None else np.arange(6) % 2
    new = old = start_team(ctrl, start)
    d_new = d_old = no_detour(6)
    for _ in range(150):
        new, d_new = step_team_avoiding(ctrl, new, PHIK, OMAP, d_new, PCFG, teams=labels)
        old, d_old = old_step_team_avoiding(ctrl, old, PHIK, OMAP, d_old, PCFG, labels)
    np.testing.assert_array_equal(new.x, old.x)
    np.testing.assert_array_equal(new.plan, old.plan)
    np.testing.assert_array_equal(new.stats.integral, old.stats.integral)
    np.testing.assert_array_equal(d_new, d_old)


def test_the_simulators_tick_gives_what_it_gave() -> None:
    """``sim.engine``'s loop body before the shared step: a heard table with stale rows and
    on-arrival forecasts, per-agent targets, the planner, disabled agents frozen, float32."""
    ctrl = controller()
    team = a_team(3, n=6, dyadic=False)
    n = 6
    rng = np.random.default_rng(4)
    alive = np.array([True, True, False, True, True, False])
    heard_ck = coverage_coefficients(BASIS, team.stats) + rng.normal(0.0, 1e-3, (n, K, K))
    fresh = np.array([True, False, True, True, True, True])
    delta = ctrl.peer_forecast(team.x + 0.3, team.velocity, heard_ck, team.stats.duration - 0.5)
    phi_agents = np.where((np.arange(n) < 2)[:, None, None], PHIK, -PHIK)
    detour = no_detour(n)
    new, by_new = team_step(ctrl, team, phi_agents, HeardTable(heard_ck, fresh, np.arange(n), delta),
                            Avoidance(OMAP, PCFG, detour), alive=alive, stats_dtype=np.float32)

    cfg, x, stats, velocity = ctrl.config, team.x, team.stats, team.velocity
    ck = coverage_coefficients(BASIS, stats)
    view = fuse_team(ck, heard_ck, fresh, own_row=np.arange(n), heard_delta=delta)
    plan = ctrl.plan(x, team.plan, stats.integral, stats.duration, view.ck, view.size, phi_agents, own_ck=ck,
                     peers_forecast=view.forecast)
    near_pos, near_vel = nearest_neighbours(x[:, :2], velocity, PCFG.neighbours)
    command, old_detour = plan_velocity(OMAP, x, plan, near_pos, near_vel, dt=cfg.dt, horizon_dt=cfg.horizon_dt,
                                        max_speed=cfg.max_speed, detour=detour, cfg=PCFG, dynamics=cfg.dynamics,
                                        max_turn_rate=cfg.max_turn_rate)
    moved = integrate(x, command, cfg, np.asarray(BASIS.lengths))
    moved[~alive] = x[~alive]
    old_velocity = (moved[:, :2] - x[:, :2]) / cfg.dt
    adv = advance_stats(BASIS, stats, moved[:, :2], cfg.dt, None, np.float32)
    old_integral = np.where(alive[:, None, None], adv.integral, stats.integral)
    old_duration = np.where(alive, adv.duration, stats.duration)

    np.testing.assert_array_equal(new.x, moved)
    np.testing.assert_array_equal(new.velocity, old_velocity)
    np.testing.assert_array_equal(new.plan, ctrl.shift(plan))
    np.testing.assert_array_equal(new.stats.integral, old_integral)
    np.testing.assert_array_equal(new.stats.duration, old_duration)
    np.testing.assert_array_equal(by_new.detour, old_detour)
    np.testing.assert_array_equal(new.x[~alive], x[~alive])  # disabled agents stand still
    np.testing.assert_array_equal(new.stats.integral[~alive], stats.integral[~alive])


def old_daemon_tick(ctrl: ErgodicController, here: np.ndarray, warm: np.ndarray, stats: CoverageStats,
                    phik: np.ndarray, peers: PeerTable, omap: ObstacleMap | None, npos: np.ndarray, nvel: np.ndarray,
                    detour: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int]:
    """``Rover._plan_from`` / ``_team_view`` / ``_local_plan`` before the shared step ->
    (command, next plan, detour, team c_k, team size)."""
    own = coverage_coefficients(ctrl.basis, stats)[0]
    heard = peers.ck if len(peers.ck) else None
    placed = [i for i in range(len(peers.ck)) if np.all(np.isfinite(peers.position[i]))]
    delta = None
    if heard is not None and placed:
        assert peers.age_s is not None
        forecast = ctrl.peer_forecast(peers.position[placed], peers.velocity[placed], heard[placed],
                                      peers.duration[placed], age_s=peers.age_s[placed])
        if len(placed) == len(heard):
            delta = forecast
        else:
            delta = np.zeros_like(heard)
            delta[placed] = forecast
    view = fuse_team(own[None], heard, heard_delta=delta)
    team, n = view.ck[0], int(view.size[0])
    fc = None if view.forecast is None else view.forecast[0]
    plan = ctrl.plan(here, warm, stats.integral, stats.duration, team[None], np.array([float(n)]), phik,
                     own_ck=own[None], peers_forecast=None if fc is None else fc[None])
    if omap is None:
        command, detour = plan[:, 0], no_detour(1)  # the daemon's reset: nobody on a detour
    else:
        c = ctrl.config
        command, detour = plan_velocity(omap, here, plan, npos, nvel, dt=c.dt, horizon_dt=c.horizon_dt,
                                        max_speed=c.max_speed, detour=detour, cfg=PCFG)
    return command, ctrl.shift(plan), detour, team, n


@pytest.mark.parametrize("planner", [False, True])
@pytest.mark.parametrize("peers", ["none", "placed", "one_unplaced", "none_placed"])
def test_the_daemons_tick_gives_what_it_gave(planner: bool, peers: str) -> None:
    ctrl = controller()
    team = a_team(21, n=4, dyadic=False)
    table = peers_of_agent_0(ctrl, team, placed=peers != "none_placed")
    table = PeerTable(table.ck, table.duration, table.position.copy(), table.velocity,
                      np.array([0.2, 1.5, 0.05]))  # seconds since each was heard
    if peers == "one_unplaced":
        table.position[1] = np.nan
    if peers == "none":
        table = PeerTable(np.zeros((0, K, K)), np.zeros(0), np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0))
    npos, nvel = neighbours_of_agent_0(team)
    stats = first(team.stats)
    here, warm = team.x[:1], team.plan[:1]
    detour = np.array([[35.0, 62.0]]) if planner else no_detour(1)
    got = decide(ctrl, here, warm, stats, PHIK, table, Avoidance(OMAP, PCFG, detour, npos, nvel) if planner else None)
    command, next_plan, new_detour, team_ck, size = old_daemon_tick(ctrl, here, warm, stats, PHIK, table,
                                                                    OMAP if planner else None, npos, nvel, detour)
    np.testing.assert_array_equal(got.command, command)
    np.testing.assert_array_equal(got.next_plan, next_plan)
    if planner:
        np.testing.assert_array_equal(got.detour, new_detour)
    else:  # the planner did not run: nobody is committed to a detour, as the daemon resets it
        assert got.detour is None and np.isnan(new_detour).all()
    np.testing.assert_array_equal(got.team.ck[0], team_ck)
    assert int(got.team.size[0]) == size == (1 if peers == "none" else 4)
    if not planner:  # without the planner the command is the controller's first control
        np.testing.assert_array_equal(got.command, got.plan[:, 0])


def test_decide_refuses_a_planner_without_neighbours() -> None:
    ctrl = controller()
    team = a_team(0, n=1, dyadic=False)
    with pytest.raises(ValueError, match="neighbours"):
        decide(ctrl, team.x, team.plan, team.stats, PHIK, None, Avoidance(OMAP, PCFG))


def test_a_large_team_is_planned_in_blocks_with_the_one_call_result() -> None:
    """``decide`` plans more than ``step.PLAN_BLOCK`` agents a block at a time: the same plans, to the float32
    rounding of the rollout's trigonometry (a small last block evaluates it directly, not by recurrence)."""
    from rover_agent.control.step import PLAN_BLOCK

    ctrl = controller()
    rng = np.random.default_rng(11)
    n = 2 * PLAN_BLOCK + 7
    x = rng.uniform(1.0, L - 1.0, (n, 2))
    plan = rng.normal(0.0, 0.5, (n, 10, 2))
    duration = rng.uniform(5.0, 50.0, n)
    stats = CoverageStats(rng.normal(0.0, 0.002, (n, K, K)) * duration[:, None, None], duration, x.copy())
    phik = np.broadcast_to(PHIK, (n, K, K)).copy()
    phik[::3] *= 0.5  # per-agent targets are sliced with their agents
    ck = coverage_coefficients(BASIS, stats)
    heard = HeardTable(ck + 1e-4, rng.random(n) > 0.1, np.arange(n), rng.normal(0.0, 1e-4, (n, K, K)))
    got = decide(ctrl, x, plan, stats, phik, heard)
    view = got.team
    whole = ctrl.plan(x, plan, stats.integral, stats.duration, view.ck, view.size, phik, own_ck=ck,
                      peers_forecast=view.forecast)
    np.testing.assert_allclose(got.plan, whole, rtol=0, atol=1e-6)
    np.testing.assert_array_equal(got.plan[:PLAN_BLOCK], whole[:PLAN_BLOCK])  # full blocks: bit for bit
