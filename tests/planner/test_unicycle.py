"""The planner for unicycle (differential-drive) rovers: safe on the path they really drive.

A unicycle cannot take an arbitrary velocity: it drives along its heading and turns at a
bounded rate. The planner's commands are (speed, turn rate); the oracle here drives each one
both ways a rover might, the integrator's straight step along the heading and the exact arc
of constant speed and turn rate, sampled densely, against matplotlib's point-in-polygon and
against neighbours sampled over the tick.
"""

from __future__ import annotations

import numpy as np

from rover_agent.control.planner import PlannerConfig, obstacle_map, plan_velocity, unicycle_sweep
from rover_agent.sim import parse_scenario, run_scenario

from .test_closed_loop import CUP, ONE_ROVER, WALL
from .test_planner import DT, HORIZON_DT, SPEED, L, in_any, random_buildings, random_states

TURN = 1.5


def driven(x: np.ndarray, u: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Positions at fractions s of the tick: the straight integrator step and the exact arc."""
    v, w, th = u[0], u[1], x[2]
    t = s * DT
    straight = x[:2] + (v * t)[:, None] * np.array([np.cos(th), np.sin(th)])
    if abs(w) < 1e-12:
        arc = straight
    else:
        arc = x[:2] + (v / w) * np.stack([np.sin(th + w * t) - np.sin(th), np.cos(th) - np.cos(th + w * t)], axis=-1)
    return straight, arc


def test_no_unicycle_command_enters_a_building_or_a_rover_disc_over_1000_states() -> None:
    rng = np.random.default_rng(77)
    cfg = PlannerConfig(safety_radius=1.5)
    _, _, slack = unicycle_sweep(np.zeros((1, 3)), np.array([[[SPEED, TURN]]]), DT)
    # Neighbours start far enough off that turning on the spot is safe for the planner's
    # check (which widens the radius by the arc's slack): every state has a safe command.
    padded = PlannerConfig(safety_radius=cfg.safety_radius + slack)
    s = np.linspace(0.0, 1.0, 41)
    checked, changed, turned_in_place = 0, 0, 0
    for _ in range(20):
        polys = random_buildings(rng)
        omap = obstacle_map(polys, L, clearance=1.0)
        xy, _, pos, vel = random_states(rng, polys, 50, padded)
        x = np.column_stack([xy, rng.uniform(-np.pi, np.pi, 50)])
        plan = np.stack([rng.uniform(-0.3, 1.0, (50, 15)) * SPEED, rng.normal(0.0, 0.8, (50, 15))], axis=-1)
        detour = np.where(rng.random((50, 1)) < 0.3, rng.uniform(0, 100, (50, 2)), np.nan)
        u, _ = plan_velocity(omap, x, plan, pos, vel, dt=DT, horizon_dt=HORIZON_DT, max_speed=SPEED, detour=detour,
                             cfg=cfg, dynamics="unicycle", max_turn_rate=TURN)
        assert u.shape == (50, 2) and np.all(np.isfinite(u))
        assert np.all(np.abs(u[:, 0]) <= SPEED + 1e-9) and np.all(np.abs(u[:, 1]) <= TURN + 1e-9)
        changed += int(np.sum(np.linalg.norm(u - plan[:, 0], axis=1) > 1e-9))
        turned_in_place += int(np.sum((u[:, 0] == 0.0) & (u[:, 1] != 0.0)))
        for i in range(50):
            for path in driven(x[i], u[i], s):
                assert np.all((path >= 0) & (path <= L)), f"command from {x[i]} leaves the field"
                assert not in_any(polys, path).any(), f"command {u[i]} from {x[i]} enters a building"
                here = np.all(np.isfinite(pos[i]), axis=1)
                if here.any():
                    t = s[:, None, None] * DT
                    gap = np.linalg.norm(pos[i][here] + vel[i][here] * t - path[:, None, :], axis=-1)
                    assert gap.min() >= cfg.safety_radius - 1e-9, f"agent {i} comes within {gap.min():.3f} m"
            checked += 1
    assert checked == 1000
    assert changed > 100 and turned_in_place > 0  # the planner really had to act


def test_in_free_space_the_unicycle_planner_passes_the_controller_through() -> None:
    omap = obstacle_map([], L)
    rng = np.random.default_rng(3)
    x = np.column_stack([rng.uniform(20, 80, (30, 2)), rng.uniform(-np.pi, np.pi, 30)])
    plan = np.stack([rng.uniform(0, SPEED, (30, 15)), rng.uniform(-TURN, TURN, (30, 15))], axis=-1)
    u, detour = plan_velocity(omap, x, plan, np.zeros((30, 0, 2)), np.zeros((30, 0, 2)), dt=DT,
                              horizon_dt=HORIZON_DT, max_speed=SPEED, dynamics="unicycle", max_turn_rate=TURN)
    np.testing.assert_allclose(u, plan[:, 0])
    assert np.isnan(detour).all()


def unicycle(text: str) -> str:
    return text.replace("max_speed = 2.0", "max_speed = 2.0\ndynamics = 'unicycle'")


def test_a_unicycle_rounds_a_building_to_the_only_attract_region_in_bounded_time() -> None:
    """It gets there within 150 s and then spends most of its time there. "Most" is read over
    230 s: a lone rover on a disc barely wider than the basis resolves leaves it now and then
    (170-400 s: 0.91 of the time behind the wall, 0.93 in the cup), so a 30 s window was a
    lottery (0.73 behind the wall)."""
    for building in (WALL, CUP):
        scn = parse_scenario(unicycle(ONE_ROVER.format(duration=400)) + building)
        assert scn.dynamics == "unicycle" and scn.planner
        r = run_scenario(scn, 1)
        there = scn.regions["goal"].contains(r.positions[:, 0])
        assert there.any(), "the unicycle never reached the attract region"
        assert r.t[there][0] <= 150.0
        assert there[r.t > 170].mean() > 0.8
        assert r.obstacle_entries == 0


def test_the_unicycle_obstacles_scenario_keeps_out_of_buildings_and_rover_discs() -> None:
    from rover_agent.sim import load_scenario

    scn = load_scenario("obstacles_unicycle")
    assert scn.dynamics == "unicycle" and len(scn.obstacles) == 3
    r = run_scenario(scn, 5, duration_s=240)
    assert r.obstacle_entries == 0
    assert r.min_separation >= scn.safety_radius_m
    assert r.region_fractions["east"][r.t > 120].mean() > 0.6
