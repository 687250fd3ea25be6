"""The dynamic window chooses the same command however its work is scheduled.

A daemon's one agent among close neighbours has every candidate scored in one pass, with no
absent neighbours to mask; a simulated team of many agents scores the preferences alone
first and masks the rows of absent neighbours. Both must choose the same candidate, bit for
bit: the schedule is a matter of cost, never of behaviour.
"""

from __future__ import annotations

import numpy as np
import pytest

from rover_agent.control import dynamic_window as dw
from rover_agent.control.planner import PlannerConfig, obstacle_map, plan_velocity

L = np.array([100.0, 100.0])
DT, HORIZON_DT, SPEED = 0.1, 1.0, 2.0
CFG = PlannerConfig(safety_radius=2.0, clearance=1.0)
BUILDING = np.array([[40.0, 40.0], [60.0, 40.0], [60.0, 60.0], [40.0, 60.0]])


def crowd(rng: np.random.Generator, n: int, m: int, unicycle: bool) -> tuple[np.ndarray, ...]:
    """n agents, each with m neighbours 1.5-7 m away (some rows absent), and their plans."""
    x = np.column_stack([rng.uniform(5, 35, n), rng.uniform(5, 95, n)])  # west of the building
    x[: n // 4, 0] = 39.0 + rng.uniform(-0.3, -0.05, n // 4)  # some hugging its west wall
    if unicycle:
        x = np.column_stack([x, rng.uniform(-np.pi, np.pi, n)])
    ang, rad = rng.uniform(0, 2 * np.pi, (n, m)), rng.uniform(1.5, 7.0, (n, m))
    pos = x[:, None, :2] + np.stack([rad * np.cos(ang), rad * np.sin(ang)], axis=-1)
    vel = rng.normal(0.0, 1.2, (n, m, 2))
    absent = rng.random((n, m)) < 0.15
    pos[absent], vel[absent] = np.nan, np.nan
    if unicycle:
        plan = np.stack([rng.uniform(-0.3, 1.0, (n, 15)) * SPEED, rng.normal(0.0, 0.8, (n, 15))], axis=-1)
    else:
        plan = rng.normal(0.0, 1.5, (n, 15, 2))
    return x, plan, pos, vel


def test_one_agent_at_a_time_chooses_what_the_batch_chooses() -> None:
    """Per agent (one pass, no masking where its rows are all present) as in the batch of
    40 (preferences alone first, absent rows masked): the same commands, bit for bit."""
    rng = np.random.default_rng(5)
    checked = 0
    for omap in (obstacle_map([], L), obstacle_map([BUILDING], L, clearance=1.0)):
        for unicycle in (False, True):
            dynamics = "unicycle" if unicycle else "single_integrator"
            x, plan, pos, vel = crowd(rng, 40, 8, unicycle)
            kw = dict(dt=DT, horizon_dt=HORIZON_DT, max_speed=SPEED, cfg=CFG, dynamics=dynamics)
            batch, _ = plan_velocity(omap, x, plan, pos, vel, **kw)  # type: ignore[arg-type]
            C = dw.candidate_count(CFG)
            assert dw.choose_alone_first(object(), 40, C) and not dw.choose_alone_first(object(), 1, C)  # type: ignore[arg-type]
            for i in range(40):
                keep = np.all(np.isfinite(pos[i]), axis=-1)
                one, _ = plan_velocity(omap, x[i:i + 1], plan[i:i + 1], pos[i:i + 1, keep], vel[i:i + 1, keep],
                                       **kw)  # type: ignore[arg-type]
                assert np.array_equal(one[0], batch[i]), (dynamics, i)
                checked += 1
    assert checked == 160


def test_one_pass_and_preference_first_agree_on_every_agent() -> None:
    """``_choose`` with and without the preference-alone pass, on crowded teams."""
    rng = np.random.default_rng(11)
    won = lost = 0
    for _ in range(20):
        x, plan, pos, vel = crowd(rng, 12, 8, False)
        vp = plan[:, 0]
        near = dw._near(x, pos, vel, CFG.safety_radius + 2.0 * SPEED * DT, SPEED, CFG.time_horizon)
        ring = dw.candidate_velocities(vp, SPEED, CFG)
        C = ring.shape[1]
        omap = obstacle_map([BUILDING], L, clearance=1.0)

        def score(agents: np.ndarray, cands: np.ndarray) -> np.ndarray:
            u = ring[agents][:, cands]
            cost = np.sum((u - vp[agents, None, :]) ** 2, axis=-1)
            return dw._scores(omap, x[agents], u * DT, x[agents, None, None, :] + u[:, :, None, :] * DT, cost,
                              cands == C - 1, near, agents, DT, SPEED, CFG, 0.0)

        first = dw._choose(score, 12, C, alone_first=True)
        once = dw._choose(score, 12, C, alone_first=False)
        assert np.array_equal(first, once)
        won += int(np.sum(once == 0))
        lost += int(np.sum(once != 0))
    assert won > 0 and lost > 0  # both ways out of the first pass were taken


def test_one_agents_neighbours_tested_in_floats_as_in_arrays(monkeypatch: pytest.MonkeyPatch) -> None:
    """A single agent's few neighbours are gated in plain floats (``dw.FLOAT_GATE``); with the
    array test instead, the same mask and the same commands, bit for bit. Crowded cases: some
    rows absent (NaN), some neighbours within the keep-right band but moving away (handed
    over, yet unable to meet), some placed on the boundary of ``could_meet``'s radius."""
    rng = np.random.default_rng(17)
    r_plan = CFG.safety_radius + 2.0 * SPEED * DT
    differed = masked = 0
    for omap in (obstacle_map([], L), obstacle_map([BUILDING], L, clearance=1.0)):
        for unicycle in (False, True):
            dynamics = "unicycle" if unicycle else "single_integrator"
            x, plan, pos, vel = crowd(rng, 60, 10, unicycle)
            # Moving straight away from the agent at twice its top speed: in the band, never meeting.
            away = pos[:, :3] - x[:, None, :2]
            pos[:, :3] = x[:, None, :2] + away / np.linalg.norm(away, axis=-1, keepdims=True) * rng.uniform(
                2.5, 4.8, (60, 3, 1))
            vel[:, :3] = 2.0 * SPEED * (pos[:, :3] - x[:, None, :2]) / np.linalg.norm(
                pos[:, :3] - x[:, None, :2], axis=-1, keepdims=True)
            ang = rng.uniform(0, 2 * np.pi, 60)  # one neighbour exactly r_plan away, at rest
            pos[:, 3] = x[:, :2] + r_plan * np.stack([np.cos(ang), np.sin(ang)], axis=-1)
            vel[:, 3] = 0.0
            kw = dict(dt=DT, horizon_dt=HORIZON_DT, max_speed=SPEED, cfg=CFG, dynamics=dynamics)
            for i in range(60):
                one = (x[i:i + 1], plan[i:i + 1], pos[i:i + 1], vel[i:i + 1])
                monkeypatch.setattr(dw, "FLOAT_GATE", 16)
                floats, _ = plan_velocity(omap, *one, **kw)  # type: ignore[arg-type]
                near_f = dw._near(x[i:i + 1, :2], pos[i:i + 1], vel[i:i + 1], r_plan, SPEED, CFG.time_horizon)
                monkeypatch.setattr(dw, "FLOAT_GATE", 0)
                arrays, _ = plan_velocity(omap, *one, **kw)  # type: ignore[arg-type]
                near_a = dw._near(x[i:i + 1, :2], pos[i:i + 1], vel[i:i + 1], r_plan, SPEED, CFG.time_horizon)
                assert floats.tobytes() == arrays.tobytes(), (dynamics, i)
                assert (near_f is None) == (near_a is None)
                if near_f is not None and near_a is not None:
                    for a, b in zip(near_f, near_a):
                        assert a.tobytes() == b.tobytes() and a.shape == b.shape
                    masked += int(not near_a.dx.max() < 1e9)
                differed += int(not np.array_equal(floats[0], plan[i, 0]))
    assert masked > 0 and differed > 0  # rows were masked, and the window did change commands
