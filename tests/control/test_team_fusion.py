"""``fuse_team`` against the definition, agent by agent: the team c_k is the mean over the
agent and its fresh teammates (its own publication swapped for its current c_k), and the
forecast is the teammates' summed change divided by the same team size."""

from __future__ import annotations

import numpy as np
import pytest

from rover_agent.control import Basis, ControllerConfig, ErgodicController
from rover_agent.control.ergodic import fuse_team

K = 4


def loop_fusion(
    own: np.ndarray, heard: np.ndarray, fresh: np.ndarray, own_row: np.ndarray | None, delta: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """The definition, one agent and one teammate at a time."""
    team, size, forecast = [], [], []
    for i in range(own.shape[0]):
        mine = -1 if own_row is None else int(own_row[i])
        mates = [j for j in range(heard.shape[0]) if fresh[j] and j != mine]
        team.append((own[i] + sum((heard[j] for j in mates), np.zeros((K, K)))) / (1 + len(mates)))
        size.append(1.0 + len(mates))
        if delta is not None:
            forecast.append(sum((delta[j] for j in mates), np.zeros((K, K))) / (1 + len(mates)))
    return np.array(team), np.array(size), None if delta is None else np.array(forecast)


def random_table(rng: np.random.Generator, m: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return rng.random((m, K, K)), rng.random(m) < 0.6, rng.normal(size=(m, K, K)) * 0.01


@pytest.mark.parametrize("seed", range(5))
def test_agents_with_their_own_rows_match_the_loop(seed: int) -> None:
    """The simulator's table: agent i publishes in row i; some rows stale (lost agents)."""
    rng = np.random.default_rng(seed)
    n = 7
    heard, fresh, delta = random_table(rng, n)
    fresh[2] = False  # a lost agent: its own row is stale, it still plans alone-ish
    own = rng.random((n, K, K))
    view = fuse_team(own, heard, fresh, own_row=np.arange(n), heard_delta=delta)
    team, size, forecast = loop_fusion(own, heard, fresh, np.arange(n), delta)
    np.testing.assert_allclose(view.ck, team, rtol=1e-12, atol=1e-15)
    np.testing.assert_array_equal(view.size, size)
    assert view.forecast is not None
    np.testing.assert_allclose(view.forecast, forecast, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("seed", range(5))
def test_a_table_of_peers_only_matches_the_loop(seed: int) -> None:
    """A rover's table: teammates only (own_row None), one of them absent (not fresh)."""
    rng = np.random.default_rng(100 + seed)
    heard, fresh, delta = random_table(rng, 5)
    fresh[0] = False
    own = rng.random((1, K, K))
    view = fuse_team(own, heard, fresh, heard_delta=delta)
    team, size, forecast = loop_fusion(own, heard, fresh, None, delta)
    np.testing.assert_allclose(view.ck, team, rtol=1e-12, atol=1e-15)
    np.testing.assert_array_equal(view.size, size)
    np.testing.assert_allclose(view.forecast, forecast, rtol=1e-12, atol=1e-15)  # type: ignore[arg-type]


def test_one_agents_forecast_is_the_row_a_larger_team_is_given() -> None:
    """A rover's own fusion (one agent, no own row) takes its forecast as a view of one row;
    every agent of a larger team hearing the same table gets that row, bit for bit."""
    rng = np.random.default_rng(12)
    heard, fresh, delta = random_table(rng, 6)
    own = rng.random((3, K, K))
    one = fuse_team(own[:1], heard, fresh, heard_delta=delta)
    three = fuse_team(own, heard, fresh, heard_delta=delta)
    assert one.forecast is not None and three.forecast is not None and one.forecast.shape == (1, K, K)
    for i in range(3):
        np.testing.assert_array_equal(one.forecast[0], three.forecast[i])
    np.testing.assert_array_equal(one.ck[0], fuse_team(own[:1], heard, fresh).ck[0])


def test_agents_without_a_row_and_a_gathered_table_match_the_loop() -> None:
    """Own rows in any order, one agent with none (-1): the gather path."""
    rng = np.random.default_rng(7)
    heard, fresh, delta = random_table(rng, 6)
    own = rng.random((4, K, K))
    rows = np.array([3, -1, 0, 5])
    view = fuse_team(own, heard, fresh, own_row=rows, heard_delta=delta)
    team, size, forecast = loop_fusion(own, heard, fresh, rows, delta)
    np.testing.assert_allclose(view.ck, team, rtol=1e-12, atol=1e-15)
    np.testing.assert_array_equal(view.size, size)
    np.testing.assert_allclose(view.forecast, forecast, rtol=1e-12, atol=1e-15)  # type: ignore[arg-type]


def test_own_rows_that_are_current_give_the_plain_mean() -> None:
    """A team in memory hearing itself without delay: own_ck=None, rows are the truth."""
    rng = np.random.default_rng(3)
    ck, _, delta = random_table(rng, 5)
    view = fuse_team(None, ck, own_row=np.arange(5), heard_delta=delta)
    team, size, forecast = loop_fusion(ck, ck, np.ones(5, bool), np.arange(5), delta)
    np.testing.assert_allclose(view.ck, team, rtol=1e-12)
    np.testing.assert_array_equal(view.ck, np.broadcast_to(ck.mean(axis=0), ck.shape))
    np.testing.assert_array_equal(view.size, size)
    np.testing.assert_allclose(view.forecast, forecast, rtol=1e-12, atol=1e-15)  # type: ignore[arg-type]
    with pytest.raises(ValueError):  # a stale own row cannot stand for the agent's c_k
        fuse_team(None, ck, np.array([True, False, True, True, True]), own_row=np.arange(5))
    with pytest.raises(ValueError):
        fuse_team(None, ck)


def test_a_team_of_one() -> None:
    """Nobody heard, nobody fresh, or only one's own row fresh: the agent's c_k, size 1."""
    rng = np.random.default_rng(11)
    own = rng.random((3, K, K))
    alone = fuse_team(own)
    np.testing.assert_array_equal(alone.ck, own)
    np.testing.assert_array_equal(alone.size, np.ones(3))
    assert alone.forecast is None
    heard, _, delta = random_table(rng, 3)
    silent = fuse_team(own, heard, np.zeros(3, bool), own_row=np.arange(3), heard_delta=delta)
    np.testing.assert_array_equal(silent.ck, own)
    np.testing.assert_array_equal(silent.size, np.ones(3))
    assert silent.forecast is None
    only_self = fuse_team(own[:1], heard[:1], own_row=np.array([0]), heard_delta=delta[:1])
    np.testing.assert_allclose(only_self.ck, own[:1], rtol=1e-12, atol=1e-15)
    np.testing.assert_array_equal(only_self.size, [1.0])
    np.testing.assert_array_equal(only_self.forecast, np.zeros((1, K, K)))


def test_a_teammate_without_a_forecast_counts_in_the_size_only() -> None:
    """A zero forecast row (no position): it joins the c_k mean and the team size."""
    rng = np.random.default_rng(5)
    heard, _, delta = random_table(rng, 3)
    delta[1] = 0.0
    own = rng.random((1, K, K))
    view = fuse_team(own, heard, heard_delta=delta)
    np.testing.assert_allclose(view.forecast, ((delta[0] + delta[2]) / 4)[None])  # type: ignore[arg-type]
    np.testing.assert_allclose(view.ck, ((own[0] + heard.sum(axis=0)) / 4)[None])


def test_peer_forecast_age_carries_positions_on_first() -> None:
    """``age_s`` is the same as moving the reported positions on (kept in the box) by hand."""
    basis = Basis((50.0, 30.0), K=K)
    ctrl = ErgodicController(basis, ControllerConfig(horizon=6, horizon_dt=1.0))
    rng = np.random.default_rng(2)
    pos = rng.uniform(0, 1, (4, 2)) * [50.0, 30.0]
    vel = rng.normal(size=(4, 2))
    ck, dur, age = rng.random((4, K, K)), rng.uniform(1, 20, 4), rng.uniform(0, 10, 4)
    moved = np.clip(pos + vel * age[:, None], 0.0, [50.0, 30.0])
    np.testing.assert_array_equal(ctrl.peer_forecast(pos, vel, ck, dur, age_s=age),
                                  ctrl.peer_forecast(moved, vel, ck, dur))
